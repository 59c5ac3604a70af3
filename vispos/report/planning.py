"""Report section of positioning-action planning (paper 5): Fig. 14 (the planned sequence on the
map) and Fig. 15 (uncertainty and cost along the path, planned vs. simple, from the closed-loop execution)."""

from __future__ import annotations

import math
import time
from pathlib import Path
from typing import Any

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.lines import Line2D
from matplotlib.patches import Polygon

from planning.search import PlanResult
from planning.simple import SimpleResult
from uncertainty.consistency import binomial_interval
from uncertainty.ellipse import ellipse_points
from vispos.report.context import Context
from vispos.report.html import Claim, Figure, Section, Table
from vispos.report.layout import draw_layout
from vispos.report.over_seeds import SeedComparison, interval_text
from vispos.studies.execute import Execution, run_both
from vispos.studies.planning_problem import (
    DEFAULT_RISK,
    METHODS,
    Margin,
    PlanningProblem,
    chance_constrained,
    default_margins,
    planning_problem,
    run_method,
)

__all__ = ["ELLIPSE_MAGNIFICATION", "TYPE_COLOURS", "fig14", "fig15", "planning_section"]

ELLIPSE_MAGNIFICATION = 5.0
ELLIPSE_EVERY_M = 0.5
NODE_LANE_M = 0.12
TYPE_COLOURS = {"overhead": "#2f6fc0", "landmark": "#b0007a", "overhead+landmark": "#1b9e77"}
RUN_COLOURS = {"planned": "#d95f02", "simple": "#4a5570"}
CMAX_CM2 = 500.0
EXECUTION_SEEDS = 20
EXECUTION_SEEDS_QUICK = 1
DPI = 110


FIG15_MEASURES = {
    "cost_s": "positioning cost (s)",
    "actions": "actions (requests)",
    "failed_actions": "failed actions",
    "replans": "plans made again after a failure",
    "max_area95_cm2": "peak area95 (cm²)",
    "samples_above_cmax": "samples above C_max",
    "inside95_fraction": "truth inside 95 % (fraction of samples)",
}
"""What :func:`planning_section` compares over the seeds (``Execution.summary`` keys)."""


def fig14(
    problem: PlanningProblem,
    result: PlanResult | None,
    execution: Execution | None,
    path: Path,
    cmax_cm2: float | None = None,
) -> None:
    """Fig. 14: the map, the path, every action node (marker area by cost, colour by aid type; each type on a
    lane :data:`NODE_LANE_M` beside the path: overhead right of the travel direction, landmark on it,
    combination left), the chosen sequence (black rings) and the predicted 95 % ellipses of the executed plan every
    :data:`ELLIPSE_EVERY_M` m, magnified :data:`ELLIPSE_MAGNIFICATION` times. ``cmax_cm2``: the mission's bound
    where the plan's graph holds a tighter one (a motion margin, :mod:`planning.risk`)."""
    fig, ax = plt.subplots(figsize=(10, 5.6))
    draw_layout(ax, problem.scenario, show_robots=False)
    pts = problem.path.points
    ax.plot(pts[:, 0], pts[:, 1], "-", color="0.2", lw=1.2, zorder=8)
    nodes = [n for n in problem.graph.nodes if n.has_action]
    s_path, hd = np.asarray(problem.path.s), np.asarray(problem.path.headings)
    for k, (typ, colour) in enumerate(TYPE_COLOURS.items()):
        sel = [n for n in nodes if n.type == typ]
        if sel:
            # each type on its own lane beside the path, so that nodes at one sample do not hide each other
            h = hd[np.searchsorted(s_path, [n.s_m for n in sel]).clip(0, len(hd) - 1)]
            lane = NODE_LANE_M * (k - 1) * np.column_stack([-np.sin(h), np.cos(h)])
            xy = np.array([n.pose[:2] for n in sel]) + lane
            ax.scatter(
                xy[:, 0],
                xy[:, 1],
                s=[6.0 * n.cost_s for n in sel],
                color=colour,
                alpha=0.35,
                edgecolors="none",
                zorder=9,
            )
    if result is not None and result.ok:
        chosen = [problem.graph.node(a) for a in result.actions]
        xy = np.array([n.pose[:2] for n in chosen])
        ax.scatter(
            xy[:, 0],
            xy[:, 1],
            s=[14.0 * n.cost_s for n in chosen],
            facecolors="none",
            edgecolors="k",
            linewidths=1.4,
            zorder=11,
        )
    if execution is not None:
        last = -np.inf
        for row, mean, C in zip(execution.rows, execution.estimate, execution.cov, strict=True):
            if row["event"] == "arrive" and row["s_m"] - last >= ELLIPSE_EVERY_M - 1e-9:
                last = row["s_m"]
                E = ellipse_points(mean[:2], ELLIPSE_MAGNIFICATION**2 * np.asarray(C)[:2, :2])
                ax.add_patch(Polygon(E, closed=True, fill=False, edgecolor=RUN_COLOURS["planned"], lw=0.8, zorder=10))
    handles = [
        Line2D([], [], ls="", marker="o", color=c, alpha=0.6, label=f"{t} action") for t, c in TYPE_COLOURS.items()
    ]
    handles += [
        Line2D([], [], ls="", marker="o", mfc="none", mec="k", label="chosen sequence"),
        Line2D(
            [], [], color=RUN_COLOURS["planned"], label=f"predicted 95 % ellipse (executed) x{ELLIPSE_MAGNIFICATION:g}"
        ),
    ]
    ax.legend(handles=handles, loc="upper left", fontsize=7, framealpha=0.9)
    method = result.method if result is not None else "-"
    bound = f"C_max = {problem.cmax_cm2:g} cm²"
    if cmax_cm2 is not None and cmax_cm2 != problem.cmax_cm2:
        bound = f"C_max = {cmax_cm2:g} cm², planned under {problem.cmax_cm2:.1f} cm²"
    ax.set_title(f"Fig. 14: action nodes (size ~ cost) and the {method} sequence, {bound}", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=DPI)
    plt.close(fig)


def fig15(runs: dict[str, Execution], cmax_cm2: float, path: Path) -> None:
    """Fig. 15: (A) predicted 95 % area on arrival at each path sample with the C_max line and (B) the
    cumulative positioning cost along the path, for each executed strategy (failed actions marked x)."""
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(9, 6.4), sharex=True)
    for key, run in runs.items():
        colour = RUN_COLOURS.get(key, "C0")
        arr = run.arrivals()
        s = [r["s_m"] for r in arr]
        a1.plot(s, [r["area95_cm2"] for r in arr], "-", color=colour, lw=1.2, label=run.strategy)
        a2.step(
            [r["s_m"] for r in run.rows],
            [r["cost_s"] for r in run.rows],
            where="post",
            color=colour,
            label=f"{run.strategy}: {run.summary()['cost_s']:.1f} s",
        )
        bad = [r for r in run.rows if r["event"] == "action" and not r["ok"]]
        if bad:
            a2.plot(
                [r["s_m"] for r in bad],
                [r["cost_s"] for r in bad],
                "x",
                color=colour,
                ms=7,
                label=f"{run.strategy}: failed actions ({len(bad)})",
            )
    a1.axhline(cmax_cm2, color="r", ls="--", lw=1.0, label=f"C_max = {cmax_cm2:g} cm²")
    a1.set_ylabel("predicted area95 (cm²)")
    a1.set_title("Fig. 15: closed-loop execution, planned vs. simple strategy", fontsize=10)
    a1.legend(fontsize=8)
    a2.set_xlabel("path length s (m)")
    a2.set_ylabel("cumulative cost (s)")
    a2.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=DPI)
    plt.close(fig)


def n_actions(result: PlanResult | SimpleResult) -> int:
    """Actions of a plan, attempts of the simple strategy."""
    return len(result.actions) if isinstance(result, PlanResult) else len(result.attempts)


def planning_section(ctx: Context) -> Section:
    """Plan the default mission with every method, execute the exact plan and the simple strategy, and
    build Figs. 14 and 15 with their tables."""
    section = Section("planning", "Positioning-action planning (paper 5): Figs. 14 and 15")
    margins = default_margins(ctx.scenario)
    problem = planning_problem(ctx.scenario, cmax_cm2=CMAX_CM2)
    if margins is not None:  # actions fail at the rates validation measured (planning.reliability)
        problem = problem.with_success(margins.success)
    rows, results = [], {}
    for method in METHODS:
        t0 = time.perf_counter()
        res = run_method(problem, method)
        ms = 1e3 * (time.perf_counter() - t0)
        results[method] = res
        rows.append([method, res.ok, res.cost_s, res.max_area95_cm2, n_actions(res), round(ms, 1), res.reason or "-"])
    best = results["pareto"]
    margin: Margin | None = None
    plan_problem, executed = problem, best
    if margins is not None:
        plan_problem, executed, margin = chance_constrained(problem, "pareto", margins, DEFAULT_RISK)
    rng = ctx.rng("planning")
    seeds = [int(v) for v in rng.integers(2**32, size=EXECUTION_SEEDS_QUICK if ctx.quick else EXECUTION_SEEDS)]
    all_runs = [run_both(problem, executed, seed, testbed=ctx.testbed, plan_problem=plan_problem) for seed in seeds]
    runs = all_runs[0]
    fig14(plan_problem, executed, runs.get("planned"), ctx.path("planning/fig14_plan.png"), problem.cmax_cm2)
    fig15(runs, problem.cmax_cm2, ctx.path("planning/fig15_execution.png"))
    summaries = [{key: run.summary() for key, run in rs.items()} for rs in all_runs]
    per_seed = [(seed, s) for seed, ss in zip(seeds, summaries, strict=True) for s in ss.values()]
    pooled = {}
    for key in runs:
        arr = [r for rs in all_runs for r in rs[key].arrivals()]
        pooled[key] = {
            "inside95_fraction": float(np.mean([r["inside95"] for r in arr])),
            "samples": len(arr),
            "runs_above_cmax": sum(ss[key]["samples_above_cmax"] > 0 for ss in summaries),
        }
    section.paragraphs.append(
        f"Mission of scenario {ctx.scenario.name!r}: a {problem.path.length:.2f} m generalized-Voronoi path "
        f"({len(problem.path)} samples), {len(problem.graph.nodes)} action nodes (overhead cameras with their "
        f"shipped calibrations, LEDs occluded by obstacles excluded; landmarks after turning to face them, line of "
        f"sight checked; combinations), {len(problem.graph.edge_arrays)} edges, C_max = {problem.cmax_cm2:g} cm². "
        "The simple strategy acts when the area exceeds the threshold (= C_max, as in the paper). Execution: "
        "kinematic, odometry noise drawn from the model, real LED and landmark pipelines on rendered frames; each "
        "fix is merged with the covariance its pipeline reports (the two-level total, docs/error-model.md), and "
        "the plan's fixes are predicted by the same models at the nominal poses, so where an executed fix comes "
        "out larger than predicted the executed area can pass C_max. "
        + _margin_text(margin, best, executed)
        + " Pooled over the seeds: "
        + "; ".join(
            f"{k}: truth inside the 95 % ellipse at {100 * v['inside95_fraction']:.1f} % of {v['samples']} "
            f"samples, C_max exceeded in {v['runs_above_cmax']} of {len(seeds)} run(s)"
            for k, v in pooled.items()
        )
        + "."
    )
    section.tables.append(
        Table(
            "Methods on the model (cost in s, max area95 in cm², time in ms).",
            ["method", "ok", "cost (s)", "max area95 (cm2)", "actions", "time (ms)", "reason"],
            rows,
        )
    )
    cols = [
        "seed",
        "strategy",
        "cost (s)",
        "actions",
        "failed",
        "replans",
        "max area95 (cm2)",
        "samples > C_max",
        "samples",
        "truth inside 95 % (%)",
        "mean NEES (3 dof)",
        "RMS error (cm)",
    ]
    section.tables.append(
        Table(
            f"Closed-loop execution in the testbed, {len(seeds)} seed(s) (the figures show the first).",
            cols,
            [
                [
                    seed,
                    s["strategy"],
                    s["cost_s"],
                    s["actions"],
                    s["failed_actions"],
                    s["replans"],
                    s["max_area95_cm2"],
                    s["samples_above_cmax"],
                    s["samples"],
                    100 * s["inside95_fraction"],
                    s["mean_nees"],
                    s["rms_error_xy_cm"],
                ]
                for seed, s in per_seed
            ],
        )
    )
    section.figures += [
        Figure(
            "planning/fig14_plan.png",
            "Fig. 14: the map, the path, the action nodes (marker area by cost, colour "
            "by aid type), the exact (pareto) sequence (black rings) and the executed predicted 95 % ellipses "
            f"magnified {ELLIPSE_MAGNIFICATION:g} times.",
        ),
        Figure(
            "planning/fig15_execution.png",
            "Fig. 15: predicted 95 % area along the path with C_max, and the "
            "cumulative positioning cost, planned vs. simple, from the closed-loop execution.",
        ),
    ]
    comparison = None
    if "planned" in runs:
        strategies = ("planned", "simple")
        comparison = SeedComparison({k: [ss[k] for ss in summaries] for k in strategies}, FIG15_MEASURES, strategies)
        section.tables.append(
            comparison.table(
                f"Fig. 15 over {len(seeds)} seed(s): mean per run and its bootstrap 95 % interval, and the paired "
                "difference (the same seed gives both strategies their own odometry and frame noise).",
                {"actions": 2, "failed_actions": 2, "replans": 2, "samples_above_cmax": 2, "inside95_fraction": 3},
            )
        )
    data: dict[str, Any] = {
        "methods": {
            m: (r.to_dict() if not isinstance(r, PlanResult) else r.to_dict(problem.graph)) for m, r in results.items()
        },
        "execution": [{"seed": seed, **s} for seed, s in per_seed],
        "pooled": pooled,
        "seeds": seeds,
    }
    data["margin"] = None if margin is None else margin.to_dict()
    data["over_seeds"] = None if comparison is None else comparison.to_dict()
    section.claims += _claims(problem, best, pooled, len(seeds), margin, executed, comparison)
    section.data = data
    return section


def _margin_text(margin: Margin | None, best: PlanResult | SimpleResult, executed: PlanResult | SimpleResult) -> str:
    """What the executed plan is: the model's exact plan, or its chance-constrained twin (docs/planning.md)."""
    if margin is None:
        return "The executed plan is the model's exact plan (no validated margins for this scenario)."
    cost = "-" if executed.cost_s is None else f"{executed.cost_s:.2f} s"
    model = "-" if best.cost_s is None else f"{best.cost_s:.2f} s"
    expected = getattr(executed, "expected_cost_s", None)
    failing = (
        ""
        if expected is None
        else f" (expected {expected:.2f} s with the validated failure rates, all its actions succeeding at the first "
        f"attempt with probability {executed.p_success:.3f}; after a failure the robot plans again from its belief)"
    )
    return (
        f"The executed plan is chance-constrained (risk {margin.risk:g}, docs/planning.md): {margin.describe()}; "
        f"it costs {cost}{failing} against {model} for the model's exact plan."
    )


def _claims(
    problem: PlanningProblem,
    best: PlanResult | SimpleResult,
    pooled: dict[str, dict[str, Any]],
    runs: int,
    margin: Margin | None,
    executed: PlanResult | SimpleResult,
    comparison: SeedComparison | None,
) -> list[Claim]:
    """The summary's rows: the exact plan on the model, its chance-constrained twin, and what execution on
    rendered frames made of the executed one."""
    cmax = f"<= C_max = {problem.cmax_cm2:g} cm²"
    claims = [
        Claim(
            "exact (pareto) plan of the mission on the model",
            f"cost {best.cost_s:.2f} s, max area95 {best.max_area95_cm2:.1f} cm²"
            if best.ok
            else f"none: {best.reason}",
            cmax,
            bool(best.ok),
        )
    ]
    if margin is not None and best.ok and executed.ok and best.cost_s and executed.cost_s is not None:
        extra = executed.cost_s / best.cost_s - 1.0
        claims.append(
            Claim(
                f"chance-constrained plan (risk {margin.risk:g}) costs little more than the model's optimum",
                f"{executed.cost_s:.2f} s ({100 * extra:+.1f} %), "
                + ", ".join(f"{k} x{v:.3f}" for k, v in margin.factors.items())
                + ("" if margin.motion_factor is None else f", motion x{margin.motion_factor:.4f}"),
                "<= +10 %",
                extra <= 0.10,
            )
        )
    if "planned" in pooled:
        under = runs - pooled["planned"]["runs_above_cmax"]
        ci = binomial_interval(under, runs)
        claims.append(
            Claim(
                "executed plan stays under C_max at every path sample (closed loop, rendered frames)",
                f"in {under} of {runs} run(s) (Clopper-Pearson [{ci.lo:.2f}, {ci.hi:.2f}])",
                "in >= 95 % of the runs (19 of 20)",
                under >= math.ceil(0.95 * runs),
            )
        )
    if comparison is not None:
        cost, failed = comparison.stats["cost_s"], comparison.stats["failed_actions"]
        claims.append(
            Claim(
                f"Fig. 15: the plan costs less than the simple strategy (paired, {comparison.seeds} seed(s))",
                f"simple - planned {interval_text(cost['difference'], 2)} s; failed actions per run: planned "
                f"{interval_text(failed['planned'], 2)}, simple {interval_text(failed['simple'], 2)}",
                "> 0 s",
                comparison.favours("cost_s", "planned"),
            )
        )
    claims += [
        Claim(
            f"{key} strategy executed: truth inside its 95 % ellipse",
            f"{100 * v['inside95_fraction']:.1f} % of {v['samples']} samples (correlated along the path)",
            "-",
            None,
        )
        for key, v in pooled.items()
    ]
    return claims
