"""``vispos plan``: plan the positioning actions along the scenario's mission path (paper section 5).

``vispos plan [--scenario F] [--robot R] [--method pareto|dp|fpas|conservative|simple] [--cmax-cm2 500]
[--step 0.1] [--risk 0.05] [--margins F | --no-margin] [--pa-answer P] [--execute [--fixes shared|independent]]
[--seed S] [--export-graph F.json] --out DIR``

The geometric path, the action tables and graph, and the search ``--method`` (or the simple strategy) are those
of :mod:`vispos.studies.planning_problem`, with the path sampled every ``--step`` m and the bound ``--cmax-cm2``.
A searched plan is chance-constrained (:func:`vispos.studies.planning_problem.chance_constrained`,
:mod:`planning.risk`): the predicted fixes are inflated by the validated margins (``--margins``, default the
scenario's shipped ``assets/calibration/<scenario>/fix_margins.json``), and the bound divided by its motion margin
(the closed loop's motion, ``vispos validate motion``), so that the probability that some executed fix comes out
beyond its inflated prediction or the motion beyond its margin is at most ``--risk``; ``--no-margin`` plans on the
models' predictions alone (the paper's plan). The simple strategy decides online and takes no margin.

Actions can fail (:mod:`planning.reliability`): each attempt succeeds with the detection rate that validation
measured in its band (the ``success`` tables of the margins file; none with ``--no-margin``), an overhead one
also only if the overhead service answers (``--pa-answer``, default 1). The searches minimise the expected cost
of actions tried until they succeed; ``--execute`` plans again from the current belief after a failure.

Outputs in ``--out``: ``plan.json`` with the stable keys of docs/planning.md (``method``, ``ok``, ``reason``,
``cost_s``, ``actions`` = list of ``{node, s_m, type, aid}``, ``max_area95_cm2``, ``profile`` = list of ``{s_m,
area95_cm2}``; ``expected_cost_s`` and ``p_success``, null for the simple strategy), ``success`` (the service's
``answer`` probability and the success of one attempt per sensor and band) plus extras (path length, node and edge
counts, timings, the graph's ``c0``, the mission's ``cmax_cm2``, the search's statistics, ``risk`` and ``margin``:
the factors per sensor, the closed loop's motion factor and the bound the plan holds (``cmax_planned_cm2``), the
per-event quantile level, the fixes assumed and planned, the risk bound and where the margins came from; null
without a margin).
``--export-graph F`` writes ``ActionGraph.to_json`` (re-check any plan with ``ActionGraph.from_json`` +
``check_sequence``). ``--execute`` runs the closed loop in the testbed
(:mod:`vispos.studies.execute`) for the planned sequence (or the simple strategy's online decisions with
``--method simple``) AND the simple strategy, and writes ``execution.json``, ``fig14_plan.png`` and
``fig15_execution.png``.

Exit codes: 0 a feasible plan (``ok`` true); 1 no feasible sequence under C_max (``plan.json`` says why,
``ok`` false; for ``simple``: C_max exceeded); 2 bad input (unknown method, C_max <= 0, bad step, unknown
robot, a goal the path planner cannot reach, a risk outside (0, 0.5), an answer probability outside (0, 1], no
margins for the scenario and no ``--no-margin``, a margins file that is missing or malformed, unwritable output).
"""

from __future__ import annotations

import argparse
import math
import time
from pathlib import Path
from typing import Any

from planning.reliability import SuccessRates
from planning.search import PlanResult
from planning.simple import SimpleResult
from sim.scenario import load_scenario
from vision.atomic import write_files_atomically
from vispos.files import ensure_parent, write_json
from vispos.report.planning import fig14, fig15
from vispos.studies.execute import run_both
from vispos.studies.planning_problem import (
    DEFAULT_RISK,
    MARGINS_FILE,
    METHODS,
    PlanningProblem,
    default_margins,
    load_margins,
    plan_mission,
    plan_record,
    planning_problem,
)

__all__ = ["add_parser", "execute_and_report", "plan_command", "write_json"]


def add_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Register ``plan`` (``func`` = :func:`plan_command`)."""
    p = subparsers.add_parser(
        "plan",
        description="Build the mission's geometric path and action graph, run a planning method (or the "
        "simple strategy), write plan.json; optionally execute it in the testbed. Exit 0 feasible, "
        "1 no feasible sequence under C_max, 2 bad input.",
    )
    p.add_argument(
        "--scenario",
        metavar="FILE",
        default=None,
        help="scenario TOML file (default: the embedded assets/scenarios/lab.toml)",
    )
    p.add_argument("--robot", metavar="NAME", default=None, help="robot (default: the scenario's first)")
    p.add_argument(
        "--method",
        default="pareto",
        metavar="M",
        help=f"one of {', '.join(METHODS)} (default: pareto, the exact search)",
    )
    p.add_argument(
        "--cmax-cm2",
        type=float,
        default=500.0,
        metavar="A",
        help="bound on the 95 %% ellipse area along the path, cm^2 (default: 500)",
    )
    p.add_argument(
        "--step", type=float, default=0.1, metavar="M", help="path sampling step, m, 0.02 to 1 (default: 0.1)"
    )
    p.add_argument(
        "--risk",
        type=float,
        default=DEFAULT_RISK,
        metavar="P",
        help="bound on the probability that an executed fix comes out beyond its validated margin, in (0, 0.5) "
        f"(default: {DEFAULT_RISK})",
    )
    margin = p.add_mutually_exclusive_group()
    margin.add_argument(
        "--margins",
        metavar="FILE",
        default=None,
        help="fix margins from `vispos validate margins` (default: the scenario's shipped ones)",
    )
    margin.add_argument(
        "--no-margin", action="store_true", help="plan on the models' predicted fixes alone (the paper's plan)"
    )
    p.add_argument(
        "--pa-answer",
        type=float,
        default=1.0,
        metavar="P",
        help="probability that the overhead cameras' service answers a request, in (0, 1] (default: 1)",
    )
    p.add_argument(
        "--execute",
        action="store_true",
        help="also run the closed loop in the testbed (planned and simple), write execution.json and Figs. 14 and 15",
    )
    p.add_argument(
        "--fixes",
        choices=("shared", "independent"),
        default="shared",
        help="--execute: the estimate keeps one systematic-error state per aid, shared by its fixes (default), or "
        "merges every fix as independent (eq. 23)",
    )
    p.add_argument("--seed", type=int, default=0, help="seed of the execution's noise and frames (default: 0)")
    p.add_argument("--export-graph", metavar="F", default=None, help="write the action graph as JSON to F")
    p.add_argument("--out", metavar="DIR", required=True, help="output folder")
    p.set_defaults(func=plan_command)
    return p


def plan_command(args: argparse.Namespace) -> int:
    """Handler of ``plan`` (module docstring)."""
    if args.method not in METHODS:
        raise ValueError(f"--method: unknown planning method {args.method!r}; known: {', '.join(METHODS)}")
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise ValueError(f"--out {args.out!r} is a file; give a folder")
    if not (math.isfinite(args.risk) and 0.0 < args.risk < 0.5):
        raise ValueError(f"--risk must be a probability in (0, 0.5), got {args.risk}")
    if not (math.isfinite(args.pa_answer) and 0.0 < args.pa_answer <= 1.0):
        raise ValueError(f"--pa-answer must be a probability in (0, 1], got {args.pa_answer}")
    scenario = load_scenario(args.scenario)
    margins = None
    if not (args.no_margin or args.method == "simple"):
        margins = load_margins(args.margins) if args.margins else default_margins(scenario)
        if margins is None:
            raise ValueError(
                f"no validated fix margins for scenario {scenario.name!r} (assets/calibration/{scenario.name}/"
                f"{MARGINS_FILE}): give --margins FILE (made by `vispos validate margins`) or --no-margin"
            )
    rates = (SuccessRates() if margins is None else margins.success).with_answer(args.pa_answer)
    model = planning_problem(scenario, args.robot, args.cmax_cm2, args.step).with_success(rates)
    t0 = time.perf_counter()
    problem, result, margin = plan_mission(model, args.method, margins, args.risk)  # with a margin: all its rounds
    search_ms = 1e3 * (time.perf_counter() - t0)
    out.mkdir(parents=True, exist_ok=True)
    if args.export_graph:
        target = Path(args.export_graph)
        ensure_parent(target)
        write_files_atomically([(target, problem.graph.to_json().encode("utf-8"))])
    record = plan_record(problem, result, search_ms)
    record["cmax_cm2"] = model.cmax_cm2  # the mission's; the plan's graph may hold a tighter one (margin)
    record["risk"] = None if margin is None else margin.risk
    record["margin"] = None if margin is None else margin.to_dict()
    record["success"] = {
        "answer": rates.answer,
        "bands": {sensor: rates.band_probabilities(sensor) for sensor in rates.tables},
    }
    write_json(out / "plan.json", record)
    cost = "-" if result.cost_s is None else f"{result.cost_s:.2f} s"
    expected = getattr(result, "expected_cost_s", None)
    if expected is not None:
        cost += f" (expected {expected:.2f} s, P(no failure) {result.p_success:.3f})"
    area = "-" if result.max_area95_cm2 is None else f"{result.max_area95_cm2:.1f} cm^2"
    print(
        f"plan {args.method}: ok={result.ok} cost={cost} max area95={area} "
        f"({len(problem.graph.nodes)} nodes, {len(problem.graph.edge_arrays)} edges, path "
        f"{problem.path.length:.2f} m){'' if result.ok else ': ' + result.reason}"
    )
    if margin is not None:
        print(f"margin: {margin.describe()}")
    if args.execute:
        # the simple strategy runs on the models' own predictions; a chance-constrained plan on its inflated graph
        print(
            execute_and_report(model, result, out, args.seed, plan_problem=problem, shared_bias=args.fixes == "shared")
        )
    return 0 if result.ok else 1


def execute_and_report(
    problem: PlanningProblem,
    result: PlanResult | SimpleResult,
    out: Path,
    seed: int,
    plan_problem: PlanningProblem | None = None,
    shared_bias: bool = True,
) -> str:
    """``vispos plan --execute``: execute the planned sequence (when ``result`` is a feasible plan on
    ``plan_problem``'s graph, default ``problem``'s) and the simple strategy (on ``problem``) in one testbed,
    write ``execution.json``, ``fig14_plan.png`` and ``fig15_execution.png`` in ``out``; returns a one-line
    summary per run; ``shared_bias`` as in :func:`vispos.studies.execute.execute`."""
    runs = run_both(problem, result, seed, plan_problem=plan_problem, shared_bias=shared_bias)
    write_json(
        out / "execution.json",
        {"seed": seed, "cmax_cm2": problem.cmax_cm2, "executions": {k: v.to_dict() for k, v in runs.items()}},
    )
    fig14(
        plan_problem or problem,
        result if isinstance(result, PlanResult) else None,
        runs.get("planned"),
        out / "fig14_plan.png",
        problem.cmax_cm2,
    )
    fig15(runs, problem.cmax_cm2, out / "fig15_execution.png")
    lines = []
    for key, run in runs.items():
        s = run.summary()
        lines.append(
            f"executed {key}: cost {s['cost_s']:.2f} s, {s['actions']} actions ({s['failed_actions']} "
            f"failed), max area95 {s['max_area95_cm2']:.1f} cm^2, {s['samples_above_cmax']} samples above "
            f"C_max, truth inside 95 % ellipse at {100 * s['inside95_fraction']:.1f} % of {s['samples']} "
            f"samples, mean NEES {s['mean_nees']:.2f}"
        )
    return "\n".join(lines)
