"""Systematic edge offsets that a landmark frame shows in its own sheet fit, beyond the ones its camera model
declares, and the fit's modes that such offsets could swap.

The sheet estimator (:mod:`uncertainty.sheet`) fits the robot pose (and the camera's pitch) to the points of the
black band's eight edges. The two-level error model (:mod:`uncertainty.sheet_errors`) holds each edge's line to be
displaced by a fixed offset of a known size: the camera's declared ``edge_offset_px`` and the edge detector's own
offsets at the band's width and the frame's blur. A camera the calibration did not see (another lens blur or
sensor, an image made by another renderer, a printed sheet whose edges are off by a tenth of a millimetre) has
larger ones, and its fixes are then wrong by more than their covariance says: the edges seen from 3.5-4 m on frames
warped by OpenCV alone carry offsets of 0.05-0.15 px, and the fix is 2-13 cm off at squared Mahalanobis distances
of 40-125 under the declared ones.

Eight lines and a four-parameter fit leave four degrees of freedom in which such offsets show: the mean residual
``m_k`` of each edge's points after the fit. Under the model ``m_k`` has the variance
``V_k = noise_k^2 / n_k + s_k^2`` (the per-frame point noise over the edge's ``n_k`` points, the declared offsets
``s_k``), and ``Q = sum_k m_k^2 / V_k`` is chi-square with ``K - 4`` degrees of freedom (``K`` edges used). Where
``Q`` exceeds that distribution's :data:`OFFSET_EVIDENCE` quantile the frame has offsets the model does not hold,
and their size is the between-edge standard deviation ``tau`` that makes ``sum_k m_k^2 / (V_k + tau^2)`` equal its
expectation ``K - 4`` (the Paule-Mandel estimator of a random-effects model). :func:`seen_edge_offset` returns it;
the detector adds it to each edge's systematic offsets in ``C_sys``.

A near-frontal or far sheet has a second mode (its yaw's mirror) whose cost is close to the best one's; an offset
``delta_k`` shared by edge ``k``'s points changes the two modes' cost difference by ``2 sum_k delta_k g_k`` to first
order (the poses refitted change it only to second order), where ``g_k = sum_(i in k) dr_i / sigma_k^2`` sums the
difference of the two modes' point residuals. :func:`confused_modes` lists the modes within
``4 sqrt(sum_k (s_k g_k)^2)`` (two standard deviations of that change) of the best: with the offsets' uncertainty
their order is not known, and the detector weighs them alike. For an offset the frame's blur adds, whose size is
derived rather than measured, each cost's own increase ``D = sum_k n_k (s_k / sigma_k)^2`` is added to the bound
(``whole_cost``).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np
from scipy.optimize import brentq
from scipy.stats import chi2

OFFSET_EVIDENCE = 0.99
"""The chi-square quantile of the edges' mean residuals above which a frame's edge offsets are taken as larger than
the model declares (a frame the model holds is taken as such 99 times in 100)."""

FIT_PARAMETERS = 4
"""The sheet fit's parameters that absorb part of the edges' offsets: the robot pose and the camera's pitch."""


def edge_means(residual_px: np.ndarray, labels: np.ndarray, n_edges: int) -> tuple[np.ndarray, np.ndarray]:
    """The mean residual (pixels) of each edge's points and their number, (K,) each (0 and 0 where unused)."""
    n = np.bincount(labels, minlength=n_edges)
    total = np.bincount(labels, weights=residual_px, minlength=n_edges)
    return np.where(n > 0, total / np.maximum(n, 1), 0.0), n


def seen_edge_offset(residual_px: np.ndarray, labels: np.ndarray, noise_px: np.ndarray, offset_px: np.ndarray) -> float:
    """The standard deviation (pixels) of the edge offsets the fit's ``residual_px`` (M,) show beyond the declared
    ``offset_px`` (K,), each edge's points (``labels`` (M,)) carrying the per-frame noise ``noise_px`` (K,)
    (module docstring); 0 where the residuals are what the model expects at :data:`OFFSET_EVIDENCE`, or fewer
    than ``FIT_PARAMETERS + 1`` edges were used."""
    noise = np.asarray(noise_px, dtype=float)
    m, n = edge_means(np.asarray(residual_px, dtype=float), np.asarray(labels, dtype=int), noise.size)
    used = (n > 0) & np.isfinite(noise)
    dof = int(used.sum()) - FIT_PARAMETERS
    if dof < 1:
        return 0.0
    m2 = m[used] ** 2
    V = noise[used] ** 2 / n[used] + np.asarray(offset_px, dtype=float)[used] ** 2

    def excess(tau2: float) -> float:
        return float(np.sum(m2 / (V + tau2))) - dof

    if excess(0.0) + dof <= chi2.ppf(OFFSET_EVIDENCE, dof):
        return 0.0
    return float(np.sqrt(brentq(excess, 0.0, float(m2.sum()))))


def confused_modes(
    modes: Sequence[tuple[np.ndarray, float]],
    offset_sd_px: np.ndarray,
    labels: np.ndarray,
    sigma_px: np.ndarray,
    resid: Callable[[np.ndarray], np.ndarray],
    *,
    whole_cost: bool = False,
) -> list[int]:
    """Indices of the fit's ``modes`` ((pose, cost), any order) whose cost is within what edge offsets of standard
    deviation ``offset_sd_px`` (K,) can move it from the best mode's (module docstring), the best mode itself
    included; the points' ``labels`` (M,) and weights ``sigma_px`` (K,) are the fit's and ``resid`` gives a pose's
    point residuals (M,); ``whole_cost`` adds each cost's own increase ``D`` to the bound."""
    costs = np.array([c for _, c in modes], dtype=float)
    best = int(np.argmin(costs))
    s = np.asarray(offset_sd_px, dtype=float)
    k = s.size
    n = np.bincount(labels, minlength=k).astype(float)
    with np.errstate(invalid="ignore", divide="ignore"):
        inv_var = np.where(n > 0, 1.0 / sigma_px**2, 0.0)
    reach = float(np.sum(n * s * s * inv_var)) if whole_cost else 0.0
    r_best = resid(modes[best][0])
    out = [best]
    for j, (pose, cost) in enumerate(modes):
        if j == best:
            continue
        g = np.bincount(labels, weights=resid(pose) - r_best, minlength=k) * inv_var
        if cost - costs[best] < reach + 4.0 * float(np.sqrt(np.sum((s * g) ** 2))):
            out.append(j)
    return sorted(out)
