"""The landmark evaluation (vispos.studies.landmark_eval), its ArUco stand-in and ``vispos bench landmark``.

Rendered with the default scenario's robot "labmate" (640x480, supersample 2, sensor effects on, fixed seeds).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import TYPE_CHECKING

import cv2
import numpy as np
import pybullet as p
import pytest

from sim.frames import onboard_pose
from sim.placement import line_of_sight
from sim.scenario import load_scenario
from sim.sensor import CleanFrame, apply_sensor
from sim.testbed import onboard_intrinsics
from uncertainty.landmark import facing_heading
from uncertainty.onboard_camera import CameraMount
from vision.landmark.layout import DEFAULT_LAYOUT
from vispos import cli
from vispos.studies.aruco import (
    ArucoStandIn,
    aruco_corners_world,
    aruco_detector,
    aruco_robot_pose,
    aruco_side,
    aruco_texture,
)
from vispos.studies.landmark_eval import (
    COMPARISON_COLUMNS,
    EVAL_COLUMNS,
    METHODS,
    camera_placed_pose,
    comparison_rows,
    eval_rows,
    run_trials,
    sample_poses,
    summary,
)

pytestmark = pytest.mark.slow

if TYPE_CHECKING:  # imported by name, pytest would try to collect the class
    from sim.testbed import Testbed

SCENARIO = load_scenario(None)
ROBOT = SCENARIO.robot()
CAM = ROBOT.camera
K = onboard_intrinsics(SCENARIO, ROBOT.name)
MOUNT = CameraMount.of(CAM)
BENCH_KEYS = {
    "pipeline_ms",
    "aruco_detect_ms",
    "ours_over_aruco",
    "corner_err_px_ours",
    "corner_err_px_aruco",
    "map_poses_per_s",
}


@pytest.fixture(scope="module")
def testbed(lab_testbed):
    return lab_testbed


def test_poses_put_the_camera_on_the_drawn_point_facing_the_landmark() -> None:
    samples = sample_poses(SCENARIO, ROBOT, 40, np.random.default_rng(3))
    d = np.array([s.distance_m for s in samples])
    assert np.all((d >= 1.0) & (d <= 5.0)) and np.all(np.abs([s.angle_deg for s in samples]) <= 60.0)
    assert np.histogram(d, [1, 2, 3, 4, 5])[0].tolist() == [10, 10, 10, 10]  # stratified by distance
    for s in samples[:10]:
        lm = SCENARIO.landmark(s.landmark)
        pose = np.asarray(s.pose)
        _, t_wc = onboard_pose(CAM, pose)
        off = t_wc[:2] - np.asarray(lm.position[:2])
        assert abs(np.hypot(*off) - s.distance_m) < 1e-9
        bearing = np.arctan2(off[1], off[0]) - lm.normal
        assert abs(np.degrees(np.arctan2(np.sin(bearing), np.cos(bearing))) - s.angle_deg) < 1e-6
        # without the turn, the pose is what facing_heading (and Testbed.facing) gives at that robot centre
        straight = camera_placed_pose(t_wc[:2], lm, MOUNT)
        assert abs(facing_heading(straight[None, :2], lm.pose, MOUNT)[0] - straight[2]) < 1e-9
        turn = np.degrees(np.arctan2(np.sin(pose[2] - straight[2]), np.cos(pose[2] - straight[2])))
        assert abs(turn - s.jitter_deg) < 1e-6


def test_line_of_sight_is_cut_by_the_partition() -> None:
    lm = SCENARIO.landmark(17)  # on the south wall at x = 9.5, partition at x = 8.5
    assert line_of_sight(SCENARIO, np.array([9.5, 2.5]), lm)
    assert not line_of_sight(SCENARIO, np.array([6.0, 2.0]), lm)
    # with a clearance the camera may be that far to either side of the sight line: walking from a camera
    # position the partition hides (a closed-loop run's) across the line to the sheet, the first clear position
    # is refused with 15 cm of clearance, and 20 cm further on it is accepted
    blocked = np.array([7.674, 4.361])
    assert not line_of_sight(SCENARIO, blocked, lm)
    d = np.asarray(lm.position[:2]) - blocked
    across = np.array([-d[1], d[0]]) / np.hypot(*d)  # away from the partition
    steps = [blocked + 0.01 * k * across for k in range(1, 100)]
    first = next(p for p in steps if line_of_sight(SCENARIO, p, lm))
    assert not line_of_sight(SCENARIO, first, lm, clearance=0.15)
    assert line_of_sight(SCENARIO, first + 0.20 * across, lm, clearance=0.15)
    with pytest.raises(ValueError):
        line_of_sight(SCENARIO, np.array([9.5, 2.5]), lm, clearance=-0.1)


def test_small_evaluation_reads_the_right_ids(testbed: Testbed) -> None:
    home = testbed.world.robots[ROBOT.name].pose.copy()
    quad = testbed.world.landmark_quads[3].body
    before = p.getBasePositionAndOrientation(quad, physicsClientId=testbed.world.client)
    n_bodies = p.getNumBodies(physicsClientId=testbed.world.client)
    samples = sample_poses(SCENARIO, ROBOT, 4, np.random.default_rng(11), dist_range=(1.0, 4.0), strata=2)
    trials = run_trials(testbed, samples, ROBOT.name, time_repeats=1)
    assert len(trials) == 4
    assert all(t.ours.id_errors == 0 and t.aruco.id_errors == 0 for t in trials)
    assert all(t.eligible for t in trials)
    assert all(t.ours.detected and t.aruco.detected for t in trials)
    for t in trials:
        assert max(t.ours.corner_err_px) < 0.6
        assert t.ours.error_xy_m is not None and np.asarray(t.ours.cov).shape == (3, 3)
        assert t.predicted_area95_cm2 > 0 and t.predicted_sigma_theta_deg > 0
    # the world is as it was: robot pose, landmark quads back in place, no ArUco quads left
    np.testing.assert_allclose(testbed.world.robots[ROBOT.name].pose, home)
    assert p.getBasePositionAndOrientation(quad, physicsClientId=testbed.world.client) == before
    assert p.getNumBodies(physicsClientId=testbed.world.client) == n_bodies
    json.dumps([t.to_dict() for t in trials])
    for by in ("distance", "angle"):
        rows = eval_rows(trials, by)
        assert all(len(r) == len(EVAL_COLUMNS) for r in rows) and rows[-1][0] == "all"
        assert rows[-1][4] == 0 and rows[-1][3] == 100.0
    comp = comparison_rows(trials)
    assert all(len(r) == len(COMPARISON_COLUMNS) for r in comp)
    occupied = {int(t.distance_m) for t in trials}  # 1 m distance bands with a pose, and "all", per method
    assert len(comp) == len(METHODS) * (len(occupied) + 1)
    # both estimators ran on the same frame: the same id and corners, two poses
    for t in trials:
        assert t.paper.detected and t.paper.corners_px == t.ours.corners_px
        assert t.paper.estimate != t.ours.estimate
    s = summary(trials)
    assert s["goals"]["id_errors_zero"]
    assert [b["band"] for b in s["bands"]] == ["1-2 m", "2-3 m", "3-4 m", "4-5 m"]
    for b in s["bands"]:
        if b["poses"]:
            assert b["ours_below_aruco"] == (b["ours_pos_median_cm"] < b["aruco_pos_median_cm"])
        else:
            assert b["ours_below_aruco"] is None
    in_band = [t for t in trials if 1.2 <= t.distance_m < 3.0]
    rms = 100.0 * np.sqrt(np.mean([t.ours.error_xy_m**2 for t in in_band]))
    assert s["goal_band"]["ours"]["poses"] == len(in_band)
    assert s["goal_band"]["ours"]["position_rms_cm"] == pytest.approx(rms, abs=1e-4)


def test_aruco_texture_is_a_marker_of_the_outer_frame_width() -> None:
    tex = aruco_texture(17, 2000.0)
    assert tex.shape == (594, 420, 3)
    corners, ids, _ = aruco_detector().detectMarkers(cv2.cvtColor(tex, cv2.COLOR_RGB2GRAY))
    assert ids is not None and ids.ravel().tolist() == [17]
    side = aruco_side() * 2000.0
    assert side == pytest.approx(DEFAULT_LAYOUT.outer_frame_size[0] * 2000.0)
    x0, y0 = (420 - side) / 2 - 0.5, (594 - side) / 2 - 0.5  # pixel centres at integers
    want = np.array([[x0, y0], [x0 + side, y0], [x0 + side, y0 + side], [x0, y0 + side]])
    assert np.abs(corners[0].reshape(4, 2) - want).max() < 1.0  # ArUco's own refinement error on a flat image


@pytest.mark.parametrize("landmark,angle_deg", [(3, 0.0), (3, 20.0), (17, -15.0)])
def test_aruco_render_corners_agree_with_projected_truth(testbed: Testbed, landmark: int, angle_deg: float) -> None:
    lm = SCENARIO.landmark(landmark)
    a = lm.normal + np.radians(angle_deg)
    pose = camera_placed_pose(
        np.asarray(lm.position[:2]) + 2.0 * np.array([np.cos(a), np.sin(a)]), lm, MOUNT, np.radians(3.0)
    )
    testbed.place(ROBOT.name, pose)
    with ArucoStandIn(testbed) as stand_in:
        with stand_in.shown(landmark) as marker:
            layers = testbed.onboard_clean(ROBOT.name)
            R_wc, t_wc = onboard_pose(CAM, pose)
            truth = K.project((aruco_corners_world(marker.corners) - t_wc) @ R_wc)
        seen = p.getBasePositionAndOrientation(marker.body, physicsClientId=testbed.world.client)[0]
        assert seen[2] < -10  # parked again after the block
    image = apply_sensor(
        CleanFrame(layers.reflectance, layers.emission), SCENARIO.onboard_sensor, np.random.default_rng(5)
    )
    grey = cv2.cvtColor(image, cv2.COLOR_RGB2GRAY)
    # ArUco's default cornerSubPix window (0.3 module, 2.5 px here) pulls the corners ~0.3 px into the square
    # (see vispos.studies.landmark_eval); with a one-module window they agree with the truth to the renderer's
    # aliasing (measured on these poses: max 0.15-0.38 px; default window 0.16-0.60 px)
    for detector, tol_px in ((aruco_detector(relative_window=1.0), 0.5), (aruco_detector(), 0.7)):
        corners, ids, _ = detector.detectMarkers(grey)
        assert ids is not None and ids.ravel().tolist() == [stand_in.marker_id(landmark)]
        c = corners[0].reshape(4, 2)
        err = np.linalg.norm(c - truth, axis=1)
        assert err.max() < tol_px, f"corner errors {np.round(err, 3)} px"
        assert np.abs((c - truth).mean(axis=0)).max() < 0.15  # no common shift: the sheet is in place
        est = aruco_robot_pose(c, K, lm, MOUNT, aruco_side())
        assert np.hypot(*(est[:2] - pose[:2])) < 0.25
        assert abs(np.arctan2(np.sin(est[2] - pose[2]), np.cos(est[2] - pose[2]))) < np.radians(5.0)


def test_bench_landmark_json(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "deep" / "landmark.json"
    assert cli.main(["bench", "landmark", "--repeats", "1", "--poses", "2", "--json", str(out)]) == 0
    data = json.loads(out.read_text())
    assert set(data) >= BENCH_KEYS
    assert all(isinstance(data[k], int | float) and data[k] > 0 for k in BENCH_KEYS)
    assert data["ours_over_aruco"] == pytest.approx(data["pipeline_ms"] / data["aruco_detect_ms"], rel=1e-2)
    assert data["detected_ours"] == 2 and data["detected_aruco"] == 2
    assert "bench landmark" in capsys.readouterr().out
