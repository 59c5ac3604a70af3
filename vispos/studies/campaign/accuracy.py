"""Accuracy of a campaign's fixes by band: how large the errors are, how much of them is a bias fixed at a pose,
and how they compare with the Cramer-Rao bound (``docs/error-model.md``).

Bands: the camera distance to the landmark (1-2, 2-3, 3-4, 4-5 m, and the goal band 1.2-3 m) for landmark
campaigns, the angle off the optical axis (0-30, 30-50, 50-60, 60-75 deg) for overhead ones; each pose entry of
the manifest says where it is. Per band, over the detected fixes that are not flagged outliers: the position and
heading RMS, the median position error, the RMS of the (installation, pose) groups' mean errors (the bias: what
averaging frames cannot remove) and of the deviations from them (the spread); and the ratio of the RMS to two
bounds at the true pose:

* ``crb``: the per-frame prediction ``pred_frame`` -- for the sheet estimator the inverse Fisher information of
  the edge points, the Cramer-Rao bound of one frame with the installation known exactly;
* ``bound``: ``pred_frame + pred_sys``, the bound for a user who does not know the installation (its errors
  drawn from the tolerances, a Gaussian prior). For features ``z = H x + G s + v`` (pose x, systematic
  parameters s with prior covariance P, frame noise v with covariance R) the hybrid Cramer-Rao bound of x is
  ``(H^T (R + G P G^T)^-1 H)^-1``; where the systematic parameters move the features as a pose change would
  (``G = H A``: a landmark placed off its nominal spot, the camera's mount angles) the Woodbury identity turns it
  into ``(H^T R^-1 H)^-1 + A P A^T`` = CRB + ``C_sys``, which is what the model predicts.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from vispos.studies.campaign.levels import groups
from vispos.studies.campaign.record import TrialRecord

__all__ = ["BANDS", "accuracy", "detection_by_band"]

BANDS: dict[str, tuple[str, tuple[tuple[float, float], ...]]] = {
    "landmark": ("distance_m", ((1.0, 2.0), (2.0, 3.0), (3.0, 4.0), (4.0, 5.0), (1.2, 3.0))),
    "overhead": ("off_axis_deg", ((0.0, 30.0), (30.0, 50.0), (50.0, 60.0), (60.0, 75.0))),
}
"""Per sensor: the pose entry's key and the bands (the last landmark band is the accuracy goal's)."""


def _band(rows: Sequence[Sequence[TrialRecord]], recs: Sequence[TrialRecord]) -> dict[str, Any]:
    errs, crb, sys_, means, devs = [], [], [], [], []
    for ix in rows:
        e = np.array([r.error for r in ix], dtype=float)
        if e.size == 0:
            continue
        errs.append(e)
        m = e.mean(axis=0)
        means.append(m)
        devs.append(e - m)
        both = [(r.pred_frame, r.pred_sys) for r in ix if r.pred_frame is not None and r.pred_sys is not None]
        crb.extend(np.asarray([f for f, _ in both], dtype=float))
        sys_.extend(np.asarray([s for _, s in both], dtype=float))
    if not errs:
        return {"fixes": 0}
    e = np.concatenate(errs)
    d = np.concatenate(devs)
    m = np.asarray(means)
    pos = np.hypot(e[:, 0], e[:, 1])
    out = {
        "fixes": len(e),
        "groups": len(errs),
        "position_rms_cm": 100.0 * float(np.sqrt(np.mean(pos**2))),
        "position_median_cm": 100.0 * float(np.median(pos)),
        "heading_rms_deg": math.degrees(float(np.sqrt(np.mean(e[:, 2] ** 2)))),
        "bias_position_rms_cm": 100.0 * float(np.sqrt(np.mean(m[:, 0] ** 2 + m[:, 1] ** 2))),
        "spread_position_rms_cm": 100.0 * float(np.sqrt(np.mean(d[:, 0] ** 2 + d[:, 1] ** 2))),
        "bias_heading_rms_deg": math.degrees(float(np.sqrt(np.mean(m[:, 2] ** 2)))),
        **{f"{k}_{q}": None for k in ("crb", "bound") for q in ("position_cm", "heading_deg")},
        **{f"rms_over_{k}_{q}": None for k in ("crb", "bound") for q in ("position", "heading")},
    }
    if crb:
        for name, C in (("crb", np.asarray(crb)), ("bound", np.asarray(crb) + np.asarray(sys_))):
            cp = float(np.sqrt(np.mean(C[:, 0, 0] + C[:, 1, 1])))
            ct = float(np.sqrt(np.mean(C[:, 2, 2])))
            out.update(
                {
                    f"{name}_position_cm": 100.0 * cp,
                    f"{name}_heading_deg": math.degrees(ct),
                    f"rms_over_{name}_position": float(np.sqrt(np.mean(pos**2))) / cp,
                    f"rms_over_{name}_heading": float(np.sqrt(np.mean(e[:, 2] ** 2))) / ct,
                }
            )
    return out


def _bands_of(
    records: Sequence[TrialRecord], manifest: Mapping[str, Any]
) -> tuple[str, tuple[tuple[float, float], ...], dict[int, float]]:
    """The campaign's sensor's band quantity, its bands (:data:`BANDS`) and each pose's value of the quantity."""
    sensor = str(manifest.get("sensor") or (records[0].sensor if records else ""))
    key, bands = BANDS.get(sensor, ("", ()))
    return key, bands, {int(p["pose"]): float(p.get(key, math.nan)) for p in manifest.get("poses", [])}


def accuracy(records: Sequence[TrialRecord], manifest: Mapping[str, Any]) -> dict[str, Any]:
    """Per band of the sensor (:data:`BANDS`): the statistics of the module docstring."""
    key, bands, where = _bands_of(records, manifest)
    good = [
        [
            records[i]
            for i in ix
            if records[i].detected
            and records[i].error is not None
            and not (records[i].wrong_id or records[i].heading_flip)
        ]
        for ix in groups(records).values()
    ]
    out: dict[str, Any] = {"by": key, "bands": []}
    for lo, hi in bands:
        rows = [g for g in good if g and lo <= where.get(g[0].pose, math.nan) < hi]
        out["bands"].append({"band": [lo, hi], **_band(rows, records)})
    out["all"] = _band([g for g in good if g], records)
    return out


def detection_by_band(records: Sequence[TrialRecord], manifest: Mapping[str, Any]) -> dict[str, Any]:
    """How often one attempt gave a fix, per band of the sensor's quantity (:data:`BANDS` without the bands that
    overlap an earlier one, so they partition the range): ``{"by", "bands": [{"band", "trials", "detected"}]}``,
    the ``success`` table of the fix margins file (``planning.reliability.SuccessRates``)."""
    key, bands, where = _bands_of(records, manifest)
    disjoint: list[tuple[float, float]] = []
    for lo, hi in bands:
        if not disjoint or lo >= disjoint[-1][1]:
            disjoint.append((lo, hi))
    out = []
    for lo, hi in disjoint:
        rows = [r for r in records if lo <= where.get(r.pose, math.nan) < hi]
        out.append({"band": [lo, hi], "trials": len(rows), "detected": sum(r.detected for r in rows)})
    return {"by": key, "bands": out}
