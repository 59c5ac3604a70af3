"""Radial lens mappings r(theta) and the fish-eye camera projection built on them.

The overhead cameras of the paper (section 2.1) have fish-eye lenses; their image is corrected by the
"spherical transformation", which changes only the distance of a point from the image centre. That is
exactly a radial mapping: a ray at angle ``theta`` from the optical axis lands at radius ``r(theta)`` on
the CCD, at the same azimuth. The models are Gazebo's set plus Kannala-Brandt:

- gnomonic (a pinhole): r = f tan(theta)
- stereographic:        r = 2 f tan(theta / 2)
- equidistant:          r = f theta
- equisolid:            r = 2 f sin(theta / 2)
- orthographic:         r = f sin(theta)
- kannala_brandt:       r = f theta_d, theta_d = theta (1 + k1 theta^2 + k2 theta^4 + k3 theta^6 + k4 theta^8)

Pure NumPy; lengths in metres on the CCD (``focal`` in metres), pixels only in :class:`FisheyeProjection`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

MODELS = ("equidistant", "equisolid", "stereographic", "orthographic", "gnomonic", "kannala_brandt")


@dataclass(frozen=True)
class RadialLens:
    """A radial mapping ``r(theta)``, valid for ``0 <= theta <= fov / 2``."""

    model: str
    focal: float
    fov: float
    k: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        if self.model not in MODELS:
            raise ValueError(f"lens model {self.model!r} is not one of {', '.join(MODELS)}")
        if not self.focal > 0:
            raise ValueError(f"lens focal length must be > 0, got {self.focal}")
        if not 0 < self.fov < 2 * np.pi:
            raise ValueError(f"lens field of view must be in (0, 2 pi) rad, got {self.fov}")
        if self.model == "gnomonic" and self.fov >= np.pi:
            raise ValueError("a gnomonic lens needs a field of view below 180 deg")
        theta = np.linspace(0.0, self.max_theta, 512)
        if np.any(self.dradius(theta) <= 0):
            raise ValueError(
                f"{self.model} lens mapping is not increasing within its field of view "
                f"(k = {self.k}); the image would fold over"
            )

    @property
    def max_theta(self) -> float:
        """The largest angle off the optical axis that the lens images (rad)."""
        return self.fov / 2.0

    def radius(self, theta: np.ndarray) -> np.ndarray:
        """Image radius (m on the CCD) of a ray at ``theta`` rad off the optical axis."""
        t = np.asarray(theta, dtype=float)
        f = self.focal
        match self.model:
            case "gnomonic":
                return f * np.tan(t)
            case "stereographic":
                return 2.0 * f * np.tan(t / 2.0)
            case "equidistant":
                return f * t
            case "equisolid":
                return 2.0 * f * np.sin(t / 2.0)
            case "orthographic":
                return f * np.sin(t)
        t2 = t * t
        k1, k2, k3, k4 = self.k
        return f * t * (1.0 + t2 * (k1 + t2 * (k2 + t2 * (k3 + t2 * k4))))

    def dradius(self, theta: np.ndarray) -> np.ndarray:
        """Derivative dr/dtheta (m per rad)."""
        t = np.asarray(theta, dtype=float)
        f = self.focal
        match self.model:
            case "gnomonic":
                return f / np.cos(t) ** 2
            case "stereographic":
                return f / np.cos(t / 2.0) ** 2
            case "equidistant":
                return np.full_like(t, f)
            case "equisolid":
                return f * np.cos(t / 2.0)
            case "orthographic":
                return f * np.cos(t)
        t2 = t * t
        k1, k2, k3, k4 = self.k
        return f * (1.0 + t2 * (3 * k1 + t2 * (5 * k2 + t2 * (7 * k3 + t2 * 9 * k4))))

    def theta(self, radius: np.ndarray) -> np.ndarray:
        """Inverse mapping: the angle off the axis of a point at ``radius`` (m) on the CCD.

        Radii beyond the field of view give NaN.
        """
        r = np.asarray(radius, dtype=float)
        x = r / self.focal
        with np.errstate(invalid="ignore"):
            match self.model:
                case "gnomonic":
                    t = np.arctan(x)
                case "stereographic":
                    t = 2.0 * np.arctan(x / 2.0)
                case "equidistant":
                    t = x.copy()
                case "equisolid":
                    t = 2.0 * np.arcsin(np.clip(x / 2.0, -1.0, 1.0))
                    t = np.where(np.abs(x) > 2.0, np.nan, t)
                case "orthographic":
                    t = np.where(np.abs(x) > 1.0, np.nan, np.arcsin(np.clip(x, -1.0, 1.0)))
                case _:
                    t = self._newton_theta(r)
        return np.where((t >= 0) & (t <= self.max_theta + 1e-12), t, np.nan)

    def _newton_theta(self, r: np.ndarray) -> np.ndarray:
        """Kannala-Brandt inverse by safeguarded Newton iterations (the mapping is increasing)."""
        t = np.clip(r / self.focal, 0.0, self.max_theta)
        for _ in range(30):
            step = (self.radius(t) - r) / self.dradius(t)
            t = np.clip(t - step, 0.0, self.max_theta * 1.05)
            if np.all(np.abs(step) < 1e-14):
                break
        return np.where(np.abs(self.radius(t) - r) < 1e-12 * max(1.0, self.focal), t, np.nan)


@dataclass(frozen=True)
class FisheyeProjection:
    """Camera-frame rays <-> pixels through a radial lens (OpenCV camera frame: x right, y down,
    z along the optical axis; pixel (row i, col j) centre at (u, v) = (j, i)).

    ``principal_point`` is in pixels; ``pixel_pitch`` (m per pixel in u and v) converts the CCD radius.
    """

    lens: RadialLens
    resolution: tuple[int, int]
    pixel_pitch: tuple[float, float]
    principal_point: tuple[float, float]

    def project(self, rays: np.ndarray) -> np.ndarray:
        """Pixels (..., 2) of camera-frame directions or points (..., 3); NaN outside the field of view."""
        d = np.asarray(rays, dtype=float)
        rho = np.hypot(d[..., 0], d[..., 1])
        theta = np.arctan2(rho, d[..., 2])
        r = self.lens.radius(np.minimum(theta, self.lens.max_theta))
        inside = theta <= self.lens.max_theta + 1e-12
        with np.errstate(invalid="ignore", divide="ignore"):
            scale = np.where(rho > 0, r / rho, 0.0)
        u = self.principal_point[0] + d[..., 0] * scale / self.pixel_pitch[0]
        v = self.principal_point[1] + d[..., 1] * scale / self.pixel_pitch[1]
        uv = np.stack([u, v], axis=-1)
        return np.where(inside[..., None], uv, np.nan)

    def unproject(self, uv: np.ndarray) -> np.ndarray:
        """Unit camera-frame rays (..., 3) of pixels (..., 2); NaN outside the field of view."""
        p = np.asarray(uv, dtype=float)
        x = (p[..., 0] - self.principal_point[0]) * self.pixel_pitch[0]
        y = (p[..., 1] - self.principal_point[1]) * self.pixel_pitch[1]
        r = np.hypot(x, y)
        theta = self.lens.theta(r)
        with np.errstate(invalid="ignore", divide="ignore"):
            s = np.where(r > 0, np.sin(theta) / r, 0.0)
        return np.stack([x * s, y * s, np.cos(theta)], axis=-1)
