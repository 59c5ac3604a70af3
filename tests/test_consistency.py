"""Tests for uncertainty.consistency (docs/consistency.md) and uncertainty.unscented: closed forms and simulated
ensembles with known answers (fixed seeds)."""

import math

import numpy as np
import pytest
from scipy import stats

from uncertainty.consistency import (
    area_ratio,
    binomial_interval,
    classify,
    inside_fraction,
    mean_nees_band,
    nees,
    separate_outliers,
    sigma_theta_ratio,
    variance_ratio_band,
    whiten,
    whole_matrix_test,
)
from uncertainty.unscented import sigma_points, unscented_transform


def random_spd(rng, n=3, batch=()):
    A = rng.normal(size=(*batch, n, n))
    return A @ np.swapaxes(A, -1, -2) + 0.3 * np.eye(n)


def draw(rng, covs):
    """One error per covariance: e_i ~ N(0, covs[i])."""
    L = np.linalg.cholesky(covs)
    return (L @ rng.normal(size=(covs.shape[0], covs.shape[1], 1)))[..., 0]


# ----------------------------------------------------------------------------------------------- NEES
class TestNees:
    def test_band_pins_design_numbers(self):
        for (n, N), (lo, hi) in {
            (3, 100): (2.54, 3.50),
            (3, 500): (2.79, 3.22),
            (3, 1000): (2.85, 3.15),
            (2, 100): (1.63, 2.41),
        }.items():
            band = mean_nees_band(n, N)
            assert band == pytest.approx((lo, hi), abs=0.006)
        assert variance_ratio_band(500) == pytest.approx((0.88, 1.13), abs=0.006)

    def test_band_bad_input(self):
        with pytest.raises(ValueError, match="n >= 1"):
            mean_nees_band(3, 0)
        with pytest.raises(ValueError, match="probability"):
            mean_nees_band(3, 10, 1.0)

    def test_matches_explicit_inverse(self):
        rng = np.random.default_rng(1)
        C = random_spd(rng, 3, (50,))
        e = rng.normal(size=(50, 3))
        expected = np.einsum("ij,ijk,ik->i", e, np.linalg.inv(C), e)
        np.testing.assert_allclose(nees(e, C), expected, rtol=1e-10)
        z = whiten(e, C)
        np.testing.assert_allclose(np.einsum("ij,ij->i", z, z), expected, rtol=1e-10)

    def test_shape_errors(self):
        with pytest.raises(ValueError, match=r"covs must have shape"):
            nees(np.zeros((4, 3)), np.zeros((4, 2, 2)))
        with pytest.raises(ValueError, match="finite"):
            nees(np.full((1, 3), np.nan), np.eye(3)[None])

    def test_consistent_ensemble_in_band_95_percent_of_seeds(self):
        # 400 campaigns of N = 100 trials with random covariances: the band covers ~95 % of them.
        rng = np.random.default_rng(7)
        N, reps = 100, 400
        band = mean_nees_band(3, N)
        inside = 0
        for _ in range(reps):
            C = random_spd(rng, 3, (N,))
            m = float(np.mean(nees(draw(rng, C), C)))
            inside += classify(m, band) == "consistent"
        rate = inside / reps
        assert 0.92 <= rate <= 0.98, rate

    def test_scaled_covariances_classified(self):
        rng = np.random.default_rng(3)
        C = random_spd(rng, 3, (500,))
        e = draw(rng, C)
        band = mean_nees_band(3, 500)
        assert classify(float(np.mean(nees(e, C))), band) == "consistent"
        assert classify(float(np.mean(nees(e, 2.0 * C))), band) == "conservative"
        assert classify(float(np.mean(nees(e, 0.5 * C))), band) == "optimistic"
        with pytest.raises(ValueError, match="finite"):
            classify(math.nan, band)


# ----------------------------------------------------------------------------------------------- whole matrix
class TestWholeMatrix:
    def test_catches_right_trace_wrong_shape(self):
        # errors ~ N(0, diag(1.8, 0.2, 1.0)) against a predicted identity: E[NEES] = 3, the mean NEES passes,
        # the whole-matrix test does not.
        rng = np.random.default_rng(11)
        N = 500
        truth = np.diag([1.8, 0.2, 1.0])
        e = rng.multivariate_normal(np.zeros(3), truth, size=N)
        C = np.broadcast_to(np.eye(3), (N, 3, 3))
        assert classify(float(np.mean(nees(e, C))), mean_nees_band(3, N)) == "consistent"
        test = whole_matrix_test(e, C)
        assert test.dof == 6
        assert test.p_value < 1e-6
        assert whole_matrix_test(e, np.broadcast_to(truth, (N, 3, 3))).p_value > 0.01

    def test_null_rejection_rate_near_5_percent(self):
        rng = np.random.default_rng(5)
        N, reps = 200, 300
        rejected = 0
        for _ in range(reps):
            C = random_spd(rng, 3, (N,))
            rejected += whole_matrix_test(draw(rng, C), C).p_value < 0.05
        assert 0.02 <= rejected / reps <= 0.09

    def test_statistic_closed_form(self):
        rng = np.random.default_rng(2)
        e = rng.normal(size=(40, 2))
        C = np.broadcast_to(np.diag([4.0, 0.25]), (40, 2, 2))
        z = e / np.array([2.0, 0.5])
        S = z.T @ z / 40
        lam = 40 * (np.trace(S) - np.log(np.linalg.det(S)) - 2)
        test = whole_matrix_test(e, C)
        assert test.lam == pytest.approx(lam, rel=1e-10)
        assert test.p_value == pytest.approx(stats.chi2.sf(lam, 3), rel=1e-10)


# ----------------------------------------------------------------------------------------------- ellipse stats
class TestInsideAndRatios:
    def test_clopper_pearson_closed_forms(self):
        b = binomial_interval(0, 10)
        assert (b.lo, b.hi) == pytest.approx((0.0, 1 - 0.025**0.1), abs=1e-12)
        b = binomial_interval(20, 20)
        assert (b.lo, b.hi) == pytest.approx((0.025 ** (1 / 20), 1.0), abs=1e-12)
        b = binomial_interval(95, 100)
        assert b.fraction == 0.95 and b.lo < 0.95 < b.hi
        # equal-tailed: P(X >= k | lo) = 0.025 and P(X <= k | hi) = 0.025
        assert stats.binom.sf(94, 100, b.lo) == pytest.approx(0.025, rel=1e-8)
        assert stats.binom.cdf(95, 100, b.hi) == pytest.approx(0.025, rel=1e-8)
        with pytest.raises(ValueError, match="0 <= k <= N"):
            binomial_interval(5, 4)

    def test_inside_fraction_of_consistent_and_scaled(self):
        # the Clopper-Pearson interval of 200 consistent trials covers 0.95 in >= 95 % of 300 campaigns
        rng = np.random.default_rng(9)
        covered = 0
        for _ in range(300):
            C = random_spd(rng, 3, (200,))
            b = inside_fraction(draw(rng, C)[:, :2], C)
            covered += b.lo <= 0.95 <= b.hi
        assert covered / 300 >= 0.93
        C = random_spd(rng, 3, (2000,))
        e = draw(rng, C)
        assert inside_fraction(e, 0.25 * C).hi < 0.95  # optimistic ellipses hold fewer truths
        assert inside_fraction(e, 4.0 * C).lo > 0.95

    def test_area_and_sigma_theta_ratios(self):
        rng = np.random.default_rng(4)
        C0 = random_spd(rng, 3)
        C = np.broadcast_to(C0, (4000, 3, 3))
        e = draw(rng, 2.0 * np.asarray(C))  # errors twice the predicted covariance
        assert area_ratio(e, C) == pytest.approx(2.0, rel=0.05)  # area ~ sqrt(det) of the 2x2 block
        assert sigma_theta_ratio(e[:, 2], C[:, 2, 2]) == pytest.approx(math.sqrt(2.0), rel=0.03)
        with pytest.raises(ValueError, match="at least 3"):
            area_ratio(e[:2], C[:2])


# ----------------------------------------------------------------------------------------------- outliers
class TestOutliers:
    def test_consistent_ensemble_has_no_outliers(self):
        rng = np.random.default_rng(13)
        false = 0
        for _ in range(20):
            C = random_spd(rng, 3, (200,))
            false += separate_outliers(draw(rng, C), C).n_outliers
        assert false <= 3  # expected 20 * 200 * 1e-4 = 0.4

    def test_injected_and_flagged_outliers_are_counted_apart(self):
        rng = np.random.default_rng(17)
        N = 200
        C = random_spd(rng, 3, (N,))
        e = draw(rng, C)
        far = rng.choice(N, 6, replace=False)
        e[far] = 40.0 * draw(rng, C[far])
        flags = np.zeros(N, dtype=bool)
        flags[[0, 1]] = True
        split = separate_outliers(e, C, flags)
        assert set(np.flatnonzero(split.far)) == set(far) - {0, 1}
        assert split.flagged[[0, 1]].all() and not split.inlier[[0, 1]].any()
        assert split.n_outliers == len(set(far) | {0, 1})
        kept = split.inlier
        assert classify(float(np.mean(nees(e[kept], C[kept]))), mean_nees_band(3, int(kept.sum()))) == "consistent"

    def test_optimistic_model_is_not_swallowed_by_outliers(self):
        # errors 10x the predicted standard deviation: the predicted-covariance rule would call them all
        # outliers; the ensemble rule keeps them and the model is found optimistic.
        rng = np.random.default_rng(19)
        C = random_spd(rng, 3, (300,))
        e = 10.0 * draw(rng, C)
        split = separate_outliers(e, C)
        assert split.n_outliers <= 1
        assert np.mean(nees(e, C) > stats.chi2.ppf(0.9999, 3)) > 0.5
        m = float(np.mean(nees(e[split.inlier], C[split.inlier])))
        assert classify(m, mean_nees_band(3, int(split.inlier.sum()))) == "optimistic"


# ----------------------------------------------------------------------------------------------- unscented
class TestUnscented:
    def test_weights_and_points(self):
        P = np.diag([4.0, 1.0])
        pts, wm, wc = sigma_points([1.0, 2.0], P)
        assert pts.shape == (5, 2) and wm.sum() == pytest.approx(1.0) and np.all(wc >= 0)
        np.testing.assert_allclose(wm @ pts, [1.0, 2.0], atol=1e-12)
        np.testing.assert_allclose(((pts - [1, 2]).T * wc) @ (pts - [1, 2]), P, atol=1e-12)
        with pytest.raises(ValueError, match="positive definite"):
            sigma_points([0.0, 0.0], np.diag([1.0, -1.0]))

    @pytest.mark.parametrize("theta0", [0.3, math.pi - 0.05])
    def test_linear_map_is_exact(self, theta0):
        rng = np.random.default_rng(23)
        A = rng.normal(size=(3, 5))
        b = np.array([1.0, -2.0, theta0])
        mu = rng.normal(size=5) * 0.01
        P = random_spd(rng, 5) * 1e-3
        res = unscented_transform(lambda X: X @ A.T + b, mu, P)
        expected = A @ mu + b
        assert res.mean[:2] == pytest.approx(expected[:2], abs=1e-12)
        assert math.remainder(res.mean[2] - expected[2], 2 * math.pi) == pytest.approx(0.0, abs=1e-12)
        np.testing.assert_allclose(res.cov, A @ P @ A.T, atol=1e-12)

    def test_heading_near_pi_wraps(self):
        # theta = pi + x: sigma points on both sides of +-pi average to pi, not 0
        res = unscented_transform(lambda X: np.column_stack([X[:, 0], X[:, 0], math.pi + X[:, 0]]), [0.0], [[0.04]])
        assert abs(abs(res.mean[2]) - math.pi) < 1e-12
        assert res.cov[2, 2] == pytest.approx(0.04, rel=1e-12)

    def test_quadratic_is_exact(self):
        # y = x^2, x ~ N(mu, s^2): E y = mu^2 + s^2, var y = 4 mu^2 s^2 + 2 s^4; first order misses 2 s^4
        mu, s2 = 1.5, 0.3
        res = unscented_transform(lambda X: np.column_stack([X[:, 0] ** 2, X[:, 0], 0 * X[:, 0]]), [mu], [[s2]])
        assert res.mean[0] == pytest.approx(mu**2 + s2, rel=1e-12)
        assert res.cov[0, 0] == pytest.approx(4 * mu**2 * s2 + 2 * s2**2, rel=1e-12)
        assert res.cov[0, 1] == pytest.approx(2 * mu * s2, rel=1e-12)

    def test_nonlinear_against_monte_carlo(self):
        # range-bearing to pose, nonlinear in the bearing (sigma 0.25 rad): the UT mean follows the Monte Carlo
        # mean where the first-order mean (f of the mean) is off by 6 cm; the covariance within 8 %.
        def f(X):
            r, phi = X[:, 0], X[:, 1]
            return np.column_stack([r * np.cos(phi), r * np.sin(phi), 2.0 * phi])

        mu = np.array([2.0, 0.4])
        P = np.array([[0.04, 0.007], [0.007, 0.25**2]])
        rng = np.random.default_rng(29)
        Y = f(rng.multivariate_normal(mu, P, size=400_000))
        mc_mean = Y.mean(axis=0)
        mc_cov = np.cov(Y, rowvar=False)
        res = unscented_transform(f, mu, P)
        scale = np.sqrt(np.outer(np.diag(mc_cov), np.diag(mc_cov)))
        assert np.max(np.abs(res.cov - mc_cov) / scale) < 0.08
        assert np.abs(res.mean - mc_mean).max() < 0.002
        assert np.abs(f(mu[None])[0, :2] - mc_mean[:2]).max() > 0.05
