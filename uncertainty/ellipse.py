"""Positional uncertainty ellipses (paper eq. 15-17).

The equiprobability ellipse of the 2x2 position block ``C_xy`` of a pose covariance contains the true
position with probability ``p``: it is ``{d : d^T C_xy^-1 d <= k}`` with ``k = -2 ln(1 - p)`` (eq. 17,
the chi-square quantile for two degrees of freedom; ``k = 5.9915`` for 95 %). Its semi-axes are
``sqrt(k lambda)`` for the eigenvalues ``lambda`` of ``C_xy`` (eq. 16) and its area is
``pi k sqrt(det C_xy)``; the 95 % area is the paper's scalar measure of positional uncertainty. Areas are
in m² here; :attr:`Ellipse.area_cm2` gives the paper's unit.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from uncertainty.gaussian import validate_covariance

__all__ = ["Ellipse", "area95", "chi2_quantile_2dof", "ellipse", "ellipse_points"]

_CM2_PER_M2 = 1e4


def chi2_quantile_2dof(p: float) -> float:
    """Return ``k = -2 ln(1 - p)``, the ``p`` quantile of chi-square with 2 degrees of freedom (eq. 17).

    Raises:
        ValueError: unless ``0 < p < 1``.
    """
    p = float(p)
    if not 0.0 < p < 1.0:
        raise ValueError(f"probability p must lie in the open interval (0, 1), got {p}")
    return -2.0 * math.log1p(-p)


@dataclass(frozen=True)
class Ellipse:
    """An equiprobability ellipse: semi-axes ``a_major >= a_minor`` (m), ``angle`` of the major axis from
    +x (rad, in (-pi/2, pi/2]), ``area`` (m²) and the probability ``p`` it contains."""

    a_major: float
    a_minor: float
    angle: float
    area: float
    p: float

    @property
    def area_cm2(self) -> float:
        """The area in cm², the paper's unit."""
        return self.area * _CM2_PER_M2


def _xy_block(cov: ArrayLike) -> NDArray[np.float64]:
    """Validate a 2x2 or 3x3 covariance and return its symmetrised 2x2 position block."""
    shape = np.shape(cov)
    if shape not in ((2, 2), (3, 3)):
        raise ValueError(f"cov must have shape (2, 2) or (3, 3), got shape {shape}")
    return validate_covariance(cov, shape[0], "cov")[:2, :2]


def ellipse(cov: ArrayLike, p: float = 0.95) -> Ellipse:
    """Return the ``p`` equiprobability ellipse of a 2x2 covariance or of the xy block of a 3x3 one.

    The major-axis angle is eq. 15, ``phi = 1/2 atan2(2 s_xy, s_x^2 - s_y^2)``: the two-argument arctangent
    picks the major rather than the minor axis and gives 0 for a circle. The semi-axes are eq. 16 with
    ``tau = hypot(s_x^2 - s_y^2, 2 s_xy)``; the minor eigenvalue is taken as ``det / lambda_max`` to avoid
    the cancellation in ``s_x^2 + s_y^2 - tau`` for thin ellipses.
    """
    k = chi2_quantile_2dof(p)
    C = _xy_block(cov)
    sxx, syy, sxy = C[0, 0], C[1, 1], C[0, 1]
    tau = math.hypot(sxx - syy, 2.0 * sxy)
    lam_max = 0.5 * (sxx + syy + tau)
    det = max(sxx * syy - sxy * sxy, 0.0)
    lam_min = min(det / lam_max, lam_max) if lam_max > 0.0 else 0.0
    angle = 0.5 * math.atan2(2.0 * sxy, sxx - syy)
    if angle <= -0.5 * math.pi:
        angle += math.pi
    return Ellipse(
        a_major=math.sqrt(k * lam_max),
        a_minor=math.sqrt(k * lam_min),
        angle=angle,
        area=math.pi * k * math.sqrt(det),
        p=float(p),
    )


def area95(cov_batch: ArrayLike, p: float = 0.95) -> NDArray[np.float64]:
    """Return the ``p`` ellipse areas (m²) of a batch of covariances, shape ``(..., n, n)`` with n = 2 or 3.

    Vectorised ``pi k sqrt(det C_xy)`` (eq. 16-17) over the leading axes, without Python loops; only the
    xy block is read and checked (finite, symmetric, non-negative variances and determinant up to
    rounding). The result has the batch shape ``(...)``.

    Raises:
        ValueError: for a wrong shape, non-finite entries (mask cells without an estimate first), an
            asymmetric or an indefinite xy block, or ``p`` outside (0, 1).
    """
    k = chi2_quantile_2dof(p)
    C = np.asarray(cov_batch, dtype=float)
    if C.ndim < 2 or C.shape[-2:] not in ((2, 2), (3, 3)):
        raise ValueError(f"cov_batch must have shape (..., 2, 2) or (..., 3, 3), got shape {C.shape}")
    if not np.isfinite(C[..., :2, :2]).all():
        raise ValueError("cov_batch has non-finite xy entries (NaN or inf)")
    sxx, syy, sxy, syx = C[..., 0, 0], C[..., 1, 1], C[..., 0, 1], C[..., 1, 0]
    scale = np.maximum(np.abs(sxx), np.abs(syy))
    if (np.abs(sxy - syx) > 1e-12 + 1e-8 * scale).any():
        raise ValueError("cov_batch xy blocks are not symmetric within tolerance")
    sxy = 0.5 * (sxy + syx)
    det = sxx * syy - sxy * sxy
    bad = (sxx < 0.0) | (syy < 0.0) | (det < -1e-9 * (sxx * syy + sxy * sxy) - 1e-24)
    if bad.any():
        raise ValueError(f"cov_batch has {int(np.count_nonzero(bad))} xy block(s) not positive semi-definite")
    return np.pi * k * np.sqrt(np.maximum(det, 0.0))


def ellipse_points(mean_xy: ArrayLike, cov: ArrayLike, p: float = 0.95, n: int = 64) -> NDArray[np.float64]:
    """Return ``n`` vertices (shape ``(n, 2)``, m) of the ``p`` ellipse of ``cov`` centred on ``mean_xy``.

    The vertices go counter-clockwise from the end of the major axis; the polygon is closed implicitly
    (the first vertex is not repeated), as ``matplotlib.patches.Polygon`` expects.
    """
    centre = np.asarray(mean_xy, dtype=float)
    if centre.shape != (2,) or not np.all(np.isfinite(centre)):
        raise ValueError(f"mean_xy must be a finite [x, y], got shape {centre.shape}")
    if n < 3:
        raise ValueError(f"n must be at least 3 vertices, got {n}")
    e = ellipse(cov, p)
    t = np.linspace(0.0, 2.0 * np.pi, n, endpoint=False)
    u, v = e.a_major * np.cos(t), e.a_minor * np.sin(t)
    c, s = math.cos(e.angle), math.sin(e.angle)
    return centre + np.stack([c * u - s * v, s * u + c * v], axis=-1)
