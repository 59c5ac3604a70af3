"""Consistency of predicted pose covariances against Monte Carlo errors (docs/consistency.md; paper 3.1, eq. 14-17).

A covariance model is *consistent* at a pose when the errors ``e_i = x_hat_i - x_i`` (heading wrapped) of
independent trials behave like draws from ``N(0, C_i)`` with the predicted ``C_i``. The statistics here:

* NEES ``e^T C^-1 e ~ chi2(n)`` per trial (:func:`nees`); the mean over N trials has the two-sided band
  ``[chi2_{(1-p)/2}(nN) / N, chi2_{(1+p)/2}(nN) / N]`` (:func:`mean_nees_band`); above it the model is
  *optimistic* (errors larger than predicted), below it *conservative* (:func:`classify`).
* The whole-matrix test (:func:`whole_matrix_test`): whiten ``z_i = L_i^-1 e_i`` with the Cholesky factor
  ``C_i = L_i L_i^T``, ``S = mean(z z^T)``; ``lambda = N (tr S - ln det S - n)`` is the likelihood-ratio
  statistic of ``S = I``, asymptotically ``chi2(n (n + 1) / 2)``. It sees a wrong *shape* (correct trace,
  wrong orientation or aspect) that the mean NEES misses.
* The fraction of truths inside the ``p`` ellipse of the position block (eq. 15-17), with its exact
  Clopper-Pearson binomial interval (:func:`inside_fraction`, :func:`binomial_interval`).
* Empirical / predicted ratios of the 95 % ellipse area (:func:`area_ratio`) and of sigma_theta
  (:func:`sigma_theta_ratio`).
* Robust separation of outliers (:func:`separate_outliers`): flagged trials (wrong pattern / landmark id,
  heading flips) and errors far outside the bulk of the ensemble, counted apart from the Gaussian part.

Pure NumPy/SciPy: nothing here imports OpenCV, PyBullet, ``vision`` or ``sim``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy import stats

from uncertainty.ellipse import area95, chi2_quantile_2dof

__all__ = [
    "FAR_QUANTILE",
    "VERDICTS",
    "BinomialInterval",
    "OutlierSplit",
    "WholeMatrixTest",
    "area_ratio",
    "binomial_interval",
    "classify",
    "cluster_band",
    "deviation_nees",
    "inside_fraction",
    "mean_interval",
    "mean_nees_band",
    "nees",
    "separate_outliers",
    "sigma_theta_ratio",
    "variance_ratio_band",
    "whiten",
    "whole_matrix_test",
]

VERDICTS = ("consistent", "optimistic", "conservative")
"""The outcomes of :func:`classify`."""

FAR_QUANTILE = 0.9999
"""Quantile of chi2(n) beyond which an error is far outside the bulk of its ensemble (:func:`separate_outliers`):
a Gaussian ensemble of 200 trials loses 0.02 trials to it on average."""

_F = NDArray[np.float64]


def _errors_covs(errors: ArrayLike, covs: ArrayLike) -> tuple[_F, _F]:
    """``errors`` (N, n) and ``covs`` (N, n, n) as float arrays, shapes checked."""
    e = np.asarray(errors, dtype=float)
    C = np.asarray(covs, dtype=float)
    if e.ndim != 2:
        raise ValueError(f"errors must have shape (N, n), got {e.shape}")
    if C.shape != (*e.shape, e.shape[1]):
        raise ValueError(f"covs must have shape (N, n, n) = {(*e.shape, e.shape[1])}, got {C.shape}")
    if not (np.all(np.isfinite(e)) and np.all(np.isfinite(C))):
        raise ValueError("errors and covs must be finite (drop undetected trials first)")
    return e, C


def whiten(errors: ArrayLike, covs: ArrayLike) -> _F:
    """``z_i = L_i^-1 e_i`` with ``C_i = L_i L_i^T`` (Cholesky), shape (N, n); ``z ~ N(0, I)`` when consistent.

    Raises ``numpy.linalg.LinAlgError`` when a covariance is not positive definite.
    """
    e, C = _errors_covs(errors, covs)
    L = np.linalg.cholesky(0.5 * (C + np.swapaxes(C, -1, -2)))
    return np.linalg.solve(L, e[..., None])[..., 0]


def nees(errors: ArrayLike, covs: ArrayLike) -> _F:
    """Normalised estimation error squared ``e_i^T C_i^-1 e_i`` per trial (docs/consistency.md), shape (N,).

    ``errors`` (N, n) are estimate minus truth with any heading already wrapped to (-pi, pi];
    ``covs`` (N, n, n) the covariances the model predicted for those trials.
    """
    z = whiten(errors, covs)
    return np.einsum("ij,ij->i", z, z)


def mean_nees_band(n: int, N: int, p: float = 0.95) -> tuple[float, float]:
    """The two-sided ``p`` band of the mean NEES of ``N`` consistent trials of dimension ``n``:
    ``[chi2_{(1-p)/2}(n N) / N, chi2_{(1+p)/2}(n N) / N]`` (the sum of N independent chi2(n) is chi2(n N)).

    docs/consistency.md: n = 3, N = 100 gives [2.54, 3.50]; N = 500 [2.79, 3.22]; N = 1000 [2.85, 3.15]; n = 2,
    N = 100 [1.63, 2.41].
    """
    if int(n) < 1 or int(N) < 1:
        raise ValueError(f"mean_nees_band needs n >= 1 and N >= 1, got n={n}, N={N}")
    if not 0.0 < p < 1.0:
        raise ValueError(f"probability p must lie in (0, 1), got {p}")
    dof = int(n) * int(N)
    return (float(stats.chi2.ppf(0.5 * (1.0 - p), dof)) / N, float(stats.chi2.ppf(0.5 * (1.0 + p), dof)) / N)


def variance_ratio_band(N: int, p: float = 0.95) -> tuple[float, float]:
    """The ``p`` band of ``sum(e_i^2 / s_i^2) / N`` for one scalar of N consistent trials: chi2(N) / N
    (docs/consistency.md: [0.88, 1.13] at N = 500). It is :func:`mean_nees_band` with n = 1."""
    return mean_nees_band(1, N, p)


def classify(mean_nees: float, band: tuple[float, float]) -> str:
    """``"optimistic"`` when the mean NEES is above the band (errors larger than predicted),
    ``"conservative"`` when below it, else ``"consistent"``."""
    lo, hi = band
    if not math.isfinite(mean_nees):
        raise ValueError(f"mean NEES must be finite, got {mean_nees}")
    if mean_nees > hi:
        return "optimistic"
    if mean_nees < lo:
        return "conservative"
    return "consistent"


def deviation_nees(errors: ArrayLike, covs: ArrayLike) -> float:
    """Mean NEES of the deviations from the ensemble's own mean: ``sum_i d_i^T C^-1 d_i / (N - 1)`` with ``d_i =
    e_i - mean(e)`` and ``C`` the mean of ``covs``: the frame level of a two-level model (``docs/error-model.md``),
    blind to a bias shared by the ensemble. For consistent trials it is ``chi2(n (N - 1)) / (N - 1)``
    (:func:`mean_nees_band` with ``N - 1``), expected value n."""
    e, C = _errors_covs(errors, covs)
    if e.shape[0] < 2:
        raise ValueError("deviation_nees needs at least 2 trials")
    d = e - e.mean(axis=0)
    Cm = C.mean(axis=0)
    return float(np.einsum("ij,ij->", d, np.linalg.solve(Cm, d.T).T)) / (e.shape[0] - 1)


def cluster_band(
    values: ArrayLike, clusters: ArrayLike, expected: float, p: float = 0.95
) -> tuple[float, float] | None:
    """The ``p`` band of the mean of ``values`` around its ``expected`` value when the values come in
    ``clusters`` that share errors (the poses of one installation share its systematic errors): the mean of the
    K cluster means, ``expected +- t_{(1+p)/2}(K - 1) s / sqrt(K)``, ``s`` the clusters' means' standard
    deviation (the spread the data show, whatever the correlation within a cluster). None for K < 2."""
    v = np.asarray(values, dtype=float)
    c = np.asarray(clusters)
    keys = np.unique(c)
    if keys.size < 2:
        return None
    means = np.array([v[c == k].mean() for k in keys])
    half = float(stats.t.ppf(0.5 * (1.0 + p), keys.size - 1)) * float(means.std(ddof=1)) / math.sqrt(keys.size)
    return (expected - half, expected + half)


def mean_interval(
    values: ArrayLike, p: float = 0.95, resamples: int = 9999, seed: int = 0
) -> tuple[float, float, float]:
    """``(mean, lo, hi)``: the mean of independent ``values`` (e.g. one per seed) and its percentile-bootstrap
    ``p`` interval (Efron; ``resamples`` resamples from a generator seeded ``seed``, so the same values give the
    same interval). Unlike Student's interval it keeps to the values' range when a few runs lie far out (a run
    whose failed actions cascade). For a difference of paired runs (two strategies on the same seeds) pass the
    differences. NaN bounds for fewer than two values."""
    v = np.asarray(values, dtype=float).ravel()
    if v.size == 0:
        raise ValueError("mean_interval needs at least one value")
    m = float(v.mean())
    if v.size < 2:
        return m, math.nan, math.nan
    res = stats.bootstrap(
        (v,), np.mean, confidence_level=p, n_resamples=resamples, method="percentile", rng=np.random.default_rng(seed)
    )
    return m, float(res.confidence_interval.low), float(res.confidence_interval.high)


@dataclass(frozen=True)
class WholeMatrixTest:
    """Whole-matrix test of ``S = mean(z z^T) = I`` (docs/consistency.md): statistic ``lam``, its degrees of
    freedom ``n (n + 1) / 2``, the upper-tail ``p_value`` and ``S`` itself (n, n)."""

    lam: float
    dof: int
    p_value: float
    S: _F


def whole_matrix_test(errors: ArrayLike, covs: ArrayLike) -> WholeMatrixTest:
    """Test that whitened errors have identity second moment: ``lambda = N (tr S - ln det S - n)``.

    ``S = (1/N) sum z_i z_i^T`` with ``z_i = L_i^-1 e_i`` (:func:`whiten`). ``lambda`` is the likelihood-ratio
    statistic of ``N(0, I)`` against ``N(0, S)`` and is asymptotically chi2 with ``n (n + 1) / 2`` degrees of
    freedom; small p-values reject the model (wrong scale or wrong shape). Needs N >= n (S invertible).
    """
    z = whiten(errors, covs)
    N, n = z.shape
    if n > N:
        raise ValueError(f"whole_matrix_test needs at least n = {n} trials, got {N}")
    S = z.T @ z / N
    sign, logdet = np.linalg.slogdet(S)
    lam = math.inf if sign <= 0 else float(N * (np.trace(S) - logdet - n))
    dof = n * (n + 1) // 2
    return WholeMatrixTest(lam, dof, float(stats.chi2.sf(lam, dof)), S)


@dataclass(frozen=True)
class BinomialInterval:
    """``k`` successes of ``N`` trials: the fraction ``k / N`` and its Clopper-Pearson interval [lo, hi]."""

    k: int
    N: int
    fraction: float
    lo: float
    hi: float


def binomial_interval(k: int, N: int, p: float = 0.95) -> BinomialInterval:
    """The exact (Clopper-Pearson) two-sided ``p`` interval of a binomial proportion ``k / N``.

    ``lo = Beta_{(1-p)/2}(k, N - k + 1)`` (0 when k = 0) and ``hi = Beta_{(1+p)/2}(k + 1, N - k)`` (1 when
    k = N): it covers the true proportion with probability at least ``p`` for every proportion.
    """
    k, N = int(k), int(N)
    if N < 1 or not 0 <= k <= N:
        raise ValueError(f"binomial_interval needs 0 <= k <= N and N >= 1, got k={k}, N={N}")
    a = 0.5 * (1.0 - p)
    lo = 0.0 if k == 0 else float(stats.beta.ppf(a, k, N - k + 1))
    hi = 1.0 if k == N else float(stats.beta.ppf(1.0 - a, k + 1, N - k))
    return BinomialInterval(k, N, k / N, lo, hi)


def inside_fraction(errors_xy: ArrayLike, covs_xy: ArrayLike, p: float = 0.95) -> BinomialInterval:
    """Fraction of trials whose true position lies inside the predicted ``p`` ellipse (eq. 15-17), with its
    Clopper-Pearson interval: ``e_xy^T C_xy^-1 e_xy <= k``, ``k = -2 ln(1 - p)``. ``errors_xy`` (N, 2),
    ``covs_xy`` (N, 2, 2) (or the 3x3 pose ones: the xy blocks are taken)."""
    e = np.asarray(errors_xy, dtype=float)[:, :2]
    C = np.asarray(covs_xy, dtype=float)[:, :2, :2]
    d2 = nees(e, C)
    return binomial_interval(int(np.count_nonzero(d2 <= chi2_quantile_2dof(p))), d2.size, p)


def area_ratio(errors_xy: ArrayLike, covs_xy: ArrayLike) -> float:
    """Empirical / predicted 95 % ellipse area: ``sqrt(det cov(e_xy)) / mean(sqrt(det C_xy))``.

    The empirical ellipse is that of the sample covariance of the position errors (about their mean, N - 1
    in the denominator; a bias shows in the NEES, not here), the predicted one the mean of the predicted
    areas (eq. 16-17: area = pi k sqrt(det C_xy)); k cancels. Needs N >= 3.
    """
    e = np.asarray(errors_xy, dtype=float)[:, :2]
    C = np.asarray(covs_xy, dtype=float)[:, :2, :2]
    if e.shape[0] < 3:
        raise ValueError(f"area_ratio needs at least 3 trials, got {e.shape[0]}")
    empirical = float(area95(np.cov(e, rowvar=False)))
    return empirical / float(np.mean(area95(C)))


def sigma_theta_ratio(errors_theta: ArrayLike, var_theta: ArrayLike) -> float:
    """Empirical / predicted heading standard deviation: ``std(e_theta) / sqrt(mean(C_theta_theta))``
    (sample standard deviation about the mean, N - 1; wrapped heading errors). Needs N >= 2."""
    e = np.asarray(errors_theta, dtype=float).ravel()
    v = np.asarray(var_theta, dtype=float).ravel()
    if e.size < 2 or v.size != e.size:
        raise ValueError(f"sigma_theta_ratio needs N >= 2 errors and as many variances, got {e.size}, {v.size}")
    return float(np.std(e, ddof=1) / math.sqrt(float(np.mean(v))))


@dataclass(frozen=True)
class OutlierSplit:
    """Result of :func:`separate_outliers`: ``inlier`` (N,) bool (the Gaussian part), ``flagged`` (N,) bool
    (outliers by flag), ``far`` (N,) bool (outliers by distance), ``threshold`` the chi2 quantile used and
    ``iterations`` of the reweighting."""

    inlier: NDArray[np.bool_]
    flagged: NDArray[np.bool_]
    far: NDArray[np.bool_]
    threshold: float
    iterations: int

    @property
    def n_outliers(self) -> int:
        """Trials counted apart from the Gaussian statistics."""
        return int(np.count_nonzero(~self.inlier))


def separate_outliers(
    errors: ArrayLike,
    covs: ArrayLike,
    flagged: ArrayLike | None = None,
    far_quantile: float = FAR_QUANTILE,
    max_iter: int = 20,
) -> OutlierSplit:
    """Split one pose's trials into the Gaussian part and outliers (counted apart, docs/consistency.md).

    Rule: (1) a trial ``flagged`` by the pipeline's bookkeeping (wrong pattern or landmark id, a pi heading
    flip) is an outlier; (2) of the rest, the errors are whitened by their predicted covariance
    (``z_i = L_i^-1 e_i``), and a trial is *far* when its squared Mahalanobis distance from the ensemble,
    ``(z_i - m)^T S^-1 (z_i - m)``, exceeds the ``far_quantile`` quantile of chi2(n); ``m`` and ``S`` are the
    mean and covariance of the current inliers, started from ``m = 0``, ``S = c I`` with the robust scale
    ``c = median(|z|^2) / median(chi2(n))`` and re-estimated until the inlier set stops changing.

    Why not simply "NEES above chi2_{0.9999}(n) of the predicted covariance": a model that is optimistic by
    a factor of 10 would then lose the whole Gaussian bulk to the outliers and look consistent. Measuring
    distance against the ensemble's own (robust) spread makes the split invariant to the model's scale and
    shape, so the model is judged on the inliers and gross errors are still caught. With fewer than
    ``2 n + 2`` unflagged trials only the robust-scale threshold of the start is applied.
    """
    z = whiten(errors, covs)
    N, n = z.shape
    flags = np.zeros(N, dtype=bool) if flagged is None else np.asarray(flagged, dtype=bool).reshape(N)
    threshold = float(stats.chi2.ppf(far_quantile, n))
    far = np.zeros(N, dtype=bool)
    candidates = ~flags
    iterations = 0
    if np.count_nonzero(candidates) > 0:
        d2 = np.einsum("ij,ij->i", z, z)
        scale = float(np.median(d2[candidates])) / float(stats.chi2.median(n))
        far = candidates & (d2 > threshold * max(scale, 1e-300))
        while np.count_nonzero(candidates) >= 2 * n + 2 and iterations < max_iter:
            keep = candidates & ~far
            if np.count_nonzero(keep) < n + 2:
                break
            iterations += 1
            m = z[keep].mean(axis=0)
            try:
                d = np.linalg.solve(np.linalg.cholesky(np.cov(z[keep], rowvar=False)), (z - m).T)
            except np.linalg.LinAlgError:
                break
            new_far = candidates & (np.einsum("ij,ij->j", d, d) > threshold)
            if np.array_equal(new_far, far):
                break
            far = new_far
    return OutlierSplit(~flags & ~far, flags, far, threshold, iterations)
