"""``vispos detect leds``: the overhead-camera LED pipeline (paper section 2.1) on an image pair from files.

``vispos detect leds ON.png OFF.png --camera NAME [--prior X Y THETA] [--roi U0 V0 W H] [--scenario F]
[--calibration FILE] [--robot NAME] [--force]`` reads the LEDs-on and LEDs-off frames (8-bit grey, or BGR or
BGRA converted to grey), runs :func:`vision.overhead.leds.locate_robot` with the camera's CALIBRATION (``--calibration
FILE``, else the shipped default for the scenario and camera) and the robot's LED layout from the scenario, and
prints one JSON object (a stable interface; SI units, angles in rad, pixels of the whole image):

- ``ok`` (bool), ``pose`` [x, y, theta] or null, ``cov`` (3x3 list, order x, y, theta) or null,
  ``area95_cm2`` (95 % position ellipse) or null, ``leds_matched`` (LED indices in the layout order),
  ``reason`` (null when ok, else ``no_clusters``, ``no_pattern``, ``ambiguous``, ``outside_fov``,
  ``too_few_leds``, ``frames_swapped`` or ``compressed``), ``diagnostics`` (clusters found and kept, centres,
  triangles used, ``coding``: the frames' blockiness and, for JPEG-coded frames, the estimated quality and the
  standard deviation of the coding's LED centroid offsets, which joins the systematic part of ``cov``; timings in
  ms, ...);
- context: ``camera``, ``robot``, ``calibration`` (its source), ``prior``, ``roi``, ``images``.

Exit status: 0 when the robot was located (``ok`` true); 1 when the detection failed for an ordinary reason
(``ok`` false: the JSON is printed all the same, with its ``reason``), so a script can test the status as it
would for ``grep`` or ``vispos plan``; 2 on an error. Errors -- unreadable image
files, images that are not 8-bit grey or BGR, ON and OFF of different sizes, a size that is neither the
calibration's image size nor the --roi size, a missing or malformed calibration -- print ``error: ...`` and exit 2.

The ``detect`` group is created here (:func:`detect_group`); other detectors register beside ``leds`` with
their own ``add_parser(subparsers)`` calling ``detect_group(subparsers)`` and adding their sub-command to it
(e.g. ``add_landmark_parser(detect_group(subparsers))``).
"""

from __future__ import annotations

import argparse
import contextlib
import math
import os
import sys
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from sim.scenario import load_scenario
from sim.systematics import overhead_systematics
from vispos.files import load_calibration

__all__ = ["add_parser", "detect_group", "detect_leds_command", "load_calibration", "read_frame", "read_image"]

_GROUP_ATTR = "_vispos_detect_group"


def detect_group(subparsers: Any) -> Any:
    """The ``detect`` command's sub-command group on the top-level ``subparsers``: created on the first call,
    returned as it is on later ones (so several modules can add detectors to it)."""
    group = getattr(subparsers, _GROUP_ATTR, None)
    if group is None:
        detect = subparsers.add_parser(
            "detect",
            description="Run one of the paper's image pipelines on image files and print the result as JSON. "
            "Exit status 0: found (ok true); 1: an ordinary failure (ok false, the JSON says why); "
            "2: bad input.",
        )
        group = detect.add_subparsers(dest="detect_command", required=True, metavar="DETECTOR")
        setattr(subparsers, _GROUP_ATTR, group)
    return group


def add_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Register ``detect leds`` (creating the ``detect`` group if needed)."""
    leds = detect_group(subparsers).add_parser(
        "leds",
        help="overhead camera: robot pose from an LEDs-on / LEDs-off pair",
        description="Locate a robot from an LEDs-on and an LEDs-off overhead frame (paper section 2.1: "
        "homomorphic filter, difference and threshold, clusters, centres, fish-eye correction of the "
        "centres, LED pattern, pose and covariance) and print JSON. Pixels are those of the whole "
        "image; poses in metres and radians.",
    )
    leds.add_argument("on", metavar="ON.png", help="frame with the robot's LEDs on (8-bit grey or colour)")
    leds.add_argument("off", metavar="OFF.png", help="frame with the LEDs off, same size")
    leds.add_argument("--camera", required=True, metavar="NAME", help="overhead camera that took the frames")
    leds.add_argument(
        "--prior",
        nargs=3,
        type=float,
        metavar=("X", "Y", "THETA"),
        default=None,
        help="prior robot pose (m, m, RADIANS): resolves the pi ambiguity of the symmetric LED "
        "pattern and picks the robot when several are in view",
    )
    leds.add_argument(
        "--roi",
        nargs=4,
        type=int,
        metavar=("U0", "V0", "W", "H"),
        default=None,
        help="process only this region of interest (whole-image pixels); the images may be whole "
        "frames or already W x H crops taken at U0, V0",
    )
    leds.add_argument(
        "--scenario",
        metavar="FILE",
        default=None,
        help="scenario TOML file (default: the embedded assets/scenarios/lab.toml)",
    )
    leds.add_argument(
        "--calibration",
        metavar="FILE",
        default=None,
        help="overhead calibration JSON (default: the shipped calibration of the scenario's camera)",
    )
    leds.add_argument(
        "--robot",
        metavar="NAME",
        default=None,
        help="robot whose LED layout to look for (default: the scenario's first robot)",
    )
    leds.add_argument(
        "--force",
        action="store_true",
        help="without --prior, pick the heading hypothesis nearest 0 (and the best rectangle) "
        "instead of reporting 'ambiguous'",
    )
    leds.set_defaults(func=detect_leds_command)
    return leds


@contextlib.contextmanager
def _native_stderr_captured() -> Iterator[list[str]]:
    """Capture what native code (the image codecs, e.g. "libpng error: ...") writes to file descriptor 2 while
    the block runs, so that a bad file gives the command's one-line error and not the codec's lines as well; the
    captured lines are in the list yielded, once the block has ended."""
    lines: list[str] = []
    sys.stderr.flush()
    saved = os.dup(2)
    with tempfile.TemporaryFile() as sink:
        os.dup2(sink.fileno(), 2)
        try:
            yield lines
        finally:
            os.dup2(saved, 2)
            os.close(saved)
            sink.seek(0)
            lines.extend(line.strip() for line in sink.read().decode("utf-8", "replace").splitlines() if line.strip())


def read_image(path: str | Path) -> np.ndarray:
    """An image file as OpenCV decodes it (unchanged depth and channels); OSError naming the file if it is
    missing, not a file or undecodable (a truncated file, a size beyond what OpenCV decodes), with the codec's own
    complaint where it gave one."""
    p = Path(path)
    if p.is_dir():
        raise OSError(21, "a folder, not an image file", str(p))
    if not p.is_file():
        raise OSError(2, "no such image file", str(p))
    image, problem = None, "not an image file OpenCV can decode"
    with _native_stderr_captured() as codec:
        try:
            image = cv2.imread(str(p), cv2.IMREAD_UNCHANGED)
        except cv2.error as exc:
            problem = f"OpenCV refused to decode it, failed check: {exc.err}"
    if image is None:
        said = "; ".join(codec)
        raise OSError(5, f"cannot read the image ({problem}{': ' + said if said else ''})", str(p))
    return image


def read_frame(path: str | Path) -> np.ndarray:
    """An image file as uint8 grey (a 3- or 4-channel file is converted from BGR or BGRA); OSError if unreadable,
    ValueError naming the file, shape and dtype if it is not 8-bit grey or colour."""
    from vision.overhead.leds import as_grey

    return as_grey(read_image(path), f"image {path}")


def _check_prior(prior: list[float] | None) -> list[float] | None:
    if prior is None:
        return None
    if not all(math.isfinite(v) for v in prior):
        raise ValueError(f"--prior {' '.join(str(v) for v in prior)}: must be finite numbers")
    return [float(v) for v in prior]


def detect_leds_command(args: argparse.Namespace) -> int:
    """Handler of ``detect leds``: prints the JSON result; returns 0 (also when the detection fails for an
    ordinary reason: see ``ok`` and ``reason``)."""
    from vision.overhead.leds import LedPipelineConfig, locate_robot
    from vispos.cli.render import check_roi
    from vispos.files import json_bytes

    scenario = load_scenario(args.scenario)
    cam = scenario.camera(args.camera)
    robot = scenario.robot(args.robot)
    prior = _check_prior(args.prior)
    on = read_frame(args.on)
    off = read_frame(args.off)
    if on.shape != off.shape:
        raise ValueError(
            f"{args.on} is {on.shape[1]}x{on.shape[0]} but {args.off} is {off.shape[1]}x{off.shape[0]}; "
            "the ON and OFF frames must have the same size"
        )
    calib = load_calibration(scenario, cam.name, args.calibration)
    W, H = (int(v) for v in calib.image_size)
    roi = check_roi(args.roi, (W, H), cam.name)
    if roi is None and (on.shape[1], on.shape[0]) != (W, H):
        raise ValueError(
            f"{args.on} is {on.shape[1]}x{on.shape[0]} but camera {cam.name!r} is calibrated for "
            f"{W}x{H} (give --roi U0 V0 W H for a region-of-interest crop)"
        )
    config = LedPipelineConfig(force_without_prior=bool(args.force))
    if roi is not None and (on.shape[1], on.shape[0]) not in ((W, H), (roi[2], roi[3])):
        raise ValueError(
            f"{args.on} is {on.shape[1]}x{on.shape[0]}: neither the whole {W}x{H} image of camera "
            f"{cam.name!r} nor the {roi[2]}x{roi[3]} --roi"
        )
    result = locate_robot(
        on,
        off,
        calib,
        robot.leds,
        prior=prior,
        roi=roi,
        config=config,
        systematics=overhead_systematics(scenario, cam.name, robot.name),
    )
    record: dict[str, Any] = result.to_dict()
    record.update(
        {
            "camera": cam.name,
            "robot": robot.name,
            "calibration": args.calibration if args.calibration is not None else "shipped default",
            "prior": prior,
            "roi": None if roi is None else list(roi),
            "images": {"on": str(args.on), "off": str(args.off)},
        }
    )
    sys.stdout.write(json_bytes(record).decode("utf-8"))
    return 0 if result.ok else 1
