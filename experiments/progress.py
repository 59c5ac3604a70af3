"""Progress bars for loops that render many frames (tqdm on stderr, quiet in logs).

A bar is shown only when stderr is a terminal, so CI logs and redirected output stay clean.
The environment variable ``VISPOS_PROGRESS`` overrides this: ``1`` forces bars on (e.g. to watch
a long job through ``tee``), ``0`` forces them off.
"""

from __future__ import annotations

import os
import sys
from collections.abc import Iterable, Iterator
from typing import TypeVar

from tqdm import tqdm

__all__ = ["ENV_VAR", "progress", "progress_enabled"]

ENV_VAR = "VISPOS_PROGRESS"

T = TypeVar("T")


def progress_enabled() -> bool:
    """Whether progress bars are shown: ``VISPOS_PROGRESS`` = 1 / 0 forces it, else stderr is a TTY."""
    forced = os.environ.get(ENV_VAR, "").strip()
    if forced == "1":
        return True
    if forced == "0":
        return False
    isatty = getattr(sys.stderr, "isatty", None)
    try:
        return bool(isatty and isatty())
    except (OSError, ValueError):  # a closed or detached stream
        return False


def progress(
    iterable: Iterable[T],
    total: int | None = None,
    desc: str | None = None,
    *,
    unit: str = "frame",
    leave: bool = False,
) -> Iterator[T]:
    """Iterate over ``iterable`` with a tqdm bar on stderr (see :func:`progress_enabled`).

    ``total`` defaults to ``len(iterable)`` when it has one; ``desc`` labels the bar; ``unit`` names
    one step; the bar is removed at the end unless ``leave``.
    """
    if total is None and hasattr(iterable, "__len__"):
        total = len(iterable)  # type: ignore[arg-type]
    return iter(
        tqdm(
            iterable,
            total=total,
            desc=desc,
            unit=unit,
            leave=leave,
            file=sys.stderr,
            disable=not progress_enabled(),
            dynamic_ncols=True,
        )
    )
