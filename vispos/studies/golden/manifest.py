"""The on-disk format of a golden set: a folder with ``manifest.json``, ``scenario.toml`` (the scenario the
frames were rendered from, byte for byte) and one lossless PNG per image.

``manifest.json`` (``docs/golden-frames.md`` lists every key): ``format`` ("vispos-golden-frames"),
``format_version`` (:data:`FORMAT_VERSION`), ``set`` (its name), ``seed``, ``poses_per_band``, ``scenario``
(``file``, ``name``, ``sha256``), ``packages`` (the versions of vispos, pybullet, OpenCV, NumPy, SciPy and
Python it was recorded with), ``checksums`` (PNG file name -> sha256 of its bytes) and ``frames``, each with
``id``, ``kind``, ``case``, ``band``, ``recipe``, ``inputs``, ``files`` (image name -> PNG file), ``truth`` and
``outputs`` (the paper's pipelines' output in the detector interface, :mod:`vispos.studies.golden.pipelines`).
"""

from __future__ import annotations

import hashlib
import json
import platform
from collections.abc import Mapping
from importlib import metadata
from pathlib import Path
from typing import Any

import numpy as np

from vispos import version

__all__ = [
    "FORMAT",
    "FORMAT_VERSION",
    "MANIFEST",
    "SCENARIO_FILE",
    "decode_png",
    "package_versions",
    "read_images",
    "read_manifest",
    "sha256",
]

FORMAT = "vispos-golden-frames"
FORMAT_VERSION = 1
MANIFEST = "manifest.json"
SCENARIO_FILE = "scenario.toml"
FRAME_KEYS = ("id", "kind", "case", "recipe", "inputs", "files", "truth", "outputs")
KINDS = ("overhead", "onboard")


def sha256(data: bytes) -> str:
    """Hex sha256 of ``data``."""
    return hashlib.sha256(data).hexdigest()


def _version(dist: str) -> str:
    try:
        return metadata.version(dist)
    except metadata.PackageNotFoundError:
        return "unknown"


def package_versions() -> dict[str, str]:
    """Versions of what renders the frames and runs the pipelines: vispos, pybullet, OpenCV, NumPy, SciPy,
    Python."""
    import cv2
    import scipy

    return {
        "vispos": version(),
        "pybullet": _version("pybullet"),
        "opencv": str(cv2.__version__),
        "numpy": str(np.__version__),
        "scipy": str(scipy.__version__),
        "python": platform.python_version(),
    }


def read_manifest(folder: str | Path) -> dict[str, Any]:
    """The manifest of the golden set in ``folder``, checked: ValueError (or OSError for a missing file) naming
    the file and what is wrong with it."""
    path = Path(folder) / MANIFEST
    if Path(folder).is_file():
        raise OSError(20, "a file, not a golden-set folder", str(folder))
    if not Path(folder).is_dir():
        raise OSError(2, "no such golden-set folder", str(folder))
    if not path.is_file():
        raise OSError(2, "no manifest.json: not a golden set (record one with vispos frames record)", str(path))
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ValueError(f"{path}: not a valid JSON manifest ({exc})") from None
    if not isinstance(data, dict) or data.get("format") != FORMAT:
        raise ValueError(f"{path}: not a golden-set manifest (no 'format': {FORMAT!r})")
    if data.get("format_version") != FORMAT_VERSION:
        raise ValueError(
            f"{path}: format_version {data.get('format_version')!r}; this vispos reads {FORMAT_VERSION} "
            "(record the set again with vispos frames record)"
        )
    for key in ("scenario", "checksums", "frames", "seed"):
        if key not in data:
            raise ValueError(f"{path}: key {key!r} missing")
    frames = data["frames"]
    if not isinstance(frames, list) or not frames:
        raise ValueError(f"{path}: 'frames' must be a non-empty list")
    ids = set()
    for i, frame in enumerate(frames):
        missing = [k for k in FRAME_KEYS if not isinstance(frame, dict) or k not in frame]
        if missing:
            raise ValueError(f"{path}: frames[{i}] lacks {', '.join(missing)}")
        if frame["kind"] not in KINDS:
            raise ValueError(f"{path}: frames[{i}] ({frame['id']}): kind {frame['kind']!r} is not one of {KINDS}")
        unknown = [f for f in frame["files"].values() if f not in data["checksums"]]
        if unknown:
            raise ValueError(f"{path}: frames[{i}] ({frame['id']}): no checksum for {', '.join(unknown)}")
        derive = frame["recipe"].get("derive")
        if derive is not None and derive.get("from") not in ids:
            raise ValueError(
                f"{path}: frames[{i}] ({frame['id']}) derives from {derive.get('from')!r}, not an earlier frame"
            )
        ids.add(frame["id"])
    return data


def decode_png(data: bytes, where: str) -> np.ndarray:
    """The pixels of PNG ``data``: grey (H, W) or RGB (H, W, 3) uint8; ValueError naming ``where`` if undecodable."""
    import cv2

    image = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
    if image is None:
        raise ValueError(f"{where}: cannot decode the PNG")
    return cv2.cvtColor(image, cv2.COLOR_BGR2RGB) if image.ndim == 3 else image


def read_images(folder: str | Path, manifest: Mapping[str, Any], frame: Mapping[str, Any]) -> dict[str, np.ndarray]:
    """The stored images of ``frame`` (name -> pixels), each file checked against its sha256 in the manifest;
    ValueError naming the file when it does not match, OSError when it is missing."""
    images = {}
    for name, file in frame["files"].items():
        path = Path(folder) / file
        data = path.read_bytes()
        if sha256(data) != manifest["checksums"][file]:
            raise ValueError(f"{path}: sha256 does not match the manifest (the file was changed or is corrupt)")
        images[name] = decode_png(data, str(path))
    return images
