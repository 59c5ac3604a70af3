"""``vispos validate overhead|landmark``: a validation campaign of a sensor's uncertainty model.

K installations drawn from the scenario's tolerances x M nominal poses x N trials of the real pipeline on
rendered frames, each fix against the covariances the pipeline reported and the two-level model predicts at the
true pose (:mod:`vispos.studies.campaign.runner`, ``docs/error-model.md``); the records stream to
``--out``/trials.jsonl, the statistics of the frame, systematic and total levels go to summary.json.
Exit codes: 0 done; 2 bad input (``error: ...``); 1 the campaign
could not complete (what was written is kept: finish it with ``--resume``); 130 interrupted (Ctrl-C: the
finished trials are kept; the message says how to resume).
"""

from __future__ import annotations

import argparse
import sys
from typing import Any

from uncertainty.overhead_errors import WORKFLOWS
from vision.landmark.detect import ESTIMATORS
from vispos.cli import margins as margins_cmd
from vispos.cli import motion as motion_cmd
from vispos.report.campaign import campaign_figures
from vispos.studies.campaign.executors import EXECUTOR_SPECS
from vispos.studies.campaign.runner import (
    DEFAULT_INSTALLATIONS,
    DEFAULT_POSES,
    DEFAULT_SEED,
    DEFAULT_TRIALS,
    SENSOR_MODULES,
    CampaignError,
    CampaignSpec,
    run_campaign,
)
from vispos.studies.campaign.store import CampaignStore

__all__ = ["add_parser", "validate_command"]

EXIT_FAILED = 1
EXIT_INTERRUPTED = 130
UNUSUAL_DRAW_P = 0.01
"""A tolerance whose installations' draws have a two-sided probability below this is named after the run
(:mod:`vispos.studies.campaign.draws`)."""


def add_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Register ``validate overhead|landmark`` (leaf parsers set ``func`` = :func:`validate_command`) and
    ``validate margins`` (:mod:`vispos.cli.margins`) and ``validate motion`` (:mod:`vispos.cli.motion`)."""
    validate = subparsers.add_parser(
        "validate",
        description="Run a validation campaign of a sensor's uncertainty model on rendered frames.",
    )
    sensors = validate.add_subparsers(dest="sensor", required=True, metavar="SENSOR")
    for sensor in SENSOR_MODULES:
        p = sensors.add_parser(
            sensor,
            help=f"campaign of the {sensor} positioning",
            description=f"M poses x N trials of the {sensor} pipeline against its model; "
            "records in OUT/trials.jsonl, statistics in OUT/summary.json.",
        )
        p.add_argument(
            "--scenario",
            metavar="FILE",
            default=None,
            help="scenario TOML file (default: the embedded assets/scenarios/lab.toml)",
        )
        p.add_argument(
            "--poses",
            type=int,
            default=None,
            metavar="M",
            help=f"nominal poses (default {DEFAULT_POSES}; with --resume: the campaign's)",
        )
        p.add_argument(
            "--trials",
            type=int,
            default=None,
            metavar="N",
            help=f"trials per pose (default {DEFAULT_TRIALS}; with --resume: the campaign's)",
        )
        p.add_argument(
            "--seed",
            type=int,
            default=None,
            metavar="S",
            help=f"root seed (default {DEFAULT_SEED}; with --resume: the campaign's)",
        )
        p.add_argument(
            "--installations",
            type=int,
            default=None,
            metavar="K",
            help=f"installations drawn from the scenario's tolerances (default {DEFAULT_INSTALLATIONS}; "
            "0: the nominal world, built exactly; with --resume: the campaign's)",
        )
        if sensor == "overhead":
            p.add_argument(
                "--calibration",
                choices=WORKFLOWS,
                default=None,
                help="how each installation's cameras are calibrated: in_place (as mounted) or on_stand "
                "(the lens on a stand, then mounted; x, y, yaw refitted) (default in_place)",
            )
        else:
            p.add_argument(
                "--estimator",
                choices=ESTIMATORS,
                default=None,
                help="landmark pose estimator: sheet (all the sheet's edges) or paper (eq. 9-13) (default sheet)",
            )
        p.add_argument(
            "--executor",
            default="process",
            metavar="E",
            help=f"where trials run: {', '.join(EXECUTOR_SPECS)} (default: process)",
        )
        p.add_argument(
            "--workers", type=int, default=None, metavar="W", help="worker processes (default: the CPU count)"
        )
        p.add_argument(
            "--chunk",
            type=int,
            default=None,
            metavar="C",
            help="trials per task (default: the sensor's, tasks of ~1-3 s)",
        )
        p.add_argument("--resume", action="store_true", help="finish the campaign in --out (only missing trials)")
        p.add_argument("--force", action="store_true", help="replace a campaign already in --out")
        p.add_argument(
            "--fit-primary",
            action="store_true",
            help="also fit the paper's primary uncertainty to the trials (OUT/primary_fit.json)",
        )
        p.add_argument("--out", metavar="DIR", required=True, help="output folder")
        p.set_defaults(func=validate_command)
    margins_cmd.add_parser(sensors)
    motion_cmd.add_parser(sensors)
    return validate


def _spec(args: argparse.Namespace) -> CampaignSpec:
    """The campaign of the command line; with --resume, what is not given comes from the manifest."""
    given = {
        "scenario": args.scenario,
        "poses": args.poses,
        "trials": args.trials,
        "seed": args.seed,
        "installations": args.installations,
        "calibration": getattr(args, "calibration", None),
        "estimator": getattr(args, "estimator", None),
    }
    if args.resume:
        store = CampaignStore(args.out)
        if store.has_manifest():
            m = store.read_manifest()
            saved = {
                "scenario": m.get("scenario"),
                "poses": m.get("n_poses"),
                "trials": m.get("n_trials"),
                "seed": m.get("seed"),
                "installations": m.get("n_installations"),
                "calibration": m.get("calibration"),
                "estimator": m.get("estimator"),
            }
            given = {k: saved[k] if v is None else v for k, v in given.items()}
    defaults = {
        "poses": DEFAULT_POSES,
        "trials": DEFAULT_TRIALS,
        "seed": DEFAULT_SEED,
        "installations": DEFAULT_INSTALLATIONS,
        "calibration": "in_place",
        "estimator": "sheet",
    }
    values = {k: defaults.get(k) if v is None else v for k, v in given.items()}
    return CampaignSpec(args.sensor, **values)


def _fmt(v: float | None) -> str:
    return "-" if v is None else f"{v:.3g}"


def validate_command(args: argparse.Namespace) -> int:
    """Handler of ``validate SENSOR``: run the campaign, print where its files are and the headline."""
    spec = _spec(args)
    store = CampaignStore(args.out)
    try:
        summary = run_campaign(
            spec,
            args.out,
            args.executor,
            args.workers,
            args.resume,
            args.chunk,
            force=args.force,
            fit_primary=args.fit_primary,
            figures=campaign_figures,
        )
    except KeyboardInterrupt:
        n = len(store.read_records()) if store.trials_path.exists() else 0
        total = max(spec.installations, 1) * spec.poses * spec.trials
        print(
            f"interrupted: {n} of {total} trials are kept in {store.trials_path}; finish with "
            f"`vispos validate {spec.sensor} --resume --out {args.out}`",
            file=sys.stderr,
        )
        return EXIT_INTERRUPTED
    except CampaignError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_FAILED
    run = summary["run"]
    line = (
        f"validate {spec.sensor}: {run['trials']} trials ({run['trials_run']} run now, {run['wall_s']} s, "
        f"{'-' if run['trials_per_s'] is None else run['trials_per_s']} trials/s on {run['executor']}"
        f"{'' if run['workers'] is None else ' x' + str(run['workers'])}) in {args.out}"
    )
    levels = summary.get("levels")
    if levels:
        f, sy, t = levels["frame"], levels["systematic"], levels["total"]
        frac, inside = f.get("consistent_fraction"), t.get("inside95")
        counts = f.get("counts") or {}
        judged = sum(v for k, v in counts.items() if k != "insufficient")
        short = counts.get("insufficient", 0)
        line += (
            f"; frame level consistent at {'-' if frac is None else f'{frac:.0%}'} of {judged} groups with a "
            f"verdict{f' ({short} too small to judge)' if short else ''}, systematic mean "
            f"NEES {_fmt(sy.get('mean_nees'))}, total mean NEES {_fmt(t.get('mean_nees'))}, "
            f"inside 95 % {'-' if inside is None else f'{inside:.1%}'}"
        )
    fit = summary.get("primary_fit")
    if isinstance(fit, dict) and fit.get("consistent_fraction_after") is not None:
        line += f", {fit['consistent_fraction_after']:.0%} after --fit-primary"
    print(line)
    for name, draw in (summary.get("installation_draws") or {}).items():
        if draw["p_two_sided"] < UNUSUAL_DRAW_P:
            print(
                f"note: the installations drew {name} at {draw['rms_over_tolerance']:.2f} x its tolerance (RMS over "
                f"{draw['n']}, p = {draw['p_two_sided']:.3g}): the systematic and total levels are judged on an "
                "unusual draw"
            )
    for path in summary.get("figures", []):
        print(path)
    return 0
