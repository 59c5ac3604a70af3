"""Ground truth that comes with every rendered frame.

Overhead frames: each LED's image position through the TRUE lens and whether the camera sees it
(segmentation of the supersampled render). On-board frames: each landmark sheet's corner image
positions (TL, TR, BR, BL as seen from the front) and whether the sheet is in view.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from sim.render import Layers
from vision.pinhole import PinholeIntrinsics


@dataclass(frozen=True)
class LedTruth:
    """One LED: image position (pixels of the whole image), visibility and seen area (pixels)."""

    robot: str
    index: int
    u: float
    v: float
    visible: bool
    pixels: float

    def to_dict(self) -> dict:
        """JSON-ready record (u, v are null when the LED is outside the field of view)."""
        d = asdict(self)
        for key in ("u", "v"):
            d[key] = None if not np.isfinite(d[key]) else round(float(d[key]), 4)
        d["pixels"] = round(float(d["pixels"]), 3)
        return d


@dataclass(frozen=True)
class QuadTruth:
    """A landmark sheet in an on-board frame: corner pixels and visibility."""

    id: int
    corners_px: np.ndarray
    visible: bool
    pixels: float

    def to_dict(self) -> dict:
        """JSON-ready record."""
        return {
            "id": self.id,
            "corners_px": np.round(self.corners_px, 4).tolist(),
            "visible": self.visible,
            "pixels": round(float(self.pixels), 3),
        }


def seen_pixels(layers: Layers, seg_id: int) -> float:
    """Area (output pixels) of the segmentation id ``seg_id`` in a supersampled render."""
    return float(np.count_nonzero(layers.seg == seg_id)) / layers.supersample**2


def to_camera(points_w: np.ndarray, R_wc: np.ndarray, t_wc: np.ndarray) -> np.ndarray:
    """World points (..., 3) in the camera frame."""
    return (np.asarray(points_w, dtype=float) - t_wc) @ R_wc


def quad_truth(
    quad_id: int,
    corners_w: np.ndarray,
    seg_id: int,
    K: PinholeIntrinsics,
    R_wc: np.ndarray,
    t_wc: np.ndarray,
    layers: Layers,
) -> QuadTruth:
    """Corner pixels of a quad; visible when all corners are in front and inside the image and the
    sheet covers pixels of the render."""
    corners = K.project(to_camera(corners_w, R_wc, t_wc))
    inside = bool(
        np.all(np.isfinite(corners))
        and np.all(corners >= -0.5)
        and np.all(corners[:, 0] <= K.width - 0.5)
        and np.all(corners[:, 1] <= K.height - 0.5)
    )
    pixels = seen_pixels(layers, seg_id)
    return QuadTruth(quad_id, corners, inside and pixels > 0, pixels)
