"""ArUco + IPPE, the yardstick of the landmark pipeline: the marker, its detector, its pose, and the swap of a
landmark's sheet for it in the testbed.

ArUco. At the same poses, with the same camera and the same sensor effects (the same seed: the same
illumination field and noise realisation), the target landmark's quad is swapped for an ArUco marker
(``cv2.aruco``, :data:`ARUCO_DICT_NAME` = DICT_4X4_250: 250 ids like our 256, and 6 x 6 modules of 31.7 mm
on the marker, close to our 30 mm code cells; the 6x6 family would have 23.8 mm modules, 2.5 px at 5 m).
"Same outer size": the marker is printed on the same A4 sheet (210 x 297 mm) with the same 10 mm white quiet
zone, so its black square has the side of our outer frame's width, 190 mm (the largest square that
fits), centred where our landmark's centre is. Our landmark is parked below the floor while the ArUco
frame is rendered and put back after. Detection: ``cv2.aruco.ArucoDetector`` with
``cornerRefinementMethod = CORNER_REFINE_SUBPIX`` (other parameters default) on the grey frame; corner
errors against the black square's corners projected with the true pinhole model; pose from
``cv2.solvePnP(SOLVEPNP_IPPE_SQUARE)`` on the four corners (known intrinsics, no distortion) and the
scenario's landmark pose (like ours, 0.1 mm behind the sheet), reduced to the robot's planar pose through the
camera mount. Flips / outliers (heading error > :data:`vispos.studies.landmark_eval.FLIP_DEG`) are counted
separately for both methods.
A second ArUco variant (``aruco_w1``) runs on the same frames with ``relativeCornerRefinmentWinSize`` = 1.0
instead of the default 0.3: the default limits the cornerSubPix half-window to 0.3 module (2.5 px at 2 m),
and its corners come out pulled about 0.3 px into the square (measured at 2 m on supersample-8 renders: max
0.26-0.37 px, against 0.12-0.23 px with 1.0); the goal is checked against the default, the variant is shown
so that the comparison does not rest on a weak setting.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator

import cv2
import numpy as np

from sim.landmarks import sheet_points_world
from sim.placement import robot_behind_camera
from sim.scenario.model import Landmark
from sim.testbed import Testbed
from sim.world import LANDMARK_PX_PER_M, Quad, quad_frame
from uncertainty.onboard_camera import CameraMount
from vision.landmark.generator import linear_to_srgb8, pixel_coverage, srgb_to_linear
from vision.landmark.layout import DEFAULT_LAYOUT, LandmarkLayout
from vision.pinhole import PinholeIntrinsics

__all__ = [
    "ARUCO_DICT",
    "ARUCO_DICT_NAME",
    "ARUCO_WIDE_WINDOW",
    "ArucoStandIn",
    "aruco_corners_world",
    "aruco_detector",
    "aruco_robot_pose",
    "aruco_side",
    "aruco_texture",
]

ARUCO_DICT = cv2.aruco.DICT_4X4_250
ARUCO_DICT_NAME = "DICT_4X4_250"
ARUCO_WIDE_WINDOW = 1.0  # the second ArUco variant: cornerSubPix window of a whole module
ARUCO_MODULES = 6  # 4 x 4 data bits + a one-module black border on each side


def aruco_side(layout: LandmarkLayout = DEFAULT_LAYOUT) -> float:
    """Side (m) of the ArUco marker's black square: our outer frame's width (190 mm on A4)."""
    return layout.outer_frame_size[0]


def aruco_texture(
    marker_id: int,
    px_per_m: float = LANDMARK_PX_PER_M,
    layout: LandmarkLayout = DEFAULT_LAYOUT,
    dictionary: int = ARUCO_DICT,
) -> np.ndarray:
    """(H, W, 3) uint8 sRGB image of an A4 sheet (``layout``'s sheet size) with the ArUco marker ``marker_id``:
    black square of side :func:`aruco_side`, centred, on white paper; the same black and white as our
    landmark (``layout.black_srgb``, ``white_srgb``), edges anti-aliased by exact area coverage in linear
    light (like :func:`vision.landmark.generator.render_landmark`)."""
    d = cv2.aruco.getPredefinedDictionary(dictionary)
    bits = cv2.aruco.generateImageMarker(d, int(marker_id), ARUCO_MODULES, borderBits=1)
    black = (bits < 128).astype(float)
    sw, sh = layout.sheet_size
    W, H = max(1, round(sw * px_per_m)), max(1, round(sh * px_per_m))
    side = aruco_side(layout)
    edges = np.linspace(0.0, side, ARUCO_MODULES + 1)
    ey, ex = (sh - side) / 2 + edges, (sw - side) / 2 + edges
    cov = pixel_coverage(H, H / sh, ey[:-1], ey[1:]) @ black @ pixel_coverage(W, W / sw, ex[:-1], ex[1:]).T
    k = float(np.mean(layout.black_srgb)), float(np.mean(layout.white_srgb))
    grey = linear_to_srgb8(cov * srgb_to_linear(k[0]) + (1.0 - cov) * srgb_to_linear(k[1]))
    return np.repeat(grey[:, :, None], 3, axis=2)


def aruco_corners_world(quad_corners: np.ndarray, layout: LandmarkLayout = DEFAULT_LAYOUT) -> np.ndarray:
    """World corners (4, 3) TL, TR, BR, BL (ArUco's order, sheet upright) of the marker's black square on a
    sheet whose world corners are ``quad_corners``."""
    side = aruco_side(layout)
    sw, sh = layout.sheet_size
    x0, y0 = (sw - side) / 2, (sh - side) / 2
    sheet = np.array([[x0, y0], [x0 + side, y0], [x0 + side, y0 + side], [x0, y0 + side]])
    return sheet_points_world(quad_corners, layout.sheet_to_inner(sheet), layout)


def aruco_detector(dictionary: int = ARUCO_DICT, relative_window: float | None = None) -> cv2.aruco.ArucoDetector:
    """``cv2.aruco.ArucoDetector`` with CORNER_REFINE_SUBPIX, other parameters default; ``relative_window``
    sets ``relativeCornerRefinmentWinSize`` (OpenCV's spelling; default 0.3: the cornerSubPix half-window is
    min(cornerRefinementWinSize = 5, 0.3 x the module size in pixels))."""
    params = cv2.aruco.DetectorParameters()
    params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
    if relative_window is not None:
        params.relativeCornerRefinmentWinSize = float(relative_window)
    return cv2.aruco.ArucoDetector(cv2.aruco.getPredefinedDictionary(dictionary), params)


def aruco_robot_pose(
    corners_px: np.ndarray, K: PinholeIntrinsics, lm: Landmark, mount: CameraMount, side: float
) -> np.ndarray | None:
    """Planar robot pose from the marker's four corners: ``cv2.solvePnP(SOLVEPNP_IPPE_SQUARE)`` gives the
    camera in the marker frame (x right, y up, z the normal), the landmark pose places it in the world; the
    heading is that of the optical axis minus the mount yaw, the centre the camera minus the mount offset."""
    h = side / 2.0
    obj = np.array([[-h, h, 0.0], [h, h, 0.0], [h, -h, 0.0], [-h, -h, 0.0]])
    ok, rvec, tvec = cv2.solvePnP(
        obj,
        np.asarray(corners_px, dtype=np.float64).reshape(4, 1, 2),
        K.matrix,
        np.zeros(5),
        flags=cv2.SOLVEPNP_IPPE_SQUARE,
    )
    if not ok:
        return None
    R_cm, _ = cv2.Rodrigues(rvec)
    R_wm = quad_frame(lm.normal)
    z_w = R_wm @ R_cm.T[:, 2]  # the optical axis in the world
    c_w = np.asarray(lm.position, dtype=float) + R_wm @ (-R_cm.T @ tvec.reshape(3))
    return robot_behind_camera(c_w[:2], np.arctan2(z_w[1], z_w[0]) - mount.yaw, mount)


class ArucoStandIn:
    """ArUco sheets that stand in for the landmarks of a testbed: one textured quad per landmark (same size,
    place and orientation as the landmark's quad), parked below the floor until :meth:`shown`."""

    def __init__(self, testbed: Testbed, layout: LandmarkLayout = DEFAULT_LAYOUT, dictionary: int = ARUCO_DICT):
        self.testbed = testbed
        self.layout = layout
        self.dictionary = dictionary
        self.n_ids = int(cv2.aruco.getPredefinedDictionary(dictionary).bytesList.shape[0])
        self.quads: dict[int, Quad] = {}

    def marker_id(self, landmark_id: int) -> int:
        """The ArUco id standing in for ``landmark_id`` (the same number when the dictionary has it)."""
        return int(landmark_id) % self.n_ids

    def _quad(self, landmark_id: int) -> Quad:
        if landmark_id not in self.quads:
            world = self.testbed.world
            lm = self.testbed.scenario.landmark(landmark_id)
            ours = world.landmark_quads[landmark_id]
            pos, _ = world.body_pose(ours.body)
            mid = self.marker_id(landmark_id)
            quad = world.add_quad(
                aruco_texture(mid, LANDMARK_PX_PER_M, self.layout, self.dictionary),
                f"aruco_{self.dictionary}_{mid}",
                np.asarray(pos),
                quad_frame(lm.normal),
                lm.size,
            )
            world.park(quad.body)
            self.quads[landmark_id] = quad
        return self.quads[landmark_id]

    @contextlib.contextmanager
    def shown(self, landmark_id: int) -> Iterator[Quad]:
        """Within the block, the ArUco sheet hangs where landmark ``landmark_id``'s sheet was (which is parked)."""
        world = self.testbed.world
        marker = self._quad(landmark_id)
        ours = world.landmark_quads[landmark_id].body
        pos, orn = world.body_pose(ours)
        world.park(ours)
        world.set_body_pose(marker.body, pos, orn)
        try:
            yield marker
        finally:
            world.park(marker.body)
            world.set_body_pose(ours, pos, orn)

    def close(self) -> None:
        """Remove the ArUco quads from the world."""
        for quad in self.quads.values():
            self.testbed.world.remove(quad.body)
        self.quads.clear()

    def __enter__(self) -> ArucoStandIn:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
