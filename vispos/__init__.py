"""vispos, the application side of the testbed: the ``vispos`` command line, the studies it runs and the report.

Four rooms, each importing only the ones before it (``tests/test_layering.py`` checks it):

- :mod:`vispos.agents`: robots and camera agents that negotiate positioning over UDP (the lower floors only);
- the base: :mod:`vispos.files` (the file formats and readers every command shares) and :mod:`vispos.progress`;
- :mod:`vispos.studies`: library functions that run the testbed and return results (accuracy evaluations,
  validation campaigns, calibration, the planning problem and its closed loop, infrastructure design, golden
  frame sets, benchmarks);
- :mod:`vispos.report`: figures and the HTML report, drawn from the studies' results;
- :mod:`vispos.cli`: the command modules, one per ``vispos`` command: parse the arguments, call the library,
  write its result.

The lower floors (``uncertainty``, ``vision``, ``sim``, ``planning``) are the models, pipelines, renderer and
planner themselves; the shipped data (scenarios, meshes, calibrations) are :mod:`vispos.assets`.
"""

from __future__ import annotations

import importlib.metadata
import tomllib
from pathlib import Path

__all__ = ["version"]


def version() -> str:
    """The installed distribution's version, or the one in the source tree's ``pyproject.toml``."""
    try:
        return importlib.metadata.version("vispos")
    except importlib.metadata.PackageNotFoundError:
        pass
    pyproject = Path(__file__).resolve().parent.parent / "pyproject.toml"
    try:
        return str(tomllib.loads(pyproject.read_text(encoding="utf-8"))["project"]["version"])
    except (OSError, KeyError, tomllib.TOMLDecodeError):
        return "unknown"
