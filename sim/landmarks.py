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

__all__ = [
    "inner_frame_corners_px",
    "inner_frame_corners_world",
    "sheet_points_world",
    "sheet_visible_fraction",
    "turn_sheet",
]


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


def turn_sheet(
    image: np.ndarray, corners_px: np.ndarray, quarter_turns: int, layout: LandmarkLayout = DEFAULT_LAYOUT
) -> np.ndarray:
    """The frame ``image`` with a landmark sheet turned by ``quarter_turns`` x 90 deg in its own plane about its
    centre (2: hung upside down, 1 or 3: sideways), for frames a pipeline must read as such or refuse.

    The image inside the turned sheet's outline (the outer frame, its quiet zone and, turned sideways, 5 cm more
    paper, enough to cover the sheet as it was) is replaced by itself mapped through ``H R H^-1`` (``H`` the inner
    frame's plane-to-image homography from the sheet's true inner-frame corners ``corners_px`` (4, 2), TL, TR, BR,
    BL, :func:`inner_frame_corners_px`; ``R`` the turn)."""
    import cv2

    inner = layout.inner_corners()
    H = cv2.getPerspectiveTransform(inner.astype(np.float32), np.asarray(corners_px, dtype=np.float32))
    c = inner.mean(axis=0)
    cos, sin = [(1.0, 0.0), (0.0, 1.0), (-1.0, 0.0), (0.0, -1.0)][quarter_turns % 4]
    R = np.array(
        [[cos, -sin, c[0] - cos * c[0] + sin * c[1]], [sin, cos, c[1] - sin * c[0] - cos * c[1]], [0.0, 0.0, 1.0]]
    )
    turned = cv2.warpPerspective(
        image, H @ R @ np.linalg.inv(H), (image.shape[1], image.shape[0]), flags=cv2.INTER_LINEAR
    )
    pad = layout.frame_band + layout.margin + (0.05 if quarter_turns % 2 else 0.0)
    box = np.array(
        [[-pad, -pad], [inner[1, 0] + pad, -pad], [inner[1, 0] + pad, inner[2, 1] + pad], [-pad, inner[2, 1] + pad]]
    )
    box = box @ R[:2, :2].T + R[:2, 2]
    outline = cv2.perspectiveTransform(box[None].astype(np.float32), H.astype(np.float32))[0]
    mask = np.zeros(image.shape[:2], np.uint8)
    cv2.fillConvexPoly(mask, np.rint(outline).astype(np.int32), 1)
    return np.where(mask[..., None] > 0, turned, image)
