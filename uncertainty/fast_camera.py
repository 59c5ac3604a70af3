"""The calibrated overhead camera in tabulated form, for map-sized calls (:class:`FastCalibration`).

The fish-eye model of ``vision.overhead.calibration.OverheadCalibration`` -- theta(r) an odd polynomial of the raw
radius, the spherical transformation ``r_c = focal_c tan(theta(r))`` (paper eq. 2), the camera's floor frame and the
bilinear primary maps of Figs. 5 and 6 -- with its inverse tabulated and its maps sampled by arithmetic, so that
the uncertainty maps (eq. 19-23, :func:`uncertainty.overhead.predict_covariance`) and the LED pipeline evaluate
millions of points without Newton iterations. ``OverheadCalibration.fast`` holds one per calibration object; it
implements :class:`uncertainty.overhead.CalibratedCamera`, like the calibration itself.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from uncertainty.overhead import rectify, untilt

__all__ = ["FastCalibration"]

_F = NDArray[np.float64]


def _horner_odd(coeffs: tuple[float, ...], r: _F) -> _F:
    """``a1 r + a3 r^3 + a5 r^5 + ...`` by Horner's rule in r²."""
    r2 = r * r
    acc = np.full_like(r, coeffs[-1])
    for a in coeffs[-2::-1]:
        acc = acc * r2 + a
    return acc * r


def _horner_odd_derivative(coeffs: tuple[float, ...], r: _F) -> _F:
    """Derivative of :func:`_horner_odd`: ``a1 + 3 a3 r² + 5 a5 r^4 + ...``."""
    r2 = r * r
    acc = np.full_like(r, (2 * len(coeffs) - 1) * coeffs[-1])
    for k in range(len(coeffs) - 2, -1, -1):
        acc = acc * r2 + (2 * k + 1) * coeffs[k]
    return acc


def _uniform(grid: _F) -> bool:
    """True for a strictly increasing, evenly spaced grid."""
    if grid.size < 2:
        return False
    d = np.diff(grid)
    return bool(np.all(d > 0) and np.max(np.abs(d - d.mean())) <= 1e-9 * max(abs(d.mean()), 1.0))


@dataclass(frozen=True, eq=False)
class FastCalibration:
    """A tabulated twin of ``OverheadCalibration`` implementing :class:`CalibratedCamera` for map-sized calls.

    Same model (see ``vision.overhead.calibration``): theta(r) an odd polynomial of the raw radius, the
    spherical transformation ``r_c = focal_c tan(theta(r))``, the camera floor frame and bilinear primary
    maps. Differences, all for speed:

    * ``distort``/``project_world`` look the inverse up in a table of ``g(theta) = r(theta) / tan(theta)``
      on a uniform theta grid (linear interpolation; nodes solved by Newton once) instead of Newton
      iterations per point; with the default 65537 nodes the raw pixels agree with Newton to ~1e-8 px;
      the image-circle test is ``theta <= theta(r_max)`` (theta is increasing on the table);
    * ``correct`` evaluates the polynomial by Horner's rule (same formula, exact);
    * the maps are sampled by arithmetic on their regular grid (``np.interp`` does a binary search per
      point) and each method reads only the maps it needs.

    Build it with :meth:`from_parameters` (plain numbers and arrays) or :meth:`from_calibration`.
    """

    center: tuple[float, float]
    image_size: tuple[int, int]
    position: tuple[float, float, float]
    yaw: float
    focal_c: float
    r_max: float
    theta_coeffs: tuple[float, ...]
    theta_rmax: float
    table_step: float
    table_g: _F
    table_dg: _F
    grid_u: _F
    grid_v: _F
    maps: dict[str, _F]
    uniform_grid: bool
    tilt: tuple[float, float] = (0.0, 0.0)

    @classmethod
    def from_parameters(
        cls,
        *,
        theta_coeffs: ArrayLike,
        focal_c: float,
        center: ArrayLike,
        r_max: float,
        position: ArrayLike,
        yaw: float,
        image_size: ArrayLike,
        grid_u: ArrayLike,
        grid_v: ArrayLike,
        sigma_u_fisheye: ArrayLike,
        sigma_v_fisheye: ArrayLike,
        sigma_u_mount: ArrayLike,
        sigma_v_mount: ArrayLike,
        valid: ArrayLike,
        tilt: ArrayLike = (0.0, 0.0),
        table_size: int = 65536,
    ) -> FastCalibration:
        """Tabulate a calibration given by its parameters (the fields of ``OverheadCalibration`` and its
        ``PrimaryMaps``; ``tilt`` the fitted tilt, rad). The table covers theta in [0, theta(1.05 r_max)]
        (capped below pi/2 and where d theta / d r > 0); ``table_size`` intervals."""
        coeffs = tuple(float(a) for a in np.asarray(theta_coeffs, dtype=float).ravel())
        if not coeffs or coeffs[0] <= 0:
            raise ValueError(f"theta_coeffs must start with a positive a1, got {coeffs}")
        focal_c = float(focal_c)
        r_max = float(r_max)
        if focal_c <= 0 or r_max <= 0:
            raise ValueError(f"focal_c and r_max must be positive, got {focal_c}, {r_max}")
        if table_size < 16:
            raise ValueError(f"table_size must be at least 16, got {table_size}")
        # extent of the table: up to 1.05 r_max, within the monotone part of theta(r) and below pi/2
        r_probe = np.linspace(0.0, 1.05 * r_max, 20001)
        monotone = _horner_odd_derivative(coeffs, r_probe) > 0
        theta_probe = _horner_odd(coeffs, r_probe)
        ok = monotone & (theta_probe < 0.5 * np.pi - 1e-6)
        last = int(np.argmin(ok)) - 1 if not np.all(ok) else r_probe.size - 1
        if last < 1:
            raise ValueError("theta(r) is not increasing near the image centre")
        r_end = float(r_probe[last])
        theta_rmax = float(_horner_odd(coeffs, np.array(min(r_max, r_end))))
        theta_end = float(theta_probe[last])
        step = theta_end / table_size
        theta_nodes = np.arange(table_size + 1) * step
        r = theta_nodes / coeffs[0]
        for _ in range(60):  # Newton on theta(r) = t, once per table node
            delta = (_horner_odd(coeffs, r) - theta_nodes) / _horner_odd_derivative(coeffs, r)
            r = np.clip(r - delta, 0.0, r_end)
            if np.max(np.abs(delta)) < 1e-13 * r_end:
                break
        with np.errstate(divide="ignore", invalid="ignore"):
            g = np.where(theta_nodes > 0, r / np.tan(theta_nodes), 1.0 / coeffs[0])
        g = np.append(g, g[-1])  # guard node for theta == theta_end exactly
        gu = np.asarray(grid_u, dtype=float)
        gv = np.asarray(grid_v, dtype=float)
        shape = (gv.size, gu.size)
        maps = {}
        for name, m in (
            ("sigma_u_fisheye", sigma_u_fisheye),
            ("sigma_v_fisheye", sigma_v_fisheye),
            ("sigma_u_mount", sigma_u_mount),
            ("sigma_v_mount", sigma_v_mount),
            ("valid", valid),
        ):
            arr = np.asarray(m, dtype=float)
            if arr.shape != shape:
                raise ValueError(f"map {name} must have shape {shape} (grid_v, grid_u), got {arr.shape}")
            maps[name] = np.ascontiguousarray(arr).ravel()
        size = tuple(int(v) for v in np.asarray(image_size).ravel())
        pos = np.ravel(position)
        t = np.ravel(np.asarray(tilt, dtype=float))
        if t.size != 2 or not np.all(np.isfinite(t)):
            raise ValueError(f"tilt must be two finite components (rad), got {tilt!r}")
        if pos.size < 3:
            raise ValueError(f"position must be the optical centre (x, y, z), got {position!r}")
        return cls(
            center=(float(np.ravel(center)[0]), float(np.ravel(center)[1])),
            image_size=(size[0], size[1]),
            position=(float(pos[0]), float(pos[1]), float(pos[2])),
            yaw=float(yaw),
            focal_c=focal_c,
            r_max=r_max,
            theta_coeffs=coeffs,
            theta_rmax=theta_rmax,
            table_step=step,
            table_g=g[:-1].copy(),
            table_dg=np.diff(g),
            grid_u=gu,
            grid_v=gv,
            maps=maps,
            uniform_grid=_uniform(gu) and _uniform(gv),
            tilt=(float(t[0]), float(t[1])),
        )

    @classmethod
    def from_calibration(cls, calib: Any, table_size: int = 65536) -> FastCalibration:
        """Tabulate an ``OverheadCalibration`` (duck-typed: reads its fields and ``maps``)."""
        m = calib.maps
        return cls.from_parameters(
            theta_coeffs=calib.theta_coeffs,
            focal_c=calib.focal_c,
            center=calib.center,
            r_max=calib.r_max,
            position=calib.position,
            yaw=calib.yaw,
            image_size=calib.image_size,
            grid_u=m.grid_u,
            grid_v=m.grid_v,
            sigma_u_fisheye=m.sigma_u_fisheye,
            sigma_v_fisheye=m.sigma_v_fisheye,
            sigma_u_mount=m.sigma_u_mount,
            sigma_v_mount=m.sigma_v_mount,
            valid=m.valid,
            tilt=calib.tilt,
            table_size=table_size,
        )

    # ------------------------------------------------------------------ radial model
    def theta(self, r: ArrayLike) -> _F:
        """Angle off the optical axis of a raw radius (pixels)."""
        return _horner_odd(self.theta_coeffs, np.asarray(r, dtype=float))

    def _g(self, theta: _F) -> _F:
        """``r(theta) / tan(theta)`` by table look-up (theta within the table)."""
        t = theta * (1.0 / self.table_step)
        with np.errstate(invalid="ignore"):
            i = np.minimum(t.astype(np.intp), self.table_g.size - 1)
        np.maximum(i, 0, out=i)
        return self.table_g[i] + (t - i) * self.table_dg[i]

    def correct(self, uv: ArrayLike) -> _F:
        """Raw pixels (..., 2) -> corrected pixels (..., 2): ``r_c = focal_c tan(theta(r))`` (section 2.1), then
        rectified for a tilted camera (:func:`uncertainty.overhead.rectify`)."""
        q = np.asarray(uv, dtype=float)
        cu, cv = self.center
        du = q[..., 0] - cu
        dv = q[..., 1] - cv
        r = np.sqrt(du * du + dv * dv)
        with np.errstate(invalid="ignore", divide="ignore"):
            ratio = np.where(
                r > 1e-9,
                self.focal_c * np.tan(self.theta(r)) / np.maximum(r, 1e-12),
                self.focal_c * self.theta_coeffs[0],
            )
        out = np.empty(q.shape)
        out[..., 0] = cu + du * ratio
        out[..., 1] = cv + dv * ratio
        if self.tilt != (0.0, 0.0):
            out = rectify(out, self.center, self.focal_c, self.yaw, self.tilt)
        return out

    def distort(self, uv_c: ArrayLike) -> _F:
        """Corrected pixels -> raw pixels by the table; NaN beyond the table (about 1.05 r_max)."""
        q = np.asarray(uv_c, dtype=float)
        if self.tilt != (0.0, 0.0):
            q = rectify(q, self.center, self.focal_c, self.yaw, self.tilt, inverse=True)
        cu, cv = self.center
        du = q[..., 0] - cu
        dv = q[..., 1] - cv
        theta = np.arctan(np.sqrt(du * du + dv * dv) * (1.0 / self.focal_c))
        ratio = self._g(theta) * (1.0 / self.focal_c)
        ratio = np.where(theta <= self.table_step * self.table_g.size, ratio, np.nan)
        out = np.empty(q.shape)
        out[..., 0] = cu + du * ratio
        out[..., 1] = cv + dv * ratio
        return out

    def scale(self, plane_height: float) -> float:
        """Metres on the plane at ``plane_height`` per corrected pixel (eq. 6)."""
        return (self.position[2] - plane_height) / self.focal_c

    def project_world(self, points: ArrayLike) -> _F:
        """World points (..., 3) -> raw pixels (..., 2); NaN beyond r_max or behind the camera."""
        p = np.asarray(points, dtype=float)
        if self.tilt != (0.0, 0.0):
            p = untilt(p, self.position, self.tilt)
        xk, yk, zk = self.position
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        dx = p[..., 0] - xk
        dy = p[..., 1] - yk
        xc = c * dx + s * dy
        yc = c * dy - s * dx
        dz = zk - p[..., 2]
        with np.errstate(invalid="ignore", divide="ignore"):
            inv_dz = 1.0 / dz
            theta = np.arctan(np.sqrt(xc * xc + yc * yc) * inv_dz)
            ok = (dz > 0) & (theta <= self.theta_rmax)
            k = np.where(ok, self._g(np.where(ok, theta, 0.0)) * inv_dz, np.nan)
        out = np.empty((*p.shape[:-1], 2))
        out[..., 0] = self.center[0] + xc * k
        out[..., 1] = self.center[1] - yc * k
        return out

    # ------------------------------------------------------------------ primary maps
    def _coords(self, q: _F) -> tuple[NDArray[np.intp], _F, _F]:
        """Flat index of the lower-left grid node and the bilinear fractions (tu, tv) at raw pixels q,
        exactly as ``PrimaryMaps.sample`` (clamped to the grid)."""
        gu, gv = self.grid_u, self.grid_v
        nu, nv = gu.size, gv.size
        if self.uniform_grid:
            fu = np.clip((q[..., 0] - gu[0]) * ((nu - 1) / (gu[-1] - gu[0])), 0.0, nu - 1.0)
            fv = np.clip((q[..., 1] - gv[0]) * ((nv - 1) / (gv[-1] - gv[0])), 0.0, nv - 1.0)
        else:
            fu = np.interp(q[..., 0], gu, np.arange(nu, dtype=float))
            fv = np.interp(q[..., 1], gv, np.arange(nv, dtype=float))
        with np.errstate(invalid="ignore"):
            j0 = np.clip(fu.astype(np.intp), 0, nu - 2)  # fu >= 0: truncation is floor
            i0 = np.clip(fv.astype(np.intp), 0, nv - 2)
        return i0 * nu + j0, fu - j0, fv - i0

    @staticmethod
    def _weights(tu: _F, tv: _F) -> tuple[_F, _F, _F, _F]:
        """Bilinear weights of the corners (i0, j0), (i0, j0+1), (i0+1, j0), (i0+1, j0+1)."""
        su, sv = 1.0 - tu, 1.0 - tv
        return sv * su, sv * tu, tv * su, tv * tu

    def _bilinear(self, name: str, k: NDArray[np.intp], w: tuple[_F, _F, _F, _F]) -> _F:
        """Map ``name`` interpolated with the weights ``w`` of the cells ``k``."""
        m = self.maps[name]
        nu = self.grid_u.size
        return (
            w[0] * np.take(m, k)
            + w[1] * np.take(m, k + 1)
            + w[2] * np.take(m, k + nu)
            + w[3] * np.take(m, k + (nu + 1))
        )

    def primary_cov(self, uv: ArrayLike) -> _F:
        """C_D = C_mount + C_fisheye (eq. 18-19), (..., 2, 2) corrected pixels², at raw pixels (..., 2)."""
        q = np.asarray(uv, dtype=float)
        k, tu, tv = self._coords(q)
        w = self._weights(tu, tv)
        su_f = self._bilinear("sigma_u_fisheye", k, w)
        sv_f = self._bilinear("sigma_v_fisheye", k, w)
        su_m = self._bilinear("sigma_u_mount", k, w)
        sv_m = self._bilinear("sigma_v_mount", k, w)
        cov = np.zeros((*q.shape[:-1], 2, 2))
        cov[..., 0, 0] = su_f * su_f + su_m * su_m
        cov[..., 1, 1] = sv_f * sv_f + sv_m * sv_m
        return cov

    def calibrated(self, uv: ArrayLike) -> NDArray[np.bool_]:
        """True where raw pixels lie within ``r_max`` of the image centre (the calibrated area)."""
        q = np.asarray(uv, dtype=float)
        du, dv = q[..., 0] - self.center[0], q[..., 1] - self.center[1]
        with np.errstate(invalid="ignore"):
            return du * du + dv * dv <= self.r_max * self.r_max
