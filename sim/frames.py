"""Rotations and camera poses in the world frame (x, y on the floor, z up; REP-103).

Camera rotations ``R_wc`` have the camera's x (image right), y (image down) and z (optical axis) axes
as columns, expressed in the world frame (OpenCV camera convention).
"""

from __future__ import annotations

import numpy as np

from sim.scenario.model import OnboardCamera, OverheadCamera


def rot_z(angle: float) -> np.ndarray:
    """Rotation by ``angle`` about world z."""
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def axis_angle(axis: np.ndarray, angle: float) -> np.ndarray:
    """Rodrigues rotation about a (not necessarily unit) ``axis``."""
    a = np.asarray(axis, dtype=float)
    a = a / np.linalg.norm(a)
    K = np.array([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]])
    return np.eye(3) + np.sin(angle) * K + (1.0 - np.cos(angle)) * K @ K


def quaternion(R: np.ndarray) -> list[float]:
    """PyBullet quaternion [x, y, z, w] of a rotation matrix."""
    m = np.asarray(R, dtype=float)
    w = np.sqrt(max(0.0, 1.0 + m[0, 0] + m[1, 1] + m[2, 2])) / 2.0
    x = np.copysign(np.sqrt(max(0.0, 1.0 + m[0, 0] - m[1, 1] - m[2, 2])) / 2.0, m[2, 1] - m[1, 2])
    y = np.copysign(np.sqrt(max(0.0, 1.0 - m[0, 0] + m[1, 1] - m[2, 2])) / 2.0, m[0, 2] - m[2, 0])
    z = np.copysign(np.sqrt(max(0.0, 1.0 - m[0, 0] - m[1, 1] + m[2, 2])) / 2.0, m[1, 0] - m[0, 1])
    return [float(x), float(y), float(z), float(w)]


def overhead_rotation(cam: OverheadCamera, tilt: float | None = None, tilt_azimuth: float | None = None) -> np.ndarray:
    """``R_wc`` of a downward camera: image u along (cos yaw, sin yaw), then the mount tilt rotates the
    optical axis by ``tilt`` towards the floor direction ``tilt_azimuth`` (defaults: the scenario's)."""
    tilt = cam.tilt if tilt is None else tilt
    azimuth = cam.tilt_azimuth if tilt_azimuth is None else tilt_azimuth
    c, s = np.cos(cam.yaw), np.sin(cam.yaw)
    base = np.column_stack([[c, s, 0.0], [s, -c, 0.0], [0.0, 0.0, -1.0]])
    if tilt == 0.0:
        return base
    return axis_angle(np.array([np.sin(azimuth), -np.cos(azimuth), 0.0]), tilt) @ base


def onboard_pose(cam: OnboardCamera, robot_pose: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """World ``(R_wc, t_wc)`` of the on-board camera of a robot at ``robot_pose`` [x, y, theta]."""
    x, y, th = (float(v) for v in robot_pose)
    cy, sy, cp, sp = np.cos(cam.yaw), np.sin(cam.yaw), np.cos(cam.pitch), np.sin(cam.pitch)
    z_c = np.array([cp * cy, cp * sy, sp])
    x_c = np.array([sy, -cy, 0.0])
    R_rc = np.column_stack([x_c, np.cross(z_c, x_c), z_c])
    R_wr = rot_z(th)
    return R_wr @ R_rc, np.array([x, y, 0.0]) + R_wr @ np.asarray(cam.position, dtype=float)
