"""The two-level error model of an overhead-camera fix (paper 3.2, eq. 18-23, split by how errors repeat).

The paper's primary maps (eq. 18-19, Figs. 5-6) put everything into one per-LED covariance: the fish-eye
correction's residuals and the errors of a 1 deg non-vertical mount. Seen from a positioning system that takes
many fixes, errors come in two kinds (``docs/error-model.md``):

* **per frame** (``C_frame``): the LED centroids' noise, new in every frame pair (sensor noise, the illumination
  change between the two frames). It is measured on calibration frames (:class:`FrameNoise`, fitted by
  ``vispos calibrate overhead``) as radial and tangential centroid variances that grow with the radius, as the
  LED blobs shrink and dim off axis; the chain of eq. 3-8 and 20-23 propagates it
  (:func:`uncertainty.overhead.chain_estimate`) LED by LED, and the LEDs' shared radial part adds the cross
  terms (``FrameNoise.radial_correlation``).
* **systematic** (``C_sys``): what is fixed for an installation and unknown to the pipeline, the same in every
  frame at one pose. Each source moves the estimate through the same chain; the derivatives are central
  differences of the estimate (``dp/ds``) and ``C_sys = sum_s (dp/ds) Var(s) (dp/ds)^T``:

  - the calibration's own parameter error (``CalibrationErrors.parameter_cov``: the covariance of the fitted
    centre, theta(r) coefficients, x, y, yaw and, calibrated in place, the tilt), with the LEDs' raw pixels held;
  - a mount tilt (two components) and a camera height off the assumed one, after the calibration workflow's
    fit has absorbed what it can (``CalibrationErrors.modes``: the refit per unit of each; in place, the fit
    on the mounted camera has the tilt among its parameters and absorbs all of a tilt, and all of a height
    error at the pattern's plane; on a stand, only x, y and yaw are refitted after mounting);
  - the LEDs' placement on the robot (each LED, each axis);
  - a fixed centroid offset of each LED blob (pixels: its sub-pixel phase, the renderer's sampling of small
    blobs), measured with the frame noise on the characterisation frames as a function of the radius
    (:class:`FrameNoise` ``offset_radii_px`` ..., :func:`centroid_offset_cov`), or the scenario's declared
    constant where it was not measured.

A fix reports ``cov = C_frame + C_sys``. Pure NumPy.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field, fields, replace
from functools import lru_cache
from typing import Any, NamedTuple, Protocol

import numpy as np
from numpy.typing import ArrayLike, NDArray

from uncertainty.ellipse import area95
from uncertainty.overhead import (
    RADIUS_NORM,
    REASONS,
    CalibratedCamera,
    LedLayoutLike,
    chain_estimate,
    diagonal_alphas,
    led_pixels,
    led_world,
    rectify,
    rectify_jacobian,
    untilt,
)

__all__ = [
    "MODE_NAMES",
    "WORKFLOWS",
    "CalibrationErrors",
    "FixPrediction",
    "FrameNoise",
    "OverheadSystematics",
    "PolynomialCamera",
    "centroid_offset_cov",
    "correct_with",
    "frame_cov",
    "predict_fix",
    "radial_sd",
    "refitted",
]

_F = NDArray[np.float64]
_CM2_PER_M2 = 1e4
WORKFLOWS = ("in_place", "on_stand")
"""How a camera was calibrated: as mounted (the pattern seen by the mounted camera; every parameter fitted), or
on a stand (the lens fitted with the camera vertical; after mounting only x, y and yaw are refitted)."""
MODE_NAMES = ("tilt_x", "tilt_y", "height")
"""The systematic modes a calibration's fit partly absorbs (:attr:`CalibrationErrors.modes`)."""


class PolynomialCamera(CalibratedCamera, Protocol):
    """A :class:`uncertainty.overhead.CalibratedCamera` with its lens polynomial, as :func:`predict_fix` reads it
    (``OverheadCalibration`` and its ``FastCalibration`` twin)."""

    @property
    def theta_coeffs(self) -> tuple[float, ...]:
        """The odd polynomial theta(r) = a1 r + a3 r^3 + ... (rad, r the raw radius in px): (a1, a3, ...)."""
        ...

    @property
    def tilt(self) -> tuple[float, float]:
        """The fitted tilt (rotation vector about world x, y, rad; (0, 0) for a vertical camera)."""
        ...


# --------------------------------------------------------------------------------------------- models
@dataclass(frozen=True)
class FrameNoise:
    """Per-frame LED centroid noise of a calibrated camera (estimated from calibration frames).

    The deviations of each LED's centroid from its mean over repeated frames at one pose, split into radial and
    tangential components and divided by the spherical transformation's local gains (raw-equivalent pixels),
    have mean squares ``p_r(rho) = c0 + sum_k c_rk rho^(2k)`` and ``p_t(rho) = c0 + sum_k c_tk rho^(2k)``
    (``rho = r / RADIUS_NORM``, the radius clamped to ``r_data_px``; ``coefficients_px2 = [c0, c_r..., c_t...]``
    for the ``powers`` k); the corrected-pixel covariance at a raw pixel is ``R diag(G_r^2 p_r, G_t^2 p_t) R^T``
    (``R`` the radial direction, ``G_r``, ``G_t`` the gains) floored at ``floor_px``^2.

    The LEDs of one frame pair are not quite independent: their radial errors share a part (measured on the
    lab cameras' calibration frames: correlation ~0.1; the tangential ones do not, ``docs/error-model.md``).
    ``radial_correlation`` is the correlation of any two LEDs' radial errors in one frame; it adds the cross
    terms of :func:`predict_fix`'s ``C_frame``. Equicorrelation of four LEDs is a covariance for values in
    [-1/3, 1).

    The same frames show what does not change from frame to frame at a pose: each LED's mean centroid over the
    pairs is off the calibrated projection of the LED's centre by a fixed offset (the blob's sub-pixel phase,
    its rendering, the lens's squeeze of the blob), small near the axis and steep at the field's edge, too steep
    for the noise's polynomial: ``offset_radii_px`` with ``offset_radial_px2`` and ``offset_tangential_px2``
    tabulate its radial and tangential mean squares at those radii (linear in between, constant beyond; empty
    where it was not measured); :func:`predict_fix` takes it as the per-LED systematic centroid term in place of
    a constant.
    """

    coefficients_px2: tuple[float, ...]
    r_data_px: float
    powers: tuple[int, ...] = (1, 2, 3)
    floor_px: float = 0.005
    samples: int = 0
    radial_correlation: float = 0.0
    offset_radii_px: tuple[float, ...] = ()
    offset_radial_px2: tuple[float, ...] = ()
    offset_tangential_px2: tuple[float, ...] = ()

    def __post_init__(self) -> None:
        if not self.coefficients_px2 or not all(math.isfinite(v) for v in self.coefficients_px2):
            raise ValueError(f"FrameNoise.coefficients_px2 must be finite numbers, got {self.coefficients_px2!r}")
        if not (math.isfinite(self.r_data_px) and self.r_data_px > 0.0):
            raise ValueError(f"FrameNoise.r_data_px must be a radius > 0, got {self.r_data_px!r}")
        if not (math.isfinite(self.floor_px) and self.floor_px >= 0.0):
            raise ValueError(f"FrameNoise.floor_px must be a standard deviation >= 0, got {self.floor_px!r}")
        if not (math.isfinite(self.radial_correlation) and -1.0 / 3.0 <= self.radial_correlation < 1.0):
            raise ValueError(f"FrameNoise.radial_correlation must be in [-1/3, 1), got {self.radial_correlation!r}")
        table = (self.offset_radii_px, self.offset_radial_px2, self.offset_tangential_px2)
        if len({len(t) for t in table}) != 1 or not all(math.isfinite(v) for t in table for v in t):
            raise ValueError("FrameNoise offsets: radii and radial / tangential mean squares of one length, finite")
        if any(v < 0 for t in table[1:] for v in t) or np.any(np.diff(self.offset_radii_px) <= 0):
            raise ValueError("FrameNoise offsets: mean squares >= 0 at increasing radii")

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready."""
        return {
            **asdict(self),
            "coefficients_px2": list(self.coefficients_px2),
            "powers": list(self.powers),
            "offset_radii_px": list(self.offset_radii_px),
            "offset_radial_px2": list(self.offset_radial_px2),
            "offset_tangential_px2": list(self.offset_tangential_px2),
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> FrameNoise:
        """Inverse of :meth:`to_dict` (files written before the correlation was measured read as 0, before the
        offsets were measured without them)."""
        return cls(
            tuple(float(v) for v in d["coefficients_px2"]),
            float(d["r_data_px"]),
            tuple(int(v) for v in d.get("powers", (1, 2, 3))),
            float(d.get("floor_px", 0.005)),
            int(d.get("samples", 0)),
            float(d.get("radial_correlation", 0.0)),
            tuple(float(v) for v in d.get("offset_radii_px", ())),
            tuple(float(v) for v in d.get("offset_radial_px2", ())),
            tuple(float(v) for v in d.get("offset_tangential_px2", ())),
        )

    def raw_offset_variances(self, r: ArrayLike) -> tuple[_F, _F] | None:
        """The fixed centroid offsets' mean squares ``(o_r, o_t)`` (raw px^2) at raw radii ``r``; None where they
        were not measured."""
        if not self.offset_radii_px:
            return None
        q = np.asarray(r, dtype=float)
        return (
            np.interp(q, self.offset_radii_px, self.offset_radial_px2),
            np.interp(q, self.offset_radii_px, self.offset_tangential_px2),
        )

    def raw_variances(self, r: ArrayLike) -> tuple[_F, _F]:
        """``(p_r, p_t)`` (raw-equivalent px^2) at raw radii ``r``."""
        rho = np.minimum(np.asarray(r, dtype=float), self.r_data_px) / RADIUS_NORM
        c = np.asarray(self.coefficients_px2, dtype=float)
        m = len(self.powers)
        D = np.empty((*rho.shape, m))
        for j, k in enumerate(self.powers):
            D[..., j] = rho ** (2 * k)
        return np.maximum(c[0] + D @ c[1 : 1 + m], 0.0), np.maximum(c[0] + D @ c[1 + m :], 0.0)


@dataclass(frozen=True)
class CalibrationErrors:
    """What a calibration knows of its own errors: its ``workflow`` (:data:`WORKFLOWS`), the covariance of its
    parameter vector ``[c_u, c_v, b_1..b_n, x, y, yaw, tilt_x, tilt_y]`` (``b_k = a_k RADIUS_NORM^(2k-1)``; the
    tilt's rows zero where it was not fitted), and for each mode
    of :data:`MODE_NAMES` the parameter change its fit makes per unit (rad, m) of that mode."""

    workflow: str
    parameter_cov: _F
    modes: dict[str, tuple[float, ...]] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.workflow not in WORKFLOWS:
            raise ValueError(f"workflow must be one of {WORKFLOWS}, got {self.workflow!r}")
        C = np.asarray(self.parameter_cov, dtype=float)
        if C.ndim != 2 or C.shape[0] != C.shape[1] or not np.all(np.isfinite(C)):
            raise ValueError(f"parameter_cov must be a finite square matrix, got shape {C.shape}")
        for name, mode in self.modes.items():
            if len(mode) != C.shape[0] or not all(math.isfinite(v) for v in mode):
                raise ValueError(f"mode {name!r} must hold {C.shape[0]} finite numbers (one per parameter)")

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready."""
        return {
            "workflow": self.workflow,
            "parameter_cov": np.asarray(self.parameter_cov).tolist(),
            "modes": {k: list(v) for k, v in self.modes.items()},
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> CalibrationErrors:
        """Inverse of :meth:`to_dict`."""
        return cls(
            str(d["workflow"]),
            np.asarray(d["parameter_cov"], dtype=float),
            {str(k): tuple(float(x) for x in v) for k, v in d.get("modes", {}).items()},
        )


@dataclass(frozen=True)
class OverheadSystematics:
    """Standard deviations of the systematic sources the calibration does not measure (SI, rad): the mount tilt
    (each of two components), the camera height, each LED's placement on the robot (each horizontal axis) and a
    constant offset of each LED centroid (pixels, each axis)."""

    tilt: float = 0.0
    height_m: float = 0.0
    led_position_m: float = 0.0
    centroid_px: float = 0.0

    def __post_init__(self) -> None:
        for f in fields(self):
            k, v = f.name, getattr(self, f.name)
            if not (math.isfinite(v) and v >= 0.0):
                raise ValueError(f"OverheadSystematics.{k} must be a finite standard deviation >= 0, got {v!r}")

    def to_dict(self) -> dict[str, float]:
        """JSON-ready (angles in rad)."""
        return {
            "tilt_rad": self.tilt,
            "height_m": self.height_m,
            "led_position_m": self.led_position_m,
            "centroid_px": self.centroid_px,
        }


# --------------------------------------------------------------------------------------------- pieces
def _theta(coeffs: _F, r: _F) -> tuple[_F, _F]:
    """theta(r) and d theta / d r of the odd polynomial ``coeffs`` (a1, a3, ... along the last axis, which may
    carry leading axes that broadcast with ``r``)."""
    r2 = r * r
    th = np.zeros_like(r)
    dth = np.zeros_like(r)
    for k in range(coeffs.shape[-1] - 1, -1, -1):
        th = th * r2 + coeffs[..., k]
        dth = dth * r2 + (2 * k + 1) * coeffs[..., k]
    return th * r, dth


def correct_with(
    uv: ArrayLike, center: ArrayLike, coeffs: ArrayLike, yaw: float | ArrayLike = 0.0, tilt: ArrayLike | None = None
) -> _F:
    """The spherical transformation ``r_c = focal_c tan(theta(r))``, ``focal_c = 1 / a1``, of raw pixels (..., 2)
    with explicit parameters, then the rectification of a camera with ``tilt`` (rad; its ``yaw``;
    :func:`uncertainty.overhead.rectify`): the calibrations' ``correct``; ``center`` (..., 2), ``coeffs``
    (..., n), ``yaw`` (...) and ``tilt`` (..., 2) broadcast with the pixels' leading axes (one calibration per
    row)."""
    q = np.asarray(uv, dtype=float)
    c = np.asarray(center, dtype=float)
    a = np.asarray(coeffs, dtype=float)
    d = q - c
    r = np.hypot(d[..., 0], d[..., 1])
    th, _ = _theta(a, r)
    with np.errstate(invalid="ignore", divide="ignore"):
        ratio = np.where(r > 1e-9, np.tan(th) / (a[..., 0] * np.maximum(r, 1e-12)), 1.0)
    out = c + d * ratio[..., None]
    if tilt is None or not np.any(tilt):
        return out
    return rectify(out, c, 1.0 / a[..., 0], yaw, tilt)


def frame_cov(calib: Any, noise: FrameNoise, uv: ArrayLike) -> _F:
    """``C_frame`` of each LED centroid (..., 2, 2), corrected px^2, at raw pixels ``uv`` (..., 2) of the
    calibrated camera ``calib`` (its ``center``, ``theta_coeffs``, and for a tilted camera the rectification's
    Jacobian) (:class:`FrameNoise`)."""
    q = np.asarray(uv, dtype=float)
    a = np.asarray(calib.theta_coeffs, dtype=float)
    d = q - np.asarray(calib.center, dtype=float)
    r = np.hypot(d[..., 0], d[..., 1])
    th, dth = _theta(a, r)
    f = 1.0 / a[0]
    g_r = f * dth / np.cos(th) ** 2
    with np.errstate(invalid="ignore", divide="ignore"):
        g_t = np.where(r > 1e-9, f * np.tan(th) / np.maximum(r, 1e-12), 1.0)
    p_r, p_t = noise.raw_variances(r)
    vr = np.maximum(g_r * g_r * p_r, noise.floor_px**2)
    vt = np.maximum(g_t * g_t * p_t, noise.floor_px**2)
    out = _radial_cov(d, r, vr, vt)
    if not any(calib.tilt):
        return out
    c = np.asarray(calib.center, dtype=float)
    J = rectify_jacobian(c + d * g_t[..., None], c, f, calib.yaw, calib.tilt)  # at the radially corrected pixels
    return J @ out @ np.swapaxes(J, -1, -2)


def _radial_cov(d: _F, r: _F, var_r: _F, var_t: _F) -> _F:
    """The covariance (..., 2, 2) ``R diag(var_r, var_t) R^T`` of a point at ``d`` (..., 2) from the image centre
    (``r`` its length), ``R`` its radial and tangential directions (u along the radius at the centre)."""
    with np.errstate(invalid="ignore", divide="ignore"):
        cu = np.where(r > 1e-9, d[..., 0] / np.maximum(r, 1e-12), 1.0)
        su = np.where(r > 1e-9, d[..., 1] / np.maximum(r, 1e-12), 0.0)
    out = np.empty((*d.shape[:-1], 2, 2))
    out[..., 0, 0] = var_r * cu * cu + var_t * su * su
    out[..., 1, 1] = var_r * su * su + var_t * cu * cu
    out[..., 0, 1] = out[..., 1, 0] = (var_r - var_t) * cu * su
    return out


def refitted(calib: Any, errors: CalibrationErrors, mode: str, amount: float) -> Any:
    """``calib`` as its own fit would have come out with ``amount`` (rad, m) of systematic ``mode``
    (:data:`MODE_NAMES`) in the world: the parameter change :attr:`CalibrationErrors.modes` records per unit,
    applied (``calib`` itself where the mode is not recorded). ``calib`` is an ``OverheadCalibration``."""
    refit = errors.modes.get(mode)
    if refit is None:
        return calib
    center, a, xy, yaw, tilt = _unpack(
        _vector(calib) + amount * np.asarray(refit, dtype=float), len(calib.theta_coeffs)
    )
    return replace(
        calib,
        center=(float(center[0]), float(center[1])),
        theta_coeffs=tuple(float(v) for v in a),
        focal_c=1.0 / float(a[0]),
        position=(xy[0], xy[1], float(calib.position[2])),
        yaw=yaw,
        tilt=tilt,
    )


def _vector(calib: Any) -> _F:
    """The calibration's parameter vector ``[c_u, c_v, b_1..b_n, x, y, yaw, tilt_x, tilt_y]``
    (:func:`uncertainty.overhead.parameter_names`)."""
    a = np.asarray(calib.theta_coeffs, dtype=float)
    b = a * RADIUS_NORM ** (2 * np.arange(len(a)) + 1)
    return np.concatenate(
        [
            np.asarray(calib.center, dtype=float),
            b,
            np.asarray(calib.position[:2], dtype=float),
            [float(calib.yaw)],
            np.asarray(calib.tilt, dtype=float),
        ]
    )


def _unpack(p: _F, n: int) -> tuple[_F, _F, tuple[float, float], float, tuple[float, float]]:
    a = p[2 : 2 + n] / RADIUS_NORM ** (2 * np.arange(n) + 1)
    return p[:2], a, (float(p[2 + n]), float(p[3 + n])), float(p[4 + n]), (float(p[5 + n]), float(p[6 + n]))


# --------------------------------------------------------------------------------------------- prediction
@dataclass(frozen=True)
class FixPrediction:
    """Two-level predicted overhead fixes of N poses (:func:`predict_fix`): ``mean`` (N, 3) the pose the model
    reports, ``cov`` = ``cov_frame`` + ``cov_sys`` (N, 3, 3), NaN where not ``valid``; ``frame_shared`` the part
    of ``cov_frame`` that the LEDs' correlated radial errors add to the chain's LED-by-LED propagation (zero
    when uncorrelated; the LED pipeline adds it to the chain's covariance at the measured LEDs); ``reason``
    codes of :data:`uncertainty.overhead.REASONS`; ``n_diagonals``; ``area95_cm2`` of ``cov``; ``sources`` the
    systematic covariance of each source (name -> (N, 3, 3)), for reports."""

    mean: _F
    cov: _F
    cov_frame: _F
    cov_sys: _F
    frame_shared: _F
    valid: NDArray[np.bool_]
    reason: NDArray[np.int8]
    n_diagonals: NDArray[np.int8]
    area95_cm2: _F
    sources: dict[str, _F]

    def reason_text(self, i: int) -> str:
        """The reason of pose ``i`` in words."""
        return REASONS[int(self.reason[i])]


def predict_fix(
    calib: PolynomialCamera,
    noise: FrameNoise,
    errors: CalibrationErrors | None,
    poses: ArrayLike,
    leds: LedLayoutLike,
    systematics: OverheadSystematics = OverheadSystematics(),
    visible: ArrayLike | None = None,
    *,
    variance_factor: float = 1.0,
) -> FixPrediction:
    """The overhead fix of N robot ``poses`` (N, 3) before any image: its pose, ``C_frame``, ``C_sys`` and
    total covariance (module docstring).

    ``calib`` the calibrated camera (``OverheadCalibration`` or its ``FastCalibration`` twin), ``noise`` its
    per-frame model, ``errors`` its fit's own uncertainty and workflow (None: no calibration or mode terms),
    ``leds`` the robot's NOMINAL LED layout, ``systematics`` the standard deviations of the other sources,
    ``visible`` (N, 4) as in :func:`uncertainty.overhead.predict_covariance`; ``variance_factor`` scales the
    variances of the drawn sources (tilt, height, LED placement: e.g. 0.973 for normals truncated at 3 sigma).
    """
    P0 = np.asarray(poses, dtype=float).reshape(-1, 3)
    if not np.isfinite(P0).all():
        raise ValueError("poses contain non-finite values")
    n = P0.shape[0]
    L = np.asarray(leds.positions(), dtype=float)
    vis = np.ones((n, 4), dtype=bool) if visible is None else np.broadcast_to(np.asarray(visible, dtype=bool), (n, 4))
    const = _constants(calib, errors)
    raw, usable, valid, reason = led_pixels(calib, P0, L, vis)
    CD = frame_cov(calib, noise, raw)
    # the estimate and every source's central differences (the two ends of its columns), evaluated in one call
    diffs = _Differences(raw, CD, usable, valid, float(leds.height), diagonal_alphas(L), const)
    if errors is not None and const.free_steps.size:
        held = raw[None].repeat(const.free_steps.size, axis=0)  # the LEDs' raw pixels held
        diffs.add("calibration", held, held, const.free_steps, *const.free_ends)
    modes = [] if errors is None else [m for m in MODE_NAMES if m in const.mode_ends and _sigma(systematics, m) > 0]
    variances = _queue_world_sources(diffs, calib, P0, L, modes, systematics, variance_factor)
    offsets = centroid_offset_cov(calib.center, noise, raw, systematics.centroid_px)
    if offsets is not None:
        diffs.add("centroid", raw + _CENTROID_ENDS, raw - _CENTROID_ENDS, _CENTROID_STEPS)
    if noise.radial_correlation != 0.0:
        outward = _RADIAL_STEP * radial_sd(calib.center, noise, raw, usable) * _LED_MASKS
        diffs.add("radial", raw + outward, raw - outward, _RADIAL_STEPS)
    mean, C_frame, d0, d1, J = diffs.run()
    sources: dict[str, _F] = {}
    if "calibration" in J:
        sources["calibration"] = np.einsum("nia,ab,njb->nij", J["calibration"], const.S_free, J["calibration"])
    for name, var in variances.items():
        sources[name] = np.einsum("nia,a,nja->nij", J[name], var, J[name])
    if offsets is not None:
        sources["centroid"] = np.einsum("nia,nab,njb->nij", J["centroid"], offsets, J["centroid"])
    shared = np.zeros((n, 3, 3))
    if "radial" in J:
        # rho sum_{i != j} g_i g_j^T, g_i the estimate's change when LED i moves outward by its radial sd
        g = J["radial"]
        total = g.sum(axis=-1)
        shared = noise.radial_correlation * (total[:, :, None] * total[:, None, :] - np.einsum("nia,nja->nij", g, g))
        C_frame = C_frame + shared
    C_sys = np.zeros((n, 3, 3))
    for C in sources.values():
        C_sys += C
    C_sys = 0.5 * (C_sys + np.swapaxes(C_sys, -1, -2))
    cov = C_frame + C_sys
    area = np.full(n, np.nan)
    if valid.any():
        area[valid] = area95(cov[valid]) * _CM2_PER_M2
    if not valid.all():
        for arr in (mean, cov, C_frame, C_sys, shared, *sources.values()):
            arr[~valid] = np.nan
    return FixPrediction(
        mean, cov, C_frame, C_sys, shared, valid, reason, (d0.view(np.int8) + d1.view(np.int8)), area, sources
    )


def centroid_offset_cov(center: ArrayLike, noise: FrameNoise, raw: _F, declared_px: float) -> _F | None:
    """The covariance (n, 8, 8) of the LEDs' fixed centroid offsets (raw px^2, block-diagonal over the four LEDs
    at raw pixels ``raw`` (n, 4, 2), the order of their (u, v)): measured on the characterisation frames where
    ``noise`` has them (:meth:`FrameNoise.raw_offset_variances`, radial and tangential), else ``declared_px``^2
    per axis (the scenario's ``centroid_offset_px``); None when neither is there."""
    d = raw - np.asarray(center, dtype=float)
    r = np.hypot(d[..., 0], d[..., 1])
    measured = noise.raw_offset_variances(r)
    if measured is None and declared_px <= 0.0:
        return None
    n = raw.shape[0]
    out = np.zeros((n, 8, 8))
    if measured is None:
        out[:, np.arange(8), np.arange(8)] = declared_px**2
        return out
    per_led = _radial_cov(d, r, *measured)
    for i in range(4):
        out[:, 2 * i : 2 * i + 2, 2 * i : 2 * i + 2] = per_led[:, i]
    return out


def radial_sd(center: ArrayLike, noise: FrameNoise, raw: _F, usable: NDArray[np.bool_]) -> _F:
    """Each LED's radial standard deviation as an outward pixel vector (n, 4, 2) (:class:`FrameNoise`, raw px)
    at raw pixels ``raw`` (n, 4, 2), 0 for LEDs the fix does not use (``usable`` (n, 4)): the directions and
    sizes of the LEDs' correlated radial errors (``radial_correlation``)."""
    d = raw - np.asarray(center, dtype=float)
    r = np.hypot(d[..., 0], d[..., 1])
    with np.errstate(invalid="ignore", divide="ignore"):
        unit = np.where(r[..., None] > 1e-9, d / np.maximum(r, 1e-12)[..., None], 0.0)
    p_r, _ = noise.raw_variances(r)
    return np.sqrt(p_r)[..., None] * unit * usable[..., None]


class _Camera(NamedTuple):
    """The fields of a calibration :func:`predict_fix` reads (what :func:`_vector` packs), as a hashable key."""

    center: tuple[float, ...]
    theta_coeffs: tuple[float, ...]
    position: tuple[float, ...]
    yaw: float
    tilt: tuple[float, ...]


class _Fit(NamedTuple):
    """The fields of :class:`CalibrationErrors` :func:`predict_fix` reads, as a hashable key."""

    shape: tuple[int, ...]
    parameter_cov: bytes
    modes: tuple[tuple[str, tuple[float, ...]], ...]


@dataclass(frozen=True, eq=False)
class _Constants:
    """What :func:`predict_fix` reads of a calibration and of its fit's errors, computed once for them
    (:func:`_constants`): the parameter vector ``p0`` (:func:`_vector`), the camera height ``z``, the number of
    theta coefficients ``nt``; the central differences of the calibration's own error: a step for each parameter
    the fit has a variance for (``free_steps``, 1e-4 of its sd) and the parameter vectors at their ends
    (``free_ends`` (2, k, p): ``p0 + step e_k``, ``p0 - step e_k``), the covariance ``S_free`` of those
    parameters; for each mode of :attr:`CalibrationErrors.modes` the parameter vectors its refit gives at
    +-:data:`_MODE_STEP` (``mode_ends`` name -> (2, p))."""

    p0: _F
    nt: int
    z: float
    free_steps: _F
    free_ends: _F
    S_free: _F
    mode_ends: dict[str, _F]


def _constants(calib: PolynomialCamera, errors: CalibrationErrors | None) -> _Constants:
    """:class:`_Constants` of ``calib`` and ``errors``, cached by the values they are computed from (the
    calibration's centre, theta coefficients, position, yaw and tilt; the errors' parameter covariance and modes):
    an ``OverheadCalibration`` and its ``FastCalibration`` twin share them, and neither an object's identity nor
    a later change to its arrays can hand one calibration another's."""
    cam = _Camera(
        tuple(calib.center), tuple(calib.theta_coeffs), tuple(calib.position), float(calib.yaw), tuple(calib.tilt)
    )
    if errors is None:
        return _constants_of(cam, None)
    S = np.asarray(errors.parameter_cov, dtype=float)
    modes = tuple((name, tuple(float(v) for v in refit)) for name, refit in sorted(errors.modes.items()))
    return _constants_of(cam, _Fit(S.shape, S.tobytes(), modes))


@lru_cache(maxsize=32)
def _constants_of(cam: _Camera, fit: _Fit | None) -> _Constants:
    """:class:`_Constants` computed (:func:`_constants`)."""
    p0 = _vector(cam)
    p0.flags.writeable = False
    none = np.zeros((2, 0, p0.size))
    if fit is None:
        return _Constants(p0, len(cam.theta_coeffs), float(cam.position[2]), np.zeros(0), none, np.zeros((0, 0)), {})
    S = np.frombuffer(fit.parameter_cov, dtype=float).reshape(fit.shape)
    if S.shape != (p0.size, p0.size):
        raise ValueError(f"parameter_cov is {S.shape}, the calibration has {p0.size} parameters")
    free = np.flatnonzero(np.diag(S) > 0)
    steps = 1e-4 * np.sqrt(S[free, free])
    e = np.zeros((free.size, p0.size))
    e[np.arange(free.size), free] = steps
    mode_ends = {
        name: np.stack([p0 + sgn * _MODE_STEP * np.asarray(refit) for sgn in (1.0, -1.0)]) for name, refit in fit.modes
    }
    out = _Constants(
        p0,
        len(cam.theta_coeffs),
        float(cam.position[2]),
        steps,
        np.stack([p0 + e, p0 - e]),
        S[np.ix_(free, free)],
        mode_ends,
    )
    for a in (out.free_steps, out.free_ends, out.S_free, *mode_ends.values()):
        a.flags.writeable = False
    return out


_MODE_STEP = 1e-4
"""Central-difference step of the modes (rad of tilt, m of height)."""
_MODE_STEPS = np.array([_MODE_STEP])
_PLACEMENT_STEPS = np.full(8, 1e-5)
"""Steps (m) of the LEDs' placement, each LED along the robot's x and y."""
_CENTROID_STEPS = np.full(8, 1e-4)
"""Steps (raw px) of the LEDs' centroid offsets, each LED along u and v."""
_CENTROID_ENDS = np.zeros((8, 1, 4, 2))
_CENTROID_ENDS[np.arange(8), 0, np.arange(8) // 2, np.arange(8) % 2] = _CENTROID_STEPS
"""The centroid differences' pixel offsets (column 2 i + axis moves LED i along u or v)."""
_RADIAL_STEP = 1e-3
"""Step of the LEDs' shared radial error, in radial standard deviations."""
_RADIAL_STEPS = np.full(4, _RADIAL_STEP)
_LED_MASKS = np.eye(4).reshape(4, 1, 4, 1)
"""Column i of a per-LED difference moves LED i only."""
for _a in (_MODE_STEPS, _PLACEMENT_STEPS, _CENTROID_STEPS, _CENTROID_ENDS, _RADIAL_STEPS, _LED_MASKS):
    _a.flags.writeable = False


def _mode_worlds(world: _F, position: tuple[float, float, float], name: str) -> tuple[_F, _F]:
    """The LEDs' world positions (n, 4, 3) as a camera with +-:data:`_MODE_STEP` of mode ``name`` would image
    them were it the calibrated one: tilted (:func:`uncertainty.overhead.untilt`), or higher (a camera dz higher
    sees the LEDs as points dz lower)."""
    ends = []
    for sgn in (1.0, -1.0):
        step = sgn * _MODE_STEP
        if name == "height":
            ends.append(world - np.array([0.0, 0.0, step]))
        else:
            ends.append(untilt(world, position, (step, 0.0) if name == "tilt_x" else (0.0, step)))
    return ends[0], ends[1]


def _placement_worlds(world: _F, poses: _F) -> _F:
    """The LEDs' world positions (16, n, 4, 3) with one LED moved by +-1e-5 m along the robot's x or y: LED i,
    axis, sign at ``(2 i + axis) 2 + (0 for +, 1 for -)``."""
    c, s = np.cos(poses[:, 2]), np.sin(poses[:, 2])
    axes = np.stack([np.stack([c, s, 0 * c], -1), np.stack([-s, c, 0 * c], -1)])  # the robot's x and y in the world
    step = np.array([1.0, -1.0]) * _PLACEMENT_STEPS[0]
    moves = step[None, :, None, None] * axes[:, None]  # (axis, sign, n, 3)
    out = np.repeat(world[None], 16, axis=0).reshape(4, 2, 2, *world.shape)
    for i in range(4):
        out[i, :, :, :, i] += moves
    return out.reshape(16, *world.shape)


def _sigma(systematics: OverheadSystematics, mode: str) -> float:
    """The standard deviation of ``mode`` (:data:`MODE_NAMES`) in ``systematics``."""
    return systematics.height_m if mode == "height" else systematics.tilt


def _queue_world_sources(
    diffs: _Differences,
    calib: PolynomialCamera,
    poses: _F,
    L: _F,
    modes: list[str],
    systematics: OverheadSystematics,
    variance_factor: float,
) -> dict[str, _F]:
    """Queue the sources that move the LEDs in the world -- the ``modes`` (each with the refit of the calibration's
    fit, :attr:`_Constants.mode_ends`) and the LEDs' placement on the robot -- their world ends projected in one
    call (:func:`_seen`); returns each one's variances (``variance_factor`` times the squared sd)."""
    placement = systematics.led_position_m > 0.0
    if not (modes or placement):
        return {}
    world = led_world(poses, L)
    worlds = [w for name in modes for w in _mode_worlds(world, calib.position, name)]
    if placement:
        worlds.extend(_placement_worlds(world, poses))
    moved = _seen(calib, worlds, diffs.usable, diffs.raw)
    variances: dict[str, _F] = {}
    for k, name in enumerate(modes):
        ends = diffs.const.mode_ends[name]
        diffs.add(name, moved[2 * k : 2 * k + 1], moved[2 * k + 1 : 2 * k + 2], _MODE_STEPS, ends[:1], ends[1:])
        sigma = _sigma(systematics, name)
        variances[name] = np.array([sigma * sigma * variance_factor])
    if placement:
        shifted = moved[2 * len(modes) :]
        diffs.add("led_placement", shifted[0::2], shifted[1::2], _PLACEMENT_STEPS)
        variances["led_placement"] = np.full(8, systematics.led_position_m**2 * variance_factor)
    return variances


class _Differences:
    """The estimate of eq. 3-8, 20-23 of n poses (their raw pixels ``raw``, the fix's ``CD``, ``usable``,
    ``valid``) and its central differences with respect to the raw pixels and the calibration's parameter vector:
    :meth:`add` queues a source's columns by their two ends (raw pixels (k, n, 4, 2), parameter vectors (k, p),
    default the calibration's), :meth:`run` evaluates the estimate and every end in one vectorised call of the
    chain (one calibration per row)."""

    def __init__(
        self,
        raw: _F,
        CD: _F,
        usable: NDArray[np.bool_],
        valid: NDArray[np.bool_],
        h: float,
        alphas: _F,
        const: _Constants,
    ) -> None:
        self.raw, self.CD, self.usable, self.valid, self.h, self.alphas, self.const = (
            raw,
            CD,
            usable,
            valid,
            h,
            alphas,
            const,
        )
        self.names: list[str] = []
        self.raw_ends: tuple[list[_F], list[_F]] = ([], [])
        self.p_ends: tuple[list[_F], list[_F]] = ([], [])
        self.steps: list[_F] = []

    def add(
        self, name: str, plus: _F, minus: _F, steps: _F, p_plus: _F | None = None, p_minus: _F | None = None
    ) -> None:
        """Queue source ``name``'s columns: their ends' raw pixels ``plus``, ``minus`` (k, n, 4, 2), parameter
        vectors ``p_plus``, ``p_minus`` (k, p) (default the calibration's) and ``steps`` (k,)."""
        held = self.const.p0[None].repeat(len(steps), axis=0)
        self.names.append(name)
        for ends, value in zip(self.raw_ends, (plus, minus), strict=True):
            ends.append(value)
        for ends, p in zip(self.p_ends, (p_plus, p_minus), strict=True):
            ends.append(held if p is None else p)
        self.steps.append(steps)

    def run(self) -> tuple[_F, _F, NDArray[np.bool_], NDArray[np.bool_], dict[str, _F]]:
        """The estimate (n, 3), its covariance (n, 3, 3), the diagonals it used ((n,), (n,)) and each source's
        derivatives (n, 3, k) in the order of its columns, the heading's differences wrapped."""
        n, nt, z = self.raw.shape[0], self.const.nt, self.const.z
        raw = np.concatenate([self.raw[None], *self.raw_ends[0], *self.raw_ends[1]])
        P = np.repeat(np.concatenate([self.const.p0[None], *self.p_ends[0], *self.p_ends[1]]), n, axis=0)
        rows = raw.shape[0]
        a = P[:, 2 : 2 + nt] / RADIUS_NORM ** (2 * np.arange(nt) + 1)
        center = P[:, :2]
        uvc = correct_with(
            raw.reshape(rows * n, 4, 2),
            center[:, None, :],
            a[:, None, :],
            P[:, 4 + nt, None],
            P[:, None, 5 + nt : 7 + nt],
        )
        mean, cov, d0, d1 = chain_estimate(
            uvc,
            self.CD[None].repeat(rows, axis=0).reshape(rows * n, 4, 2, 2),
            self.usable[None].repeat(rows, axis=0).reshape(rows * n, 4),
            self.valid[None].repeat(rows, axis=0).reshape(rows * n),
            (z - self.h) * a[:, 0],
            center,
            self.alphas,
            (P[:, 2 + nt], P[:, 3 + nt], z),
            P[:, 4 + nt],
        )
        ends = mean.reshape(rows, n, 3)
        k = (rows - 1) // 2
        d = ends[1 : 1 + k] - ends[1 + k :]
        d[..., 2] = (d[..., 2] + np.pi) % (2.0 * np.pi) - np.pi
        if k:
            d /= 2.0 * np.concatenate(self.steps)[:, None, None]
        J, at = {}, 0
        for name, steps in zip(self.names, self.steps, strict=True):
            J[name] = d[at : at + len(steps)].transpose(1, 2, 0).copy()
            at += len(steps)
        return ends[0], cov[:n], d0[:n], d1[:n], J


def _seen(calib: Any, worlds: list[_F], usable: NDArray[np.bool_], raw: _F) -> _F:
    """The raw pixels (k, n, 4, 2) of k sets of LED world positions (n, 4, 3) through ``calib``, in one
    projection; the fix's unusable LEDs keep their pixels ``raw``, and none is NaN."""
    moved = np.asarray(calib.project_world(np.stack(worlds)), dtype=float)
    return np.nan_to_num(np.where(usable[None, ..., None], moved, raw))
