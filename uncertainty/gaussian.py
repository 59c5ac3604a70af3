"""Gaussian pose estimates: validation, compounding, merging and serialisation (Smith & Cheeseman 1987).

A :class:`PoseEstimate` is a mean pose ``[x, y, theta]`` (m, rad, theta wrapped to (-pi, pi]) with its 3x3
covariance in the order ``[x, y, theta]``. Compounding (``⊕``) propagates covariance to first order with the
Jacobians of :mod:`uncertainty.se2`; merging (``⊗``) is the static Kalman filter of the paper's eq. 23 with
the heading difference wrapped. The paper chains the two along a path, e.g. ``(O1 ⊗ (A ⊕ E)) ⊕ O2``.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from uncertainty.se2 import (
    compose,
    compose_jacobians,
    inverse,
    inverse_jacobian,
    relative,
    relative_jacobians,
    wrap_angle,
)

__all__ = ["COV_ATOL", "COV_RTOL", "PoseEstimate", "covariances_ok", "merge_information", "validate_covariance"]

_EPS = np.finfo(float).eps


COV_ATOL = 1e-12
"""Absolute tolerance of :func:`validate_covariance`'s symmetry and semi-definiteness tests."""
COV_RTOL = 1e-8
"""Relative tolerance of :func:`validate_covariance`'s symmetry and semi-definiteness tests."""


def covariances_ok(C: ArrayLike) -> tuple[NDArray[np.bool_], NDArray[np.float64], NDArray[np.float64]]:
    """:func:`validate_covariance`'s tests (default tolerances) of a batch ``C`` (K, n, n) at once: whether each
    passes, the symmetrised matrices and their eigenvalues (ascending; those of zeros where a matrix is not
    finite)."""
    arr = np.asarray(C, dtype=float)
    finite = np.all(np.isfinite(arr), axis=(1, 2))
    safe = np.where(finite[:, None, None], arr, 0.0)
    scale = np.max(np.abs(safe), axis=(1, 2), initial=0.0)
    asym = np.max(np.abs(safe - np.swapaxes(safe, 1, 2)), axis=(1, 2), initial=0.0)
    sym = 0.5 * (safe + np.swapaxes(safe, 1, 2))
    w = np.linalg.eigvalsh(sym) if len(sym) else np.zeros((0, arr.shape[-1]))
    psd = w[:, 0] >= -(COV_ATOL + COV_RTOL * np.max(np.abs(w), axis=1, initial=0.0))
    ok = finite & (asym <= COV_ATOL + COV_RTOL * scale) & psd
    return ok, sym, w


def validate_covariance(
    cov: ArrayLike, n: int = 3, name: str = "cov", atol: float = COV_ATOL, rtol: float = COV_RTOL
) -> NDArray[np.float64]:
    """Check that ``cov`` is an ``n`` x ``n`` covariance matrix and return a symmetrised float copy.

    The matrix must be finite, symmetric within ``atol + rtol * max|cov|`` (the tiny asymmetry left by
    floating-point products is removed by returning ``(cov + cov^T) / 2``), and positive semi-definite:
    its smallest eigenvalue may not be below ``-(atol + rtol * largest |eigenvalue|)``.

    Raises:
        ValueError: naming ``name`` and what is wrong (shape, non-finite entries, the largest asymmetry,
            or the smallest eigenvalue).
    """
    try:
        arr = np.array(cov, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be a numeric {n}x{n} matrix") from exc
    if arr.shape != (n, n):
        raise ValueError(f"{name} must have shape ({n}, {n}), got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite, got NaN or inf entries: {arr.tolist()}")
    scale = float(np.max(np.abs(arr)))
    asymmetry = float(np.max(np.abs(arr - arr.T)))
    if asymmetry > atol + rtol * scale:
        raise ValueError(
            f"{name} is not symmetric: max |C - C^T| = {asymmetry:.3g} exceeds the tolerance {atol + rtol * scale:.3g}"
        )
    arr = 0.5 * (arr + arr.T)
    eigenvalues = np.linalg.eigvalsh(arr)
    if eigenvalues[0] < -(atol + rtol * float(np.max(np.abs(eigenvalues)))):
        raise ValueError(f"{name} is not positive semi-definite: smallest eigenvalue {eigenvalues[0]:.3g}")
    return arr


def _sandwich(J: NDArray[np.float64], C: NDArray[np.float64]) -> NDArray[np.float64]:
    """Return ``J C J^T``."""
    return J @ C @ J.T


def _symmetrised(C: NDArray[np.float64]) -> NDArray[np.float64]:
    """Return ``(C + C^T) / 2``."""
    return 0.5 * (C + C.T)


def _check_invertible(C: NDArray[np.float64], what: str, why: str) -> None:
    """Raise ValueError saying ``what`` is singular and ``why`` that matters, if PSD ``C`` is singular."""
    eigenvalues = np.linalg.eigvalsh(C)
    if eigenvalues[-1] <= 0.0 or eigenvalues[0] <= 10.0 * C.shape[0] * _EPS * eigenvalues[-1]:
        raise ValueError(f"{what} is singular (eigenvalues {eigenvalues.tolist()}): {why}")


@dataclass(frozen=True, eq=False, repr=False)
class PoseEstimate:
    """An SE(2) pose ``mean = [x, y, theta]`` (m, rad) with a 3x3 covariance ``cov`` (order x, y, theta).

    Construction validates both, wraps theta to (-pi, pi] and stores read-only float copies, so an estimate
    never changes after it is made. Two estimates are equal only if they are the same object.
    """

    mean: NDArray[np.float64]
    cov: NDArray[np.float64]

    def __post_init__(self) -> None:
        mean = np.array(self.mean, dtype=float)
        if mean.shape != (3,):
            raise ValueError(f"mean must have shape (3,) holding [x, y, theta], got shape {mean.shape}")
        if not np.all(np.isfinite(mean)):
            raise ValueError(f"mean must be finite, got {mean.tolist()}")
        mean[2] = wrap_angle(mean[2])
        cov = validate_covariance(self.cov, 3, "cov")
        mean.setflags(write=False)
        cov.setflags(write=False)
        object.__setattr__(self, "mean", mean)
        object.__setattr__(self, "cov", cov)

    def compound(self, other: PoseEstimate, cross_cov: ArrayLike | None = None) -> PoseEstimate:
        """Return ``self ⊕ other`` with ``C3 = J1 C1 J1^T + J2 C2 J2^T`` (Smith & Cheeseman 1987).

        ``cross_cov`` is the 3x3 cross-covariance ``C12 = E[(x1 - m1)(x2 - m2)^T]`` between ``self`` and
        ``other``; when given, ``J1 C12 J2^T + J2 C12^T J1^T`` is added. By default the two are independent.
        """
        J1, J2 = compose_jacobians(self.mean, other.mean)
        C = _sandwich(J1, self.cov) + _sandwich(J2, other.cov)
        if cross_cov is not None:
            C12 = np.asarray(cross_cov, dtype=float)
            if C12.shape != (3, 3) or not np.all(np.isfinite(C12)):
                raise ValueError(f"cross_cov must be a finite 3x3 matrix, got shape {C12.shape}")
            cross = J1 @ C12 @ J2.T
            C = C + cross + cross.T
        return PoseEstimate(compose(self.mean, other.mean), validate_covariance(C, 3, "compounded cov"))

    def merge(self, other: PoseEstimate) -> PoseEstimate:
        """Fuse two independent estimates of the same pose with the static Kalman filter (paper eq. 23).

        ``K = C1 (C1 + C2)^-1``, ``x = x1 + K wrap(x2 - x1)`` with the heading difference wrapped to
        (-pi, pi], and ``C = (I - K) C1``, evaluated in the equivalent Joseph form
        ``(I - K) C1 (I - K)^T + K C2 K^T``, which stays symmetric and positive semi-definite under
        rounding. An estimate with zero covariance wins outright (``K = 0`` or ``I``).

        Raises:
            ValueError: if ``C1 + C2`` is singular, i.e. both estimates are certain in a common direction.
        """
        S = self.cov + other.cov
        _check_invertible(
            S, "C1 + C2", "both estimates claim zero uncertainty in a common direction and cannot be fused"
        )
        # C1 S^-1 = (S^-1 C1)^T since both are symmetric; float64 in, float64 out (the stubs say floating)
        K = np.asarray(np.linalg.solve(S, self.cov), dtype=np.float64).T
        innovation = other.mean - self.mean
        innovation[2] = wrap_angle(innovation[2])
        I_K = np.eye(3) - K
        C = _sandwich(I_K, self.cov) + _sandwich(K, other.cov)
        return PoseEstimate(self.mean + K @ innovation, _symmetrised(C))

    def inverse(self) -> PoseEstimate:
        """Return ``⊖self`` with covariance ``J C J^T``, ``J`` the Jacobian of the inversion."""
        C = _sandwich(inverse_jacobian(self.mean), self.cov)
        return PoseEstimate(inverse(self.mean), _symmetrised(C))

    def relative_to(self, frame: PoseEstimate | ArrayLike) -> PoseEstimate:
        """Return this pose expressed in ``frame`` (``⊖frame ⊕ self``), with first-order covariance.

        ``frame`` is a :class:`PoseEstimate`, assumed independent of ``self``, or a plain pose
        ``[x, y, theta]`` taken as exactly known.
        """
        if not isinstance(frame, PoseEstimate):
            pose = np.asarray(frame, dtype=float)
            if pose.shape != (3,):
                raise ValueError(f"frame must be a PoseEstimate or a pose (3,), got shape {pose.shape}")
            frame = PoseEstimate(pose, np.zeros((3, 3)))
        Ja, Jb = relative_jacobians(frame.mean, self.mean)
        C = _sandwich(Ja, frame.cov) + _sandwich(Jb, self.cov)
        return PoseEstimate(relative(frame.mean, self.mean), _symmetrised(C))

    def to_dict(self) -> dict[str, Any]:
        """Return ``{"pose": [x, y, theta], "cov": 3x3 nested list}`` of plain floats (JSON-serialisable)."""
        return {"pose": [float(v) for v in self.mean], "cov": [[float(v) for v in row] for row in self.cov]}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> PoseEstimate:
        """Build an estimate from a mapping with keys ``pose`` and ``cov``, as written by :meth:`to_dict`."""
        missing = [key for key in ("pose", "cov") if key not in d]
        if missing:
            raise ValueError(f"PoseEstimate dict is missing key(s) {missing}; expected 'pose' and 'cov'")
        return cls(d["pose"], d["cov"])

    def __repr__(self) -> str:
        x, y, theta = self.mean
        sx, sy, st = np.sqrt(np.diag(self.cov))
        return f"PoseEstimate(pose=[{x:.4g}, {y:.4g}, {theta:.4g}], sd=[{sx:.3g} m, {sy:.3g} m, {st:.3g} rad])"


def merge_information(estimates: Sequence[PoseEstimate]) -> PoseEstimate:
    """Fuse N independent estimates of one pose in information form.

    ``C = (sum_i C_i^-1)^-1`` and ``x = C sum_i C_i^-1 x_i``, where each heading is first replaced by the
    first estimate's heading plus the wrapped difference, so that headings on both sides of ±pi average
    correctly. For two estimates this equals :meth:`PoseEstimate.merge`.

    Raises:
        ValueError: if ``estimates`` is empty or any covariance is singular (information form needs C_i^-1).
    """
    if len(estimates) == 0:
        raise ValueError("merge_information needs at least one estimate, got none")
    theta0 = estimates[0].mean[2]
    information = np.zeros((3, 3))
    weighted = np.zeros(3)
    for i, estimate in enumerate(estimates):
        _check_invertible(
            estimate.cov, f"cov of estimate {i}", "the information form needs every covariance invertible"
        )
        info = np.asarray(np.linalg.inv(estimate.cov), dtype=np.float64)
        x = estimate.mean.copy()
        x[2] = theta0 + wrap_angle(x[2] - theta0)
        information += _symmetrised(info)
        weighted += info @ x
    C = _symmetrised(np.asarray(np.linalg.inv(information), dtype=np.float64))
    return PoseEstimate(C @ weighted, C)
