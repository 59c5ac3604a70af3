"""``vispos detect landmark``: the on-board camera's coded-landmark pipeline (paper section 2.2) on an image file.

``vispos detect landmark IMG.png [--scenario F] [--robot NAME] [--estimator sheet|paper] [--sigma-px S]`` reads a
colour image taken by the robot's on-board camera, runs :func:`vision.landmark.detect.detect_landmarks` with the
camera of the scenario's robot (intrinsics from its CCD size, resolution and focal length; its mounting on the
robot), the landmark poses and heights of the scenario and, for the sheet estimator (the default), its
two-level error model (the camera's shipped edge-noise calibration and the scenario's tolerances:
:func:`sim.fix_models.sheet_models`), and prints one JSON object (a stable interface; SI units, angles in rad,
image pixels with u right, v down, pixel centres at integers):

- ``ok`` (bool: at least one landmark gave a robot pose), ``reason`` (null when ok, else the furthest step a
  candidate reached: ``no_green_region``, ``truncated``, ``no_frame``, ``too_small``, ``low_contrast``,
  ``ambiguous_code``, ``invalid_code``, ``unknown_id``, ``blurred``, ``compressed``, ``bad_geometry``,
  ``inconsistent``);
- ``detections``: one per valid code read (several landmarks in one image give several), each
  ``{"id", "estimator", "pose", "cov", "cov_frame", "cov_sys", "area95_cm2", "corners_px", "rotated", "reason",
  "diagnostics"}``: ``pose`` the robot pose [x, y, theta] from that landmark or null (``reason``
  "unknown_id" when the scenario does not list the id, "blurred" / "compressed" for a frame blurrier than the
  camera's calibration can model / block-coded by an unidentified coding or with two poses the coding's offsets
  could swap, "bad_geometry" when the sheet's edges do not fit,
  "inconsistent" when the frame holds an id twice or two landmarks whose robot poses disagree beyond their
  covariances; a JPEG file's fix carries the coding's edge
  offsets in ``cov_sys``, and ``diagnostics.sharpness`` its estimated ``jpeg_quality`` and ``coding_sigma_px``),
  ``cov`` its 3x3 covariance (order x, y, theta; the sheet estimator's ``cov_frame + cov_sys``, or eq. 24-29
  for the paper's), ``area95_cm2`` the 95 % position ellipse, ``corners_px`` the inner-frame corners TL, TR,
  BR, BL of the sheet (relabelled when the sheet is upside down, ``rotated``);
- ``rejected`` (candidates that failed and why), ``timings_ms``; context: ``image``, ``image_size``,
  ``robot``, ``scenario``, ``camera`` (the intrinsics and mount used), ``estimator``, ``sigma_px``.

An ordinary failure (nothing found, an unreadable code) is a result (``ok`` false, the JSON printed all the
same) with exit status 1; a frame in which at least one landmark was located exits 0. Errors -- a
missing or undecodable file, an image that is not 8-bit colour, an image whose size is not the camera's --
print ``error: ...`` and exit 2.
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from sim.scenario import load_scenario
from vispos.cli.detect import detect_group, read_image

__all__ = ["add_parser", "detect_landmark_command", "read_colour_image"]


def add_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Register ``detect landmark`` in the ``detect`` group (created by ``vispos.cli.detect.detect_group``
    if no other detector has created it yet)."""

    parser = detect_group(subparsers).add_parser(
        "landmark",
        help="on-board camera: robot pose from coded A4 landmarks in a colour image",
        description="Find the coded A4 landmarks in a colour image of a robot's on-board camera (paper section "
        "2.2: green ROIs, gradient maxima of the inner frame edges, fitted lines and their "
        "intersections, code read through the corners' homography), and print JSON with each "
        "landmark's id, inner-frame corners, the robot pose and its covariance (by default fitted "
        "to all the sheet's edges, with its per-frame and systematic parts). Pixels of the whole "
        "image; poses in metres and radians.",
    )
    parser.add_argument("image", metavar="IMG.png", help="colour image (8-bit, 3 channels) of the on-board camera")
    parser.add_argument(
        "--scenario",
        metavar="FILE",
        default=None,
        help="scenario TOML file: the robot's camera and the landmark poses (default: the embedded "
        "assets/scenarios/lab.toml)",
    )
    parser.add_argument(
        "--robot",
        metavar="NAME",
        default=None,
        help="robot whose on-board camera took the image (default: the scenario's first robot)",
    )
    parser.add_argument(
        "--estimator",
        choices=("sheet", "paper"),
        default="sheet",
        help="sheet: the pose fitted to all the sheet's edges with its two-level covariance "
        "(default); paper: eq. 9-13 on the four inner corners with eq. 24-29",
    )
    parser.add_argument(
        "--sigma-px",
        type=float,
        default=1.0,
        metavar="S",
        help="the paper's primary uncertainty of P in pixels (eq. 25-26: 1 pixel; default: 1)",
    )
    parser.set_defaults(func=detect_landmark_command)
    return parser


def read_colour_image(path: str | Path) -> np.ndarray:
    """An image file as (H, W, 3) uint8 RGB (a 4-channel file loses its alpha); OSError if missing or
    undecodable, ValueError naming the file, shape and dtype if it is not 8-bit colour (the pipeline segments
    the green filling by hue, so a grey image cannot be used)."""
    p = Path(path)
    image = read_image(p)
    if image.dtype != np.uint8 or image.ndim != 3 or image.shape[2] not in (3, 4):
        kind = "a grey image" if image.ndim == 2 or (image.ndim == 3 and image.shape[2] == 1) else "not 8-bit colour"
        raise ValueError(
            f"image {p} is {kind} (shape {image.shape}, dtype {image.dtype}); the landmark pipeline "
            "needs an 8-bit colour image (it finds the landmarks' green filling by its hue)"
        )
    code = cv2.COLOR_BGRA2RGB if image.shape[2] == 4 else cv2.COLOR_BGR2RGB
    return cv2.cvtColor(image, code)


def detect_landmark_command(args: argparse.Namespace) -> int:
    """Handler of ``detect landmark``: prints the JSON result; returns 0 (also when nothing valid is found:
    see ``ok`` and ``reason``)."""
    from sim.fix_models import known_landmarks, sheet_models
    from uncertainty.onboard_camera import CameraMount
    from vision.landmark.detect import detect_landmarks
    from vision.pinhole import PinholeIntrinsics
    from vispos.files import json_bytes

    if not (math.isfinite(args.sigma_px) and args.sigma_px > 0.0):
        raise ValueError(f"--sigma-px must be a positive number of pixels, got {args.sigma_px:g}")
    scenario = load_scenario(args.scenario)
    robot = scenario.robot(args.robot)
    cam = robot.camera
    K = PinholeIntrinsics.from_ccd(cam.resolution, cam.ccd_size, cam.focal)
    mount = CameraMount.of(cam)
    image = read_colour_image(args.image)
    if (image.shape[1], image.shape[0]) != (K.width, K.height):
        raise ValueError(
            f"image {args.image} is {image.shape[1]}x{image.shape[0]} but the on-board camera of robot "
            f"{robot.name!r} is {K.width}x{K.height}"
        )
    result = detect_landmarks(
        image,
        K,
        cam.pixel_pitch,
        cam.focal,
        mount,
        known_landmarks(scenario),
        sigma_px=float(args.sigma_px),
        estimator=args.estimator,
        sheet_model=sheet_models(scenario, robot.name),
    )
    record: dict[str, Any] = result.to_dict()
    on_robots = {r.landmark_id: r.name for r in scenario.robots if r.landmark_id is not None}
    for det in record["detections"]:
        if det["reason"] == "unknown_id" and det["id"] in on_robots:
            det["diagnostics"]["on_robot"] = on_robots[det["id"]]
    record.update(
        {
            "image": str(args.image),
            "image_size": [int(image.shape[1]), int(image.shape[0])],
            "robot": robot.name,
            "scenario": scenario.source,
            "camera": {
                "width": K.width,
                "height": K.height,
                "fx": K.fx,
                "fy": K.fy,
                "cx": K.cx,
                "cy": K.cy,
                "focal_m": float(cam.focal),
                "pixel_pitch_m": [float(v) for v in cam.pixel_pitch],
                "mount": {"x": mount.x, "y": mount.y, "z": mount.z, "yaw": mount.yaw, "pitch": mount.pitch},
            },
            "estimator": args.estimator,
            "sigma_px": float(args.sigma_px),
        }
    )
    sys.stdout.write(json_bytes(record).decode("utf-8"))
    return 0 if result.ok else 1
