"""The closed loop's motion margin of chance-constrained plans (docs/planning.md, "The closed loop's motion").

The planner propagates the covariance along the planned path with the planned turns and straight chords
(``planning.graph``); the closed loop (:mod:`vispos.studies.execute`) drives from its estimate, which every fix
moves: the next chord starts from a corrected heading and a pure-pursuit arc steers the estimate back onto the
chord's line, so the odometry's noise grows the covariance along slightly other directions than the plan's,
and the executed 95 % area on arrival at a path sample is the planned one times a ratio that scatters about 1.
Fixes drawn from the models (:class:`vispos.studies.execute.ModelFixes`: each reports exactly its prediction)
leave that ratio to the motion alone. Per run its largest value over the samples where the plan comes within
:data:`MOTION_FLOOR` of C_max is one draw of the motion margin; their quantiles
(:func:`planning.risk.quantile_table`) are :attr:`planning.risk.FixMargins.motion`, and a chance-constrained plan
holds C_max divided by the quantile at its per-event level (:func:`vispos.studies.planning_problem.
chance_constrained`). Measured on the scenario's mission, planned at several bounds; what it does not know is
another mission's path.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from typing import Any

import numpy as np

from planning.risk import FixMargins, quantile_table
from planning.search import PlanResult
from sim.scenario import Scenario
from vispos.progress import progress
from vispos.studies.execute import ModelFixes, execute, planned_actions
from vispos.studies.planning_problem import DEFAULT_RISK, PlanningProblem, chance_constrained, planning_problem

__all__ = ["DEFAULT_CMAX_CM2", "MOTION_FLOOR", "motion_margin", "motion_ratios"]

MOTION_FLOOR = 0.5
"""A run's motion ratio is taken at the path samples where the planned area is at least this fraction of C_max:
where a ratio near 1 can carry the executed area over the bound."""
DEFAULT_CMAX_CM2 = (300.0, 500.0, 800.0)
"""The bounds the scenario's mission is planned at to measure the motion margin."""


def motion_ratios(
    problem: PlanningProblem, result: PlanResult, runs: int, seed: int | np.random.SeedSequence
) -> np.ndarray:
    """``(runs,)``: per closed-loop run of the plan ``result`` of ``problem`` with :class:`ModelFixes` of
    ``problem``'s tables (no rendering), the largest ratio of the executed to the planned 95 % area on arrival
    at the path samples where the planned area is at least :data:`MOTION_FLOOR` times ``problem.cmax_cm2``
    (module docstring). ValueError for a plan that fails or never comes that near the bound."""
    if not result.ok:
        raise ValueError(f"the motion margin needs a feasible plan ({result.reason})")
    _, profile = problem.graph.check_sequence(result.actions)
    planned: dict[float, float] = {}
    for s, area in profile:
        planned.setdefault(round(s, 9), area)  # the first entry at a sample: the arriving covariance
    floor = MOTION_FLOOR * problem.cmax_cm2
    if max(planned.values()) < floor:
        raise ValueError(f"the plan stays below {floor:.0f} cm^2: no sample where its motion can matter")
    acts = planned_actions(problem, result)
    seq = seed if isinstance(seed, np.random.SeedSequence) else np.random.SeedSequence(seed)
    out = np.empty(int(runs))
    for k, child in enumerate(progress(seq.spawn(int(runs)), desc="motion margin", unit="run")):
        fixes_seed, run_seed = child.spawn(2)
        source = ModelFixes(problem, np.random.default_rng(fixes_seed))
        run = execute(problem, None, run_seed, planned=acts, source=source)
        out[k] = max(
            r["area95_cm2"] / planned[key]
            for r in run.arrivals()
            if planned.get(key := round(r["s_m"], 9), 0.0) >= floor
        )
    return out


def motion_margin(
    scenario: Scenario,
    margins: FixMargins,
    runs: int,
    seed: int,
    cmax_cm2: Sequence[float] = DEFAULT_CMAX_CM2,
    risk: float = DEFAULT_RISK,
) -> dict[str, Any]:
    """The motion margin of ``scenario``'s mission (module docstring): at each bound of ``cmax_cm2`` the exact
    chance-constrained plan with ``margins``' fix margins only (:func:`chance_constrained` at ``risk``), ``runs``
    closed-loop runs of it (:func:`motion_ratios`), the ratios pooled into a :func:`quantile_table` with
    ``plans`` (per bound: fixes, median and largest ratio) and ``source``."""
    fix_only = dataclasses.replace(margins, motion=None)
    seeds = np.random.SeedSequence(seed).spawn(len(cmax_cm2))
    ratios, plans = [], []
    for cmax, child in zip(cmax_cm2, seeds, strict=True):
        model = planning_problem(scenario, cmax_cm2=float(cmax)).with_success(margins.success)
        problem, result, margin = chance_constrained(model, "pareto", fix_only, risk)
        if not isinstance(result, PlanResult) or not result.ok:
            raise ValueError(f"no plan of the mission at C_max {cmax:g} cm^2 to measure the motion on")
        r = motion_ratios(problem, result, runs, child)
        ratios.append(r)
        plans.append(
            {"cmax_cm2": float(cmax), "fixes": margin.fixes, "median": float(np.median(r)), "max": float(r.max())}
        )
    table = quantile_table(np.concatenate(ratios), what="runs")
    source = {"scenario": scenario.name, "runs_per_plan": int(runs), "seed": int(seed), "risk": float(risk)}
    return {**table, "plans": plans, "source": source}
