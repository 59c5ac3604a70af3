"""planning.actions (sensor-model action providers) and planning.simple (the simple strategy of paper 5.4)."""

import math
from types import SimpleNamespace

import numpy as np
import pytest

from planning.actions import (
    ActionTable,
    band_cost,
    combined_table,
    landmark_table,
    overhead_table,
    providers,
    with_combinations,
)
from planning.graph import area95_cm2, build_action_graph
from planning.path import FreeSpace, straight_path
from planning.simple import SimplePolicy, simple_strategy
from sim.fix_models import LandmarkFixModel, OverheadFixModel
from sim.scenario.model import Landmark
from uncertainty.landmark import facing_heading
from uncertainty.odometry import motion_between
from uncertainty.onboard_camera import CameraMount

ODO = {"k_r": 1e-3, "k_l": 1e-3, "wheel_base": 0.5}


@pytest.fixture(scope="module")
def west(lab):
    return OverheadFixModel.of(lab, "cam_west")


def test_band_cost_first_band_that_fits():
    bands = [SimpleNamespace(upto=1.0, t=2.0), SimpleNamespace(upto=3.0, t=5.0)]
    np.testing.assert_array_equal(
        band_cost(bands, [0.0, 1.0, 1.0001, 3.0, 3.5, np.nan]), [2.0, 2.0, 5.0, 5.0, np.nan, np.nan]
    )
    np.testing.assert_array_equal(band_cost([(2.0, 1.0)], [1.0, 2.5]), [1.0, np.nan])


def test_overhead_table_is_the_model_at_the_path_poses(lab, west):
    # the calibrated field reaches past the room's walls (77 deg): the path leaves the room to leave the field
    path = straight_path((1.0, 3.0), (15.0, 3.0), 0.1)
    robot = lab.robot()
    table = overhead_table(path, "cam_west", west, robot.leds, lab.costs.overhead)
    direct = west(path.poses())
    np.testing.assert_array_equal(table.valid, direct.valid)
    assert table.valid.any() and not table.valid.all()  # the camera's field of view ends on the way
    np.testing.assert_allclose(table.cov[table.valid], direct.cov[direct.valid], rtol=0, atol=0)
    assert table.heading is None and table.action(int(np.argmax(table.valid)))[4] is None
    # cost = the band of the angle off the vertical at LED height, computed independently here
    cx, cy, cz = west.position  # the calibrated camera centre
    ang = np.degrees(np.arctan2(np.hypot(path.points[:, 0] - cx, path.points[:, 1] - cy), cz - robot.leds.height))
    expect = np.where(ang <= 30, 2.0, np.where(ang <= 60, 3.0, 5.0))
    np.testing.assert_array_equal(table.cost_s[table.valid], expect[table.valid])
    np.testing.assert_allclose(table.detail, ang, atol=1e-9)
    # LEDs hidden from the camera make the action impossible where fewer than 3 remain
    vis = np.ones((len(path), 4), dtype=bool)
    vis[:20, :2] = False
    hidden = overhead_table(path, "cam_west", west, robot.leds, lab.costs.overhead, vis)
    assert not hidden.valid[:20].any()
    np.testing.assert_array_equal(hidden.valid[20:], table.valid[20:])


def _landmark(x, y, normal_deg, lid=5, z=0.5):
    return Landmark(lid, (x, y, z), math.radians(normal_deg), (0.210, 0.297))


def _lm_table(lab, path, lm, line_of_sight=None):
    cam = lab.robot().camera
    return landmark_table(
        path, lm, CameraMount.of(cam), LandmarkFixModel.of(lab, lm), lab.costs.landmark, line_of_sight
    )


def test_landmark_table_faces_the_landmark_and_matches_the_model(lab):
    cam = lab.robot().camera
    lm = _landmark(6.0, 0.0, 90.0)  # on the south wall, facing +y
    path = straight_path((1.0, 2.0), (11.0, 2.0), 0.1)
    table = _lm_table(lab, path, lm)
    mount = CameraMount.of(cam)
    heading = facing_heading(path.points, lm.pose, mount)
    np.testing.assert_allclose(table.heading, heading)
    direct = LandmarkFixModel.of(lab, lm)(np.column_stack([path.points, heading]))
    # valid = the model's validity where the cost table has a band (<= 6 m of camera distance)
    np.testing.assert_array_equal(table.valid, direct.valid & (table.detail <= 6.0))
    assert 0 < table.valid.sum() < len(path)  # too oblique at the ends of the path
    np.testing.assert_allclose(table.cov[table.valid], direct.cov[table.valid])
    i = int(np.flatnonzero(table.valid)[len(np.flatnonzero(table.valid)) // 2])
    typ, aid, _, cost, psi, p, retry = table.action(i)
    assert (p, retry) == (1.0, 0.0)  # a table without success rates: the action never fails
    assert (typ, aid) == ("landmark", 5) and psi == pytest.approx(heading[i])
    # the camera's distance to the landmark centre (the paper's l) sets the cost band
    c, s = math.cos(psi), math.sin(psi)
    mx, my = cam.position[:2]
    cam_xy = path.points[i] + np.array([c * mx - s * my, s * mx + c * my])
    dist = float(np.hypot(*(cam_xy - lm.pose[:2])))
    assert table.detail[i] == pytest.approx(dist)
    assert cost == (1.0 if dist <= 2.0 else 2.0 if dist <= 4.0 else 3.0)


def test_landmark_occluded_by_an_obstacle_of_a_synthetic_free_space(lab):
    cam = lab.robot().camera
    lm = _landmark(6.0, 0.0, 90.0)
    box = np.array([[4.8, 0.6], [5.6, 0.6], [5.6, 1.2], [4.8, 1.2]])
    space = FreeSpace((12.0, 6.0), (box,), ("box",))
    target = lm.pose[:2] + 0.01 * np.array([0.0, 1.0])  # just in front of the sheet

    def sight(xy, landmark):
        return space.segment_clearance(xy, np.broadcast_to(target, xy.shape)) > 0.0

    path = straight_path((1.0, 2.0), (11.0, 2.0), 0.1)
    free = _lm_table(lab, path, lm)
    hid = _lm_table(lab, path, lm, line_of_sight=sight)
    # a sample is lost exactly where the segment camera -> landmark crosses the box
    c, s = np.cos(free.heading), np.sin(free.heading)
    cam_xy = path.points + np.column_stack([c * cam.position[0], s * cam.position[0]])
    crosses = space.segment_clearance(cam_xy, np.broadcast_to(target, cam_xy.shape)) == 0.0
    np.testing.assert_array_equal(hid.valid, free.valid & ~crosses)
    assert (free.valid & crosses).sum() >= 3 and hid.valid.sum() >= 3


def test_combined_node_is_the_information_merge(lab, west):
    robot = lab.robot()
    path = straight_path((1.5, 3.0), (3.5, 3.0), 0.1)
    oh = overhead_table(path, "cam_west", west, robot.leds, lab.costs.overhead)
    lm = _lm_table(lab, path, _landmark(0.0, 3.0, 0.0))
    both = combined_table(oh, lm)
    assert both.type == "overhead+landmark" and both.aid == ("cam_west", 5)
    ok = oh.valid & lm.valid
    assert ok.sum() >= 5
    np.testing.assert_array_equal(both.valid, ok)
    for i in np.flatnonzero(ok):
        info = np.linalg.inv(oh.cov[i]) + np.linalg.inv(lm.cov[i])
        np.testing.assert_allclose(both.cov[i], np.linalg.inv(info), rtol=1e-6, atol=1e-12)
        assert both.cost_s[i] == oh.cost_s[i] + lm.cost_s[i] and both.heading[i] == lm.heading[i]
        assert area95_cm2(both.cov[i]) < min(area95_cm2(oh.cov[i]), area95_cm2(lm.cov[i]))
    assert len(with_combinations([oh, lm])) == 3


def test_providers_feed_the_graph_builder(lab, west):
    robot = lab.robot()
    path = straight_path((1.5, 3.0), (3.5, 3.0), 0.1)
    oh = overhead_table(path, "cam_west", west, robot.leds, lab.costs.overhead)
    lm = _lm_table(lab, path, _landmark(0.0, 3.0, 0.0))
    tables = with_combinations([oh, lm])
    g = build_action_graph(path, ODO, providers(tables), 1e-4 * np.eye(3), 500.0, turn_cost_per_rad=0.5)
    acts = [n for n in g.nodes if n.has_action]
    assert len(acts) == sum(int(t.valid.sum()) for t in tables)
    for n in acts:
        i = round(n.s_m / (path.s[1] - path.s[0]))
        t = next(t for t in tables if t.type == n.type)
        np.testing.assert_allclose(n.cov, t.cov[i])
        if n.type == "overhead":
            assert n.cost_s == t.cost_s[i] and n.pose[2] == pytest.approx(path.headings[i])
        else:  # facing the landmark behind: about pi of extra turning there and back, 0.5 s/rad
            assert n.cost_s == pytest.approx(t.cost_s[i] + 0.5 * 2 * abs(math.remainder(t.heading[i], 2 * math.pi)))


# ------------------------------------------------------------------------------------------ simple strategy


def _table(n, valid, cov, cost, kind="overhead", aid="cam", heading=None):
    valid = np.broadcast_to(np.asarray(valid, dtype=bool), (n,)).copy()
    covs = np.where(valid[:, None, None], np.broadcast_to(cov, (n, 3, 3)), np.nan)
    return ActionTable(
        kind,
        aid,
        valid,
        covs,
        np.where(valid, cost, np.nan),
        None if heading is None else np.full(n, heading),
        np.zeros(n),
    )


def test_simple_strategy_acts_when_the_area_passes_the_threshold():
    path = straight_path((0.0, 0.0), (6.0, 0.0), 0.1)
    n = len(path)
    fix = np.diag([1e-4, 1e-4, 1e-4])
    c0 = 1e-4 * np.eye(3)
    res = simple_strategy(path, ODO, [_table(n, True, fix, 2.0)], c0, 500.0)
    # replay by hand: propagate, act where the arriving area exceeds 500
    C, acted = c0.copy(), []
    poses = path.poses()
    for i in range(1, n):
        F, Q = motion_between(poses[i - 1], poses[i], (1e-3, 1e-3), 0.5)
        C = F @ C @ F.T + Q
        if area95_cm2(C) > 500.0:
            acted.append(i)
            C = np.linalg.inv(np.linalg.inv(C) + np.linalg.inv(fix))
    assert [a["sample"] for a in res.attempts] == acted and len(acted) >= 2
    assert res.cost_s == 2.0 * len(acted) and all(a["ok"] for a in res.attempts)
    # with the threshold = C_max, the area passes C_max at every sample it acts
    assert res.exceeded and not res.ok and res.max_area95_cm2 > 500.0
    arrivals: dict = {}
    for s, a in res.profile:
        arrivals.setdefault(round(s, 9), a)  # the first entry at a sample: on arrival
    assert all(arrivals[round(path.s[i], 9)] > 500.0 for i in acted)
    # a lower threshold keeps it under C_max here, at no lower cost
    low = simple_strategy(path, ODO, [_table(n, True, fix, 2.0)], c0, 500.0, threshold_cm2=400.0)
    assert low.ok and low.max_area95_cm2 <= 500.0 and low.cost_s >= res.cost_s


def test_simple_strategy_failed_requests_cost_time_and_keep_the_covariance():
    path = straight_path((0.0, 0.0), (4.0, 0.0), 0.1)
    n = len(path)
    valid = path.s >= 2.5  # no camera before s = 2.5 m
    res = simple_strategy(path, ODO, [_table(n, valid, 1e-4 * np.eye(3), 3.0)], 1e-4 * np.eye(3), 500.0)
    failed = [a for a in res.attempts if not a["ok"]]
    assert failed and all(a["s_m"] < 2.5 for a in failed)
    assert [a["sample"] for a in failed] == list(range(failed[0]["sample"], failed[0]["sample"] + len(failed)))
    assert res.cost_s == pytest.approx(3.0 * len(res.attempts))  # a failed request costs the largest band
    assert res.stats["failed_attempts"] == len(failed)
    first_ok = next(a for a in res.attempts if a["ok"])
    assert first_ok["s_m"] >= 2.5 - 1e-9
    # a landmark in view is preferred over the cameras; turning to it costs turn_cost_per_rad
    lm = _table(n, True, 1e-3 * np.eye(3), 1.0, kind="landmark", aid=7, heading=math.pi / 2)
    pol = SimplePolicy.of([_table(n, True, 1e-4 * np.eye(3), 3.0), lm], 500.0, turn_cost_per_rad=0.5)
    d = pol.decide(10, np.eye(3) * 1e-2, 0.0)
    assert (d.type, d.aid) == ("landmark", 7) and d.cost_s == pytest.approx(1.0 + 0.5 * math.pi)
    assert pol.decide(10, np.eye(3) * 1e-6, 0.0) is None
