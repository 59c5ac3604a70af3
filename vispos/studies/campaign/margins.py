"""The fix margins a validation campaign measures for chance-constrained planning (:mod:`planning.risk`).

For every detected fix of the campaign, the ratio of its reported 95 % position-ellipse area to the predicted
one (:func:`planning.risk.area_ratio`): reported, the total covariance the pipeline gave at its estimate;
predicted, the two-level model's at the true pose (``pred_frame + pred_sys``), what a planner predicts before
the image. Its quantiles (:func:`planning.risk.quantile_table`) go into ``summary.json``
(``fix_margins``); ``vispos validate margins`` combines campaigns of both sensors into the file ``vispos plan``
reads. A fix whose error makes it an outlier still counts: what the planner needs is how large the covariance
it merges is, right or wrong.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from planning.risk import area_ratio, quantile_table
from vispos.studies.campaign.record import TrialRecord

__all__ = ["fix_margins", "fix_ratios"]


def fix_ratios(records: Sequence[TrialRecord]) -> np.ndarray:
    """The area ratio (module docstring) of every detected fix with a reported and a predicted covariance."""
    rep, pred = [], []
    for r in records:
        if not r.detected or r.cov is None or r.pred_frame is None or r.pred_sys is None:
            continue
        C, P = r.cov, r.pred_frame + r.pred_sys
        if np.all(np.isfinite(C)) and np.all(np.isfinite(P)):
            rep.append(C)
            pred.append(P)
    if not rep:
        return np.zeros(0)
    return area_ratio(np.stack(pred), np.stack(rep))


def fix_margins(records: Sequence[TrialRecord]) -> dict[str, Any] | None:
    """The quantile table of :func:`fix_ratios` (None when too few fixes for one)."""
    ratios = fix_ratios(records)
    try:
        return quantile_table(ratios)
    except ValueError:
        return None
