"""``vispos study renderer --out DIR [--quick]``: the renderer's own errors on landmark corners and LED centroids
(:func:`vispos.studies.renderer_study.renderer_study`, which describes the measurement): writes
``renderer_errors.json`` and its figure ``renderer_errors.png`` (:func:`vispos.report.renderer.figure`) and prints
a summary table (docs/renderer.md)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from sim.scenario import load_scenario
from vision.atomic import write_files_atomically
from vispos.files import check_seed, ensure_parent, json_bytes
from vispos.report.renderer import figure
from vispos.studies.renderer_study import (
    DITHERS,
    LANDMARK_POSES,
    LANDMARK_SETTINGS,
    LED_POSES,
    NOISE_FRAMES,
    QUICK,
    REFERENCE,
    renderer_study,
)

__all__ = ["add_parser", "study_command", "summary_text"]


def add_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Register ``study renderer`` on an argparse ``subparsers`` object."""
    study = subparsers.add_parser("study", description="Measurements of the testbed itself.")
    kinds = study.add_subparsers(dest="study_command", required=True, metavar="STUDY")
    p = kinds.add_parser(
        "renderer",
        help="the renderer's own errors on landmark corners and LED centroids",
        description="Measure the renderer's systematic errors (landmark frame corners at several "
        "supersample settings, LED centroids through the fish-eye) against the "
        "per-frame noise; writes OUT/renderer_errors.json and .png.",
    )
    p.add_argument(
        "--scenario",
        metavar="FILE",
        default=None,
        help="scenario TOML file (default: the embedded assets/scenarios/lab.toml)",
    )
    p.add_argument("--out", metavar="DIR", required=True, help="output folder")
    p.add_argument("--seed", type=int, default=0, metavar="S", help="root seed (default 0)")
    p.add_argument(
        "--landmark-poses",
        type=int,
        default=None,
        metavar="N",
        help=f"on-board poses (default {LANDMARK_POSES}, 3 per distance x angle stratum)",
    )
    p.add_argument(
        "--led-poses",
        type=int,
        default=None,
        metavar="N",
        help=f"overhead poses over both cameras (default {LED_POSES}; 0 skips the LEDs)",
    )
    p.add_argument(
        "--quick",
        action="store_true",
        help=f"a small run: {QUICK['landmark_poses']} + {QUICK['led_poses']} poses, {QUICK['dithers']} "
        f"dithers, {QUICK['noise_frames']} noise frames",
    )
    p.set_defaults(func=study_command)
    return study


def study_command(args: argparse.Namespace) -> int:
    """Handler of ``study renderer``: runs the study, writes the JSON and the figure, prints a summary."""
    seed = check_seed(args.seed)
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise ValueError(f"--out {args.out!r} is a file; give a folder")
    ensure_parent(out / "renderer_errors.json")
    sizes = (
        dict(QUICK)
        if args.quick
        else {
            "landmark_poses": LANDMARK_POSES,
            "led_poses": LED_POSES,
            "dithers": DITHERS,
            "noise_frames": NOISE_FRAMES,
        }
    )
    if args.landmark_poses is not None:
        sizes["landmark_poses"] = args.landmark_poses
    if args.led_poses is not None:
        sizes["led_poses"] = args.led_poses
    result = renderer_study(load_scenario(args.scenario), seed=seed, **sizes)
    write_files_atomically([(out / "renderer_errors.json", json_bytes(result))])
    figure(result, out / "renderer_errors.png")
    print(summary_text(result))
    sys.stdout.flush()
    return 0


def summary_text(result: dict[str, Any]) -> str:
    """Inner-corner renderer bias (pipeline / exact estimator, RMS px) per band and setting beside noise / 3."""
    data = result["landmarks"]["bands"]
    names = [s.name for s in LANDMARK_SETTINGS if s is not REFERENCE]
    lines = [
        "inner corners, RMS per coordinate (px): renderer bias via the pipeline / with the exact estimator",
        f"{'band':<8}{'noise/3':>9}" + "".join(f"{n:>16}" for n in names),
    ]
    for band, row in data.items():
        inner = row["inner"]
        cells = "".join(
            f"{inner['settings'][n]['renderer_bias']['rms_px']:>8.4f}/"
            f"{inner['settings'][n]['ideal_corner']['rms_px']:<7.4f}"
            for n in names
        )
        lines.append(f"{band:<8}{inner['noise_std']['rms_px'] / 3:>9.4f}" + cells)
    for camera, bands in result["leds"]["bands"].items():
        row = bands.get("all")
        if row:
            cells = ", ".join(f"ss{k} {v['rms_px']:.4f}" for k, v in row["renderer_sampling"].items())
            lines.append(
                f"LEDs {camera}: rendered centroid - reference RMS {cells}; noise/3 "
                f"{row['noise_std']['rms_px'] / 3:.4f} px"
            )
    return "\n".join(lines)
