"""One validation-campaign trial as a typed record (:class:`TrialRecord`): what the trial modules make, the
analysis reads, and ``trials.jsonl`` holds one line of (:meth:`TrialRecord.to_json`).

A record's floats are rounded to :data:`SIGNIFICANT_DIGITS` significant digits, so the same trial gives
byte-identical lines whichever executor or chunking ran it; nothing timed goes into a record. The JSON keys are the
stable schema of ``trials.jsonl`` (docs/consistency.md): ``installation``, ``pose``, ``trial``, ``seed``,
``sensor``, ``aid``, ``truth``, ``detected``, ``reason``, ``estimate``, ``error``, ``cov``, ``cov_frame``,
``cov_sys``, ``pred_frame``, ``pred_sys``, ``pred_cov``, ``features`` (``measured``, ``true``) and ``flags``
(``wrong_id``, ``heading_flip``).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from uncertainty.se2 import wrap_angle
from vision.jsonable import jsonable

__all__ = ["FLIP_RAD", "SIGNIFICANT_DIGITS", "TrialRecord", "from_json", "rounded"]

_F = NDArray[np.float64]
Point = tuple[float, float] | None

SIGNIFICANT_DIGITS = 12
FLIP_RAD = math.pi / 2.0
"""A heading error beyond this (90 deg) is a heading flip (the pattern's pi ambiguity resolved wrongly)."""
COVARIANCES = ("cov", "cov_frame", "cov_sys", "pred_frame", "pred_sys", "pred_cov")


def rounded(value: Any) -> Any:
    """``value`` made JSON-ready (:func:`vision.jsonable.jsonable`: NaN -> None) with floats rounded to
    :data:`SIGNIFICANT_DIGITS` significant digits."""
    value = jsonable(value)
    if isinstance(value, float):
        return float(f"{value:.{SIGNIFICANT_DIGITS}g}")
    if isinstance(value, list):
        return [rounded(v) for v in value]
    if isinstance(value, dict):
        return {k: rounded(v) for k, v in value.items()}
    return value


def _points(points: Sequence[Any] | None) -> tuple[Point, ...]:
    """(4, 2) pixel points -> (u, v) or None (non-finite or missing); four Nones for no points."""
    if points is None:
        return (None,) * 4
    out: list[Point] = []
    for pt in points:
        arr = None if pt is None else np.asarray(pt, dtype=float)
        out.append(None if arr is None or not np.all(np.isfinite(arr)) else (float(arr[0]), float(arr[1])))
    return tuple(out)


def _matrix(cov: Any) -> _F | None:
    """A finite 3 x 3 covariance, else None."""
    if cov is None:
        return None
    c = np.asarray(cov, dtype=float)
    return c if c.shape == (3, 3) and np.all(np.isfinite(c)) else None


def _vector(v: Any) -> _F | None:
    return None if v is None else np.asarray(v, dtype=float)


@dataclass(frozen=True, eq=False)
class TrialRecord:
    """One trial: where (``installation``, 0 for the nominal world; ``pose``, ``trial``; ``seed`` the generator's
    key), what (``sensor``, ``aid``: the camera or landmark id), the truth and the pipeline's answer (``detected``:
    an estimate exists; ``estimate``; ``error`` = estimate - truth with the heading wrapped to (-pi, pi];
    ``reason`` of a refusal), the covariances (``cov`` = ``cov_frame`` + ``cov_sys`` as the pipeline reported
    them; ``pred_frame`` / ``pred_sys`` the two-level model's prediction at the true pose; ``pred_cov`` the
    paper's one-level model there; each a finite 3 x 3 array or None), the feature points (``measured``, ``true``:
    LED centres or sheet corners, pixels, None where missing) and the flags (``wrong_id`` as the sensor module
    defines it; ``heading_flip``: |heading error| > 90 deg).

    Made by :meth:`of` in the trials, read back by :meth:`from_json`, which also takes the partial records of
    synthetic campaigns (a key that is absent reads as None, False or empty)."""

    installation: int
    pose: int
    trial: int
    aid: str | int
    detected: bool
    error: _F | None
    cov: _F | None = None
    cov_frame: _F | None = None
    cov_sys: _F | None = None
    pred_frame: _F | None = None
    pred_sys: _F | None = None
    pred_cov: _F | None = None
    truth: _F | None = None
    estimate: _F | None = None
    reason: str | None = None
    seed: tuple[int, ...] = ()
    sensor: str = ""
    measured: tuple[Point, ...] = ()
    true_points: tuple[Point, ...] = ()
    wrong_id: bool = False
    heading_flip: bool = False

    @classmethod
    def of(
        cls,
        *,
        installation: int | None,
        pose: int,
        trial: int,
        seed: int,
        sensor: str,
        aid: str | int,
        truth: ArrayLike,
        estimate: ArrayLike | None,
        reason: str | None,
        cov: Any,
        cov_frame: Any,
        cov_sys: Any,
        pred_frame: Any,
        pred_sys: Any,
        pred_cov: Any,
        measured: Sequence[Any] | None,
        true: Sequence[Any] | None,
        wrong_id: bool,
    ) -> TrialRecord:
        """The record of a trial as the trial modules see it (``installation`` None: the nominal world, 0)."""
        t = np.asarray(truth, dtype=float)
        error = None
        if estimate is not None:
            error = np.asarray(estimate, dtype=float) - t
            error[2] = wrap_angle(error[2])
        k = 0 if installation is None else int(installation)
        return cls(
            installation=k,
            pose=int(pose),
            trial=int(trial),
            aid=aid if isinstance(aid, str) else int(aid),
            detected=estimate is not None,
            error=error,
            cov=_matrix(cov),
            cov_frame=_matrix(cov_frame),
            cov_sys=_matrix(cov_sys),
            pred_frame=_matrix(pred_frame),
            pred_sys=_matrix(pred_sys),
            pred_cov=_matrix(pred_cov),
            truth=t,
            estimate=None if estimate is None else np.asarray(estimate, dtype=float),
            reason=reason,
            seed=(int(seed), k, int(pose), int(trial)),
            sensor=sensor,
            measured=_points(measured),
            true_points=_points(true),
            wrong_id=bool(wrong_id),
            heading_flip=bool(error is not None and abs(error[2]) > FLIP_RAD),
        )

    def to_json(self) -> dict[str, Any]:
        """The ``trials.jsonl`` record (module docstring), rounded."""

        def points(p: tuple[Point, ...]) -> list[list[float] | None]:
            return [None if q is None else list(q) for q in p]

        return rounded(
            {
                "installation": self.installation,
                "pose": self.pose,
                "trial": self.trial,
                "seed": list(self.seed),
                "sensor": self.sensor,
                "aid": self.aid,
                "truth": None if self.truth is None else self.truth.tolist(),
                "detected": self.detected,
                "reason": self.reason,
                "estimate": None if self.estimate is None else self.estimate.tolist(),
                "error": None if self.error is None else self.error.tolist(),
                **{k: (None if getattr(self, k) is None else getattr(self, k).tolist()) for k in COVARIANCES},
                "features": {"measured": points(self.measured), "true": points(self.true_points)},
                "flags": {"wrong_id": self.wrong_id, "heading_flip": self.heading_flip},
            }
        )

    @classmethod
    def from_json(cls, d: Mapping[str, Any]) -> TrialRecord:
        """A record from its JSON form (keys absent: None, False or empty)."""
        features = d.get("features") or {}
        flags = d.get("flags") or {}
        aid = d.get("aid", "")
        return cls(
            installation=int(d.get("installation", 0)),
            pose=int(d["pose"]),
            trial=int(d.get("trial", 0)),
            aid=aid if isinstance(aid, str) else int(aid),
            detected=bool(d.get("detected")),
            error=_vector(d.get("error")),
            **{k: _matrix(d.get(k)) for k in COVARIANCES},
            truth=_vector(d.get("truth")),
            estimate=_vector(d.get("estimate")),
            reason=d.get("reason"),
            seed=tuple(int(v) for v in d.get("seed") or ()),
            sensor=str(d.get("sensor", "")),
            measured=_points(features.get("measured")) if features.get("measured") is not None else (),
            true_points=_points(features.get("true")) if features.get("true") is not None else (),
            wrong_id=bool(flags.get("wrong_id")),
            heading_flip=bool(flags.get("heading_flip")),
        )


def from_json(rows: Iterable[Mapping[str, Any]]) -> list[TrialRecord]:
    """Typed records of JSON records (``trials.jsonl``'s lines as read, or a synthetic campaign's dicts)."""
    return [TrialRecord.from_json(r) for r in rows]
