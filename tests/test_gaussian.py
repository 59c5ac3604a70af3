"""Tests for uncertainty.gaussian: covariance validation, compounding, merging, serialisation."""

import json

import numpy as np
import pytest

from uncertainty.gaussian import PoseEstimate, merge_information, validate_covariance
from uncertainty.se2 import compose, wrap_angle


@pytest.fixture
def rng():
    return np.random.default_rng(7)


def random_spd(rng: np.random.Generator, scales=(0.05, 0.05, 0.02)) -> np.ndarray:
    """A random SPD 3x3 matrix with standard deviations of about ``scales`` and random correlations."""
    A = rng.normal(size=(3, 3)) * np.asarray(scales)[:, None]
    return A @ A.T + np.diag(np.square(scales)) * 0.1


def random_estimate(rng: np.random.Generator, theta=None) -> PoseEstimate:
    heading = rng.uniform(-np.pi, np.pi) if theta is None else theta
    mean = np.array([rng.uniform(-5, 5), rng.uniform(-5, 5), heading])
    return PoseEstimate(mean, random_spd(rng))


def information_fusion(x1, C1, x2, C2):
    """Independent reference: information-weighted mean with the second heading unwrapped near the first."""
    I1, I2 = np.linalg.inv(C1), np.linalg.inv(C2)
    x2 = np.array(x2, dtype=float)
    x2[2] = x1[2] + wrap_angle(x2[2] - x1[2])
    C = np.linalg.inv(I1 + I2)
    x = C @ (I1 @ x1 + I2 @ x2)
    x[2] = wrap_angle(x[2])
    return x, C


def assert_pose_close(p, q, atol):
    d = np.asarray(p) - np.asarray(q)
    d[2] = wrap_angle(d[2])
    np.testing.assert_allclose(d, 0.0, atol=atol)


def min_eig(C):
    return np.linalg.eigvalsh(0.5 * (C + C.T))[0]


class TestValidateCovariance:
    def test_returns_symmetrised_copy(self):
        C = np.diag([1e-4, 2e-4, 1e-6])
        C[0, 1] = 1e-6
        C[1, 0] = 1e-6 + 1e-15
        out = validate_covariance(C)
        np.testing.assert_array_equal(out, out.T)
        out[0, 0] = 5.0
        assert C[0, 0] == 1e-4

    def test_accepts_zero_and_psd_singular(self):
        validate_covariance(np.zeros((3, 3)))
        v = np.array([1.0, 2.0, 0.5])
        validate_covariance(np.outer(v, v) * 1e-4)

    def test_wrong_shape(self):
        with pytest.raises(ValueError, match=r"C_R.*shape"):
            validate_covariance(np.eye(2), name="C_R")
        with pytest.raises(ValueError, match="shape"):
            validate_covariance(np.eye(3)[None])
        validate_covariance(np.eye(2), n=2)

    @pytest.mark.parametrize("value", [np.nan, np.inf])
    def test_not_finite(self, value):
        C = np.eye(3)
        C[2, 2] = value
        with pytest.raises(ValueError, match=r"C_R.*finite"):
            validate_covariance(C, name="C_R")

    def test_not_symmetric_reports_asymmetry(self):
        C = np.eye(3)
        C[0, 2] = 0.25
        with pytest.raises(ValueError, match=r"C_R is not symmetric.*0\.25"):
            validate_covariance(C, name="C_R")

    def test_negative_eigenvalue_reported(self):
        C = np.diag([1.0, 1.0, -0.5])
        with pytest.raises(ValueError, match=r"C_R is not positive semi-definite.*-0\.5"):
            validate_covariance(C, name="C_R")
        indefinite = np.array([[1.0, 2.0, 0.0], [2.0, 1.0, 0.0], [0.0, 0.0, 1.0]])
        with pytest.raises(ValueError, match="positive semi-definite"):
            validate_covariance(indefinite)

    def test_non_numeric(self):
        with pytest.raises(ValueError, match="numeric"):
            validate_covariance([["a"] * 3] * 3)


class TestPoseEstimate:
    def test_construction_wraps_and_freezes(self):
        e = PoseEstimate([1.0, 2.0, 1.5 * np.pi], np.eye(3))
        assert e.mean[2] == pytest.approx(-0.5 * np.pi)
        with pytest.raises(ValueError):
            e.mean[0] = 3.0
        with pytest.raises(AttributeError):
            e.cov = np.eye(3)

    @pytest.mark.parametrize("mean", [[1.0, 2.0], [[1.0, 2.0, 3.0]], [0.0, np.nan, 0.0]])
    def test_bad_mean(self, mean):
        with pytest.raises(ValueError, match="mean"):
            PoseEstimate(mean, np.eye(3))

    def test_bad_cov(self):
        with pytest.raises(ValueError, match="cov is not positive semi-definite"):
            PoseEstimate([0, 0, 0], -np.eye(3))

    def test_dict_round_trip(self, rng):
        e = random_estimate(rng)
        d = e.to_dict()
        assert set(d) == {"pose", "cov"}
        assert all(type(v) is float for v in d["pose"])
        assert all(type(v) is float for row in d["cov"] for v in row)
        back = PoseEstimate.from_dict(json.loads(json.dumps(d)))
        np.testing.assert_array_equal(back.mean, e.mean)
        np.testing.assert_array_equal(back.cov, e.cov)

    def test_from_dict_missing_key(self):
        with pytest.raises(ValueError, match="cov"):
            PoseEstimate.from_dict({"pose": [0, 0, 0]})

    def test_repr_is_concise(self):
        text = repr(PoseEstimate([1.0, 2.0, 0.5], np.diag([1e-4, 4e-4, 1e-6])))
        assert text == "PoseEstimate(pose=[1, 2, 0.5], sd=[0.01 m, 0.02 m, 0.001 rad])"


class TestCompound:
    def test_design_7_1_covariance(self, rng):
        a, b = random_estimate(rng), random_estimate(rng)
        c1, s1 = np.cos(a.mean[2]), np.sin(a.mean[2])
        x3 = compose(a.mean, b.mean)
        J1 = np.array([[1, 0, -(x3[1] - a.mean[1])], [0, 1, x3[0] - a.mean[0]], [0, 0, 1]])
        J2 = np.array([[c1, -s1, 0], [s1, c1, 0], [0, 0, 1]])
        out = a.compound(b)
        np.testing.assert_allclose(out.mean, x3)
        np.testing.assert_allclose(out.cov, J1 @ a.cov @ J1.T + J2 @ b.cov @ J2.T, rtol=1e-12, atol=1e-15)

    @staticmethod
    def monte_carlo_cov(m1, m2, joint_cov, rng, n=200_000):
        """Sample covariance of x1 ⊕ x2 for [x1, x2] ~ N([m1, m2], joint_cov), heading deviations wrapped."""
        samples = rng.multivariate_normal(np.concatenate([m1, m2]), joint_cov, size=n)
        out = compose(samples[:, :3], samples[:, 3:])
        centre = compose(m1, m2)
        d = out - centre
        d[:, 2] = wrap_angle(d[:, 2])
        d -= d.mean(axis=0)
        return d.T @ d / (n - 1)

    @staticmethod
    def assert_cov_matches(C_mc, C, tol):
        """Whitened comparison: L^-1 C_mc L^-T must be the identity within ``tol`` element-wise."""
        L = np.linalg.cholesky(C)
        W = np.linalg.solve(L, np.linalg.solve(L, C_mc).T)
        np.testing.assert_allclose(W, np.eye(3), atol=tol)

    def test_against_monte_carlo(self, rng):
        C1 = np.array([[4e-3, 1e-3, 2e-4], [1e-3, 2e-3, -1e-4], [2e-4, -1e-4, 4e-4]])
        C2 = np.array([[1e-3, -3e-4, 0], [-3e-4, 3e-3, 1e-4], [0, 1e-4, 2e-4]])
        a, b = PoseEstimate([1.0, -2.0, 2.5], C1), PoseEstimate([1.5, 0.8, -0.7], C2)
        joint = np.zeros((6, 6))
        joint[:3, :3], joint[3:, 3:] = a.cov, b.cov
        C_mc = self.monte_carlo_cov(a.mean, b.mean, joint, rng)
        self.assert_cov_matches(C_mc, a.compound(b).cov, tol=0.02)

    def test_cross_covariance_against_monte_carlo(self, rng):
        a = PoseEstimate([0.5, 0.3, -3.0], np.diag([3e-3, 2e-3, 4e-4]))
        b = PoseEstimate([2.0, -0.5, 0.4], np.diag([2e-3, 1e-3, 3e-4]))
        C12 = (
            0.6 * np.sqrt(np.outer(np.diag(a.cov), np.diag(b.cov))) * np.array([[1, 0, 0.3], [0, -1, 0], [0.2, 0, 0.8]])
        )
        joint = np.block([[a.cov, C12], [C12.T, b.cov]])
        assert min_eig(joint) > 0
        C_mc = self.monte_carlo_cov(a.mean, b.mean, joint, rng)
        C_corr = a.compound(b, cross_cov=C12).cov
        self.assert_cov_matches(C_mc, C_corr, tol=0.02)
        # Ignoring the correlation would be detectably wrong here.
        with pytest.raises(AssertionError):
            self.assert_cov_matches(C_mc, a.compound(b).cov, tol=0.02)

    def test_bad_cross_covariance(self, rng):
        a, b = random_estimate(rng), random_estimate(rng)
        with pytest.raises(ValueError, match="cross_cov"):
            a.compound(b, cross_cov=np.eye(2))
        # With both means at the origin J1 = J2 = I, so C3 = C1 + C2 - 2 I here: an impossible correlation.
        origin_a = PoseEstimate(np.zeros(3), 0.1 * np.eye(3))
        origin_b = PoseEstimate(np.zeros(3), 0.2 * np.eye(3))
        with pytest.raises(ValueError, match="compounded cov is not positive semi-definite"):
            origin_a.compound(origin_b, cross_cov=-np.eye(3))

    def test_inverse_round_trip(self, rng):
        e = random_estimate(rng)
        back = e.inverse().inverse()
        assert_pose_close(back.mean, e.mean, atol=1e-12)
        np.testing.assert_allclose(back.cov, e.cov, rtol=1e-10, atol=1e-16)
        identity = e.compound(e.inverse())
        assert_pose_close(identity.mean, np.zeros(3), atol=1e-12)

    def test_relative_to_matches_inverse_compound(self, rng):
        frame, target = random_estimate(rng), random_estimate(rng)
        rel = target.relative_to(frame)
        ref = frame.inverse().compound(target)
        assert_pose_close(rel.mean, ref.mean, atol=1e-12)
        np.testing.assert_allclose(rel.cov, ref.cov, rtol=1e-10, atol=1e-16)
        # Compounding back with an exact frame recovers the target.
        exact = PoseEstimate(frame.mean, np.zeros((3, 3)))
        back = exact.compound(target.relative_to(frame.mean))
        assert_pose_close(back.mean, target.mean, atol=1e-12)
        np.testing.assert_allclose(back.cov, target.cov, rtol=1e-10, atol=1e-16)

    def test_relative_to_bad_frame(self, rng):
        with pytest.raises(ValueError, match="frame"):
            random_estimate(rng).relative_to([1.0, 2.0])


class TestMerge:
    @pytest.mark.parametrize("theta", [0.3, np.pi - 0.01, -np.pi + 0.01])
    def test_against_information_form(self, rng, theta):
        a = random_estimate(rng, theta=theta)
        b = PoseEstimate(a.mean + rng.normal(scale=[0.05, 0.05, 0.03]), random_spd(rng))
        x_ref, C_ref = information_fusion(a.mean, a.cov, b.mean, b.cov)
        m = a.merge(b)
        assert_pose_close(m.mean, x_ref, atol=1e-10)
        np.testing.assert_allclose(m.cov, C_ref, rtol=1e-9, atol=1e-18)

    def test_heading_across_pi(self):
        a = PoseEstimate([0.0, 0.0, np.pi - 0.02], np.diag([1e-2, 1e-2, 1e-2]))
        b = PoseEstimate([0.0, 0.0, -np.pi + 0.07], np.diag([1e-2, 1e-2, 2e-2]))
        m = a.merge(b)
        # Gain 1/3 on the short-way heading difference of +0.09 rad: pi - 0.02 + 0.03, wrapped.
        expected = -np.pi + 0.01
        assert m.mean[2] == pytest.approx(expected, abs=1e-12)
        naive = (2 * a.mean[2] + b.mean[2]) / 3
        assert abs(wrap_angle(naive - expected)) > 1.0

    def test_commutative(self, rng):
        a, b = random_estimate(rng), random_estimate(rng)
        b = PoseEstimate(a.mean + np.array([0.1, -0.1, 0.05]), b.cov)
        ab, ba = a.merge(b), b.merge(a)
        assert_pose_close(ab.mean, ba.mean, atol=1e-12)
        np.testing.assert_allclose(ab.cov, ba.cov, rtol=1e-9, atol=1e-18)

    def test_never_increases_covariance(self, rng):
        for _ in range(50):
            a, b = random_estimate(rng), random_estimate(rng)
            m = a.merge(b)
            tol = 1e-12 * np.trace(a.cov + b.cov)
            assert min_eig(a.cov - m.cov) >= -tol
            assert min_eig(b.cov - m.cov) >= -tol
            assert min_eig(m.cov) >= -tol

    def test_zero_covariance_wins(self, rng):
        exact = PoseEstimate([1.0, 2.0, 3.0], np.zeros((3, 3)))
        noisy = random_estimate(rng)
        for m in (exact.merge(noisy), noisy.merge(exact)):
            assert_pose_close(m.mean, exact.mean, atol=1e-12)
            np.testing.assert_allclose(m.cov, 0.0, atol=1e-15)

    def test_singular_sum_raises(self):
        flat = np.diag([1e-4, 1e-4, 0.0])
        a = PoseEstimate([0.0, 0.0, 0.1], flat)
        b = PoseEstimate([0.1, 0.0, 0.2], flat)
        with pytest.raises(ValueError, match=r"C1 \+ C2 is singular"):
            a.merge(b)

    def test_merge_information_matches_sequential_merges(self, rng):
        base = random_estimate(rng, theta=np.pi - 0.05)
        estimates = [PoseEstimate(base.mean + rng.normal(scale=[0.05, 0.05, 0.04]), random_spd(rng)) for _ in range(4)]
        fused = merge_information(estimates)
        sequential = estimates[0]
        for e in estimates[1:]:
            sequential = sequential.merge(e)
        assert_pose_close(fused.mean, sequential.mean, atol=1e-10)
        np.testing.assert_allclose(fused.cov, sequential.cov, rtol=1e-8, atol=1e-18)
        e0, e1 = estimates[:2]
        x_ref, C_ref = information_fusion(e0.mean, e0.cov, e1.mean, e1.cov)
        two = merge_information(estimates[:2])
        assert_pose_close(two.mean, x_ref, atol=1e-10)
        np.testing.assert_allclose(two.cov, C_ref, rtol=1e-9)

    def test_merge_information_single_and_errors(self, rng):
        e = random_estimate(rng)
        single = merge_information([e])
        assert_pose_close(single.mean, e.mean, atol=1e-12)
        np.testing.assert_allclose(single.cov, e.cov, rtol=1e-10)
        with pytest.raises(ValueError, match="at least one"):
            merge_information([])
        with pytest.raises(ValueError, match="estimate 1 is singular"):
            merge_information([e, PoseEstimate([0, 0, 0], np.diag([1.0, 1.0, 0.0]))])
