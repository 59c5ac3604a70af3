"""Differential-drive odometry covariance (docs/odometry.md; Siegwart & Nourbakhsh 2004, section 5.2.4).

The wheels report travelled distances ``ds_r``, ``ds_l`` whose errors are independent, zero-mean and
have variances ``k_r |ds_r|`` and ``k_l |ds_l|`` (``k_r``, ``k_l`` in metres, ``b`` the wheel base). One
odometry step moves the robot by ``ds = (ds_r + ds_l) / 2`` along ``a = theta + dtheta / 2`` and turns it by
``dtheta = (ds_r - ds_l) / b``; the covariance of ``[x, y, theta]`` grows as
``P' = Fp P Fp^T + Frl S Frl^T`` (:func:`propagate_step`).

Along the nominal paths the planner uses (straight segments and turns on the spot) the fine-step limit of
that recursion has a closed form, implemented here and checked against :func:`propagate_step` in the tests:

* a straight segment of length ``s`` along ``heading`` (:func:`straight_segment`): in the segment frame
  (x along the motion), with the per-metre rates ``q_s = (k_r + k_l) / 4`` (var ds), ``q_st = (k_r - k_l)
  / (2 b)`` (cov ds, dtheta) and ``q_t = (k_r + k_l) / b^2`` (var dtheta)::

      Cxx = cxx + q_s s             Cxy = cxy + cxt s + q_st s^2 / 2      Cxt = cxt + q_st s
      Cyy = cyy + 2 cyt s + ctt s^2 + q_t s^3 / 3
      Cyt = cyt + ctt s + q_t s^2 / 2                                     Ctt = ctt + q_t s

  which for ``k_r = k_l = k`` are docs/odometry.md's formulas (``k s / 2``, ``2 k s^3 / (3 b^2)``,
  ``k s^2 / b^2``, ``2 k s / b^2``). Every term but the ``s^3`` one is reproduced exactly by any number of
  steps; that one converges as ``h^2`` in the step length ``h``. The covariance is rotated into the segment
  frame, propagated and rotated back.
* a turn on the spot by ``dphi`` (:func:`turn`, ``ds_r = -ds_l = b dphi / 2``, nominal ``ds = 0`` so the
  Jacobian is the identity): ``var(theta) += (k_r + k_l) |dphi| / (2 b)``, i.e. docs/odometry.md's
  ``k |dphi| / b``. The unequal wheel errors also move the centre along the current heading ``u(a)``:
  ``C_xy += (k_r + k_l) b / 8 * int u u^T |da|`` and ``C_{xy,theta} += (k_r - k_l) / 4 * int u |da|``
  over the swept headings ``a``. The position term is small, but it is what the same step model gives in the
  limit (about 1.4 cm standard deviation for a half turn with
  ``k = 1e-3 m``, ``b = 0.5 m``), so it is kept, and ``turn`` needs the start heading.

:func:`motion_between` chains turn - drive - turn between two poses and returns ``(F, Q)`` with
``C_arrive = F C F^T + Q``. Derivation: a turn has Jacobian ``I`` (it adds ``Q_1``); a straight drive by
``d`` along ``beta`` has Jacobian ``Fd = [[1, 0, -d sin beta], [0, 1, d cos beta], [0, 0, 1]]``, which is
the compounding Jacobian ``J1`` of ``pose_a (+) relative(pose_a, pose_b)`` with respect to the start pose
(docs/odometry.md); so ``F = Fd`` and ``Q = Fd Q_1 Fd^T + Q_d + Q_2``. :func:`max_distance` gives the length
of a straight segment at which the 95 % ellipse area reaches a bound (a quartic in ``s``).

Units: metres, radians; covariances in the order ``[x, y, theta]``; the bound in cm².
``k`` arguments accept one float (``k_r = k_l = k``) or a pair ``(k_r, k_l)``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from uncertainty.ellipse import area95, chi2_quantile_2dof
from uncertainty.se2 import wrap_angle

__all__ = [
    "OdometryModel",
    "max_distance",
    "motion_between",
    "propagate_step",
    "step_jacobians",
    "step_noise",
    "straight_segment",
    "straight_segment_fq",
    "turn",
    "turn_q",
    "turn_qs",
]

_CM2_PER_M2 = 1e4
Gains = float | tuple[float, float]


@dataclass(frozen=True)
class OdometryModel:
    """Odometry noise of a differential-drive robot: wheel variances ``k_r |ds_r|``, ``k_l |ds_l|`` (m),
    wheel base ``wheel_base`` (m). Field names match ``sim.scenario.Odometry`` so either can be passed."""

    k_r: float
    k_l: float
    wheel_base: float

    def __post_init__(self) -> None:
        for name in ("k_r", "k_l", "wheel_base"):
            v = float(getattr(self, name))
            if not math.isfinite(v) or v < 0.0 or (name == "wheel_base" and v == 0.0):
                raise ValueError(
                    f"OdometryModel.{name} must be finite and {'> 0' if name == 'wheel_base' else '>= 0'}, got {v}"
                )
            object.__setattr__(self, name, v)

    @classmethod
    def of(cls, obj: Any) -> OdometryModel:
        """Return ``obj`` as an :class:`OdometryModel`: any object with ``k_r``, ``k_l``, ``wheel_base``
        (e.g. ``sim.scenario.Odometry``), or a mapping with those keys."""
        if isinstance(obj, cls):
            return obj
        if isinstance(obj, dict):
            return cls(obj["k_r"], obj["k_l"], obj["wheel_base"])
        try:
            return cls(obj.k_r, obj.k_l, obj.wheel_base)
        except AttributeError as exc:
            raise TypeError(f"odometry parameters need k_r, k_l and wheel_base, got {obj!r}") from exc

    @property
    def k(self) -> tuple[float, float]:
        """``(k_r, k_l)``."""
        return (self.k_r, self.k_l)


def _gains(k: Gains) -> tuple[float, float]:
    if np.ndim(k) == 0:  # a scalar (or a 0-d array): np.ndim does not narrow the union for mypy, hence the ignores
        kr = kl = float(k)  # type: ignore[arg-type]
    else:
        kr, kl = (float(v) for v in k)  # type: ignore[union-attr]
    if not (math.isfinite(kr) and math.isfinite(kl)) or kr < 0.0 or kl < 0.0:
        raise ValueError(f"odometry gains k must be finite and >= 0, got {k!r}")
    return kr, kl


def _base(b: float) -> float:
    b = float(b)
    if not math.isfinite(b) or b <= 0.0:
        raise ValueError(f"wheel base b must be finite and > 0, got {b}")
    return b


def _cov(C: ArrayLike, name: str = "C") -> NDArray[np.float64]:
    arr = np.array(C, dtype=float)
    if arr.shape != (3, 3) or not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be a finite 3x3 covariance, got shape {arr.shape}")
    return 0.5 * (arr + arr.T)


def _rot3(heading: float) -> NDArray[np.float64]:
    c, s = math.cos(heading), math.sin(heading)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def step_jacobians(
    pose: ArrayLike, ds_r: float, ds_l: float, b: float
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """One odometry step's new pose and its Jacobians (docs/odometry.md): ``(new_pose, Fp, Frl)``, ``Fp`` with
    respect to the pose and ``Frl`` to the wheel travels ``(ds_r, ds_l)``; see :func:`propagate_step`."""
    p = np.asarray(pose, dtype=float)
    if p.shape != (3,) or not np.all(np.isfinite(p)):
        raise ValueError(f"pose must be a finite [x, y, theta], got {p!r}")
    b = _base(b)
    ds = 0.5 * (ds_r + ds_l)
    dth = (ds_r - ds_l) / b
    a = p[2] + 0.5 * dth
    c, s = math.cos(a), math.sin(a)
    Fp = np.array([[1.0, 0.0, -ds * s], [0.0, 1.0, ds * c], [0.0, 0.0, 1.0]])
    h = ds / (2.0 * b)
    Frl = np.array([[0.5 * c - h * s, 0.5 * c + h * s], [0.5 * s + h * c, 0.5 * s - h * c], [1.0 / b, -1.0 / b]])
    new = np.array([p[0] + ds * c, p[1] + ds * s, float(wrap_angle(p[2] + dth))])
    return new, Fp, Frl


def step_noise(Frl: ArrayLike, ds_r: float, ds_l: float, k_r: float, k_l: float) -> NDArray[np.float64]:
    """The covariance ``Frl S Frl^T`` a step adds, ``S = diag(k_r |ds_r|, k_l |ds_l|)`` (:func:`propagate_step`)."""
    kr, kl = _gains((k_r, k_l))
    F = np.asarray(Frl, dtype=float)
    return F @ np.diag([kr * abs(ds_r), kl * abs(ds_l)]) @ F.T


def propagate_step(
    pose: ArrayLike, P: ArrayLike, ds_r: float, ds_l: float, k_r: float, k_l: float, b: float
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """One odometry step of a differential-drive robot (docs/odometry.md, Siegwart & Nourbakhsh 5.2.4).

    ``pose = [x, y, theta]``, ``P`` its 3x3 covariance, ``ds_r``/``ds_l`` the wheel travels (m). Returns the
    new pose ``[x + ds cos a, y + ds sin a, theta + dtheta]`` (theta wrapped) with ``a = theta + dtheta/2``
    and its covariance ``Fp P Fp^T + Frl S Frl^T``, ``S = diag(k_r |ds_r|, k_l |ds_l|)``.
    """
    P = _cov(P, "P")
    new, Fp, Frl = step_jacobians(pose, ds_r, ds_l, b)
    P2 = Fp @ P @ Fp.T + step_noise(Frl, ds_r, ds_l, k_r, k_l)
    return new, 0.5 * (P2 + P2.T)


def _straight_local(c: NDArray[np.float64], s: float, kr: float, kl: float, b: float) -> NDArray[np.float64]:
    """Closed-form straight segment in the segment frame (module docstring)."""
    qs, qst, qt = (kr + kl) / 4.0, (kr - kl) / (2.0 * b), (kr + kl) / (b * b)
    C = np.empty((3, 3))
    C[0, 0] = c[0, 0] + qs * s
    C[0, 1] = c[0, 1] + c[0, 2] * s + 0.5 * qst * s * s
    C[0, 2] = c[0, 2] + qst * s
    C[1, 1] = c[1, 1] + 2.0 * c[1, 2] * s + c[2, 2] * s * s + qt * s**3 / 3.0
    C[1, 2] = c[1, 2] + c[2, 2] * s + 0.5 * qt * s * s
    C[2, 2] = c[2, 2] + qt * s
    C[1, 0], C[2, 0], C[2, 1] = C[0, 1], C[0, 2], C[1, 2]
    return C


def straight_segment(C: ArrayLike, s: float, heading: float, k: Gains, b: float) -> NDArray[np.float64]:
    """Covariance after driving a straight segment of length ``s`` (m, >= 0) along ``heading`` (rad),
    from covariance ``C`` (world frame), in closed form (module docstring, docs/odometry.md)."""
    C = _cov(C)
    s = float(s)
    if not math.isfinite(s) or s < 0.0:
        raise ValueError(f"segment length s must be finite and >= 0, got {s}")
    kr, kl = _gains(k)
    b = _base(b)
    R = _rot3(float(heading))
    out = R @ _straight_local(R.T @ C @ R, s, kr, kl, b) @ R.T
    return 0.5 * (out + out.T)


def straight_segment_fq(
    s: float, heading: float, k: Gains, b: float
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """``(F, Q)`` of a straight segment: ``straight_segment(C, ...) == F C F^T + Q`` for every ``C``.

    ``F = [[1, 0, -s sin h], [0, 1, s cos h], [0, 0, 1]]`` (compounding Jacobian w.r.t. the start pose),
    ``Q = straight_segment(0, ...)``.
    """
    F = np.eye(3)
    F[0, 2] = -float(s) * math.sin(heading)
    F[1, 2] = float(s) * math.cos(heading)
    return F, straight_segment(np.zeros((3, 3)), s, heading, k, b)


def turn_q(dphi: float, k: Gains, b: float, heading: float) -> NDArray[np.float64]:
    """Covariance added by turning on the spot by ``dphi`` (rad) from ``heading`` (module docstring)."""
    return turn_qs(np.array([float(dphi)]), k, b, np.array([float(heading)]))[0]


def turn_qs(dphi: ArrayLike, k: Gains, b: float, heading: ArrayLike) -> NDArray[np.float64]:
    """:func:`turn_q` of each turn by ``dphi`` (n,) from ``heading`` (n,): (n, 3, 3)."""
    kr, kl = _gains(k)
    b = _base(b)
    d = np.asarray(dphi, dtype=float).reshape(-1)
    h = np.asarray(heading, dtype=float).reshape(-1)
    if not np.all(np.isfinite(d)):
        raise ValueError(f"turn angle must be finite, got {d[~np.isfinite(d)][0]}")
    lo, hi = np.minimum(h, h + d), np.maximum(h, h + d)
    w = hi - lo
    sin2 = np.sin(2.0 * hi) - np.sin(2.0 * lo)
    icc, iss = 0.5 * w + 0.25 * sin2, 0.5 * w - 0.25 * sin2
    s_hi, s_lo = np.sin(hi), np.sin(lo)
    ics = 0.5 * (s_hi**2 - s_lo**2)
    ic, is_ = s_hi - s_lo, np.cos(lo) - np.cos(hi)
    qs, qst, qt = (kr + kl) * b / 8.0, (kr - kl) / 4.0, (kr + kl) / (2.0 * b)
    return np.stack(
        [qs * icc, qs * ics, qst * ic, qs * ics, qs * iss, qst * is_, qst * ic, qst * is_, qt * w], axis=-1
    ).reshape(-1, 3, 3)


def turn(C: ArrayLike, dphi: float, k: Gains, b: float, heading: float) -> NDArray[np.float64]:
    """Covariance after turning on the spot by ``dphi`` (rad, sign = direction) starting at ``heading``.

    ``var(theta)`` grows by ``(k_r + k_l) |dphi| / (2 b)`` (``k |dphi| / b``, docs/odometry.md); the position
    block by the small centre drift of the module docstring (the only part that depends on ``heading``).
    The Jacobian of a turn is the identity, so this is ``C + turn_q(...)``.
    """
    return _cov(C) + turn_q(dphi, k, b, heading)


def motion_between(
    pose_a: ArrayLike, pose_b: ArrayLike, k: Gains, b: float, eps: float = 1e-12
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """``(F, Q)`` of the turn - drive - turn motion from ``pose_a`` to ``pose_b``: ``C_b = F C_a F^T + Q``.

    The robot turns on the spot (the shorter way) from ``theta_a`` to the bearing ``beta`` of ``pose_b``,
    drives straight the distance ``d``, and turns from ``beta`` to ``theta_b``; when ``d <= eps`` it only
    turns from ``theta_a`` to ``theta_b``. ``F`` is the compounding Jacobian with respect to the start pose,
    ``[[1, 0, -(y_b - y_a)], [0, 1, x_b - x_a], [0, 0, 1]]``; ``Q = Fd Q_turn1 Fd^T + Q_drive + Q_turn2``.
    """
    a = np.asarray(pose_a, dtype=float)
    c = np.asarray(pose_b, dtype=float)
    if a.shape != (3,) or c.shape != (3,) or not (np.all(np.isfinite(a)) and np.all(np.isfinite(c))):
        raise ValueError("pose_a and pose_b must be finite [x, y, theta]")
    dx, dy = c[0] - a[0], c[1] - a[1]
    d = math.hypot(dx, dy)
    if d <= eps:
        return np.eye(3), turn_q(float(wrap_angle(c[2] - a[2])), k, b, a[2])
    beta = math.atan2(dy, dx)
    Q1 = turn_q(float(wrap_angle(beta - a[2])), k, b, a[2])
    Fd, Qd = straight_segment_fq(d, beta, k, b)
    Q2 = turn_q(float(wrap_angle(c[2] - beta)), k, b, beta)
    Q = Fd @ Q1 @ Fd.T + Qd + Q2
    return Fd, 0.5 * (Q + Q.T)


def max_distance(C0: ArrayLike, cmax_cm2: float, k: Gains, b: float, heading: float = 0.0) -> float:
    """Length ``s*`` (m) of a straight segment along ``heading`` after which the 95 % ellipse area of the
    covariance, starting from ``C0``, first reaches ``cmax_cm2`` (cm²).

    The determinant of the xy block is a quartic in ``s`` (module docstring); ``s*`` is its smallest
    non-negative crossing of ``(cmax / (pi k95))^2``. Returns 0.0 when ``C0`` is already at or above the
    bound and ``inf`` when the bound is never reached (no odometry noise).
    Example (docs/odometry.md): ``k = 1e-3``, ``b = 0.5``, ``C0 = 1e-4 I``, 500 cm² -> 1.4551 m.
    """
    C = _cov(C0, "C0")
    cmax = float(cmax_cm2)
    if not math.isfinite(cmax) or cmax <= 0.0:
        raise ValueError(f"cmax_cm2 must be finite and > 0, got {cmax_cm2}")
    kr, kl = _gains(k)
    b = _base(b)
    if float(area95(C)) * _CM2_PER_M2 >= cmax:
        return 0.0
    target = (cmax / _CM2_PER_M2 / (math.pi * chi2_quantile_2dof(0.95))) ** 2
    R = _rot3(float(heading))
    c = R.T @ C @ R
    qs, qst, qt = (kr + kl) / 4.0, (kr - kl) / (2.0 * b), (kr + kl) / (b * b)
    P = np.polynomial.Polynomial
    cxx = P([c[0, 0], qs])
    cxy = P([c[0, 1], c[0, 2], 0.5 * qst])
    cyy = P([c[1, 1], 2.0 * c[1, 2], c[2, 2], qt / 3.0])
    g = cxx * cyy - cxy * cxy - target
    roots = [
        r.real
        for r in np.asarray(g.roots(), dtype=complex)  # real coefficients: float or complex roots
        if abs(r.imag) <= 1e-9 * max(1.0, abs(r)) and r.real > 0.0
    ]
    if not roots:
        return math.inf
    s = min(roots)
    dg = g.deriv()
    for _ in range(3):  # polish the root with Newton steps
        d = dg(s)
        if d == 0.0:
            break
        s -= g(s) / d
    return float(s)
