"""Fixes that share a systematic error: the pose belief with one bias state per aid (docs/planning.md, "Fixes that
share their aid's systematic error").

A fix from aid ``a`` (an overhead camera, a landmark) reports ``C = C_frame + C_sys`` (docs/error-model.md): the
per-frame part is new at every frame, the systematic part is the installation's -- the same camera's calibration
residual and mount, the same landmark's placement -- so two fixes from one aid share it, and merging them as
independent (eq. 23 twice) counts the systematic part's information twice. Here each aid's systematic error is
a state: the fix is

    z = x + B u_a + w,    u_a ~ N(0, I_3) shared by every fix of aid a,    w ~ N(0, C_frame),

with ``B = C_sys^(1/2)`` (the symmetric square root) at the fix's own pose, so each fix alone has its reported
covariance and two fixes of one aid with the same ``C_sys`` have fully correlated systematic errors (with
different ``C_sys``, as far apart as ``C_sys^(1/2) C_sys'^(1/2)`` lets them). That is the most the fixes'
reports say about the correlation: the model knows ``C_sys`` at every pose, not how it is made of the
installation's parameters there, and full correlation is the case in which the repeated fix helps least. The
belief is the Kalman filter on ``[x, u_a, u_b, ...]`` (motion moves ``x`` only; a fix is the Joseph-form update
with ``H = [I, 0, ..., B, ..., 0]``, the heading of the innovation wrapped); its pose block is what the bound on the
95 % area is checked on and, with the mean, what the closed loop steers by. A fix of an aid not seen before
merges exactly as eq. 23 does. Pure NumPy.
"""

from __future__ import annotations

from collections.abc import Hashable
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from uncertainty.gaussian import validate_covariance
from uncertainty.se2 import wrap_angle

__all__ = ["SharedBias", "symmetric_sqrt"]


def symmetric_sqrt(C: ArrayLike) -> NDArray[np.float64]:
    """The symmetric positive semi-definite square root of a covariance (negative rounding eigenvalues as 0)."""
    w, V = np.linalg.eigh(np.asarray(C, dtype=float))
    return (V * np.sqrt(np.clip(w, 0.0, None))) @ V.T


@dataclass(frozen=True)
class SharedBias:
    """A pose belief with one systematic-error state per aid (module docstring): ``P`` the covariance of
    ``[x (3), u of each aid in order of first use (3 each)]``, ``mean`` its mean and ``aids`` that order.
    :attr:`pose` and :attr:`cov` are the pose's."""

    P: NDArray[np.float64]
    mean: NDArray[np.float64]
    aids: tuple[Hashable, ...] = field(default=())

    @classmethod
    def start(cls, cov: ArrayLike, pose: ArrayLike = (0.0, 0.0, 0.0)) -> SharedBias:
        """The belief of a pose ``pose`` with covariance ``cov`` and no fix taken yet."""
        return cls(validate_covariance(cov, 3, "cov"), np.array(pose, dtype=float).reshape(3))

    @property
    def cov(self) -> NDArray[np.float64]:
        """The pose's covariance (3, 3)."""
        return self.P[:3, :3]

    @property
    def pose(self) -> NDArray[np.float64]:
        """The pose's mean ``[x, y, theta]``."""
        return self.mean[:3]

    def moved(self, F: ArrayLike, Q: ArrayLike, pose: ArrayLike | None = None) -> SharedBias:
        """After a motion ``x <- F x + q``, ``q ~ N(0, Q)`` that takes the pose's mean to ``pose`` (None: keep it;
        the biases do not move)."""
        F, Q = np.asarray(F, dtype=float), np.asarray(Q, dtype=float)
        P = self.P.copy()
        P[:3, :3] = F @ self.P[:3, :3] @ F.T + Q
        P[:3, 3:] = F @ self.P[:3, 3:]
        P[3:, :3] = P[:3, 3:].T
        mean = self.mean.copy()
        if pose is not None:
            mean[:3] = np.asarray(pose, dtype=float)
        return SharedBias(P, mean, self.aids)

    def fused(self, aid: Hashable, cov_frame: ArrayLike, cov_sys: ArrayLike, z: ArrayLike | None = None) -> SharedBias:
        """After a fix of ``aid`` reporting ``cov_frame + cov_sys`` (module docstring) and, if given, the pose ``z``
        (then the mean is updated too)."""
        R = validate_covariance(cov_frame, 3, "cov_frame")
        B = symmetric_sqrt(validate_covariance(cov_sys, 3, "cov_sys"))
        P, mean, aids = self.P, self.mean, self.aids
        if aid not in aids:  # a new bias state, independent of everything so far
            n = len(P)
            P = np.block([[P, np.zeros((n, 3))], [np.zeros((3, n)), np.eye(3)]])
            mean = np.concatenate([mean, np.zeros(3)])
            aids = (*aids, aid)
        k = 3 + 3 * aids.index(aid)
        H = np.zeros((3, len(P)))
        H[:, :3] = np.eye(3)
        H[:, k : k + 3] = B
        S = H @ P @ H.T + R
        K = np.linalg.solve(S, H @ P).T
        A = np.eye(len(P)) - K @ H
        if z is not None:
            innovation = np.asarray(z, dtype=float) - H @ mean
            innovation[2] = wrap_angle(innovation[2])
            mean = mean + K @ innovation
            mean[2] = wrap_angle(mean[2])
        P = A @ P @ A.T + K @ R @ K.T
        return SharedBias(0.5 * (P + P.T), mean, aids)
