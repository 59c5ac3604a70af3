"""Tests for uncertainty.ellipse: eq. 15-17 axes, angle and area, containment, vectorised areas."""

import math

import numpy as np
import pytest

from uncertainty.ellipse import Ellipse, area95, chi2_quantile_2dof, ellipse, ellipse_points

K95 = 5.991464547107979  # chi-square 0.95 quantile, 2 degrees of freedom


@pytest.fixture
def rng():
    return np.random.default_rng(1234)


def random_spd2(rng: np.random.Generator) -> np.ndarray:
    A = rng.normal(scale=0.1, size=(2, 2))
    return A @ A.T + 1e-6 * np.eye(2)


def random_cov_batch(rng: np.random.Generator, shape, n=3) -> np.ndarray:
    A = rng.normal(scale=0.05, size=(*shape, n, n))
    return A @ np.swapaxes(A, -1, -2)


def angle_between_axes(a, b):
    """Angle between two undirected axes given by their angles (rad), in [0, pi/2]."""
    return abs(math.remainder(a - b, math.pi))


class TestChi2:
    def test_95(self):
        assert chi2_quantile_2dof(0.95) == pytest.approx(K95, rel=1e-12)
        assert chi2_quantile_2dof(0.95) == pytest.approx(5.9915, abs=5e-5)

    @pytest.mark.parametrize("p", [1e-6, 0.3935, 0.5, 0.99, 1 - 1e-12])
    def test_inverts_cdf(self, p):
        # The chi-square CDF with 2 degrees of freedom is 1 - exp(-k / 2).
        assert 1 - math.exp(-chi2_quantile_2dof(p) / 2) == pytest.approx(p, rel=1e-9)

    @pytest.mark.parametrize("p", [0.0, 1.0, -0.1, 1.5, float("nan")])
    def test_bad_p(self, p):
        with pytest.raises(ValueError, match=r"probability p .*\(0, 1\)"):
            chi2_quantile_2dof(p)
        with pytest.raises(ValueError, match="probability p"):
            ellipse(np.eye(2), p=p)
        with pytest.raises(ValueError, match="probability p"):
            area95(np.eye(2), p=p)


class TestEllipse:
    def test_against_eigendecomposition(self, rng):
        for _ in range(200):
            C = random_spd2(rng)
            p = rng.uniform(0.05, 0.999)
            k = chi2_quantile_2dof(p)
            lam, vec = np.linalg.eigh(C)
            e = ellipse(C, p)
            assert e.a_major == pytest.approx(math.sqrt(k * lam[1]), rel=1e-9)
            assert e.a_minor == pytest.approx(math.sqrt(k * lam[0]), rel=1e-7)
            assert angle_between_axes(e.angle, math.atan2(vec[1, 1], vec[0, 1])) < 1e-9
            assert -math.pi / 2 < e.angle <= math.pi / 2
            assert e.area == pytest.approx(math.pi * k * math.sqrt(np.linalg.det(C)), rel=1e-9)
            assert e.area == pytest.approx(math.pi * e.a_major * e.a_minor, rel=1e-9)

    def test_diagonal(self):
        e = ellipse(np.diag([4e-4, 1e-4]))
        expected = (math.sqrt(K95 * 4e-4), math.sqrt(K95 * 1e-4), 0.0)
        assert (e.a_major, e.a_minor, e.angle) == pytest.approx(expected)
        tall = ellipse(np.diag([1e-4, 4e-4]))
        assert tall.angle == pytest.approx(math.pi / 2)
        assert tall.a_major == pytest.approx(e.a_major)

    def test_isotropic(self):
        e = ellipse(np.diag([2.5e-3, 2.5e-3, 1e-4]))
        assert e.a_major == pytest.approx(e.a_minor)
        assert e.a_major == pytest.approx(math.sqrt(K95 * 2.5e-3))
        assert math.isfinite(e.angle)
        assert e.area == pytest.approx(math.pi * K95 * 2.5e-3)

    def test_diagonal_45_degrees(self):
        # Equal variances with positive correlation: eq. 15 with a plain arctan would divide by zero.
        e = ellipse(np.array([[2.0, 1.0], [1.0, 2.0]]))
        assert e.angle == pytest.approx(math.pi / 4)
        assert ellipse(np.array([[2.0, -1.0], [-1.0, 2.0]])).angle == pytest.approx(-math.pi / 4)

    def test_thin_and_degenerate(self):
        v = np.array([math.cos(0.3), math.sin(0.3)])
        line = ellipse(np.outer(v, v) * 1e-2)
        assert line.a_minor < 1e-7 * line.a_major  # only rounding in det C_xy is left
        assert line.angle == pytest.approx(0.3)
        assert line.area < 1e-7 * math.pi * line.a_major**2
        point = ellipse(np.zeros((2, 2)))
        assert (point.a_major, point.a_minor, point.area) == (0.0, 0.0, 0.0)

    def test_3x3_uses_xy_block(self, rng):
        C2 = random_spd2(rng)
        C3 = np.zeros((3, 3))
        C3[:2, :2], C3[2, 2] = C2, 0.3
        C3[0, 2] = C3[2, 0] = 0.01
        assert ellipse(C3) == ellipse(C2)

    def test_design_7_3_500_cm2(self):
        assert 500.0 / (math.pi * K95) == pytest.approx(26.6, abs=0.05)  # sqrt(det C_xy) in cm²
        sqrt_det_m2 = 26.6e-4
        at_limit = ellipse(np.diag([sqrt_det_m2 * 2.0, sqrt_det_m2 / 2.0]))
        assert at_limit.area_cm2 == pytest.approx(500.0, abs=1.0)
        assert ellipse(np.diag([26.5e-4] * 2)).area_cm2 < 500.0 < ellipse(np.diag([26.7e-4] * 2)).area_cm2

    def test_is_frozen(self):
        e = ellipse(np.eye(2))
        assert isinstance(e, Ellipse)
        with pytest.raises(AttributeError):
            e.area = 0.0

    @pytest.mark.parametrize(
        ("cov", "word"),
        [
            (np.eye(4), "shape"),
            (np.ones(3), "shape"),
            ([[1.0, 0.5], [0.0, 1.0]], "symmetric"),
            ([[1.0, 0.0], [0.0, -1.0]], "positive semi-definite"),
            ([[np.nan, 0.0], [0.0, 1.0]], "finite"),
        ],
    )
    def test_bad_covariance(self, cov, word):
        with pytest.raises(ValueError, match=word):
            ellipse(cov)


class TestContainment:
    def test_95_percent_of_samples_inside(self, rng):
        C = np.array([[9e-4, -4e-4], [-4e-4, 3e-4]])
        n = 100_000
        samples = rng.multivariate_normal([0.0, 0.0], C, size=n)
        e = ellipse(C, 0.95)
        c, s = math.cos(e.angle), math.sin(e.angle)
        u = c * samples[:, 0] + s * samples[:, 1]
        v = -s * samples[:, 0] + c * samples[:, 1]
        inside = np.mean((u / e.a_major) ** 2 + (v / e.a_minor) ** 2 <= 1.0)
        assert abs(inside - 0.95) < 4 * math.sqrt(0.95 * 0.05 / n)

    def test_ellipse_points_on_boundary(self, rng):
        C = random_spd2(rng)
        mean = np.array([1.5, -2.0])
        pts = ellipse_points(mean, C, p=0.9, n=50)
        assert pts.shape == (50, 2)
        d = pts - mean
        mahalanobis2 = np.einsum("ni,ij,nj->n", d, np.linalg.inv(C), d)
        np.testing.assert_allclose(mahalanobis2, chi2_quantile_2dof(0.9), rtol=1e-9)
        np.testing.assert_allclose(pts.mean(axis=0), mean, atol=1e-12)
        # Counter-clockwise: positive signed (shoelace) area equal to the polygon inscribed in the ellipse.
        x, y = d[:, 0], d[:, 1]
        shoelace = 0.5 * np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y)
        inscribed = ellipse(C, 0.9).area * 50 / (2 * math.pi) * math.sin(2 * math.pi / 50)
        assert shoelace == pytest.approx(inscribed, rel=1e-9)

    def test_ellipse_points_validation(self):
        with pytest.raises(ValueError, match="mean_xy"):
            ellipse_points([0.0, 0.0, 0.0], np.eye(2))
        with pytest.raises(ValueError, match="n must"):
            ellipse_points([0.0, 0.0], np.eye(2), n=2)


class TestArea95:
    @pytest.mark.parametrize(("shape", "n"), [((4, 5), 3), ((7,), 2), ((), 3)])
    def test_equals_scalar(self, rng, shape, n):
        C = random_cov_batch(rng, shape, n)
        areas = area95(C)
        assert areas.shape == shape
        expected = np.array([ellipse(c).area for c in C.reshape(-1, n, n)]).reshape(shape)
        np.testing.assert_allclose(areas, expected, rtol=1e-10, atol=1e-16)
        np.testing.assert_allclose(area95(C, p=0.5), areas * chi2_quantile_2dof(0.5) / K95, rtol=1e-12)

    def test_large_batch(self, rng):
        C = random_cov_batch(rng, (1000, 1000), 2)
        areas = area95(C)
        i, j = 123, 987
        assert areas[i, j] == pytest.approx(ellipse(C[i, j]).area, rel=1e-10)

    @pytest.mark.parametrize("bad_shape", [(3, 2), (4, 4), (2,), (5, 1, 1)])
    def test_bad_shape(self, bad_shape):
        with pytest.raises(ValueError, match="shape"):
            area95(np.zeros(bad_shape))

    def test_bad_values(self, rng):
        C = random_cov_batch(rng, (10,), 3)
        C[3, 1, 1] = np.nan
        with pytest.raises(ValueError, match="non-finite"):
            area95(C)
        C = random_cov_batch(rng, (10,), 3)
        C[4, 0, 1] += 1e-3
        with pytest.raises(ValueError, match="symmetric"):
            area95(C)
        C = random_cov_batch(rng, (10,), 2)
        C[[2, 5]] = [[1.0, 2.0], [2.0, 1.0]]
        with pytest.raises(ValueError, match=r"2 xy block.*positive semi-definite"):
            area95(C)

    def test_theta_block_ignored(self, rng):
        C = random_cov_batch(rng, (6,), 3)
        C[:, 2, 2] = 0.0  # an indefinite 3x3 whose xy block is fine does not matter for the area
        np.testing.assert_allclose(area95(C), area95(C[:, :2, :2]))
