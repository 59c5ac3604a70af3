"""`vispos detect leds` on LED pairs made outside the project's renderer: each LED's image drawn by OpenCV where the
shipped calibration projects it, then judged against the robot pose the pair was made for.

An LED is a spherical diffuser: its image is the projection of the circle on which the camera's lines of sight
graze it (32 points, through the shipped calibration's ``project_world``), filled 4 x 4 supersampled, averaged to
pixels and blurred by a Gaussian of 0.6 px; it is bright (its core clipped at 255, as the lab's LEDs are) over a
background of smoothly uneven light (a random 40 x 30 field, blurred and scaled up), both frames with Gaussian noise
of 2 grey levels. The lens is then exactly the calibrated one, and what the pipeline measures is its own: the
clusters, their centres, the pattern and the pose with its covariance, which must hold the truth.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import cv2
import numpy as np
import pytest

from sim.scenario import load_scenario
from uncertainty.overhead import led_world
from vision.overhead.calibration import OverheadCalibration, default_calibration
from vispos import cli

SCENARIO = load_scenario(None)
ROBOT = SCENARIO.robots[0]
SUPERSAMPLE = 4
BLUR_PX = 0.6
NOISE = 2.0
D2_999 = 16.27
"""The 99.9 % quantile of chi-square with 3 degrees of freedom."""


def _pose_off_axis(calib: OverheadCalibration, off_axis_deg: float, azimuth_deg: float, heading: float) -> np.ndarray:
    """The robot pose whose LED plane centre is ``off_axis_deg`` off the camera's vertical, towards ``azimuth_deg``."""
    height = float(np.mean(np.asarray(ROBOT.leds.positions())[:, 2]))
    reach = (calib.position[2] - height) * math.tan(math.radians(off_axis_deg))
    a = math.radians(azimuth_deg)
    return np.array([calib.position[0] + reach * math.cos(a), calib.position[1] + reach * math.sin(a), heading])


def _pair(calib: OverheadCalibration, pose: np.ndarray, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """The LEDs-on and LEDs-off frames (uint8 grey) of the robot at ``pose``, made as the module docstring says."""
    rng = np.random.default_rng(seed)
    width, height = calib.image_size
    field = rng.uniform(40.0, 140.0, (height // 16, width // 16)).astype(np.float32)
    light = cv2.resize(cv2.GaussianBlur(field, (0, 0), 2.0), (width, height), interpolation=cv2.INTER_CUBIC)
    s = SUPERSAMPLE
    fine = np.zeros((height * s, width * s), np.float32)
    ring = np.linspace(0.0, 2.0 * math.pi, 32, endpoint=False)
    for centre in led_world(pose[None], np.asarray(ROBOT.leds.positions(), dtype=float))[0]:
        sight = centre - np.asarray(calib.position, dtype=float)
        sight /= np.linalg.norm(sight)
        e1 = np.cross(sight, [0.0, 0.0, 1.0])
        e1 /= np.linalg.norm(e1)
        e2 = np.cross(sight, e1)
        rim = centre + 0.5 * ROBOT.leds.diameter * (np.cos(ring)[:, None] * e1 + np.sin(ring)[:, None] * e2)
        uv = np.asarray(calib.project_world(rim), dtype=float)
        cv2.fillPoly(fine, [np.rint((uv * s + (s - 1) / 2) * 16).astype(np.int32)], 1.0, cv2.LINE_AA, shift=4)
    led = cv2.GaussianBlur(cv2.resize(fine, (width, height), interpolation=cv2.INTER_AREA), (0, 0), BLUR_PX)

    def sensed(image: np.ndarray) -> np.ndarray:
        return np.clip(np.rint(image + rng.normal(0.0, NOISE, image.shape)), 0, 255).astype(np.uint8)

    return sensed(light + 400.0 * led), sensed(light)


CASES = [
    (camera, off_axis, azimuth, heading)
    for camera in ("cam_west", "cam_east")
    for off_axis, azimuth, heading in [(5.0, 30.0, 0.4), (25.0, 200.0, -1.9), (45.0, 100.0, 2.8), (60.0, 300.0, 1.1)]
]


@pytest.mark.parametrize(("camera", "off_axis_deg", "azimuth_deg", "heading"), CASES)
def test_a_pair_drawn_where_the_calibration_projects_the_leds_gives_the_true_pose(
    camera: str,
    off_axis_deg: float,
    azimuth_deg: float,
    heading: float,
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
) -> None:
    calib = default_calibration(SCENARIO.name, camera)
    truth = _pose_off_axis(calib, off_axis_deg, azimuth_deg, heading)
    on, off = _pair(calib, truth, seed=round(100 * off_axis_deg + azimuth_deg))
    files = [tmp_path / "on.png", tmp_path / "off.png"]
    for path, frame in zip(files, (on, off), strict=True):
        cv2.imwrite(str(path), frame)
    prior = truth + np.array([0.04, -0.03, 0.08])  # the truth plus odometry drift within the campaigns' sigma
    argv = ["detect", "leds", *map(str, files), "--camera", camera, "--prior", *map(str, prior)]
    assert cli.main(argv) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["ok"] and sorted(out["leds_matched"]) == [0, 1, 2, 3]
    e = np.asarray(out["pose"]) - truth
    e[2] = math.atan2(math.sin(e[2]), math.cos(e[2]))
    assert float(e @ np.linalg.solve(np.asarray(out["cov"]), e)) < D2_999
