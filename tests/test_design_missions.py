"""``vispos design``'s missions, mission objective, closed-loop execution and report: the random missions are reachable
and seeded, an infeasible mission is penalised, the report judges its claims, and the designed mission is executed
on rendered frames (a whole run's ``design.json`` and report, and a negative count: tests/test_design.py)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from planning.actions import facing_poses
from planning.path import FreeSpace, find_path
from sim.fix_models import LandmarkFixModel
from sim.placement import is_free
from sim.scenario.model import Mission
from uncertainty.onboard_camera import CameraMount
from vispos.report.design_report import design_section, validation_section
from vispos.studies.design.execution import execute_design
from vispos.studies.design.layout_models import PosesAtOnce
from vispos.studies.design.mission import INFEASIBLE_S, MissionModel, mission_objective
from vispos.studies.design.missions import MIN_DISTANCE_M, DesignMission, design_missions
from vispos.studies.design.output import designed_toml
from vispos.studies.design.space import DesignSpace, Layout, designed_scenario, own_layout
from vispos.studies.planning_problem import mission_path, planning_problem, robot_radius, run_method

SEED = 20261225


def test_random_missions_are_reachable_and_seeded(lab):
    missions = design_missions(lab, 4, SEED)
    assert [m.kind for m in missions] == ["scenario", "random", "random", "random", "random"]
    assert missions[0].mission == lab.mission
    assert design_missions(lab, 4, SEED) == missions, "same seed, same missions"
    assert design_missions(lab, 4, SEED + 1)[1:] != missions[1:]
    assert design_missions(lab, 2, SEED)[:3] == missions[:3], "the first missions do not depend on how many"
    robot = lab.robot()
    space = FreeSpace.from_room(lab.room, lab.obstacles)
    for m in missions[1:]:
        start, goal = np.asarray(m.mission.start), np.asarray(m.mission.goal)
        assert is_free(lab, robot, start) and is_free(lab, robot, goal)
        assert math.dist(start[:2], goal[:2]) >= MIN_DISTANCE_M
        path = find_path(space, start, goal, robot_radius(robot))
        assert math.isclose(path.length, m.path_length_m)


def test_the_mission_objective_penalises_an_infeasible_mission(lab):
    assert mission_objective([10.0, 20.0]) == 15.0
    assert mission_objective([10.0, None]) == (10.0 + INFEASIBLE_S) / 2
    space = DesignSpace(lab, 2, 3)
    own = own_layout(space)
    short = DesignMission(Mission((1.0, 1.5, 0.0), (4.0, 1.5, 0.0)), "random", 3.0)
    pillar = next(o for o in lab.obstacles if o.name == "pillar")
    inside = tuple(np.mean(pillar.polygon, axis=0))
    walled = DesignMission(Mission((1.0, 1.5, 0.0), (*inside, 0.0)), "random", math.nan)  # goal in the pillar
    costs = MissionModel(space, 500.0, [short, walled]).costs_s(own)
    assert costs[0] is not None and costs[0] > 0.0 and costs[1] is None
    tight = MissionModel(space, 1.0, [short])  # no plan holds 1 cm^2
    assert tight.costs_s(own) == [None]
    x = space.encode(own)
    assert float(MissionModel(space, 500.0, [short, walled]).objective(x)) == pytest.approx(
        (costs[0] + INFEASIBLE_S) / 2
    )
    assert float(tight.objective(x)) == INFEASIBLE_S


def _record(coverage: dict[str, float], own_cost: float, designed_cost: float, execution: dict | None) -> dict:
    """A design.json record with the keys the report reads."""
    layouts = ("scenario", "grid", "random_best", "designed")
    costs = {k: [own_cost if k == "scenario" else designed_cost, 5.0] for k in layouts}
    return {
        "objective": "coverage",
        "scenario": "lab.toml",
        "scenario_file": "out/designed.toml",
        "seed": 0,
        "cameras": 2,
        "landmarks": 3,
        "fix_area_cm2": 100.0,
        "cmax_cm2": 500.0,
        "poses": 1500,
        "random_layouts": 100,
        "coverage": coverage,
        "mission_cost_s": {k: v[0] for k, v in costs.items()},
        "mission_costs_s": costs,
        "mission_mean_cost_s": {k: mission_objective(v) for k, v in costs.items()},
        "missions": [
            {"kind": "scenario", "start": [1, 1.5, 0], "goal": [11, 3, 0], "path_length_m": 12.9},
            {"kind": "random", "start": [2, 2, 0], "goal": [5, 4, 1], "path_length_m": 4.1},
        ],
        "search": {"evaluations": 10, "wall_s": 1.0, "layouts_per_min": 600.0, "stopped": "budget"},
        "figures": [],
        "timings_s": {"search": 1.0, "validation": 2.0, "execution": 3.0},
        "validation": {
            "poses": 200,
            "installations": 4,
            "fixes": 200,
            "no_fix_promised": 0,
            "inside95": {"fraction": 0.935, "n": 200, "cp95": [0.891, 0.965], "contains_0.95": True},
            "area_ratio": 0.9,
            "by_sensor": {},
            "execution": execution,
        },
    }


def test_the_report_judges_its_goals():
    full = {"scenario": 1.0, "grid": 1.0, "random_best": 1.0, "designed": 1.0}
    execution = {
        "plan": {"cost_s": 20.6, "chance_constrained": True, "reason": ""},
        "runs": 5,
        "runs_under_cmax": 4,
        "max_area95_cm2": 512.0,
        "cmax_cm2": 500.0,
        "seeds": [0, 1, 2, 3, 4],
        "failed_actions": 0,
        "inside95": {"fraction": 0.97, "n": 660},
    }
    rec = _record(full, 20.0, 19.0, execution)
    design = {c.claim: c.met for c in design_section(rec).claims}
    assert list(design.values()) == [True, True, True, True], "a tie at 100 % coverage meets the goal"
    judged = {c.claim: c.met for c in validation_section(rec).claims if c.met is not None}
    assert judged == {
        "truth inside the predicted 95 % ellipse (rendered fixes)": True,
        "the designed mission executed closed-loop under C_max": False,
    }
    partial = {"scenario": 0.8, "grid": 0.8, "random_best": 0.9, "designed": 0.9}
    rec = _record(partial, 20.0, 21.0, None)
    assert [c.met for c in design_section(rec).claims] == [True, False, False, False]
    assert [c.met for c in validation_section(rec).claims] == [True, None]


@pytest.mark.slow
def test_the_designed_mission_is_executed_on_rendered_frames(lab, lab_text, tmp_path):
    space = DesignSpace(lab, 2, 3)
    own = own_layout(space)
    cams = tuple(dataclasses.replace(c, name=f"design_cam_{i + 1}") for i, c in enumerate(own.cameras))
    layout = Layout(cams, own.landmarks, own.lenses)
    text, _ = designed_toml(lab_text, "designed.toml", layout, "the lab's layout, renamed")
    path = tmp_path / "designed.toml"
    path.write_text(text, encoding="utf-8")
    ex = execute_design(space, layout, text, str(path), 500.0, SEED, 1)
    assert ex["plan"]["ok"] and ex["plan"]["chance_constrained"], "the lab ships fix margins"
    assert ex["runs"] == 1 and ex["seeds"] == [SEED] and len(ex["per_run"]) == 1
    assert 0 <= ex["runs_under_cmax"] <= 1 and ex["max_area95_cm2"] > 0.0
    inside = ex["inside95"]
    assert inside["n"] > 100 and inside["interval"][0] <= inside["fraction"] <= inside["interval"][1]


def test_the_mission_objective_is_each_missions_own_plan(lab):
    """The objective plans every layout on paths and fix models it makes once (one path per mission; per layout the
    cameras' models, and the landmarks' evaluated on every mission's poses at once) and prunes the exact search by
    the cost-only bound: its costs are those of planning each mission alone (its path planned, its models made, the
    relaxation's bound), to 1e-9, on seeded random layouts."""
    space = DesignSpace(lab, 2, 3)
    missions = design_missions(lab, 2, SEED)
    model = MissionModel(space, 500.0, missions)
    rng = np.random.default_rng(SEED)
    for _ in range(2):
        layout = space.decode(space.random(rng))
        scenario = designed_scenario(space, layout)
        calibs = {c.name: model.calibration(layout, i) for i, c in enumerate(layout.cameras)}
        want = []
        for m in missions:
            alone = planning_problem(dataclasses.replace(scenario, mission=m.mission), None, 500.0, calibrations=calibs)
            result = run_method(alone, "pareto")
            want.append(result.cost_s if result.ok else None)
        got = model.costs_s(layout)
        assert [c is None for c in got] == [c is None for c in want]
        for a, b in zip(got, want, strict=True):
            assert a is None or a == pytest.approx(b, abs=1e-9)


def test_a_landmark_model_on_every_missions_poses_at_once_gives_each_its_own(lab):
    lm = lab.landmarks[0]
    model = LandmarkFixModel.of(lab, lm.id)
    mount = CameraMount.of(lab.robot().camera)
    robot = lab.robot()
    poses = [
        facing_poses(mission_path(dataclasses.replace(lab, mission=m.mission), robot), lm, mount)[0]
        for m in design_missions(lab, 2, SEED)
    ]
    shared = PosesAtOnce.of(model, poses)
    for p in [*poses, poses[0][3:9]]:  # each mission's poses, and others (evaluated on their own)
        a, b = shared(p), model(p)
        for f in dataclasses.fields(b):
            np.testing.assert_array_equal(getattr(a, f.name), getattr(b, f.name))
