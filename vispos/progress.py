"""Progress of loops that render many frames or run many trials, on stderr.

Three modes, chosen by :func:`progress_mode`:

* ``"bar"``: a tqdm bar, when stderr is a terminal;
* ``"lines"``: when stderr is not a terminal (a pipe, a log file, CI), one plain line now and then --
  ``validate overhead: 4 500/15 000 trials (30 %), 6 min 12 s`` -- each time another tenth is done (at most
  one line per 5 s) and at least once a minute, and a last line with the total time, so that ``make
  reproduce | cat`` or a job under ``nohup`` shows where it is without a bar's carriage returns;
* ``"off"``: nothing.

The environment variable ``VISPOS_PROGRESS`` overrides the choice: ``1`` forces the bar (e.g. to watch a long
job through ``tee``), ``lines`` forces the lines, ``0`` silences both.
"""

from __future__ import annotations

import os
import sys
import time
from collections.abc import Iterable, Iterator
from typing import Any, Protocol, TypeVar

from tqdm import tqdm

__all__ = ["ENV_VAR", "Progress", "progress", "progress_bar", "progress_enabled", "progress_mode"]

ENV_VAR = "VISPOS_PROGRESS"
LINE_EVERY_S = 60.0
LINE_AT_LEAST_S = 5.0

T = TypeVar("T")


class Progress(Protocol):
    """What a loop calls on its progress display (a tqdm bar or :class:`_Lines`)."""

    def update(self, n: int = 1) -> Any: ...

    def close(self) -> None: ...


def progress_mode() -> str:
    """``"bar"``, ``"lines"`` or ``"off"`` (module docstring): ``VISPOS_PROGRESS`` = 1 / lines / 0 forces it, else
    a bar on a terminal and lines elsewhere."""
    forced = os.environ.get(ENV_VAR, "").strip().lower()
    if forced in ("1", "bar"):
        return "bar"
    if forced == "lines":
        return "lines"
    if forced == "0":
        return "off"
    isatty = getattr(sys.stderr, "isatty", None)
    try:
        return "bar" if isatty and isatty() else "lines"
    except (OSError, ValueError):  # a closed or detached stream
        return "off"


def progress_enabled() -> bool:
    """Whether a tqdm bar is shown (:func:`progress_mode` is ``"bar"``)."""
    return progress_mode() == "bar"


def _count(n: int) -> str:
    return f"{n:,}".replace(",", " ")


def _duration(seconds: float) -> str:
    s = round(seconds)
    return f"{s // 60} min {s % 60} s" if s >= 60 else f"{seconds:.1f} s"


class _Lines:
    """Progress as occasional plain lines on stderr (the ``"lines"`` mode of the module docstring)."""

    def __init__(self, total: int | None, desc: str | None, unit: str, initial: int = 0) -> None:
        self.total, self.desc, self.unit, self.n = total, desc or "progress", unit, int(initial)
        self.t0 = self.last = time.monotonic()
        self.mark = self._next_mark()

    def _next_mark(self) -> float:
        if not self.total:
            return float("inf")
        tenth = max(self.total / 10.0, 1.0)
        return (int(self.n / tenth) + 1) * tenth

    def _line(self, now: float, final: bool = False) -> None:
        units = self.unit if self.unit.endswith("s") else f"{self.unit}s"
        done = _count(self.n)
        if self.total:
            done = f"{done}/{_count(self.total)} {units} ({100.0 * self.n / self.total:.0f} %)"
        else:
            done = f"{done} {units}"
        verb = "done in " if final else ""
        print(f"{self.desc}: {done}, {verb}{_duration(now - self.t0)}", file=sys.stderr, flush=True)
        self.last = now

    def update(self, n: int = 1) -> None:
        """Count ``n`` more steps; print a line when another tenth is done (not within 5 s of the last line) or
        a minute has passed, but not for the last step (:meth:`close` prints that)."""
        self.n += int(n)
        if self.total and self.n >= self.total:
            return  # the last line is close()'s
        now = time.monotonic()
        if (self.n >= self.mark and now - self.last >= LINE_AT_LEAST_S) or now - self.last >= LINE_EVERY_S:
            self._line(now)
        if self.n >= self.mark:
            self.mark = self._next_mark()

    def close(self) -> None:
        """The last line, with the total time (none for a loop done within a second)."""
        now = time.monotonic()
        if now - self.t0 >= 1.0:
            self._line(now, final=True)


def progress_bar(
    total: int | None, desc: str | None, unit: str = "frame", *, initial: int = 0, **tqdm_options: Any
) -> Progress:
    """A progress display for a loop of ``total`` steps that calls ``update`` and ``close`` itself: a tqdm bar
    (``tqdm_options`` passed on), :class:`_Lines`, or a disabled bar (:func:`progress_mode`)."""
    mode = progress_mode()
    if mode == "lines":
        return _Lines(total, desc, unit, initial)
    options = {"dynamic_ncols": True, **tqdm_options}
    return tqdm(total=total, initial=initial, desc=desc, unit=unit, file=sys.stderr, disable=mode == "off", **options)


def progress(
    iterable: Iterable[T],
    total: int | None = None,
    desc: str | None = None,
    *,
    unit: str = "frame",
    leave: bool = False,
) -> Iterator[T]:
    """Iterate over ``iterable`` showing progress (:func:`progress_mode`).

    ``total`` defaults to ``len(iterable)`` when it has one; ``desc`` labels the display; ``unit`` names
    one step; a bar is removed at the end unless ``leave``.
    """
    if total is None and hasattr(iterable, "__len__"):
        total = len(iterable)  # type: ignore[arg-type]
    bar = progress_bar(total, desc, unit, leave=leave)
    try:
        for item in iterable:
            yield item
            bar.update(1)
    finally:
        bar.close()
