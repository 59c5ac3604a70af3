"""Statistics of a validation campaign: per-pose consistency, the linearisation check and the primary fit
(docs/consistency.md).

Input: the campaign's trial records (read from ``trials.jsonl``, typed as
``vispos.studies.campaign.record.TrialRecord``) and its manifest (parameters and the nominal ``poses``).

:func:`summarise` -> ``summary.json``. Per pose, the *Gaussian part* is the detected trials with a valid
predicted covariance that are not outliers (``uncertainty.consistency.separate_outliers``: flagged wrong
pattern / landmark id and pi heading flips, then errors far outside the ensemble's own robust spread); on it:
the mean NEES against ``pred_cov`` (the model at the TRUE pose with the nominal primary uncertainty: what a
planner would use) with its chi-square 95 % band and the verdict (consistent / optimistic / conservative,
docs/consistency.md), the whole-matrix test, the fraction of truths inside the 95 % ellipse with its Clopper-Pearson
interval, the empirical / predicted ratios of the 95 % area and of sigma_theta, and, as a second figure, the
mean NEES against the covariance the pipeline reported (``cov``). The mean NEES splits exactly into a bias
part and a spread part, ``mean |z|^2 = |mean z|^2 + mean |z - mean z|^2`` (z the whitened errors): ``nees_bias``
is the first, ``nees_spread`` the second scaled by N / (N - 1), judged alone (``verdict_spread``, band of
chi2(3 (N - 1)) / (N - 1)). A bias that is the same for every trial of a pose -- e.g. the residual of the
camera calibration at that spot of the image -- is one draw per pose, not N independent ones: a model that is
right across poses still fails the per-pose band there, and ``verdict_spread`` shows whether the trial-to-trial
part is described. A pose needs at least
:data:`MIN_GAUSSIAN_TRIALS` Gaussian trials for a verdict ("insufficient" otherwise);
``consistent_fraction`` is the consistent share of the poses with a verdict. With ``primary`` (parameters of
``vispos.studies.campaign.primary``) the covariances are re-predicted at the true poses with those parameters.

:func:`linearisation_check`: per pose, the first-order covariance (the closed form) beside the unscented
transform of the same measurement chain and the Monte Carlo covariance of the trials' errors; a pose where
first order and UT differ by more than :data:`LINEARISATION_TOLERANCE` in area or sigma_theta is flagged
"linearisation breaks down".

:func:`fit_primary` -> ``primary_fit.json``: maximum-likelihood primary parameters (module docstring of
``vispos.studies.campaign.primary``), fitted on the even trial indices and judged on the odd ones.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy import optimize

from uncertainty.consistency import (
    area_ratio,
    classify,
    inside_fraction,
    mean_nees_band,
    nees,
    separate_outliers,
    sigma_theta_ratio,
    whiten,
    whole_matrix_test,
)
from uncertainty.ellipse import area95
from uncertainty.unscented import unscented_transform
from vision.jsonable import jsonable
from vispos.studies.campaign.primary import NOMINAL, LandmarkModel, SensorModel, sensor_model
from vispos.studies.campaign.record import TrialRecord

__all__ = [
    "CONSISTENCY_GOAL",
    "FIT_LADDERS",
    "LINEARISATION_TOLERANCE",
    "MIN_GAUSSIAN_TRIALS",
    "fit_primary",
    "linearisation_check",
    "pose_covariances",
    "summarise",
]

N_DIM = 3
MIN_GAUSSIAN_TRIALS = 5
LINEARISATION_TOLERANCE = 0.10
CONSISTENCY_GOAL = 0.80
"""Goal: consistent (mean NEES in band) at >= 80 % of poses after fitting (docs/consistency.md)."""
_CM2 = 1e4
_F = NDArray[np.float64]

FIT_LADDERS: dict[str, tuple[tuple[str, ...], ...]] = {
    "overhead": (
        ("fisheye_scale", "mount_scale"),
        ("fisheye_scale", "mount_scale", "radial_exponent"),
        ("fisheye_scale", "mount_scale", "radial_exponent", "floor_px"),
    ),
    "landmark": (
        ("sigma_px",),
        ("sigma_px", "y_factor"),
        ("sigma_px", "y_factor", "distance_exponent"),
        ("y_factor", *LandmarkModel.KNOT_PARAMS),
    ),
}
"""The primary models tried by :func:`fit_primary`, smallest first: the paper's parameters, then richer ones (for
the overhead LEDs a primary sigma growing off axis, then also an isotropic pixel floor; for the landmark its own
sigma for the edge half-lengths y1, y2, then also a power law of the distance, then a free profile over 1-5 m)."""
_LINEAR_PARAMS = {"distance_exponent": (-2.0, 8.0), "radial_exponent": (-2.0, 8.0)}
_LOG_BOUNDS = (math.log(1e-4), math.log(1e2))
_START = {"floor_px": 0.1}
_MAX_LOG_SE = 2.0


# ============================================================================================= records
def _matrix(value: Any) -> _F:
    return np.full((N_DIM, N_DIM), np.nan) if value is None else np.asarray(value, dtype=float)


def _vector(value: Any) -> _F:
    return np.full(N_DIM, np.nan) if value is None else np.asarray(value, dtype=float)


def _visible(records: Sequence[TrialRecord]) -> NDArray[np.bool_] | None:
    """(N, 4) LEDs seen (true feature present) of overhead records, all True for a record without features;
    None for no records."""
    rows = []
    for r in records:
        true = r.true_points
        rows.append([True] * 4 if not true or all(p is None for p in true) else [p is not None for p in true])
    return np.asarray(rows, dtype=bool) if rows else None


def _covariances(records: Sequence[TrialRecord], model: SensorModel | None, params: Mapping[str, float] | None) -> _F:
    """(N, 3, 3): the records' ``pred_cov`` when ``params`` is None, else re-predicted at their truths."""
    if params is None:
        return np.stack([_matrix(r.pred_cov) for r in records]) if records else np.zeros((0, 3, 3))
    if model is None:
        raise ValueError("re-predicting covariances needs the sensor model of the campaign")
    truths = np.stack([_vector(r.truth) for r in records])
    aids = [r.aid for r in records]
    visible = _visible(records) if model.sensor == "overhead" else None
    return model.predict(truths, aids, params, visible)


def _by_pose(records: Sequence[TrialRecord]) -> dict[int, NDArray[np.intp]]:
    out: dict[int, list[int]] = {}
    for i, r in enumerate(records):
        out.setdefault(r.pose, []).append(i)
    return {p: np.asarray(ix, dtype=np.intp) for p, ix in sorted(out.items())}


def _pose_meta(manifest: Mapping[str, Any]) -> dict[int, dict[str, Any]]:
    return {int(p["pose"]): dict(p) for p in manifest.get("poses", [])}


def _usable(records: Sequence[TrialRecord], covs: _F) -> NDArray[np.bool_]:
    """Detected trials with a finite error and a finite (valid) predicted covariance."""
    ok = np.zeros(len(records), dtype=bool)
    for i, r in enumerate(records):
        if r.detected and r.error is not None:
            ok[i] = bool(np.all(np.isfinite(r.error)) and np.all(np.isfinite(covs[i])))
    return ok


def _flags(r: TrialRecord) -> tuple[bool, bool]:
    return r.wrong_id, r.heading_flip


# ============================================================================================= per pose
def _gaussian_part(
    records: Sequence[TrialRecord], ix: NDArray[np.intp], covs: _F, usable: NDArray[np.bool_]
) -> tuple[NDArray[np.intp], dict[str, int]]:
    """Indices of the pose's Gaussian part and the outlier counts by kind (module docstring)."""
    used = ix[usable[ix]]
    kinds = {"wrong_id": 0, "heading_flip": 0, "far": 0}
    if used.size == 0:
        return used, kinds
    flags = np.array([_flags(records[i]) for i in used], dtype=bool).reshape(-1, 2)
    errors = np.stack([_vector(records[i].error) for i in used])
    split = separate_outliers(errors, covs[used], flags.any(axis=1))
    kinds["wrong_id"] = int(flags[:, 0].sum())
    kinds["heading_flip"] = int((flags[:, 1] & ~flags[:, 0]).sum())
    kinds["far"] = int(split.far.sum())
    return used[split.inlier], kinds


def _pose_summary(
    records: Sequence[TrialRecord],
    ix: NDArray[np.intp],
    covs: _F,
    usable: NDArray[np.bool_],
    meta: Mapping[str, Any],
) -> dict[str, Any]:
    detected = sum(records[i].detected for i in ix)
    gauss, kinds = _gaussian_part(records, ix, covs, usable)
    first = records[int(ix[0])]
    out: dict[str, Any] = {
        "pose": first.pose,
        "aid": meta.get("aid", first.aid),
        **{k: v for k, v in meta.items() if k not in ("pose", "aid")},
        "n_trials": len(ix),
        "n_detected": int(detected),
        "detection_rate": detected / len(ix),
        "n_no_prediction": int(detected - usable[ix].sum()),
        "outliers": int(sum(kinds.values())),
        "outlier_kinds": kinds,
        "n_gaussian": int(gauss.size),
        "mean_nees": None,
        "nees_band": None,
        "verdict": "insufficient",
        "consistent": False,
        "whole_matrix": None,
        "inside95_frac": None,
        "inside95_interval": None,
        "area_ratio": None,
        "sigma_theta_ratio": None,
        "mean_nees_reported": None,
        "mean_error": None,
        "nees_bias": None,
        "nees_spread": None,
        "verdict_spread": None,
        "predicted_area95_cm2": None,
        "empirical_area95_cm2": None,
    }
    if gauss.size < MIN_GAUSSIAN_TRIALS:
        return out
    e = np.stack([_vector(records[i].error) for i in gauss])
    C = covs[gauss]
    m = float(np.mean(nees(e, C)))
    band = mean_nees_band(N_DIM, gauss.size)
    verdict = classify(m, band)
    z = whiten(e, C)
    bias = z.mean(axis=0)
    spread = float(np.mean(np.sum((z - bias) ** 2, axis=1))) * gauss.size / (gauss.size - 1)
    wm = whole_matrix_test(e, C)
    inside = inside_fraction(e[:, :2], C)
    reported = [records[i].cov for i in gauss]
    mean_reported = None
    if all(c is not None for c in reported):
        R = np.stack([_matrix(c) for c in reported])
        try:
            mean_reported = float(np.mean(nees(e, R)))
        except (np.linalg.LinAlgError, ValueError):
            mean_reported = None
    out.update(
        {
            "mean_nees": m,
            "nees_band": list(band),
            "verdict": verdict,
            "consistent": verdict == "consistent",
            "whole_matrix": {"lambda": wm.lam, "dof": wm.dof, "p_value": wm.p_value},
            "inside95_frac": inside.fraction,
            "inside95_interval": [inside.lo, inside.hi],
            "area_ratio": area_ratio(e[:, :2], C),
            "sigma_theta_ratio": sigma_theta_ratio(e[:, 2], C[:, 2, 2]),
            "mean_nees_reported": mean_reported,
            "mean_error": e.mean(axis=0).tolist(),
            "nees_bias": float(bias @ bias),
            "nees_spread": spread,
            "verdict_spread": classify(spread, mean_nees_band(N_DIM, gauss.size - 1)),
            "predicted_area95_cm2": float(np.mean(area95(C))) * _CM2,
            "empirical_area95_cm2": float(area95(np.cov(e[:, :2], rowvar=False))) * _CM2,
        }
    )
    return out


def _counts(poses: Sequence[Mapping[str, Any]]) -> dict[str, int]:
    out = {"consistent": 0, "optimistic": 0, "conservative": 0, "insufficient": 0}
    for p in poses:
        out[p["verdict"]] += 1
    return out


def _fraction(counts: Mapping[str, int]) -> float | None:
    judged = counts["consistent"] + counts["optimistic"] + counts["conservative"]
    return counts["consistent"] / judged if judged else None


def _summary_from(
    records: Sequence[TrialRecord], manifest: Mapping[str, Any], executor: str, covs: _F
) -> dict[str, Any]:
    meta = _pose_meta(manifest)
    usable = _usable(records, covs)
    poses = [_pose_summary(records, ix, covs, usable, meta.get(p, {})) for p, ix in _by_pose(records).items()]
    counts = _counts(poses)
    by_aid: dict[str, list[dict[str, Any]]] = {}
    for p in poses:
        by_aid.setdefault(str(p["aid"]), []).append(p)
    per_aid = {
        aid: {**_counts(ps), "consistent_fraction": _fraction(_counts(ps)), "poses": len(ps)}
        for aid, ps in by_aid.items()
    }
    spread = _counts([{"verdict": p["verdict_spread"] or "insufficient"} for p in poses])
    return {
        "sensor": manifest.get("sensor", records[0].sensor if records else None),
        "executor": executor,
        "consistent_fraction": _fraction(counts),
        "counts": counts,
        "per_aid": per_aid,
        "consistent_fraction_spread": _fraction(spread),
        "counts_spread": spread,
        "n_poses": len(poses),
        "n_trials": len(records),
        "poses": poses,
    }


def summarise(
    records: list[dict],
    manifest: dict,
    executor: str,
    primary: dict | None = None,
    *,
    linearisation: bool | None = None,
) -> dict:
    """The content of ``summary.json`` (module docstring; stable keys ``sensor``, ``executor``,
    ``consistent_fraction``, ``poses`` with ``pose``, ``mean_nees``, ``nees_band``, ``consistent``,
    ``inside95_frac``, ``area_ratio``, ``detection_rate``, ``outliers``), JSON-ready.

    ``primary``: primary parameters to re-predict the covariances with (None: the records' ``pred_cov``).
    ``linearisation``: add :func:`linearisation_check` under ``"linearisation"`` (default: when the manifest
    names its scenario, i.e. has a ``scenario`` key, so that the sensor model can be built).
    """
    if linearisation is None:
        linearisation = "scenario" in manifest
    model = sensor_model(manifest) if (primary is not None or linearisation) else None
    covs = _covariances(records, model, primary)
    out = _summary_from(records, manifest, executor, covs)
    out["primary"] = dict(NOMINAL.get(out["sensor"], {})) if primary is None else dict(primary)
    if linearisation and model is not None:
        out["linearisation"] = linearisation_check(records, manifest, primary, model=model)
    return jsonable(out)


def pose_covariances(records: Sequence[TrialRecord]) -> dict[int, dict[str, Any]]:
    """Per pose: the mean predicted covariance (``pred_cov``) and the sample covariance of the errors of its
    Gaussian part (None below 3 trials), both (3, 3), with the nominal pose -- what the ellipse figures draw."""
    covs = _covariances(records, None, None)
    usable = _usable(records, covs)
    out = {}
    for p, ix in _by_pose(records).items():
        gauss, _ = _gaussian_part(records, ix, covs, usable)
        used = ix[usable[ix]]
        e = np.stack([_vector(records[i].error) for i in gauss]) if gauss.size else np.zeros((0, 3))
        out[p] = {
            "predicted": covs[used].mean(axis=0) if used.size else None,
            "empirical": np.cov(e, rowvar=False) if gauss.size >= 3 else None,
            "truth": np.mean([_vector(records[i].truth) for i in ix], axis=0),
        }
    return out


# ============================================================================================= linearisation
def _area_cm2(C: _F) -> float:
    return float(area95(C)) * _CM2


def linearisation_check(
    records: Sequence[TrialRecord],
    manifest: Mapping[str, Any],
    primary: Mapping[str, float] | None = None,
    *,
    model: SensorModel | None = None,
) -> dict[str, Any]:
    """First order vs unscented transform vs Monte Carlo at each pose's nominal true pose (module docstring).

    First order: ``model.predict`` (the closed form, eq. 18-23 / 24-29); UT: ``uncertainty.unscented`` of
    ``model.feature_chain`` (primary feature noise -> pose through the exact equations); Monte Carlo: the
    sample covariance of the pose's Gaussian-part errors (the real pipeline; needs >= 3 trials). Ratios of
    95 % areas and of sigma_theta; ``breaks_down`` when UT and first order differ by more than
    :data:`LINEARISATION_TOLERANCE` in either.
    """
    model = model or sensor_model(manifest)
    params = dict(primary) if primary is not None else dict(NOMINAL[model.sensor])
    meta = _pose_meta(manifest)
    covs = _covariances(records, None, None)
    usable = _usable(records, covs)
    rows = []
    for p, ix in _by_pose(records).items():
        first = records[int(ix[0])]
        aid = meta.get(p, {}).get("aid", first.aid)
        truth = np.asarray(meta.get(p, {}).get("nominal", first.truth), dtype=float)
        fo = model.predict(truth[None], [aid], params)[0]
        chain = model.feature_chain(truth, aid, params)
        row: dict[str, Any] = {"pose": p, "aid": aid, "valid": bool(np.all(np.isfinite(fo))) and chain is not None}
        if not row["valid"]:
            rows.append(row)
            continue
        ut = unscented_transform(chain.f, chain.mean, chain.cov).cov
        st_fo, st_ut = math.sqrt(fo[2, 2]), math.sqrt(ut[2, 2])
        row.update(
            {
                "area95_first_order_cm2": _area_cm2(fo),
                "area95_ut_cm2": _area_cm2(ut),
                "sigma_theta_first_order_rad": st_fo,
                "sigma_theta_ut_rad": st_ut,
                "ut_over_first_order_area": _area_cm2(ut) / _area_cm2(fo),
                "ut_over_first_order_sigma_theta": st_ut / st_fo,
            }
        )
        row["breaks_down"] = bool(
            abs(row["ut_over_first_order_area"] - 1) > LINEARISATION_TOLERANCE
            or abs(row["ut_over_first_order_sigma_theta"] - 1) > LINEARISATION_TOLERANCE
        )
        gauss, _ = _gaussian_part(records, ix, covs, usable)
        if gauss.size >= 3:
            e = np.stack([_vector(records[i].error) for i in gauss])
            mc = np.cov(e, rowvar=False)
            row.update(
                {
                    "area95_mc_cm2": _area_cm2(mc),
                    "sigma_theta_mc_rad": math.sqrt(mc[2, 2]),
                    "mc_over_first_order_area": _area_cm2(mc) / _area_cm2(fo),
                    "mc_over_ut_area": _area_cm2(mc) / _area_cm2(ut),
                    "mc_over_first_order_sigma_theta": math.sqrt(mc[2, 2]) / st_fo,
                }
            )
        rows.append(row)
    valid = [r for r in rows if r["valid"]]
    return {
        "tolerance": LINEARISATION_TOLERANCE,
        "primary": params,
        "n_poses": len(valid),
        "n_breaks_down": sum(r["breaks_down"] for r in valid),
        "poses": rows,
    }


# ============================================================================================= primary fit
def _to_params(u: _F, names: Sequence[str], base: Mapping[str, float]) -> dict[str, float]:
    out = dict(base)
    for name, v in zip(names, u, strict=True):
        out[name] = float(v) if name in _LINEAR_PARAMS else float(math.exp(v))
    return out


def _start(names: Sequence[str], base: Mapping[str, float]) -> _F:
    """Optimiser start: the base values (log for scale parameters; :data:`_START` for a base of 0)."""
    u = []
    for n in names:
        v = float(base[n])
        u.append(v if n in _LINEAR_PARAMS else math.log(v if v > 0 else _START[n]))
    return np.asarray(u)


def _neg_log_likelihood(
    model: SensorModel,
    truths: _F,
    aids: Sequence[Any],
    errors: _F,
    visible: NDArray[np.bool_] | None,
    params: Mapping[str, float],
) -> float:
    """``sum_i e_i^T C_i^-1 e_i + ln det C_i`` (twice the Gaussian negative log-likelihood, constants dropped)."""
    C = model.predict(truths, aids, params, visible)
    try:
        L = np.linalg.cholesky(C)
    except np.linalg.LinAlgError:
        return math.inf
    z = np.linalg.solve(L, errors[..., None])[..., 0]
    return float(np.sum(z * z) + 2.0 * np.sum(np.log(np.diagonal(L, axis1=-2, axis2=-1))))


def _hessian(fun: Any, u: _F, h: float = 1e-2) -> _F:
    """Central-difference Hessian of ``fun`` at ``u``."""
    k = u.size
    H = np.empty((k, k))
    E = np.eye(k) * h
    f0 = fun(u)
    for i in range(k):
        for j in range(i, k):
            if i == j:
                H[i, i] = (fun(u + E[i]) - 2 * f0 + fun(u - E[i])) / (h * h)
            else:
                H[i, j] = H[j, i] = (
                    fun(u + E[i] + E[j]) - fun(u + E[i] - E[j]) - fun(u - E[i] + E[j]) + fun(u - E[i] - E[j])
                ) / (4 * h * h)
    return H


def _warm_start(
    names: Sequence[str], base: Mapping[str, float], previous: Mapping[str, float] | None
) -> dict[str, float] | None:
    """Start values from the previous (smaller) model of the ladder: its parameters, and for the landmark's
    distance profile factors the sigma that model gives at each knot (the profile keeps sigma_px at base)."""
    if previous is None:
        return None
    warm = {**base, **{n: previous[n] for n in names if n in previous}}
    for n, knot in zip(LandmarkModel.KNOT_PARAMS, LandmarkModel.KNOTS_M, strict=True):
        if n in names and "sigma_px" not in names and "sigma_px" in previous:
            warm[n] = (
                previous["sigma_px"]
                / base["sigma_px"]
                * knot ** previous.get("distance_exponent", 0.0)
                * previous.get(n, 1.0)
            )
    return warm


def _fit(
    model: SensorModel,
    names: Sequence[str],
    data: tuple[Any, ...],
    base: Mapping[str, float],
    previous: Mapping[str, float] | None = None,
) -> dict[str, Any]:
    """Maximum likelihood of the parameters ``names`` (others at ``base``) with 95 % Wald intervals.

    L-BFGS-B from the nominal start and from the previous model's optimum (:func:`_warm_start`; the likelihood
    can be steep and badly scaled across parameters), the best of them polished by Nelder-Mead when L-BFGS-B
    did not report convergence."""
    truths, aids, errors, visible = data

    def fun(u: _F) -> float:
        return _neg_log_likelihood(model, truths, aids, errors, visible, _to_params(u, names, base))

    bounds = [_LINEAR_PARAMS.get(n, _LOG_BOUNDS) for n in names]
    starts = [_start(names, base)]
    warm = _warm_start(names, base, previous)
    if warm is not None:
        starts.append(np.clip(_start(names, warm), [b[0] for b in bounds], [b[1] for b in bounds]))
    runs = [
        optimize.minimize(
            fun, u0, method="L-BFGS-B", bounds=bounds, options={"ftol": 1e-13, "gtol": 1e-9, "maxiter": 300}
        )
        for u0 in starts
    ]
    res = min(runs, key=lambda r: r.fun)
    if not res.success:
        polish = optimize.minimize(
            fun,
            res.x,
            method="Nelder-Mead",
            bounds=bounds,
            options={"xatol": 1e-5, "fatol": 1e-8, "maxiter": 100 * len(names)},
        )
        res = polish if polish.fun < res.fun else res
    u = np.asarray(res.x, dtype=float)
    at_bound = [n for n, v, (lo, hi) in zip(names, u, bounds, strict=True) if min(v - lo, hi - v) < 1e-3]
    # Wald intervals from the observed information (half the Hessian of fun) over the parameters whose
    # likelihood is not flat (alone, a standard error below _MAX_LOG_SE: an interval narrower than a factor
    # e^+-4 for a scale; a term swamped by the others fails this) and not on a bound; the others are "not
    # identified": null interval.
    info = 0.5 * _hessian(fun, u)
    d = np.diag(info)
    ident = np.isfinite(d) & (d > 1.0 / _MAX_LOG_SE**2)
    ident &= np.array([n not in at_bound for n in names])
    se = np.full(u.size, np.nan)
    sub = info[np.ix_(ident, ident)]
    if sub.size and np.all(np.isfinite(sub)) and np.linalg.eigvalsh(sub).min() > 0:
        se[ident] = np.sqrt(np.diag(np.linalg.inv(sub)))
    intervals: dict[str, list[float] | None] = {}
    for n, v, s in zip(names, u, se, strict=True):
        if not np.isfinite(s) or s > _MAX_LOG_SE:
            intervals[n] = None
            continue
        lo, hi = v - 1.96 * s, v + 1.96 * s
        intervals[n] = [lo, hi] if n in _LINEAR_PARAMS else [math.exp(lo), math.exp(hi)]
    return {
        "parameters": _to_params(u, names, base),
        "interval95": intervals,
        "at_bound": at_bound,
        "not_identified": [n for n in names if intervals[n] is None],
        "converged": bool(res.success),
        "neg2_log_likelihood": float(res.fun),
        "n_trials": int(errors.shape[0]),
    }


def _fit_data(records: Sequence[TrialRecord], keep: NDArray[np.bool_], sensor: str) -> tuple[Any, ...]:
    chosen = [r for r, k in zip(records, keep, strict=True) if k]
    truths = np.stack([_vector(r.truth) for r in chosen])
    errors = np.stack([_vector(r.error) for r in chosen])
    visible = _visible(chosen) if sensor == "overhead" else None
    return truths, [r.aid for r in chosen], errors, visible


def _gaussian_mask(records: Sequence[TrialRecord], covs: _F) -> NDArray[np.bool_]:
    usable = _usable(records, covs)
    keep = np.zeros(len(records), dtype=bool)
    for ix in _by_pose(records).values():
        keep[_gaussian_part(records, ix, covs, usable)[0]] = True
    return keep


def fit_primary(records: Sequence[TrialRecord], manifest: dict) -> dict:
    """Fit the primary uncertainty by maximum likelihood and re-summarise (content of ``primary_fit.json``).

    Trials: detected, with a valid prediction, not outliers (split with the nominal covariance; the split is
    scale-invariant). The parameters of each model of :data:`FIT_LADDERS` (log-scale, L-BFGS-B; 95 % Wald
    intervals from the numerical Hessian) are fitted on the EVEN trial indices; the campaign is re-summarised
    on the ODD ones (held out) and, for reference, on the even ones (in sample) and on all. The chosen model
    is the first whose held-out consistent fraction reaches :data:`CONSISTENCY_GOAL`, else the one with the
    largest held-out consistent fraction (ties: the smaller model); each model starts also from the optimum of
    the one before it. ``nominal_variance_factor`` is the mean
    NEES / 3 of all Gaussian trials under the nominal model: below 1 the nominal covariances are too large
    (conservative) by that factor, above 1 too small (optimistic). ``linearisation_after`` repeats
    :func:`linearisation_check` with the fitted parameters (a smaller primary sigma stays linear farther).
    """
    model = sensor_model(manifest)
    sensor = model.sensor
    nominal = dict(NOMINAL[sensor])
    defaults = dict(model.defaults)
    executor = str(manifest.get("executor", "analysis"))
    covs0 = _covariances(records, model, nominal)
    keep = _gaussian_mask(records, covs0)
    even = np.array([r.trial % 2 == 0 for r in records], dtype=bool)
    if np.count_nonzero(keep & even) < MIN_GAUSSIAN_TRIALS:
        raise ValueError(
            f"fit_primary: only {int(np.count_nonzero(keep & even))} usable even trials; "
            f"need at least {MIN_GAUSSIAN_TRIALS}"
        )
    odd_records = [r for r, e in zip(records, even, strict=True) if not e]
    even_records = [r for r, e in zip(records, even, strict=True) if e]

    def fraction(recs: Sequence[TrialRecord], params: Mapping[str, float]) -> float | None:
        return _summary_from(recs, manifest, executor, _covariances(recs, model, params))["consistent_fraction"]

    e0 = np.stack([_vector(r.error) for r, k in zip(records, keep, strict=True) if k])
    factor = float(np.mean(nees(e0, covs0[keep]))) / N_DIM
    data = _fit_data(records, keep & even, sensor)
    candidates: list[dict[str, Any]] = []
    for names in FIT_LADDERS[sensor]:
        fit = _fit(model, names, data, {**defaults, **nominal}, candidates[-1]["parameters"] if candidates else None)
        fit["names"] = list(names)
        fit["consistent_fraction_held_out"] = fraction(odd_records, fit["parameters"])
        fit["consistent_fraction_in_sample"] = fraction(even_records, fit["parameters"])
        candidates.append(fit)
        if (fit["consistent_fraction_held_out"] or 0.0) >= CONSISTENCY_GOAL:
            break
    chosen = max(
        range(len(candidates)),
        key=lambda k: (
            (candidates[k]["consistent_fraction_held_out"] or 0.0) >= CONSISTENCY_GOAL,
            candidates[k]["consistent_fraction_held_out"] or 0.0,
            -k,
        ),
    )
    fitted = candidates[chosen]["parameters"]
    before = _summary_from(records, manifest, executor, covs0)
    after = _summary_from(records, manifest, executor, _covariances(records, model, fitted))
    ratio = {k: fitted[k] / v for k, v in nominal.items() if v}
    return jsonable(
        {
            "sensor": sensor,
            "nominal": nominal,
            "parameter_defaults": {**defaults, **nominal},
            "fitted": fitted,
            "model": candidates[chosen]["names"],
            "richer_model_needed": chosen > 0,
            "fitted_over_nominal": ratio,
            "interval95": candidates[chosen]["interval95"],
            "nominal_variance_factor": factor,
            "nominal_verdict": "conservative" if factor < 1 else "optimistic",
            "n_fit_trials": candidates[chosen]["n_trials"],
            "fit_on": "even trial indices",
            "held_out": "odd",
            "consistent_fraction_before": before["consistent_fraction"],
            "consistent_fraction_after": after["consistent_fraction"],
            "consistent_fraction_before_held_out": fraction(odd_records, nominal),
            "consistent_fraction_after_held_out": candidates[chosen]["consistent_fraction_held_out"],
            "consistent_fraction_after_in_sample": candidates[chosen]["consistent_fraction_in_sample"],
            "goal": CONSISTENCY_GOAL,
            "candidates": candidates,
            "linearisation_after": linearisation_check(records, manifest, fitted, model=model),
            "consistent_fraction_spread_before": before["consistent_fraction_spread"],
            "consistent_fraction_spread_after": after["consistent_fraction_spread"],
            "after": {
                "counts": after["counts"],
                "per_aid": after["per_aid"],
                "counts_spread": after["counts_spread"],
                "poses": [
                    {
                        k: p[k]
                        for k in (
                            "pose",
                            "aid",
                            "mean_nees",
                            "nees_band",
                            "verdict",
                            "consistent",
                            "nees_bias",
                            "nees_spread",
                            "verdict_spread",
                        )
                    }
                    for p in after["poses"]
                ],
            },
        }
    )
