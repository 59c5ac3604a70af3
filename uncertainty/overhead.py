"""Overhead-camera measurement equations and their closed-form uncertainty model (paper 2.1 and 3.2).

A robot carries four LEDs at the corners of a rectangle centred on it (:class:`LedLayoutLike`, order
(+x,+y), (+x,-y), (-x,-y), (-x,+y) in the robot frame). A right-angled triangle of three LEDs has its
hypotenuse on a diagonal of the rectangle, end points A and B; the two diagonals are LED 0-2 and LED 1-3.

Frames and equations (pixels are the fish-eye-*corrected* ones, "spherical transformation"):

* image pose (eq. 3-5): ``U_R = [u_r, v_r, vartheta] = [(u_A+u_B)/2, (v_A+v_B)/2, atan2(v_B-v_A, u_B-u_A)]``;
* camera floor pose (eq. 6, with the v axis flipped so that (x', y') is right-handed seen from above, and
  with the known direction ``alpha`` of A->B in the robot frame): ``x' = s (u_r - c_u)``,
  ``y' = -s (v_r - c_v)``, ``theta' = -vartheta - alpha``, ``s = (z_k - h) / focal_c`` metres per corrected
  pixel on the LED plane at height h;
* global pose (eq. 7-8): ``X_R = X_K ⊕ X'_R`` with the camera ``X_K = [x_k, y_k, yaw]``.

Uncertainty (eq. 18-23): each LED has a 2x2 covariance ``C_D`` in corrected pixels² read from the primary
maps at its raw pixel (eq. 18-19); ``C_U = J_A C_DA J_A^T + J_B C_DB J_B^T`` (eq. 20, ``J`` the 3x2
Jacobians of eq. 5 with respect to each LED); ``C' = S C_U S^T`` with ``S = diag(s, -s, -1)`` (eq. 21 as
printed is one-sided, ``S C``, which is neither symmetric nor correctly scaled; see docs/paper-errata.md); and
``C_R = J_K C' J_K^T`` (eq. 22). With four LEDs the two diagonal estimates are independent (disjoint LEDs)
and are fused by the static Kalman filter of eq. 23.

:func:`predict_covariance` evaluates the model for any robot pose before an image is taken, vectorised
over millions of poses (uncertainty maps, bids, the planner). It reads the camera only through the
:class:`CalibratedCamera` protocol, which ``vision.overhead.calibration.OverheadCalibration`` satisfies;
:class:`uncertainty.fast_camera.FastCalibration` is a tabulated twin of that calibration (no Newton iterations,
no binary searches) for the map-sized calls (``OverheadCalibration.fast``). Pure NumPy: nothing here imports
OpenCV, PyBullet, ``vision`` or ``sim``.
"""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from functools import lru_cache
from typing import Any, Protocol, runtime_checkable

import numpy as np
from numpy.typing import ArrayLike, NDArray

from uncertainty.ellipse import area95
from uncertainty.se2 import wrap_angle

__all__ = [
    "DIAGONALS",
    "RADIUS_NORM",
    "REASONS",
    "CalibratedCamera",
    "LedLayoutLike",
    "Prediction",
    "camera_pose",
    "camera_pose_jacobian",
    "chain_estimate",
    "diagonal_alphas",
    "fuse_two",
    "global_pose",
    "global_pose_jacobian",
    "hypotenuse_pose",
    "image_pose",
    "image_pose_jacobians",
    "led_pixels",
    "led_world",
    "parameter_names",
    "predict_covariance",
    "rectify",
    "rectify_jacobian",
    "scale_covariance",
    "tilt_rotation",
    "untilt",
]

DIAGONALS: tuple[tuple[int, int], ...] = ((2, 0), (3, 1))
"""The two diagonals of the LED rectangle as (A, B) LED indices: A = LED 2 (-a,-b) -> B = LED 0 (a,b),
and A = LED 3 (-a,b) -> B = LED 1 (a,-b)."""

REASONS: dict[int, str] = {
    0: "ok",
    1: "outside field of view",
    2: "outside calibrated area",
    3: "fewer than 3 LEDs",
}
"""Codes of :attr:`Prediction.reason`."""

_CM2_PER_M2 = 1e4
_F = NDArray[np.float64]

RADIUS_NORM = 200.0
"""Normalisation of the raw radius (px) in the calibration's parameter vector ``[c_u, c_v, b_1..b_n, x, y, yaw,
tilt_x, tilt_y]``
with ``b_k = a_k RADIUS_NORM^(2k - 1)`` (the odd polynomial theta(r) = sum a_k r^(2k - 1)), so the coefficients
are of comparable size for the fit and its covariance."""


def parameter_names(n_terms: int) -> tuple[str, ...]:
    """Names of the calibration's parameter vector for ``n_terms`` polynomial terms (:data:`RADIUS_NORM`)."""
    return ("c_u", "c_v", *(f"b{2 * k + 1}" for k in range(n_terms)), "x", "y", "yaw", "tilt_x", "tilt_y")


def tilt_rotation(tilt_xy: ArrayLike) -> _F:
    """The rotation matrices (..., 3, 3) of tilt rotation vectors ``(tilt_x, tilt_y, 0)`` (..., 2) (rad, about
    world x and y; Rodrigues): a camera tilted by ``R`` sees along ``R d`` what a vertical one sees along ``d``."""
    t = np.asarray(tilt_xy, dtype=float)
    wx, wy = t[..., 0], t[..., 1]
    angle = np.hypot(wx, wy)
    safe = np.where(angle > 0.0, angle, 1.0)
    kx, ky = wx / safe, wy / safe
    s, c1 = np.sin(angle), 1.0 - np.cos(angle)
    R = np.zeros((*t.shape[:-1], 3, 3))
    R[..., 0, 0] = 1.0 - c1 * ky * ky
    R[..., 1, 1] = 1.0 - c1 * kx * kx
    R[..., 2, 2] = 1.0 - c1 * (kx * kx + ky * ky)
    R[..., 0, 1] = R[..., 1, 0] = c1 * kx * ky
    R[..., 0, 2] = s * ky
    R[..., 2, 0] = -s * ky
    R[..., 1, 2] = -s * kx
    R[..., 2, 1] = s * kx
    return R


@lru_cache(maxsize=64)
def _fixed_tilt_rotation(tilt_x: float, tilt_y: float) -> _F:
    """:func:`tilt_rotation` of one tilt given by two numbers (a calibration's, a difference step's), computed once
    (read-only)."""
    R = tilt_rotation((tilt_x, tilt_y))
    R.flags.writeable = False
    return R


def _rotation(tilt_xy: ArrayLike) -> _F:
    """:func:`tilt_rotation` of ``tilt_xy``, from the cache of :func:`_fixed_tilt_rotation` for a tuple of two
    numbers (the form calibrations hold their tilt in)."""
    if type(tilt_xy) is tuple and len(tilt_xy) == 2:
        return _fixed_tilt_rotation(float(tilt_xy[0]), float(tilt_xy[1]))
    return tilt_rotation(tilt_xy)


def untilt(points: ArrayLike, centre: ArrayLike, tilt_xy: ArrayLike) -> _F:
    """World points (..., 3) as a VERTICAL camera at ``centre`` would have to see them to image them where a
    camera tilted by the rotation vector ``(tilt_x, tilt_y, 0)`` (rad, about world x and y) does: ``c + R^T (p -
    c)``, ``R`` the tilt (:func:`tilt_rotation`). A vertical camera model projecting these gives the tilted
    camera's pixels."""
    p = np.asarray(points, dtype=float)
    if type(tilt_xy) is tuple and len(tilt_xy) == 2:
        if tilt_xy == (0.0, 0.0):
            return p.copy()
        R = _rotation(tilt_xy)
    else:
        t = np.asarray(tilt_xy, dtype=float)
        if not np.any(t):
            return p.copy()
        R = tilt_rotation(t[:2])
    c = np.asarray(centre, dtype=float)
    return c + (p - c) @ R  # row vectors: (R^T d)^T = d^T R


def rectify(
    uv_c: ArrayLike,
    center: ArrayLike,
    focal_c: float | ArrayLike,
    yaw: float | ArrayLike,
    tilt_xy: ArrayLike,
    *,
    inverse: bool = False,
) -> _F:
    """Corrected pixels (..., 2) of the vertical camera model -> those of the camera tilted by ``tilt_xy``
    (rad, :func:`tilt_rotation`): the pinhole image rotated about the optical centre, ``d -> R d`` for the
    ray ``d = (x', y', -1)`` of the camera floor frame turned by ``yaw`` into the world (a homography);
    ``inverse`` undoes it (``d -> R^T d``). With it, corrected pixels are the ideal vertical pinhole image of a
    tilted camera, so eq. 3-8 hold unchanged. ``center`` (..., 2), ``focal_c``, ``yaw`` and ``tilt_xy``
    (..., 2) broadcast with the pixels' leading axes (one camera per row)."""
    q = np.asarray(uv_c, dtype=float)
    c = np.asarray(center, dtype=float)
    f = np.asarray(focal_c, dtype=float)
    R = _rotation(tilt_xy)
    if inverse:
        R = np.swapaxes(R, -1, -2)
    cy, sy = np.cos(yaw), np.sin(yaw)
    xf = (q[..., 0] - c[..., 0]) / f
    yf = -(q[..., 1] - c[..., 1]) / f
    dx, dy = cy * xf - sy * yf, sy * xf + cy * yf
    rx = R[..., 0, 0] * dx + R[..., 0, 1] * dy - R[..., 0, 2]
    ry = R[..., 1, 0] * dx + R[..., 1, 1] * dy - R[..., 1, 2]
    rz = R[..., 2, 0] * dx + R[..., 2, 1] * dy - R[..., 2, 2]
    with np.errstate(invalid="ignore", divide="ignore"):
        ex, ey = rx / -rz, ry / -rz
    out = np.empty(np.broadcast_shapes(q.shape, (*np.shape(ex), 2)))
    out[..., 0] = c[..., 0] + f * (cy * ex + sy * ey)
    out[..., 1] = c[..., 1] - f * (-sy * ex + cy * ey)
    return out


_JACOBIAN_STEP = 1e-3
"""The step h (corrected px) of :func:`rectify_jacobian`'s central differences."""
_JACOBIAN_ENDS = np.array([[1.0, 0.0], [-1.0, -0.0], [0.0, 1.0], [-0.0, -1.0]]) * _JACOBIAN_STEP
"""Its ends: +-h along u, then along v (``q - e`` taken as ``q + (-e)``: the same numbers)."""


def rectify_jacobian(
    uv_c: ArrayLike, center: ArrayLike, focal_c: float | ArrayLike, yaw: float | ArrayLike, tilt_xy: ArrayLike
) -> _F:
    """d :func:`rectify` / d uv_c (..., 2, 2) at corrected pixels (..., 2), by central differences (exact to
    ~1e-9 for the homography), the four ends rectified in one call."""
    q = np.asarray(uv_c, dtype=float)
    ends = rectify(q + _JACOBIAN_ENDS.reshape(4, *(1,) * (q.ndim - 1), 2), center, focal_c, yaw, tilt_xy)
    J = np.empty((*q.shape[:-1], 2, 2))
    for k in range(2):
        J[..., :, k] = (ends[2 * k] - ends[2 * k + 1]) / (2 * _JACOBIAN_STEP)
    return J


# --------------------------------------------------------------------------------------------- protocols
@runtime_checkable
class CalibratedCamera(Protocol):
    """What the uncertainty model reads of a calibrated overhead camera (duck type of
    ``vision.overhead.calibration.OverheadCalibration``; see that module for the frames)."""

    @property
    def center(self) -> tuple[float, float]:
        """Image centre (c_u, c_v), pixels."""
        ...

    @property
    def image_size(self) -> tuple[int, int]:
        """(width, height), pixels."""
        ...

    @property
    def position(self) -> tuple[float, float, float]:
        """Optical centre (x_k, y_k, z_k) in the world, m."""
        ...

    @property
    def yaw(self) -> float:
        """Heading of the image u axis on the floor (theta_k of eq. 7), rad."""
        ...

    def project_world(self, points: NDArray[np.float64]) -> NDArray[np.float64]:
        """World points (..., 3) -> raw pixels (..., 2), NaN outside the image circle."""
        ...

    def correct(self, uv: NDArray[np.float64]) -> NDArray[np.float64]:
        """Raw pixels (..., 2) -> corrected pixels (..., 2) (spherical transformation)."""
        ...

    def primary_cov(self, uv: NDArray[np.float64]) -> NDArray[np.float64]:
        """C_D (eq. 18-19), (..., 2, 2) in corrected pixels², at raw pixels (..., 2)."""
        ...

    def calibrated(self, uv: NDArray[np.float64]) -> NDArray[np.bool_]:
        """True where raw pixels (..., 2) lie inside the calibrated area of the primary maps."""
        ...

    def scale(self, plane_height: float) -> float:
        """Metres per corrected pixel on the plane at ``plane_height`` (eq. 6)."""
        ...


class LedLayoutLike(Protocol):
    """The LED rectangle of a robot (duck type of ``sim.scenario.model.LedLayout``)."""

    @property
    def height(self) -> float:
        """Height of the LED plane above the floor, m."""
        ...

    def positions(self) -> NDArray[np.float64]:
        """LED centres (4, 3) in the robot frame, order (+x,+y), (+x,-y), (-x,-y), (-x,+y)."""
        ...


# --------------------------------------------------------------------------------------------- helpers
def _arr(x: ArrayLike, name: str, last: int | None = None) -> _F:
    """``x`` as a float array, its last axis checked to have length ``last``."""
    try:
        a = np.asarray(x, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be numeric") from exc
    if last is not None and (a.ndim == 0 or a.shape[-1] != last):
        raise ValueError(f"{name} must have shape (..., {last}), got shape {a.shape}")
    return a


def _stack33(rows: list[list[Any]], shape: tuple[int, ...]) -> _F:
    """(..., 3, 3) array from nested rows of scalars or arrays broadcastable to ``shape``."""
    out = np.empty((*shape, len(rows), len(rows[0])))
    for i, row in enumerate(rows):
        for j, value in enumerate(row):
            out[..., i, j] = value
    return out


def _sandwich(J: _F, C: _F) -> _F:
    """Batched ``J C J^T``."""
    return J @ C @ np.swapaxes(J, -1, -2)


def _sym(C: _F) -> _F:
    """Batched ``(C + C^T) / 2``."""
    return 0.5 * (C + np.swapaxes(C, -1, -2))


# --------------------------------------------------------------------------------------------- eq. 3-8
def image_pose(qa: ArrayLike, qb: ArrayLike) -> _F:
    """Robot pose in corrected image coordinates from the hypotenuse end points (eq. 3-5).

    ``U_R = [(u_A + u_B)/2, (v_A + v_B)/2, atan2(v_B - v_A, u_B - u_A)]`` (eq. 3 and eq. 4 with the
    two-argument arctangent, so vartheta is the direction of A->B in (-pi, pi], v pointing down). ``qa``,
    ``qb`` are (..., 2) corrected pixels and broadcast; the result is (..., 3).
    """
    qa = _arr(qa, "qa", 2)
    qb = _arr(qb, "qb", 2)
    mid = 0.5 * (qa + qb)
    d = qb - qa
    return np.concatenate([mid, wrap_angle(np.arctan2(d[..., 1], d[..., 0]))[..., None]], axis=-1)


def image_pose_jacobians(qa: ArrayLike, qb: ArrayLike) -> tuple[_F, _F]:
    """Analytic Jacobians ``(J_A, J_B)`` of :func:`image_pose` with respect to ``U_A`` and ``U_B`` (eq. 20).

    With ``du = u_B - u_A``, ``dv = v_B - v_A``, ``L² = du² + dv²``::

        J_A = [[1/2, 0], [0, 1/2], [ dv/L², -du/L²]]
        J_B = [[1/2, 0], [0, 1/2], [-dv/L²,  du/L²]]

    each (..., 3, 2). (Eq. 20 writes ``J_U = d f_uv / d U_R``; the derivative is with respect to the diode
    coordinates U_A, U_B, hence 3x2.) Coincident points give non-finite entries.
    """
    qa = _arr(qa, "qa", 2)
    qb = _arr(qb, "qb", 2)
    d = qb - qa
    du, dv = d[..., 0], d[..., 1]
    with np.errstate(divide="ignore", invalid="ignore"):
        g0 = dv / (du * du + dv * dv)
        g1 = -du / (du * du + dv * dv)
    shape = d.shape[:-1]
    J_A = _stack33([[0.5, 0.0], [0.0, 0.5], [g0, g1]], shape)
    J_B = _stack33([[0.5, 0.0], [0.0, 0.5], [-g0, -g1]], shape)
    return J_A, J_B


def camera_pose(U_R: ArrayLike, center: ArrayLike, s: ArrayLike, alpha: ArrayLike) -> _F:
    """Robot pose in camera floor coordinates from the image pose (eq. 6 with the v flip and alpha).

    ``x' = s (u_r - c_u)``, ``y' = -s (v_r - c_v)``, ``theta' = wrap(-vartheta - alpha)``: the image v axis
    points to -y', so the A->B direction has the angle -vartheta on the floor, and A->B makes the angle
    ``alpha`` with the robot's x axis. ``s`` is metres per corrected pixel at the LED plane
    (``calib.scale(h)``; eq. 6's w / w'). ``center`` (2,) or (..., 2); ``s`` and ``alpha`` scalars or arrays.
    """
    U_R = _arr(U_R, "U_R", 3)
    c = _arr(center, "center", 2)
    s = _arr(s, "s")
    alpha = _arr(alpha, "alpha")
    x = s * (U_R[..., 0] - c[..., 0])
    y = -s * (U_R[..., 1] - c[..., 1])
    t = wrap_angle(-U_R[..., 2] - alpha)
    out = np.empty((*np.broadcast(x, y, t).shape, 3))
    out[..., 0], out[..., 1], out[..., 2] = x, y, t
    return out


def camera_pose_jacobian(s: ArrayLike) -> _F:
    """The constant Jacobian of :func:`camera_pose`: ``S = diag(s, -s, -1)``, shape (..., 3, 3) (eq. 21)."""
    s = _arr(s, "s")
    return _stack33([[s, 0.0, 0.0], [0.0, -s, 0.0], [0.0, 0.0, -1.0]], s.shape)


def scale_covariance(C_UR: ArrayLike, s: ArrayLike) -> _F:
    """Covariance in camera floor coordinates, ``C'_R = S C_UR S^T`` with ``S = diag(s, -s, -1)`` (eq. 21).

    Eq. 21 as printed multiplies on one side only (``S C``), which is not symmetric and scales variances by
    s instead of s²; the exact (linear) propagation through eq. 6 is the two-sided product. Entrywise it is
    ``C'_ij = S_i S_j C_ij``: variances scale by s², and the u-v and u-theta cross terms change sign with the
    flips of v and of the heading. ``C_UR`` is (..., 3, 3), ``s`` a scalar or (...) array.
    """
    C = _arr(C_UR, "C_UR")
    if C.ndim < 2 or C.shape[-2:] != (3, 3):
        raise ValueError(f"C_UR must have shape (..., 3, 3), got shape {C.shape}")
    s = _arr(s, "s")
    sv = np.empty((*s.shape, 3))
    sv[..., 0], sv[..., 1], sv[..., 2] = s, -s, -1.0
    return C * sv[..., :, None] * sv[..., None, :]


def global_pose(X_K: ArrayLike, X_Rp: ArrayLike) -> _F:
    """Global robot pose from the camera pose ``X_K = [x_k, y_k, yaw]`` and ``X'_R`` (eq. 7-8).

    ``x = x_k + x' cos yaw - y' sin yaw``, ``y = y_k + x' sin yaw + y' cos yaw``, ``theta = wrap(yaw + theta')``.
    Both arguments (..., 3) and broadcast. Unlike ``uncertainty.se2.compose`` it does not reject NaN, so
    masked map cells pass through.
    """
    K = _arr(X_K, "X_K", 3)
    P = _arr(X_Rp, "X_Rp", 3)
    c, s = np.cos(K[..., 2]), np.sin(K[..., 2])
    x = K[..., 0] + c * P[..., 0] - s * P[..., 1]
    y = K[..., 1] + s * P[..., 0] + c * P[..., 1]
    return np.stack([x, y, wrap_angle(K[..., 2] + P[..., 2])], axis=-1)


def global_pose_jacobian(X_K: ArrayLike, X_Rp: ArrayLike | None = None) -> _F:
    """``J_K = d f_kx / d X'_R`` of eq. 7-8 (eq. 22): ``[[cos yaw, -sin yaw, 0], [sin yaw, cos yaw, 0], [0, 0, 1]]``.

    It does not depend on ``X'_R`` (eq. 7 is linear in it); ``X_Rp``, if given, only broadcasts the batch
    shape. Shape (..., 3, 3).
    """
    K = _arr(X_K, "X_K", 3)
    shape = K.shape[:-1]
    if X_Rp is not None:
        shape = np.broadcast_shapes(shape, _arr(X_Rp, "X_Rp", 3).shape[:-1])
    c, s = np.cos(K[..., 2]), np.sin(K[..., 2])
    return _stack33([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]], shape)


def hypotenuse_pose(
    qa: ArrayLike,
    qb: ArrayLike,
    C_DA: ArrayLike,
    C_DB: ArrayLike,
    center: ArrayLike,
    s: ArrayLike,
    alpha: ArrayLike,
    X_K: ArrayLike,
) -> tuple[_F, _F]:
    """Global robot pose and its covariance from one hypotenuse A-B (eq. 3-8 and 20-22).

    ``qa``, ``qb``: corrected pixels (..., 2); ``C_DA``, ``C_DB``: their covariances (..., 2, 2) in corrected
    pixels² (eq. 18-19); ``center`` the image centre, ``s`` metres per corrected pixel at the LED plane,
    ``alpha`` the direction of A->B in the robot frame (rad), ``X_K = [x_k, y_k, yaw]`` the camera, taken as
    exactly known (as in the paper). Returns ``X_R`` (..., 3) and
    ``C_R = J_K S (J_A C_DA J_A^T + J_B C_DB J_B^T) S^T J_K^T`` (..., 3, 3).
    """
    C_DA = _arr(C_DA, "C_DA")
    C_DB = _arr(C_DB, "C_DB")
    for name, C in (("C_DA", C_DA), ("C_DB", C_DB)):
        if C.ndim < 2 or C.shape[-2:] != (2, 2):
            raise ValueError(f"{name} must have shape (..., 2, 2), got shape {C.shape}")
    U_R = image_pose(qa, qb)
    J_A, J_B = image_pose_jacobians(qa, qb)
    C_U = _sandwich(J_A, C_DA) + _sandwich(J_B, C_DB)  # eq. 20
    X_Rp = camera_pose(U_R, center, s, alpha)  # eq. 6
    C_Rp = scale_covariance(C_U, s)  # eq. 21, two-sided
    X_R = global_pose(X_K, X_Rp)  # eq. 7-8
    J_K = global_pose_jacobian(X_K, X_Rp)
    return X_R, _sym(_sandwich(J_K, C_Rp))  # eq. 22


_I3 = np.eye(3)
_I3.flags.writeable = False


def fuse_two(x1: ArrayLike, C1: ArrayLike, x2: ArrayLike, C2: ArrayLike) -> tuple[_F, _F]:
    """Static Kalman fusion of two independent estimates of one pose (eq. 23), vectorised.

    ``K = C1 (C1 + C2)^-1``, ``x = x1 + K wrap(x2 - x1)`` (the paper's ``x1 - K (x1 - x2)`` with the heading
    difference wrapped to (-pi, pi]; the fused heading is wrapped too) and ``C = (I - K) C1``, evaluated in
    the Joseph form ``(I - K) C1 (I - K)^T + K C2 K^T`` and symmetrised, as
    ``uncertainty.gaussian.PoseEstimate.merge``. Shapes (..., 3) and (..., 3, 3), broadcasting. A singular
    ``C1 + C2`` raises ``numpy.linalg.LinAlgError``.
    """
    x1 = _arr(x1, "x1", 3)
    x2 = _arr(x2, "x2", 3)
    C1 = _arr(C1, "C1")
    C2 = _arr(C2, "C2")
    S = C1 + C2
    K = np.swapaxes(np.linalg.solve(S, C1), -1, -2)  # C1 S^-1 = (S^-1 C1)^T, both symmetric
    e = x2 - x1
    e[..., 2] = wrap_angle(e[..., 2])
    x = x1 + (K @ e[..., None])[..., 0]
    x[..., 2] = wrap_angle(x[..., 2])
    I_K = _I3 - K
    C = _sandwich(I_K, C1) + _sandwich(K, C2 if C2.shape == K.shape else np.broadcast_to(C2, K.shape))
    return x, _sym(C)


def diagonal_alphas(positions: ArrayLike) -> _F:
    """Direction (rad, robot frame) of A->B for each diagonal of :data:`DIAGONALS`, from LED positions (4, ≥2).

    For the rectangle (length 2a, width 2b): ``atan2(2b, 2a)`` for LED 2 -> 0 and ``atan2(-2b, 2a)`` for
    LED 3 -> 1.
    """
    P = _arr(positions, "positions")
    if P.ndim != 2 or P.shape[0] != 4 or P.shape[1] < 2:
        raise ValueError(f"LED positions must have shape (4, 2) or (4, 3), got shape {P.shape}")
    return np.array([math.atan2(P[b, 1] - P[a, 1], P[b, 0] - P[a, 0]) for a, b in DIAGONALS])


# --------------------------------------------------------------------------------------------- prediction
@dataclass(frozen=True, eq=False)
class Prediction:
    """The predicted overhead-camera measurement of N robot poses (see :func:`predict_covariance`).

    ``mean`` (N, 3) the pose the model would report (equal to the input pose when the calibration is exact),
    ``cov`` (N, 3, 3) its covariance (eq. 20-23), both NaN where not ``valid``; ``n_diagonals`` (N,) 0, 1
    or 2 hypotenuses used; ``n_leds`` (N,) usable LEDs; ``reason`` (N,) codes of :data:`REASONS`;
    ``area95_cm2`` (N,) 95 % ellipse area of the position (eq. 15-17), NaN where not valid.
    """

    mean: _F
    cov: _F
    valid: NDArray[np.bool_]
    n_diagonals: NDArray[np.int8]
    n_leds: NDArray[np.int8]
    reason: NDArray[np.int8]
    area95_cm2: _F

    def __len__(self) -> int:
        return int(self.valid.shape[0])

    def reason_text(self, i: int) -> str:
        """The reason of pose ``i`` in words."""
        return REASONS[int(self.reason[i])]


def led_world(poses: _F, P: _F) -> _F:
    """World positions (n, 4, 3) of the LEDs (robot-frame ``P`` (4, 3)) of robot poses (n, 3)."""
    c = np.cos(poses[:, 2])
    s = np.sin(poses[:, 2])
    out = np.empty((poses.shape[0], P.shape[0], 3))
    for i in range(P.shape[0]):
        out[:, i, 0] = poses[:, 0] + c * P[i, 0] - s * P[i, 1]
        out[:, i, 1] = poses[:, 1] + s * P[i, 0] + c * P[i, 1]
    out[:, :, 2] = P[:, 2]
    return out


def _at_least_3(m: NDArray[np.bool_]) -> NDArray[np.bool_]:
    """True where at least 3 of the 4 columns of ``m`` (n, 4) are True: a full diagonal plus one more."""
    m0, m1, m2, m3 = m[:, 0], m[:, 1], m[:, 2], m[:, 3]
    return (m0 & m2 & (m1 | m3)) | (m1 & m3 & (m0 | m2))


def _diagonal(
    uvc: _F, CD: _F, a: int, b: int, s: float | _F, cu: float | _F, cv: float | _F, alpha: float
) -> tuple[_F, ...]:
    """Closed form of eq. 3-6 and 20-21 for hypotenuse A=a, B=b of every pose: camera floor mean
    (x', y', theta' unwrapped) and the 6 entries (00, 01, 02, 11, 12, 22) of ``C' = S C_U S^T``.

    ``C_U[:2, :2] = (C_A + C_B) / 4``, ``C_U[:2, 2] = (C_A - C_B) g / 2``, ``C_U[2, 2] = g^T (C_A + C_B) g``
    with ``g = (dv, -du) / L²`` (the vartheta row of J_A), which is ``J_A C_A J_A^T + J_B C_B J_B^T``
    written out.
    """
    uA, vA, uB, vB = uvc[:, a, 0], uvc[:, a, 1], uvc[:, b, 0], uvc[:, b, 1]
    du = uB - uA
    dv = vB - vA
    inv_l2 = 1.0 / (du * du + dv * dv)
    g0 = dv * inv_l2
    g1 = -du * inv_l2
    pA, qA, rA = CD[:, a, 0, 0], CD[:, a, 0, 1], CD[:, a, 1, 1]
    pB, qB, rB = CD[:, b, 0, 0], CD[:, b, 0, 1], CD[:, b, 1, 1]
    sp, sq, sr = pA + pB, qA + qB, rA + rB
    dp, dq, dr = pA - pB, qA - qB, rA - rB
    s2q = 0.25 * s * s
    c00 = s2q * sp
    c01 = -s2q * sq
    c11 = s2q * sr
    c02 = (-0.5 * s) * (dp * g0 + dq * g1)
    c12 = (0.5 * s) * (dq * g0 + dr * g1)
    c22 = sp * g0 * g0 + 2.0 * sq * g0 * g1 + sr * g1 * g1
    x = (0.5 * s) * (uA + uB - 2.0 * cu)
    y = (-0.5 * s) * (vA + vB - 2.0 * cv)
    t = -np.arctan2(dv, du) - alpha  # not wrapped here: the global heading is
    return x, y, t, c00, c01, c02, c11, c12, c22


def _fuse6(m1: tuple[_F, ...], m2: tuple[_F, ...]) -> tuple[_F, ...]:
    """Eq. 23 written out for batches of symmetric 3x3 covariances given by their 6 upper entries.

    ``K = C1 (C1 + C2)^-1`` by the adjugate, ``x = x1 + K wrap(x2 - x1)``, ``C = K C2`` (which equals
    ``(I - K) C1`` and is symmetric; no cancellation), upper triangle mirrored.
    """
    x1, y1, t1, a00, a01, a02, a11, a12, a22 = m1
    x2, y2, t2, b00, b01, b02, b11, b12, b22 = m2
    s00, s01, s02, s11, s12, s22 = a00 + b00, a01 + b01, a02 + b02, a11 + b11, a12 + b12, a22 + b22
    m00 = s11 * s22 - s12 * s12
    m01 = s02 * s12 - s01 * s22
    m02 = s01 * s12 - s02 * s11
    m11 = s00 * s22 - s02 * s02
    m12 = s01 * s02 - s00 * s12
    m22 = s00 * s11 - s01 * s01
    inv_det = 1.0 / (s00 * m00 + s01 * m01 + s02 * m02)
    m00, m01, m02, m11, m12, m22 = (m * inv_det for m in (m00, m01, m02, m11, m12, m22))
    # K = C1 M (row i: C1 row i times M)
    k00 = a00 * m00 + a01 * m01 + a02 * m02
    k01 = a00 * m01 + a01 * m11 + a02 * m12
    k02 = a00 * m02 + a01 * m12 + a02 * m22
    k10 = a01 * m00 + a11 * m01 + a12 * m02
    k11 = a01 * m01 + a11 * m11 + a12 * m12
    k12 = a01 * m02 + a11 * m12 + a12 * m22
    k20 = a02 * m00 + a12 * m01 + a22 * m02
    k21 = a02 * m01 + a12 * m11 + a22 * m12
    k22 = a02 * m02 + a12 * m12 + a22 * m22
    ex, ey, et = x2 - x1, y2 - y1, wrap_angle(t2 - t1)
    x = x1 + k00 * ex + k01 * ey + k02 * et
    y = y1 + k10 * ex + k11 * ey + k12 * et
    t = t1 + k20 * ex + k21 * ey + k22 * et  # wrapped with the global heading
    c00 = k00 * b00 + k01 * b01 + k02 * b02
    c01 = k00 * b01 + k01 * b11 + k02 * b12
    c02 = k00 * b02 + k01 * b12 + k02 * b22
    c11 = k10 * b01 + k11 * b11 + k12 * b12
    c12 = k10 * b02 + k11 * b12 + k12 * b22
    c22 = k20 * b02 + k21 * b12 + k22 * b22
    return x, y, t, c00, c01, c02, c11, c12, c22


def led_pixels(
    calib: CalibratedCamera, poses: _F, P: _F, visible: NDArray[np.bool_]
) -> tuple[_F, NDArray[np.bool_], NDArray[np.bool_], NDArray[np.int8]]:
    """Raw pixels (n, 4, 2) of the LEDs (robot-frame ``P`` (4, 3)) of robot ``poses`` (n, 3) through ``calib``
    (the image centre where not in the image), which are ``usable`` (n, 4) (visible, in the image and the
    calibrated area), which poses are ``valid`` (n,) (at least 3 usable: a full diagonal and one more), and
    the ``reason`` codes (:data:`REASONS`)."""
    n = poses.shape[0]
    cu, cv = (float(v) for v in calib.center)
    width, height = calib.image_size
    raw = np.asarray(calib.project_world(led_world(poses, P)), dtype=float)  # (n, 4, 2), NaN off the circle
    ru, rv = raw[..., 0], raw[..., 1]
    with np.errstate(invalid="ignore"):
        in_fov = (ru >= -0.5) & (ru <= width - 0.5) & (rv >= -0.5) & (rv <= height - 0.5)  # False for NaN
    if not in_fov.all():
        raw = np.where(in_fov[..., None], raw, np.array([cu, cv]))
    in_cal = in_fov & np.asarray(calib.calibrated(raw), dtype=bool)
    usable = in_cal & visible
    valid = _at_least_3(usable)
    reason = np.zeros(n, dtype=np.int8)
    if not valid.all():
        reason[~valid] = 3
        reason[~valid & ~_at_least_3(in_cal)] = 2
        reason[~valid & ~_at_least_3(in_fov)] = 1
    return raw, usable, valid, reason


def chain_estimate(
    uvc: _F,
    CD: _F,
    usable: NDArray[np.bool_],
    valid: NDArray[np.bool_],
    s: float | _F,
    center: ArrayLike,
    alphas: _F,
    position: Sequence[float | _F],
    yaw: float | _F,
) -> tuple[_F, _F, NDArray[np.bool_], NDArray[np.bool_]]:
    """The pose estimate and its covariance from corrected LED pixels ``uvc`` (n, 4, 2) with covariances ``CD``
    (n, 4, 2, 2) (eq. 3-8, 20-22 per usable diagonal, eq. 23 for both), vectorised: returns ``mean`` (n, 3),
    ``cov`` (n, 3, 3) (not masked: garbage where not ``valid``) and which diagonals were used (n,), (n,).
    ``s`` metres per corrected pixel at the LED plane, ``center`` the image centre (2,), ``alphas`` the diagonals'
    directions in the robot frame, ``position``/``yaw`` the camera (eq. 7); ``s``, ``center`` (n, 2), the
    position's x, y and ``yaw`` may also be given per row (n,), for rows seen by different calibrations."""
    n = uvc.shape[0]
    c = np.asarray(center, dtype=float)
    cu, cv = c[..., 0], c[..., 1]
    (a0, b0), (a1, b1) = DIAGONALS
    d0 = usable[:, a0] & usable[:, b0] & valid
    d1 = usable[:, a1] & usable[:, b1] & valid
    both = d0 & d1
    with np.errstate(divide="ignore", invalid="ignore"):
        m0 = _diagonal(uvc, CD, a0, b0, s, cu, cv, float(alphas[0]))
        m1 = _diagonal(uvc, CD, a1, b1, s, cu, cv, float(alphas[1]))
        if both.all():
            res = _fuse6(m0, m1)
        else:
            mf = _fuse6(m0, m1)
            res = tuple(np.where(both, f, np.where(d0, a, b)) for f, a, b in zip(mf, m0, m1, strict=True))
    xp, yp, tp, c00, c01, c02, c11, c12, c22 = res
    # eq. 7-8 and 22: J_K is the same rotation for every pose and both diagonals.
    xk, yk = np.asarray(position[0], dtype=float), np.asarray(position[1], dtype=float)
    cy, sy = np.cos(yaw), np.sin(yaw)
    mean = np.empty((n, 3))
    mean[:, 0] = xk + cy * xp - sy * yp
    mean[:, 1] = yk + sy * xp + cy * yp
    mean[:, 2] = wrap_angle(yaw + tp)
    cov = np.empty((n, 9))
    cov[:, 0] = cy * cy * c00 - 2.0 * cy * sy * c01 + sy * sy * c11
    cov[:, 4] = sy * sy * c00 + 2.0 * cy * sy * c01 + cy * cy * c11
    cov[:, 1] = cy * sy * (c00 - c11) + (cy * cy - sy * sy) * c01
    cov[:, 3] = cov[:, 1]
    cov[:, 2] = cov[:, 6] = cy * c02 - sy * c12
    cov[:, 5] = cov[:, 7] = sy * c02 + cy * c12
    cov[:, 8] = c22
    return mean, cov.reshape(n, 3, 3), d0, d1


def _predict_chunk(
    calib: CalibratedCamera,
    poses: _F,
    P: _F,
    s: float,
    alphas: _F,
    visible: NDArray[np.bool_],
    out: dict[str, np.ndarray],
    sl: slice,
) -> None:
    """Evaluate the model for ``poses`` and write the results into ``out[...][sl]``."""
    raw, usable, valid, reason = led_pixels(calib, poses, P, visible)
    uvc = np.asarray(calib.correct(raw), dtype=float)
    CD = np.asarray(calib.primary_cov(raw), dtype=float)
    mean, cov, d0, d1 = chain_estimate(
        uvc, CD, usable, valid, s, calib.center, alphas, calib.position, float(calib.yaw)
    )
    out["mean"][sl] = mean
    out["cov"][sl] = cov
    mean, cov = out["mean"][sl], out["cov"][sl].reshape(-1, 9)
    area = out["area95_cm2"][sl]
    if valid.all():
        area[:] = area95(out["cov"][sl]) * _CM2_PER_M2
    else:
        mean[~valid] = np.nan
        cov[~valid] = np.nan
        area[:] = np.nan
        area[valid] = area95(out["cov"][sl][valid]) * _CM2_PER_M2
    out["valid"][sl] = valid
    out["n_diagonals"][sl] = d0.view(np.int8) + d1.view(np.int8)
    u8 = usable.view(np.int8)
    out["n_leds"][sl] = u8[:, 0] + u8[:, 1] + u8[:, 2] + u8[:, 3]
    out["reason"][sl] = reason


def predict_covariance(
    calib: CalibratedCamera,
    poses: ArrayLike,
    leds: LedLayoutLike,
    visible: ArrayLike | None = None,
    *,
    chunk: int = 8192,
    workers: int | None = None,
) -> Prediction:
    """Predict the overhead-camera pose measurement and its covariance for N robot poses, before any image.

    For each pose: LED world positions -> raw pixels (``calib.project_world``) -> corrected pixels
    (``calib.correct``, the spherical transformation) -> ``C_D`` per LED at its raw pixel
    (``calib.primary_cov``, eq. 18-19) -> for each diagonal whose two LEDs are usable, eq. 3-8 and 20-22
    (:func:`hypotenuse_pose`, written out) -> with both diagonals the fusion of eq. 23 (:func:`fuse_two`),
    with one that one. The covariance model needs only which LEDs form the hypotenuse: three usable LEDs
    contain exactly one diagonal (the triangle's hypotenuse), four contain both.

    A LED is usable when it is ``visible`` (default: all), its raw pixel is inside the image circle and the
    image rectangle, and inside the calibrated area of the maps (``calib.calibrated``). A pose is valid with
    at least 3 usable LEDs (the pipeline's minimal pattern). Otherwise ``reason`` is 1 when fewer than 3 of
    its LEDs fall in the field of view, else 2 when fewer than 3 of those are in the calibrated area, else
    3 (fewer than 3 usable LEDs, e.g. occluded).

    ``poses`` (N, 3) world ``[x, y, theta]``; ``leds`` the robot's LED layout (its diagonals' mid-points
    must be the robot centre, eq. 3); ``visible`` (N, 4) bool, or anything broadcastable to it. The poses
    are evaluated in chunks of ``chunk`` (small enough to stay in cache), on ``workers`` threads (default
    1: on a busy two-core machine a second thread gains little or loses); ``calib`` must be thread-safe for
    ``workers > 1`` (``OverheadCalibration`` and its tabulated twin are). For maps of >= 1e6 poses give an
    ``OverheadCalibration``'s ``fast`` twin (:class:`uncertainty.fast_camera.FastCalibration`: no Newton
    iterations nor binary searches per LED).

    Returns a :class:`Prediction`.
    """
    poses = _arr(poses, "poses")
    if poses.ndim != 2 or poses.shape[1] != 3:
        raise ValueError(f"poses must have shape (N, 3) holding [x, y, theta], got shape {poses.shape}")
    if not np.all(np.isfinite(poses)):
        raise ValueError("poses contain non-finite values")
    n = poses.shape[0]
    P = _arr(leds.positions(), "leds.positions()")
    if P.shape != (4, 3):
        raise ValueError(f"leds.positions() must have shape (4, 3), got shape {P.shape}")
    for a, b in DIAGONALS:
        if np.hypot(*(P[a, :2] + P[b, :2])) > 1e-9:
            raise ValueError(f"LEDs {a} and {b} are not symmetric about the robot centre (eq. 3 needs it)")
    if visible is None:
        vis = np.ones((n, 4), dtype=bool)
    else:
        try:
            vis = np.broadcast_to(np.asarray(visible, dtype=bool), (n, 4))
        except ValueError as exc:
            raise ValueError(f"visible must broadcast to ({n}, 4), got shape {np.shape(visible)}") from exc
    if chunk < 1:
        raise ValueError(f"chunk must be a positive number of poses, got {chunk}")
    s = float(calib.scale(float(leds.height)))
    alphas = diagonal_alphas(P)
    out: dict[str, np.ndarray] = {
        "mean": np.empty((n, 3)),
        "cov": np.empty((n, 3, 3)),
        "valid": np.empty(n, dtype=bool),
        "n_diagonals": np.empty(n, dtype=np.int8),
        "n_leds": np.empty(n, dtype=np.int8),
        "reason": np.empty(n, dtype=np.int8),
        "area95_cm2": np.empty(n),
    }
    slices = [slice(i, min(i + chunk, n)) for i in range(0, n, chunk)]

    def run(sl: slice) -> None:
        _predict_chunk(calib, poses[sl], P, s, alphas, vis[sl], out, sl)

    nworkers = 1 if workers is None else max(1, min(int(workers), os.cpu_count() or 1))
    if nworkers <= 1 or len(slices) <= 1:
        for sl in slices:
            run(sl)
    else:
        with ThreadPoolExecutor(max_workers=nworkers) as pool:
            list(pool.map(run, slices))
    return Prediction(**out)
