"""``vispos design``'s missions, mission objective and closed-loop execution: the random missions are reachable
and seeded, an infeasible mission is penalised, and the designed mission is executed on rendered frames (a whole
run's ``design.json`` and a negative count: tests/test_design.py)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from planning.path import FreeSpace, find_path
from sim.placement import is_free
from sim.scenario.model import Mission
from vispos.studies.design.execution import execute_design
from vispos.studies.design.mission import INFEASIBLE_S, MissionModel, mission_objective
from vispos.studies.design.missions import MIN_DISTANCE_M, DesignMission, design_missions
from vispos.studies.design.output import designed_toml
from vispos.studies.design.space import DesignSpace, Layout, own_layout
from vispos.studies.planning_problem import robot_radius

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
