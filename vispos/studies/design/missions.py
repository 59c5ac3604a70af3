"""The missions of the mission objective: the scenario's own and ``n`` random ones over its free floor, seeded.

A random mission's start and goal are free poses of the scenario's robot (:func:`sim.placement.sample_free_poses`:
uniform position and heading, the footprint clear of walls and obstacles) at least :data:`MIN_DISTANCE_M` apart in
a straight line, kept only when the path planner finds a path between them for the robot's disc
(:func:`planning.path.find_path` on :meth:`planning.path.FreeSpace.from_room`, radius
:func:`vispos.studies.planning_problem.robot_radius`) -- as the planning problem will plan it. The missions depend
on the room and the seed only, never on a layout: every layout of a design is planned on the same ones.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from planning.path import FreeSpace, PathError, find_path
from sim.placement import sample_free_poses
from sim.scenario import Scenario
from sim.scenario.model import Mission
from vispos.studies.planning_problem import robot_radius

__all__ = ["MAX_DRAWS", "MIN_DISTANCE_M", "DesignMission", "design_missions", "random_missions"]

MIN_DISTANCE_M = 2.0
"""Least straight-line distance (m) between a random mission's start and goal: a shorter one needs no fix at all."""
MAX_DRAWS = 200
"""Start/goal pairs drawn per random mission before giving up (a room whose free floor is cut into pieces)."""


@dataclass(frozen=True)
class DesignMission:
    """One mission of the objective: its start and goal poses, where it comes from (``"scenario"`` or
    ``"random"``) and the length (m) of the planner's path."""

    mission: Mission
    kind: str
    path_length_m: float

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready: ``kind``, ``start``, ``goal`` ([x, y, theta]) and ``path_length_m``."""
        return {
            "kind": self.kind,
            "start": list(self.mission.start),
            "goal": list(self.mission.goal),
            "path_length_m": self.path_length_m,
        }


def _path_length(space: FreeSpace, mission: Mission, radius: float) -> float | None:
    """The planner's path length (m) of ``mission``, None when it finds no path."""
    try:
        return find_path(space, mission.start, mission.goal, radius).length
    except PathError:
        return None


def random_missions(scenario: Scenario, n: int, rng: np.random.Generator) -> list[DesignMission]:
    """``n`` random missions of ``scenario``'s robot (module docstring), drawn with ``rng``. ValueError for a
    negative ``n`` or when :data:`MAX_DRAWS` pairs give no reachable one."""
    if n < 0:
        raise ValueError(f"--missions must be >= 0, got {n}")
    robot = scenario.robot()
    space = FreeSpace.from_room(scenario.room, scenario.obstacles)
    radius = robot_radius(robot)
    out: list[DesignMission] = []
    while len(out) < n:
        for _ in range(MAX_DRAWS):
            start, goal = sample_free_poses(scenario, robot, 2, rng)
            if math.dist(start[:2], goal[:2]) < MIN_DISTANCE_M:
                continue
            mission = Mission(tuple(map(float, start)), tuple(map(float, goal)))  # type: ignore[arg-type]
            length = _path_length(space, mission, radius)
            if length is not None:
                out.append(DesignMission(mission, "random", length))
                break
        else:
            raise ValueError(
                f"no reachable random mission in {MAX_DRAWS} start/goal pairs of scenario {scenario.name!r}"
            )
    return out


def design_missions(scenario: Scenario, n: int, seed: int) -> list[DesignMission]:
    """The scenario's own mission, then ``n`` random ones of ``seed`` (:func:`random_missions`, a stream of its own:
    the coverage poses and the random layouts are not moved)."""
    space = FreeSpace.from_room(scenario.room, scenario.obstacles)
    own_length = _path_length(space, scenario.mission, robot_radius(scenario.robot()))
    rng = np.random.default_rng(np.random.SeedSequence(int(seed), spawn_key=(0x4D15,)))
    own = DesignMission(scenario.mission, "scenario", math.nan if own_length is None else own_length)
    return [own, *random_missions(scenario, n, rng)]
