"""PyBullet, imported without its build banner.

The ``pybullet`` extension prints ``pybullet build time: ...`` on the process's standard error when it is
imported, which put a line before every command's own output and error messages. It is imported here once
with file descriptor 2 pointed at the null device for the duration of the import; everything else in the
package takes it from here (``from sim.bullet import pybullet as p``).
"""

from __future__ import annotations

import os
import sys
from types import ModuleType

__all__ = ["pybullet"]


def _quiet_import() -> ModuleType:
    sys.stderr.flush()
    saved = os.dup(2)
    null = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(null, 2)
        import pybullet
    finally:
        os.dup2(saved, 2)
        os.close(saved)
        os.close(null)
    return pybullet


pybullet = _quiet_import()
