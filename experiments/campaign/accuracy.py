"""Accuracy of a campaign's fixes by band: how large the errors are, how much of them is a bias fixed at a pose,
and how they compare with the Cramer-Rao bound (``docs/error-model.md``).

Bands: the camera distance to the landmark (1-2, 2-3, 3-4, 4-5 m, and the goal band 1.2-3 m) for landmark
campaigns, the angle off the optical axis (0-30, 30-50, 50-60, 60-75 deg) for overhead ones; each pose entry of
the manifest says where it is. Per band, over the detected fixes that are not flagged outliers: the position and
heading RMS, the median position error, the RMS of the (installation, pose) groups' mean errors (the bias: what
averaging frames cannot remove) and of the deviations from them (the spread); and the ratio of the RMS to the
per-frame prediction ``pred_frame`` at the true pose -- for the sheet estimator that prediction is the inverse
Fisher information of the edge points, the Cramer-Rao bound.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from experiments.campaign.levels import groups

__all__ = ["BANDS", "accuracy"]

BANDS: dict[str, tuple[str, tuple[tuple[float, float], ...]]] = {
    "landmark": ("distance_m", ((1.0, 2.0), (2.0, 3.0), (3.0, 4.0), (4.0, 5.0), (1.2, 3.0))),
    "overhead": ("off_axis_deg", ((0.0, 30.0), (30.0, 50.0), (50.0, 60.0), (60.0, 75.0))),
}
"""Per sensor: the pose entry's key and the bands (the last landmark band is the accuracy goal's)."""


def _band(rows: Sequence[Mapping[str, Any]], recs: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
    errs, crb, means, devs = [], [], [], []
    for ix in rows:
        e = np.array([r["error"] for r in ix], dtype=float)
        if e.size == 0:
            continue
        errs.append(e)
        m = e.mean(axis=0)
        means.append(m)
        devs.append(e - m)
        pf = [r.get("pred_frame") for r in ix if r.get("pred_frame") is not None]
        crb.extend(np.asarray(pf, dtype=float))
    if not errs:
        return {"fixes": 0}
    e = np.concatenate(errs)
    d = np.concatenate(devs)
    m = np.asarray(means)
    pos = np.hypot(e[:, 0], e[:, 1])
    out = {"fixes": len(e), "groups": len(errs),
           "position_rms_cm": 100.0 * float(np.sqrt(np.mean(pos ** 2))),
           "position_median_cm": 100.0 * float(np.median(pos)),
           "heading_rms_deg": math.degrees(float(np.sqrt(np.mean(e[:, 2] ** 2)))),
           "bias_position_rms_cm": 100.0 * float(np.sqrt(np.mean(m[:, 0] ** 2 + m[:, 1] ** 2))),
           "spread_position_rms_cm": 100.0 * float(np.sqrt(np.mean(d[:, 0] ** 2 + d[:, 1] ** 2))),
           "bias_heading_rms_deg": math.degrees(float(np.sqrt(np.mean(m[:, 2] ** 2)))),
           "crb_position_cm": None, "crb_heading_deg": None, "rms_over_crb_position": None,
           "rms_over_crb_heading": None}
    if crb:
        C = np.asarray(crb)
        cp = float(np.sqrt(np.mean(C[:, 0, 0] + C[:, 1, 1])))
        ct = float(np.sqrt(np.mean(C[:, 2, 2])))
        out.update({"crb_position_cm": 100.0 * cp, "crb_heading_deg": math.degrees(ct),
                    "rms_over_crb_position": float(np.sqrt(np.mean(pos ** 2))) / cp,
                    "rms_over_crb_heading": float(np.sqrt(np.mean(e[:, 2] ** 2))) / ct})
    return out


def accuracy(records: Sequence[Mapping[str, Any]], manifest: Mapping[str, Any]) -> dict[str, Any]:
    """Per band of the sensor (:data:`BANDS`): the statistics of the module docstring."""
    sensor = str(manifest.get("sensor", records[0]["sensor"] if records else ""))
    key, bands = BANDS.get(sensor, ("", ()))
    where = {int(p["pose"]): float(p.get(key, math.nan)) for p in manifest.get("poses", [])}
    good = [[records[i] for i in ix if records[i].get("detected") and records[i].get("error") is not None
             and not any((records[i].get("flags") or {}).values())]
            for ix in groups(records).values()]
    out: dict[str, Any] = {"by": key, "bands": []}
    for lo, hi in bands:
        rows = [g for g in good if g and lo <= where.get(int(g[0]["pose"]), math.nan) < hi]
        out["bands"].append({"band": [lo, hi], **_band(rows, records)})
    out["all"] = _band([g for g in good if g], records)
    return out
