"""The mission objective: the mean planned cost (s) of a set of missions with a layout, each by the exact (Pareto)
search.

The missions (:mod:`vispos.studies.design.missions`) are the scenario's own and ``--missions`` random ones over its
free floor. Each is planned by :func:`vispos.studies.planning_problem.planning_problem` on the designed scenario
(:func:`vispos.studies.design.space.designed_scenario`) with that mission, its overhead cameras' calibrations the
catalogue cameras' shipped ones moved to where the designed cameras hang
(:func:`vispos.studies.design.coverage.moved_calibration`, as the coverage objective's models), on the models'
predictions (no validated margin: the margins were validated for the scenario's own installation). A mission with
no feasible plan under C_max counts :data:`INFEASIBLE_S`.

What does not depend on the layout is done once: each mission's geometric path (:attr:`MissionModel.paths`, the room
and the robot's alone); per layout the aids' fix models are made once for all its missions, the landmarks' evaluated on
every mission's poses in one call (:mod:`vispos.studies.design.layout_models`). The exact search prunes by the
cost-only bound (:data:`SEARCH_BOUND`). The costs are those of planning each mission alone.

The objective is the MEAN over the missions, not the sum: it keeps the unit of one mission's cost (seconds per
mission, comparable across ``--missions`` and with a design of the scenario's mission alone), and
:data:`INFEASIBLE_S` stays above any mean of feasible plans, so that a broken constraint (one
:data:`INFEASIBLE_S` more) still ranks below every layout without one. Mean and sum rank layouts alike.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence

import numpy as np

from planning.path import Path as PlanPath
from planning.path import PathError
from planning.search import plan
from uncertainty.overhead_errors import CalibrationErrors
from vision.overhead.calibration import OverheadCalibration, default_calibration
from vispos.studies.design.coverage import moved_calibration
from vispos.studies.design.layout_models import layout_fix_models
from vispos.studies.design.missions import DesignMission
from vispos.studies.design.space import DesignSpace, Layout, designed_scenario
from vispos.studies.planning_problem import mission_path, planning_problem

__all__ = ["INFEASIBLE_S", "MissionModel", "mission_objective"]

INFEASIBLE_S = 1000.0
"""What a mission with no feasible plan under C_max costs in the objective (s): above any plan's cost."""
SEARCH_BOUND = "costs"
"""The lower bound the exact search prunes by (:func:`planning.search.pareto`): the cost-only one. The optimum is the
same with either; on the lab's missions (graphs of 200-800 nodes) the relaxation's pass took most of the search."""


def mission_objective(costs: Sequence[float | None]) -> float:
    """The mean cost (s) over the missions' planned ``costs``, :data:`INFEASIBLE_S` for each infeasible one (None)."""
    return float(np.mean([INFEASIBLE_S if c is None else c for c in costs]))


class MissionModel:
    """The mission objective of ``space`` over ``missions`` (the scenario's own first) under the bound ``cmax_cm2``
    (module docstring), with the calibration ``errors`` of catalogue cameras by name (default: their shipped
    calibrations')."""

    def __init__(
        self,
        space: DesignSpace,
        cmax_cm2: float,
        missions: Sequence[DesignMission],
        errors: dict[str, CalibrationErrors] | None = None,
    ) -> None:
        if not (math.isfinite(cmax_cm2) and cmax_cm2 > 0.0):
            raise ValueError(f"--cmax-cm2 must be a positive area, got {cmax_cm2}")
        if not missions:
            raise ValueError("the mission objective needs at least one mission")
        self.space, self.cmax_cm2, self.missions = space, float(cmax_cm2), list(missions)
        self.calibrations = [default_calibration(space.scenario, c.name) for c in space.catalogue]
        if errors:  # the catalogue cameras' calibration errors as built (vispos.studies.design.built)
            self.calibrations = [
                dataclasses.replace(c, errors=errors.get(c.camera, c.errors)) for c in self.calibrations
            ]
        self.paths = [self._path(m) for m in self.missions]

    def _path(self, mission: DesignMission) -> PlanPath | None:
        """The geometric path of ``mission`` for the scenario's first robot (None: the planner finds none), planned
        once: it depends on the room and the robot only, so every layout is planned on it."""
        sc = self.space.scenario
        try:
            return mission_path(dataclasses.replace(sc, mission=mission.mission), sc.robot())
        except PathError:
            return None

    def calibration(self, layout: Layout, i: int) -> OverheadCalibration:
        """The shipped calibration of camera ``i``'s catalogue entry, moved to where it hangs."""
        k = layout.lenses[i]
        return moved_calibration(self.calibrations[k], self.space.catalogue[k], layout.cameras[i])

    def costs_s(self, layout: Layout) -> list[float | None]:
        """The planned cost (s) of each mission with ``layout``, None where no plan meets C_max (or the planner
        finds no path)."""
        scenario = designed_scenario(self.space, layout)
        calibs = {c.name: self.calibration(layout, i) for i, c in enumerate(layout.cameras)}
        paths = [p for p in self.paths if p is not None]
        models = layout_fix_models(scenario, calibs, paths) if paths else {}
        out: list[float | None] = []
        for m, path in zip(self.missions, self.paths, strict=True):
            if path is None:
                out.append(None)
                continue
            problem = planning_problem(
                dataclasses.replace(scenario, mission=m.mission),
                None,
                self.cmax_cm2,
                calibrations=calibs,
                path=path,
                fix_models=models,
            )
            result = plan(problem.graph, "pareto", bound=SEARCH_BOUND)
            out.append(float(result.cost_s) if result.ok and result.cost_s is not None else None)
        return out

    def objective(self, x: np.ndarray) -> np.ndarray:
        """To minimise: the mean cost (s) over the missions of each layout vector (columns of ``x`` (D, S), or one
        (D,); :func:`mission_objective`), plus :data:`INFEASIBLE_S` per broken constraint (the missions are not
        planned then)."""
        X = np.asarray(x, dtype=float)
        cols = X[:, None] if X.ndim == 1 else X
        out = np.empty(cols.shape[1])
        for i in range(cols.shape[1]):
            layout = self.space.decode(cols[:, i])
            bad = self.space.violations(layout)
            value = INFEASIBLE_S if bad else mission_objective(self.costs_s(layout))
            out[i] = value + INFEASIBLE_S * bad
        return out[0] if X.ndim == 1 else out
