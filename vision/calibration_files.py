"""Where a scenario's calibration files are found: first in the folders a user names in the environment variable
``VISPOS_CALIBRATION_PATH`` (separated by ``os.pathsep``, ``:`` on POSIX), then among the package's own
(``assets/calibration``).

Each folder is laid out as ``vispos calibrate`` writes its ``--out``: ``<folder>/<scenario name>/<file>`` with the
overhead cameras' ``<camera>.json``, the on-board cameras' ``onboard_<robot>.json`` and the validated
``fix_margins.json``. So a room of one's own is calibrated once (``vispos calibrate overhead --scenario FILE
--camera NAME --out DIR`` for each camera) and every command then finds its files: ``export
VISPOS_CALIBRATION_PATH=DIR``. A folder on the path shadows the package's file of the same scenario and name.
"""

from __future__ import annotations

import importlib.resources
import os
from importlib.resources.abc import Traversable
from pathlib import Path

ENVIRONMENT = "VISPOS_CALIBRATION_PATH"
"""The environment variable that lists the user's calibration folders."""


def _folders() -> list[Path]:
    """The user's calibration folders, in the order of :data:`ENVIRONMENT`."""
    return [Path(f).expanduser() for f in os.environ.get(ENVIRONMENT, "").split(os.pathsep) if f]


def calibration_file(scenario: str, filename: str) -> tuple[Traversable, str]:
    """The file ``filename`` of ``scenario``'s calibrations: the first ``<folder>/<scenario>/<filename>`` that is a
    file among the folders of :data:`ENVIRONMENT`, else the package's ``assets/calibration/<scenario>/<filename>``
    (which may not exist: ``is_file()`` tells). Returns the file and the name to show in messages (the path, or
    ``assets/calibration/...`` for the package's)."""
    for folder in _folders():
        path = folder / scenario / filename
        if path.is_file():
            return path, str(path)
    shipped = importlib.resources.files("vispos.assets") / "calibration" / scenario / filename
    return shipped, f"assets/calibration/{scenario}/{filename}"


def searched(scenario: str, filename: str) -> str:
    """Where :func:`calibration_file` looked, for a message that none was found."""
    places = [str(folder / scenario / filename) for folder in _folders()]
    return ", ".join([*places, f"assets/calibration/{scenario}/{filename}"])
