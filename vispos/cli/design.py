"""``vispos design``: where to hang the overhead cameras and put the landmarks before building the room.

``vispos design [--scenario F] --cameras K --landmarks L [--objective coverage|mission] [--fix-area-cm2 A]
[--cmax-cm2 C] [--budget-s S] [--seed S] [--poses P] [--random-layouts N] [--landmark-heights LO HI]
[--validate-poses N | --no-validate] [--no-mission] [--missions N] [--execute-runs N] --out DIR``

The library is :mod:`vispos.studies.design` (docs/design.md): the layout space (:mod:`~vispos.studies.design.space`),
the coverage and mission objectives (:mod:`~vispos.studies.design.coverage`, :mod:`~vispos.studies.design.mission`), the
search (:mod:`~vispos.studies.design.search`, SciPy's differential evolution), the validation on rendered frames
(:mod:`~vispos.studies.design.validate`) and the outputs (:mod:`~vispos.studies.design.output`,
:mod:`~vispos.studies.design.run`).

Outputs in ``--out``: ``designed.toml`` (the input scenario with the designed cameras and landmarks; ``vispos
scenario check`` accepts it), ``coverage_maps.png`` (before and after), ``cameras_coverage.png`` (the curve of
cameras -> coverage, 1..K), ``design.json`` (``ok``, ``reason``, ``objective``, ``scenario_file``,
``coverage``, ``mission_cost_s``, ``mission_costs_s`` and ``mission_mean_cost_s`` for the scenario's own layout, a
regular grid, the best of N random layouts and the designed one, ``missions``, ``validation`` with ``inside95``,
``area_ratio`` and ``execution``, the search's figures, the curve) and ``report.html`` + ``report.json`` (the run
as a report with its claims: :mod:`vispos.report.design_report`).

Exit codes: 0 a design without broken constraints; 1 the best layout found breaks one (``design.json`` says so);
2 bad input (a negative or too large count for the room, no free wall or obstacle face for a landmark, an unknown
objective, a bad number, unwritable output).
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

__all__ = ["add_parser", "design_command"]


def add_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Register ``design`` (``func`` = :func:`design_command`)."""
    p = subparsers.add_parser(
        "design",
        description="Search the overhead cameras' places, yaws and lenses and the landmarks' places (on walls and "
        "obstacles) for the largest coverage (or the cheapest mission), compare with the scenario's layout, a grid "
        "and random layouts, validate on rendered frames. Exit 0 ok, 1 constraints broken, 2 bad input.",
    )
    p.add_argument("--scenario", metavar="FILE", default=None, help="scenario TOML (default: the embedded lab)")
    p.add_argument("--cameras", type=int, required=True, metavar="K", help="overhead cameras to place")
    p.add_argument(
        "--landmarks", type=int, required=True, metavar="L", help="landmarks to place (on walls and obstacle faces)"
    )
    p.add_argument("--objective", default="coverage", metavar="O", help="coverage (default) or mission")
    p.add_argument(
        "--fix-area-cm2", type=float, default=100.0, metavar="A", help="a pose is covered by a fix up to A cm^2 (100)"
    )
    p.add_argument("--cmax-cm2", type=float, default=500.0, metavar="C", help="the mission's C_max, cm^2 (500)")
    p.add_argument("--budget-s", type=float, default=120.0, metavar="S", help="time for the searches, s (120)")
    p.add_argument("--seed", type=int, default=0, help="seed of the poses, the random layouts and the search (0)")
    p.add_argument("--poses", type=int, default=1500, metavar="P", help="free robot poses of the coverage (1500)")
    p.add_argument("--random-layouts", type=int, default=100, metavar="N", help="random layouts of the baseline (100)")
    p.add_argument(
        "--landmark-heights",
        type=float,
        nargs=2,
        default=(0.4, 1.0),
        metavar=("LO", "HI"),
        help="band of the sheet centres' heights, m (0.4 1.0)",
    )
    val = p.add_mutually_exclusive_group()
    val.add_argument("--validate-poses", type=int, default=200, metavar="N", help="rendered poses to validate (200)")
    val.add_argument("--no-validate", action="store_true", help="skip the validation on rendered frames")
    p.add_argument(
        "--validate-installations", type=int, default=4, metavar="K", help="built labs the validation draws (4)"
    )
    p.add_argument("--no-mission", action="store_true", help="skip the mission plans of the comparison table")
    p.add_argument(
        "--missions",
        type=int,
        default=4,
        metavar="N",
        help="random missions (seeded) planned beside the scenario's own; the objective is the mean cost (4)",
    )
    p.add_argument(
        "--execute-runs",
        type=int,
        default=5,
        metavar="N",
        help="closed-loop runs of the designed mission in the validation (5; 0: none)",
    )
    p.add_argument(
        "--calibration-errors",
        default="built",
        metavar="E",
        help="the cameras' calibration errors: built (calibrated in place in drawn labs, default) or shipped",
    )
    p.add_argument("--built-installations", type=int, default=3, metavar="N", help="drawn labs of the built errors (3)")
    p.add_argument("--out", metavar="DIR", required=True, help="output folder")
    p.set_defaults(func=design_command)
    return p


def design_command(args: argparse.Namespace) -> int:
    """Handler of ``design`` (module docstring)."""
    from vispos.report.design import design_figures
    from vispos.report.design_report import write_design_report
    from vispos.studies.design.run import DesignRequest, run_design

    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise ValueError(f"--out {args.out!r} is a file; give a folder")
    req = DesignRequest(
        scenario=args.scenario,
        cameras=args.cameras,
        landmarks=args.landmarks,
        objective=args.objective,
        fix_area_cm2=args.fix_area_cm2,
        cmax_cm2=args.cmax_cm2,
        budget_s=args.budget_s,
        seed=args.seed,
        poses=args.poses,
        random_layouts=args.random_layouts,
        heights_m=tuple(args.landmark_heights),
        validate_poses=args.validate_poses,
        validate_installations=args.validate_installations,
        validate=not args.no_validate,
        mission=not args.no_mission,
        missions=args.missions,
        execute_runs=args.execute_runs,
        calibration_errors=args.calibration_errors,
        built_installations=args.built_installations,
    )
    record = run_design(req, out, figures=design_figures)
    print(f"report: {write_design_report(record, out)}")
    return 0 if record["ok"] else 1
