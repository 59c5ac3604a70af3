"""`vispos detect landmark` on frames made outside the project's renderer: the landmark texture warped onto the
image by the homography of its sheet plane (OpenCV only), then judged against the robot pose the frame was made
for.

The camera is the default scenario's on-board camera (intrinsics and mount); a sheet is drawn where a landmark of
the scenario hangs or elsewhere on the same wall, each sheet's window 8 x 8 supersampled, blurred by a Gaussian of
0.5 px (the scenario's optics) and averaged back to pixels, on a plain wall, with the scenario's shot and read
noise. A frame of the scenario's linear camera gives the true pose within its covariance; what the tests change is
one thing a camera or a wall outside the calibration may do.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import cv2
import numpy as np
import pytest

from sim.scenario import load_scenario
from uncertainty.onboard_camera import CameraMount
from uncertainty.sheet import SheetCamera, project_sheet
from vision.landmark.generator import render_landmark
from vision.landmark.layout import DEFAULT_LAYOUT
from vision.pinhole import PinholeIntrinsics
from vispos import cli

SCENARIO = load_scenario(None)
CAM = SCENARIO.robots[0].camera
K = PinholeIntrinsics.from_ccd(CAM.resolution, CAM.ccd_size, CAM.focal)
MOUNT = CameraMount.of(CAM)
SHEET_CAMERA = SheetCamera(K.fx, K.fy, K.cx, K.cy, MOUNT.x, MOUNT.y, MOUNT.z, MOUNT.yaw, MOUNT.pitch)
SUPERSAMPLE = 8
LIGHT = 0.55  # the wall's and the sheet's irradiance: grey levels are this x the texture's
WALL = np.array([0.55, 0.53, 0.49])


def _landmark(landmark_id: int, along_m: float = 0.0) -> list[float]:
    """``[x, y, normal, z]`` of landmark ``landmark_id`` of the scenario, moved ``along_m`` along its wall."""
    lm = SCENARIO.landmark(landmark_id)
    x, y, normal = (float(v) for v in lm.pose)
    return [x - along_m * math.sin(normal), y + along_m * math.cos(normal), normal, float(lm.position[2])]


def _robot_facing(landmark: list[float], distance_m: float, angle_deg: float) -> np.ndarray:
    """The robot pose whose camera is ``distance_m`` from the sheet's centre, ``angle_deg`` off its normal,
    looking at it."""
    n = landmark[2] + math.radians(angle_deg)
    heading = n + math.pi - MOUNT.yaw
    camera_xy = np.array(landmark[:2]) + distance_m * np.array([math.cos(n), math.sin(n)])
    c, s = math.cos(heading), math.sin(heading)
    xy = camera_xy - np.array([c * MOUNT.x - s * MOUNT.y, s * MOUNT.x + c * MOUNT.y])
    return np.array([xy[0], xy[1], math.atan2(math.sin(heading), math.cos(heading))])


def _draw_sheet(image: np.ndarray, landmark_id: int, landmark: list[float], robot: np.ndarray) -> None:
    """Add the sheet of ``landmark_id`` hung at ``landmark`` to the linear ``image`` (H, W, 3) seen from ``robot``:
    its window supersampled, the texture warped by the homography of the sheet's corners, blurred, averaged."""
    w, h = DEFAULT_LAYOUT.sheet_width, DEFAULT_LAYOUT.sheet_height
    corners = np.array([[-w / 2, -h / 2], [w / 2, -h / 2], [w / 2, h / 2], [-w / 2, h / 2]])
    uv = project_sheet(robot, landmark[:3], landmark[3], corners, SHEET_CAMERA)[0]
    s = SUPERSAMPLE
    (x0, y0), (x1, y1) = np.floor(uv.min(axis=0)).astype(int) - 6, np.ceil(uv.max(axis=0)).astype(int) + 7
    x0, y0, x1, y1 = max(x0, 0), max(y0, 0), min(x1, K.width), min(y1, K.height)
    texture = render_landmark(landmark_id, 2.0 * s * K.fx / float(np.linalg.norm(robot[:2] - landmark[:2])))
    th, tw = texture.shape[:2]
    src = np.array([[-0.5, -0.5], [tw - 0.5, -0.5], [tw - 0.5, th - 0.5], [-0.5, th - 0.5]], np.float32)
    dst = ((uv - [x0, y0]) * s + (s - 1) / 2).astype(np.float32)
    H = cv2.getPerspectiveTransform(src, dst)
    size = ((x1 - x0) * s, (y1 - y0) * s)
    sheet = cv2.warpPerspective(texture.astype(np.float32) / 255.0, H, size, flags=cv2.INTER_LINEAR)
    cover = cv2.warpPerspective(np.ones((th, tw), np.float32), H, size, flags=cv2.INTER_LINEAR)[..., None]
    fine = cv2.resize(image[y0:y1, x0:x1], size, interpolation=cv2.INTER_NEAREST) * (1 - cover) + sheet * cover
    fine = cv2.GaussianBlur(fine, (0, 0), SCENARIO.onboard_sensor.blur_sigma_px * s)
    image[y0:y1, x0:x1] = fine.reshape(y1 - y0, s, x1 - x0, s, 3).mean(axis=(1, 3))


def _frame(robot: np.ndarray, sheets: list[tuple[int, list[float]]], wall: np.ndarray = WALL) -> np.ndarray:
    """(H, W, 3) linear light of ``sheets`` (id, where) on a plain ``wall`` (RGB) seen from ``robot``, unnoised."""
    image = np.broadcast_to(wall.astype(np.float32), (K.height, K.width, 3)).copy()
    for landmark_id, where in sheets:
        _draw_sheet(image, landmark_id, where, robot)
    return image


def _sensed(linear: np.ndarray, seed: int = 0) -> np.ndarray:
    """8-bit RGB of a linear frame under the scenario's exposure of the sheet and its shot and read noise."""
    sensor = SCENARIO.onboard_sensor
    signal = linear * LIGHT * 255.0
    noise = np.sqrt(sensor.shot_noise_gain * signal + sensor.read_noise_sigma**2)
    rng = np.random.default_rng(seed)
    return np.clip(np.rint(signal + rng.standard_normal(signal.shape) * noise), 0, 255).astype(np.uint8)


def _detect(image: np.ndarray, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> tuple[int, dict]:
    path = tmp_path / "frame.png"
    cv2.imwrite(str(path), cv2.cvtColor(image, cv2.COLOR_RGB2BGR))
    code = cli.main(["detect", "landmark", str(path)])
    return code, json.loads(capsys.readouterr().out)


def _d2(detection: dict, truth: np.ndarray) -> float:
    e = np.asarray(detection["pose"]) - truth
    e[2] = math.atan2(math.sin(e[2]), math.cos(e[2]))
    return float(e @ np.linalg.solve(np.asarray(detection["cov"]), e))


@pytest.mark.parametrize(("distance_m", "angle_deg"), [(1.5, 20.0), (2.5, -35.0)])
def test_a_frame_of_the_linear_camera_gives_the_true_pose(
    distance_m: float, angle_deg: float, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """The reference: the frames these tests change are located, the truth inside the covariance."""
    robot = _robot_facing(_landmark(3), distance_m, angle_deg)
    code, out = _detect(_sensed(_frame(robot, [(3, _landmark(3))])), tmp_path, capsys)
    assert code == 0 and out["ok"]
    assert _d2(out["detections"][0], robot) < 16.0


@pytest.mark.parametrize(
    ("distance_m", "angle_deg", "seed"), [(3.5, -5.0, 0), (4.0, 0.0, 0), (4.5, 5.0, 0), (5.0, 0.0, 1)]
)
def test_a_far_frame_with_edge_offsets_beyond_the_models_is_right_within_its_covariance(
    distance_m: float, angle_deg: float, seed: int, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """Frames of this maker seen from 3.5-5 m near the sheet's normal: their edges lie 0.05-0.15 px from where the
    renderer's would, beyond the offsets the camera's model declares, and the fix was 13-57 cm (the mirror mode's
    yaw taken from between the two) or 2-3 cm off at squared Mahalanobis distances of 44-125. The offsets the edges'
    mean residuals show join ``cov_sys`` (3.5-4 m), and modes whose order the offsets can swap weigh alike (4.5-5
    m): the truth is within the covariance, or no pose is given."""
    robot = _robot_facing(_landmark(3), distance_m, angle_deg)
    code, out = _detect(_sensed(_frame(robot, [(3, _landmark(3))]), seed), tmp_path, capsys)
    located = [d for d in out["detections"] if d["pose"] is not None]
    assert (code == 0) == bool(located)
    assert all(_d2(d, robot) < 16.27 for d in located), [round(_d2(d, robot), 1) for d in located]


@pytest.mark.parametrize("angle_deg", [-3.0, 3.0])
def test_a_near_frontal_frame_is_inside_its_95_percent_ellipse(
    angle_deg: float, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """A sheet 2.5 m away, 3 deg off its normal, on a wall like the lab's: every edge keeps one sub-pixel phase, and
    this maker's lens blurs before its pixels integrate, so the edges' sampling-phase offsets are about twice the
    calibration's (the renderer blurs after). The fix was 6.5-7.2 cm and 1.3-1.4 deg off with a 4.7 cm^2 ellipse
    (squared Mahalanobis distance 12-15); with the bound of :mod:`vision.landmark.phase_bound` in ``cov_sys`` the
    truth is inside the 95 % ellipse."""
    robot = _robot_facing(_landmark(3), 2.5, angle_deg)
    wall = 0.855 * np.array([1.0, 0.97, 0.92])
    code, out = _detect(_sensed(_frame(robot, [(3, _landmark(3))], wall)), tmp_path, capsys)
    located = [d for d in out["detections"] if d["pose"] is not None]
    assert code == 0 and len(located) == 1
    assert _d2(located[0], robot) < 7.815, round(_d2(located[0], robot), 1)


@pytest.mark.parametrize(
    ("landmark_id", "distance_m", "angle_deg", "grey"),
    [
        (17, 5.2, 20.1, 0.55),
        (3, 5.56, -16.7, 0.55),
        (17, 4.32, -18.0, 0.55),
        (17, 5.2, 20.1, 0.3),
        (17, 4.32, -18.0, 0.3),
        (17, 5.2, 20.1, 1.0),
        (3, 5.56, -16.7, 1.0),
    ],
)
def test_a_far_sheet_on_a_wall_unlike_the_calibrations_is_right_within_its_covariance(
    landmark_id: int,
    distance_m: float,
    angle_deg: float,
    grey: float,
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
) -> None:
    """A sheet 4.3-5.6 m away, its quiet zone 1-1.4 px wide in the image, on a wall darker or brighter than the lab's
    (0.85 of the paper's white against the band's black): the paper's edge pulls the band's outer edges by another
    amount than the calibrated response holds, and on a wall at 0.55 the fix was 3.8-6.4 cm too far at squared
    Mahalanobis distances of 64-114 (on a wall at 0.3, 1.3 m off as the mirror mode). The pull's change, derived
    from the frame's own band profiles, corrects the outer edges: the truth is within the covariance."""
    robot = _robot_facing(_landmark(landmark_id), distance_m, angle_deg)
    wall = grey * np.array([1.0, 0.97, 0.92])
    code, out = _detect(_sensed(_frame(robot, [(landmark_id, _landmark(landmark_id))], wall)), tmp_path, capsys)
    located = [d for d in out["detections"] if d["pose"] is not None]
    assert code == 0 and len(located) == 1
    assert _d2(located[0], robot) < 16.27, round(_d2(located[0], robot), 1)


@pytest.mark.parametrize(("copy_id", "along_m"), [(3, 0.3), (17, -0.3)])
def test_two_sheets_that_disagree_give_no_pose(
    copy_id: int, along_m: float, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """Landmark 3 where the map has it and, 0.3 m along the wall, a copy of it or landmark 17 (whose map place is
    another wall): each alone gives a confident pose, 0.3-1.8 m apart; together neither is given ("inconsistent")."""
    robot = _robot_facing(_landmark(3), 1.5, 0.0)
    image = _sensed(_frame(robot, [(3, _landmark(3)), (copy_id, _landmark(3, along_m))]))
    code, out = _detect(image, tmp_path, capsys)
    assert code == 1 and not out["ok"] and out["reason"] == "inconsistent"
    assert sorted(d["id"] for d in out["detections"]) == sorted([3, copy_id])
    assert all(d["pose"] is None and d["reason"] == "inconsistent" for d in out["detections"])


def test_two_landmarks_that_agree_both_give_their_pose(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """Landmarks 3 and 17 in one frame, each where the map (the lab's, with 17 moved next to 3) has it: both
    located."""
    x, y, _, _ = _landmark(3, 0.3)
    lab = (Path(__file__).parents[1] / "assets" / "scenarios" / "lab.toml").read_text()
    old = "id = 17\nposition = [9.5, 0.0]\nheight = 0.5\nnormal_deg = 90.0"
    assert old in lab
    scenario = tmp_path / "two.toml"
    scenario.write_text(lab.replace(old, f"id = 17\nposition = [{x!r}, {y!r}]\nheight = 0.5\nnormal_deg = 180.0"))
    robot = _robot_facing(_landmark(3), 1.5, 0.0)
    path = tmp_path / "frame.png"
    image = _sensed(_frame(robot, [(3, _landmark(3)), (17, _landmark(3, 0.3))]))
    cv2.imwrite(str(path), cv2.cvtColor(image, cv2.COLOR_RGB2BGR))
    assert cli.main(["detect", "landmark", str(path), "--scenario", str(scenario)]) == 0
    out = json.loads(capsys.readouterr().out)
    assert sorted(d["id"] for d in out["detections"] if d["pose"] is not None) == [3, 17]


@pytest.mark.parametrize("gamma", [1 / 2.2, 0.7])
def test_a_tone_curve_the_camera_model_lacks_gives_no_confident_pose(
    gamma: float, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """The same frame with its grey levels through a power curve (a camera's gamma): the sheet's edges move by a
    fraction of the blur each, inner and outer frame apart (unrefused, 5-7 cm off at 3 m with an ellipse of 12
    cm²). Under the sRGB-like 1/2.2 they no longer fit the sheet: no pose; under 0.7 the offsets the edges' mean
    residuals show and the wall's changed contrast enter the covariance, or no pose."""
    robot = _robot_facing(_landmark(3), 3.0, 20.0)
    linear = _frame(robot, [(3, _landmark(3))])
    code, out = _detect(_sensed(np.clip(linear * LIGHT, 0.0, 1.0) ** gamma / LIGHT), tmp_path, capsys)
    located = [d for d in out["detections"] if d["pose"] is not None]
    assert (code == 0) == bool(located)
    assert all(_d2(d, robot) < 16.27 for d in located)
    assert gamma > 0.5 or not located


@pytest.mark.parametrize(("side", "fraction"), [("bottom", 0.15), ("right", 0.15), ("bottom", 0.05)])
def test_an_occluder_over_the_band_gives_no_pose(
    side: str, fraction: float, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """A dark bar over one side of the sheet (its quiet zone, its band and a part of the green gap) and 2 cm of
    the wall beyond: the frame search takes the bar's edge for the band's (unrefused, 11 cm to 1.2 m off with
    squared Mahalanobis distances of 127-45 000 at 3 m); that side's profile shows no band: "bad_geometry"."""
    robot = _robot_facing(_landmark(3), 3.0, 20.0)
    linear = _frame(robot, [(3, _landmark(3))])
    w, h = DEFAULT_LAYOUT.sheet_width, DEFAULT_LAYOUT.sheet_height
    if side == "bottom":
        a0, a1, b0, b1 = -w / 2 - 0.05, w / 2 + 0.05, h / 2 - fraction * h, h / 2 + 0.02
    else:
        a0, a1, b0, b1 = w / 2 - fraction * w, w / 2 + 0.02, -h / 2 - 0.05, h / 2 + 0.05
    bar = np.array([[a0, b0], [a1, b0], [a1, b1], [a0, b1]])
    uv = project_sheet(robot, _landmark(3)[:3], _landmark(3)[3], bar, SHEET_CAMERA)[0]
    cv2.fillPoly(linear, [np.rint(uv * 16).astype(np.int32)], (0.45, 0.36, 0.33), lineType=cv2.LINE_AA, shift=4)
    code, out = _detect(_sensed(linear), tmp_path, capsys)
    assert code == 1 and out["reason"] == "bad_geometry"
    assert all(d["pose"] is None for d in out["detections"])
