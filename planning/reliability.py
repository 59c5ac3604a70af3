"""Actions that can fail: the validated probability that one attempt of a positioning action gives a fix, and the
expected cost of an action that is tried until it does (docs/planning.md, "Actions that can fail").

An attempt fails when the pipeline finds no fix (an overhead camera that does not find the LED pattern, a landmark
not detected or without a pose) or when the overhead service does not answer (a perception agent that is busy or
unreachable). A failed attempt costs its time and leaves the covariance as it was: the robot stands still while
it tries. Tried again until it succeeds, an action whose attempt takes ``t`` and succeeds with probability ``p``
costs ``t / p`` on average (the number of attempts is geometric), and its fix is the one of a success. That is
the cost the planner minimises (:func:`expected_costs`); the executed robot does better than retrying blindly,
it plans again from where it stands after a failure (``vispos.studies.execute``).

:class:`SuccessRates` holds, per sensor, the detection counts of a validation campaign in bands of the quantity
the action tables report as ``detail`` (the angle off the camera's axis in degrees for overhead fixes, the
camera's distance to the landmark in metres for landmark fixes): ``p`` of a band is the posterior mean
``(detected + 1) / (trials + 2)`` (Laplace's rule: a band of 500 detections in 500 trials gives 0.998, not 1),
between bands the lower one's, beyond the tabulated range the nearest band's. The overhead service's answer
probability ``answer`` multiplies the overhead fixes' ``p``. Pure Python and NumPy.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ["SENSOR_QUANTITY", "SuccessRates", "expected_costs", "sequence_success"]

SENSOR_QUANTITY = {"overhead": "off_axis_deg", "landmark": "distance_m"}
"""The quantity each sensor's success is tabulated by: the action tables' ``detail`` of that sensor."""


def _checked_bands(sensor: str, table: Mapping[str, Any]) -> list[tuple[float, float, int, int]]:
    """The bands of a sensor's success table as ``(lo, hi, trials, detected)``; ValueError naming the key."""
    where = f"success.{sensor}"
    if table.get("by") != SENSOR_QUANTITY.get(sensor):
        raise ValueError(f"{where}.by: must be {SENSOR_QUANTITY.get(sensor)!r}, got {table.get('by')!r}")
    bands = table.get("bands")
    if not isinstance(bands, list) or not bands:
        raise ValueError(f"{where}.bands: must be a non-empty list")
    out: list[tuple[float, float, int, int]] = []
    for k, b in enumerate(bands):
        try:
            lo, hi = (float(v) for v in b["band"])
            n, d = int(b["trials"]), int(b["detected"])
        except (KeyError, TypeError, ValueError):
            raise ValueError(f"{where}.bands[{k}]: needs 'band' [lo, hi], 'trials' and 'detected'") from None
        if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi and 0 <= d <= n):
            raise ValueError(f"{where}.bands[{k}]: needs lo < hi and 0 <= detected <= trials")
        if out and lo < out[-1][1] - 1e-12:
            raise ValueError(f"{where}.bands[{k}]: bands must be sorted and not overlap")
        out.append((lo, hi, n, d))
    return out


@dataclass(frozen=True)
class SuccessRates:
    """Validated success of one attempt per sensor (module docstring): ``tables[sensor]`` is ``{"by": quantity,
    "bands": [{"band": [lo, hi], "trials": n, "detected": k}, ...]}``; ``answer`` the probability that the
    overhead service answers a request."""

    tables: Mapping[str, Mapping[str, Any]] = field(default_factory=dict)
    answer: float = 1.0
    _bands: Mapping[str, list[tuple[float, float, int, int]]] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "_bands", {sensor: _checked_bands(sensor, t) for sensor, t in self.tables.items()})
        if not (math.isfinite(self.answer) and 0.0 < self.answer <= 1.0):
            raise ValueError(f"the overhead service's answer probability must be in (0, 1], got {self.answer!r}")

    def with_answer(self, answer: float) -> SuccessRates:
        """The same tables with the overhead service answering with probability ``answer``."""
        return SuccessRates(self.tables, float(answer))

    def band_probabilities(self, sensor: str) -> list[dict[str, Any]]:
        """Each band of ``sensor`` with its ``p`` (the posterior mean), for reports."""
        return [
            {"band": [lo, hi], "trials": n, "detected": d, "p": (d + 1) / (n + 2)}
            for lo, hi, n, d in self._bands[sensor]
        ]

    def probability(self, sensor: str, detail: ArrayLike) -> NDArray[np.float64]:
        """``p`` of one attempt of a ``sensor`` fix at each ``detail`` value (the quantity of
        :data:`SENSOR_QUANTITY`); 1 for a sensor without a table (times ``answer`` for overhead fixes)."""
        x = np.asarray(detail, dtype=float)
        p = np.ones(x.shape)
        if sensor in self.tables:
            bands = self._bands[sensor]
            lows = np.array([lo for lo, _, _, _ in bands])
            rates = np.array([(d + 1) / (n + 2) for _, _, n, d in bands])
            k = np.clip(np.searchsorted(lows, x, side="right") - 1, 0, len(bands) - 1)  # the band x is in
            p = rates[k]
        return p * (self.answer if sensor == "overhead" else 1.0)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready (the ``success`` of a fix margins file, :class:`planning.risk.FixMargins`)."""
        return {str(k): dict(v) for k, v in self.tables.items()}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any] | None, answer: float = 1.0) -> SuccessRates:
        """Inverse of :meth:`to_dict` (None: no tables); ValueError naming the key."""
        if d is None:
            return cls({}, answer)
        if not isinstance(d, Mapping):
            raise ValueError("success: must map sensors to detection tables")
        unknown = sorted(set(d) - set(SENSOR_QUANTITY))
        if unknown:
            raise ValueError(f"success.{unknown[0]}: unknown sensor (known: {', '.join(SENSOR_QUANTITY)})")
        return cls({str(k): dict(v) for k, v in d.items()}, answer)


def expected_costs(attempt_s: ArrayLike, p: ArrayLike) -> NDArray[np.float64]:
    """The expected cost ``t / p`` of actions tried until they succeed (module docstring), of one attempt's
    time ``t`` and success probability ``p`` (arrays of one shape)."""
    p = np.asarray(p, dtype=float)
    if np.any(~(p > 0.0) | (p > 1.0)):
        raise ValueError("success probabilities must be in (0, 1]")
    return np.asarray(attempt_s, dtype=float) / p


def sequence_success(p: ArrayLike) -> float:
    """The probability that every action of a sequence succeeds at its first attempt: the product of their
    ``p`` (attempts fail independently)."""
    return float(np.prod(np.asarray(p, dtype=float)))
