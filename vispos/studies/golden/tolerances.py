"""The tolerances of ``vispos frames check``: how much a frame or an output may move before it counts as drift.

A tolerance file is TOML with any of the keys of :data:`DEFAULT_TOLERANCES` at its top level (a
``[tolerances]`` table holding them is read too), each a non-negative number; a key not listed there is an
error naming the file and the key. The defaults ask for identical frames and outputs equal to well below
anything the pipelines resolve: what another platform's floating point may change, not what a parameter
change does.
"""

from __future__ import annotations

import math
import tomllib
from pathlib import Path
from typing import Any

__all__ = ["DEFAULT_TOLERANCES", "TOLERANCE_NOTES", "load_tolerances"]

DEFAULT_TOLERANCES: dict[str, float] = {
    "pixels_changed_fraction": 0.0,
    "pixel_change_max": 0.0,
    "position_m": 1e-4,
    "heading_rad": 1e-4,
    "points_px": 0.01,
    "cov_ratio": 1.01,
}
"""Tolerance key -> default value."""

TOLERANCE_NOTES: dict[str, str] = {
    "pixels_changed_fraction": "renderer: fraction of a frame's pixels that may differ from the stored frame",
    "pixel_change_max": "renderer: largest change of one pixel value (grey or colour levels, 0-255)",
    "position_m": "pipeline: move of the estimated position (m)",
    "heading_rad": "pipeline: change of the estimated heading (rad)",
    "points_px": "pipeline: move of an LED centre or a landmark corner (image pixels)",
    "cov_ratio": "pipeline: covariance ratio, the largest of lambda and 1/lambda over the generalised "
    "eigenvalues of (now, recorded); 1 = equal",
}
"""Tolerance key -> what it bounds."""


def load_tolerances(path: str | Path | None) -> dict[str, float]:
    """The defaults, overridden by the TOML file ``path`` (module docstring); ValueError naming the file and the
    key for an unknown key or a value that is not a non-negative number (a ``cov_ratio`` below 1); OSError when
    the file cannot be read."""
    tolerances = dict(DEFAULT_TOLERANCES)
    if path is None:
        return tolerances
    where = str(path)
    try:
        data: dict[str, Any] = tomllib.loads(Path(path).read_text(encoding="utf-8"))
    except tomllib.TOMLDecodeError as exc:
        raise ValueError(f"tolerance file {where}: TOML syntax error: {exc}") from None
    except UnicodeDecodeError:
        raise ValueError(f"tolerance file {where}: not a UTF-8 text file") from None
    if isinstance(data.get("tolerances"), dict) and len(data) == 1:
        data = data["tolerances"]
    for key, value in data.items():
        if key not in DEFAULT_TOLERANCES:
            raise ValueError(f"tolerance file {where}: unknown key {key!r}; known: {', '.join(DEFAULT_TOLERANCES)}")
        ok = isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value) and value >= 0
        if not ok or (key == "cov_ratio" and value < 1.0):
            least = "a number >= 1" if key == "cov_ratio" else "a non-negative number"
            raise ValueError(f"tolerance file {where}: key {key!r} must be {least}, got {value!r}")
        tolerances[key] = float(value)
    return tolerances
