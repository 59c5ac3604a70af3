"""The unscented transform of a Gaussian through a function into an SE(2) pose (Julier & Uhlmann 1997, 2004).

The paper propagates its primary uncertainties to the pose at first order (3.1: "a first-order covariance
propagation", eq. 20-22 and 28-29). The unscented transform is the standard second check: ``2 m + 1``
sigma points of ``N(mu, P)`` (m the input dimension) pushed through the exact nonlinear function give a
mean and covariance that are right to second order for any smooth function (to third order in the mean
for Gaussian inputs), with no Jacobians. Where it and the first-order covariance differ, linearisation
breaks down (validation campaigns report this: docs/consistency.md, linearisation check).

Scaled sigma points (Julier 2002; Wan & van der Merwe 2000), ``lambda = alpha^2 (m + kappa) - m``:

* ``X_0 = mu``, ``X_{+-i} = mu +- sqrt(m + lambda) L_i`` with ``L`` the Cholesky factor of ``P``;
* mean weights ``W_0 = lambda / (m + lambda)``, ``W_i = 1 / (2 (m + lambda))``; covariance weights the same
  except ``W_0^c = W_0 + 1 - alpha^2 + beta``.

``alpha`` sets the spread of the points (here 1: they sit at ``sqrt(m)`` standard deviations, which samples
the nonlinearity over the bulk of the input distribution), ``kappa`` is a secondary spread parameter (0),
``beta`` folds in prior knowledge of the input's fourth moment (2 is optimal for a Gaussian). With these
defaults every weight is non-negative (``W_0 = 0``, ``W_0^c = 2``), so the covariance is positive
semi-definite by construction.

Angle output: the heading (index ``angle_index`` of the output) is averaged on the circle,
``atan2(sum W_i sin theta_i, sum W_i cos theta_i)``, and its deviations are wrapped to (-pi, pi] about that
mean (so points on both sides of +-pi average correctly). Pure NumPy.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from uncertainty.se2 import wrap_angle

__all__ = ["UnscentedResult", "sigma_points", "unscented_transform"]

_F = NDArray[np.float64]


@dataclass(frozen=True)
class UnscentedResult:
    """The transformed ``mean`` (k,) and ``cov`` (k, k), plus the ``points`` (2m+1, m) pushed through the
    function and its ``outputs`` (2m+1, k)."""

    mean: _F
    cov: _F
    points: _F
    outputs: _F


def sigma_points(
    mean: ArrayLike, cov: ArrayLike, alpha: float = 1.0, beta: float = 2.0, kappa: float = 0.0
) -> tuple[_F, _F, _F]:
    """Scaled sigma points of ``N(mean, cov)`` and their weights (module docstring).

    Returns ``points`` (2m+1, m), mean weights ``wm`` (2m+1,) and covariance weights ``wc`` (2m+1,).
    Raises ValueError for a non-positive-definite ``cov`` or ``m + lambda <= 0``.
    """
    mu = np.asarray(mean, dtype=float).ravel()
    P = np.asarray(cov, dtype=float)
    m = mu.size
    if P.shape != (m, m):
        raise ValueError(f"cov must have shape ({m}, {m}) for a mean of {m} entries, got {P.shape}")
    lam = alpha * alpha * (m + kappa) - m
    if m + lam <= 0:
        raise ValueError(f"sigma points need m + lambda > 0, got m={m}, alpha={alpha}, kappa={kappa}")
    try:
        L = np.linalg.cholesky(0.5 * (P + P.T))
    except np.linalg.LinAlgError:
        raise ValueError("cov must be symmetric positive definite for the unscented transform") from None
    offsets = math.sqrt(m + lam) * L.T  # row i = sqrt(m + lambda) times column i of L
    points = np.vstack([mu, mu + offsets, mu - offsets])
    wm = np.full(2 * m + 1, 0.5 / (m + lam))
    wm[0] = lam / (m + lam)
    wc = wm.copy()
    wc[0] += 1.0 - alpha * alpha + beta
    return points, wm, wc


def unscented_transform(
    f: Callable[[_F], ArrayLike],
    mean: ArrayLike,
    cov: ArrayLike,
    *,
    alpha: float = 1.0,
    beta: float = 2.0,
    kappa: float = 0.0,
    angle_index: int | None = 2,
) -> UnscentedResult:
    """Mean and covariance of ``f(x)``, ``x ~ N(mean, cov)``, by the unscented transform (module docstring).

    ``f`` maps a batch of inputs (K, m) to outputs (K, k) -- e.g. feature pixels to a pose ``[x, y, theta]``
    -- and is called once on all ``2 m + 1`` sigma points. Output ``angle_index`` (default 2, the SE(2)
    heading; None for none) is averaged on the circle and its deviations wrapped.
    """
    points, wm, wc = sigma_points(mean, cov, alpha, beta, kappa)
    Y = np.asarray(f(points), dtype=float)
    if Y.ndim != 2 or Y.shape[0] != points.shape[0]:
        raise ValueError(f"f must map ({points.shape[0]}, m) inputs to (K, k) outputs, got shape {Y.shape}")
    if not np.all(np.isfinite(Y)):
        raise ValueError("f returned non-finite outputs at a sigma point (the input spread leaves its domain)")
    y = wm @ Y
    if angle_index is not None:
        t = Y[:, angle_index]
        y[angle_index] = math.atan2(float(wm @ np.sin(t)), float(wm @ np.cos(t)))
    D = Y - y
    if angle_index is not None:
        D[:, angle_index] = wrap_angle(D[:, angle_index])
    C = (wc[:, None] * D).T @ D
    return UnscentedResult(y, 0.5 * (C + C.T), points, Y)
