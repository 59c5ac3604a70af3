"""uncertainty.shared_bias: fixes of one aid share its systematic error."""

from __future__ import annotations

import numpy as np
import pytest

from planning.graph import area95_cm2, merge_batch
from uncertainty.odometry import motion_between
from uncertainty.shared_bias import SharedBias, symmetric_sqrt


def _cov(rng, scale):
    A = rng.normal(size=(3, 3))
    return scale * (A @ A.T + 0.2 * np.eye(3))


def _posterior_by_batch(c0, steps):
    """The exact posterior covariance of the final pose given every fix, from the joint Gaussian of the final
    pose and the fixes written as linear maps of the independent noises (start, motions, one systematic
    vector per aid, frame noises) -- an independent route to what the filter computes."""
    covs = [c0]
    x = {0: np.eye(3)}  # the pose as sum over noise blocks j of x[j] n_j
    fixes, biases = [], {}
    for kind, *args in steps:
        if kind == "move":
            F, Q = args
            x = {j: F @ m for j, m in x.items()}
            covs.append(Q)
            x[len(covs) - 1] = np.eye(3)
        else:
            aid, R, S = args
            if aid not in biases:
                covs.append(np.eye(3))
                biases[aid] = len(covs) - 1
            covs.append(R)
            z = dict(x)
            z[biases[aid]] = symmetric_sqrt(S)
            z[len(covs) - 1] = np.eye(3)
            fixes.append(z)
    N = len(covs)

    def dense(m):
        return np.hstack([m.get(j, np.zeros((3, 3))) for j in range(N)])

    X, Z = dense(x), np.vstack([dense(z) for z in fixes])
    Sig = np.zeros((3 * N, 3 * N))
    for j, c in enumerate(covs):
        Sig[3 * j : 3 * j + 3, 3 * j : 3 * j + 3] = c
    Sxz = X @ Sig @ Z.T
    return X @ Sig @ X.T - Sxz @ np.linalg.solve(Z @ Sig @ Z.T, Sxz.T)


def test_the_filter_is_the_exact_posterior_of_fixes_that_share_their_aids_bias():
    rng = np.random.default_rng(3)
    poses = np.array([[0, 0, 0], [1.0, 0.2, 0.3], [2.0, 0.1, -0.2], [3.1, 0.5, 0.1]])
    steps = []
    for i, aid in enumerate(["cam", "cam", "lm", "cam"]):
        if i:
            F, Q = motion_between(poses[i - 1], poses[i], (1e-3, 1e-3), 0.5)
            steps.append(("move", F, Q))
        steps.append(("fix", aid, _cov(rng, 1e-5), _cov(rng, 4e-5)))
    c0 = np.diag([1e-4, 1e-4, 1e-3])
    belief, independent = SharedBias.start(c0), c0
    for kind, *args in steps:
        if kind == "move":
            belief = belief.moved(*args)
            independent = args[0] @ independent @ args[0].T + args[1]
        else:
            belief = belief.fused(*args)
            independent = merge_batch(independent, args[1] + args[2])
    np.testing.assert_allclose(belief.cov, _posterior_by_batch(c0, steps), rtol=1e-8, atol=1e-14)
    assert belief.aids == ("cam", "lm")
    # not an inflation: here the landmark's fix also tells the camera's bias, and the last camera fix is worth MORE
    # than an independent one (the independent merge is not even conservative)
    assert area95_cm2(belief.cov) < area95_cm2(independent)


def test_a_first_fix_of_an_aid_merges_as_eq_23_and_a_repeat_adds_only_its_frame_noise():
    rng = np.random.default_rng(8)
    C, R, S = _cov(rng, 1e-4), _cov(rng, 1e-6), _cov(rng, 1e-5)
    once = SharedBias.start(C).fused("a", R, S)
    np.testing.assert_allclose(once.cov, merge_batch(C, R + S), rtol=1e-9)
    # the same aid again at the same pose with no motion: its systematic error is already in the belief, so the
    # repeat is worth one frame's noise, not a whole independent fix
    twice = once.fused("a", R, S)
    assert area95_cm2(twice.cov) > area95_cm2(merge_batch(once.cov, R + S))
    # five fixes of one camera: merged as independent the area shrinks as if the camera's systematic error
    # averaged out; with the shared bias it stays above what the systematic part alone allows
    shared, independent = SharedBias.start(C), C
    for _ in range(5):
        shared, independent = shared.fused("a", R, S), merge_batch(independent, R + S)
    floor = merge_batch(C, S)  # the pose known up to the camera's systematic error, frame noise gone
    assert area95_cm2(independent) < 0.5 * area95_cm2(floor) < area95_cm2(shared.cov)
    with pytest.raises(ValueError, match="cov_sys"):
        once.fused("b", R, -S)


def test_the_filters_mean_errors_follow_its_covariance_where_independent_merging_is_overconfident():
    """Monte Carlo: one camera bias and one landmark bias drawn per run, fixes ``x + B u + w``, straight moves
    with noise; the filter's final error has mean NEES 3 (chi-square, 3 dof) while merging every fix as
    independent gives a NEES well above its band."""
    rng = np.random.default_rng(11)
    c0, Q = np.diag([1e-4, 1e-4, 1e-4]), np.diag([4e-6, 4e-6, 1e-6])
    R, S = np.diag([1e-6, 1e-6, 1e-6]), np.diag([2.5e-5, 1e-5, 4e-6])
    Bs, d = symmetric_sqrt(S), np.array([0.5, 0.0, 0.0])
    plan = ["cam", "move", "cam", "move", "cam", "move", "cam"]
    nees_shared, nees_independent = [], []
    for _ in range(2000):
        truth = rng.multivariate_normal(np.zeros(3), c0)
        u = {"cam": rng.standard_normal(3)}
        belief = SharedBias.start(c0)
        mean, C = np.zeros(3), c0.copy()
        for step in plan:
            if step == "move":
                truth = truth + d + rng.multivariate_normal(np.zeros(3), Q)
                belief = belief.moved(np.eye(3), Q, belief.pose + d)
                mean, C = mean + d, C + Q
                continue
            z = truth + Bs @ u[step] + rng.multivariate_normal(np.zeros(3), R)
            belief = belief.fused(step, R, S, z)
            K = C @ np.linalg.inv(C + R + S)
            mean, C = mean + K @ (z - mean), (np.eye(3) - K) @ C
        e1, e2 = belief.pose - truth, mean - truth
        nees_shared.append(e1 @ np.linalg.solve(belief.cov, e1))
        nees_independent.append(e2 @ np.linalg.solve(C, e2))
    half = 1.96 * np.sqrt(2 * 3 / 2000)  # the mean of 2000 chi-square(3) draws, 95 % band half-width
    assert abs(np.mean(nees_shared) - 3.0) < half
    assert np.mean(nees_independent) > 3.0 + 5 * half
