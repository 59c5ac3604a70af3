"""OpenGL-style view and projection matrices for PyBullet's TinyRenderer from camera models.

TinyRenderer samples column j at x_ndc = -1 + 2 j / W and (top-origin) row i at
y_ndc = -1 + 2 (H - 1 - i) / H (measured; docs/conventions.md). The frustum below is chosen so that
pixel (row i, col j) samples exactly the ray of pixel (u, v) = (j, i) of the pinhole model; any
principal point, including a sub-window of a larger image (region of interest, cube-map face), is an
asymmetric frustum.
"""

from __future__ import annotations

import numpy as np

from vision.pinhole import PinholeIntrinsics

# OpenCV camera axes (x right, y down, z forward) expressed in OpenGL eye axes (x right, y up, z back).
_GL_FROM_CV = np.diag([1.0, -1.0, -1.0])


def view_matrix(R_wc: np.ndarray, t_wc: np.ndarray) -> list[float]:
    """Column-major 4x4 view matrix of a camera with rotation ``R_wc`` (columns: camera x, y, z axes
    in the world) and optical centre ``t_wc`` (world)."""
    R_cw = np.asarray(R_wc, dtype=float).T
    M = np.eye(4)
    M[:3, :3] = _GL_FROM_CV @ R_cw
    M[:3, 3] = -M[:3, :3] @ np.asarray(t_wc, dtype=float)
    return M.flatten(order="F").tolist()


def projection_matrix(K: PinholeIntrinsics, near: float, far: float) -> list[float]:
    """Column-major 4x4 frustum matrix that makes TinyRenderer sample the pixels of ``K``."""
    left = -near * K.cx / K.fx
    right = near * (K.width - K.cx) / K.fx
    bottom = near * (K.cy - K.height + 1) / K.fy
    top = near * (K.cy + 1) / K.fy
    P = np.zeros((4, 4))
    P[0, 0] = 2 * near / (right - left)
    P[1, 1] = 2 * near / (top - bottom)
    P[0, 2] = (right + left) / (right - left)
    P[1, 2] = (top + bottom) / (top - bottom)
    P[2, 2] = -(far + near) / (far - near)
    P[2, 3] = -2 * far * near / (far - near)
    P[3, 2] = -1.0
    return P.flatten(order="F").tolist()


def linear_depth(depth_buffer: np.ndarray, near: float, far: float) -> np.ndarray:
    """Metric distance along the optical axis from TinyRenderer's non-linear depth buffer in [0, 1]."""
    z = np.asarray(depth_buffer, dtype=np.float64)
    return far * near / (far - (far - near) * z)
