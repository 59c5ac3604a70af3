"""Measurement equations and uncertainty model of the on-board camera with A4 landmarks (paper 2.2, 3.3).

Geometry (derived here; the paper gives only the results, two of them with errata)
----------------------------------------------------------------------------------
Camera frame: x right (image right), y down, z along the optical axis (OpenCV). The optical axis is
horizontal and the camera has no roll (the paper's assumption); its height relative to the landmark
centre does not matter (see below). The landmark's measured rectangle is the INNER frame (the green field
bounded by the frame's inner edges, ``vision.landmark.layout.LandmarkLayout.inner_frame_size``): half-width
``w`` and half-height ``v_l``. Its left and right vertical edges (as seen from the front, upright) stand at
``C - w r`` and ``C + w r``, where ``C`` is the landmark centre and ``r = (-sin theta_l, cos theta_l)`` the
landmark's rightward axis for a viewer in front (``theta_l`` = heading of the outward normal).

A vertical edge i at camera coordinates ``(X_i, Z_i)`` (horizontal plane), ``Y`` in ``[h - v_l, h + v_l]``
(``h`` = camera height above the landmark centre, y down), projects to a vertical image segment at
``x_i = lambda X_i / Z_i`` with half-length ``y_i = lambda v_l / Z_i``; the segment's centre is the image of
the edge's centre (a segment parallel to the image plane is imaged affinely). Both are independent of ``h``,
so the equations below are exact at any camera height as long as the axis is horizontal. Inverting::

    Z_i = lambda v_l / y_i,   X_i = x_i v_l / y_i,
    X_c = (X_1 + X_2) / 2 = v_l (x1 y2 + x2 y1) / (2 y1 y2),   Z_c = lambda v_l (y1 + y2) / (2 y1 y2).

- ``l = hypot(X_c, Z_c)`` is exactly the printed eq. 9, ``v_l sqrt(lambda^2 + xb^2) / (2 y1 y2 / (y1 + y2))``
  with ``xb = (x1 y2 + x2 y1) / (y1 + y2) = lambda X_c / Z_c``, PROVIDED ``v_l`` is the half-length of the
  vertical (inner) frame edge. The paper's text calls ``v_l`` "the half-width of the landmark frame": with
  the half-width, ``l`` comes out scaled by ``w / v_l`` (erratum, docs/paper-errata.md).
- ``phi1 = -arctan(xb / lambda) = -atan2(X_c, Z_c)`` (eq. 9, second line): the bearing of the landmark
  centre off the optical axis, POSITIVE COUNTER-CLOCKWISE seen from above (landmark centre left of the
  image centre, ``x < 0``, gives ``phi1 > 0``). The world direction camera -> landmark centre is
  ``psi + phi1``, ``psi`` the camera's facing (heading of its optical axis).
- ``phi2 = atan2(lambda (y1 - y2), x2 y1 - x1 y2) = atan2(Z_2 - Z_1, X_2 - X_1)`` (eq. 10; the printed
  ``arctan`` of the ratio equals this whenever ``x2 y1 > x1 y2``, i.e. the landmark is seen from its front
  with ``|phi2| < 90 deg``; atan2 keeps the quadrant beyond). It is the angle from the image x axis to the
  landmark's rightward axis, positive counter-clockwise seen from above: the yaw of the landmark plane
  relative to the image plane, 0 when the camera looks straight against the normal, positive when the
  right edge is farther (shorter, ``y2 < y1``). The camera's facing is ``psi = theta_l + pi - phi2``.

Robot pose (eq. 12-13, corrected and with the camera mount)
-----------------------------------------------------------
The direction landmark centre -> camera is ``psi + phi1 + pi = theta_l + phi1 - phi2``, so the camera sits at
``C + l (cos(theta_l + phi1 - phi2), sin(theta_l + phi1 - phi2))``. The printed eq. 13 uses
``theta_l + phi2 - phi1`` in x and ``theta_l + phi1 - phi2`` in y: the y line is right, the x line is not
(they agree only when ``sin(theta_l) sin(phi1 - phi2) = 0``, e.g. landmarks whose normal is along +-x, or a
camera on the landmark's normal). With eq. 10's signs as printed (and ``x`` to the right) the common angle is
``phi1 - phi2`` (docs/paper-errata.md), checked by the round trip in the tests. The printed
heading ``theta_l - phi2`` also lacks the ``pi`` (the camera looks against the normal) and the mount.
With the camera mounted at ``(m_x, m_y)`` in the robot frame, facing ``m_yaw`` relative to the robot heading
(``X_R = X_C ⊕ ⊖mount``)::

    theta_r = theta_l + pi - phi2 - m_yaw
    x_r = x_l + l cos(theta_l + phi1 - phi2) - m_x cos(theta_r) + m_y sin(theta_r)
    y_r = y_l + l sin(theta_l + phi1 - phi2) - m_x sin(theta_r) - m_y cos(theta_r)

Uncertainty (eq. 24-29): ``C_P`` diagonal from the CCD pixel size, ``C_L = J_P C_P J_P^T`` and
``C_R = J_L C_L J_L^T`` with the analytic Jacobians here. :func:`predict_covariance` evaluates the whole chain
from a robot pose before any image is taken, vectorised for uncertainty maps (paper Fig. 8).

How far the first order holds (measured, tests/test_landmark_model.py): ``phi2`` comes from the depth
difference of two edges ``2 w`` = 154 mm apart, so ``sigma_phi2`` grows like ``l^2`` (with the paper's 1 px:
about 8 deg at 1 m and 33 deg at 2 m head-on), and the position error ``~ l sigma_phi2`` across the ray is
almost fully correlated with the heading error. The second-order terms then fill the thin (radial)
direction: against a Monte Carlo of the exact equations the 95 % area is about 6 % larger than the
first-order one at 0.7 m and more than 2x larger at 1.5 m with 1 px (with 0.25 px, within 2 % at 0.7 m).
The heading standard deviation stays first-order right much farther. Validation campaigns should expect
this; it is a property of the paper's measurement vector, not of the propagation.

Units: SI inside (metres on the CCD, relative to the principal point); the paper's millimetres appear only
at the edges. Nothing here imports OpenCV, PyBullet, ``vision`` or ``sim``: plain numbers in.
"""

from __future__ import annotations

import math
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from uncertainty.ellipse import chi2_quantile_2dof
from uncertainty.onboard_camera import NO_MOUNT, CameraMount, PinholeCamera
from uncertainty.se2 import wrap_angle

__all__ = [
    "REASONS",
    "REASON_BEHIND",
    "REASON_OK",
    "REASON_OUTSIDE_IMAGE",
    "REASON_TOO_OBLIQUE",
    "REASON_TOO_SMALL",
    "Prediction",
    "facing_heading",
    "landmark_covariance",
    "landmark_vector",
    "landmark_vector_jacobian",
    "landmark_vector_of_pose",
    "measurement_from_corners",
    "mirror_pose",
    "predict_corners",
    "predict_covariance",
    "predict_measurement",
    "primary_covariance",
    "robot_pose",
    "robot_pose_jacobian",
]

REASON_OK = 0
REASON_BEHIND = 1
REASON_OUTSIDE_IMAGE = 2
REASON_TOO_OBLIQUE = 3
REASON_TOO_SMALL = 4
REASONS = {
    REASON_OK: "ok",
    REASON_BEHIND: "behind the landmark or landmark behind the camera",
    REASON_OUTSIDE_IMAGE: "a corner of the inner frame is outside the image",
    REASON_TOO_OBLIQUE: "too oblique",
    REASON_TOO_SMALL: "too small in the image",
}

_K95 = chi2_quantile_2dof(0.95)
_CM2_PER_M2 = 1e4


def _as_last(a: ArrayLike, n: int, name: str) -> NDArray[np.float64]:
    arr = np.asarray(a, dtype=float)
    if arr.ndim == 0 or arr.shape[-1] != n:
        raise ValueError(f"{name} must have shape ({n},) or (..., {n}), got shape {arr.shape}")
    return arr


def _landmark_pose(landmark: Any) -> NDArray[np.float64]:
    """``X_L = [x_l, y_l, theta_l]`` from an array or from an object with a ``pose`` attribute."""
    pose = getattr(landmark, "pose", landmark)
    arr = np.asarray(pose, dtype=float)
    if arr.shape != (3,) or not np.all(np.isfinite(arr)):
        raise ValueError(f"landmark pose X_L must be a finite [x, y, theta], got {arr!r}")
    return arr


# ------------------------------------------------------------------------------------------ measurement


def measurement_from_corners(corners_ccd: ArrayLike) -> NDArray[np.float64]:
    """``P = [x1, y1, x2, y2]`` (m on the CCD) from the inner-frame corners (paper 2.2, eq. 9 context).

    Args:
        corners_ccd: ``(..., 4, 2)`` corners TL, TR, BR, BL of the inner frame in CCD metres relative to the
            principal point (x right, y down), e.g. ``(u - c_x) * pixel_pitch_x``.

    Returns:
        ``(..., 4)``: ``x1, x2`` the x-coordinates of the centres of the left (TL-BL) and right (TR-BR)
        edges, ``y1, y2`` their half-lengths (half the Euclidean corner distance, which equals half the
        vertical extent for an upright camera and is insensitive to a small roll).
    """
    c = np.asarray(corners_ccd, dtype=float)
    if c.ndim < 2 or c.shape[-2:] != (4, 2):
        raise ValueError(f"corners_ccd must have shape (..., 4, 2) holding TL, TR, BR, BL, got {c.shape}")
    tl, tr, br, bl = c[..., 0, :], c[..., 1, :], c[..., 2, :], c[..., 3, :]
    x1 = 0.5 * (tl[..., 0] + bl[..., 0])
    x2 = 0.5 * (tr[..., 0] + br[..., 0])
    y1 = 0.5 * np.hypot(bl[..., 0] - tl[..., 0], bl[..., 1] - tl[..., 1])
    y2 = 0.5 * np.hypot(br[..., 0] - tr[..., 0], br[..., 1] - tr[..., 1])
    return np.stack([x1, y1, x2, y2], axis=-1)


def _split_p(P: ArrayLike) -> tuple[NDArray[np.float64], ...]:
    P = _as_last(P, 4, "P")
    if np.any(~(P[..., 1] > 0.0)) or np.any(~(P[..., 3] > 0.0)):
        raise ValueError("the half-lengths y1, y2 in P must be positive")
    return P[..., 0], P[..., 1], P[..., 2], P[..., 3]


def landmark_vector(P: ArrayLike, focal: float, v_l: float) -> NDArray[np.float64]:
    """``L = [l, phi1, phi2] = f_pl(P, lambda, v_l)`` (eq. 9-11).

    Args:
        P: ``(..., 4)`` measurement ``[x1, y1, x2, y2]`` in metres on the CCD (:func:`measurement_from_corners`).
        focal: focal length ``lambda`` (m).
        v_l: half-length of the vertical inner-frame edge (m): ``inner_frame_size[1] / 2`` (erratum of eq. 9:
            the paper's text says "half-width").

    Returns:
        ``(..., 3)``: ``l`` distance camera -> landmark centre (m, horizontal); ``phi1`` bearing of the
        landmark centre off the optical axis, counter-clockwise positive (left of the image centre > 0);
        ``phi2`` yaw of the landmark plane relative to the image plane, counter-clockwise positive
        (0 facing the landmark squarely; > 0 when the right edge is farther). Eq. 9 is evaluated as printed,
        eq. 10 through ``atan2`` (identical for ``|phi2| < 90 deg``).
    """
    x1, y1, x2, y2 = _split_p(P)
    s = y1 + y2
    xb = (x1 * y2 + x2 * y1) / s  # lambda X_c / Z_c: image x of the landmark centre
    yh = 2.0 * y1 * y2 / s  # lambda v_l / Z_c
    dist = v_l * np.sqrt(focal * focal + xb * xb) / yh  # eq. 9
    phi1 = -np.arctan(xb / focal)  # eq. 9, second line
    phi2 = np.arctan2(focal * (y1 - y2), x2 * y1 - x1 * y2)  # eq. 10
    return np.stack([dist, phi1, phi2], axis=-1)


def _jp_elements(x1, y1, x2, y2, focal, dist):
    """The 12 entries of J_P = d[l, phi1, phi2] / d[x1, y1, x2, y2] (eq. 28), row-major."""
    s = y1 + y2
    xb = (x1 * y2 + x2 * y1) / s
    k = 1.0 / (s * (focal * focal + xb * xb))  # 1 / (s g^2)
    lk = dist * k
    l_x1 = lk * xb * y2
    l_x2 = lk * xb * y1
    l_y1 = lk * xb * (x2 - xb) - dist * y2 / (y1 * s)
    l_y2 = lk * xb * (x1 - xb) - dist * y1 / (y2 * s)
    fk = -focal * k
    a_x1 = fk * y2
    a_x2 = fk * y1
    a_y1 = fk * (x2 - xb)
    a_y2 = fk * (x1 - xb)
    N = focal * (y1 - y2)
    D = x2 * y1 - x1 * y2
    m = 1.0 / (N * N + D * D)
    b_x1 = N * y2 * m
    b_y1 = (D * focal - N * x2) * m
    b_x2 = -N * y1 * m
    b_y2 = (N * x1 - D * focal) * m
    return (l_x1, l_y1, l_x2, l_y2, a_x1, a_y1, a_x2, a_y2, b_x1, b_y1, b_x2, b_y2)


def landmark_vector_jacobian(P: ArrayLike, focal: float, v_l: float) -> NDArray[np.float64]:
    """Analytic ``J_P = d f_pl / d P`` (eq. 28), shape ``(..., 3, 4)``, rows ``[l, phi1, phi2]``, columns
    ``[x1, y1, x2, y2]``.

    With ``s = y1 + y2``, ``xb = (x1 y2 + x2 y1) / s``, ``g^2 = lambda^2 + xb^2``, ``N = lambda (y1 - y2)``,
    ``D = x2 y1 - x1 y2``: ``dl/dx1 = l xb y2 / (s g^2)``, ``dl/dy1 = l (xb (x2 - xb) / g^2 - y2 / y1) / s``,
    ``dphi1/dx1 = -lambda y2 / (s g^2)``, ``dphi1/dy1 = -lambda (x2 - xb) / (s g^2)``,
    ``dphi2/dx1 = N y2 / (N^2 + D^2)``, ``dphi2/dy1 = (lambda D - N x2) / (N^2 + D^2)``, and the mirror
    images for edge 2 (``dphi2/dx2 = -N y1 / (N^2 + D^2)``, ``dphi2/dy2 = (N x1 - lambda D) / (N^2 + D^2)``).
    """
    x1, y1, x2, y2 = _split_p(P)
    dist = landmark_vector(np.stack([x1, y1, x2, y2], axis=-1), focal, v_l)[..., 0]
    e = _jp_elements(x1, y1, x2, y2, float(focal), dist)
    return np.stack(e, axis=-1).reshape((*x1.shape, 3, 4))


# ------------------------------------------------------------------------------------------ robot pose


def robot_pose(X_L: ArrayLike, L: ArrayLike, mount: CameraMount = NO_MOUNT) -> NDArray[np.float64]:
    """``X_R = f_lx(X_L, L)`` (eq. 12-13, corrected, with the camera mount); batches broadcast.

    ``theta_r = theta_l + pi - phi2 - m_yaw``;
    ``x_r = x_l + l cos(theta_l + phi1 - phi2) - m_x cos(theta_r) + m_y sin(theta_r)``;
    ``y_r = y_l + l sin(theta_l + phi1 - phi2) - m_x sin(theta_r) - m_y cos(theta_r)``.
    The printed eq. 13 has ``phi2 - phi1`` in x (wrong), no ``pi`` and no mount in the heading (module
    docstring). ``theta_r`` is wrapped to (-pi, pi].
    """
    X_L = _as_last(X_L, 3, "X_L")
    L = _as_last(L, 3, "L")
    dist, phi1, phi2 = L[..., 0], L[..., 1], L[..., 2]
    alpha = X_L[..., 2] + phi1 - phi2
    th = X_L[..., 2] + np.pi - phi2 - mount.yaw
    c, s = np.cos(th), np.sin(th)
    x = X_L[..., 0] + dist * np.cos(alpha) - mount.x * c + mount.y * s
    y = X_L[..., 1] + dist * np.sin(alpha) - mount.x * s - mount.y * c
    return np.stack(np.broadcast_arrays(x, y, wrap_angle(th)), axis=-1)


def landmark_vector_of_pose(X_L: ArrayLike, X_R: ArrayLike, mount: CameraMount = NO_MOUNT) -> NDArray[np.float64]:
    """``L = [l, phi1, phi2]`` of a robot at ``X_R`` seeing the landmark at ``X_L``: the inverse of
    :func:`robot_pose` (``phi2 = theta_l + pi - m_yaw - theta_r``; ``l`` and the bearing ``alpha = theta_l +
    phi1 - phi2`` of the camera from the landmark); batches broadcast, angles wrapped to (-pi, pi]."""
    X_L = _as_last(X_L, 3, "X_L")
    X_R = _as_last(X_R, 3, "X_R")
    th = X_R[..., 2]
    c, s = np.cos(th), np.sin(th)
    dx = X_R[..., 0] + mount.x * c - mount.y * s - X_L[..., 0]
    dy = X_R[..., 1] + mount.x * s + mount.y * c - X_L[..., 1]
    phi2 = wrap_angle(X_L[..., 2] + np.pi - mount.yaw - th)
    phi1 = wrap_angle(np.arctan2(dy, dx) - X_L[..., 2] + phi2)
    return np.stack(np.broadcast_arrays(np.hypot(dx, dy), phi1, phi2), axis=-1)


def mirror_pose(X_L: ArrayLike, X_R: ArrayLike, mount: CameraMount = NO_MOUNT) -> NDArray[np.float64]:
    """The robot pose that sees the landmark at the same distance and image bearing (``l``, ``phi1``) from the
    other side of its normal, at the same angle: the line of sight's angle to the normal, ``phi1 - phi2``,
    changes sign (``phi2 -> 2 phi1 - phi2``). A small or far sheet's mirror ambiguity: the two poses its image
    can hardly tell apart. (Negating ``phi2`` alone is that mirror only for a sheet in the image centre.)"""
    L = landmark_vector_of_pose(X_L, X_R, mount)
    return robot_pose(X_L, np.stack([L[..., 0], L[..., 1], 2.0 * L[..., 1] - L[..., 2]], axis=-1), mount)


def _jl_elements(dist, ca, sa, ct, st, mount: CameraMount):
    """The non-trivial entries of J_L (eq. 29): rows x, y (row theta is [0, 0, -1])."""
    return (
        ca,
        -dist * sa,
        dist * sa - mount.x * st - mount.y * ct,
        sa,
        dist * ca,
        -dist * ca + mount.x * ct - mount.y * st,
    )


def robot_pose_jacobian(X_L: ArrayLike, L: ArrayLike, mount: CameraMount = NO_MOUNT) -> NDArray[np.float64]:
    """Analytic ``J_L = d f_lx / d L`` (eq. 29), shape ``(..., 3, 3)``, columns ``[l, phi1, phi2]``.

    With ``alpha = theta_l + phi1 - phi2`` and ``theta_r`` as in :func:`robot_pose`::

        [[cos a, -l sin a,  l sin a - m_x sin t - m_y cos t],
         [sin a,  l cos a, -l cos a + m_x cos t - m_y sin t],
         [0,      0,       -1                              ]]
    """
    X_L = _as_last(X_L, 3, "X_L")
    L = _as_last(L, 3, "L")
    dist, phi1, phi2 = L[..., 0], L[..., 1], L[..., 2]
    alpha = X_L[..., 2] + phi1 - phi2
    th = X_L[..., 2] + np.pi - phi2 - mount.yaw
    e = _jl_elements(dist, np.cos(alpha), np.sin(alpha), np.cos(th), np.sin(th), mount)
    shape = np.broadcast_shapes(X_L.shape[:-1], L.shape[:-1])
    J = np.zeros((*shape, 3, 3))
    for i, v in enumerate(e):
        J[..., i // 3, i % 3] = v
    J[..., 2, 2] = -1.0
    return J


# ------------------------------------------------------------------------------------------ covariance


def _pitch2(pixel_pitch: float | tuple[float, float]) -> tuple[float, float]:
    """``(pitch_x, pitch_y)`` from a pair or a scalar (square pixels), checked positive."""
    pp = np.broadcast_to(np.asarray(pixel_pitch, dtype=float), (2,))
    if not np.all(np.isfinite(pp)) or not np.all(pp > 0.0):
        raise ValueError(f"pixel_pitch must be a positive length (m) or a pair of them, got {pixel_pitch!r}")
    return float(pp[0]), float(pp[1])


def primary_covariance(
    pixel_pitch: float | tuple[float, float] = (7.5e-6, 7.5e-6), sigma_px: float = 1.0
) -> NDArray[np.float64]:
    """``C_P = diag(s_x^2, s_y^2, s_x^2, s_y^2)`` (eq. 24-26), order ``[x1, y1, x2, y2]``, m².

    ``pixel_pitch`` is ``(pitch_x, pitch_y)`` (m) or one number for square pixels.

    Eq. 25-26: the standard deviation is the pixel size, ``s_x = w' / R_w``, ``s_y = h' / R_h``
    (4.8 mm / 640 = 3.6 mm / 480 = 7.5 um for the paper's camera); ``sigma_px`` scales both (in pixels) so
    validation campaigns can fit the primary uncertainty to what the pipeline achieves.

    How corner noise maps onto P: with independent corner noise of ``sigma_c`` per coordinate, ``x1`` is the
    mean of two corner x's and ``y1`` half the difference of two corner y's, so each element of P has
    ``sigma_c / sqrt(2)`` and they stay uncorrelated (different corners or different coordinates). The
    paper's diagonal ``C_P`` with ``sigma = 1 px`` thus corresponds to ``sigma_c = sqrt(2)`` px per corner;
    a pipeline with corner noise ``sigma_c`` px should use ``sigma_px = sigma_c / sqrt(2)``. The default
    keeps the paper's ``sigma = 1`` pixel. (Corners from intersected fitted lines are correlated in
    reality; the diagonal form ignores that, as the paper does.)
    """
    sx, sy = (float(sigma_px) * p for p in _pitch2(pixel_pitch))
    if not (sx > 0.0 and sy > 0.0):
        raise ValueError(f"pixel_pitch and sigma_px must be positive, got {pixel_pitch}, {sigma_px}")
    return np.diag([sx * sx, sy * sy, sx * sx, sy * sy])


def landmark_covariance(
    P: ArrayLike, C_P: ArrayLike, focal: float, v_l: float, X_L: ArrayLike, mount: CameraMount = NO_MOUNT
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Robot pose and its covariance from a measurement: ``(X_R, C_R)`` (eq. 11-13, 28-29).

    ``L = f_pl(P)``, ``X_R = f_lx(X_L, L)``, ``C_L = J_P C_P J_P^T`` (eq. 28), ``C_R = J_L C_L J_L^T``
    (eq. 29). ``P`` may be a batch ``(..., 4)``; ``C_P`` is ``(4, 4)`` or ``(..., 4, 4)``.
    """
    L = landmark_vector(P, focal, v_l)
    J_P = landmark_vector_jacobian(P, focal, v_l)
    C_P = np.asarray(C_P, dtype=float)
    if C_P.shape[-2:] != (4, 4):
        raise ValueError(f"C_P must have shape (4, 4) or (..., 4, 4), got {C_P.shape}")
    C_L = J_P @ C_P @ np.swapaxes(J_P, -1, -2)
    J_L = robot_pose_jacobian(X_L, L, mount)
    C_R = J_L @ C_L @ np.swapaxes(J_L, -1, -2)
    return robot_pose(X_L, L, mount), 0.5 * (C_R + np.swapaxes(C_R, -1, -2))


# ------------------------------------------------------------------------------------------ forward model


def _camera_in_world(poses: NDArray[np.float64], mount: CameraMount):
    """Camera position (cx, cy), cos/sin of the robot heading and of the camera facing, per pose."""
    ct, st = np.cos(poses[..., 2]), np.sin(poses[..., 2])
    cx = poses[..., 0] + ct * mount.x - st * mount.y
    cy = poses[..., 1] + st * mount.x + ct * mount.y
    cm, sm = math.cos(mount.yaw), math.sin(mount.yaw)
    cp = ct * cm - st * sm
    sp = st * cm + ct * sm
    return cx, cy, ct, st, cp, sp


def _edges_in_camera(X_L: NDArray[np.float64], half_width: float, cx, cy, cp, sp):
    """``(X_1, Z_1, X_2, Z_2)``: the left and right vertical inner-frame edges in camera coordinates."""
    n = (math.cos(X_L[2]), math.sin(X_L[2]))
    r = (-n[1], n[0])
    out = []
    for sign in (-1.0, 1.0):
        dx = X_L[0] + sign * half_width * r[0] - cx
        dy = X_L[1] + sign * half_width * r[1] - cy
        out.append(dx * sp - dy * cp)  # camera x axis in the world: (sin psi, -cos psi)
        out.append(dx * cp + dy * sp)  # optical axis: (cos psi, sin psi)
    return tuple(out)


def _check_geometry(focal: float, v_l: float, half_width: float) -> None:
    for name, value in (("focal", focal), ("v_l", v_l), ("half_width", half_width)):
        if not (np.isfinite(value) and value > 0.0):
            raise ValueError(f"{name} must be a positive length (m), got {value!r}")


def predict_measurement(
    robot_poses: ArrayLike,
    X_L: ArrayLike,
    mount: CameraMount = NO_MOUNT,
    camera_height_offset: float = 0.0,
    *,
    focal: float,
    v_l: float,
    half_width: float,
) -> NDArray[np.float64]:
    """The ``P`` (``(..., 4)``, m on the CCD) that the camera of a robot at ``robot_poses`` would measure.

    The exact forward model of :func:`landmark_vector` + :func:`robot_pose` (their inverse): the two
    vertical inner-frame edges (at ``+-half_width`` along the landmark's rightward axis) are expressed in
    camera coordinates and projected, ``x_i = lambda X_i / Z_i``, ``y_i = lambda v_l / Z_i``. With a
    horizontal optical axis ``P`` does not depend on ``camera_height_offset`` (camera height minus landmark
    centre height, m); it is accepted for symmetry with :func:`predict_corners`, where it does matter.
    Entries are NaN where an edge is not in front of the camera (``Z_i <= 0``).
    """
    _check_geometry(focal, v_l, half_width)
    poses = _as_last(robot_poses, 3, "robot_poses")
    X_L = _landmark_pose(X_L)
    if not np.isfinite(float(camera_height_offset)):
        raise ValueError(f"camera_height_offset must be finite, got {camera_height_offset!r}")
    cx, cy, _, _, cp, sp = _camera_in_world(poses, mount)
    X1, Z1, X2, Z2 = _edges_in_camera(X_L, half_width, cx, cy, cp, sp)
    Z1 = np.where(Z1 > 0.0, Z1, np.nan)
    Z2 = np.where(Z2 > 0.0, Z2, np.nan)
    return np.stack([focal * X1 / Z1, focal * v_l / Z1, focal * X2 / Z2, focal * v_l / Z2], axis=-1)


def predict_corners(
    robot_poses: ArrayLike,
    X_L: ArrayLike,
    mount: CameraMount = NO_MOUNT,
    camera_height_offset: float = 0.0,
    *,
    focal: float,
    v_l: float,
    half_width: float,
) -> NDArray[np.float64]:
    """Inner-frame corners TL, TR, BR, BL (``(..., 4, 2)``, CCD metres, x right, y down) seen from
    ``robot_poses``; ``camera_height_offset`` is the camera height minus the landmark centre height (m).
    :func:`measurement_from_corners` of these equals :func:`predict_measurement`."""
    _check_geometry(focal, v_l, half_width)
    poses = _as_last(robot_poses, 3, "robot_poses")
    X_L = _landmark_pose(X_L)
    h = float(camera_height_offset)
    cx, cy, _, _, cp, sp = _camera_in_world(poses, mount)
    X1, Z1, X2, Z2 = _edges_in_camera(X_L, half_width, cx, cy, cp, sp)
    Z1 = np.where(Z1 > 0.0, Z1, np.nan)
    Z2 = np.where(Z2 > 0.0, Z2, np.nan)
    x1, x2 = focal * X1 / Z1, focal * X2 / Z2
    top1, bot1 = focal * (h - v_l) / Z1, focal * (h + v_l) / Z1
    top2, bot2 = focal * (h - v_l) / Z2, focal * (h + v_l) / Z2
    return np.stack(
        [np.stack([x1, top1], -1), np.stack([x2, top2], -1), np.stack([x2, bot2], -1), np.stack([x1, bot1], -1)],
        axis=-2,
    )


def facing_heading(xy: ArrayLike, X_L: ArrayLike, mount: CameraMount = NO_MOUNT) -> NDArray[np.float64]:
    """Robot headings ``(N,)`` at positions ``xy`` (``(N, 2)``) that point the camera's optical axis exactly
    at the landmark centre (``phi1 = 0``), accounting for the mount offset and yaw: turning on the spot.

    In the robot frame the optical axis is the line ``m + t e(m_yaw)``; the landmark centre, at distance
    ``D`` from the robot centre, must lie on it: ``b = m . e(m_yaw + pi/2)`` is the axis' signed offset,
    ``t0 = sqrt(D^2 - b^2)``, and ``theta = atan2(dy, dx) - m_yaw - atan2(b, t0)``. NaN where no heading
    exists (``D < |b|``). When ``t0 <= m . e(m_yaw)`` the landmark is between the robot centre and the
    camera (behind the camera); :func:`predict_covariance` flags that.
    """
    p = _as_last(xy, 2, "xy")
    X_L = _landmark_pose(X_L)
    dx, dy = X_L[0] - p[..., 0], X_L[1] - p[..., 1]
    b = -mount.x * math.sin(mount.yaw) + mount.y * math.cos(mount.yaw)
    D2 = dx * dx + dy * dy
    with np.errstate(invalid="ignore"):
        t0 = np.sqrt(D2 - b * b)
    return wrap_angle(np.arctan2(dy, dx) - mount.yaw - np.arctan2(b, t0))


# ------------------------------------------------------------------------------------------ prediction


@dataclass(frozen=True)
class Prediction:
    """Predicted covariance of the landmark pose fix at N robot poses (:func:`predict_covariance`).

    Attributes:
        cov: ``(N, 3, 3)`` ``C_R`` (order x, y, theta; m, rad); NaN where not valid.
        valid: ``(N,)`` bool.
        reason: ``(N,)`` int8 codes, :data:`REASONS`: 0 ok, 1 behind the landmark / landmark behind the
            camera, 2 a corner outside the image, 3 too oblique, 4 too small in the image. The first
            failing check in that order is reported.
        area95_cm2: ``(N,)`` area of the 95 % position ellipse (cm², eq. 15-17), NaN where not valid.
        sigma_theta: ``(N,)`` heading standard deviation (rad), NaN where not valid.
    """

    cov: NDArray[np.float64]
    valid: NDArray[np.bool_]
    reason: NDArray[np.int8]
    area95_cm2: NDArray[np.float64]
    sigma_theta: NDArray[np.float64]


def _predict_chunk(
    poses,
    X_L,
    v_l,
    w,
    mount,
    focal,
    sx2,
    sy2,
    xmax,
    ymax,
    px,
    py,
    cos_obl,
    min_edge,
    h,
    out_cov,
    out_reason,
    out_area,
    out_st,
) -> None:
    """Fill the output slices for one chunk of poses (elementwise NumPy only)."""
    cx, cy, ct, st, cp, sp = _camera_in_world(poses, mount)
    X1, Z1, X2, Z2 = _edges_in_camera(X_L, w, cx, cy, cp, sp)
    # geometry of the camera relative to the landmark centre
    ex, ey = cx - X_L[0], cy - X_L[1]
    nx, ny = math.cos(X_L[2]), math.sin(X_L[2])
    dist = np.hypot(ex, ey)
    front = ex * nx + ey * ny
    behind = (front <= 0.0) | (Z1 <= 0.0) | (Z2 <= 0.0)
    with np.errstate(divide="ignore", invalid="ignore"):
        iz1, iz2 = 1.0 / Z1, 1.0 / Z2
        x1, x2 = focal * X1 * iz1, focal * X2 * iz2
        y1, y2 = focal * v_l * iz1, focal * v_l * iz2
        # validity: corners inside the image, obliquity, size
        lo, hi = focal * (h - v_l), focal * (h + v_l)
        outside = (np.abs(x1) > xmax) | (np.abs(x2) > xmax)
        for iz in (iz1, iz2):
            outside |= (lo * iz < -ymax) | (hi * iz > ymax)
        oblique = front < cos_obl * dist
        dxp = (x2 - x1) / px
        dyp = min(abs(lo), abs(hi)) * np.abs(iz2 - iz1) / py
        shortest = np.minimum(np.minimum(y1, y2) * (2.0 / py), np.sqrt(dxp * dxp + dyp * dyp))
        small = shortest < min_edge
        reason = np.where(small, REASON_TOO_SMALL, REASON_OK)
        reason = np.where(oblique, REASON_TOO_OBLIQUE, reason)
        reason = np.where(outside, REASON_OUTSIDE_IMAGE, reason)
        reason = np.where(behind, REASON_BEHIND, reason)
        out_reason[:] = reason
        ok = reason == REASON_OK
        # J = J_L J_P (3 x 4), J_L at the true pose: alpha = direction landmark -> camera, theta_r = theta
        jp = _jp_elements(x1, y1, x2, y2, focal, dist)
        il = 1.0 / dist
        ca, sa = ex * il, ey * il
        a00, a01, a02, a10, a11, a12 = _jl_elements(dist, ca, sa, ct, st, mount)
        Jx = [a00 * jp[k] + a01 * jp[4 + k] + a02 * jp[8 + k] for k in range(4)]
        Jy = [a10 * jp[k] + a11 * jp[4 + k] + a12 * jp[8 + k] for k in range(4)]
        Jt = [-jp[8 + k] for k in range(4)]

        def cc(A, B):
            return sx2 * (A[0] * B[0] + A[2] * B[2]) + sy2 * (A[1] * B[1] + A[3] * B[3])

        cxx, cxy, cxt = cc(Jx, Jx), cc(Jx, Jy), cc(Jx, Jt)
        cyy, cyt, ctt = cc(Jy, Jy), cc(Jy, Jt), cc(Jt, Jt)
        nan = np.nan
        cxx, cxy, cxt = np.where(ok, cxx, nan), np.where(ok, cxy, nan), np.where(ok, cxt, nan)
        cyy, cyt, ctt = np.where(ok, cyy, nan), np.where(ok, cyt, nan), np.where(ok, ctt, nan)
        out_cov[:, 0, 0] = cxx
        out_cov[:, 0, 1] = out_cov[:, 1, 0] = cxy
        out_cov[:, 0, 2] = out_cov[:, 2, 0] = cxt
        out_cov[:, 1, 1] = cyy
        out_cov[:, 1, 2] = out_cov[:, 2, 1] = cyt
        out_cov[:, 2, 2] = ctt
        out_area[:] = (np.pi * _K95 * _CM2_PER_M2) * np.sqrt(np.maximum(cxx * cyy - cxy * cxy, 0.0))
        out_st[:] = np.sqrt(ctt)


def predict_covariance(
    robot_poses: ArrayLike,
    landmark: Any,
    half_size: tuple[float, float],
    camera: PinholeCamera,
    sigma_px: float = 1.0,
    max_obliquity: float = math.radians(60.0),
    *,
    min_edge_px: float = 10.0,
    camera_height_offset: float = 0.0,
    margin_px: float = 0.0,
    chunk: int = 16384,
    workers: int = 1,
) -> Prediction:
    """Predict ``C_R`` of a landmark fix before any image is taken, for N full robot poses (eq. 24-29).

    The robot must face the landmark for its fixed camera to see it: pass full poses (use
    :func:`facing_heading` to turn the robot on the spot towards the landmark). For each pose the exact
    forward model gives ``P`` (:func:`predict_measurement`), then ``C_R = J_L J_P C_P J_P^T J_L^T`` with
    ``C_P = primary_covariance(pixel_pitch, sigma_px)``, evaluated elementwise (no 3x3 matrix products per
    pose) in chunks of ``chunk`` poses that stay in cache, optionally on ``workers`` threads (NumPy releases
    the GIL, but on the 2-core test machine threads gave no speed-up: ~6e6 poses/s either way).

    Args:
        robot_poses: ``(N, 3)`` robot poses ``[x, y, theta]`` (m, rad).
        landmark: ``X_L = [x_l, y_l, theta_l]`` (or any object with a ``pose`` attribute).
        half_size: ``(half_width, v_l)``, the inner frame's half-width and half-height (m).
        camera: the on-board camera (:class:`PinholeCamera`; its mount's pitch must be 0).
        sigma_px: primary standard deviation in pixels (eq. 25-26: 1 pixel).
        max_obliquity: largest angle (rad) between the ray landmark centre -> camera and the landmark
            normal.
        min_edge_px: the shortest inner-frame edge must be at least this long in the image (pixels).
        camera_height_offset: camera height minus landmark centre height (m): only the image bounds check
            depends on it.
        margin_px: corners must lie at least this far inside the span of pixel centres,
            ``|x| <= ((W - 1) / 2 - margin_px) * pitch_x`` (principal point at the CCD centre).

    Returns:
        :class:`Prediction`.
    """
    half_width, v_l = (float(v) for v in half_size)
    focal, pixel_pitch, resolution = float(camera.focal), camera.pixel_pitch, camera.resolution
    mount = CameraMount.of(camera)
    _check_geometry(focal, v_l, half_width)
    if mount.pitch != 0.0:
        raise ValueError(f"the landmark measurement equations need a horizontal optical axis, got pitch {mount.pitch}")
    poses = np.ascontiguousarray(_as_last(robot_poses, 3, "robot_poses").reshape(-1, 3))
    if not np.all(np.isfinite(poses)):
        raise ValueError("robot_poses must be finite")
    X_L = _landmark_pose(landmark)
    C_P = primary_covariance(pixel_pitch, sigma_px)
    px, py = _pitch2(pixel_pitch)
    W, H = int(resolution[0]), int(resolution[1])
    xmax = ((W - 1) / 2.0 - margin_px) * px
    ymax = ((H - 1) / 2.0 - margin_px) * py
    n = poses.shape[0]
    cov = np.empty((n, 3, 3))
    reason = np.empty(n, dtype=np.int8)
    area = np.empty(n)
    st = np.empty(n)
    args = (
        X_L,
        float(v_l),
        float(half_width),
        mount,
        float(focal),
        C_P[0, 0],
        C_P[1, 1],
        xmax,
        ymax,
        px,
        py,
        math.cos(max_obliquity),
        float(min_edge_px),
        float(camera_height_offset),
    )
    bounds = [(i, min(i + chunk, n)) for i in range(0, n, max(int(chunk), 1))]

    def run(b: tuple[int, int]) -> None:
        i, j = b
        _predict_chunk(poses[i:j], *args, cov[i:j], reason[i:j], area[i:j], st[i:j])

    if int(workers) <= 1 or len(bounds) <= 1:
        for b in bounds:
            run(b)
    else:
        with ThreadPoolExecutor(max_workers=int(workers)) as pool:
            list(pool.map(run, bounds))
    return Prediction(cov, reason == REASON_OK, reason, area, st)
