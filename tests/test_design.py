"""``vispos design``: the layout vector round-trips to a scenario the loader accepts, layouts keep their constraints,
the coverage objective agrees with a brute-force computation pose by pose, the search does not lose to the
scenario's own layout, a run writes its missions' costs and its report, and bad input exits 2."""

from __future__ import annotations

import dataclasses
import html
import json
import math

import numpy as np
import pytest

from sim.fix_models import LandmarkFixModel, OverheadFixModel
from sim.occlusion import led_visibility
from sim.placement import line_of_sight, robot_behind_camera
from sim.scenario import loads_scenario
from sim.scenario.faces import face_of
from sim.scenario.geometry import point_in_polygon, polygons_overlap
from sim.scenario.model import Landmark
from sim.scenario.walls import sheet_axes, wall_polygon
from uncertainty.onboard_camera import CameraMount
from vispos import cli
from vispos.report.design import design_figures
from vispos.report.design_report import write_design_report
from vispos.studies.design.coverage import CoverageModel, OverheadTable, moved_model
from vispos.studies.design.mission import mission_objective
from vispos.studies.design.output import designed_toml
from vispos.studies.design.run import DesignRequest, run_design
from vispos.studies.design.space import CAMERA_CLEARANCE_M, LANDMARK_GAP_M, DesignSpace, Layout, own_layout
from vispos.studies.design.validate import validate_design

SEED = 20261224


@pytest.fixture(scope="module")
def space(lab):
    return DesignSpace(lab, 2, 3)


def _random_layouts(space: DesignSpace, n: int) -> list[np.ndarray]:
    rng = np.random.default_rng(SEED)
    return [space.random(rng) for _ in range(n)]


def test_layout_vector_round_trips_to_a_scenario_the_loader_accepts(space, lab, lab_text, tmp_path):
    for x in _random_layouts(space, 5):
        layout = space.decode(x)
        again = space.decode(space.encode(layout))
        for a, b in zip(layout.cameras, again.cameras, strict=True):
            assert np.allclose(a.position, b.position) and math.isclose(a.yaw, b.yaw, abs_tol=1e-9)
        for a, b in zip(layout.landmarks, again.landmarks, strict=True):
            assert np.allclose(a.position, b.position, atol=1e-9) and a.normal == b.normal and a.id == b.id
        text, loaded = designed_toml(lab_text, "designed.toml", layout, "a test layout")
        assert [c.name for c in loaded.cameras] == [c.name for c in layout.cameras]
        assert np.allclose([c.position for c in loaded.cameras], [c.position for c in layout.cameras], atol=1e-5)
        assert np.allclose(
            [lm.position for lm in loaded.landmarks], [lm.position for lm in layout.landmarks], atol=1e-5
        )
        assert loaded.robots == lab.robots and loaded.obstacles == lab.obstacles and loaded.mission == lab.mission
    path = tmp_path / "designed.toml"
    path.write_text(text, encoding="utf-8")
    assert cli.main(["scenario", "check", str(path)]) == 0


def test_the_scenarios_own_layout_is_in_the_space_and_loads_back(space, lab, lab_text):
    own = own_layout(space)
    assert space.violations(own) == 0
    layout = space.decode(space.encode(own))
    assert np.allclose([lm.position for lm in layout.landmarks], [lm.position for lm in lab.landmarks], atol=1e-9)
    _, loaded = designed_toml(lab_text, "x.toml", own, "the lab's own layout")
    assert loaded.landmarks == lab.landmarks
    assert [c.position for c in loaded.cameras] == [c.position for c in lab.cameras]


def test_random_layouts_keep_the_constraints(space, lab):
    room = lab.room
    sx, sy = room.size
    solids = [np.asarray(o.polygon) for o in lab.obstacles] + [wall_polygon(w) for w in room.walls]
    on_faces = 0
    for x in _random_layouts(space, 20):
        layout = space.decode(x)
        assert space.violations(layout) == 0
        for cam in layout.cameras:
            px, py, pz = cam.position
            assert 0.0 < px < sx and 0.0 < py < sy and pz == lab.cameras[0].position[2]
            for poly in solids:  # clear of every outline, not over a solid
                a, b = poly, np.roll(poly, -1, axis=0)
                for p, q in zip(a, b, strict=True):
                    t = np.clip(np.dot(cam.position[:2] - p, q - p) / np.dot(q - p, q - p), 0, 1)
                    assert np.linalg.norm(cam.position[:2] - (p + t * (q - p))) >= CAMERA_CLEARANCE_M - 1e-9
            pillar = next(o for o in lab.obstacles if o.name == "pillar")
            assert not point_in_polygon(cam.position[:2], pillar.polygon)
        for lm in layout.landmarks:
            face = face_of(room, lab.obstacles, lm.position, lm.normal)
            assert face is not None, "a sheet off every wall face"
            half = lm.size[0] / 2
            assert half <= face.along(lm.position) <= face.length - half
            right, normal = sheet_axes(lm.normal)
            c = np.asarray(lm.position[:2]) + 1e-3 * normal  # off the face: its own obstacle only touches the strip
            strip = [tuple(c - half * right), tuple(c + half * right), tuple(c + half * right + 0.3 * normal)]
            strip.append(tuple(c - half * right + 0.3 * normal))
            assert not any(polygons_overlap(strip, o.polygon) for o in lab.obstacles), "a sheet behind an obstacle"
            assert space.heights[0] <= lm.position[2] <= space.heights[1]
            assert lm.position[2] + lm.size[1] / 2 < face.height, "a sheet over the top of its face"
            on_faces += face.obstacle is not None
        lms = layout.landmarks
        for i in range(len(lms)):
            for j in range(i + 1, len(lms)):
                if lms[i].normal == lms[j].normal:
                    assert math.dist(lms[i].position[:2], lms[j].position[:2]) >= lms[i].size[0] + LANDMARK_GAP_M - 1e-9
    assert on_faces > 0, "no random sheet on an obstacle's face"


def test_overlapping_sheets_and_a_camera_over_the_pillar_are_violations(space, lab):
    own = own_layout(space)
    lm = own.landmarks[0]
    twin = dataclasses.replace(own.landmarks[1], position=(lm.position[0], lm.position[1] + 0.1, lm.position[2]))
    twin = dataclasses.replace(twin, normal=lm.normal)
    assert space.violations(Layout(own.cameras, (lm, twin, own.landmarks[2]), own.lenses)) == 1
    over = dataclasses.replace(own.cameras[0], position=(6.4, 4.0, own.cameras[0].position[2]))
    assert space.violations(Layout((over, own.cameras[1]), own.landmarks, own.lenses)) == 1


@pytest.mark.parametrize("camera", ["cam_west", "cam_east"])
def test_a_moved_camera_gives_the_same_fixes_relative_to_it(lab, camera):
    base, src = OverheadFixModel.of(lab, camera), lab.camera(camera)
    rng = np.random.default_rng(SEED)
    local = np.column_stack([rng.uniform(-5, 5, 200), rng.uniform(-5, 5, 200), rng.uniform(-np.pi, np.pi, 200)])
    before = base(OverheadTable.to_world(base, local)).area95_cm2
    for turn in (0.7, -2.5):
        cam = dataclasses.replace(src, position=(5.0, 2.0, src.position[2]), yaw=src.yaw + turn)
        moved = moved_model(base, src, cam)
        after = moved(OverheadTable.to_world(moved, local)).area95_cm2
        assert np.array_equal(np.isfinite(before), np.isfinite(after))
        ok = np.isfinite(before)
        assert np.allclose(after[ok], before[ok], rtol=1e-4)


@pytest.mark.slow
def test_coverage_agrees_with_a_brute_force_computation_pose_by_pose(lab):
    sub = dataclasses.replace(lab, cameras=lab.cameras[:1])  # one lens: one table to build
    space = DesignSpace(sub, 1, 1)
    area = 5.0
    model = CoverageModel(space, area, np.random.default_rng(SEED), 160)
    cam = dataclasses.replace(space.catalogue[0], name="design_cam_1", position=(4.2, 2.4, 2.95), yaw=0.7)
    sheet = Landmark(3, (12.0, 4.5, 0.62), math.pi, (0.21, 0.297))
    layout = Layout((cam,), (sheet,), (0,))
    covered = model.covered(layout)

    moved = moved_model(OverheadFixModel.of(lab, "cam_west"), lab.cameras[0], cam)
    sheet_model = LandmarkFixModel.of(lab, 3)
    sheet_model = dataclasses.replace(sheet_model, landmark=sheet)
    mount = CameraMount.of(lab.robot().camera)
    expected = []
    for pose in model.poses:
        best = math.inf
        vis = led_visibility(lab, moved.calib.position, pose[None], lab.robot().leds)
        pred = moved(pose[None], vis)
        if pred.valid[0] and vis.sum() >= 3:
            best = min(best, float(pred.area95_cm2[0]))
        heading = math.atan2(sheet.position[1] - pose[1], sheet.position[0] - pose[0])
        turned = np.array([pose[0], pose[1], heading])
        camera_xy = turned[:2] + mount.x * np.array([math.cos(heading), math.sin(heading)])
        assert np.allclose(robot_behind_camera(camera_xy, heading, mount), turned)
        if line_of_sight(lab, camera_xy, sheet):
            p = sheet_model(turned[None])
            if p.valid[0]:
                best = min(best, float(p.area95_cm2[0]))
        expected.append(best <= area)
    expected = np.array(expected)
    assert 0.2 < expected.mean() < 0.95, "the hand-made layout should cover some poses, not all"
    assert np.count_nonzero(covered != expected) <= 1
    assert np.count_nonzero(model.covered(layout, exact=False) != expected) <= 3  # the search's tables alone
    assert abs(model.coverage(layout) - expected.mean()) <= 1 / len(expected)
    fixes = model.fixes(layout)
    assert np.array_equal(fixes.area95_cm2 <= area, covered)


@pytest.mark.slow
def test_the_design_is_no_worse_than_the_scenarios_own_layout(tmp_path):
    req = DesignRequest(
        None,
        2,
        3,
        fix_area_cm2=3.0,
        budget_s=12.0,
        seed=3,
        poses=300,
        random_layouts=10,
        validate=False,
        missions=1,
        calibration_errors="shipped",
    )
    record = run_design(req, tmp_path, say=lambda *_: None, figures=design_figures)
    assert record["ok"]
    cov = record["coverage"]
    assert cov["designed"] >= cov["scenario"] - 1e-12
    saved = json.loads((tmp_path / "design.json").read_text(encoding="utf-8"))
    keys = ("ok", "reason", "objective", "scenario_file", "coverage", "mission_cost_s", "validation")
    for key in (*keys, "missions", "mission_costs_s", "mission_mean_cost_s"):
        assert key in saved
    layouts = {"scenario", "grid", "random_best", "designed"}
    assert set(saved["coverage"]) == set(saved["mission_costs_s"]) == set(saved["mission_mean_cost_s"]) == layouts
    assert [m["kind"] for m in saved["missions"]] == ["scenario", "random"]
    for key, costs in saved["mission_costs_s"].items():  # the scenario's mission first, the mean the objective
        assert len(costs) == 2 and costs[0] == saved["mission_cost_s"][key]
        assert saved["mission_mean_cost_s"][key] == pytest.approx(mission_objective(costs))
    assert cli.main(["scenario", "check", saved["scenario_file"]]) == 0
    assert [c["cameras"] for c in saved["curve"]] == [1, 2]
    assert (tmp_path / "coverage_maps.png").is_file()
    page = write_design_report(record, tmp_path)
    report = json.loads((tmp_path / "report.json").read_text(encoding="utf-8"))
    assert page == tmp_path / "report.html" and page.is_file()
    claims = [r["claim"] for r in report["summary"]]
    assert "designed coverage beats the scenario's own layout" in claims
    assert "designed layout's mean cost over the 2 missions" in claims
    page_text = page.read_text(encoding="utf-8")
    assert all(html.escape(c) in page_text for c in claims) and "coverage_maps.png" in page_text
    assert [s["key"] for s in report["sections"]] == ["design", "validation"] and report["sections"][0]["conclusion"]


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["--cameras", "-1", "--landmarks", "3"], "must be >= 0"),
        (["--cameras", "0", "--landmarks", "3"], "at least one overhead camera"),
        (["--cameras", "2", "--landmarks", "400"], "hold at most"),
        (["--cameras", "900", "--landmarks", "1"], "room for at most"),
        (["--cameras", "2", "--landmarks", "3", "--objective", "speed"], "unknown objective"),
        (["--cameras", "2", "--landmarks", "3", "--budget-s", "0"], "--budget-s"),
        (
            ["--cameras", "2", "--landmarks", "1", "--landmark-heights", "3.5", "3.9"],
            "sheet fits with its centre at 3.5",
        ),
        (["--cameras", "2", "--landmarks", "3", "--calibration-errors", "guessed"], "--calibration-errors"),
        (["--cameras", "2", "--landmarks", "3", "--missions", "-2"], "--missions"),
        (["--cameras", "2", "--landmarks", "3", "--execute-runs", "-1"], "--execute-runs"),
    ],
)
def test_bad_input_exits_2_with_one_line(args, needle, tmp_path, capsys):
    assert cli.main(["design", *args, "--no-validate", "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: ") and "\n" not in err and needle in err


def test_a_scenario_with_no_free_wall_or_face_exits_2(rimmed_text, tmp_path, capsys):
    path = tmp_path / "walled.toml"
    path.write_text(rimmed_text, encoding="utf-8")
    loads_scenario(rimmed_text, str(path))  # the scenario itself is valid
    assert (
        cli.main(["design", "--scenario", str(path), "--cameras", "1", "--landmarks", "1", "--out", str(tmp_path)]) == 2
    )
    assert "no free wall or obstacle face" in capsys.readouterr().err


@pytest.mark.slow
def test_the_validation_renders_and_detects_the_promised_fixes(lab, lab_text, tmp_path):
    sub = dataclasses.replace(lab, cameras=lab.cameras[:1])
    space = DesignSpace(sub, 1, 1)
    model = CoverageModel(space, 100.0, np.random.default_rng(SEED), 20)
    cam = dataclasses.replace(space.catalogue[0], name="design_cam_1", position=(4.2, 2.4, 2.95), yaw=0.7)
    layout = Layout((cam,), (lab.landmarks[0],), (0,))
    text, _ = designed_toml(lab_text, "designed.toml", layout, "a test layout")
    path = tmp_path / "designed.toml"
    path.write_text(text, encoding="utf-8")
    result = validate_design(model, layout, text, str(path), 6, SEED, installations=1)
    assert result["poses"] == 6 and result["taken"]["overhead"] + result["taken"]["landmark"] >= 5
    assert result["fixes"] == sum(result["taken"].values()) - sum(result["not_detected"].values())
    assert 0.0 <= result["inside95"]["fraction"] <= 1.0 and result["area_ratio"] > 0.0
    lo, hi = result["inside95"]["cp95"]
    assert lo <= result["inside95"]["fraction"] <= hi
