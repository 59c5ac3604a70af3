"""Tests for uncertainty.landmark: the on-board camera's landmark measurement equations (paper eq. 9-13,
with the errata of docs/paper-errata.md) and its uncertainty model (eq. 24-29).

The ground truth is geometric: the four inner-frame corners of a landmark are projected through the pinhole
model (``vision.pinhole``) with the camera pose of ``sim.frames.onboard_pose``, independently of the module.
"""

import math

import numpy as np
import pytest

from sim.frames import onboard_pose
from sim.scenario.model import OnboardCamera
from uncertainty.landmark import (
    REASON_BEHIND,
    REASON_OK,
    REASON_OUTSIDE_IMAGE,
    REASON_TOO_OBLIQUE,
    REASON_TOO_SMALL,
    facing_heading,
    landmark_covariance,
    landmark_vector,
    landmark_vector_jacobian,
    measurement_from_corners,
    predict_corners,
    predict_covariance,
    predict_measurement,
    primary_covariance,
    robot_pose,
    robot_pose_jacobian,
)
from uncertainty.onboard_camera import NO_MOUNT, CameraMount
from uncertainty.se2 import wrap_angle
from vision.landmark.layout import DEFAULT_LAYOUT
from vision.pinhole import PinholeIntrinsics

FOCAL = 4e-3
CCD = (4.8e-3, 3.6e-3)
RES = (640, 480)
PITCH = (CCD[0] / RES[0], CCD[1] / RES[1])
HALF_W = DEFAULT_LAYOUT.inner_frame_size[0] / 2.0  # 0.077
V_L = DEFAULT_LAYOUT.inner_frame_size[1] / 2.0  # 0.1205: half-length of the vertical inner edge
LM_Z = 0.5
K = PinholeIntrinsics.from_ccd(RES, CCD, FOCAL)

MOUNTS = {
    "centre": (0.0, 0.0, 0.0),
    "lab": (0.38, 0.0, 0.0),
    "offset_yaw": (0.25, -0.12, 0.6),
    "side_yaw": (-0.1, 0.2, -1.1),
}


def camera(mount_xyyaw, z=LM_Z):
    x, y, yaw = mount_xyyaw
    return OnboardCamera(RES, CCD, FOCAL, (x, y, z), yaw=yaw, pitch=0.0)


def corners_world(X_L, z=LM_Z, w=HALF_W, v=V_L):
    """Inner-frame corners TL, TR, BR, BL of an upright landmark seen from its front (world, m)."""
    n = np.array([math.cos(X_L[2]), math.sin(X_L[2]), 0.0])
    r = np.array([-n[1], n[0], 0.0])  # rightward for a viewer in front
    up = np.array([0.0, 0.0, 1.0])
    c = np.array([X_L[0], X_L[1], z])
    return np.array([c - w * r + v * up, c + w * r + v * up, c + w * r - v * up, c - w * r - v * up])


def image_corners_ccd(cam, robot_pose_, X_L):
    """Project the corners through the pinhole model; return CCD metres relative to the principal point."""
    R_wc, t_wc = onboard_pose(cam, robot_pose_)
    pc = (corners_world(X_L) - t_wc) @ R_wc  # world -> camera: R_wc^T (p - t)
    uv = K.project(pc)
    return np.column_stack([(uv[:, 0] - K.cx) * PITCH[0], (uv[:, 1] - K.cy) * PITCH[1]]), uv


MAX_OFF = math.radians(60)
MAX_BEARING = math.radians(24)  # the half field of view is 31 deg; keep the whole frame inside


def random_setup(rng, mount, n, max_off=MAX_OFF, max_bearing=MAX_BEARING, theta_l=None):
    """Random landmarks and robot poses: camera 1-5 m from the centre, up to ``max_off`` off the normal,
    landmark centre at a bearing up to ``max_bearing`` off the optical axis. Returns (X_L, poses) (n, 3)."""
    headings = rng.uniform(-math.pi, math.pi, n) if theta_l is None else np.full(n, float(theta_l))
    X_L = np.column_stack([rng.uniform(-5, 5, (n, 2)), headings])
    d = rng.uniform(1.0, 5.0, n)
    off = rng.uniform(-max_off, max_off, n)
    bearing = rng.uniform(-max_bearing, max_bearing, n)
    ang = X_L[:, 2] + off
    cam_xy = X_L[:, :2] + d[:, None] * np.column_stack([np.cos(ang), np.sin(ang)])
    psi = ang + math.pi - bearing  # camera facing: the centre is at psi + bearing
    th = psi - mount.yaw
    c, s = np.cos(th), np.sin(th)
    xy = cam_xy - np.column_stack([c * mount.x - s * mount.y, s * mount.x + c * mount.y])
    return X_L, np.column_stack([xy, wrap_angle(th)])


def pose_err(a, b):
    d = np.asarray(a, dtype=float) - np.asarray(b, dtype=float)
    d[..., 2] = wrap_angle(d[..., 2])
    return np.abs(d).max()


# ---------------------------------------------------------------------------------------- exact round trip


@pytest.mark.parametrize("name", sorted(MOUNTS))
@pytest.mark.parametrize("cam_z", [LM_Z, LM_Z + 0.17])
def test_round_trip_recovers_robot_pose_exactly(name, cam_z):
    mount = CameraMount(*MOUNTS[name])
    cam = camera(MOUNTS[name], z=cam_z)
    assert CameraMount.of(cam) == CameraMount(*MOUNTS[name], z=cam_z)
    rng = np.random.default_rng([sorted(MOUNTS).index(name), round(cam_z * 100)])
    X_Ls, poses = random_setup(rng, mount, 300)
    worst = 0.0
    for X_L, pose in zip(X_Ls, poses, strict=True):
        ccd, uv = image_corners_ccd(cam, pose, X_L)
        assert np.all((uv >= 0) & (uv <= np.array(RES) - 1)), "test poses must see the whole inner frame"
        P = measurement_from_corners(ccd)
        X_R = robot_pose(X_L, landmark_vector(P, FOCAL, V_L), mount)
        worst = max(worst, pose_err(X_R, pose))
        # the forward model is the inverse, and independent of the camera height
        kw = dict(focal=FOCAL, v_l=V_L, half_width=HALF_W)
        np.testing.assert_allclose(predict_measurement(pose, X_L, mount, cam_z - LM_Z, **kw), P, rtol=0, atol=1e-15)
        np.testing.assert_allclose(predict_corners(pose, X_L, mount, cam_z - LM_Z, **kw), ccd, rtol=0, atol=1e-15)
    assert worst < 1e-9


def test_round_trip_batched():
    mount = CameraMount(*MOUNTS["offset_yaw"])
    rng = np.random.default_rng(7)
    X_Ls, poses = random_setup(rng, mount, 500)
    P = np.stack(
        [
            predict_measurement(p, x, mount, focal=FOCAL, v_l=V_L, half_width=HALF_W)
            for p, x in zip(poses, X_Ls, strict=True)
        ]
    )
    X_R = robot_pose(X_Ls, landmark_vector(P, FOCAL, V_L), mount)
    assert pose_err(X_R, poses) < 1e-9
    # batch shapes are kept
    poses = np.broadcast_to(np.array([4.0, 0.0, math.pi]), (2, 5, 3))
    P = predict_measurement(poses, [0.0, 0.0, 0.0], mount, focal=FOCAL, v_l=V_L, half_width=HALF_W)
    assert P.shape == (2, 5, 4)


def test_signs_of_phi1_and_phi2():
    """phi1 > 0 for a landmark left of the image centre; phi2 > 0 when the right edge is farther."""
    X_L = np.array([0.0, 0.0, 0.0])  # normal along +x; the viewer's right is +y
    kw = dict(focal=FOCAL, v_l=V_L, half_width=HALF_W)
    # camera on the normal, turned a little clockwise (to the right): the landmark appears on the left
    pose = np.array([3.0, 0.0, math.pi - 0.1])
    P = predict_measurement(pose, X_L, **kw)
    L = landmark_vector(P, FOCAL, V_L)
    assert P[0] < 0 and P[2] < 0 and L[1] == pytest.approx(0.1, abs=1e-12)
    # camera at +y (the landmark's right side): the right edge is nearer, longer, phi2 < 0
    pose = np.array([3.0, 1.0, math.atan2(-1.0, -3.0)])
    P = predict_measurement(pose, X_L, **kw)
    L = landmark_vector(P, FOCAL, V_L)
    assert P[3] > P[1] and L[2] == pytest.approx(-math.atan2(1.0, 3.0), abs=1e-12)
    assert L[1] == pytest.approx(0.0, abs=1e-12)
    assert L[0] == pytest.approx(math.hypot(3.0, 1.0), abs=1e-12)


# ---------------------------------------------------------------------------------------- the paper's equations


def test_printed_eq9_equals_derived_distance():
    """l of eq. 9 as printed equals hypot(X_c, Z_c) of the edge geometry when v_l is the half-length of the
    vertical edge; with the half-width (the paper's wording) it is off by the factor w / v_l."""
    rng = np.random.default_rng(3)
    X_Ls, poses = random_setup(rng, NO_MOUNT, 400)
    P = np.stack(
        [predict_measurement(p, x, focal=FOCAL, v_l=V_L, half_width=HALF_W) for p, x in zip(poses, X_Ls, strict=True)]
    )
    x1, y1, x2, y2 = P.T
    lam = FOCAL

    def eq9(v):
        return v * np.sqrt(lam**2 + ((x1 * y2 + x2 * y1) / (y1 + y2)) ** 2) / (2 * y1 * y2 / (y1 + y2))

    Z1, Z2 = lam * V_L / y1, lam * V_L / y2
    X1, X2 = x1 * V_L / y1, x2 * V_L / y2
    derived = np.hypot((X1 + X2) / 2, (Z1 + Z2) / 2)
    true = np.hypot(poses[:, 0] - X_Ls[:, 0], poses[:, 1] - X_Ls[:, 1])  # zero mount: camera at the centre
    np.testing.assert_allclose(eq9(V_L), derived, rtol=1e-13)
    np.testing.assert_allclose(landmark_vector(P, FOCAL, V_L)[:, 0], true, rtol=1e-12)
    np.testing.assert_allclose(eq9(HALF_W) / true, HALF_W / V_L, rtol=1e-12)
    # eq. 9-10 angles as printed (plain arctan) agree with the module inside |phi2| < 90 deg
    L = landmark_vector(P, FOCAL, V_L)
    np.testing.assert_allclose(L[:, 1], -np.arctan((x1 * y2 + x2 * y1) / (y1 + y2) / lam), atol=1e-14)
    np.testing.assert_allclose(L[:, 2], np.arctan(lam * (y1 - y2) / (-x1 * y2 + x2 * y1)), atol=1e-14)


def printed_eq13(X_L, L):
    """Eq. 13 exactly as printed (no mount, no pi)."""
    xl, yl, tl = X_L[..., 0], X_L[..., 1], X_L[..., 2]
    d, p1, p2 = L[..., 0], L[..., 1], L[..., 2]
    return np.stack([xl + d * np.cos(tl + p2 - p1), yl + d * np.sin(tl + p1 - p2), wrap_angle(tl - p2)], -1)


def test_printed_eq13_is_wrong_and_corrected_one_right():
    rng = np.random.default_rng(11)
    X_Ls, poses = random_setup(rng, NO_MOUNT, 400)
    P = np.stack(
        [predict_measurement(p, x, focal=FOCAL, v_l=V_L, half_width=HALF_W) for p, x in zip(poses, X_Ls, strict=True)]
    )
    L = landmark_vector(P, FOCAL, V_L)
    printed = printed_eq13(X_Ls, L)
    # the heading lacks pi: the camera looks against the landmark normal
    np.testing.assert_allclose(np.abs(wrap_angle(printed[:, 2] - poses[:, 2])), math.pi, atol=1e-9)
    # the x line uses phi2 - phi1: wrong in general (the y line is right)
    x_err = np.abs(printed[:, 0] - poses[:, 0])
    assert np.median(x_err) > 0.05 and np.mean(x_err > 1e-3) > 0.9
    np.testing.assert_allclose(printed[:, 1], poses[:, 1], atol=1e-9)
    # the alternative reading (phi2 - phi1 in both lines, docs/paper-errata.md) is wrong in y as well
    design = X_Ls[:, :2] + L[:, :1] * np.column_stack(
        [np.cos(X_Ls[:, 2] + L[:, 2] - L[:, 1]), np.sin(X_Ls[:, 2] + L[:, 2] - L[:, 1])]
    )
    assert np.median(np.abs(design - poses[:, :2]).max(axis=1)) > 0.05
    # corrected: exact
    assert pose_err(robot_pose(X_Ls, L), poses) < 1e-9


@pytest.mark.parametrize("theta_l", [0.0, math.pi])
def test_printed_eq13_position_right_in_special_cases(theta_l):
    """cos is even: with the normal along +-x (sin theta_l = 0) the printed x line happens to be right, as it
    is for a camera on the normal (phi1 = phi2) at any theta_l. With a mount offset it never is."""
    rng = np.random.default_rng(5)
    X_Ls, poses = random_setup(rng, NO_MOUNT, 200, theta_l=theta_l)
    P = np.stack(
        [predict_measurement(p, x, focal=FOCAL, v_l=V_L, half_width=HALF_W) for p, x in zip(poses, X_Ls, strict=True)]
    )
    L = landmark_vector(P, FOCAL, V_L)
    np.testing.assert_allclose(printed_eq13(X_Ls, L)[:, :2], poses[:, :2], atol=1e-9)
    # on the normal, any landmark heading: camera at l along the normal, facing the centre
    X_L = np.array([1.0, 2.0, 0.7])
    pose = np.array([1.0 + 3 * math.cos(0.7), 2.0 + 3 * math.sin(0.7), 0.7 + math.pi])
    L = landmark_vector(predict_measurement(pose, X_L, focal=FOCAL, v_l=V_L, half_width=HALF_W), FOCAL, V_L)
    np.testing.assert_allclose(printed_eq13(X_L, L)[:2], pose[:2], atol=1e-9)
    # a camera mounted ahead of the robot centre breaks the printed equation even then
    mount = CameraMount(0.38, 0.0, 0.0)
    pose_m = pose - [0.38 * math.cos(pose[2]), 0.38 * math.sin(pose[2]), 0.0]
    L = landmark_vector(predict_measurement(pose_m, X_L, mount, focal=FOCAL, v_l=V_L, half_width=HALF_W), FOCAL, V_L)
    assert np.hypot(*(printed_eq13(X_L, L)[:2] - pose_m[:2])) == pytest.approx(0.38, abs=1e-9)
    assert pose_err(robot_pose(X_L, L, mount), pose_m) < 1e-9


# ---------------------------------------------------------------------------------------- Jacobians


def numeric_jacobian(f, x, h):
    cols = []
    for j in range(x.size):
        e = np.zeros_like(x)
        e[j] = h[j] if np.ndim(h) else h
        d = f(x + e) - f(x - e)
        d[..., -1] = wrap_angle(d[..., -1]) if d.shape[-1] == 3 else d[..., -1]
        cols.append(d / (2 * e[j]))
    return np.stack(cols, axis=-1)


def sample_measurements(n, mount=NO_MOUNT, seed=0):
    rng = np.random.default_rng(seed)
    X_Ls, poses = random_setup(rng, mount, n)
    P = np.stack(
        [
            predict_measurement(p, x, mount, focal=FOCAL, v_l=V_L, half_width=HALF_W)
            for p, x in zip(poses, X_Ls, strict=True)
        ]
    )
    return X_Ls, poses, P


def test_landmark_vector_jacobian_against_finite_differences():
    _, _, P = sample_measurements(60, seed=1)
    J = landmark_vector_jacobian(P, FOCAL, V_L)
    assert J.shape == (60, 3, 4)
    for Pi, Ji in zip(P, J, strict=True):
        num = numeric_jacobian(lambda p: landmark_vector(p, FOCAL, V_L), Pi, 1e-9)
        np.testing.assert_allclose(Ji, num, rtol=1e-6, atol=1e-6 * np.abs(num).max())


@pytest.mark.parametrize("name", ["centre", "offset_yaw", "side_yaw"])
def test_robot_pose_jacobian_against_finite_differences(name):
    mount = CameraMount(*MOUNTS[name])
    X_Ls, _, P = sample_measurements(60, mount, seed=2)
    L = landmark_vector(P, FOCAL, V_L)
    J = robot_pose_jacobian(X_Ls, L, mount)
    assert J.shape == (60, 3, 3)
    for X_L, Li, Ji in zip(X_Ls, L, J, strict=True):
        num = numeric_jacobian(lambda q, X_L=X_L: robot_pose(X_L, q, mount), Li, 1e-6)
        np.testing.assert_allclose(Ji, num, rtol=1e-7, atol=1e-8)


# ---------------------------------------------------------------------------------------- covariance


def test_primary_covariance():
    C = primary_covariance()
    np.testing.assert_allclose(np.diag(C), [7.5e-6**2] * 4)  # eq. 25-26: 3.6 mm / 480 = 4.8 mm / 640
    assert np.count_nonzero(C - np.diag(np.diag(C))) == 0
    np.testing.assert_allclose(np.diag(primary_covariance((1e-5, 2e-5), 0.5)), [2.5e-11, 1e-10, 2.5e-11, 1e-10])
    np.testing.assert_array_equal(primary_covariance(7.5e-6), primary_covariance())  # square pixels
    with pytest.raises(ValueError):
        primary_covariance(sigma_px=0.0)
    with pytest.raises(ValueError):
        primary_covariance((7.5e-6, -1.0))


def test_corner_noise_maps_to_sigma_over_sqrt2():
    """Independent corner noise sigma_c per coordinate gives each element of P sigma_c / sqrt(2), uncorrelated."""
    rng = np.random.default_rng(4)
    X_L = np.array([0.0, 0.0, 0.0])
    corners = predict_corners(np.array([2.5, 0.4, math.pi - 0.1]), X_L, focal=FOCAL, v_l=V_L, half_width=HALF_W)
    s = 7.5e-6
    P = measurement_from_corners(corners + rng.normal(0.0, s, (100_000, 4, 2)))
    C = np.cov(P.T)
    np.testing.assert_allclose(np.sqrt(np.diag(C)), s / math.sqrt(2), rtol=0.01)
    corr = C / np.sqrt(np.outer(np.diag(C), np.diag(C)))
    assert np.abs(corr - np.eye(4)).max() < 0.02


def composite(P, X_L, mount):
    return robot_pose(X_L, landmark_vector(P, FOCAL, V_L), mount)


@pytest.mark.parametrize("name", ["lab", "offset_yaw"])
def test_covariance_against_numerical_propagation(name):
    mount = CameraMount(*MOUNTS[name])
    X_Ls, poses, P = sample_measurements(40, mount, seed=6)
    C_P = primary_covariance(PITCH, 1.3)
    X_R, C_R = landmark_covariance(P, C_P, FOCAL, V_L, X_Ls, mount)
    assert pose_err(X_R, poses) < 1e-9
    for Pi, X_L, Ci in zip(P, X_Ls, C_R, strict=True):
        J = numeric_jacobian(lambda p, X_L=X_L: composite(p, X_L, mount), Pi, 1e-10)
        ref = J @ C_P @ J.T
        np.testing.assert_allclose(Ci, ref, rtol=1e-5, atol=1e-7 * np.abs(ref).max())
        assert np.all(np.linalg.eigvalsh(Ci) > 0)


def mc_setup(d, sigma_px, seed):
    """A pose ``d`` m from a landmark, 35 deg off its normal, 10 deg bearing, offset and turned camera;
    returns the first-order (X_R, C_R) and the Monte Carlo errors of 200k samples of P ~ N(P, C_P)."""
    mount = CameraMount(*MOUNTS["offset_yaw"])
    X_L = np.array([3.0, 1.0, -2.2])
    ang = X_L[2] + math.radians(35)
    cam_xy = X_L[:2] + d * np.array([math.cos(ang), math.sin(ang)])
    th = ang + math.pi - math.radians(10) - mount.yaw
    pose = np.array(
        [
            *(
                cam_xy
                - [math.cos(th) * mount.x - math.sin(th) * mount.y, math.sin(th) * mount.x + math.cos(th) * mount.y]
            ),
            th,
        ]
    )
    P = predict_measurement(pose, X_L, mount, focal=FOCAL, v_l=V_L, half_width=HALF_W)
    C_P = primary_covariance(PITCH, sigma_px)
    X_R, C_R = landmark_covariance(P, C_P, FOCAL, V_L, X_L, mount)
    assert pose_err(X_R, pose) < 1e-9
    samples = np.random.default_rng(seed).multivariate_normal(P, C_P, 200_000)
    e = composite(samples, X_L, mount) - X_R
    e[:, 2] = wrap_angle(e[:, 2])
    return C_R, e


def whitened_ratios(C_R, C_mc):
    """Eigenvalues of C_R^-1/2 C_mc C_R^-T/2: all 1 when the two covariances agree, in every direction."""
    Li = np.linalg.inv(np.linalg.cholesky(C_R))
    return np.linalg.eigvalsh(Li @ C_mc @ Li.T)


def test_covariance_against_monte_carlo():
    """First-order C_R (eq. 28-29) vs 200k samples pushed through the exact equations, in the regime where
    the linearisation holds (0.7 m, 0.25 px: sigma_theta ~ 0.8 deg)."""
    C_R, e = mc_setup(0.7, 0.25, 8)
    C_mc = np.cov(e.T)
    ratio = whitened_ratios(C_R, C_mc)
    assert np.all(np.abs(ratio - 1.0) < 0.06), ratio
    np.testing.assert_allclose(np.sqrt(np.diag(C_mc) / np.diag(C_R)), 1.0, atol=0.02)
    area_ratio = math.sqrt(np.linalg.det(C_mc[:2, :2]) / np.linalg.det(C_R[:2, :2]))
    assert area_ratio == pytest.approx(1.0, abs=0.02)
    assert np.abs(e.mean(axis=0) / np.sqrt(np.diag(C_R))).max() < 0.05


def test_first_order_breaks_down_with_distance():
    """The paper's phi2 (eq. 10) comes from the depth difference of two edges 154 mm apart, so sigma_phi2
    grows with l^2; position and heading errors are then almost fully correlated, and the second-order
    terms fill the thin direction of the covariance. With the paper's sigma = 1 px the Monte Carlo ellipse
    is 4 % larger than the first-order one at 0.7 m and more than twice as large at 1.5 m."""
    areas = []
    for d in (0.7, 1.5):
        C_R, e = mc_setup(d, 1.0, 12)
        C_mc = np.cov(e.T)
        areas.append(math.sqrt(np.linalg.det(C_mc[:2, :2]) / np.linalg.det(C_R[:2, :2])))
        # the heading marginal stays first-order right
        assert math.sqrt(C_mc[2, 2] / C_R[2, 2]) == pytest.approx(1.0, abs=0.04)
    assert 1.0 < areas[0] < 1.15 and areas[1] > 2.0, areas


# ---------------------------------------------------------------------------------------- prediction


def predict(poses, X_L, mount, **kw):
    cam = OnboardCamera(RES, CCD, FOCAL, (mount.x, mount.y, mount.z), mount.yaw, mount.pitch)
    return predict_covariance(poses, X_L, (HALF_W, V_L), cam, **kw)


def facing_poses(xy, X_L, mount):
    xy = np.atleast_2d(np.asarray(xy, dtype=float))
    return np.column_stack([xy, facing_heading(xy, X_L, mount)])


@pytest.mark.parametrize("name", sorted(MOUNTS))
def test_facing_heading_points_optical_axis_at_centre(name):
    mount = CameraMount(*MOUNTS[name])
    X_L = np.array([1.0, -1.0, 2.0])
    rng = np.random.default_rng(9)
    ang = X_L[2] + rng.uniform(-1.2, 1.2, 200)
    xy = X_L[:2] + rng.uniform(1.0, 6.0, 200)[:, None] * np.column_stack([np.cos(ang), np.sin(ang)])
    poses = facing_poses(xy, X_L, mount)
    L = landmark_vector(predict_measurement(poses, X_L, mount, focal=FOCAL, v_l=V_L, half_width=HALF_W), FOCAL, V_L)
    np.testing.assert_allclose(L[:, 1], 0.0, atol=1e-12)
    # no heading can aim an axis passing farther from the robot centre than the landmark
    assert np.isnan(facing_heading([[0.0, 0.0]], [0.0, 0.1, 0.0], CameraMount(0.0, 0.3, 0.0)))[0]


def test_area_grows_with_distance_and_sigma_theta_positive():
    mount = CameraMount(*MOUNTS["lab"])
    X_L = np.array([0.0, 0.0, math.pi / 2])
    for off in (0.0, math.radians(30), math.radians(-50)):
        d = np.linspace(1.0, 5.0, 41)
        ang = X_L[2] + off
        # fixed obliquity: the camera (not the robot centre) on the ray at angle off from the normal
        cam_xy = X_L[:2] + d[:, None] * np.array([math.cos(ang), math.sin(ang)])
        th = ang + math.pi
        poses = np.column_stack([cam_xy - mount.x * np.array([math.cos(th), math.sin(th)]), np.full(d.size, th)])
        pred = predict(poses, X_L, mount)
        assert np.all(pred.valid) and np.all(pred.reason == REASON_OK)
        assert np.all(np.diff(pred.area95_cm2) > 0)
        assert np.all(np.isfinite(pred.sigma_theta)) and np.all(pred.sigma_theta > 0)
        np.testing.assert_allclose(pred.sigma_theta, np.sqrt(pred.cov[:, 2, 2]))
        assert np.all(np.linalg.eigvalsh(pred.cov) > 0)
    # head-on at 1 m (camera to landmark), sigma = 1 px: sigma_phi2 ~ 8 deg, sigma_y ~ 0.2 m
    head_on = predict(np.array([[1.38, 0.0, math.pi]]), [0.0, 0.0, 0.0], mount)
    assert 100.0 < head_on.area95_cm2[0] < 1000.0
    assert math.radians(5) < head_on.sigma_theta[0] < math.radians(12)


def test_invalid_reasons():
    mount = CameraMount(*MOUNTS["lab"])
    X_L = np.array([0.0, 0.0, 0.0])  # normal along +x
    cases = {
        "ok": (facing_poses([3.0, 0.5], X_L, mount)[0], REASON_OK),
        # behind the landmark plane, turned towards its back
        "behind_plane": (facing_poses([-3.0, 0.2], X_L, mount)[0], REASON_BEHIND),
        # in front but facing away: the landmark is behind the camera
        "behind_camera": (np.array([3.0, 0.0, 0.0]), REASON_BEHIND),
        # facing 40 deg away from the landmark: beyond the 31 deg half field of view
        "outside": (facing_poses([3.0, 0.0], X_L, mount)[0] + [0, 0, math.radians(40)], REASON_OUTSIDE_IMAGE),
        # too close: the 241 mm edge does not fit the 3.6 mm CCD at 0.2 m
        "too_close": (np.array([0.2 + 0.38, 0.0, math.pi]), REASON_OUTSIDE_IMAGE),
        # 70 deg off the normal, facing it
        "oblique": (facing_poses([3 * math.cos(1.22), 3 * math.sin(1.22)], X_L, mount)[0], REASON_TOO_OBLIQUE),
        # 30 m away: the frame edges are a few pixels long
        "small": (facing_poses([30.0, 0.0], X_L, mount)[0], REASON_TOO_SMALL),
    }
    poses = np.stack([p for p, _ in cases.values()])
    pred = predict(poses, X_L, mount)
    for (name, (_, want)), got in zip(cases.items(), pred.reason, strict=True):
        assert got == want, name
    bad = ~pred.valid
    assert np.array_equal(pred.valid, pred.reason == REASON_OK)
    assert np.all(np.isnan(pred.cov[bad])) and np.all(np.isnan(pred.area95_cm2[bad]))
    assert np.all(np.isnan(pred.sigma_theta[bad])) and np.all(np.isfinite(pred.cov[~bad]))
    # the obliquity limit is a parameter; just inside / outside 60 deg
    near = facing_poses([[2 * math.cos(a), 2 * math.sin(a)] for a in np.radians([59.0, 61.0])], X_L, mount)
    assert list(predict(near, X_L, mount).reason) == [REASON_OK, REASON_TOO_OBLIQUE]
    assert list(predict(near, X_L, mount, max_obliquity=math.radians(65)).reason) == [REASON_OK, REASON_OK]
    # the minimum size is a parameter
    assert predict(cases["small"][0][None], X_L, mount, min_edge_px=2.0).reason[0] == REASON_OK


def test_vectorised_equals_per_pose_loop():
    mount = CameraMount(*MOUNTS["offset_yaw"])
    X_L = np.array([2.0, 3.0, -0.8])
    rng = np.random.default_rng(10)
    ang = X_L[2] + rng.uniform(-1.6, 1.6, 300)
    xy = X_L[:2] + rng.uniform(0.3, 12.0, 300)[:, None] * np.column_stack([np.cos(ang), np.sin(ang)])
    poses = facing_poses(xy, X_L, mount)
    poses[::3, 2] += rng.normal(0.0, 0.4, poses[::3].shape[0])  # some not facing
    poses[1::7, 2] += math.pi
    pred = predict(poses, X_L, mount, sigma_px=0.7, chunk=37, workers=2)
    assert set(np.unique(pred.reason)) >= {REASON_OK, REASON_BEHIND, REASON_OUTSIDE_IMAGE, REASON_TOO_OBLIQUE}
    C_P = primary_covariance(PITCH, 0.7)
    for i, pose in enumerate(poses):
        one = predict(pose[None], X_L, mount, sigma_px=0.7)
        assert one.reason[0] == pred.reason[i]
        np.testing.assert_array_equal(one.cov[0], pred.cov[i])
        if pred.valid[i]:
            P = predict_measurement(pose, X_L, mount, focal=FOCAL, v_l=V_L, half_width=HALF_W)
            X_R, C_R = landmark_covariance(P, C_P, FOCAL, V_L, X_L, mount)
            assert pose_err(X_R, pose) < 1e-9
            np.testing.assert_allclose(pred.cov[i], C_R, rtol=1e-9, atol=1e-12 * np.abs(C_R).max())
            C_xy = C_R[:2, :2]
            area = math.pi * 5.991464547107979 * math.sqrt(np.linalg.det(C_xy)) * 1e4
            assert pred.area95_cm2[i] == pytest.approx(area, rel=1e-9)
            # the image check agrees with the corners
            corners = predict_corners(pose, X_L, mount, focal=FOCAL, v_l=V_L, half_width=HALF_W)
            assert np.all(np.abs(corners) <= (np.array(RES) - 1) / 2 * PITCH)


def test_input_validation():
    with pytest.raises(ValueError):
        measurement_from_corners(np.zeros((3, 2)))
    with pytest.raises(ValueError):
        landmark_vector([0.0, -1e-4, 0.0, 1e-4], FOCAL, V_L)
    pitched = CameraMount.of(OnboardCamera(RES, CCD, FOCAL, (0.0, 0.0, 0.5), pitch=0.1))
    assert (pitched.z, pitched.pitch) == (0.5, 0.1)
    with pytest.raises(ValueError, match="horizontal optical axis"):
        predict(np.zeros((2, 3)), [0.0, 0.0, 0.0], pitched)
    with pytest.raises(ValueError):
        predict(np.zeros((2, 3)), [0.0, 0.0], NO_MOUNT)
