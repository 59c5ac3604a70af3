"""``vispos validate motion``: measure the closed loop's motion margin and add it to a fix margins file.

``vispos validate motion [--scenario F] [--margins F] [--runs 1000] [--cmax-cm2 300,500,800] [--seed 0] --out FILE``
plans the scenario's mission at each bound with the fix margins (chance-constrained, exact search), drives each
plan ``--runs`` times in the closed loop with fixes drawn from the models, and writes the margins file with the
ratios' quantiles as its ``motion`` table (:mod:`vispos.studies.motion_margin`; docs/planning.md). The shipped
``assets/calibration/lab/fix_margins.json`` was made so. Exit 0, or 2 naming what is wrong (a margins file
missing or malformed, a bound that is not a positive area, a mission with no plan at a bound, too few runs).
"""

from __future__ import annotations

import argparse
import dataclasses
import math
from pathlib import Path
from typing import Any

from sim.scenario import load_scenario
from vision.atomic import write_files_atomically
from vispos.files import ensure_parent, json_bytes
from vispos.studies.motion_margin import DEFAULT_CMAX_CM2, MOTION_FLOOR, motion_margin
from vispos.studies.planning_problem import MARGINS_FILE, default_margins, load_margins

__all__ = ["DEFAULT_RUNS", "add_parser", "motion_command"]

DEFAULT_RUNS = 1000
"""Runs per bound: with the three default bounds the table reaches the 99.83 % quantile (5 runs beyond it), the
per-event level of 30 events at risk 0.05."""


def _bounds(text: str) -> tuple[float, ...]:
    try:
        values = tuple(float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"--cmax-cm2 must be areas in cm^2 separated by commas, got {text!r}"
        ) from None
    if not values or not all(math.isfinite(v) and v > 0.0 for v in values):
        raise argparse.ArgumentTypeError(f"--cmax-cm2 must be positive areas in cm^2, got {text!r}")
    return values


def add_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Register ``motion`` under ``validate`` (``func`` = :func:`motion_command`)."""
    p = subparsers.add_parser(
        "motion",
        help="measure the closed loop's motion margin of chance-constrained plans",
        description="Drive the mission's chance-constrained plans in the closed loop with fixes drawn from the "
        "models, and write the fix margins file with the executed-over-planned area ratios' quantiles added.",
    )
    p.add_argument("--scenario", metavar="FILE", default=None, help="scenario TOML (default: the embedded lab)")
    p.add_argument(
        "--margins",
        metavar="FILE",
        default=None,
        help=f"fix margins to add the motion to (default: the scenario's shipped {MARGINS_FILE})",
    )
    p.add_argument(
        "--runs", type=int, default=DEFAULT_RUNS, metavar="N", help=f"runs per bound (default {DEFAULT_RUNS})"
    )
    p.add_argument(
        "--cmax-cm2",
        type=_bounds,
        default=DEFAULT_CMAX_CM2,
        metavar="A,B,..",
        help="the bounds to plan the mission at (default " + ",".join(f"{v:g}" for v in DEFAULT_CMAX_CM2) + ")",
    )
    p.add_argument("--seed", type=int, default=0, metavar="S", help="seed of the runs (default 0)")
    p.add_argument("--out", metavar="FILE", required=True, help="fix margins file to write (JSON; may be --margins)")
    p.set_defaults(func=motion_command)
    return p


def motion_command(args: argparse.Namespace) -> int:
    """Handler of ``validate motion`` (module docstring)."""
    if args.runs < 1:
        raise ValueError(f"--runs must be at least 1, got {args.runs}")
    scenario = load_scenario(args.scenario)
    margins = load_margins(args.margins) if args.margins else default_margins(scenario)
    if margins is None:
        raise ValueError(
            f"no fix margins shipped for scenario {scenario.name!r}: give --margins FILE (`vispos validate margins`)"
        )
    table = motion_margin(scenario, margins, args.runs, args.seed, args.cmax_cm2)
    table["source"]["command"] = (
        f"vispos validate motion --runs {args.runs} --cmax-cm2 {','.join(f'{v:g}' for v in args.cmax_cm2)} "
        f"--seed {args.seed}"
    )
    out = Path(args.out)
    ensure_parent(out)
    margins = dataclasses.replace(margins, motion=table)
    write_files_atomically([(out, json_bytes(margins.to_dict()))])
    plans = "; ".join(
        f"C_max {p['cmax_cm2']:g}: median x{p['median']:.4f}, max x{p['max']:.4f}" for p in table["plans"]
    )
    top = table["levels"][-1]
    print(
        f"motion margin over {table['n']} runs ({plans}; samples above {MOTION_FLOOR:g} C_max): "
        f"x{margins.motion_factor(top):.4f} at {100 * top:.2f} % -> {out}"
    )
    return 0
