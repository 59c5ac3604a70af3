"""Report section of the agents (paper 4.3): Fig. 9 (positioning with and without negotiation along a path)
and Fig. 10 (cooperative positioning of robot A by robot B), both run with real agents over UDP on loopback
(:mod:`vispos.agents.experiments`) on the report's testbed."""

from __future__ import annotations

import asyncio
import json
from pathlib import Path
from typing import Any

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.patches import Polygon

from sim.scenario import Scenario
from uncertainty.ellipse import ellipse_points
from vispos.agents.experiments import Fig9Config, Fig10Config, run_fig9, run_fig10
from vispos.agents.world import SceneRenderer
from vispos.progress import progress
from vispos.report.context import Context
from vispos.report.html import Claim, Figure, Section, Table
from vispos.report.layout import draw_layout
from vispos.report.over_seeds import SeedComparison, interval_text
from vispos.report.overhead import section_calibration

__all__ = ["agents_section", "fig9_figure", "fig10_figure"]

DPI = 110
STYLE = {"negotiation": ("tab:blue", "-"), "first_available": ("tab:red", "--")}


def fig9_figure(scenario: Scenario, data: dict[str, Any], path: Path) -> None:
    """Fig. 9: A the path and the positioning requests of both strategies (x: unsuccessful, +: every bid
    declined), C the 95 % area
    against the travelled distance (solid: negotiation, dashed: first available)."""
    fig, (ax_a, ax_c) = plt.subplots(1, 2, figsize=(14.0, 4.8), gridspec_kw={"width_ratios": [1.6, 1.0]})
    draw_layout(ax_a, scenario, show_robots=False)
    xy = np.asarray(data["path"])
    ax_a.plot(xy[:, 0], xy[:, 1], color="0.3", lw=1.0, zorder=5, label="path")
    for key, (colour, _style) in STYLE.items():
        log = data[key]["request_log"]
        ok = np.array([r["xy"] for r in log if r["ok"]]).reshape(-1, 2)
        bad = np.array([r["xy"] for r in log if not r["ok"] and r["reason_kind"] != "declined"]).reshape(-1, 2)
        declined = np.array([r["xy"] for r in log if r["reason_kind"] == "declined"]).reshape(-1, 2)
        ax_a.scatter(ok[:, 0], ok[:, 1], s=22, color=colour, zorder=6, label=f"{key}: positioned")
        ax_a.scatter(bad[:, 0], bad[:, 1], s=40, marker="x", color=colour, zorder=6, label=f"{key}: unsuccessful")
        if len(declined):
            ax_a.scatter(
                declined[:, 0], declined[:, 1], s=40, marker="+", color=colour, zorder=6, label=f"{key}: bids declined"
            )
    ax_a.legend(loc="upper left", fontsize=7)
    ax_a.set_title("Fig. 9A/B: path and positioning requests")
    for key, (colour, style) in STYLE.items():
        prof = data[key]["profile"]
        ax_c.plot(
            [p["d_m"] for p in prof],
            [p["area95_cm2"] for p in prof],
            style,
            color=colour,
            label=f"{key} ({data[key]['requests']} requests, {data[key]['failed']} unsuccessful)",
        )
    ax_c.axhline(data["config"]["request_area95_cm2"], color="0.5", lw=0.8, ls=":", label="request threshold")
    ax_c.set_xlabel("travelled distance (m)")
    ax_c.set_ylabel("95 % position ellipse area (cm²)")
    ax_c.set_title("Fig. 9C: uncertainty along the path")
    ax_c.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=DPI)
    plt.close(fig)


def _ellipse(ax: Any, step: dict[str, Any], colour: str, label: str, scale: float = 1.0) -> None:
    pts = ellipse_points(np.asarray(step["pose"][:2]), np.asarray(step["cov"]))
    centre = np.asarray(step["pose"][:2])
    ax.add_patch(
        Polygon(centre + scale * (pts - centre), closed=True, fill=False, ec=colour, lw=1.4, zorder=7, label=label)
    )


def fig10_figure(scenario: Scenario, data: dict[str, Any], path: Path) -> None:
    """Fig. 10: the robots at their true poses, A's prior, the PA bids for A, B's pose after its PA contract,
    and A's pose composed by B (95 % ellipses)."""
    fig, ax = plt.subplots(figsize=(7.5, 5.5))
    draw_layout(
        ax,
        scenario,
        {data["robot_a"]: np.asarray(data["true_pose_a"]), data["robot_b"]: np.asarray(data["true_pose_b"])},
    )
    _ellipse(ax, data["a_prior"], "0.5", f"A prior ({data['a_prior']['area95_cm2']:.3g} cm²)")
    steps = {s["step"]: s for s in data["steps"]}
    colours = {"own_merged": "tab:green", "composed": "tab:blue"}
    labels = {"own_merged": "B after its PA contract", "composed": "A composed by B"}
    for name, colour in colours.items():
        if name in steps and "cov" in steps[name]:
            _ellipse(ax, steps[name], colour, f"{labels[name]} ({steps[name]['area95_cm2']:.3g} cm²)")
    for bidder, bid in data["bids"].items():
        if bidder.startswith("pa_"):
            ax.plot([], [], " ", label=f"bid of {bidder}: {bid['area95_cm2']:.3g} cm²")
    b_bid = data["bids"].get(data["robot_b"])
    if b_bid:
        ax.plot([], [], " ", label=f"bid of {data['robot_b']}: {b_bid['area95_cm2']:.3g} cm²")
    a, b = np.asarray(data["true_pose_a"]), np.asarray(data["true_pose_b"])
    lo, hi = np.minimum(a[:2], b[:2]) - 1.2, np.maximum(a[:2], b[:2]) + 1.2
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    ax.set_title(f"Fig. 10: cooperative positioning of {data['robot_a']} (A) by {data['robot_b']} (B)")
    for text in ax.texts:  # layout labels outside the zoomed window stay out
        text.set_clip_on(True)
    ax.legend(loc="lower left", fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=DPI)
    plt.close(fig)


def _fig9_rows(data: dict[str, Any]) -> list[list[Any]]:
    return [
        [
            key,
            d["requests"],
            d["successful"],
            d["failed"],
            d["declined"],
            round(d["peak_area95_cm2"], 1),
            round(d["mean_area95_cm2"], 1),
            round(d["final_error_cm"], 2),
            d["positioning_wall_s"],
        ]
        for key, d in ((k, data[k]) for k in ("negotiation", "first_available"))
    ]


def _bids_text(bids: dict[str, Any]) -> str:
    return ", ".join(
        f"{name} {bid['area95_cm2']:.2f} cm²" for name, bid in sorted(bids.items(), key=lambda kv: kv[1]["area95_cm2"])
    )


def _area(value: float) -> float:
    """An area (cm²) to three significant figures: A's prior is hundreds, a camera's fix tenths, a relative
    measurement thousandths."""
    return float(f"{value:.3g}")


def _fig10_rows(data: dict[str, Any]) -> list[list[Any]]:
    rows = [["A prior", "-", _area(data["a_prior"]["area95_cm2"]), data["a_prior"]["true_error_cm"]]]
    for bidder, bid in data["bids"].items():
        rows.append([f"bid of {bidder}", "predicted", _area(bid["area95_cm2"]), "-"])
    for step in data["steps"]:
        rows.append(
            [
                step["step"],
                step.get("contractor", "-") or "-",
                _area(step["area95_cm2"]) if "area95_cm2" in step else step.get("failed", "-"),
                step.get("true_error_cm", "-"),
            ]
        )
    rows.append(
        [
            "A after merging",
            data["awarded"] or "fallback",
            _area(data["a_after_merge"]["area95_cm2"]),
            data["a_after_merge"]["true_error_cm"],
        ]
    )
    return rows


FIG9_SEEDS = 20
FIG9_SEEDS_QUICK = 1
FIG9_STRATEGIES = ("negotiation", "first_available")
FIG9_MEASURES = {
    "requests": "requests",
    "failed": "unsuccessful requests",
    "declined": "declined bids",
    "peak_area95_cm2": "peak area95 (cm²)",
    "mean_area95_cm2": "mean area95 (cm²)",
    "final_error_cm": "final position error (cm)",
}
"""What :func:`agents_section` compares over the seeds (``run_fig9`` keys per strategy)."""


def _effect_text(comparison: SeedComparison) -> str:
    """Whether negotiation's paired advantage in requests, peak and mean area shows over the seeds."""
    words = {True: "negotiation lower", False: "negotiation higher", None: "no difference shown"}
    return "; ".join(
        f"{label}: {words[comparison.favours(key, 'negotiation')]}"
        for key, label in (("requests", "requests"), ("peak_area95_cm2", "peak area"), ("mean_area95_cm2", "mean area"))
    )


def agents_section(ctx: Context) -> Section:
    """Fig. 9 and Fig. 10 with real agents over UDP (the same runs in quick mode: both take seconds)."""
    section = Section("agents", "Negotiation between agents: Fig. 9 and Fig. 10")
    calibs = {c.name: section_calibration(ctx, c.name) for c in ctx.scenario.cameras}
    renderer = SceneRenderer(ctx.testbed)
    seeds = [int(v) for v in ctx.rng("agents").integers(2**31, size=FIG9_SEEDS_QUICK if ctx.quick else FIG9_SEEDS)]
    seed = seeds[0]
    try:
        fig9_runs = [
            asyncio.run(run_fig9(ctx.scenario, renderer, calibs, Fig9Config(seed=s)))
            for s in progress(seeds, total=len(seeds), desc="Fig. 9 seeds", unit="seed")
        ]
        fig10 = asyncio.run(run_fig10(ctx.scenario, renderer, calibs, Fig10Config(seed=seed)))
    finally:
        renderer.close()
    fig9 = fig9_runs[0]
    comparison = SeedComparison(
        {k: [run[k] for run in fig9_runs] for k in FIG9_STRATEGIES}, FIG9_MEASURES, FIG9_STRATEGIES
    )
    ctx.path("agents/fig9.json").write_text(json.dumps(fig9))
    ctx.path("agents/fig10.json").write_text(json.dumps(fig10))
    fig9_figure(ctx.scenario, fig9, ctx.path("agents/fig9.png"))
    fig10_figure(ctx.scenario, fig10, ctx.path("agents/fig10.png"))
    cfg = fig9["config"]
    section.paragraphs.append(
        f"An operator agent, one perception agent per overhead camera and robot agents, each an asyncio UDP "
        f"endpoint on 127.0.0.1 with authenticated datagrams; the PAs bid the covariance of the overhead model at "
        f"the robot's estimate and render the LED pair on an award (the robot's true pose travels in the award's "
        f"separate 'sim' field, read only by the renderer). Fig. 9: the robot follows the mission path at "
        f"{cfg['speed_mps']} m/s (simulated motion, odometry noise drawn from the model, the robot stands while "
        f"positioned) and asks for positioning when its 95 % area exceeds {cfg['request_area95_cm2']} cm²; with "
        f"negotiation it awards the smallest predicted ellipse and declines bids above "
        f"{cfg['acceptable_bid_cm2']} cm²; 'first available' awards the first PA in directory order that proposes."
    )
    section.figures.append(
        Figure(
            "agents/fig9.png",
            "Fig. 9: positioning requests along the path and the 95 % ellipse area against the travelled distance.",
        )
    )
    section.tables.append(
        comparison.table(
            f"Fig. 9 over {len(seeds)} seed(s): mean per run and its bootstrap 95 % interval, and the paired "
            "difference (both strategies on the same trajectory noise of each seed).",
            {"requests": 2, "failed": 2, "declined": 2, "final_error_cm": 2},
        )
    )
    section.tables.append(
        Table(
            "Fig. 9: the two strategies on the same true trajectory noise (the first seed, the figure's).",
            [
                "strategy",
                "requests",
                "successful",
                "unsuccessful",
                "declined",
                "peak area95 (cm2)",
                "mean area95 (cm2)",
                "final error (cm)",
                "positioning wall time (s)",
            ],
            _fig9_rows(fig9),
        )
    )
    section.paragraphs.append(
        f"Fig. 10: robot {fig10['robot_a']} (A, landmark on its rear panel) in a corner of the cameras' view asks "
        f"for positioning; robot {fig10['robot_b']} (B, on-board camera) first calls the PAs for its own pose, "
        f"bids the composition X_A = X_B (+) (-)Z with the landmark model's covariance of Z, and on the award "
        f"renders its on-board frame, reads the landmark and composes. Asked by everyone (the open call), "
        f"{fig10['open_call']['awarded']} wins with the smallest bid ({_bids_text(fig10['bids'])}); asked by the "
        f"robots only, {fig10['awarded']} positions A."
    )
    section.figures.append(
        Figure(
            "agents/fig10.png",
            "Fig. 10: 95 % ellipses of A's prior, of B after its PA contract and of A composed by B.",
        )
    )
    section.tables.append(
        Table(
            "Fig. 10: bids and steps (areas in cm², true errors in cm).",
            ["step", "by", "area95 (cm2)", "true error (cm)"],
            _fig10_rows(fig10),
        )
    )
    st = comparison.stats
    section.claims += [
        Claim(
            f"Fig. 9: negotiation against 'first available' (paired, {len(seeds)} seed(s); the paper: fewer "
            "requests, smaller ellipses)",
            f"requests {interval_text(st['requests']['negotiation'])} vs "
            f"{interval_text(st['requests']['first_available'])}, peak area95 "
            f"{interval_text(st['peak_area95_cm2']['negotiation'])} vs "
            f"{interval_text(st['peak_area95_cm2']['first_available'])} cm²: " + _effect_text(comparison),
            "-",
            None,
        ),
        Claim(
            "Fig. 10: robot B positions robot A through A's landmark (cooperative positioning)",
            f"open call awarded {fig10['open_call']['awarded']} ({_bids_text(fig10['bids'])}); robots only: "
            f"awarded {fig10['awarded']}"
            + ("" if fig10["ok"] else f" ({fig10['reason']})")
            + f", A's area95 after the merge {fig10['a_after_merge']['area95_cm2']:.3g} cm²",
            "-",
            None,
        ),
    ]
    section.data = {
        "fig9": {
            k: {f: fig9[k][f] for f in ("requests", "failed", "declined", "peak_area95_cm2")}
            for k in ("negotiation", "first_available")
        },
        "fig9_seeds": seeds,
        "fig9_over_seeds": comparison.to_dict(),
        "fig10": {
            "awarded": fig10["awarded"],
            "ok": fig10["ok"],
            "a_after_merge_area95_cm2": fig10["a_after_merge"]["area95_cm2"],
            "a_after_merge_error_cm": fig10["a_after_merge"]["true_error_cm"],
        },
    }
    return section
