"""``vispos reproduce [--scenario F] [--out DIR] [--quick] [--seed N]``: the project's report.

Runs every section builder of :data:`SECTIONS` in order on one :class:`sim.testbed.Testbed` of the
scenario and writes ``report.html`` + ``report.json`` (:mod:`vispos.report.html`) with the figures
(PNG) beside them under ``--out``. The report is rewritten after every section, so a long run leaves a
readable partial report. A builder that raises becomes a "failed" section with its traceback; the run
goes on and exits 1.

Adding a capability: write ``builder(ctx: Context) -> Section`` (figures under ``ctx.path(...)``,
randomness from ``ctx.rng(name)``, cheaper work when ``ctx.quick``) and append it to ``SECTIONS``.

Exit codes: 0 all sections built; 1 a section failed; 2 bad scenario or output folder.
"""

from __future__ import annotations

import argparse
import sys
import time
import traceback
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import matplotlib
import numpy as np

from sim.testbed import Testbed
from vispos.files import read_scenario
from vispos.progress import progress
from vispos.report.agents import agents_section
from vispos.report.calibration import calibration_section
from vispos.report.context import Context, SectionBuilder
from vispos.report.html import Report, Section
from vispos.report.landmark import landmark_section
from vispos.report.overhead import overhead_section
from vispos.report.planning import planning_section
from vispos.report.validation import validation_section
from vispos.report.views import views_section

matplotlib.use("Agg")

__all__ = ["DEFAULT_OUT", "DEFAULT_SEED", "SECTIONS", "add_parser", "run"]

DEFAULT_OUT = "out/reproduce"
DEFAULT_SEED = 2004


SECTIONS: tuple[SectionBuilder, ...] = (
    views_section,
    calibration_section,
    overhead_section,
    landmark_section,
    planning_section,
    agents_section,
    validation_section,
)
"""The report's sections, in order; later capabilities append their builders."""


def add_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Register the leaf parser ``reproduce`` (``func`` = :func:`run`, which returns the exit code)."""
    parser = subparsers.add_parser(
        "reproduce",
        description="Render the scenario's views and run every experiment section; write report.html, "
        "report.json and the PNG figures under --out.",
    )
    parser.add_argument(
        "--scenario",
        metavar="FILE",
        default=None,
        help="scenario TOML file (default: the embedded assets/scenarios/lab.toml)",
    )
    parser.add_argument("--out", metavar="DIR", default=DEFAULT_OUT, help=f"output folder (default: {DEFAULT_OUT})")
    parser.add_argument("--quick", action="store_true", help="a cheaper run (fewer samples and angles)")
    parser.add_argument("--seed", type=int, default=DEFAULT_SEED, help=f"root random seed (default: {DEFAULT_SEED})")
    parser.set_defaults(func=run)
    return parser


def _failed(builder: SectionBuilder) -> Section:
    name = getattr(builder, "__name__", "section").removesuffix("_section")
    return Section(f"{name}-failed", f"{name}: FAILED", [traceback.format_exc()])


def run(args: argparse.Namespace, sections: Sequence[SectionBuilder] | None = None) -> int:
    """Handler of ``reproduce``: build every section (or ``sections``) and write the report."""
    scenario = read_scenario(args.scenario)
    if scenario is None:
        return 2
    out = Path(args.out)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        print(f"error: {out}: cannot create the output folder: {exc.strerror or exc}", file=sys.stderr)
        return 2
    builders = tuple(SECTIONS if sections is None else sections)
    start = time.perf_counter()
    meta: dict[str, Any] = {"scenario_name": scenario.name, "seed": args.seed, "quick": bool(args.quick)}
    report = Report(f"vispos report: scenario {scenario.name}", scenario.source, meta)
    failures = 0
    t0 = time.perf_counter()
    with Testbed(scenario) as testbed:
        report.meta["testbed_setup_s"] = round(time.perf_counter() - t0, 3)
        ctx = Context(scenario, testbed, out, bool(args.quick), np.random.SeedSequence(args.seed))
        for builder in progress(builders, desc="reproduce", unit="section"):
            t1 = time.perf_counter()
            try:
                section = builder(ctx)
            except Exception:
                section = _failed(builder)
                failures += 1
                print(f"error: section {section.key}:\n{section.paragraphs[0]}", file=sys.stderr)
            section.wall_s = round(time.perf_counter() - t1, 3)
            report.add_section(section)
            report.meta["total_wall_s"] = round(time.perf_counter() - start, 3)
            report.write(out)
    report.meta["total_wall_s"] = round(time.perf_counter() - start, 3)
    print(report.write(out))
    return 1 if failures else 0
