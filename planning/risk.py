"""Chance-constrained plans: the predicted fixes inflated by margins that validation measured (docs/planning.md).

A plan is searched on the fix models' PREDICTED covariances. Executed, each fix is merged with the covariance its
pipeline REPORTS on the frame it took, and that scatters about the prediction (a landmark view's per-frame noise,
re-sensed on the image, is 0.7-1.4 times the calibrated model's; ``docs/error-model.md``), so a plan that is tight
on the model passes C_max when a fix comes out larger than predicted.

The margin of a fix is the ratio ``m`` of its reported 95 % position-ellipse area to the predicted one
(:func:`area_ratio`); a validation campaign measures its distribution per sensor (``vispos.studies.campaign.
margins``: the covariance reported at the estimate against the model's at the true pose) and
:class:`FixMargins` holds its quantiles. The planner multiplies each sensor's predicted fix covariances by the
quantile at ``1 - risk / k``, ``k`` the plan's number of fixes (an overhead + landmark action counts two), so
that by the union bound the probability that some fix of the plan reports a larger area than its inflated
prediction is at most ``risk``; ``k`` is not known before the plan, so :func:`per_fix_level` is iterated by the
caller until the plan has no more fixes than assumed. Every step of the propagation rule (``planning.graph``) is
monotone in the Loewner order, the merge ``(C^-1 + C_S^-1)^-1`` included, so a reported fix below its inflated
prediction (``C_rep <= m C_pred``) keeps the path under C_max. The area ratio is not that order -- a fix of the
same area can have another shape -- and the Loewner ratio ``lambda_max(C_pred^-1 C_rep)`` would be: but it is
ruled by the thinnest direction of the 3-D ellipsoid, where a pose estimate a few centimetres off moves the
systematic part most (measured on the landmark campaign: area ratio 1.09 at the 99.5 % quantile, Loewner ratio
8.7), and a margin of 8.7 makes no plan feasible. So the bound is on the areas the fixes report, and what
execution makes of it is measured (docs/planning.md). A factor below 1 (a model that is conservative for that
sensor) is not used: a plan never promises less than the model's own prediction.

The propagation along the path is the planner's motion; the closed loop drives from its estimate, which each fix
moves, so the odometry's growth is taken along slightly other directions and the executed area at a sample is
the planned one times a ratio that scatters about 1 even when every fix reports exactly its prediction. Its
validated distribution (per run the largest ratio where the plan comes near C_max; ``vispos.studies.
motion_margin``) is the optional :attr:`FixMargins.motion` table; with it the closed loop's motion is one more
event of the union bound (``k + 1`` events) and the plan holds ``C_max`` divided by its quantile at that level.
Pure Python and NumPy.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from planning.graph import area95_cm2
from planning.reliability import SuccessRates

__all__ = ["FORMAT", "MIN_TAIL", "READS", "VERSION", "FixMargins", "area_ratio", "per_fix_level", "quantile_table"]

FORMAT = "vispos-fix-margins"
VERSION = 2
READS = (1, 2)
"""Versions :meth:`FixMargins.from_dict` reads: 1 has no ``motion`` table."""
MIN_TAIL = 5
"""A quantile level is tabulated only where at least this many validated fixes lie above it."""
_TAIL_GRID = np.logspace(-5.0, math.log10(0.5), 60)
"""Tail probabilities ``1 - level`` at which :func:`quantile_table` tabulates, where the fixes allow."""


def area_ratio(predicted: ArrayLike, reported: ArrayLike) -> NDArray[np.float64]:
    """How many times the reported fix's 95 % position ellipse is the predicted one's, of (..., 3, 3) pairs:
    ``sqrt(det C_rep,xy / det C_pred,xy)`` (the area is proportional to the square root of the position block's
    determinant); the factor ``m`` that scales the predicted covariance to the reported area."""
    return area95_cm2(reported) / area95_cm2(predicted)


def quantile_table(ratios: ArrayLike, what: str = "fixes") -> dict[str, Any]:
    """The quantiles of validated ``ratios`` (:func:`area_ratio`, or the motion's) at the levels their number
    allows, up to the one with :data:`MIN_TAIL` of ``what`` above it: ``{"n", "levels", "quantiles", "median",
    "max"}``."""
    r = np.sort(np.asarray(ratios, dtype=float).ravel())
    r = r[np.isfinite(r)]
    if r.size < 2 * MIN_TAIL:
        raise ValueError(f"too few validated {what} for margins ({r.size}; at least {2 * MIN_TAIL})")
    last = MIN_TAIL / r.size  # the farthest tail the fixes reach, then the grid's coarser ones
    grid = _TAIL_GRID
    levels = 1.0 - np.concatenate([grid[grid > last * (1.0 + 1e-9)][::-1], [last]])
    return {
        "n": int(r.size),
        "levels": levels.tolist(),
        "quantiles": np.quantile(r, levels).tolist(),
        "median": float(np.median(r)),
        "max": float(r[-1]),
    }


def per_fix_level(risk: float, fixes: int) -> float:
    """The quantile level each of ``fixes`` fixes (the union bound's events: the motion counts one where it has a
    margin) is inflated to so that, by the union bound, the probability that any exceeds its inflated
    prediction is at most ``risk`` (module docstring)."""
    if not (math.isfinite(risk) and 0.0 < risk < 0.5):
        raise ValueError(f"risk must be in (0, 0.5), got {risk!r}")
    return 1.0 - risk / max(int(fixes), 1)


@dataclass(frozen=True)
class FixMargins:
    """Validated quantiles of the fixes' area ratio (:func:`area_ratio`) per sensor (``"overhead"``,
    ``"landmark"``): ``tables[sensor]`` as :func:`quantile_table` gives them; ``source`` what they were
    measured on (e.g. the campaigns' commands); ``success`` the same campaigns' detection rates by band
    (:class:`planning.reliability.SuccessRates`; none in a file made before them)."""

    tables: Mapping[str, Mapping[str, Any]]
    source: Mapping[str, Any] = field(default_factory=dict)
    success: SuccessRates = field(default_factory=SuccessRates)
    motion: Mapping[str, Any] | None = None
    """The closed loop's motion margin (module docstring): a :func:`quantile_table` of the per-run ratio, with
    ``source`` (how it was measured); None: not measured (a version 1 file)."""

    def __post_init__(self) -> None:
        for sensor, t in self.tables.items():
            _check_table(t, f"fix margins of {sensor!r}")
        if self.motion is not None:
            _check_table(self.motion, "the motion margin")

    def factor(self, sensor: str, level: float) -> float:
        """The inflation of ``sensor``'s fixes at quantile ``level``: the tabulated quantile, interpolated
        linearly in ``log(1 - level)``, and at least 1 (module docstring). ValueError beyond the highest
        tabulated level (the validation has too few fixes to say) or for a sensor without a table."""
        if sensor not in self.tables:
            raise ValueError(f"no validated fix margins for {sensor!r} fixes (have: {', '.join(self.tables)})")
        return _quantile_at(self.tables[sensor], level, f"the {sensor} margin", "fixes")

    def motion_factor(self, level: float) -> float:
        """The motion margin at quantile ``level``, as :meth:`factor` takes it; ValueError without one."""
        if self.motion is None:
            raise ValueError("these fix margins have no motion margin (`vispos validate motion` measures it)")
        return _quantile_at(self.motion, level, "the motion margin", "runs")

    def factors(self, level: float, sensors: Sequence[str] = ("overhead", "landmark")) -> dict[str, float]:
        """:meth:`factor` of each of ``sensors`` at ``level``."""
        return {s: self.factor(s, level) for s in sensors}

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready: the file format (``vispos.studies.planning_problem.load_margins`` reads it)."""
        out = {"format": FORMAT, "version": VERSION, "tables": dict(self.tables), "source": dict(self.source)}
        if self.success.tables:
            out["success"] = self.success.to_dict()
        if self.motion is not None:
            out["motion"] = dict(self.motion)
        return out

    @classmethod
    def from_dict(cls, d: Mapping[str, Any], where: str = "fix margins") -> FixMargins:
        """Inverse of :meth:`to_dict`; ValueError naming ``where`` and the key for anything else."""
        if not isinstance(d, Mapping) or d.get("format") != FORMAT:
            raise ValueError(f"{where}: not a {FORMAT} file (key 'format')")
        if d.get("version") not in READS:
            raise ValueError(
                f"{where}: unsupported version {d.get('version')!r} (key 'version'; this reads "
                f"{', '.join(map(str, READS))})"
            )
        tables = d.get("tables")
        if not isinstance(tables, Mapping) or not tables:
            raise ValueError(f"{where}: key 'tables' must map sensors to quantile tables")
        for sensor, t in tables.items():
            if not isinstance(t, Mapping) or not {"levels", "quantiles"} <= set(t):
                raise ValueError(f"{where}: tables.{sensor} needs 'levels' and 'quantiles'")
        motion = d.get("motion")
        if motion is not None and (not isinstance(motion, Mapping) or not {"levels", "quantiles"} <= set(motion)):
            raise ValueError(f"{where}: motion needs 'levels' and 'quantiles'")
        try:
            success = SuccessRates.from_dict(d.get("success"))
            return cls(
                {str(k): dict(v) for k, v in tables.items()},
                dict(d.get("source") or {}),
                success,
                None if motion is None else dict(motion),
            )
        except (TypeError, ValueError) as exc:
            raise ValueError(f"{where}: {exc}") from None


def _check_table(t: Mapping[str, Any], what: str) -> None:
    """ValueError naming ``what`` unless ``t`` is a :func:`quantile_table`'s levels and quantiles."""
    lv, q = np.asarray(t["levels"], dtype=float), np.asarray(t["quantiles"], dtype=float)
    if lv.ndim != 1 or lv.shape != q.shape or lv.size == 0:
        raise ValueError(f"{what}: levels and quantiles must be equal-length lists")
    if not (np.all((lv > 0.0) & (lv < 1.0)) and np.all(np.diff(lv) > 0.0)):
        raise ValueError(f"{what}: levels must increase inside (0, 1)")
    if not (np.all(np.isfinite(q)) and np.all(q > 0.0) and np.all(np.diff(q) >= 0.0)):
        raise ValueError(f"{what}: quantiles must be positive and non-decreasing")


def _quantile_at(t: Mapping[str, Any], level: float, what: str, unit: str) -> float:
    """The table's quantile at ``level``, interpolated linearly in ``log(1 - level)``, at least 1 (module
    docstring); ValueError beyond its highest level."""
    lv, q = np.asarray(t["levels"], dtype=float), np.asarray(t["quantiles"], dtype=float)
    if level > lv[-1] + 1e-12:
        raise ValueError(
            f"{what} at the {100 * level:.3f} % quantile is beyond what its validation tabulates "
            f"({100 * lv[-1]:.3f} % of {t.get('n', '?')} {unit}): validate on more {unit} or accept a larger risk"
        )
    x = np.log(1.0 - np.clip(level, lv[0], lv[-1]))
    return max(1.0, float(np.interp(-x, -np.log(1.0 - lv), q)))
