"""Tests for uncertainty.odometry: closed forms against fine stepping of the Siegwart-Nourbakhsh model."""

import math

import numpy as np
import pytest

from uncertainty.ellipse import area95
from uncertainty.odometry import (
    OdometryModel,
    max_distance,
    motion_between,
    propagate_step,
    straight_segment,
    straight_segment_fq,
    turn,
    turn_q,
    turn_qs,
)
from uncertainty.se2 import wrap_angle


def random_cov(rng, scale=(0.02, 0.02, 0.01)):
    A = rng.normal(size=(3, 3)) * np.asarray(scale)[:, None]
    return A @ A.T + np.diag(np.square(scale)) * 0.1


def step_straight(pose, C, s, kr, kl, b, n):
    ds = s / n
    for _ in range(n):
        pose, C = propagate_step(pose, C, ds, ds, kr, kl, b)
    return pose, C


def step_turn(pose, C, dphi, kr, kl, b, n):
    d = 0.5 * b * dphi / n
    for _ in range(n):
        pose, C = propagate_step(pose, C, d, -d, kr, kl, b)
    return pose, C


def richardson(f, n):
    """Fine stepping with n and 2n steps, extrapolated: the step error is O(h^2)."""
    _, c1 = f(n)
    p2, c2 = f(2 * n)
    return p2, (4.0 * c2 - c1) / 3.0, c2


@pytest.mark.parametrize("kr, kl", [(1e-3, 1e-3), (1e-3, 2.5e-3)])
def test_straight_segment_matches_fine_stepping(kr, kl):
    rng = np.random.default_rng(3)
    C0 = random_cov(rng)
    heading, s, b = 0.7, 1.3, 0.5
    pose0 = np.array([1.0, 2.0, heading])
    closed = straight_segment(C0, s, heading, (kr, kl), b)
    pose, extrap, fine = richardson(lambda n: step_straight(pose0, C0, s, kr, kl, b, n), 3000)
    np.testing.assert_allclose(pose, [1.0 + s * math.cos(heading), 2.0 + s * math.sin(heading), heading], atol=1e-12)
    scale = np.abs(closed).max()
    assert np.max(np.abs(extrap - closed)) <= 1e-9 * scale
    # and plain stepping converges to it (h^2 error in the s^3 term only)
    assert np.max(np.abs(fine - closed)) <= 1e-6 * scale


def test_straight_segment_design_formulas_in_segment_frame():
    k, b, s = 1e-3, 0.5, 1.2
    c = np.array([[1e-4, 2e-5, 3e-6], [2e-5, 2e-4, -4e-6], [3e-6, -4e-6, 5e-5]])
    C = straight_segment(c, s, 0.0, k, b)
    assert C[0, 0] == pytest.approx(c[0, 0] + k * s / 2, rel=1e-14)
    assert C[0, 1] == pytest.approx(c[0, 1] + c[0, 2] * s, rel=1e-14)
    assert C[0, 2] == pytest.approx(c[0, 2], rel=1e-14)
    assert C[1, 1] == pytest.approx(c[1, 1] + 2 * c[1, 2] * s + c[2, 2] * s**2 + 2 * k * s**3 / (3 * b**2), rel=1e-14)
    assert C[1, 2] == pytest.approx(c[1, 2] + c[2, 2] * s + k * s**2 / b**2, rel=1e-14)
    assert C[2, 2] == pytest.approx(c[2, 2] + 2 * k * s / b**2, rel=1e-14)


def test_straight_fq_is_the_same_map():
    rng = np.random.default_rng(5)
    for _ in range(5):
        C = random_cov(rng)
        s, h = rng.uniform(0, 3), rng.uniform(-math.pi, math.pi)
        F, Q = straight_segment_fq(s, h, (1e-3, 2e-3), 0.45)
        np.testing.assert_allclose(
            F @ C @ F.T + Q, straight_segment(C, s, h, (1e-3, 2e-3), 0.45), rtol=1e-12, atol=1e-18
        )


def test_max_distance_design_example():
    s = max_distance(1e-4 * np.eye(3), 500.0, 1e-3, 0.5)
    assert s == pytest.approx(1.4551, abs=5e-5)
    C = straight_segment(1e-4 * np.eye(3), s, 0.0, 1e-3, 0.5)
    assert area95(C) * 1e4 == pytest.approx(500.0, rel=1e-9)
    # the two covariances of docs/planning.md
    A = np.diag([1e-4, 4e-4, 1e-6])
    B = np.diag([3e-4, 1e-4, 4e-4])
    assert max_distance(A, 500.0, 1e-3, 0.5) == pytest.approx(1.451, abs=5e-4)
    assert max_distance(B, 500.0, 1e-3, 0.5) == pytest.approx(1.342, abs=5e-4)


def test_max_distance_edges():
    assert max_distance(np.eye(3), 500.0, 1e-3, 0.5) == 0.0
    assert max_distance(np.diag([1e-4, 1e-4, 0.0]), 500.0, 0.0, 0.5) == math.inf  # nothing ever grows
    # without wheel noise a heading error alone still makes the cross-track variance grow as s^2
    assert max_distance(1e-4 * np.eye(3), 500.0, 0.0, 0.5) == pytest.approx(26.5448, abs=1e-4)
    # the heading only rotates the start covariance into the segment frame
    C = np.diag([4e-4, 1e-4, 1e-5])
    s0 = max_distance(C, 500.0, 1e-3, 0.5, heading=0.0)
    s90 = max_distance(C, 500.0, 1e-3, 0.5, heading=math.pi / 2)
    assert s0 != pytest.approx(s90)
    R = np.array([[0, -1, 0], [1, 0, 0], [0, 0, 1.0]])
    assert max_distance(R @ C @ R.T, 500.0, 1e-3, 0.5, heading=math.pi / 2) == pytest.approx(s0, rel=1e-12)


@pytest.mark.parametrize("kr, kl", [(1e-3, 1e-3), (2e-3, 0.5e-3)])
@pytest.mark.parametrize("heading, dphi", [(0.3, 1.2), (-2.5, -2.0), (3.0, 0.4)])
def test_turn_matches_fine_stepping(kr, kl, heading, dphi):
    rng = np.random.default_rng(11)
    C0 = random_cov(rng)
    b = 0.5
    pose0 = np.array([0.5, -1.0, heading])
    pose, extrap, _ = richardson(lambda n: step_turn(pose0, C0, dphi, kr, kl, b, n), 2000)
    np.testing.assert_allclose(pose[:2], pose0[:2], atol=1e-12)
    assert float(wrap_angle(pose[2] - heading - dphi)) == pytest.approx(0.0, abs=1e-12)
    closed = turn(C0, dphi, (kr, kl), b, heading)
    assert np.max(np.abs(extrap - closed)) <= 1e-9 * np.abs(closed).max()


def test_turn_heading_variance_is_design_formula():
    k, b = 1e-3, 0.5
    Q = turn_q(1.7, k, b, 0.2)
    assert Q[2, 2] == pytest.approx(k * 1.7 / b, rel=1e-14)
    assert Q[0, 2] == pytest.approx(0.0, abs=1e-18)  # equal wheels: no position-heading coupling
    # position drift: (k b / 4) * integral of u u^T over the swept headings (trace = k b |dphi| / 4)
    assert Q[0, 0] + Q[1, 1] == pytest.approx(k * b * 1.7 / 4, rel=1e-12)
    np.testing.assert_allclose(turn_q(-1.7, k, b, 1.9), Q, rtol=1e-12)  # same swept interval [0.2, 1.9]


def test_motion_between_fq_matches_stepping_and_compose_jacobian():
    rng = np.random.default_rng(2)
    kr, kl, b = 1e-3, 1.5e-3, 0.5
    a = np.array([0.2, 0.1, 2.0])
    c = np.array([1.4, 0.9, -0.4])
    F, Q = motion_between(a, c, (kr, kl), b)
    d = c[:2] - a[:2]
    np.testing.assert_allclose(F, [[1, 0, -d[1]], [0, 1, d[0]], [0, 0, 1]], atol=1e-15)
    C0 = random_cov(rng)
    beta = math.atan2(d[1], d[0])

    def stepped(n):
        pose, C = step_turn(a, C0, float(wrap_angle(beta - a[2])), kr, kl, b, n)
        pose, C = step_straight(pose, C, float(np.hypot(*d)), kr, kl, b, n)
        return step_turn(pose, C, float(wrap_angle(c[2] - beta)), kr, kl, b, n)

    pose, extrap, _ = richardson(stepped, 2000)
    np.testing.assert_allclose(pose[:2], c[:2], atol=1e-9)
    assert float(wrap_angle(pose[2] - c[2])) == pytest.approx(0.0, abs=1e-9)
    target = F @ C0 @ F.T + Q
    assert np.max(np.abs(extrap - target)) <= 1e-9 * np.abs(target).max()


def test_motion_between_same_point_is_a_turn():
    F, Q = motion_between([1, 1, 0.0], [1, 1, 1.0], 1e-3, 0.5)
    np.testing.assert_array_equal(F, np.eye(3))
    np.testing.assert_allclose(Q, turn_q(1.0, 1e-3, 0.5, 0.0))


def test_odometry_model_accepts_duck_types():
    class Odo:
        k_r, k_l, wheel_base = 1e-3, 2e-3, 0.5

    m = OdometryModel.of(Odo())
    assert m.k == (1e-3, 2e-3) and m.wheel_base == 0.5
    assert OdometryModel.of({"k_r": 1, "k_l": 1, "wheel_base": 2}).wheel_base == 2.0
    with pytest.raises(ValueError):
        OdometryModel(1e-3, 1e-3, 0.0)
    with pytest.raises(TypeError):
        OdometryModel.of(object())


def test_turns_in_a_batch_are_the_single_turns():
    rng = np.random.default_rng(7)
    dphi, heading = rng.uniform(-4.0, 4.0, 50), rng.uniform(-math.pi, math.pi, 50)
    Q = turn_qs(dphi, (1e-3, 2e-3), 0.5, heading)
    assert Q.shape == (50, 3, 3)
    for q, d, h in zip(Q, dphi, heading, strict=True):
        np.testing.assert_array_equal(q, turn_q(d, (1e-3, 2e-3), 0.5, h))
    with pytest.raises(ValueError, match="finite"):
        turn_qs([0.1, math.inf], 1e-3, 0.5, [0.0, 0.0])
