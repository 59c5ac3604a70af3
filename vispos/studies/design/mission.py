"""The mission objective: the planned cost (s) of the scenario's mission with a layout, by the exact (Pareto) search.

The planning problem is :func:`vispos.studies.planning_problem.planning_problem` on the designed scenario
(:func:`vispos.studies.design.space.designed_scenario`), its overhead cameras' calibrations the catalogue cameras'
shipped ones moved to where the designed cameras hang (:func:`vispos.studies.design.coverage.moved_calibration`, as the
coverage objective's models), planned on the models' predictions (no validated margin: the margins were validated
for the scenario's own installation). A layout whose mission has no feasible plan under C_max scores
:data:`INFEASIBLE_S`.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from uncertainty.overhead_errors import CalibrationErrors
from vision.overhead.calibration import OverheadCalibration, default_calibration
from vispos.studies.design.coverage import moved_calibration
from vispos.studies.design.space import DesignSpace, Layout, designed_scenario
from vispos.studies.planning_problem import planning_problem, run_method

__all__ = ["INFEASIBLE_S", "MissionModel"]

INFEASIBLE_S = 1000.0
"""The objective of a layout with no feasible plan of the mission under C_max (s): above any plan's cost."""


class MissionModel:
    """The mission objective of ``space`` under the bound ``cmax_cm2`` (module docstring), with the calibration
    ``errors`` of catalogue cameras by name (default: their shipped calibrations')."""

    def __init__(self, space: DesignSpace, cmax_cm2: float, errors: dict[str, CalibrationErrors] | None = None) -> None:
        if not (math.isfinite(cmax_cm2) and cmax_cm2 > 0.0):
            raise ValueError(f"--cmax-cm2 must be a positive area, got {cmax_cm2}")
        self.space, self.cmax_cm2 = space, float(cmax_cm2)
        self.calibrations = [default_calibration(space.scenario, c.name) for c in space.catalogue]
        if errors:  # the catalogue cameras' calibration errors as built (vispos.studies.design.built)
            self.calibrations = [
                dataclasses.replace(c, errors=errors.get(c.camera, c.errors)) for c in self.calibrations
            ]

    def calibration(self, layout: Layout, i: int) -> OverheadCalibration:
        """The shipped calibration of camera ``i``'s catalogue entry, moved to where it hangs."""
        k = layout.lenses[i]
        return moved_calibration(self.calibrations[k], self.space.catalogue[k], layout.cameras[i])

    def cost_s(self, layout: Layout) -> float | None:
        """The planned cost (s) of the mission with ``layout``, None when no plan meets C_max."""
        scenario = designed_scenario(self.space, layout)
        calibs = {c.name: self.calibration(layout, i) for i, c in enumerate(layout.cameras)}
        problem = planning_problem(scenario, None, self.cmax_cm2, calibrations=calibs)
        result = run_method(problem, "pareto")
        return float(result.cost_s) if result.ok and result.cost_s is not None else None

    def objective(self, x: np.ndarray) -> np.ndarray:
        """To minimise: the cost (s) of each layout vector (columns of ``x`` (D, S), or one (D,)), :data:`INFEASIBLE_S`
        when infeasible, plus that much again per broken constraint."""
        X = np.asarray(x, dtype=float)
        cols = X[:, None] if X.ndim == 1 else X
        out = np.empty(cols.shape[1])
        for i in range(cols.shape[1]):
            layout = self.space.decode(cols[:, i])
            bad = self.space.violations(layout)
            cost = None if bad else self.cost_s(layout)
            out[i] = (INFEASIBLE_S if cost is None else cost) + INFEASIBLE_S * bad
        return out[0] if X.ndim == 1 else out
