"""Pinhole camera intrinsics (the on-board camera of paper section 2.2).

Pixel convention (OpenCV): u right, v down, pixel (row i, col j) centre at (u, v) = (j, i).
Camera frame: x right, y down, z along the optical axis.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class PinholeIntrinsics:
    """Image size (pixels), focal lengths and principal point (pixels)."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float

    @classmethod
    def from_ccd(
        cls,
        resolution: tuple[int, int],
        ccd_size: tuple[float, float],
        focal: float,
        principal_offset_px: tuple[float, float] = (0.0, 0.0),
    ) -> PinholeIntrinsics:
        """Intrinsics of a CCD of ``ccd_size`` (m) with ``resolution`` pixels behind a lens of ``focal``
        (m); the principal point is at the CCD centre ((W - 1) / 2, (H - 1) / 2) plus the offset."""
        w, h = resolution
        return cls(
            w,
            h,
            focal * w / ccd_size[0],
            focal * h / ccd_size[1],
            (w - 1) / 2.0 + principal_offset_px[0],
            (h - 1) / 2.0 + principal_offset_px[1],
        )

    @property
    def matrix(self) -> np.ndarray:
        """The 3x3 camera matrix K."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    def project(self, points: np.ndarray) -> np.ndarray:
        """Pixels (..., 2) of camera-frame points (..., 3); NaN for points not in front of the camera."""
        p = np.asarray(points, dtype=float)
        z = np.where(p[..., 2] > 0, p[..., 2], np.nan)
        return np.stack([self.fx * p[..., 0] / z + self.cx, self.fy * p[..., 1] / z + self.cy], axis=-1)

    def unproject(self, uv: np.ndarray) -> np.ndarray:
        """Camera-frame rays (..., 3) with z = 1 through pixels (..., 2)."""
        q = np.asarray(uv, dtype=float)
        x = (q[..., 0] - self.cx) / self.fx
        y = (q[..., 1] - self.cy) / self.fy
        return np.stack([x, y, np.ones_like(x)], axis=-1)

    def crop(self, u0: int, v0: int, width: int, height: int) -> PinholeIntrinsics:
        """Intrinsics of the sub-window whose top-left pixel is (u0, v0) (a region of interest)."""
        return PinholeIntrinsics(width, height, self.fx, self.fy, self.cx - u0, self.cy - v0)
