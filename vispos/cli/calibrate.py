"""``vispos calibrate overhead --camera NAME``: calibrate an overhead fish-eye camera from rendered images of a floor
dot pattern (:func:`vispos.studies.calibration.calibrate_overhead`, which describes the procedure), and write the
versioned calibration with its Figs. 5 and 6 (:func:`vispos.report.calibration.figure_bytes`) beside it.

Output: ``<out>/<scenario>/<camera>.json`` (the versioned :class:`OverheadCalibration`), and beside it
``<camera>_fig5_fisheye.png`` and ``<camera>_fig6_mount.png``. Files are written atomically. Exit codes: 0 written; 2
a bad argument, camera or scenario (``error: ...`` on stderr).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from sim.scenario import load_scenario
from uncertainty.overhead_errors import WORKFLOWS
from uncertainty.sheet_errors import ResenseCorrection
from vision.atomic import write_files_atomically
from vision.calibration_files import ENVIRONMENT
from vision.landmark.noise import onboard_noise_path
from vision.overhead.calibration import CalibrationError, OverheadCalibration, default_calibration
from vispos.files import check_seed, ensure_parent
from vispos.report.calibration import figure_bytes
from vispos.studies.calibrate_frames import (
    CHARACTERISATION_FRAMES,
    FRAME_PAIRS,
    FRAME_POSES,
)
from vispos.studies.calibrate_onboard import DEFAULT_FRAMES, DEFAULT_POSES, calibrate_onboard
from vispos.studies.calibration import (
    DEFAULT_AZIMUTHS,
    DEFAULT_OUT,
    DEFAULT_TILT_DEG,
    CalibrationRun,
    calibrate_overhead,
    calibration_path,
    camera_fingerprint,
    figure_paths,
    map_summary,
)

if TYPE_CHECKING:  # PyBullet only once a frame is rendered
    from sim.testbed import Testbed

__all__ = [
    "add_parser",
    "calibrate_command",
    "load_or_calibrate",
    "write_calibration",
    "write_figures",
]


def _summary_text(
    calib: OverheadCalibration, run: CalibrationRun, path: Path, figures: tuple[Path, Path], wall_s: float
) -> str:
    meta = calib.meta
    s = map_summary(calib)
    lines = [
        f"calibrated {calib.camera} of scenario {calib.scenario}: {meta['inliers']} of {run.pattern_dots} pattern dots "
        f"({meta['detected']} detected, {meta['matched']} matched, {meta['outliers']} outliers), "
        f"{meta['lens_model']}",
        f"  fit RMS {meta['fit_rms_px']:.3f} px raw, {meta['fit_rms_corrected_px']:.3f} px corrected; held-out "
        f"({meta['folds']}-fold) {meta['heldout_rms_px']:.3f} px raw, "
        f"{meta['heldout_rms_corrected_px']:.3f} px corrected",
        f"  centre ({calib.center[0]:.3f}, {calib.center[1]:.3f}) px, focal_c {calib.focal_c:.3f} px, position "
        f"({calib.position[0]:.4f}, {calib.position[1]:.4f}, {calib.position[2]:.3f}) m (height fixed), yaw "
        f"{np.degrees(calib.yaw):.3f} deg, tilt "
        + (
            f"({np.degrees(calib.tilt[0]):.3f}, {np.degrees(calib.tilt[1]):.3f}) deg about x, y (fitted)"
            if meta.get("tilt_fitted")
            else "0 (taken as vertical)"
        ),
        f"  r_max {calib.r_max:.1f} px ({meta['theta_data_max_deg']:.1f} deg off axis)",
    ]
    for kind in ("fisheye", "mount"):
        su, sv = s[f"sigma_u_{kind}"], s[f"sigma_v_{kind}"]
        lines.append(
            f"  C_{kind}: sigma_u {su['min']:.3f}-{su['max']:.3f} px, "
            f"sigma_v {sv['min']:.3f}-{sv['max']:.3f} px (centre {su['centre']:.3f} / {sv['centre']:.3f}, "
            f"edge at {s['edge_angle_deg']:.0f} deg "
            f"{su['edge']:.3f} / {sv['edge']:.3f}; corrected px)"
        )
    if meta.get("mount_tilt_deg") is not None:
        lines.append(
            f"  mount maps: {meta['mount_tilt_deg']:g} deg tilt in {len(meta['mount_azimuths_deg'])} "
            f"azimuths, {meta['mount_points']} dots seen in all"
        )
    noise = meta.get("frame_noise") or {}
    if calib.frame_noise is not None and noise.get("source") == "measured":
        lines.append(
            f"  frame noise: {noise['poses']} poses x {noise['pairs']} LED pairs, "
            f"{calib.frame_noise.samples} LED samples, radial correlation {calib.frame_noise.radial_correlation:.3f}"
        )
    v = run.validation
    if v.get("bands"):
        worst = ", ".join(f"{b['deg'][0]}-{b['deg'][1]} deg {b['max_px']:.3f}" for b in v["bands"])
        c, t = v["centre_minus_principal_point_px"], v["tilt_error_deg"]
        lines.append(
            f"  vs simulator truth: max |projection error| {worst} px; centre - true principal point "
            f"({c[0]:+.3f}, {c[1]:+.3f}) px; tilt error ({t[0]:+.3f}, {t[1]:+.3f}) deg"
        )
    lines.append(f"  wrote {path}, {figures[0].name}, {figures[1].name} ({wall_s:.1f} s)")
    lines.append(f"  {_path_hint(path.parent.parent)}")
    return "\n".join(lines)


def _path_hint(folder: Path) -> str:
    """How the other commands find what was written in ``folder`` (vision.calibration_files)."""
    return f"every command finds it with {ENVIRONMENT}={folder} in the environment"


def write_figures(calib: OverheadCalibration, run: CalibrationRun | None, fig5: Path, fig6: Path) -> None:
    """Write Fig. 5 and Fig. 6 as PNG files (atomically; folders created)."""
    ensure_parent(fig5)
    ensure_parent(fig6)
    a, b = figure_bytes(calib, run)
    write_files_atomically([(fig5, a), (fig6, b)])


def write_calibration(calib: OverheadCalibration, run: CalibrationRun | None, path: Path) -> tuple[Path, Path]:
    """Write the calibration JSON and its two figures beside it (figures first, then the JSON)."""
    ensure_parent(path)
    fig5, fig6 = figure_paths(path)
    a, b = figure_bytes(calib, run)
    write_files_atomically([(fig5, a), (fig6, b), (path, calib.to_json().encode("utf-8"))])
    return fig5, fig6


# ------------------------------------------------------------------------------------------ reuse
def load_or_calibrate(
    testbed: Testbed,
    camera: str,
    out_dir: str | Path = DEFAULT_OUT,
    *,
    mount_tilt_deg: float = DEFAULT_TILT_DEG,
    recalibrate: bool = False,
    use_default: bool = True,
    write: bool = True,
    **options: Any,
) -> OverheadCalibration:
    """The calibration of ``camera`` for the testbed's scenario: the file in ``out_dir`` if it matches
    (same :func:`camera_fingerprint` and mount tilt), else the shipped default (``use_default``) if it
    matches, else a fresh :func:`calibrate_overhead` (``options`` passed on), written to ``out_dir``
    with its figures when ``write``."""
    sc = testbed.scenario
    sc.camera(camera)  # KeyError for an unknown camera
    key = camera_fingerprint(sc, camera)

    def fits(c: OverheadCalibration) -> bool:
        return (
            c.meta.get("camera_fingerprint") == key
            and c.camera == camera
            and c.meta.get("mount_tilt_deg") == float(mount_tilt_deg)
        )

    path = calibration_path(out_dir, sc, camera)
    if not recalibrate:
        candidates = []
        if path.is_file():
            candidates.append(lambda: OverheadCalibration.load(path))
        if use_default:
            candidates.append(lambda: default_calibration(sc, camera))
        for get in candidates:
            try:
                c = get()
            except CalibrationError:
                continue
            if fits(c):
                return c
    calib, run = calibrate_overhead(testbed, camera, mount_tilt_deg=mount_tilt_deg, **options)
    if write:
        write_calibration(calib, run, path)
    return calib


# ------------------------------------------------------------------------------------------ CLI
def add_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Register ``calibrate overhead`` on an argparse ``subparsers`` object."""
    calibrate = subparsers.add_parser(
        "calibrate",
        description="Calibrate cameras from rendered images of a calibration pattern.",
    )
    kinds = calibrate.add_subparsers(dest="calibrate_command", required=True, metavar="CAMERA_KIND")
    over = kinds.add_parser(
        "overhead",
        help="an overhead fish-eye camera: lens model, pose, primary uncertainty maps (Figs. 5, 6)",
        description="Render a dot pattern (a sheet in the LED plane, discs low on the far walls) through an "
        "overhead camera (with the scenario's sensor effects), detect and match the dots, fit the "
        "spherical-transformation model (odd polynomial theta(r)) and the camera pose, derive the primary "
        "uncertainty maps of C_fisheye from the residuals and "
        "of C_mount from views with a tilted mount. Writes OUT/<scenario>/<camera>.json and the "
        "figures 5 and 6 beside it.",
    )
    over.add_argument("--camera", required=True, metavar="NAME", help="overhead camera name (see scenario check)")
    over.add_argument(
        "--scenario",
        metavar="FILE",
        default=None,
        help="scenario TOML file (default: the embedded assets/scenarios/lab.toml)",
    )
    over.add_argument("--out", metavar="DIR", default=DEFAULT_OUT, help=f"output folder (default: {DEFAULT_OUT})")
    over.add_argument(
        "--mount-tilt-deg",
        type=float,
        default=DEFAULT_TILT_DEG,
        metavar="DEG",
        help=f"mount tilt for the C_mount maps, degrees (default: {DEFAULT_TILT_DEG:g})",
    )
    over.add_argument(
        "--azimuths",
        type=int,
        default=DEFAULT_AZIMUTHS,
        metavar="N",
        help=f"tilt directions for the C_mount maps, equally spaced (>= 3, or 0 to skip; default: {DEFAULT_AZIMUTHS})",
    )
    over.add_argument("--seed", type=int, default=0, metavar="S", help="seed of the sensor effects (default: 0)")
    over.add_argument(
        "--workflow",
        choices=WORKFLOWS,
        default="in_place",
        help="in_place: calibrated as mounted; on_stand: the lens on a stand, then mounted and its "
        "x, y, yaw refitted (default: in_place)",
    )
    over.add_argument(
        "--noise-frames",
        type=int,
        nargs=2,
        default=[FRAME_POSES, FRAME_PAIRS],
        metavar=("POSES", "PAIRS"),
        help="LED frames of the per-frame noise measurement: robot poses x sensed pairs at each (default: "
        f"{FRAME_POSES} {FRAME_PAIRS}; a camera design's characterisation, as shipped: "
        f"{CHARACTERISATION_FRAMES[0]} {CHARACTERISATION_FRAMES[1]})",
    )
    over.set_defaults(func=calibrate_command)
    _add_onboard(kinds)
    return calibrate


def calibrate_command(args: argparse.Namespace) -> int:
    """Handler of ``calibrate overhead``: calibrate, write the JSON and figures, print a summary; 0."""
    t0 = time.perf_counter()
    scenario = load_scenario(args.scenario)
    scenario.camera(args.camera)
    check_seed(args.seed)
    if args.azimuths < 0 or args.azimuths in (1, 2):
        raise ValueError(f"--azimuths must be 0 (no mount maps) or >= 3, got {args.azimuths}")
    if not 0.0 < args.mount_tilt_deg <= 10.0:
        raise ValueError(f"--mount-tilt-deg must be in (0, 10] deg, got {args.mount_tilt_deg}")
    noise_poses, noise_pairs = args.noise_frames
    if noise_poses < 3 or noise_pairs < 3:
        raise ValueError(f"--noise-frames must be at least 3 poses and 3 pairs, got {noise_poses} {noise_pairs}")
    path = calibration_path(args.out, scenario, args.camera)
    ensure_parent(path)

    from sim.testbed import Testbed  # PyBullet only once the arguments are checked

    with Testbed(scenario) as tb:
        calib, run = calibrate_overhead(
            tb,
            args.camera,
            mount_tilt_deg=args.mount_tilt_deg,
            azimuths=args.azimuths,
            seed=args.seed,
            workflow=args.workflow,
            frame_poses=noise_poses,
            frame_pairs=noise_pairs,
        )
    figures = write_calibration(calib, run, path)
    print(_summary_text(calib, run, path, figures, time.perf_counter() - t0))
    sys.stdout.flush()
    return 0


# ------------------------------------------------------------------------------------------ calibrate onboard
def _add_onboard(kinds: Any) -> argparse.ArgumentParser:
    """Register ``calibrate onboard`` on the ``calibrate`` command's sub-parsers."""
    p = kinds.add_parser(
        "onboard",
        help="an on-board camera: the landmark edges' noise and the edge detector's response",
        description="Render the scenario's landmarks from poses over 1-5 m and 0-60 deg, several "
        "sensed frames each with the robot placed within +-2 mm / +-0.1 deg, and "
        "measure against the ground truth the noise of the sheets' edge points, and the "
        "edge detector's bias and sampling-phase error as functions of the frame band's "
        "width in the image. Writes OUT/<scenario>/onboard_<robot>.json.",
    )
    p.add_argument("--robot", metavar="NAME", default=None, help="robot (default: the scenario's first)")
    p.add_argument(
        "--scenario",
        metavar="FILE",
        default=None,
        help="scenario TOML file (default: the embedded assets/scenarios/lab.toml)",
    )
    p.add_argument("--poses", type=int, default=DEFAULT_POSES, metavar="P", help=f"poses (default {DEFAULT_POSES})")
    p.add_argument(
        "--frames", type=int, default=DEFAULT_FRAMES, metavar="N", help=f"frames per pose (default {DEFAULT_FRAMES})"
    )
    p.add_argument("--seed", type=int, default=0, metavar="S", help="seed (default 0)")
    p.add_argument("--out", metavar="DIR", default=DEFAULT_OUT, help=f"output folder (default: {DEFAULT_OUT})")
    p.set_defaults(func=onboard_command)
    return p


def onboard_command(args: argparse.Namespace) -> int:
    """Handler of ``calibrate onboard``: measure, write, print a summary; 0."""
    t0 = time.perf_counter()
    scenario = load_scenario(args.scenario)
    spec = scenario.robot(args.robot)
    cal = calibrate_onboard(scenario, spec.name, poses=args.poses, frames=args.frames, seed=args.seed)
    path = cal.save(onboard_noise_path(args.out, scenario.name, spec.name))
    n, r = cal.edge_noise, cal.response
    print(
        f"calibrated the on-board camera of {spec.name}: effective edge-point noise {n.inner_px:.4f} px (inner "
        f"edges, strength {n.inner_strength:.1f}), {n.outer_px:.4f} px (outer, strength {n.outer_strength:.1f}), "
        f"x (reference / strength)^{n.strength_exponent:.2f}, x {n.wide_factor:.2f} in the wide window; "
        f"sampling-phase offsets up to {max(r.inner_phase_px):.4f} / {max(r.outer_phase_px):.4f} px; "
        f"detector bias RMS {cal.meta['bias_rms_px']['inner']:.4f} / {cal.meta['bias_rms_px']['outer']:.4f} px, "
        f"after its correction {r.inner_residual_px:.4f} / {r.outer_residual_px:.4f} px; frame scatter over "
        f"re-sensed {_factors(cal.resense)}; {path} "
        f"({time.perf_counter() - t0:.0f} s); {_path_hint(path.parent.parent)}"
    )
    sys.stdout.flush()
    return 0


def _factors(resense: ResenseCorrection | None) -> str:
    """The re-sensing correction as ``x F at W px`` items (or why there is none)."""
    if resense is None:
        return "not measured"
    return ", ".join(f"x {f:.2f} at {w:g} px" for w, f in zip(resense.knots_px, resense.factor, strict=True))
