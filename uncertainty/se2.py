"""SE(2) poses ``[x, y, theta]`` and their analytic Jacobians (Smith & Cheeseman 1987).

A pose is a NumPy array whose last axis holds ``[x, y, theta]``: metres and radians, theta counter-clockwise
from +x and wrapped to (-pi, pi]. Every function accepts a single pose of shape ``(3,)`` or a batch of
shape ``(..., 3)``; batches broadcast against each other like NumPy arrays, and Jacobians come back with
shape ``(..., 3, 3)``. Nothing loops over poses in Python, so uncertainty maps can evaluate millions of
poses at once.

The compounding ``a ⊕ b`` is the head-to-tail relation of Smith & Cheeseman (1987). In the paper it turns
the robot pose seen by an overhead camera into global coordinates (eq. 7-8, ``X_R = X_K ⊕ X_R'``) and,
with the robot pose expressed relative to a landmark, gives the global pose from a landmark (eq. 12-13).
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = [
    "compose",
    "compose_jacobians",
    "inverse",
    "inverse_jacobian",
    "relative",
    "relative_jacobians",
    "wrap_angle",
]

_TWO_PI = 2.0 * np.pi


_FEW = 8
"""Arrays of at most this many angles are wrapped by :func:`_wrap_one` (faster than NumPy's calls for them)."""


def _wrap_one(x: float) -> float:
    """:func:`wrap_angle` of one float, in Python's arithmetic (its ``%`` is NumPy's ``mod``)."""
    if -math.pi < x <= math.pi or not math.isfinite(x):
        return x if math.isfinite(x) else math.nan
    w = math.pi - math.fmod(math.pi - x, _TWO_PI) % _TWO_PI
    return w + _TWO_PI if w <= -math.pi else w


def wrap_angle(a: ArrayLike) -> NDArray[np.float64]:
    """Wrap angles (rad) to the half-open interval (-pi, pi], elementwise.

    Angles already inside are returned unchanged (bit for bit); both ``pi`` and ``-pi`` map to ``pi``.
    Non-finite inputs give NaN.
    """
    a = np.asarray(a, dtype=float)
    if a.ndim == 0:  # scalar fast path (the pipelines wrap single headings): same result, no temporaries
        return np.asarray(_wrap_one(float(a)))
    if a.size <= _FEW:  # a few headings (one fix's): the scalar path element by element, same result
        return np.array([_wrap_one(x) for x in a.ravel().tolist()]).reshape(a.shape)
    with np.errstate(invalid="ignore"):
        w = np.pi - np.mod(np.pi - a, _TWO_PI)
    # np.mod may round a tiny negative argument up to exactly 2 pi, which would give -pi.
    w = np.where(w <= -np.pi, w + _TWO_PI, w)
    return np.where((a > -np.pi) & (a <= np.pi), a, w)


def _as_poses(p: ArrayLike, name: str) -> NDArray[np.float64]:
    """Return ``p`` as a float array of poses, or raise ValueError naming the argument."""
    try:
        arr = np.asarray(p, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"argument '{name}' must be a numeric pose array [x, y, theta]") from exc
    if arr.ndim == 0 or arr.shape[-1] != 3:
        raise ValueError(
            f"argument '{name}' must have shape (3,) or (..., 3) holding [x, y, theta], got shape {arr.shape}"
        )
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"argument '{name}' contains non-finite values (NaN or inf)")
    return arr


def _stack_rows(rows: list[list[ArrayLike]], shape: tuple[int, ...]) -> NDArray[np.float64]:
    """Build an array of 3x3 matrices of batch ``shape`` from nested rows of scalars or batch arrays."""
    out = np.empty((*shape, 3, 3))
    for i, row in enumerate(rows):
        for j, value in enumerate(row):
            out[..., i, j] = value
    return out


def compose(a: ArrayLike, b: ArrayLike) -> NDArray[np.float64]:
    """Compound two poses, ``a ⊕ b``: the pose ``b`` given in frame ``a``, expressed in ``a``'s parent frame.

    ``x3 = x1 + x2 cos t1 - y2 sin t1``, ``y3 = y1 + x2 sin t1 + y2 cos t1``, ``t3 = t1 + t2``
    (Smith & Cheeseman 1987; the paper's eq. 7-8 with ``a`` the camera pose ``X_K`` and ``b`` the robot
    pose in camera coordinates ``X_R'``).
    """
    a = _as_poses(a, "a")
    b = _as_poses(b, "b")
    c, s = np.cos(a[..., 2]), np.sin(a[..., 2])
    x = a[..., 0] + c * b[..., 0] - s * b[..., 1]
    y = a[..., 1] + s * b[..., 0] + c * b[..., 1]
    return np.stack([x, y, wrap_angle(a[..., 2] + b[..., 2])], axis=-1)


def inverse(a: ArrayLike) -> NDArray[np.float64]:
    """Invert a pose, ``⊖a = (-x cos t - y sin t, x sin t - y cos t, -t)``, so that ``a ⊕ ⊖a = 0``.

    ``⊖a`` is the pose of the parent frame's origin seen from frame ``a`` (Smith & Cheeseman 1987).
    """
    a = _as_poses(a, "a")
    c, s = np.cos(a[..., 2]), np.sin(a[..., 2])
    x = -a[..., 0] * c - a[..., 1] * s
    y = a[..., 0] * s - a[..., 1] * c
    return np.stack([x, y, wrap_angle(-a[..., 2])], axis=-1)


def relative(a: ArrayLike, b: ArrayLike) -> NDArray[np.float64]:
    """Pose of ``b`` expressed in the frame of ``a``: ``⊖a ⊕ b``, so that ``a ⊕ relative(a, b) = b``.

    Evaluated directly as ``R(t_a)^T (p_b - p_a)`` and ``t_b - t_a`` rather than through ``inverse``.
    """
    a = _as_poses(a, "a")
    b = _as_poses(b, "b")
    c, s = np.cos(a[..., 2]), np.sin(a[..., 2])
    dx, dy = b[..., 0] - a[..., 0], b[..., 1] - a[..., 1]
    return np.stack([c * dx + s * dy, -s * dx + c * dy, wrap_angle(b[..., 2] - a[..., 2])], axis=-1)


def compose_jacobians(a: ArrayLike, b: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Jacobians ``(J1, J2)`` of ``compose(a, b)`` with respect to ``a`` and to ``b``.

    ``J1 = [[1, 0, -(y3 - y1)], [0, 1, x3 - x1], [0, 0, 1]]`` and
    ``J2 = [[c1, -s1, 0], [s1, c1, 0], [0, 0, 1]]`` (Smith & Cheeseman 1987), so that
    ``C3 = J1 C1 J1^T + J2 C2 J2^T`` for independent ``a`` and ``b``; this is the first-order propagation
    through the paper's eq. 7-8. Both have the broadcast batch shape of ``a`` and ``b`` followed by
    ``(3, 3)``.
    """
    a = _as_poses(a, "a")
    b = _as_poses(b, "b")
    shape = np.broadcast_shapes(a.shape[:-1], b.shape[:-1])
    c, s = np.cos(a[..., 2]), np.sin(a[..., 2])
    dx = c * b[..., 0] - s * b[..., 1]
    dy = s * b[..., 0] + c * b[..., 1]
    J1 = _stack_rows([[1.0, 0.0, -dy], [0.0, 1.0, dx], [0.0, 0.0, 1.0]], shape)
    J2 = _stack_rows([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]], shape)
    return J1, J2


def inverse_jacobian(a: ArrayLike) -> NDArray[np.float64]:
    """Jacobian of ``inverse(a)`` with respect to ``a``, shape ``(..., 3, 3)``.

    With ``(x', y', t') = ⊖a``: ``[[-c, -s, y'], [s, -c, -x'], [0, 0, -1]]`` (Smith & Cheeseman 1987).
    """
    a = _as_poses(a, "a")
    inv = inverse(a)
    c, s = np.cos(a[..., 2]), np.sin(a[..., 2])
    return _stack_rows([[-c, -s, inv[..., 1]], [s, -c, -inv[..., 0]], [0.0, 0.0, -1.0]], a.shape[:-1])


def relative_jacobians(a: ArrayLike, b: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Jacobians ``(Ja, Jb)`` of ``relative(a, b) = ⊖a ⊕ b`` with respect to ``a`` and to ``b``.

    With ``(x, y, t) = relative(a, b)``: ``Ja = [[-c, -s, y], [s, -c, -x], [0, 0, -1]]`` and
    ``Jb = [[c, s, 0], [-s, c, 0], [0, 0, 1]]`` where ``c, s`` are the cosine and sine of ``a``'s heading;
    equivalently ``Ja = J1(⊖a, b) inverse_jacobian(a)`` and ``Jb = J2(⊖a, b)``.
    """
    a = _as_poses(a, "a")
    b = _as_poses(b, "b")
    shape = np.broadcast_shapes(a.shape[:-1], b.shape[:-1])
    rel = relative(a, b)
    c, s = np.cos(a[..., 2]), np.sin(a[..., 2])
    Ja = _stack_rows([[-c, -s, rel[..., 1]], [s, -c, -rel[..., 0]], [0.0, 0.0, -1.0]], shape)
    Jb = _stack_rows([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]], shape)
    return Ja, Jb
