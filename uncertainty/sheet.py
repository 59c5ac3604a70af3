"""The landmark sheet as straight edges seen by a pinhole camera of known mount: a 3-DoF robot pose
estimator on all the sheet's edges, its first-order covariance and its Cramer-Rao bound.

Why (see ``docs/error-model.md``): the paper's estimator (eq. 9-13, :mod:`uncertainty.landmark`) takes the
landmark's yaw from the length difference of the two vertical inner edges, 154 mm apart, and assumes a
horizontal optical axis. Everything else the image says about the sheet -- the slopes of the horizontal edges,
the outer frame (190 mm wide), the camera's known height and pitch -- is thrown away. Here the robot pose
``p = [x, y, theta]`` is the least-squares fit of the projected sheet edges to the measured edge points, with
everything else known: the camera's intrinsics, its mount on the robot (position, height, yaw, pitch), the
landmark's pose and height and the sheet's geometry.

Model. A sheet point ``(a, b)`` (metres from the sheet centre, ``a`` to the right and ``b`` down for a viewer in
front of the sheet) is at ``C + a r - b z`` in the world, ``C = (x_l, y_l, z_l)`` the centre, ``r = (-sin
theta_l, cos theta_l, 0)`` (``theta_l`` the heading of the outward normal). The camera of a robot at ``p`` sits
at ``(x, y, 0) + R_z(theta) (m_x, m_y, m_z)`` and looks along ``d = (cos phi cos psi, cos phi sin psi, sin
phi)``, ``psi = theta + m_yaw``, ``phi = m_pitch`` (up positive); its image x axis is ``(sin psi, -cos psi,
0)`` and y axis ``d x x`` (OpenCV: x right, y down, z forward; the convention of ``sim.frames.onboard_pose``).
A pixel is ``u = c_x + f_x X / Z``, ``v = c_y + f_y Y / Z``. Straight edges stay straight.

Edges and residuals. Edge ``k`` runs from endpoint ``A_k`` to ``B_k`` (sheet coordinates); its image is the
segment between the projections ``a_k(p)``, ``b_k(p)``. A measured edge point ``q`` of edge ``k`` has the
residual ``n_k . (q - a_k)``, ``n_k`` the unit normal of the image segment: its perpendicular distance from the
projected edge. The estimate minimises ``sum_k sum_i (n_k . (q_i - a_k))^2 / sigma_k^2`` (Gauss-Newton with a
Levenberg damping), ``sigma_k`` the edge-point noise of edge ``k`` (pixels).

Information in closed form. To first order the residual of a point at fraction ``t`` along the edge changes
with the pose as ``(1 - t) g_a + t g_b`` with ``g_a = n_k . d a_k / d p`` and ``g_b = n_k . d b_k / d p``
(a 3-vector each): the perpendicular motions of the two endpoints, interpolated. For ``n`` edge points at the
fractions ``t_j`` the Fisher information of edge ``k`` is therefore ``(S_aa g_a g_a^T + S_ab (g_a g_b^T + g_b
g_a^T) + S_bb g_b g_b^T) / sigma_k^2`` with ``S_aa = sum (1 - t_j)^2``, ``S_ab = sum t_j (1 - t_j)``, ``S_bb =
sum t_j^2``; summed over the edges it is ``I(p)``. ``I^-1`` is the Cramer-Rao bound of any unbiased estimator
from these edge points and the first-order covariance of the least-squares fit (which attains it when the
noise is Gaussian and the model right). This evaluates before any image is taken (:func:`information`) and
the same formula, with the measured points' own fractions, gives the covariance of a fit
(:func:`estimate_pose`). A systematic parameter ``s`` (landmark placement, camera mount) that moves the edges
by ``G_s = d(endpoint perpendicular motion) / d s`` moves the estimate by ``dp/ds = I^-1 sum_k G_k^T M_k G_s,k``
with the same weights (:func:`sensitivity`): the edges move as if the pose had moved, and the fit follows
(the normal equations, linearised).

Pure NumPy: nothing here imports OpenCV, PyBullet, ``vision`` or ``sim``. SI units; angles in radians.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field, replace

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.optimize import least_squares

from uncertainty.se2 import wrap_angle

__all__ = [
    "FD_STEP",
    "SheetCamera",
    "SheetEdges",
    "SheetFit",
    "edge_fractions",
    "edge_motion",
    "estimate_pose",
    "information",
    "project_sheet",
    "residuals",
    "sensitivities",
    "sensitivity",
    "sheet_world",
]

_F = NDArray[np.float64]
FD_STEP = 1e-6
"""Central-difference step (m or rad) of the endpoint motions."""


@dataclass(frozen=True)
class SheetCamera:
    """What the estimator knows of the on-board camera: intrinsics (pixels) and the mount on the robot.

    ``x``, ``y`` (m, robot frame: x forward, y left), ``z`` the optical centre's height above the floor (m),
    ``yaw`` the optical axis' facing relative to the robot heading and ``pitch`` its elevation (rad, up
    positive). ``shift(**deltas)`` gives the same camera with some fields changed (for sensitivities).
    """

    fx: float
    fy: float
    cx: float
    cy: float
    x: float = 0.0
    y: float = 0.0
    z: float = 0.0
    yaw: float = 0.0
    pitch: float = 0.0

    def shift(self, **deltas: float) -> SheetCamera:
        """This camera with ``field += delta`` for each given field."""
        return replace(self, **{k: getattr(self, k) + v for k, v in deltas.items()})


@dataclass(frozen=True)
class SheetEdges:
    """The straight edges of a landmark sheet: ``endpoints`` (K, 2, 2) ``[[a_A, b_A], [a_B, b_B]]`` per edge in
    sheet coordinates (m from the centre, a right, b down), ``names`` (K,), and the fraction range
    ``t_range`` of each edge that its edge points cover (scan lines away from the corners)."""

    endpoints: _F
    names: tuple[str, ...]
    t_range: tuple[float, float] = (0.12, 0.88)

    def __post_init__(self) -> None:
        e = np.asarray(self.endpoints, dtype=float)
        if e.ndim != 3 or e.shape[1:] != (2, 2) or e.shape[0] != len(self.names):
            raise ValueError(f"endpoints must have shape (K, 2, 2) with K = len(names), got {e.shape}")
        t0, t1 = self.t_range
        if not 0.0 <= t0 < t1 <= 1.0:
            raise ValueError(f"t_range must satisfy 0 <= t0 < t1 <= 1, got {self.t_range}")

    @classmethod
    def rectangles(
        cls, sizes: dict[str, tuple[float, float]], t_range: tuple[float, float] = (0.12, 0.88)
    ) -> SheetEdges:
        """The sides of centred rectangles, ``sizes`` name -> (width, height) (m), each as the four edges
        ``<name>_top`` (TL->TR), ``_right`` (TR->BR), ``_bottom`` (BR->BL), ``_left`` (BL->TL): clockwise seen
        from the front, the labelling of the detection pipeline's sides."""
        ends, names = [], []
        for name, (w, h) in sizes.items():
            c = np.array([[-w / 2, -h / 2], [w / 2, -h / 2], [w / 2, h / 2], [-w / 2, h / 2]])
            for k, side in enumerate(("top", "right", "bottom", "left")):
                ends.append([c[k], c[(k + 1) % 4]])
                names.append(f"{name}_{side}")
        return cls(np.asarray(ends, dtype=float), tuple(names), t_range)

    def __len__(self) -> int:
        return len(self.names)

    def index(self, name: str) -> int:
        """Position of the edge called ``name``."""
        return self.names.index(name)


# ------------------------------------------------------------------------------------------ projection
def _landmark(X_L: ArrayLike, z_l: float) -> tuple[float, float, float, float]:
    X = np.asarray(X_L, dtype=float)
    if X.shape != (3,) or not np.all(np.isfinite(X)) or not math.isfinite(float(z_l)):
        raise ValueError(f"the landmark pose must be a finite [x, y, theta] with a finite height, got {X_L!r}, {z_l!r}")
    return float(X[0]), float(X[1]), float(z_l), float(X[2])


def sheet_world(X_L: ArrayLike, z_l: float, points: ArrayLike) -> _F:
    """World positions (..., 3) of sheet points (..., 2) of a landmark at ``X_L = [x, y, theta_l]``, centre
    height ``z_l`` (module docstring)."""
    xl, yl, zl, tl = _landmark(X_L, z_l)
    p = np.asarray(points, dtype=float)
    a, b = p[..., 0], p[..., 1]
    return np.stack([xl - a * math.sin(tl), yl + a * math.cos(tl), zl - b], axis=-1)


def _camera(poses: _F, cam: SheetCamera) -> tuple[_F, _F]:
    """Optical centres (N, 3) and rotations (N, 3, 3) with the camera axes x, y, z as columns."""
    th = poses[:, 2]
    c, s = np.cos(th), np.sin(th)
    centre = np.stack(
        [poses[:, 0] + c * cam.x - s * cam.y, poses[:, 1] + s * cam.x + c * cam.y, np.full(th.shape, cam.z)], axis=-1
    )
    psi = th + cam.yaw
    cp, sp = math.cos(cam.pitch), math.sin(cam.pitch)
    cs, ss = np.cos(psi), np.sin(psi)
    z_ax = np.stack([cp * cs, cp * ss, np.full(th.shape, sp)], axis=-1)
    x_ax = np.stack([ss, -cs, np.zeros_like(th)], axis=-1)
    y_ax = np.cross(z_ax, x_ax)
    return centre, np.stack([x_ax, y_ax, z_ax], axis=-1)


def _poses(poses: ArrayLike) -> _F:
    p = np.asarray(poses, dtype=float)
    if p.shape[-1] != 3:
        raise ValueError(f"robot poses must have shape (..., 3) holding [x, y, theta], got {p.shape}")
    return p.reshape(-1, 3)


def project_sheet(poses: ArrayLike, X_L: ArrayLike, z_l: float, points: ArrayLike, cam: SheetCamera) -> _F:
    """Pixels (N, P, 2) of sheet points (P, 2) seen by the camera of robots at ``poses`` (N, 3); NaN for a point
    not in front of the camera."""
    P = _poses(poses)
    world = sheet_world(X_L, z_l, np.asarray(points, dtype=float).reshape(-1, 2))
    centre, R = _camera(P, cam)
    rel = world[None, :, :] - centre[:, None, :]
    Xc = np.einsum("npk,nkj->npj", rel, R)
    with np.errstate(invalid="ignore", divide="ignore"):
        z = np.where(Xc[..., 2] > 1e-9, Xc[..., 2], np.nan)
        return np.stack([cam.cx + cam.fx * Xc[..., 0] / z, cam.cy + cam.fy * Xc[..., 1] / z], axis=-1)


def _endpoints_px(poses: _F, X_L: ArrayLike, z_l: float, edges: SheetEdges, cam: SheetCamera) -> _F:
    """(N, K, 2, 2) image endpoints of every edge."""
    uv = project_sheet(poses, X_L, z_l, np.asarray(edges.endpoints).reshape(-1, 2), cam)
    return uv.reshape(poses.shape[0], len(edges), 2, 2)


def _normals(ends: _F) -> tuple[_F, _F]:
    """Unit normals (..., 2) of image segments (..., 2, 2) and their lengths (...)."""
    d = ends[..., 1, :] - ends[..., 0, :]
    length = np.hypot(d[..., 0], d[..., 1])
    with np.errstate(invalid="ignore", divide="ignore"):
        n = np.stack([-d[..., 1], d[..., 0]], axis=-1) / length[..., None]
    return n, length


# ------------------------------------------------------------------------------------------ first order
def edge_motion(
    poses: ArrayLike,
    X_L: ArrayLike,
    z_l: float,
    edges: SheetEdges,
    cam: SheetCamera,
    *,
    wrt: str = "pose",
    step: float = FD_STEP,
) -> tuple[_F, _F, _F]:
    """Perpendicular image motions of every edge's endpoints per unit change of a parameter.

    ``wrt`` is "pose" (the robot's x, y, theta), "landmark" (the sheet moved along its rightward axis,
    vertically and turned about the vertical: ``[along_m, up_m, yaw]``), "camera" (the mount's ``[pitch,
    yaw]``) or "edges" (a constant perpendicular offset of each edge, one pixel: K parameters). Returns
    ``(G, ends, length)``: ``G`` (N, K, 2, m) the motions of endpoints A and B along the edge normal (pixels per
    m or rad; central differences of the exact projection), ``ends`` (N, K, 2, 2) the endpoints (pixels) and
    ``length`` (N, K) the image length of each edge.
    """
    P = _poses(poses)
    X = np.asarray(X_L, dtype=float)
    ends = _endpoints_px(P, X, z_l, edges, cam)
    n, length = _normals(ends)

    def moved(k: int, h: float) -> _F:
        if wrt == "pose":
            d = np.zeros(3)
            d[k] = h
            return _endpoints_px(P + d, X, z_l, edges, cam)
        if wrt == "landmark":
            if k == 0:
                off = h * np.array([-math.sin(X[2]), math.cos(X[2]), 0.0])
                return _endpoints_px(P, X + off, z_l, edges, cam)
            if k == 1:
                return _endpoints_px(P, X, z_l + h, edges, cam)
            return _endpoints_px(P, X + np.array([0.0, 0.0, h]), z_l, edges, cam)
        if wrt == "camera":
            return _endpoints_px(P, X, z_l, edges, cam.shift(**{("pitch", "yaw")[k]: h}))
        raise ValueError(f"wrt must be 'pose', 'landmark' or 'camera', got {wrt!r}")

    if wrt == "edges":
        K = len(edges)
        G = np.zeros((ends.shape[0], K, 2, K))
        G[:, np.arange(K), :, np.arange(K)] = 1.0
        return G, ends, length
    m = {"pose": 3, "landmark": 3, "camera": 2}.get(wrt)
    if m is None:
        raise ValueError(f"wrt must be 'pose', 'landmark', 'camera' or 'edges', got {wrt!r}")
    G = np.empty((*ends.shape[:2], 2, m))
    for k in range(m):
        diff = (moved(k, step) - moved(k, -step)) / (2.0 * step)  # (N, K, 2, 2)
        G[..., k] = np.einsum("nkei,nki->nke", diff, n)
    return G, ends, length


def edge_fractions(
    length_px: ArrayLike, t_range: tuple[float, float], spacing_px: float, min_lines: int, max_lines: int
) -> tuple[_F, _F, _F, _F]:
    """``(n, S_aa, S_ab, S_bb)`` of the edge points that scan lines ``spacing_px`` apart (between ``min_lines``
    and ``max_lines`` per edge, at the centres of equal parts of ``t_range``) put on edges of ``length_px``:
    the detection pipeline's rule (``vision.landmark.detect.inner_frame_edges``)."""
    L = np.asarray(length_px, dtype=float)
    t0, t1 = t_range
    with np.errstate(invalid="ignore"):
        n = np.clip(np.floor(np.nan_to_num(L) * (t1 - t0) / spacing_px) + 1, min_lines, max_lines)
    # t_j = t0 + (t1 - t0) (j + 1/2) / n, j = 0..n-1: closed-form sums of 1, t, t^2
    w = t1 - t0
    s1 = n * t0 + w * n / 2.0
    s2 = n * t0 * t0 + t0 * w * n + w * w * (4.0 * n * n - 1.0) / (12.0 * n)
    return n, n - 2.0 * s1 + s2, s1 - s2, s2


def _info_blocks(G: _F, moments: tuple[_F, _F, _F, _F], sigma: _F) -> tuple[_F, _F]:
    """Per-edge weights: ``I`` (N, m, m) summed over edges, and ``M`` (N, K, 2, 2) the edges' moment matrices
    ``[[S_aa, S_ab], [S_ab, S_bb]] / sigma^2``."""
    _, saa, sab, sbb = moments
    w = 1.0 / np.square(sigma)
    M = np.stack([np.stack([saa, sab], -1), np.stack([sab, sbb], -1)], -2) * w[..., None, None]
    info = np.einsum("nkai,nkab,nkbj->nij", G, M, G)
    return info, M


def _parameters(
    poses: _F, X_L: ArrayLike, z_l: float, edges: SheetEdges, cam: SheetCamera, pitch_sigma: float | None
) -> tuple[_F, _F]:
    """``(G, length)``: the endpoint motions per unit of the estimated parameters -- the pose, and the camera
    pitch when ``pitch_sigma`` is given -- (N, K, 2, 3 or 4), and the edges' image lengths."""
    G, _, length = edge_motion(poses, X_L, z_l, edges, cam)
    if pitch_sigma is not None:
        Gc, _, _ = edge_motion(poses, X_L, z_l, edges, cam, wrt="camera")
        G = np.concatenate([G, Gc[..., :1]], axis=-1)
    return G, length


def _augmented(
    poses: ArrayLike,
    X_L: ArrayLike,
    z_l: float,
    edges: SheetEdges,
    cam: SheetCamera,
    sigma_px: ArrayLike,
    spacing_px: float,
    min_lines: int,
    max_lines: int,
    use: ArrayLike | None,
    pitch_sigma: float | None,
) -> tuple[_F, _F, _F]:
    """``(G, M, I)``: motions, per-edge weights and the information of the estimated parameters, with the pitch
    prior ``1 / pitch_sigma^2`` added when the pitch is estimated."""
    P = _poses(poses)
    G, length = _parameters(P, X_L, z_l, edges, cam, pitch_sigma)
    mom = edge_fractions(length, edges.t_range, spacing_px, min_lines, max_lines)
    sigma = np.broadcast_to(np.asarray(sigma_px, dtype=float), length.shape)
    if use is not None:
        sigma = np.where(np.broadcast_to(np.asarray(use, dtype=bool), length.shape), sigma, np.inf)
    info, M = _info_blocks(G, mom, sigma)
    if pitch_sigma is not None:
        info[:, 3, 3] += 1.0 / pitch_sigma**2
    return G, M, info


def information(
    poses: ArrayLike,
    X_L: ArrayLike,
    z_l: float,
    edges: SheetEdges,
    cam: SheetCamera,
    sigma_px: ArrayLike,
    *,
    spacing_px: float = 1.5,
    min_lines: int = 6,
    max_lines: int = 48,
    use: ArrayLike | None = None,
    pitch_sigma: float | None = None,
) -> _F:
    """Fisher information (N, 3, 3) of the robot pose from the edge points the pipeline would measure at
    ``poses`` (module docstring), edge-point noise ``sigma_px`` (K,) or (N, K) pixels; ``use`` (K,) or (N, K)
    bool selects the edges (default all). With ``pitch_sigma`` (rad) the camera's pitch is estimated too, with
    a Gaussian prior of that standard deviation about the nominal one, and this is the pose's marginal
    information (the Schur complement). Its inverse is the Cramer-Rao bound and the first-order covariance of
    :func:`estimate_pose`."""
    _, _, info = _augmented(poses, X_L, z_l, edges, cam, sigma_px, spacing_px, min_lines, max_lines, use, pitch_sigma)
    if pitch_sigma is None:
        return info
    b = info[:, :3, 3]
    return info[:, :3, :3] - b[:, :, None] * b[:, None, :] / info[:, 3, 3][:, None, None]


def sensitivities(
    poses: ArrayLike,
    X_L: ArrayLike,
    z_l: float,
    edges: SheetEdges,
    cam: SheetCamera,
    sigma_px: ArrayLike,
    wrts: tuple[str, ...],
    *,
    spacing_px: float = 1.5,
    min_lines: int = 6,
    max_lines: int = 48,
    use: ArrayLike | None = None,
    pitch_sigma: float | None = None,
) -> dict[str, _F]:
    """:func:`sensitivity` for each systematic parameter group of ``wrts``, sharing the fit's information."""
    Gp, M, info = _augmented(poses, X_L, z_l, edges, cam, sigma_px, spacing_px, min_lines, max_lines, use, pitch_sigma)
    out = {}
    for wrt in wrts:
        Gs, _, _ = edge_motion(poses, X_L, z_l, edges, cam, wrt=wrt)
        H = np.einsum("nkai,nkab,nkbj->nij", Gp, M, Gs)
        out[wrt] = np.linalg.solve(info, H)[:, :3]
    return out


def sensitivity(
    poses: ArrayLike,
    X_L: ArrayLike,
    z_l: float,
    edges: SheetEdges,
    cam: SheetCamera,
    sigma_px: ArrayLike,
    wrt: str,
    *,
    spacing_px: float = 1.5,
    min_lines: int = 6,
    max_lines: int = 48,
    use: ArrayLike | None = None,
    pitch_sigma: float | None = None,
) -> _F:
    """``d p_hat / d s`` (N, 3, m): how the least-squares pose moves when a systematic parameter ``s`` that the
    estimator takes as known (``wrt`` = "landmark", "camera" or "edges", :func:`edge_motion`) is off by one
    unit: ``I^-1 sum_k G_k^T M_k G_s,k`` (module docstring), over the estimated parameters (with the pitch
    and its prior when ``pitch_sigma`` is given: a pitch error is then mostly absorbed). Multiply by the
    parameter's covariance to get the systematic covariance of the fix."""
    return sensitivities(
        poses,
        X_L,
        z_l,
        edges,
        cam,
        sigma_px,
        (wrt,),
        spacing_px=spacing_px,
        min_lines=min_lines,
        max_lines=max_lines,
        use=use,
        pitch_sigma=pitch_sigma,
    )[wrt]


# ------------------------------------------------------------------------------------------ estimation
def residuals(
    pose: ArrayLike,
    X_L: ArrayLike,
    z_l: float,
    edges: SheetEdges,
    cam: SheetCamera,
    points: ArrayLike,
    edge_of: ArrayLike,
    offset_px: ArrayLike | None = None,
) -> _F:
    """Signed perpendicular distances (M,) (pixels) of edge points (M, 2) from the projected edges they belong
    to (``edge_of`` (M,) indices into ``edges``) for the robot pose ``pose``. ``offset_px`` (K,): where the
    edge detector is known to see each edge, along its normal, relative to the true edge (its calibrated
    response); the residuals are then measured from there."""
    q = np.asarray(points, dtype=float).reshape(-1, 2)
    return _residuals(_poses(pose)[:1], X_L, z_l, edges, cam, q, np.asarray(edge_of, dtype=int), offset_px)[0]


def _residuals(
    P: _F,
    X_L: ArrayLike,
    z_l: float,
    edges: SheetEdges,
    cam: SheetCamera,
    q: _F,
    k: NDArray[np.intp],
    offset_px: ArrayLike | None,
) -> _F:
    """:func:`residuals` (S, M) for each of the robot poses ``P`` (S, 3)."""
    ends = _endpoints_px(P, X_L, z_l, edges, cam)
    n, _ = _normals(ends)
    r = np.einsum("smi,smi->sm", q[None] - ends[:, k, 0], n[:, k])
    return r if offset_px is None else r - np.asarray(offset_px, dtype=float)[k]


@dataclass(frozen=True)
class SheetFit:
    """One least-squares fit of the robot pose to a sheet's edge points (:func:`estimate_pose`).

    ``pose`` [x, y, theta]; ``cov`` its first-order covariance (the pose block of ``(J^T W J)^-1``, the weights'
    noise taken as right; the pitch marginalised when estimated); ``pitch`` the estimated camera pitch offset
    from the nominal (rad; 0 when not estimated); ``cost`` the weighted sum of squared residuals with the pitch
    prior (chi-square with M - 3 degrees of freedom when the model and the noise are right); ``n_points`` M;
    ``iterations``; ``converged``; ``modes``: every distinct local minimum found from the starts, as (pose,
    cost) pairs, best first (the sheet's mirror ambiguity shows as two).
    """

    pose: _F
    cov: _F
    cost: float
    n_points: int
    iterations: int
    converged: bool
    modes: tuple[tuple[_F, float], ...] = field(default_factory=tuple)
    pitch: float = 0.0


class _Problem:
    """The weighted residuals of a fit as a function of the parameters ``[x, y, theta(, pitch offset)]``."""

    def __init__(
        self,
        X_L: _F,
        z_l: float,
        edges: SheetEdges,
        cam: SheetCamera,
        q: _F,
        k: NDArray[np.intp],
        w: _F,
        pitch_sigma: float | None,
        offset_px: _F | None = None,
    ) -> None:
        self.X_L, self.z_l, self.edges, self.cam, self.q, self.k, self.w = X_L, z_l, edges, cam, q, k, w
        self.pitch_sigma, self.offset_px = pitch_sigma, offset_px
        self.n = 3 if pitch_sigma is None else 4

    def _weighted(self, P: _F, pitch: float) -> _F:
        """Weighted point residuals (S, M) at the poses ``P`` (S, 3) with the pitch offset ``pitch``."""
        cam = self.cam if self.pitch_sigma is None else self.cam.shift(pitch=pitch)
        return _residuals(P, self.X_L, self.z_l, self.edges, cam, self.q, self.k, self.offset_px) * self.w

    def __call__(self, u: _F) -> _F:
        r = self._weighted(u[None, :3], float(u[3]) if self.n == 4 else 0.0)[0]
        return r if self.pitch_sigma is None else np.append(r, u[3] / self.pitch_sigma)

    def jacobian(self, u: _F) -> _F:
        """Central differences of step FD_STEP; the six pose steps in one projection."""
        h, m = FD_STEP, self.q.shape[0]
        pitch = float(u[3]) if self.n == 4 else 0.0
        steps = np.vstack([np.eye(3), -np.eye(3)]) * h
        R = self._weighted(u[:3] + steps, pitch)
        J = np.zeros((m + (self.n - 3), self.n))
        J[:m, :3] = (R[:3] - R[3:]).T / (2.0 * h)
        if self.pitch_sigma is not None:  # self.n == 4
            J[:m, 3] = (self._weighted(u[None, :3], pitch + h)[0] - self._weighted(u[None, :3], pitch - h)[0]) / (2 * h)
            J[m, 3] = 1.0 / self.pitch_sigma
        return J


def _fit_from(start: _F, f: _Problem, max_iter: int, tol: float) -> tuple[_F, float, int, bool]:
    """Levenberg-Marquardt (MINPACK, :func:`scipy.optimize.least_squares`) from ``start``; returns (parameters,
    cost, function evaluations, converged)."""
    r0 = f(start)
    if not np.all(np.isfinite(r0)):
        return start, math.inf, 0, False
    try:
        sol = least_squares(
            f,
            start,
            jac=f.jacobian,
            method="lm",
            x_scale="jac",
            xtol=tol,
            ftol=tol,
            gtol=tol,
            max_nfev=max_iter * (f.n + 1),
        )
    except ValueError:  # non-finite residuals on the way (the sheet left the view)
        return start, math.inf, 0, False
    r = f(sol.x)
    cost = float(r @ r) if np.all(np.isfinite(r)) else math.inf
    return sol.x, cost, int(sol.nfev), bool(sol.success)


def estimate_pose(
    points: ArrayLike,
    edge_of: ArrayLike,
    sigma_px: ArrayLike,
    starts: ArrayLike,
    X_L: ArrayLike,
    z_l: float,
    edges: SheetEdges,
    cam: SheetCamera,
    *,
    pitch_sigma: float | None = None,
    offset_px: ArrayLike | None = None,
    noise_px: ArrayLike | None = None,
    mirror: Callable[[_F], _F] | None = None,
    max_iter: int = 50,
    tol: float = 1e-12,
    distinct: float = 1e-3,
) -> SheetFit:
    """The robot pose that best fits measured edge points to the projected sheet edges (module docstring).

    ``points`` (M, 2) pixels, ``edge_of`` (M,) their edges, ``sigma_px`` (K,) the edge-point noise per edge;
    ``starts`` (S, 3) initial poses (e.g. the paper's estimate): a fit is run from each and the modes closer
    than ``distinct`` (m / rad) merged. ``mirror`` maps a pose to its mirror image (the sheet's two-fold
    ambiguity, :func:`uncertainty.landmark.mirror_pose`): a fit is then run from the mirror of the best
    solution too, so that both modes are found wherever the starts lie (a start between them, face on, runs
    into either). With ``pitch_sigma`` (rad) the camera's pitch is
    estimated too, with a Gaussian prior of that standard deviation about the nominal pitch: a mount that is off
    in pitch then shifts the sheet's image vertically without spoiling the pose. ``offset_px`` (K,): the edge
    detector's calibrated response, where it sees each edge relative to the true one (:func:`residuals`).
    The covariance is the pose block of the inverse information of the measured points: ``(J^T W J)^-1`` at
    the solution. ``noise_px`` (K,): the edge points' actual noise per edge where ``sigma_px`` only weights the
    fit (e.g. a calibrated model, and the noise measured on the image itself); the covariance is then that of a
    weighted least-squares estimate under other noise, ``(J^T W J)^-1 J^T W R W J (J^T W J)^-1`` with ``R`` the
    points' noise variances (to first order; the pitch prior's row keeps its own). ValueError on malformed
    inputs.
    """
    q = np.asarray(points, dtype=float).reshape(-1, 2)
    k = np.asarray(edge_of, dtype=int).ravel()
    sig = np.asarray(sigma_px, dtype=float).ravel()
    if k.shape[0] != q.shape[0] or np.any(k < 0) or np.any(k >= len(edges)) or sig.shape != (len(edges),):
        raise ValueError("points, edge_of and sigma_px do not match the sheet's edges")
    if q.shape[0] < 4 or not np.all(np.isfinite(q)) or not np.all(sig > 0):
        raise ValueError("estimate_pose needs at least 4 finite edge points and positive sigmas")
    if pitch_sigma is not None and not (math.isfinite(pitch_sigma) and pitch_sigma > 0):
        raise ValueError(f"pitch_sigma must be a positive angle (rad), got {pitch_sigma!r}")
    off = None if offset_px is None else np.asarray(offset_px, dtype=float).ravel()
    noise = None if noise_px is None else np.asarray(noise_px, dtype=float).ravel()
    if noise is not None and (noise.shape != sig.shape or not np.all(noise[np.isfinite(sig)] > 0)):
        raise ValueError(f"noise_px must be {len(edges)} positive noises (pixels), one per edge")
    if off is not None and (off.shape != (len(edges),) or not np.all(np.isfinite(off))):
        raise ValueError(f"offset_px must be {len(edges)} finite offsets (pixels), one per edge")
    f = _Problem(np.asarray(X_L, dtype=float), z_l, edges, cam, q, k, 1.0 / sig[k], pitch_sigma, off)
    fits = []

    def fit_from(start: _F) -> None:
        u, c, it, ok = _fit_from(start, f, max_iter, tol)
        if math.isfinite(c):
            u[2] = float(wrap_angle(u[2]))
            fits.append((u, c, it, ok))

    for s in np.asarray(starts, dtype=float).reshape(-1, 3):
        fit_from(np.r_[s, [0.0] * (f.n - 3)])
    if not fits:
        raise ValueError("no start gave a finite fit (the sheet is not in front of the camera)")
    if mirror is not None:
        u = min(fits, key=lambda t: t[1])[0]
        fit_from(np.r_[np.asarray(mirror(u[:3]), dtype=float), u[3:]])
    fits.sort(key=lambda t: t[1])
    modes: list[tuple[_F, float]] = []
    for u, c, _, _ in fits:
        if all(np.max(np.abs(np.r_[u[:2] - m[:2], wrap_angle(u[2] - m[2])])) > distinct for m, _ in modes):
            modes.append((u[:3], c))
    best, cost, it, ok = fits[0]
    J = f.jacobian(best)
    A = np.linalg.inv(J.T @ J)
    if noise is not None:
        ratio2 = np.ones(J.shape[0])
        ratio2[: q.shape[0]] = (noise[k] / sig[k]) ** 2
        A = A @ (J.T @ (ratio2[:, None] * J)) @ A
    cov = A[:3, :3]
    return SheetFit(
        best[:3],
        0.5 * (cov + cov.T),
        float(cost),
        int(q.shape[0]),
        int(it),
        bool(ok),
        tuple(modes),
        float(best[3]) if f.n == 4 else 0.0,
    )
