"""Effects over many seeds for the report: per strategy the mean of each measure over independent seeds with
its bootstrap 95 % interval, and the paired difference of two strategies run on the same seeds
(:func:`uncertainty.consistency.mean_interval`). Figs. 9 and 15 state their effects this way, not from one
seed."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

from uncertainty.consistency import mean_interval
from vispos.report.html import Table

__all__ = ["SeedComparison", "interval_text"]


def interval_text(stats: Mapping[str, float], digits: int = 1) -> str:
    """``"12.3 [11.0, 13.6]"``: a mean and its interval (``{"mean", "lo", "hi"}``); the mean alone when the
    interval is undefined (one seed)."""
    m, lo, hi = stats["mean"], stats["lo"], stats["hi"]
    if math.isnan(lo):
        return f"{m:.{digits}f}"
    return f"{m:.{digits}f} [{lo:.{digits}f}, {hi:.{digits}f}]"


def _stats(values: Sequence[float]) -> dict[str, float]:
    m, lo, hi = mean_interval(values)
    return {"mean": m, "lo": lo, "hi": hi}


class SeedComparison:
    """Measures of two strategies over the same seeds: ``runs[strategy]`` is a list (one per seed, same order
    for both) of dicts holding the measures; ``measures`` maps a measure's key to its label. :attr:`stats` holds
    ``{key: {strategy: {mean, lo, hi}, "difference": {mean, lo, hi}}}``, the difference ``second - first``
    paired by seed."""

    def __init__(
        self, runs: Mapping[str, Sequence[Mapping[str, Any]]], measures: Mapping[str, str], order: Sequence[str]
    ) -> None:
        first, second = order
        if len(runs[first]) != len(runs[second]) or not runs[first]:
            raise ValueError("SeedComparison needs the same, non-zero number of seeds for both strategies")
        self.order = (first, second)
        self.measures = dict(measures)
        self.seeds = len(runs[first])
        self.stats: dict[str, dict[str, dict[str, float]]] = {}
        for key in measures:
            a = [float(r[key]) for r in runs[first]]
            b = [float(r[key]) for r in runs[second]]
            paired = [y - x for x, y in zip(a, b, strict=True)]
            self.stats[key] = {first: _stats(a), second: _stats(b), "difference": _stats(paired)}

    def favours(self, key: str, smaller: str) -> bool | None:
        """Whether the paired interval of ``key`` shows strategy ``smaller`` lower than the other one (True), the
        opposite (False), or includes zero (None)."""
        d = self.stats[key]["difference"]
        sign = 1.0 if smaller == self.order[0] else -1.0  # the difference is second - first
        lo, hi = sorted((sign * d["lo"], sign * d["hi"]))
        if math.isnan(lo):
            return None
        if lo > 0.0:
            return True
        return False if hi < 0.0 else None

    def table(self, title: str, digits: Mapping[str, int] | None = None) -> Table:
        """Rows: measures; columns: each strategy's mean [95 % interval] and the paired difference."""
        first, second = self.order
        places = dict(digits or {})
        rows = [
            [
                label,
                interval_text(self.stats[key][first], places.get(key, 1)),
                interval_text(self.stats[key][second], places.get(key, 1)),
                interval_text(self.stats[key]["difference"], places.get(key, 1)),
            ]
            for key, label in self.measures.items()
        ]
        return Table(title, ["measure", first, second, f"{second} - {first} (paired)"], rows)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready: the seeds, the order and the statistics."""
        return {"seeds": self.seeds, "order": list(self.order), "stats": self.stats}
