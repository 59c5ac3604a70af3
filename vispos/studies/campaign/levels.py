"""The two-level consistency statistics of a validation campaign (``docs/error-model.md``).

A campaign with K installations x M poses x N trials: every (installation, pose) is a *group* of N fixes that
share the installation's systematic error at that pose and differ by their per-frame errors. Three levels are
judged, each against the matching part of a covariance (``cov``, ``cov_frame``, ``cov_sys`` as the pipeline
reported them, or the model's prediction at the true pose, ``pred_frame`` + ``pred_sys``):

* **frame**: in each group, the deviations from the group's own mean against the mean ``C_frame`` of the group:
  :func:`uncertainty.consistency.deviation_nees`, band ``chi2(n (N - 1)) / (N - 1)``; the group is consistent,
  optimistic or conservative; ``consistent_fraction`` over the groups (and the pooled mean NEES over all of
  them, band ``chi2(n sum (N_g - 1)) / sum (N_g - 1)``).
* **systematic**: each group's mean error against ``C_sys + C_frame / N_g``; the mean NEES over the K M
  groups, with the band of independent groups (``chi2(n K M) / (K M)``) and the clustered band
  (:func:`uncertainty.consistency.cluster_band` over installations: the poses of one installation share its
  errors, so they are not independent), which is the one the verdict uses; a mean inside a band that
  reaches down to zero is "inconclusive", not consistent (the installations disagree too much for their
  mean to be tested).
* **total** (what a user sees from one fix): the first Gaussian trial of each group against its ``cov``; mean
  NEES with both bands, and the fraction of truths inside the 95 % position ellipse with its Clopper-Pearson
  interval (over K M fixes, taken as independent) and its clustered interval (the fraction +- the
  :func:`~uncertainty.consistency.cluster_band` half-width of the installations' fractions, never narrower
  than the independent one), which the verdict uses, as for the mean NEES: one installation's fixes share its
  errors and fall inside or outside together.

Outliers -- flagged wrong patterns or ids, heading flips, errors far outside their group's spread
(:func:`uncertainty.consistency.separate_outliers`) -- are counted apart: a covariance says nothing about them.
:func:`variance_factors` gives, for a one-level model (the paper's ``pred_cov``), how conservative or
optimistic it is at each level: the mean NEES / n with its interval.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray

from uncertainty.consistency import (
    binomial_interval,
    chi2_quantile_2dof,
    classify,
    cluster_band,
    deviation_nees,
    mean_nees_band,
    nees,
    separate_outliers,
)
from vispos.studies.campaign.record import TrialRecord

__all__ = ["CONSISTENCY_GOAL", "MIN_GROUP", "groups", "level_summary", "variance_factors"]

N_DIM = 3
MIN_GROUP = 5
"""Fewest Gaussian trials of a group for a frame-level verdict."""
CONSISTENCY_GOAL = 0.80
"""Frame level: consistent at >= 80 % of the groups."""
_F = NDArray[np.float64]

SOURCES = {"reported": ("cov", "cov_frame", "cov_sys"), "predicted": (None, "pred_frame", "pred_sys")}
"""Which record fields hold the total, frame and systematic covariances for each ``source``."""


def _mat(value: Any) -> _F:
    return np.full((N_DIM, N_DIM), np.nan) if value is None else np.asarray(value, dtype=float)


def _vec(value: Any) -> _F:
    return np.full(N_DIM, np.nan) if value is None else np.asarray(value, dtype=float)


def groups(records: Sequence[TrialRecord]) -> dict[tuple[int, int], list[int]]:
    """Record indices by (installation, pose), in trial order."""
    out: dict[tuple[int, int], list[int]] = {}
    for i, r in enumerate(records):
        out.setdefault((r.installation, r.pose), []).append(i)
    return {k: sorted(v, key=lambda i: records[i].trial) for k, v in sorted(out.items())}


def _covs(records: Sequence[TrialRecord], ix: Sequence[int], source: str) -> tuple[_F, _F, _F]:
    total_key, frame_key, sys_key = SOURCES[source]
    Cf = np.stack([_mat(getattr(records[i], frame_key)) for i in ix])
    Cs = np.stack([_mat(getattr(records[i], sys_key)) for i in ix])
    Ct = Cf + Cs if total_key is None else np.stack([_mat(getattr(records[i], total_key)) for i in ix])
    return Ct, Cf, Cs


def _gaussian(records: Sequence[TrialRecord], ix: Sequence[int], Ct: _F) -> tuple[list[int], dict[str, int]]:
    """The group's Gaussian part (positions into ``ix``) and its outliers by kind."""
    ok = [
        j
        for j, i in enumerate(ix)
        if records[i].detected
        and records[i].error is not None
        and np.all(np.isfinite(Ct[j]))
        and np.all(np.isfinite(_vec(records[i].error)))
    ]
    kinds = {"wrong_id": 0, "heading_flip": 0, "far": 0}
    if not ok:
        return [], kinds
    flags = np.array([[records[ix[j]].wrong_id, records[ix[j]].heading_flip] for j in ok], dtype=bool)
    e = np.stack([_vec(records[ix[j]].error) for j in ok])
    split = separate_outliers(e, Ct[ok], flags.any(axis=1))
    kinds["wrong_id"] = int(flags[:, 0].sum())
    kinds["heading_flip"] = int((flags[:, 1] & ~flags[:, 0]).sum())
    kinds["far"] = int(split.far.sum())
    return [ok[j] for j in np.flatnonzero(split.inlier)], kinds


def _band_verdict(mean: float, band: tuple[float, float] | None) -> str | None:
    return None if band is None else classify(mean, band)


def level_summary(records: Sequence[TrialRecord], source: str = "reported") -> dict[str, Any]:
    """The three levels (module docstring) of ``records`` against the covariances of ``source`` ("reported"
    or "predicted"): ``{"frame": ..., "systematic": ..., "total": ..., "outliers": ..., "groups": [...]}``."""
    if source not in SOURCES:
        raise ValueError(f"source must be one of {tuple(SOURCES)}, got {source!r}")
    rows: list[dict[str, Any]] = []
    sys_items: list[tuple[int, float]] = []
    tot_items: list[tuple[int, float]] = []
    tot_err, tot_cov, tot_clusters = [], [], []
    frame_sum, frame_dof = 0.0, 0
    outliers = {"wrong_id": 0, "heading_flip": 0, "far": 0}
    n_fixes = n_detected = 0
    for (k, p), ix in groups(records).items():
        Ct, Cf, Cs = _covs(records, ix, source)
        gauss, kinds = _gaussian(records, ix, Ct)
        for name, v in kinds.items():
            outliers[name] += v
        n_fixes += len(ix)
        n_detected += sum(records[i].detected for i in ix)
        row: dict[str, Any] = {
            "installation": k,
            "pose": p,
            "aid": records[ix[0]].aid,
            "n": len(ix),
            "n_gaussian": len(gauss),
            "outliers": int(sum(kinds.values())),
            "frame_nees": None,
            "frame_verdict": "insufficient",
            "systematic_nees": None,
            "total_nees": None,
            "mean_error": None,
        }
        if gauss:
            e = np.stack([_vec(records[ix[j]].error) for j in gauss])
            m = e.mean(axis=0)
            row["mean_error"] = m.tolist()
            if np.all(np.isfinite(Cs[gauss])):
                S = Cs[gauss].mean(axis=0) + Cf[gauss].mean(axis=0) / len(gauss)
                row["systematic_nees"] = float(m @ np.linalg.solve(S, m))
                sys_items.append((k, row["systematic_nees"]))
            if len(gauss) >= MIN_GROUP and np.all(np.isfinite(Cf[gauss])):
                fn = deviation_nees(e, Cf[gauss])
                row["frame_nees"] = fn
                row["frame_verdict"] = classify(fn, mean_nees_band(N_DIM, len(gauss) - 1))
                frame_sum += fn * (len(gauss) - 1)
                frame_dof += len(gauss) - 1
            j0 = gauss[0]
            tn = float(nees(e[:1], Ct[j0][None])[0])
            row["total_nees"] = tn
            tot_items.append((k, tn))
            tot_clusters.append(k)
            tot_err.append(e[0])
            tot_cov.append(Ct[j0])
        rows.append(row)
    verdicts = [r["frame_verdict"] for r in rows]
    judged = [v for v in verdicts if v != "insufficient"]
    counts = {v: verdicts.count(v) for v in ("consistent", "optimistic", "conservative", "insufficient")}
    frame = {
        "consistent_fraction": (counts["consistent"] / len(judged)) if judged else None,
        "counts": counts,
        "goal": CONSISTENCY_GOAL,
        "pooled_mean_nees": frame_sum / frame_dof if frame_dof else None,
        "pooled_band": list(mean_nees_band(N_DIM, frame_dof)) if frame_dof else None,
    }
    frame["met"] = frame["consistent_fraction"] is not None and frame["consistent_fraction"] >= CONSISTENCY_GOAL
    total = {**_mean_level(tot_items), **_inside(tot_err, tot_cov, tot_clusters)}
    return {
        "source": source,
        "frame": frame,
        "systematic": _mean_level(sys_items),
        "total": total,
        "fixes": n_fixes,
        "detected": n_detected,
        "outliers": outliers,
        "groups": rows,
    }


def _mean_level(items: Sequence[tuple[int, float]]) -> dict[str, Any]:
    """Mean NEES of (installation, NEES) items with the independent and the clustered bands."""
    if not items:
        return {"n": 0, "mean_nees": None, "band": None, "band_clustered": None, "verdict": None, "met": False}
    clusters = [k for k, _ in items]
    v = np.asarray([x for _, x in items], dtype=float)
    band = mean_nees_band(N_DIM, v.size)
    clustered = cluster_band(v, np.asarray(clusters), float(N_DIM))
    mean = float(v.mean())
    verdict = _band_verdict(mean, clustered if clustered is not None else band)
    if verdict == "consistent" and clustered is not None and clustered[0] <= 0.0:
        verdict = "inconclusive"  # the installations disagree too much for their mean to be tested
    return {
        "n": int(v.size),
        "mean_nees": mean,
        "band": list(band),
        # a mean NEES is not negative: the t interval's lower end is cut at 0 (the verdict above saw it uncut)
        "band_clustered": None if clustered is None else [max(0.0, clustered[0]), clustered[1]],
        "verdict": verdict,
        "met": verdict == "consistent",
        "installations": len(set(clusters)),
    }


def _inside(errors: Sequence[_F], covs: Sequence[_F], clusters: Sequence[int]) -> dict[str, Any]:
    """The fraction of single fixes whose truth is inside the 95 % position ellipse, with its Clopper-Pearson
    and clustered intervals (module docstring); met when the clustered one (else the Clopper-Pearson one, for
    fewer than two installations) contains 0.95."""
    if not errors:
        return {"inside95": None, "inside95_interval": None, "inside95_interval_clustered": None, "inside95_met": False}
    e = np.stack(errors)
    C = np.stack(covs)
    inside = nees(e[:, :2], C[:, :2, :2]) <= chi2_quantile_2dof(0.95)
    b = binomial_interval(int(np.count_nonzero(inside)), inside.size)  # Clopper-Pearson, as inside_fraction
    band = cluster_band(inside.astype(float), np.asarray(clusters), 0.95)
    # shared errors correlate an installation's fixes positively: never narrower than the independent interval
    half = None if band is None else band[1] - 0.95
    clustered = (
        None if half is None else [max(0.0, min(b.lo, b.fraction - half)), min(1.0, max(b.hi, b.fraction + half))]
    )
    lo, hi = (b.lo, b.hi) if clustered is None else clustered
    return {
        "inside95": b.fraction,
        "inside95_interval": [b.lo, b.hi],
        "inside95_interval_clustered": clustered,
        "inside95_met": bool(lo <= 0.95 <= hi),
    }


def variance_factors(records: Sequence[TrialRecord], key: str = "pred_cov") -> dict[str, Any]:
    """How conservative (< 1) or optimistic (> 1) a one-level covariance ``key`` is at each level: the variance
    factor ``mean NEES / n`` of the frame deviations, of the group means (against ``C / N`` as the model has no
    split: the factor says how far a per-trial covariance is from describing a fixed error) and of single
    fixes, each with its 95 % interval (frame: chi-square; the others: clustered by installation)."""
    frame_sum, frame_dof = 0.0, 0
    sys_v, tot_v, clusters = [], [], []
    for (k, _), ix in groups(records).items():
        C = np.stack([_mat(getattr(records[i], key)) for i in ix])
        gauss, _ = _gaussian(records, ix, C)
        if not gauss:
            continue
        e = np.stack([_vec(records[ix[j]].error) for j in gauss])
        Cg = C[gauss]
        if len(gauss) >= 2:
            frame_sum += deviation_nees(e, Cg) * (len(gauss) - 1)
            frame_dof += len(gauss) - 1
        m = e.mean(axis=0)
        sys_v.append(float(m @ np.linalg.solve(Cg.mean(axis=0) / len(gauss), m)))
        tot_v.append(float(nees(e[:1], Cg[:1])[0]))
        clusters.append(k)

    def factor(mean: float, band: tuple[float, float] | None) -> dict[str, Any]:
        f = mean / N_DIM
        if band is None:
            return {"factor": f, "interval": None}
        # mean NEES = f * n * (chi-square-like statistic / n): the interval of f from the band of a consistent one
        return {"factor": f, "interval": [mean / band[1], mean / band[0]] if band[0] > 0 else None}

    out: dict[str, Any] = {"key": key}
    if frame_dof:
        out["frame"] = factor(frame_sum / frame_dof, mean_nees_band(N_DIM, frame_dof))
    for name, v in (("systematic", sys_v), ("total", tot_v)):
        if v:
            arr = np.asarray(v)
            band = cluster_band(arr, np.asarray(clusters), float(N_DIM)) or mean_nees_band(N_DIM, arr.size)
            out[name] = factor(float(arr.mean()), band if band[0] > 0 else None)
    return out
