"""Tests for uncertainty.se2: SE(2) compounding, inversion, relative poses and their Jacobians."""

import numpy as np
import pytest

from uncertainty.se2 import (
    compose,
    compose_jacobians,
    inverse,
    inverse_jacobian,
    relative,
    relative_jacobians,
    wrap_angle,
)


def random_poses(rng: np.random.Generator, n: int) -> np.ndarray:
    """Poses with positions in [-10, 10] m and headings over the whole circle, beyond (-pi, pi]."""
    return np.column_stack([rng.uniform(-10, 10, (n, 2)), rng.uniform(-4 * np.pi, 4 * np.pi, n)])


def pose_close(p, q, atol=1e-9):
    """Compare poses with the heading difference wrapped."""
    d = np.asarray(p) - np.asarray(q)
    d[..., 2] = wrap_angle(d[..., 2])
    return np.allclose(d, 0.0, atol=atol)


def numeric_jacobian(f, x, h=1e-6):
    """Central finite differences of a pose-valued f at x, heading differences wrapped."""
    J = np.empty((3, 3))
    for j in range(3):
        step = np.zeros(3)
        step[j] = h
        d = f(x + step) - f(x - step)
        d[2] = wrap_angle(d[2])
        J[:, j] = d / (2 * h)
    return J


@pytest.fixture
def rng():
    return np.random.default_rng(20240611)


class TestWrapAngle:
    def test_edges(self):
        assert wrap_angle(np.pi) == np.pi
        assert wrap_angle(-np.pi) == np.pi
        assert wrap_angle(3 * np.pi) == pytest.approx(np.pi)
        assert wrap_angle(-3 * np.pi) == pytest.approx(np.pi)
        assert wrap_angle(0.0) == 0.0
        assert wrap_angle(2 * np.pi) == pytest.approx(0.0, abs=1e-15)
        just_inside = np.nextafter(-np.pi, 0.0)
        assert wrap_angle(just_inside) == just_inside

    @pytest.mark.parametrize("a", [np.nextafter(np.pi, 4.0), np.nextafter(-np.pi, -4.0), 1e6, -1e6])
    def test_just_outside(self, a):
        w = wrap_angle(a)
        assert -np.pi < w <= np.pi
        assert abs(np.sin(w - a)) < 1e-9 and np.cos(w - a) > 0

    def test_non_finite_gives_nan(self):
        assert np.all(np.isnan(wrap_angle([np.nan, np.inf, -np.inf])))

    def test_range_and_equivalence(self, rng):
        a = np.concatenate([rng.uniform(-100, 100, 10_000), np.pi * np.arange(-7, 8)])
        w = wrap_angle(a)
        assert w.shape == a.shape
        assert np.all(w > -np.pi) and np.all(w <= np.pi)
        np.testing.assert_allclose(np.cos(w), np.cos(a), atol=1e-12)
        np.testing.assert_allclose(np.sin(w), np.sin(a), atol=1e-12)

    def test_inside_range_unchanged(self, rng):
        a = rng.uniform(-3.14, 3.14, 1000)
        np.testing.assert_array_equal(wrap_angle(a), a)


class TestRoundTrips:
    def test_compose_with_inverse_is_identity(self, rng):
        a = random_poses(rng, 500)
        assert pose_close(compose(a, inverse(a)), np.zeros(3))
        assert pose_close(compose(inverse(a), a), np.zeros(3))

    def test_double_inverse(self, rng):
        a = random_poses(rng, 500)
        assert pose_close(inverse(inverse(a)), a)

    def test_relative_undoes_compose(self, rng):
        a, b = random_poses(rng, 500), random_poses(rng, 500)
        assert pose_close(relative(a, compose(a, b)), b)
        assert pose_close(compose(a, relative(a, b)), b)
        assert pose_close(relative(a, b), compose(inverse(a), b))

    def test_compose_is_associative(self, rng):
        a, b, c = random_poses(rng, 200), random_poses(rng, 200), random_poses(rng, 200)
        assert pose_close(compose(compose(a, b), c), compose(a, compose(b, c)))

    def test_output_heading_wrapped(self, rng):
        out = compose(random_poses(rng, 500), random_poses(rng, 500))
        assert np.all(out[:, 2] > -np.pi) and np.all(out[:, 2] <= np.pi)

    def test_design_7_1_example(self):
        # a = (1, 2, pi/2), b = (3, 4, pi/4): x3 = 1 + 3*0 - 4*1, y3 = 2 + 3*1 + 4*0, t3 = 3 pi / 4.
        np.testing.assert_allclose(compose([1, 2, np.pi / 2], [3, 4, np.pi / 4]), [-3, 5, 3 * np.pi / 4])
        # (-)x = (-x c - y s, x s - y c, -t) with c = 0, s = 1.
        np.testing.assert_allclose(inverse([1, 2, np.pi / 2]), [-2, 1, -np.pi / 2], atol=1e-15)
        J1, J2 = compose_jacobians([1, 2, np.pi / 2], [3, 4, np.pi / 4])
        np.testing.assert_allclose(J1, [[1, 0, -3], [0, 1, -4], [0, 0, 1]], atol=1e-15)
        np.testing.assert_allclose(J2, [[0, -1, 0], [1, 0, 0], [0, 0, 1]], atol=1e-15)


class TestJacobians:
    def test_compose_jacobians(self, rng):
        for a, b in zip(random_poses(rng, 20), random_poses(rng, 20), strict=True):
            J1, J2 = compose_jacobians(a, b)
            np.testing.assert_allclose(J1, numeric_jacobian(lambda x, b=b: compose(x, b), a), atol=1e-7)
            np.testing.assert_allclose(J2, numeric_jacobian(lambda x, a=a: compose(a, x), b), atol=1e-7)

    def test_inverse_jacobian(self, rng):
        for a in random_poses(rng, 20):
            np.testing.assert_allclose(inverse_jacobian(a), numeric_jacobian(inverse, a), atol=1e-7)

    def test_relative_jacobians(self, rng):
        for a, b in zip(random_poses(rng, 20), random_poses(rng, 20), strict=True):
            Ja, Jb = relative_jacobians(a, b)
            np.testing.assert_allclose(Ja, numeric_jacobian(lambda x, b=b: relative(x, b), a), atol=1e-7)
            np.testing.assert_allclose(Jb, numeric_jacobian(lambda x, a=a: relative(a, x), b), atol=1e-7)

    def test_relative_jacobians_chain_rule(self, rng):
        a, b = random_poses(rng, 50), random_poses(rng, 50)
        Ja, Jb = relative_jacobians(a, b)
        J1, J2 = compose_jacobians(inverse(a), b)
        np.testing.assert_allclose(Ja, J1 @ inverse_jacobian(a), atol=1e-12)
        np.testing.assert_allclose(Jb, J2, atol=1e-12)

    def test_heading_at_pi(self):
        # Finite differences across the wrap point must still agree.
        a, b = np.array([0.3, -0.2, np.pi]), np.array([1.0, 2.0, np.pi])
        J1, J2 = compose_jacobians(a, b)
        np.testing.assert_allclose(J1, numeric_jacobian(lambda x: compose(x, b), a), atol=1e-7)
        np.testing.assert_allclose(J2, numeric_jacobian(lambda x: compose(a, x), b), atol=1e-7)


class TestBatching:
    def test_batched_equals_loop(self, rng):
        a = random_poses(rng, 24).reshape(4, 6, 3)
        b = random_poses(rng, 24).reshape(4, 6, 3)
        out = {
            "compose": compose(a, b),
            "inverse": inverse(a),
            "relative": relative(a, b),
            "J1": compose_jacobians(a, b)[0],
            "J2": compose_jacobians(a, b)[1],
            "Jinv": inverse_jacobian(a),
            "Ja": relative_jacobians(a, b)[0],
            "Jb": relative_jacobians(a, b)[1],
        }
        assert out["compose"].shape == (4, 6, 3) and out["J1"].shape == (4, 6, 3, 3)
        for i in range(4):
            for j in range(6):
                p, q = a[i, j], b[i, j]
                np.testing.assert_array_equal(out["compose"][i, j], compose(p, q))
                np.testing.assert_array_equal(out["inverse"][i, j], inverse(p))
                np.testing.assert_array_equal(out["relative"][i, j], relative(p, q))
                np.testing.assert_array_equal(out["J1"][i, j], compose_jacobians(p, q)[0])
                np.testing.assert_array_equal(out["J2"][i, j], compose_jacobians(p, q)[1])
                np.testing.assert_array_equal(out["Jinv"][i, j], inverse_jacobian(p))
                np.testing.assert_array_equal(out["Ja"][i, j], relative_jacobians(p, q)[0])
                np.testing.assert_array_equal(out["Jb"][i, j], relative_jacobians(p, q)[1])

    def test_broadcasting(self, rng):
        a = random_poses(rng, 4).reshape(4, 1, 3)
        b = random_poses(rng, 5)
        assert compose(a, b).shape == (4, 5, 3)
        assert relative(b, a).shape == (4, 5, 3)
        J1, J2 = compose_jacobians(a, b)
        assert J1.shape == J2.shape == (4, 5, 3, 3)
        Ja, Jb = relative_jacobians(a[0, 0], b)
        assert Ja.shape == Jb.shape == (5, 3, 3)
        np.testing.assert_array_equal(Ja[2], relative_jacobians(a[0, 0], b[2])[0])
        np.testing.assert_array_equal(J2[3, 2], compose_jacobians(a[3, 0], b[2])[1])

    def test_single_pose_shapes(self):
        assert compose([0, 0, 0], [1, 2, 3]).shape == (3,)
        assert inverse_jacobian([1, 2, 3]).shape == (3, 3)


class TestValidation:
    @pytest.mark.parametrize("bad", [[1.0, 2.0], np.zeros((4, 2)), 5.0, [[1, 2, 3, 4]]])
    def test_bad_shape(self, bad):
        with pytest.raises(ValueError, match=r"'a'.*shape"):
            inverse(bad)
        with pytest.raises(ValueError, match=r"'b'.*shape"):
            compose([0, 0, 0], bad)

    @pytest.mark.parametrize("value", [np.nan, np.inf, -np.inf])
    def test_non_finite(self, value):
        with pytest.raises(ValueError, match=r"'a'.*non-finite"):
            compose_jacobians([0.0, value, 0.0], [0, 0, 0])
        with pytest.raises(ValueError, match=r"'b'.*non-finite"):
            relative_jacobians([0, 0, 0], np.array([[0, 0, 0], [1.0, 1.0, value]]))

    def test_non_numeric(self):
        with pytest.raises(ValueError, match="'a'"):
            inverse(["x", "y", "theta"])
