"""The on-board camera's calibration file: the per-frame edge noise the sheet estimator's two-level error model
uses (:class:`uncertainty.sheet_errors.EdgeNoise`) and the edge detector's response, where it sees the frame
band's edges (:class:`uncertainty.sheet_errors.EdgeResponse`), measured by ``vispos calibrate onboard``.

Format ``vispos-onboard-noise`` version 7 (JSON): ``scenario``, ``robot``, ``edge_noise`` (the EdgeNoise fields),
``response`` (the EdgeResponse fields, or null), ``resense`` (the re-sensed edge noise's correction,
:class:`uncertainty.sheet_errors.ResenseCorrection`, or null), ``spread`` (the calibration frames' edge spread and
wall contrast, :class:`uncertainty.sheet_errors.EdgeSpread`, or null) and ``meta`` (how it was measured: poses,
frames, the noise fit, per-pose rows). Older versions are read too: version 6 (one wall contrast range at every
band width), version 5 (no wall contrast: no backdrop
correction), version 4 (no edge spread), version 3 (no re-sensing
correction), version 2 (no
strength exponent or wide-window factor: the noise inversely proportional to the strength, one window) and
version 1 (no response either). The package ships the default scenario's in
``assets/calibration/<scenario>/onboard_<robot>.json``.
"""

from __future__ import annotations

import functools
import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from uncertainty.sheet_errors import EdgeNoise, EdgeResponse, EdgeSpread, ResenseCorrection
from vision.calibration_files import ENVIRONMENT, calibration_file, searched
from vision.jsonable import jsonable
from vision.overhead.calibration import CalibrationError

__all__ = [
    "FORMAT",
    "READABLE",
    "VERSION",
    "OnboardNoise",
    "default_onboard_noise",
    "find_onboard_noise",
    "onboard_noise_path",
]

FORMAT = "vispos-onboard-noise"
VERSION = 7
READABLE = (1, 2, 3, 4, 5, 6, 7)


@dataclass(frozen=True)
class OnboardNoise:
    """A robot's on-board camera noise calibration (module docstring)."""

    scenario: str
    robot: str
    edge_noise: EdgeNoise
    meta: dict[str, Any] = field(default_factory=dict)
    response: EdgeResponse | None = None
    resense: ResenseCorrection | None = None
    spread: EdgeSpread | None = None

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready, versioned."""
        return {
            "format": FORMAT,
            "version": VERSION,
            "scenario": self.scenario,
            "robot": self.robot,
            "edge_noise": self.edge_noise.to_dict(),
            "response": None if self.response is None else self.response.to_dict(),
            "resense": None if self.resense is None else self.resense.to_dict(),
            "spread": None if self.spread is None else self.spread.to_dict(),
            "meta": jsonable(self.meta),
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any], source: str = "<dict>") -> OnboardNoise:
        """Inverse of :meth:`to_dict` (and reads version 1); CalibrationError naming ``source`` and the problem."""
        if d.get("format") != FORMAT or d.get("version") not in READABLE:
            raise CalibrationError(
                f"{source}: not a {FORMAT} file of version {' or '.join(map(str, READABLE))} "
                f"(format {d.get('format')!r}, version {d.get('version')!r})"
            )
        try:
            response, resense, spread = d.get("response"), d.get("resense"), d.get("spread")
            return cls(
                str(d["scenario"]),
                str(d["robot"]),
                EdgeNoise.from_dict(d["edge_noise"]),
                dict(d.get("meta", {})),
                None if response is None else EdgeResponse.from_dict(response),
                None if resense is None else ResenseCorrection.from_dict(resense),
                None if spread is None else EdgeSpread.from_dict(spread),
            )
        except (KeyError, TypeError, ValueError) as exc:
            raise CalibrationError(f"{source}: malformed on-board noise calibration: {exc}") from None

    def save(self, path: str | Path) -> Path:
        """Write as JSON (atomically: a temporary file renamed)."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(path.name + ".tmp")
        tmp.write_text(json.dumps(self.to_dict(), indent=1, allow_nan=False) + "\n", encoding="utf-8")
        tmp.replace(path)
        return path

    @classmethod
    def load(cls, path: str | Path) -> OnboardNoise:
        """Read a file; CalibrationError names the file and the problem."""
        path = Path(path)
        try:
            data = json.loads(path.read_text(encoding="utf-8"))
        except FileNotFoundError:
            raise CalibrationError(f"{path}: no such file (run `vispos calibrate onboard`)") from None
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise CalibrationError(f"{path}: cannot read: {exc}") from None
        return cls.from_dict(data, str(path))


def onboard_noise_path(out_dir: str | Path, scenario: str, robot: str) -> Path:
    """``<out_dir>/<scenario>/onboard_<robot>.json``."""
    return Path(out_dir) / scenario / f"onboard_{robot}.json"


def default_onboard_noise(scenario: Any, robot: str) -> OnboardNoise:
    """The calibration of ``robot``'s on-board camera in ``scenario`` (an object with ``name`` or the name):
    ``<scenario>/onboard_<robot>.json`` in the user's calibration folders or else among the package's
    (:func:`vision.calibration_files.calibration_file`); CalibrationError naming the places looked in and the
    command that makes it when missing."""
    cal = find_onboard_noise(scenario, robot)
    if cal is None:
        raise CalibrationError(
            f"no on-board noise calibration (looked for {searched(_name(scenario), f'onboard_{robot}.json')}); run "
            f"`vispos calibrate onboard --scenario FILE --robot {robot} --out DIR` and put DIR on {ENVIRONMENT}"
        )
    return cal


def _name(scenario: Any) -> str:
    """The name of ``scenario`` (an object with ``name``, or the name itself)."""
    return scenario if isinstance(scenario, str) else getattr(scenario, "name", "")


def find_onboard_noise(scenario: Any, robot: str) -> OnboardNoise | None:
    """As :func:`default_onboard_noise`, but None when there is no calibration for that camera; a file that
    cannot be read is still a CalibrationError (never silently replaced by no calibration)."""
    resource, where = calibration_file(_name(scenario), f"onboard_{robot}.json")
    if not resource.is_file():
        return None
    if isinstance(resource, os.PathLike):
        st = os.stat(resource)
        return _read_found(resource, where, (st.st_ino, st.st_mtime_ns, st.st_size))
    return _parse_found(resource, where)


@functools.lru_cache(maxsize=16)
def _read_found(resource: os.PathLike[str], where: str, stamp: tuple[int, int, int]) -> OnboardNoise:
    """A calibration file read once per version of it: ``stamp`` (inode, mtime, size) is part of the key,
    so a file replaced or rewritten is read again. The planner asks for it with every landmark's fix model (the
    design's mission objective thousands of times); the object is shared: read-only."""
    return _parse_found(resource, where)


def _parse_found(resource: Any, where: str) -> OnboardNoise:
    """The calibration in the file ``resource`` (a Path or a Traversable), CalibrationError naming ``where``."""
    try:
        data = json.loads(resource.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise CalibrationError(f"{where}: cannot read: {exc}") from None
    return OnboardNoise.from_dict(data, where)
