"""Tests for uncertainty.overhead: eq. 3-8 and their Jacobians, the covariance chain of eq. 20-22 (with the
two-sided eq. 21), the fusion of eq. 23, and the vectorised prediction over robot poses."""

import math

import numpy as np
import pytest

from sim.scenario.model import LedLayout
from uncertainty.fast_camera import FastCalibration
from uncertainty.gaussian import PoseEstimate, merge_information
from uncertainty.overhead import (
    DIAGONALS,
    CalibratedCamera,
    Prediction,
    camera_pose,
    camera_pose_jacobian,
    diagonal_alphas,
    fuse_two,
    global_pose,
    global_pose_jacobian,
    hypotenuse_pose,
    image_pose,
    image_pose_jacobians,
    predict_covariance,
    scale_covariance,
)
from uncertainty.se2 import compose, wrap_angle
from vision.overhead.calibration import OverheadCalibration, PrimaryMaps
from vispos.studies.bench.overhead import map_poses_per_s

LEDS = LedLayout(rectangle=(0.70, 0.50), height=0.37, diameter=0.045)
FOCAL = 1.25e-3 / 7.5e-6  # the lab cameras: 1.25 mm lens, 7.5 um pixels
CAM_XY = (2.6, 3.0)
YAW = 0.7


@pytest.fixture
def rng():
    return np.random.default_rng(20240611)


def make_calib(sigma_of_r=None, valid_radius=200.0, yaw=YAW) -> OverheadCalibration:
    """A synthetic calibration: an equisolid-like theta(r) (Taylor terms of 2 asin(r / 2f)), maps over a
    regular grid as functions of the raw radius (constant by default), calibrated inside ``valid_radius``."""
    coeffs = (1 / FOCAL, 1 / (24 * FOCAL**3), 3 / (640 * FOCAL**5))
    gu, gv = np.linspace(0.0, 639.0, 33), np.linspace(0.0, 479.0, 25)
    U, V = np.meshgrid(gu, gv)
    r = np.hypot(U - 320.0, V - 240.0)
    sig = np.full_like(r, 0.3) if sigma_of_r is None else sigma_of_r(r)
    maps = PrimaryMaps(gu, gv, sig, 1.3 * sig, 0.5 * sig, 0.4 * sig, r <= valid_radius)
    return OverheadCalibration(
        "synthetic", "cam", (640, 480), (320.0, 240.0), coeffs, valid_radius, FOCAL, (*CAM_XY, 2.95), yaw, maps
    )


def random_spd(rng, n, scale=1.0):
    A = rng.normal(size=(n, n)) * scale
    return A @ A.T + 0.1 * scale**2 * np.eye(n)


def numerical_jacobian(f, x, h=1e-6):
    """Central differences of f: R^n -> R^m at x, heading outputs (index 2) unwrapped."""
    x = np.asarray(x, dtype=float)
    cols = []
    for i in range(x.size):
        e = np.zeros_like(x)
        e[i] = h
        d = f(x + e) - f(x - e)
        d[..., 2] = wrap_angle(d[..., 2])
        cols.append(d / (2 * h))
    return np.stack(cols, axis=-1)


def led_pixels(calib, pose):
    """Raw and corrected pixels of the four LEDs of a robot pose, one LED at a time."""
    c, s = math.cos(pose[2]), math.sin(pose[2])
    raw, cor = [], []
    for p in LEDS.positions():
        world = np.array([pose[0] + c * p[0] - s * p[1], pose[1] + s * p[0] + c * p[1], p[2]])
        q = calib.project_world(world)
        raw.append(q)
        cor.append(calib.correct(q))
    return np.array(raw), np.array(cor)


# ------------------------------------------------------------------------------------ eq. 3-8, Jacobians
def test_image_pose_eq_3_4_uses_atan2_in_every_quadrant():
    qa = np.array([10.0, 20.0])
    for angle in (0.3, 2.0, -2.5, -0.4, math.pi / 2):
        qb = qa + 30.0 * np.array([math.cos(angle), math.sin(angle)])
        U = image_pose(qa, qb)
        np.testing.assert_allclose(U[:2], 0.5 * (qa + qb))
        assert U[2] == pytest.approx(angle)
    assert image_pose(qa, qa + np.array([0.0, 5.0]))[2] == pytest.approx(math.pi / 2)  # u_A = u_B: 90 deg (eq. 4)


def test_image_pose_jacobians_match_central_differences(rng):
    qa = rng.uniform(0, 640, size=(20, 2))
    qb = qa + rng.normal(scale=40.0, size=(20, 2))
    J_A, J_B = image_pose_jacobians(qa, qb)
    assert J_A.shape == J_B.shape == (20, 3, 2)
    for i in range(20):
        num_A = numerical_jacobian(lambda q, i=i: image_pose(q, qb[i]), qa[i])
        num_B = numerical_jacobian(lambda q, i=i: image_pose(qa[i], q), qb[i])
        np.testing.assert_allclose(J_A[i], num_A, atol=1e-8)
        np.testing.assert_allclose(J_B[i], num_B, atol=1e-8)


def test_camera_pose_flips_v_and_heading_and_its_jacobian_is_s_matrix(rng):
    center, s, alpha = np.array([320.0, 240.0]), 0.0155, 0.62
    U = np.array([400.0, 100.0, 0.4])
    X = camera_pose(U, center, s, alpha)
    np.testing.assert_allclose(X, [s * 80.0, s * 140.0, -0.4 - alpha])  # v up the image is +y'
    num = numerical_jacobian(lambda u: camera_pose(u, center, s, alpha), U)
    np.testing.assert_allclose(num, np.diag([s, -s, -1.0]), atol=1e-9)
    np.testing.assert_allclose(camera_pose_jacobian(s), np.diag([s, -s, -1.0]))


def test_global_pose_is_eq_7_and_jk_matches_central_differences(rng):
    X_K = np.column_stack([rng.uniform(-5, 5, 10), rng.uniform(-5, 5, 10), rng.uniform(-np.pi, np.pi, 10)])
    X_Rp = np.column_stack([rng.uniform(-3, 3, 10), rng.uniform(-3, 3, 10), rng.uniform(-np.pi, np.pi, 10)])
    np.testing.assert_allclose(global_pose(X_K, X_Rp), compose(X_K, X_Rp), atol=1e-12)
    J_K = global_pose_jacobian(X_K, X_Rp)
    assert J_K.shape == (10, 3, 3)
    for i in range(10):
        num = numerical_jacobian(lambda p, i=i: global_pose(X_K[i], p), X_Rp[i])
        np.testing.assert_allclose(J_K[i], num, atol=1e-8)


# ------------------------------------------------------------------------------------ eq. 21 (corrected)
def test_scale_covariance_is_two_sided_symmetric_psd_with_flipped_cross_terms(rng):
    s = 0.0155
    for _ in range(10):
        C = random_spd(rng, 3)
        Cp = scale_covariance(C, s)
        S = np.diag([s, -s, -1.0])
        np.testing.assert_allclose(Cp, S @ C @ S.T, rtol=1e-14, atol=0)
        np.testing.assert_array_equal(Cp, Cp.T)
        assert np.linalg.eigvalsh(Cp).min() > 0
        # variances scale by s², the u-v and u-theta covariances change sign, v-theta keeps it (-s * -1)
        np.testing.assert_allclose(np.diag(Cp), [s * s * C[0, 0], s * s * C[1, 1], C[2, 2]])
        assert Cp[0, 1] == pytest.approx(-s * s * C[0, 1])
        assert Cp[0, 2] == pytest.approx(-s * C[0, 2])
        assert Cp[1, 2] == pytest.approx(s * C[1, 2])
        one_sided = S @ C  # eq. 21 as printed
        assert not np.allclose(one_sided, one_sided.T)
        assert not np.allclose(one_sided, Cp)


def test_scale_covariance_matches_sampled_camera_poses(rng):
    """The covariance of camera_pose(U) for sampled U is S C S^T, not the printed S C."""
    s, center = 0.0155, np.array([320.0, 240.0])
    C = np.array([[0.8, 0.3, 0.004], [0.3, 0.5, -0.003], [0.004, -0.003, 2e-4]])
    U = rng.multivariate_normal([400.0, 100.0, 0.4], C, size=100_000)
    X = camera_pose(U, center, s, 0.6)
    emp = np.cov(X.T)
    pred = scale_covariance(C, s)
    sd = np.sqrt(np.diag(pred))
    np.testing.assert_allclose(emp / np.outer(sd, sd), pred / np.outer(sd, sd), atol=0.02)
    assert np.sign(emp[0, 1]) == -np.sign(C[0, 1])


# ------------------------------------------------------------------------------------ eq. 20-22 chain
def _composite(center, s, alpha, X_K):
    """(qa, qb) stacked as 4 numbers -> X_R, by the same equations (3-8)."""
    return lambda q: global_pose(X_K, camera_pose(image_pose(q[:2], q[2:]), center, s, alpha))


def test_hypotenuse_covariance_equals_numerical_propagation(rng):
    center, X_K = np.array([320.0, 240.0]), np.array([2.6, 3.0, YAW])
    for _ in range(10):
        qa = rng.uniform(100, 500, 2)
        qb = qa + rng.normal(scale=50.0, size=2)
        C_A, C_B = random_spd(rng, 2, 0.4), random_spd(rng, 2, 0.7)  # unequal and correlated
        s, alpha = rng.uniform(0.005, 0.03), rng.uniform(-np.pi, np.pi)
        X, C = hypotenuse_pose(qa, qb, C_A, C_B, center, s, alpha, X_K)
        f = _composite(center, s, alpha, X_K)
        q = np.concatenate([qa, qb])
        J = numerical_jacobian(f, q, h=1e-5)
        C_D = np.zeros((4, 4))
        C_D[:2, :2], C_D[2:, 2:] = C_A, C_B
        np.testing.assert_allclose(C, J @ C_D @ J.T, rtol=1e-6, atol=1e-14)
        np.testing.assert_allclose(X, f(q), atol=1e-12)
        np.testing.assert_array_equal(C, C.T)


def test_hypotenuse_covariance_batched_equals_single(rng):
    center, X_K = np.array([320.0, 240.0]), np.array([2.6, 3.0, YAW])
    qa = rng.uniform(100, 500, (6, 2))
    qb = qa + rng.normal(scale=50.0, size=(6, 2))
    C_A = np.stack([random_spd(rng, 2, 0.4) for _ in range(6)])
    C_B = np.stack([random_spd(rng, 2, 0.4) for _ in range(6)])
    X, C = hypotenuse_pose(qa, qb, C_A, C_B, center, 0.0155, 0.6, X_K)
    for i in range(6):
        Xi, Ci = hypotenuse_pose(qa[i], qb[i], C_A[i], C_B[i], center, 0.0155, 0.6, X_K)
        np.testing.assert_allclose(X[i], Xi, atol=1e-12)
        np.testing.assert_allclose(C[i], Ci, rtol=1e-12)


def test_hypotenuse_covariance_matches_monte_carlo(rng):
    center, X_K, s, alpha = np.array([320.0, 240.0]), np.array([2.6, 3.0, YAW]), 0.0155, 0.62
    qa, qb = np.array([300.0, 200.0]), np.array([338.0, 176.0])
    C_A = np.array([[0.25, 0.05], [0.05, 0.16]])
    C_B = np.array([[0.49, -0.1], [-0.1, 0.36]])
    X, C = hypotenuse_pose(qa, qb, C_A, C_B, center, s, alpha, X_K)
    n = 200_000
    sa = rng.multivariate_normal(qa, C_A, size=n)
    sb = rng.multivariate_normal(qb, C_B, size=n)
    Xs = global_pose(X_K, camera_pose(image_pose(sa, sb), center, s, alpha))
    e = Xs - X
    e[:, 2] = wrap_angle(e[:, 2])
    emp = e.T @ e / n
    np.testing.assert_allclose(np.diag(emp), np.diag(C), rtol=0.03)
    sd = np.sqrt(np.diag(C))
    np.testing.assert_allclose(emp / np.outer(sd, sd), C / np.outer(sd, sd), atol=0.02)  # correlations
    assert np.all(np.abs(e.mean(axis=0)) < 5 * sd / math.sqrt(n) + 1e-6)


# ------------------------------------------------------------------------------------ eq. 23
def test_fuse_two_equals_pose_estimate_merge_and_information_form(rng):
    for _ in range(20):
        x1 = np.array([*rng.uniform(-5, 5, 2), rng.uniform(-np.pi, np.pi)])
        x2 = x1 + rng.normal(scale=[0.05, 0.05, 0.05])
        x2[2] = wrap_angle(x2[2])
        C1, C2 = random_spd(rng, 3, 0.05), random_spd(rng, 3, 0.08)
        x, C = fuse_two(x1, C1, x2, C2)
        ref = PoseEstimate(x1, C1).merge(PoseEstimate(x2, C2))
        np.testing.assert_allclose(x, ref.mean, atol=1e-12)
        np.testing.assert_allclose(C, ref.cov, rtol=1e-10, atol=1e-16)
        info = merge_information([PoseEstimate(x1, C1), PoseEstimate(x2, C2)])
        np.testing.assert_allclose(C, info.cov, rtol=1e-8, atol=1e-14)
        np.testing.assert_allclose(x[:2], info.mean[:2], atol=1e-10)
        assert abs(wrap_angle(x[2] - info.mean[2])) < 1e-10


def test_fuse_two_vectorised_and_wraps_heading_near_pi(rng):
    x1 = np.array([1.0, 2.0, math.pi - 0.01])
    x2 = np.array([1.01, 1.99, -math.pi + 0.01])
    C = np.diag([1e-4, 1e-4, 1e-4])
    x, Cf = fuse_two(x1, C, x2, C)
    assert abs(wrap_angle(x[2] - math.pi)) < 1e-12  # halfway across +-pi, not through 0
    assert -math.pi < x[2] <= math.pi
    np.testing.assert_allclose(x[:2], [1.005, 1.995])
    np.testing.assert_allclose(Cf, C / 2, rtol=1e-12)
    # batch of pairs on both sides of +-pi
    n = 8
    X1 = np.column_stack([rng.normal(size=(n, 2)), np.full(n, math.pi - 0.02)])
    X2 = np.column_stack([rng.normal(size=(n, 2)), np.full(n, -math.pi + 0.03)])
    C1 = np.stack([random_spd(rng, 3, 0.05) for _ in range(n)])
    C2 = np.stack([random_spd(rng, 3, 0.05) for _ in range(n)])
    xb, Cb = fuse_two(X1, C1, X2, C2)
    for i in range(n):
        ref = PoseEstimate(X1[i], C1[i]).merge(PoseEstimate(X2[i], C2[i]))
        np.testing.assert_allclose(xb[i], ref.mean, atol=1e-12)
        np.testing.assert_allclose(Cb[i], ref.cov, rtol=1e-10, atol=1e-16)


# ------------------------------------------------------------------------------------ prediction
def grid_poses(rng, n, radius, center=CAM_XY):
    r = radius * np.sqrt(rng.uniform(0, 1, n))
    phi = rng.uniform(-np.pi, np.pi, n)
    return np.column_stack([center[0] + r * np.cos(phi), center[1] + r * np.sin(phi), rng.uniform(-np.pi, np.pi, n)])


def test_calibration_satisfies_the_protocol():
    assert isinstance(make_calib(), CalibratedCamera)
    assert isinstance(FastCalibration.from_calibration(make_calib()), CalibratedCamera)


def test_predicted_means_equal_true_poses_with_exact_calibration(rng):
    calib = make_calib()
    poses = grid_poses(rng, 500, 4.0)
    pred = predict_covariance(calib, poses, LEDS)
    assert isinstance(pred, Prediction) and pred.valid.all()
    assert (pred.n_diagonals == 2).all() and (pred.reason == 0).all() and (pred.n_leds == 4).all()
    np.testing.assert_allclose(pred.mean[:, :2], poses[:, :2], atol=1e-9)
    assert np.max(np.abs(wrap_angle(pred.mean[:, 2] - poses[:, 2]))) < 1e-9
    # the three-LED path (one diagonal) round-trips too
    hide = np.zeros((500, 4), dtype=bool)
    hide[np.arange(500), rng.integers(0, 4, 500)] = True
    pred3 = predict_covariance(calib, poses, LEDS, visible=~hide)
    assert (pred3.n_diagonals == 1).all() and (pred3.n_leds == 3).all()
    np.testing.assert_allclose(pred3.mean[:, :2], poses[:, :2], atol=1e-9)
    assert np.max(np.abs(wrap_angle(pred3.mean[:, 2] - poses[:, 2]))) < 1e-9


def test_constant_maps_give_a_position_and_heading_independent_area(rng):
    """s is constant on the LED plane, so a constant sigma in corrected pixels gives the same xy covariance
    (up to the rotation of the camera) wherever the robot is: the growth of fig. 7 must come from the maps."""
    calib = make_calib()
    poses = grid_poses(rng, 400, 4.0)
    pred = predict_covariance(calib, poses, LEDS)
    assert pred.valid.all()
    np.testing.assert_allclose(pred.area95_cm2, pred.area95_cm2[0], rtol=1e-9)
    hide0 = np.array([False, True, True, True])
    pred3 = predict_covariance(calib, poses, LEDS, visible=hide0)
    np.testing.assert_allclose(pred3.area95_cm2, pred3.area95_cm2[0], rtol=1e-9)
    # fusing two identical independent diagonals halves the covariance: area / 2
    np.testing.assert_allclose(pred.area95_cm2, pred3.area95_cm2 / 2, rtol=1e-9)


def test_area_grows_away_from_the_optical_axis_when_maps_grow_with_radius():
    calib = make_calib(sigma_of_r=lambda r: 0.1 + 0.004 * r)
    for phi in np.linspace(-np.pi, np.pi, 7, endpoint=False):
        d = np.linspace(0.5, 4.0, 15)
        poses = np.column_stack(
            [CAM_XY[0] + d * math.cos(phi), CAM_XY[1] + d * math.sin(phi), np.full(d.size, 0.4 + phi)]
        )
        pred = predict_covariance(calib, poses, LEDS)
        assert pred.valid.all()
        assert np.all(np.diff(pred.area95_cm2) > 0), pred.area95_cm2
    # and the nadir is the minimum
    at_nadir = predict_covariance(calib, np.array([[*CAM_XY, 0.4]]), LEDS).area95_cm2[0]
    assert at_nadir < pred.area95_cm2[0]


def test_four_leds_give_a_smaller_area_than_three(rng):
    calib = make_calib(sigma_of_r=lambda r: 0.1 + 0.004 * r)
    poses = grid_poses(rng, 300, 4.0)
    full = predict_covariance(calib, poses, LEDS)
    for hidden in range(4):
        vis = np.ones(4, dtype=bool)
        vis[hidden] = False
        three = predict_covariance(calib, poses, LEDS, visible=vis)
        assert three.valid.all() and (three.n_diagonals == 1).all()
        assert np.all(full.area95_cm2 < three.area95_cm2)
        # fusion is a Loewner decrease of the whole covariance
        assert np.all(np.linalg.eigvalsh(three.cov - full.cov).min(axis=1) > -1e-18)


def _distance_for_raw_radius(calib, r_px):
    """Floor distance from the nadir (at LED height) seen at raw radius r_px."""
    return (calib.position[2] - LEDS.height) * math.tan(float(calib.theta(np.array(r_px))))


def test_invalid_reasons(rng):
    calib = make_calib(valid_radius=180.0)
    d_uncal = _distance_for_raw_radius(calib, 212.0)
    poses = np.array(
        [
            [CAM_XY[0] + 1.0, CAM_XY[1], 0.3],  # ok
            [CAM_XY[0] + 80.0, CAM_XY[1], 0.3],  # far outside the image circle
            [CAM_XY[0], CAM_XY[1] + d_uncal, 0.3],  # beyond the calibrated radius r_max: outside the field of view
            [CAM_XY[0] - 1.0, CAM_XY[1] + 0.5, 1.0],  # two LEDs hidden
            [CAM_XY[0] - 1.0, CAM_XY[1] + 0.5, 1.0],  # one LED hidden: still fine
        ]
    )
    raw, _ = led_pixels(calib, poses[2])
    assert not np.any(np.isfinite(raw))
    visible = np.ones((5, 4), dtype=bool)
    visible[3, [0, 1]] = False
    visible[4, 2] = False
    pred = predict_covariance(calib, poses, LEDS, visible=visible)
    np.testing.assert_array_equal(pred.reason, [0, 1, 1, 3, 0])
    np.testing.assert_array_equal(pred.valid, [True, False, False, False, True])
    np.testing.assert_array_equal(pred.n_diagonals, [2, 0, 0, 0, 1])
    np.testing.assert_array_equal(pred.n_leds, [4, 0, 0, 2, 3])
    assert pred.reason_text(1) == "outside field of view"
    assert np.all(np.isnan(pred.cov[1:4])) and np.all(np.isnan(pred.mean[1:4]))
    assert np.all(np.isnan(pred.area95_cm2[1:4])) and np.all(np.isfinite(pred.area95_cm2[[0, 4]]))


def test_vectorised_prediction_equals_a_per_pose_loop(rng):
    calib = make_calib(sigma_of_r=lambda r: 0.1 + 0.004 * r + 0.3 * np.sin(r / 30.0) ** 2, valid_radius=190.0)
    poses = grid_poses(rng, 40, 9.0)
    visible = rng.uniform(size=(40, 4)) > 0.15
    pred = predict_covariance(calib, poses, LEDS, visible=visible, chunk=7)
    alphas = diagonal_alphas(LEDS.positions())
    X_K = np.array([*calib.position[:2], calib.yaw])
    s = calib.scale(LEDS.height)
    n_checked = {1: 0, 2: 0}
    for i, pose in enumerate(poses):
        raw, cor = led_pixels(calib, pose)
        usable = [bool(visible[i, k] and np.all(np.isfinite(raw[k])) and calib.calibrated(raw[k])) for k in range(4)]
        estimates = []
        for (a, b), alpha in zip(DIAGONALS, alphas, strict=True):
            if usable[a] and usable[b]:
                x, C = hypotenuse_pose(
                    cor[a], cor[b], calib.primary_cov(raw[a]), calib.primary_cov(raw[b]), calib.center, s, alpha, X_K
                )
                estimates.append(PoseEstimate(x, C))
        if sum(usable) < 3:
            assert not pred.valid[i]
            continue
        assert pred.valid[i] and pred.n_diagonals[i] == len(estimates)
        n_checked[len(estimates)] += 1
        est = estimates[0] if len(estimates) == 1 else estimates[0].merge(estimates[1])
        np.testing.assert_allclose(pred.cov[i], est.cov, rtol=1e-9, atol=1e-18)
        np.testing.assert_allclose(pred.mean[i, :2], est.mean[:2], atol=1e-9)
        assert abs(wrap_angle(pred.mean[i, 2] - est.mean[2])) < 1e-9
    assert n_checked[1] > 0 and n_checked[2] > 0


def test_threaded_and_chunked_prediction_equals_single_chunk(rng):
    calib = make_calib(sigma_of_r=lambda r: 0.1 + 0.004 * r)
    poses = grid_poses(rng, 3000, 12.0)
    a = predict_covariance(calib, poses, LEDS, chunk=100_000, workers=1)
    b = predict_covariance(calib, poses, LEDS, chunk=257, workers=2)
    np.testing.assert_array_equal(a.reason, b.reason)
    np.testing.assert_array_equal(a.n_diagonals, b.n_diagonals)
    np.testing.assert_allclose(a.cov, b.cov, rtol=1e-12, atol=1e-20)  # SIMD tails may differ by an ulp
    np.testing.assert_allclose(a.area95_cm2, b.area95_cm2, rtol=1e-12)
    assert 0 < a.valid.mean() < 1


def test_fast_calibration_matches_the_calibration(rng):
    calib = make_calib(sigma_of_r=lambda r: 0.1 + 0.004 * r, valid_radius=190.0)
    fast = FastCalibration.from_calibration(calib)
    pts = np.column_stack([rng.uniform(-5, 10, 20000), rng.uniform(-5, 10, 20000), rng.uniform(0, 1.5, 20000)])
    a, b = calib.project_world(pts), fast.project_world(pts)
    np.testing.assert_array_equal(np.isnan(a), np.isnan(b))
    ok = np.isfinite(a[:, 0])
    assert 0.2 < ok.mean() < 0.9
    np.testing.assert_allclose(b[ok], a[ok], atol=1e-6)
    raw = a[ok]
    np.testing.assert_allclose(fast.correct(raw), calib.correct(raw), rtol=1e-12, atol=1e-9)
    uvc = calib.correct(raw)
    np.testing.assert_allclose(fast.distort(uvc), calib.distort(uvc), atol=1e-6)
    np.testing.assert_allclose(fast.primary_cov(raw), calib.primary_cov(raw), rtol=1e-12, atol=1e-15)
    np.testing.assert_array_equal(fast.calibrated(raw), calib.calibrated(raw))
    anywhere = rng.uniform(-50, 700, size=(5000, 2))  # includes points off the grid (clamped)
    np.testing.assert_allclose(fast.primary_cov(anywhere), calib.primary_cov(anywhere), rtol=1e-12, atol=1e-15)
    np.testing.assert_array_equal(fast.calibrated(anywhere), calib.calibrated(anywhere))
    assert not fast.calibrated(np.array([np.nan, 100.0]))
    assert fast.scale(0.37) == calib.scale(0.37)
    poses = grid_poses(rng, 4000, 12.0)
    p_ref = predict_covariance(calib, poses, LEDS)
    p_fast = predict_covariance(fast, poses, LEDS)
    np.testing.assert_array_equal(p_ref.reason, p_fast.reason)
    v = p_ref.valid
    sd = np.sqrt(np.diagonal(p_ref.cov[v], axis1=1, axis2=2))
    norm = sd[:, :, None] * sd[:, None, :]
    np.testing.assert_allclose(p_fast.cov[v] / norm, p_ref.cov[v] / norm, atol=1e-6)
    np.testing.assert_allclose(p_fast.mean[v], p_ref.mean[v], atol=1e-7)


def test_predict_covariance_rejects_bad_input():
    calib = make_calib()
    with pytest.raises(ValueError, match="poses"):
        predict_covariance(calib, np.zeros((3, 2)), LEDS)
    with pytest.raises(ValueError, match="non-finite"):
        predict_covariance(calib, np.array([[np.nan, 0.0, 0.0]]), LEDS)
    with pytest.raises(ValueError, match="visible"):
        predict_covariance(calib, np.zeros((3, 3)), LEDS, visible=np.ones((2, 4), dtype=bool))


def test_map_speed_benchmark_smoke():
    """Speed is measured by `vispos bench overhead`, not asserted here."""
    fast = FastCalibration.from_calibration(make_calib())
    assert map_poses_per_s(fast, LEDS, n=2000, repeats=1) > 0
