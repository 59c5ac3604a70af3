"""The application's shared file formats and readers: strict JSON, PNG, atomic output, the scenario and calibration a
command reads, and the argument checks the commands and the studies share.

OpenCV and the calibration module are imported by the functions that need them, so that a command that reads a
scenario only (``vispos scenario check``) does not load them.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any

import numpy as np

from sim.scenario import Scenario, ScenarioError, load_scenario
from vision.atomic import write_files_atomically
from vision.jsonable import jsonable

__all__ = [
    "check_seed",
    "encode_png",
    "ensure_parent",
    "json_bytes",
    "load_calibration",
    "read_scenario",
    "write_json",
]


def check_seed(seed: int) -> int:
    """A non-negative integer seed; ValueError otherwise."""
    if seed < 0:
        raise ValueError(f"--seed must be a non-negative integer, got {seed}")
    return int(seed)


def ensure_parent(path: Path) -> None:
    """Create the parent folders of ``path``; OSError naming the folder if that is impossible."""
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except FileExistsError as exc:
        raise OSError(
            exc.errno, "cannot create the output folder: a file of that name exists", str(exc.filename or path.parent)
        ) from None
    except OSError as exc:
        raise OSError(
            exc.errno, f"cannot create the output folder: {exc.strerror}", str(exc.filename or path.parent)
        ) from None


def encode_png(image: np.ndarray) -> bytes:
    """PNG bytes of a grey (H, W) or RGB (H, W, 3) uint8 image (converted to OpenCV's BGR order)."""
    import cv2  # heavy: only the commands that write images load it

    img = np.ascontiguousarray(image)
    if img.ndim == 3:
        img = cv2.cvtColor(img, cv2.COLOR_RGB2BGR)
    ok, buf = cv2.imencode(".png", img)
    if not ok:
        raise OSError("PNG encoding failed")
    return buf.tobytes()


def json_bytes(record: dict[str, Any]) -> bytes:
    """Pretty, strict JSON bytes (UTF-8, trailing newline); NaN / inf become null (e.g. the corners of a
    landmark behind the camera)."""
    return (json.dumps(jsonable(record), indent=2, allow_nan=False) + "\n").encode("utf-8")


def write_json(path: Path, record: dict[str, Any]) -> None:
    """Write ``record`` as strict JSON, atomically (folders created)."""
    ensure_parent(path)
    write_files_atomically([(path, json_bytes(record))])


def read_scenario(path: str | None) -> Scenario | None:
    """Load a scenario for a command; on a bad or unreadable file print ``error: ...`` to stderr and
    return None (the command then exits 2)."""
    try:
        return load_scenario(path)
    except ScenarioError as exc:
        print(f"error: {exc}", file=sys.stderr)
    except OSError as exc:
        print(f"error: {path}: cannot read file: {exc.strerror or exc}", file=sys.stderr)
    return None


def load_calibration(scenario: Any, camera: str, path: str | None) -> Any:
    """The calibration to use: the file ``path`` (checked to be for ``camera``), else the scenario's
    ``vision.overhead.calibration.default_calibration(scenario, camera)`` (the user's calibration folders, then
    the package's); ValueError when there is none."""
    from vision.overhead.calibration import NO_CALIBRATION, CalibrationError, OverheadCalibration, default_calibration

    if path is not None:
        calib = OverheadCalibration.load(path)
        if calib.camera != camera:
            raise ValueError(f"calibration {path} is for camera {calib.camera!r}, not {camera!r}")
        return calib
    try:
        return default_calibration(scenario, camera)
    except CalibrationError as exc:
        if str(exc).startswith(NO_CALIBRATION):
            raise ValueError(f"{exc}, or give --calibration FILE") from None
        raise  # a shipped file that is unreadable or for another camera: says which
