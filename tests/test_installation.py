"""Installations drawn from a scenario's tolerances (sim.scenario.installation): determinism, the documented seed
rule, the spread and truncation of the draws, the true geometry the testbed builds, and ``vispos scenario draw``."""

from __future__ import annotations

import json
import math
import zlib

import numpy as np
import pybullet as p
import pytest
from scipy.stats import chi2

from sim.fisheye import FisheyeCamera
from sim.frames import rot_z
from sim.scenario import (
    Scenario,
    default_scenario_path,
    draw_installation,
    loads_scenario,
    nominal_installation,
)
from sim.scenario.faces import face_of
from sim.scenario.installation import standardised_draws
from sim.world import LANDMARK_STANDOFF, World
from uncertainty.truncated import TRUNCATED_NORMAL_VARIANCE, truncated_normal
from vispos import cli
from vispos.studies.campaign.draws import installation_draws

N_DRAWS = 4000


def _angle(a: np.ndarray, b: np.ndarray) -> float:
    return math.atan2(float(np.linalg.norm(np.cross(a, b))), float(a @ b))


def test_same_seed_and_index_give_the_same_installation(lab: Scenario) -> None:
    a, b = draw_installation(lab, 11, 3), draw_installation(lab, 11, 3)
    assert a.deviations == b.deviations and a.truth == b.truth
    assert draw_installation(lab, 11, 4).deviations != a.deviations
    assert draw_installation(lab, 12, 3).deviations != a.deviations
    assert a.nominal is lab and (a.seed, a.index) == (11, 3)


def test_the_documented_seed_rule(lab: Scenario) -> None:
    inst = draw_installation(lab, 7, 5)
    rng = np.random.default_rng(np.random.SeedSequence(7, spawn_key=(5, zlib.crc32(b"camera/cam_east"))))
    t = lab.tolerances.camera("cam_east")
    d = truncated_normal(rng, 9) * np.array(
        [t.position_m, t.position_m, t.height_m, t.yaw, t.tilt, t.tilt, t.focal_rel, t.principal_px, t.principal_px]
    )
    dev = inst.deviations["cameras"]["cam_east"]
    assert dev["position_m"] == d[0:3].tolist() and dev["yaw_rad"] == d[3] and dev["tilt_rad"] == d[4:6].tolist()
    assert dev["focal_rel"] == d[6] and dev["principal_px"] == d[7:9].tolist()


def test_index_zero_is_an_installation_like_any_other(lab: Scenario) -> None:
    inst = draw_installation(lab, 0, 0)
    assert inst.truth != lab
    assert all(v != 0.0 for v in inst.deviations["landmarks"]["3"].values())


def test_adding_items_does_not_change_the_other_items_draws(lab: Scenario, lab_text: str, edit) -> None:
    camera = (
        '[[cameras]]\nname = "cam_north"\nposition = [10.0, 4.0, 2.9]\nyaw_deg = 0.0\nresolution = [640, 480]\n'
        'ccd_size_mm = [4.8, 3.6]\nlens = { model = "equisolid", focal_mm = 1.25, fov_deg = 170.0 }\n\n'
    )
    landmark = "[[landmarks]]\nid = 5\nposition = [0.0, 3.0]\nheight = 1.0\nnormal_deg = 0.0\nsize = [0.210, 0.297]\n\n"
    bigger = loads_scenario(edit(lab_text, "[[landmarks]]\nid = 3", camera + landmark + "[[landmarks]]\nid = 3"))
    assert [c.name for c in bigger.cameras] == ["cam_west", "cam_east", "cam_north"]
    assert [lm.id for lm in bigger.landmarks] == [5, 3, 17, 42]  # inserted first: draws are keyed, not ordered
    a, b = draw_installation(lab, 21, 2).deviations, draw_installation(bigger, 21, 2).deviations
    assert {k: b["cameras"][k] for k in a["cameras"]} == a["cameras"]
    assert {k: b["landmarks"][k] for k in a["landmarks"]} == a["landmarks"]
    assert b["robots"] == a["robots"]


def test_zero_tolerances_give_the_nominal_world(lab: Scenario, design_text: str) -> None:
    exact = loads_scenario(design_text)
    assert exact.tolerances.exact
    inst = draw_installation(exact, 3, 9)
    assert inst.truth == exact
    assert all(
        v == 0.0
        for v in np.concatenate(
            [np.ravel(v) for d in inst.deviations.values() for item in d.values() for v in item.values()]
        )
    )
    nominal = nominal_installation(lab)
    assert nominal.truth is lab and (nominal.seed, nominal.index) == (None, None)
    zeros = draw_installation(exact, 0, 0).deviations
    assert nominal.deviations == zeros  # same structure, every value zero
    assert json.loads(json.dumps(nominal.to_dict()))["deviations"] == zeros


@pytest.fixture(scope="module")
def draws(lab: Scenario) -> dict[str, list]:
    """Every component's deviations over N_DRAWS installations, with its tolerance: name -> (values, sigma)."""
    insts = [draw_installation(lab, 2024, k).deviations for k in range(N_DRAWS)]
    tol = lab.tolerances
    out: dict[str, list] = {}

    def add(name: str, values: list[float], sigma: float) -> None:
        out[name] = [np.asarray(values), sigma]

    for cam, t in tol.cameras.items():
        dev = [d["cameras"][cam] for d in insts]
        for i, axis in enumerate("xyz"):
            add(f"{cam}.{axis}", [d["position_m"][i] for d in dev], t.height_m if axis == "z" else t.position_m)
        add(f"{cam}.yaw", [d["yaw_rad"] for d in dev], t.yaw)
        for i, axis in enumerate("xy"):
            add(f"{cam}.tilt_{axis}", [d["tilt_rad"][i] for d in dev], t.tilt)
            add(f"{cam}.principal_{axis}", [d["principal_px"][i] for d in dev], t.principal_px)
        add(f"{cam}.focal", [d["focal_rel"] for d in dev], t.focal_rel)
    for lid, t in tol.landmarks.items():
        dev = [d["landmarks"][str(lid)] for d in insts]
        add(f"landmark {lid}.along", [d["along_wall_m"] for d in dev], t.position_m)
        add(f"landmark {lid}.vertical", [d["vertical_m"] for d in dev], t.position_m)
        add(f"landmark {lid}.yaw", [d["yaw_rad"] for d in dev], t.yaw)
    for name, t in tol.robots.items():
        dev = [d["robots"][name] for d in insts]
        add(f"{name}.camera_pitch", [d["camera_pitch_rad"] for d in dev], t.camera_pitch)
        add(f"{name}.camera_yaw", [d["camera_yaw_rad"] for d in dev], t.camera_yaw)
        for led in range(4):
            for i, axis in enumerate("xy"):
                add(f"{name}.led{led}.{axis}", [d["led_offsets_m"][led][i] for d in dev], t.led_position_m)
    return out


@pytest.mark.slow
def test_every_component_has_the_truncated_spread(draws: dict[str, list]) -> None:
    """Empirical std of N_DRAWS draws in the 99.9 % chi-square interval of sigma sqrt(0.9733); mean near 0."""
    assert len(draws) == 2 * 9 + 3 * 3 + 2 * 10
    dof = N_DRAWS - 1
    lo, hi = np.sqrt(chi2.ppf([0.0005, 0.9995], dof) / dof)
    for name, (values, sigma) in draws.items():
        expected = sigma * math.sqrt(TRUNCATED_NORMAL_VARIANCE)
        assert sigma > 0.0 and lo < values.std(ddof=1) / expected < hi, name
        assert abs(values.mean()) < 3.3 * expected / math.sqrt(N_DRAWS), name


@pytest.mark.slow
def test_draws_are_truncated_at_3_sigma(draws: dict[str, list]) -> None:
    for name, (values, sigma) in draws.items():
        assert np.abs(values).max() <= 3.0 * sigma, name
        assert np.abs(values).max() > 2.7 * sigma, name  # ~10 of 4000 draws lie beyond 2.8 sigma


def test_truth_carries_the_deviations(lab: Scenario) -> None:
    inst = draw_installation(lab, 5, 1)
    for cam in lab.cameras:
        true, d = inst.truth.camera(cam.name), inst.deviations["cameras"][cam.name]
        assert true.position == pytest.approx(np.add(cam.position, d["position_m"]), abs=1e-15)
        assert true.yaw == pytest.approx(cam.yaw + d["yaw_rad"], abs=1e-15)
        assert true.lens.focal == pytest.approx(cam.lens.focal * (1.0 + d["focal_rel"]), rel=1e-15)
        assert true.principal_offset_px == pytest.approx(np.add(cam.principal_offset_px, d["principal_px"]))
        assert (true.lens.model, true.lens.k, true.resolution) == (cam.lens.model, cam.lens.k, cam.resolution)
    for robot in lab.robots:
        true, d = inst.truth.robot(robot.name), inst.deviations["robots"][robot.name]
        assert true.camera.pitch == pytest.approx(robot.camera.pitch + d["camera_pitch_rad"], abs=1e-15)
        assert true.camera.yaw == pytest.approx(robot.camera.yaw + d["camera_yaw_rad"], abs=1e-15)
        assert np.asarray(true.leds.offsets) == pytest.approx(np.asarray(d["led_offsets_m"]), abs=1e-15)
        assert robot.leds.offsets == ((0.0, 0.0),) * 4  # the design stays symmetric


def test_standardised_draws_are_the_deviations_over_their_tolerances(lab: Scenario) -> None:
    """Pooled by tolerance, the standardised draws are the installation's deviations divided by the tolerance
    each was drawn with, item by item in the scenario's order; the nominal world has none."""
    inst = draw_installation(lab, 2005, 3)
    z = standardised_draws(inst)
    tol = lab.tolerances
    dev = inst.deviations
    tilts = [v / tol.camera(c.name).tilt for c in lab.cameras for v in dev["cameras"][c.name]["tilt_rad"]]
    assert z["cameras.tilt_deg"] == pytest.approx(tilts, rel=1e-12)
    heights = [dev["cameras"][c.name]["position_m"][2] / tol.camera(c.name).height_m for c in lab.cameras]
    assert z["cameras.height_m"] == pytest.approx(heights, rel=1e-12)
    leds = [
        v / tol.robot(r.name).led_position_m
        for r in lab.robots
        for v in np.ravel(dev["robots"][r.name]["led_offsets_m"])
    ]
    assert z["leds.position_m"] == pytest.approx(leds, rel=1e-12)
    yaws = [dev["landmarks"][str(lm.id)]["yaw_rad"] / tol.landmark(lm.id).yaw for lm in lab.landmarks]
    assert z["landmarks.yaw_deg"] == pytest.approx(yaws, rel=1e-12)
    assert standardised_draws(nominal_installation(lab)) == {}


def test_installation_draws_flag_an_unusual_draw_and_not_a_typical_one(lab: Scenario) -> None:
    """The campaign's draw check: over 40 seeds of ten installations, the camera tilts' two-sided chi-square
    probability falls below 0.05 about as often as it should (2 of 40 expected; at most 6), their RMS over the
    tolerance scatters about sqrt(0.973); seed 2005's tilts, 1.34 times their tolerance, are flagged (p 0.002)."""
    checks = [installation_draws(lab, seed, range(10), ("cameras",))["cameras.tilt_deg"] for seed in range(40)]
    assert all(c["n"] == 40 for c in checks)
    assert sum(c["p_two_sided"] < 0.05 for c in checks) <= 6
    rms = np.array([c["rms_over_tolerance"] for c in checks])
    assert abs(np.sqrt(np.mean(rms**2)) - math.sqrt(TRUNCATED_NORMAL_VARIANCE)) < 0.03
    unusual = installation_draws(lab, 2005, range(10), ("cameras", "lens"))["cameras.tilt_deg"]
    assert unusual["rms_over_tolerance"] == pytest.approx(1.336, abs=1e-3) and unusual["p_two_sided"] < 0.01
    assert installation_draws(lab, 2005, [None], ("cameras",)) == {}
    assert set(installation_draws(lab, 2005, range(2), ("landmarks", "robot_camera"))) == {
        "landmarks.position_m",
        "landmarks.yaw_deg",
        "robot_camera.pitch_deg",
        "robot_camera.yaw_deg",
    }


def test_drawn_tilt_turns_the_fisheye_optical_axis_by_the_drawn_angle(lab: Scenario) -> None:
    for k in range(5):
        inst = draw_installation(lab, 8, k)
        for cam in lab.cameras:
            drawn = np.asarray(inst.deviations["cameras"][cam.name]["tilt_rad"])
            axis = FisheyeCamera(cam, supersample=1).R_wc[:, 2]
            true_axis = FisheyeCamera(inst.truth.camera(cam.name), supersample=1).R_wc[:, 2]
            turned = _angle(axis, true_axis)
            if cam.tilt == 0.0:  # cam_west: exactly the drawn angle, leaning the drawn way
                assert turned == pytest.approx(np.hypot(*drawn), rel=1e-9)
                assert true_axis[:2] / np.linalg.norm(true_axis[:2]) == pytest.approx(drawn / np.hypot(*drawn))
            else:  # cam_east, declared 0.3 deg tilt: the tilt vectors add (to first order)
                assert turned == pytest.approx(np.hypot(*drawn), rel=1e-4)


@pytest.fixture(scope="module")
def flat_lab(lab_text: str, edit) -> Scenario:
    """The lab with landmark yaw tolerances 0: the sheets only shift."""
    return loads_scenario(edit(lab_text, "yaw_deg = 0.5 ", "yaw_deg = 0.0 "))


@pytest.mark.slow
def test_drawn_landmark_shift_keeps_the_sheet_in_its_wall_plane(flat_lab: Scenario) -> None:
    inst = draw_installation(flat_lab, 4, 2)
    with World(inst.truth) as world:
        for lm in flat_lab.landmarks:
            face = face_of(flat_lab.room, flat_lab.obstacles, lm.position, lm.normal)
            true, d = inst.truth.landmark(lm.id), inst.deviations["landmarks"][str(lm.id)]
            corners = world.landmark_quads[lm.id].corners
            assert [face.offset(c) for c in corners] == pytest.approx([LANDMARK_STANDOFF] * 4, abs=1e-12)
            assert face.along(true.position) - face.along(lm.position) == pytest.approx(d["along_wall_m"], abs=1e-12)
            assert abs(d["along_wall_m"]) > 0.0 and true.normal == lm.normal
            assert corners[:, 2].mean() == pytest.approx(lm.position[2] + d["vertical_m"], abs=1e-12)


@pytest.mark.slow
def test_drawn_landmark_yaw_pivots_the_sheet_on_its_wall(lab: Scenario) -> None:
    inst = draw_installation(lab, 4, 2)
    with World(inst.truth) as world:
        for lm in lab.landmarks:
            face = face_of(lab.room, lab.obstacles, lm.position, lm.normal)
            yaw = inst.deviations["landmarks"][str(lm.id)]["yaw_rad"]
            offsets = [face.offset(c) for c in world.landmark_quads[lm.id].corners]
            gap = LANDMARK_STANDOFF * math.cos(yaw)  # the world's standoff is along the turned normal
            assert min(offsets) == pytest.approx(gap, abs=1e-12)  # one edge stays on the wall
            assert max(offsets) == pytest.approx(gap + lm.size[0] * abs(math.sin(yaw)), abs=1e-12)
            assert inst.truth.landmark(lm.id).normal == pytest.approx(lm.normal + yaw, abs=1e-15)


@pytest.mark.slow
def test_drawn_led_offsets_move_the_led_bodies(lab: Scenario) -> None:
    inst = draw_installation(lab, 6, 0)
    with World(lab) as nominal, World(inst.truth) as truth:
        for robot in lab.robots:
            pose = np.asarray(robot.start)
            offsets = np.asarray(inst.deviations["robots"][robot.name]["led_offsets_m"])
            moved = nominal.robots[robot.name].led_positions()
            moved[:, :2] += offsets @ rot_z(pose[2])[:2, :2].T
            body = truth.robots[robot.name]
            assert body.led_positions() == pytest.approx(moved, abs=1e-12)
            links = [
                p.getLinkState(body.body, link, computeForwardKinematics=True, physicsClientId=truth.client)[4]
                for link in body.led_links
            ]
            assert np.asarray(links) == pytest.approx(moved, abs=1e-6)  # the PyBullet bodies, float32 inside
            assert np.abs(offsets).max() > 1e-4


def test_cli_draw_prints_the_deviations(capsys, lab: Scenario) -> None:
    assert cli.main(["scenario", "draw", "--seed", "3", "--index", "1"]) == 0
    out = capsys.readouterr().out
    assert out.startswith("installation 1 of seed 3 of scenario 'lab'")
    for part in ("camera cam_west: position", "landmark 42: along its wall", "robot labmate_b: camera pitch"):
        assert part in out, part
    assert (
        cli.main(
            ["scenario", "draw", "--scenario", str(default_scenario_path()), "--seed", "3", "--index", "1", "--json"]
        )
        == 0
    )
    d = json.loads(capsys.readouterr().out)
    assert d == json.loads(json.dumps(draw_installation(lab, 3, 1).to_dict()))
    assert (d["seed"], d["index"], d["truncation_sigma"]) == (3, 1, 3.0)
    assert set(d["deviations"]["cameras"]["cam_east"]) == {
        "position_m",
        "yaw_rad",
        "tilt_rad",
        "focal_rel",
        "principal_px",
    }


def test_cli_draw_errors(capsys, tmp_path) -> None:
    assert cli.main(["scenario", "draw", "--seed", "-1", "--index", "0"]) == 2
    assert capsys.readouterr().err == "error: installation seed must be an integer >= 0, got -1\n"
    bad = tmp_path / "bad.toml"
    bad.write_text("[tolerances]\n", encoding="utf-8")
    assert cli.main(["scenario", "draw", "--scenario", str(bad), "--seed", "1", "--index", "0"]) == 2
    assert capsys.readouterr().err.startswith(f"error: {bad}: ")
