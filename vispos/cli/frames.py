"""``vispos frames record|check``: golden frame sets, for regression tests on rendered frames.

``vispos frames record [--scenario F] [--set NAME] [--poses M] [--seed S] [--force] --out DIR`` renders a
deterministic set of frames with their ground truth and the pipelines' outputs into DIR
(:func:`vispos.studies.golden.record.record_set`); ``vispos frames check DIR [--tolerance-file F] [--frames-only]
[--detector module:function] [--only ID ...] [--json F]`` renders and runs them again and reports renderer
drift, pipeline drift and accuracy against the ground truth (:func:`vispos.studies.golden.check.check_set`).

Exit status of ``check``: 0 within tolerance, 1 beyond (the table says what moved, and where), 2 on bad input
(a missing or corrupt set, a bad tolerance file or detector: ``error: ...``). The format, the tolerances and the
detector interface: ``docs/golden-frames.md``.
"""

from __future__ import annotations

import argparse
import sys
from typing import Any

__all__ = ["add_parser", "check_command", "record_command"]


def add_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Register ``frames record`` and ``frames check``."""
    frames = subparsers.add_parser(
        "frames",
        description="Record a golden set of rendered frames (overhead LED pairs, on-board landmark views, "
        "adversarial cases) with their ground truth and the pipelines' outputs, and check later what the "
        "renderer and the pipelines make of them.",
    )
    sub = frames.add_subparsers(dest="frames_command", required=True, metavar="ACTION")

    rec = sub.add_parser(
        "record",
        help="render a golden set into a folder",
        description="Render a deterministic golden set: for every overhead camera, POSES LED pairs per off-axis "
        "band (0-20, 20-40, 40-55, 55-70 deg); POSES on-board views per band of distance (1-2, ..., 4-5 m) x "
        "angle off the landmark's normal (0-30, 30-60 deg); three adversarial frames (ON/OFF swapped, pure "
        "noise, a landmark turned by 90 deg). Writes the PNGs, scenario.toml and manifest.json.",
    )
    rec.add_argument("--scenario", metavar="FILE", default=None, help="scenario TOML (default: the embedded lab)")
    rec.add_argument(
        "--set", dest="set_name", metavar="NAME", default="default", help="the set's name (default: default)"
    )
    rec.add_argument("--poses", type=int, default=1, metavar="M", help="frames per band (default: 1)")
    rec.add_argument(
        "--seed", type=int, default=0, metavar="S", help="seed of the poses and sensor effects (default: 0)"
    )
    rec.add_argument("--force", action="store_true", help="record again into a folder that holds a golden set")
    rec.add_argument("--out", required=True, metavar="DIR", help="folder to write (missing or empty)")
    rec.set_defaults(func=record_command)

    chk = sub.add_parser(
        "check",
        help="render and run a golden set again; report renderer drift, pipeline drift and accuracy",
        description="Render the frames of a golden set again and run the pipelines again: renderer drift "
        "(frames no longer identical), pipeline drift (outputs moved beyond their tolerances, reason codes "
        "changed) and accuracy against the ground truth, recorded and now. Exit 0 within tolerance, 1 beyond, "
        "2 on bad input.",
    )
    chk.add_argument("folder", metavar="DIR", help="the golden set's folder (with manifest.json)")
    chk.add_argument(
        "--tolerance-file",
        metavar="F",
        default=None,
        help="TOML file of tolerances (keys pixels_changed_fraction, pixel_change_max, position_m, heading_rad, "
        "points_px, cov_ratio); default: identical frames, outputs equal to 0.1 mm, 0.1 mrad, 0.01 px, 1 %%",
    )
    chk.add_argument(
        "--frames-only", action="store_true", help="run the pipelines on the stored frames, without rendering"
    )
    chk.add_argument(
        "--detector",
        metavar="MODULE:FUNCTION",
        default=None,
        help="run this detector (module:function or file.py:function, docs/golden-frames.md) instead of ours",
    )
    chk.add_argument("--only", nargs="+", metavar="ID", default=None, help="check only the frames matching these globs")
    chk.add_argument("--json", metavar="F", default=None, help="also write the full report as JSON to F")
    chk.set_defaults(func=check_command)
    return frames


def record_command(args: argparse.Namespace) -> int:
    """Handler of ``frames record``: writes the set, prints one line; returns 0."""
    from vispos.studies.golden.record import record_set

    done = record_set(args.scenario, args.out, name=args.set_name, poses=args.poses, seed=args.seed, force=args.force)
    print(
        f"frames record: {done['frames']} frames ({done['files']} PNG files, {done['bytes'] / 1e6:.2f} MB) "
        f"of set {done['set']!r} written to {done['out']}"
    )
    return 0


def check_command(args: argparse.Namespace) -> int:
    """Handler of ``frames check``: prints the table, writes the JSON if asked; returns 0 or 1."""
    from vispos.studies.bench.common import check_json_target, write_result
    from vispos.studies.golden.check import check_set, format_report

    check_json_target(args.json)
    report = check_set(
        args.folder,
        tolerance_file=args.tolerance_file,
        frames_only=args.frames_only,
        detector=args.detector,
        only=args.only,
    )
    print(format_report(report))
    sys.stdout.flush()
    write_result(report, args.json)
    return 0 if report["ok"] else 1
