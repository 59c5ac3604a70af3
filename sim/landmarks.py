"""Ground truth of the coded landmarks' INNER frame (paper section 2.2) in the testbed.

The world's landmark quads (:mod:`sim.world`) carry the whole sheet as their texture, so their corners
are the SHEET corners. The detection pipeline measures the corners of the green rectangle bounded by the
inner edges of the black frame (:meth:`vision.landmark.layout.LandmarkLayout.inner_corners`); these
helpers place those corners in the world from the sheet corners and the layout, and project them with
the pinhole model of a robot's on-board camera, for comparison with what the pipeline finds.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from sim.frames import onboard_pose
from vision.landmark.layout import DEFAULT_LAYOUT, LandmarkLayout

if TYPE_CHECKING:  # sim.testbed and sim.render import PyBullet
    from sim.render import Layers
    from sim.testbed import Testbed

__all__ = ["inner_frame_corners_px", "inner_frame_corners_world", "sheet_points_world", "sheet_visible_fraction"]


def sheet_points_world(
    quad_corners: np.ndarray, points_inner: np.ndarray, layout: LandmarkLayout = DEFAULT_LAYOUT
) -> np.ndarray:
    """World positions (..., 3) of points (..., 2) given in the layout's inner-frame system (metres, x right,
    y down, origin at the inner frame's top-left corner) on a sheet whose world corners are
    ``quad_corners`` (4, 3), TL, TR, BR, BL as seen from the front.

    The sheet is a parallelogram (a rectangle in the world): a point at sheet coordinates (x, y) lies at
    TL + x / sheet_width (TR - TL) + y / sheet_height (BL - TL).
    """
    q = np.asarray(quad_corners, dtype=float)
    if q.shape != (4, 3):
        raise ValueError(f"quad_corners must have shape (4, 3) (TL, TR, BR, BL), got {q.shape}")
    xy = layout.inner_to_sheet(points_inner)
    fx = xy[..., 0:1] / layout.sheet_width
    fy = xy[..., 1:2] / layout.sheet_height
    return q[0] + fx * (q[1] - q[0]) + fy * (q[3] - q[0])


def inner_frame_corners_world(quad_corners: np.ndarray, layout: LandmarkLayout = DEFAULT_LAYOUT) -> np.ndarray:
    """World positions (4, 3) of the inner-frame corners TL, TR, BR, BL of a landmark sheet whose world
    corners are ``quad_corners`` (4, 3) (``sim.world.Quad.corners``)."""
    return sheet_points_world(quad_corners, layout.inner_corners(), layout)


def inner_frame_corners_px(
    testbed: Testbed, robot: str, landmark_id: int, layout: LandmarkLayout = DEFAULT_LAYOUT
) -> np.ndarray:
    """Pixels (4, 2) of the inner-frame corners TL, TR, BR, BL of landmark ``landmark_id`` in the current
    on-board view of ``robot`` (the true pinhole model; NaN for a corner behind the camera)."""
    from sim.testbed import onboard_intrinsics

    rb = testbed.world.robots[robot]
    R_wc, t_wc = onboard_pose(rb.spec.camera, rb.pose)
    corners_w = inner_frame_corners_world(testbed.world.landmark_quads[landmark_id].corners, layout)
    K = onboard_intrinsics(testbed.scenario, robot)
    return K.project((corners_w - t_wc) @ R_wc)


def sheet_visible_fraction(testbed: Testbed, robot: str, landmark_id: int, layers: Layers) -> float:
    """Fraction (0..1) of landmark ``landmark_id``'s sheet that an on-board render ``layers`` of ``robot``
    shows: its segmentation pixels over the area of the projected sheet quadrilateral (0 when a corner is
    behind the camera). Below 1 the sheet is partly occluded (e.g. by a wall end) or partly outside the
    image; ``QuadTruth.visible`` only says that some of it is seen."""
    from sim.groundtruth import seen_pixels
    from sim.testbed import onboard_intrinsics

    rb = testbed.world.robots[robot]
    R_wc, t_wc = onboard_pose(rb.spec.camera, rb.pose)
    quad = testbed.world.landmark_quads[landmark_id]
    uv = onboard_intrinsics(testbed.scenario, robot).project((quad.corners - t_wc) @ R_wc)
    if not np.all(np.isfinite(uv)):
        return 0.0
    x, y = uv[:, 0], uv[:, 1]
    area = 0.5 * abs(float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1))))
    if area <= 0.0:
        return 0.0
    return min(1.0, seen_pixels(layers, quad.body) / area)
