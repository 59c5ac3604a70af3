"""The designed room's mission executed closed-loop on rendered frames: does its plan hold C_max when it is driven?

The designed room is the nominal one (the drawing of ``designed.toml``), as the scenario's own mission is executed
(``vispos plan --execute``, the report's planning section): its cameras have no shipped calibration, so each is first
calibrated in place there by the real pipeline (:func:`vispos.studies.design.built.calibrate_in_place`, with the
per-frame noise characterised for the catalogue camera it copies). The scenario's mission is planned with those
calibrations (:func:`vispos.studies.planning_problem.planning_problem`) by the exact (Pareto) search, chance-
constrained when the scenario ships validated fix margins (:func:`~vispos.studies.planning_problem.default_margins`,
:func:`~vispos.studies.planning_problem.chance_constrained` at :data:`~vispos.studies.planning_problem.DEFAULT_RISK`;
actions fail at the rates the margins measured), and the plan is executed ``runs`` times
(:func:`vispos.studies.execute.execute`, seeds ``seed``, ``seed + 1``, ...; the real LED and sheet pipelines on
rendered frames, re-planning after a failed action). The margins were validated for the scenario's own cameras and
sheets; the designed ones are copies of them, hung elsewhere.

Reported: the plan, the runs, the runs whose executed 95 % area stayed under C_max at every path sample, the largest
executed area and the share of path samples (all runs pooled) whose truth was inside the predicted 95 % ellipse with
its Wilson interval (the samples of one run are correlated: it is optimistic).
"""

from __future__ import annotations

import time
from typing import Any

from planning.search import PlanResult
from vision.overhead.calibration import OverheadCalibration
from vispos.studies.design.built import calibrate_in_place
from vispos.studies.design.space import DesignSpace, Layout
from vispos.studies.execute import Execution, Replanner, execute, planned_actions, wilson_interval
from vispos.studies.planning_problem import default_margins, plan_mission, planning_problem

__all__ = ["execute_design", "execution_summary"]


def execute_design(
    space: DesignSpace, layout: Layout, text: str, source: str, cmax_cm2: float, seed: int, runs: int
) -> dict[str, Any]:
    """Plan the mission of the designed room (``layout`` of ``space``; scenario ``text`` from file ``source``) and
    execute it ``runs`` times (module docstring); ``validation.execution`` of ``design.json``."""
    from vispos.studies.campaign.runner import worker_state

    if runs < 1:
        raise ValueError(f"--execute-runs must be >= 1 to execute, got {runs}")
    t0 = time.monotonic()
    state = worker_state(source, text, seed, None)  # the nominal designed room
    calibs = {
        cam.name: OverheadCalibration.from_dict(
            calibrate_in_place(state, cam.name, space.catalogue[k].name, space.scenario, seed)
        )
        for cam, k in zip(layout.cameras, layout.lenses, strict=True)
    }
    model = planning_problem(state.nominal, None, cmax_cm2, calibrations=calibs)
    margins = default_margins(state.nominal)
    if margins is not None:
        model = model.with_success(margins.success)
    problem, result, margin = plan_mission(model, "pareto", margins)
    record: dict[str, Any] = {
        "plan": {
            "ok": result.ok,
            "reason": result.reason,
            "cost_s": result.cost_s,
            "max_area95_cm2": result.max_area95_cm2,
            "chance_constrained": margin is not None,
            "margin": None if margin is None else margin.to_dict(),
        },
        "cmax_cm2": float(cmax_cm2),
        "seeds": [],
        "runs": 0,
    }
    if isinstance(result, PlanResult) and result.ok:
        seeds = [int(seed) + r for r in range(runs)]
        executions = [
            execute(
                model,
                state.testbed,
                s,
                planned=planned_actions(problem, result),
                strategy="planned (pareto)",
                replanner=Replanner(problem, "pareto"),
            )
            for s in seeds
        ]
        record.update({"seeds": seeds, **execution_summary(executions)})
    record["wall_s"] = time.monotonic() - t0
    return record


def execution_summary(executions: list[Execution]) -> dict[str, Any]:
    """Over the runs: ``runs``, ``runs_under_cmax`` (no path sample's executed 95 % area above the runs' C_max),
    ``max_area95_cm2`` (the largest of any run), ``inside95`` (the pooled share of arrival samples with the truth
    inside the predicted 95 % ellipse, ``k``, ``n``, Wilson ``interval``) and each run's summary."""
    summaries = [e.summary() for e in executions]
    arrivals = [r for e in executions for r in e.arrivals()]
    k, n = sum(bool(r["inside95"]) for r in arrivals), len(arrivals)
    return {
        "runs": len(executions),
        "runs_under_cmax": sum(s["samples_above_cmax"] == 0 for s in summaries),
        "max_area95_cm2": max((s["max_area95_cm2"] for s in summaries), default=None),
        "inside95": {"fraction": k / n if n else None, "k": k, "n": n, "interval": wilson_interval(k, n)},
        "failed_actions": sum(s["failed_actions"] for s in summaries),
        "per_run": summaries,
    }
