"""Tests for uncertainty.sheet and uncertainty.sheet_errors: the sheet estimator (the robot pose fitted to all the
sheet's edges), its information (the Cramer-Rao bound), its systematic sensitivities and its prediction.

Ground truth is geometric and independent of the module: the sheet's corners are placed in the world by
``sim.landmarks.sheet_points_world`` semantics (centre, rightward axis, down) and projected through
``vision.pinhole`` with ``sim.frames.onboard_pose``. Statistics are Monte Carlo with fixed seeds, judged against
chi-square bands.
"""

import math

import numpy as np
import pytest
from scipy import stats

from sim.frames import onboard_pose
from sim.scenario.model import OnboardCamera
from uncertainty.landmark import facing_heading, landmark_vector_of_pose, mirror_pose, robot_pose
from uncertainty.onboard_camera import CameraMount
from uncertainty.se2 import wrap_angle
from uncertainty.sheet import (
    SheetCamera,
    SheetEdges,
    edge_fractions,
    estimate_pose,
    information,
    project_sheet,
    residuals,
    sensitivity,
)
from uncertainty.sheet_errors import (
    EdgeNoise,
    EdgeResponse,
    PixelNoise,
    SheetSystematics,
    frame_covariance,
    predict_fix,
    systematic_covariance,
)
from vision.landmark.detect import sheet_camera, sheet_edges
from vision.landmark.layout import DEFAULT_LAYOUT
from vision.pinhole import PinholeIntrinsics

RES = (640, 480)
CCD = (4.8e-3, 3.6e-3)
FOCAL = 4e-3
K = PinholeIntrinsics.from_ccd(RES, CCD, FOCAL)
EDGES = sheet_edges(DEFAULT_LAYOUT)
X_L = np.array([0.0, 0.0, 0.0])  # a sheet at the origin facing +x
Z_L = 0.5


def cam(pitch=0.0, yaw=0.0, z=0.5):
    return sheet_camera(K, CameraMount.of(OnboardCamera(RES, CCD, FOCAL, (0.38, 0.02, z), yaw=yaw, pitch=pitch)))


def facing_pose(dist, angle_deg, c, turn=0.0):
    a = math.radians(angle_deg)
    xy = np.array([[dist * math.cos(a), dist * math.sin(a)]])
    th = facing_heading(xy, X_L, CameraMount(c.x, c.y, c.yaw))[0] + turn
    # put the CAMERA at ~dist: the robot centre sits behind it by the mount offset
    xy = xy - np.array([[c.x * math.cos(th) - c.y * math.sin(th), c.x * math.sin(th) + c.y * math.cos(th)]])
    return np.array([xy[0, 0], xy[0, 1], facing_heading(xy, X_L, CameraMount(c.x, c.y, c.yaw))[0] + turn])


def pose_error(estimate, truth):
    e = np.asarray(estimate, dtype=float) - truth
    e[2] = wrap_angle(e[2])
    return e


def synthetic_points(pose, c, rng, sigma, edges=EDGES, spacing=1.5, X=X_L, z=Z_L, shift=None):
    """Edge points where the pipeline's scan lines would put them, with Gaussian noise across each edge (and
    each edge k moved by ``shift[k]`` pixels along the estimator's normal)."""
    ends = project_sheet(pose[None], X, z, np.asarray(edges.endpoints).reshape(-1, 2), c)[0].reshape(-1, 2, 2)
    pts, lab = [], []
    n_all, _, _, _ = edge_fractions(np.linalg.norm(ends[:, 1] - ends[:, 0], axis=1), edges.t_range, spacing, 6, 48)
    t0, t1 = edges.t_range
    for k, (a, b) in enumerate(ends):
        n = int(n_all[k])
        t = t0 + (t1 - t0) * (np.arange(n) + 0.5) / n
        d = b - a
        nrm = np.array([-d[1], d[0]]) / np.linalg.norm(d)
        p = a + t[:, None] * d + (rng.normal(0.0, sigma[k], n))[:, None] * nrm
        if shift is not None:
            p = p + shift[k] * _normal(pose, c, k, X, z)
        pts.append(p)
        lab.append(np.full(n, k))
    return np.concatenate(pts), np.concatenate(lab)


def _normal(pose, c, k, X=X_L, z=Z_L):
    """The estimator's unit normal of edge k in the image (the direction of a positive residual)."""
    ends = project_sheet(pose[None], X, z, np.asarray(EDGES.endpoints[k]), c)[0]
    a = 0.5 * (ends[0] + ends[1])
    e1, e2 = [
        residuals(pose, X, z, EDGES, c, (a + d)[None], [k])[0] for d in (np.array([1.0, 0.0]), np.array([0.0, 1.0]))
    ]
    return np.array([e1, e2])


def test_projection_matches_the_testbed_camera():
    """Sheet corners through SheetCamera equal the testbed's camera pose + pinhole (pitched and yawed)."""
    oc = OnboardCamera(RES, CCD, FOCAL, (0.38, 0.02, 0.55), yaw=0.05, pitch=0.03)
    c = sheet_camera(K, CameraMount.of(oc))
    pose = np.array([2.3, 0.4, math.pi - 0.1])
    corners = np.array([[-0.105, -0.1485], [0.105, -0.1485], [0.105, 0.1485], [-0.105, 0.1485]])
    world = np.column_stack(
        [X_L[0] - corners[:, 0] * math.sin(X_L[2]), X_L[1] + corners[:, 0] * math.cos(X_L[2]), Z_L - corners[:, 1]]
    )
    R_wc, t_wc = onboard_pose(oc, pose)
    expected = K.project((world - t_wc) @ R_wc)
    got = project_sheet(pose[None], X_L, Z_L, corners, c)[0]
    assert np.max(np.abs(got - expected)) < 1e-9


def test_noise_free_points_give_the_true_pose_from_the_paper_like_start():
    c = cam()
    rng = np.random.default_rng(0)
    for dist, ang in ((1.2, 0.0), (2.5, 25.0), (4.0, -40.0)):
        pose = facing_pose(dist, ang, c, turn=0.05)
        pts, lab = synthetic_points(pose, c, rng, np.zeros(len(EDGES)))
        start = pose + np.array([0.05, -0.04, 0.03])
        fit = estimate_pose(pts, lab, np.full(len(EDGES), 0.05), [start], X_L, Z_L, EDGES, c)
        assert fit.converged
        assert np.max(np.abs(pose_error(fit.pose, pose))) < 1e-7
        assert np.allclose(residuals(fit.pose, X_L, Z_L, EDGES, c, pts, lab), 0.0, atol=1e-6)


@pytest.mark.slow
@pytest.mark.parametrize("dist,ang", [(1.5, 0.0), (3.0, 10.0), (2.0, 40.0)])
def test_information_is_the_monte_carlo_covariance(dist, ang):
    """The inverse information (the Cramer-Rao bound) is the covariance of the fit over noisy points: the
    whitened errors' mean NEES is inside its chi-square band (400 fits)."""
    c = cam()
    pose = facing_pose(dist, ang, c)
    sigma = np.where(np.arange(len(EDGES)) < 4, 0.05, 0.025)
    C = np.linalg.inv(information(pose[None], X_L, Z_L, EDGES, c, sigma)[0])
    rng = np.random.default_rng(1)
    errs = []
    for _ in range(400):
        pts, lab = synthetic_points(pose, c, rng, sigma)
        fit = estimate_pose(pts, lab, sigma, [pose], X_L, Z_L, EDGES, c)
        errs.append(pose_error(fit.pose, pose))
        ratio = np.linalg.eigvals(np.linalg.solve(C, fit.cov)).real  # the fit's covariance: the same formula
        assert np.all((ratio > 0.6) & (ratio < 1.6)), ratio  # head-on the information changes fast with yaw
    e = np.asarray(errs)
    m = float(np.mean(np.einsum("ni,ij,nj->n", e, np.linalg.inv(C), e)))
    lo, hi = stats.chi2.ppf([0.001, 0.999], 3 * len(e)) / len(e)
    assert lo < m < hi, f"mean NEES {m:.3f} outside [{lo:.3f}, {hi:.3f}]"


@pytest.mark.slow
def test_the_covariance_under_other_noise_than_the_weights_is_the_monte_carlo_one():
    """Weights from one noise model, points drawn with another (edges 2-3 and 5 three times noisier, the others
    half): the sandwich covariance ``noise_px`` gives is the fits' scatter (mean NEES in its chi-square band over
    400 fits), and the weights' own ``(J^T W J)^-1`` is not."""
    c = cam()
    pose = facing_pose(2.0, 25.0, c)
    weights = np.where(np.arange(len(EDGES)) < 4, 0.05, 0.025)
    truth = weights * np.array([0.5, 0.5, 3.0, 3.0, 0.5, 3.0, 0.5, 0.5])
    rng = np.random.default_rng(4)
    errs, covs, naive = [], [], []
    for _ in range(400):
        pts, lab = synthetic_points(pose, c, rng, truth)
        fit = estimate_pose(pts, lab, weights, [pose], X_L, Z_L, EDGES, c, noise_px=truth)
        errs.append(pose_error(fit.pose, pose))
        covs.append(fit.cov)
        naive.append(estimate_pose(pts, lab, weights, [pose], X_L, Z_L, EDGES, c).cov)
    e = np.asarray(errs)
    lo, hi = stats.chi2.ppf([0.001, 0.999], 3 * len(e)) / len(e)
    m = float(np.mean(np.einsum("ni,ij,nj->n", e, np.linalg.inv(np.mean(covs, axis=0)), e)))
    assert lo < m < hi, f"mean NEES {m:.3f} outside [{lo:.3f}, {hi:.3f}]"
    m_naive = float(np.mean(np.einsum("ni,ij,nj->n", e, np.linalg.inv(np.mean(naive, axis=0)), e)))
    assert not lo < m_naive < hi, f"the weights' covariance passes too ({m_naive:.3f}): the test cannot tell"


def test_pixel_noise_variance_of_the_grey_image():
    """Shot plus read noise per channel, weighted by the luminance weights squared, a clipped channel without
    noise, and 1/12 for each rounding; a grey sensor's pixels directly."""
    rgb = np.array([[[100, 200, 50], [255, 0, 10]]], dtype=np.uint8)
    p = PixelNoise(0.05, 1.0)
    w2 = np.square(p.channel_weights)
    per = np.array([[[6.0, 11.0, 3.5], [0.0, 1.0, 1.5]]]) + 1.0 / 12.0
    assert np.allclose(p.grey_variance(rgb), per @ w2 + 1.0 / 12.0)
    grey = PixelNoise(0.05, 1.0, None)
    assert np.allclose(grey.grey_variance(np.array([[100, 255]], dtype=np.uint8)), [6.0 + 1 / 12, 1 / 12])
    with pytest.raises(ValueError, match="must be"):
        grey.grey_variance(rgb)
    with pytest.raises(ValueError, match="read_sigma"):
        PixelNoise(0.05, -1.0)


def test_edge_noise_scales_with_strength_and_window():
    noise = EdgeNoise(0.03, 0.02, 40.0, 80.0, strength_exponent=0.5, wide_factor=1.25, wide_clear_px=5.0)
    got = noise.sigma([20.0, 160.0, 40.0, 2000.0], [False, True, False, True], noise.wide([5.0, 2.0, 8.0, 1.0]))
    assert got.tolist() == pytest.approx(
        [0.03 * math.sqrt(2.0) * 1.25, 0.02 / math.sqrt(2.0), 0.03 * 1.25, 0.02 / math.sqrt(3.0)]
    )  # the last clipped at 3x the strength
    assert EdgeNoise.from_dict(noise.to_dict()) == noise
    legacy = EdgeNoise.from_dict(
        {"inner_px": 0.03, "outer_px": 0.02, "inner_strength": 40.0, "outer_strength": 80.0, "outer_min_margin_px": 2.0}
    )
    assert legacy.sigma(20.0, False, legacy.wide(50.0)) == pytest.approx(0.06)  # 1 / strength, one window
    assert EdgeNoise.from_dict(legacy.to_dict()) == legacy
    with pytest.raises(ValueError, match="wide_factor"):
        EdgeNoise(0.03, 0.02, wide_factor=0.0)


def test_predict_fix_takes_the_wide_window_where_the_band_is_wide():
    """Near the sheet the band (18 mm) spans >= 5 px and the detector centres with its wide window there:
    ``C_frame`` grows with ``wide_factor`` at 1 m, not at 4 m, where the band is ~2.5 px."""
    c = cam()
    poses = np.stack([facing_pose(1.0, 10.0, c), facing_pose(4.0, 10.0, c)])
    narrow = EdgeNoise(0.03, 0.02, wide_clear_px=5.0)
    wide = EdgeNoise(0.03, 0.02, wide_factor=2.0, wide_clear_px=5.0)
    kw = {"margin_m": DEFAULT_LAYOUT.margin, "band_m": DEFAULT_LAYOUT.frame_band, "gap_m": min(DEFAULT_LAYOUT.gap)}
    a = predict_fix(poses, X_L, Z_L, EDGES, c, RES, narrow, SheetSystematics(), **kw).cov_frame
    b = predict_fix(poses, X_L, Z_L, EDGES, c, RES, wide, SheetSystematics(), **kw).cov_frame
    assert np.trace(b[0]) > 1.5 * np.trace(a[0])
    assert np.allclose(b[1], a[1])


def test_outer_edges_add_information():
    c = cam()
    pose = facing_pose(3.0, 0.0, c)
    inner = np.arange(len(EDGES)) < 4
    C_in = np.linalg.inv(information(pose[None], X_L, Z_L, EDGES, c, 0.05, use=inner)[0])
    C_all = np.linalg.inv(information(pose[None], X_L, Z_L, EDGES, c, 0.05)[0])
    assert C_all[2, 2] < 0.6 * C_in[2, 2]
    assert C_all[0, 0] + C_all[1, 1] < 0.6 * (C_in[0, 0] + C_in[1, 1])


@pytest.mark.parametrize(
    "wrt,index,delta",
    [("landmark", 0, 0.004), ("landmark", 1, 0.004), ("landmark", 2, 0.008), ("camera", 1, 0.005), ("edges", 5, 0.2)],
)
def test_sensitivity_is_what_a_refit_does(wrt, index, delta):
    """dp/ds predicts the pose a fit finds when the truth differs from what the estimator assumes."""
    c = cam()
    pose = facing_pose(2.0, 20.0, c)
    sigma = np.full(len(EDGES), 0.04)
    A = sensitivity(pose[None], X_L, Z_L, EDGES, c, sigma, wrt)[0]
    X, z, c_true = X_L.copy(), Z_L, c
    if wrt == "landmark":
        if index == 0:
            X = X + delta * np.array([-math.sin(X_L[2]), math.cos(X_L[2]), 0.0])
        elif index == 1:
            z = Z_L + delta
        else:
            X = X + np.array([0.0, 0.0, delta])
    elif wrt == "camera":
        c_true = c.shift(yaw=delta)
    pts, lab = synthetic_points(pose, c_true, np.random.default_rng(2), np.zeros(len(EDGES)), X=X, z=z)
    if wrt == "edges":
        ends = project_sheet(pose[None], X_L, Z_L, np.asarray(EDGES.endpoints).reshape(-1, 2), c)[0]
        d = ends[2 * index + 1] - ends[2 * index]
        pts[lab == index] += delta * np.array([-d[1], d[0]]) / np.linalg.norm(d)
    fit = estimate_pose(pts, lab, sigma, [pose], X_L, Z_L, EDGES, c)
    predicted = A[:, index] * delta
    moved = pose_error(fit.pose, pose)
    assert np.allclose(moved, predicted, atol=0.05 * np.max(np.abs(predicted)) + 2e-4), (moved, predicted)


def test_a_pitched_mount_is_absorbed_when_the_pitch_is_estimated():
    c = cam()
    pose = facing_pose(2.5, 15.0, c)
    pts, lab = synthetic_points(pose, c.shift(pitch=0.006), np.random.default_rng(3), np.zeros(len(EDGES)))
    sigma = np.full(len(EDGES), 0.04)
    fixed = estimate_pose(pts, lab, sigma, [pose], X_L, Z_L, EDGES, c)
    free = estimate_pose(pts, lab, sigma, [pose], X_L, Z_L, EDGES, c, pitch_sigma=math.radians(1.0))
    assert abs(free.pitch - 0.006) < 1e-4
    assert np.max(np.abs(pose_error(free.pose, pose))) < 1e-4
    r_fixed = residuals(fixed.pose, X_L, Z_L, EDGES, c, pts, lab)
    assert np.sqrt(np.mean(r_fixed**2)) > 1.0  # without the pitch the edges cannot fit (px)


def test_the_mirror_mode_is_found():
    """Head-on far away the sheet's yaw sign is weakly seen: from the pose and its mirror image the fit finds
    two minima, the true one the better."""
    c = cam()
    pose = facing_pose(4.0, 6.0, c)
    pts, lab = synthetic_points(pose, c, np.random.default_rng(4), np.full(len(EDGES), 0.03))
    mirror = facing_pose(4.0, -6.0, c)
    fit = estimate_pose(pts, lab, np.full(len(EDGES), 0.03), [pose, mirror], X_L, Z_L, EDGES, c)
    assert len(fit.modes) >= 1
    assert np.max(np.abs(fit.pose[:2] - pose[:2])) < 0.05


def test_mirror_pose_keeps_distance_and_bearing_and_flips_the_view():
    c = cam()
    mount = CameraMount(c.x, c.y, c.yaw)
    pose = facing_pose(6.0, 30.0, c, turn=0.05)
    L = landmark_vector_of_pose(X_L, pose, mount)
    np.testing.assert_allclose(robot_pose(X_L, L, mount), pose, atol=1e-12)  # the inverse of eq. 12-13
    m = mirror_pose(X_L, pose, mount)
    Lm = landmark_vector_of_pose(X_L, m, mount)
    np.testing.assert_allclose(Lm[:2], L[:2], atol=1e-12)  # same distance, same image bearing
    assert Lm[1] - Lm[2] == pytest.approx(-(L[1] - L[2]), abs=1e-12)  # the line of sight's angle to the normal
    np.testing.assert_allclose(mirror_pose(X_L, m, mount), pose, atol=1e-12)
    # the sheet is in the same place in both images, mirrored
    corners = np.array([[-0.1, -0.14], [0.1, -0.14], [0.1, 0.14], [-0.1, 0.14]])
    a, b = project_sheet(np.stack([pose, m]), X_L, Z_L, corners, c)
    np.testing.assert_allclose(a.mean(axis=0), b.mean(axis=0), atol=0.5)


def test_a_face_on_start_finds_the_true_mode_through_the_mirror():
    """A sheet 6 m away seen 30 deg off its normal, the fit started face on (where a yaw estimated near 0 puts
    it, between the two modes): with the mirror of the best solution as a second start the true mode is found
    and the mirror's cost is clearly worse."""
    c = cam()
    pose = facing_pose(6.0, 30.0, c)
    sigma = np.full(len(EDGES), 0.03)
    face_on = facing_pose(6.0, 0.0, c)
    mount = CameraMount(c.x, c.y, c.yaw)
    for seed in range(4):
        pts, lab = synthetic_points(pose, c, np.random.default_rng(seed), sigma)
        fit = estimate_pose(pts, lab, sigma, [face_on], X_L, Z_L, EDGES, c, mirror=lambda p: mirror_pose(X_L, p, mount))
        assert np.max(np.abs(pose_error(fit.pose, pose)[:2])) < 0.05, seed
        assert len(fit.modes) == 2 and fit.modes[1][1] - fit.modes[0][1] > 10.0


@pytest.mark.slow
def test_systematic_covariance_matches_monte_carlo_of_installations():
    """C_sys predicts the scatter of the fits over random landmark placements and camera yaws (noise-free
    points), 300 draws: the mean NEES is inside its chi-square band."""
    c = cam()
    pose = facing_pose(2.0, 30.0, c)
    sigma = np.full(len(EDGES), 0.04)
    sy = SheetSystematics(landmark_along_m=0.004, landmark_up_m=0.003, landmark_yaw=0.01, camera_yaw=0.004)
    S = systematic_covariance(pose[None], X_L, Z_L, EDGES, c, sigma, sy, pitch_sigma=math.radians(1.0))[0]
    rng = np.random.default_rng(5)
    errs = []
    for _ in range(300):
        along, up, yaw, cy = rng.normal(0.0, [0.004, 0.003, 0.01, 0.004])
        X = X_L + np.array([-along * math.sin(X_L[2]), along * math.cos(X_L[2]), yaw])
        pts, lab = synthetic_points(pose, c.shift(yaw=cy), rng, np.zeros(len(EDGES)), X=X, z=Z_L + up)
        fit = estimate_pose(pts, lab, sigma, [pose], X_L, Z_L, EDGES, c, pitch_sigma=math.radians(1.0))
        errs.append(pose_error(fit.pose, pose))
    e = np.asarray(errs)
    m = float(np.mean(np.einsum("ni,ij,nj->n", e, np.linalg.inv(S), e)))
    lo, hi = stats.chi2.ppf([0.001, 0.999], 3 * len(e)) / len(e)
    assert lo < m < hi, f"mean NEES {m:.3f} outside [{lo:.3f}, {hi:.3f}]"


def test_predict_fix_validity_and_parts():
    c = cam()
    noise = EdgeNoise(0.05, 0.025, 30.0, 60.0)
    poses = np.stack(
        [facing_pose(2.0, 10.0, c), facing_pose(2.0, 75.0, c), facing_pose(0.3, 0.0, c), facing_pose(12.0, 0.0, c)]
    )
    behind = facing_pose(2.0, 10.0, c)
    behind[:2] *= -1.0  # behind the sheet
    poses = np.vstack([poses, behind])
    sy = SheetSystematics(landmark_yaw=0.01)
    pred = predict_fix(
        poses, X_L, Z_L, EDGES, c, RES, noise, sy, margin_m=DEFAULT_LAYOUT.margin, band_m=DEFAULT_LAYOUT.frame_band
    )
    assert pred.valid.tolist() == [True, False, False, False, False]
    assert [pred.reason_text(i) for i in range(1, 5)] == [
        "too oblique",
        "a corner of the sheet is outside the image",
        "too small in the image",
        "behind the camera or seen from behind",
    ]
    assert np.allclose(pred.cov[0], pred.cov_frame[0] + pred.cov_sys[0])
    assert np.all(np.linalg.eigvalsh(pred.cov_sys[0]) > 0)


def test_edge_fractions_match_the_scan_rule():
    n, saa, sab, sbb = edge_fractions(np.array([10.0, 100.0, 1000.0]), (0.12, 0.88), 1.5, 6, 48)
    assert n.tolist() == [6.0, 51.0 if 100 * 0.76 / 1.5 + 1 < 48 else 48.0, 48.0]
    for i, k in enumerate(n.astype(int)):
        t = 0.12 + 0.76 * (np.arange(k) + 0.5) / k
        assert math.isclose(saa[i], np.sum((1 - t) ** 2)) and math.isclose(sbb[i], np.sum(t**2))
        assert math.isclose(sab[i], np.sum(t * (1 - t)))


def test_sheet_edges_follow_the_layout():
    e = sheet_edges(DEFAULT_LAYOUT)
    iw, ih = DEFAULT_LAYOUT.inner_frame_size
    ow, oh = DEFAULT_LAYOUT.outer_frame_size
    assert len(e) == 8 and e.names[0] == "inner_top" and e.names[4] == "outer_top"
    assert np.allclose(e.endpoints[0], [[-iw / 2, -ih / 2], [iw / 2, -ih / 2]])
    assert np.allclose(e.endpoints[6], [[ow / 2, oh / 2], [-ow / 2, oh / 2]])
    with pytest.raises(ValueError):
        SheetEdges(np.zeros((3, 2, 2)), ("a", "b"))
    assert isinstance(cam(), SheetCamera)


def test_a_known_edge_response_is_undone():
    """Edge points seen off their true edges by known per-edge offsets (the detector's response) give the true
    pose when the estimator is told the offsets, and a biased one when it is not."""
    c = cam()
    pose = facing_pose(3.0, 20.0, c)
    offset = np.array([0.2, -0.1, 0.15, 0.05, -0.05, 0.1, 0.0, 0.12])
    pts, lab = synthetic_points(pose, c, np.random.default_rng(0), np.zeros(len(EDGES)), shift=offset)
    sigma = np.full(len(EDGES), 0.03)
    told = estimate_pose(pts, lab, sigma, [pose], X_L, Z_L, EDGES, c, offset_px=offset)
    untold = estimate_pose(pts, lab, sigma, [pose], X_L, Z_L, EDGES, c)
    assert np.max(np.abs(pose_error(told.pose, pose))) < 1e-7
    assert np.max(np.abs(pose_error(untold.pose, pose)[:2])) > 1e-3
    with pytest.raises(ValueError, match="offset_px"):
        estimate_pose(pts, lab, sigma, [pose], X_L, Z_L, EDGES, c, offset_px=offset[:4])


@pytest.mark.slow
def test_systematic_covariance_counts_the_edge_detectors_offsets():
    """Each pose's edges off by a random offset of their own (the edge detector's sampling phase, fixed while the
    robot stands still) plus point noise: the fits scatter as ``frame + systematic(edge_px)`` says (mean NEES in
    its chi-square band, 400 poses' fits), and well outside the band of the point noise alone."""
    c = cam()
    pose = facing_pose(2.5, 30.0, c)
    sigma = np.where(np.arange(len(EDGES)) < 4, 0.03, 0.02)
    phase = np.where(np.arange(len(EDGES)) < 4, 0.02, 0.01)
    C0 = frame_covariance(pose[None], X_L, Z_L, EDGES, c, sigma)[0]
    C = C0 + systematic_covariance(pose[None], X_L, Z_L, EDGES, c, sigma, SheetSystematics(), edge_px=phase)[0]
    rng = np.random.default_rng(3)
    errs = []
    for _ in range(400):
        pts, lab = synthetic_points(pose, c, rng, sigma, shift=rng.normal(0.0, phase))
        errs.append(pose_error(estimate_pose(pts, lab, sigma, [pose], X_L, Z_L, EDGES, c).pose, pose))
    e = np.asarray(errs)
    lo, hi = stats.chi2.ppf([0.001, 0.999], 3 * len(e)) / len(e)
    m = float(np.mean(np.einsum("ni,ij,nj->n", e, np.linalg.inv(C), e)))
    m0 = float(np.mean(np.einsum("ni,ij,nj->n", e, np.linalg.inv(C0), e)))
    assert lo < m < hi, f"mean NEES {m:.3f} outside [{lo:.3f}, {hi:.3f}]"
    assert m0 > hi


def test_edge_response_tables():
    r = EdgeResponse(
        (2.0, 3.0, 4.0), (0.2, 0.05, 0.0), (0.0, 0.04, 0.01), (0.04, 0.01, 0.004), (0.02, 0.008, 0.004), 0.012, 0.01
    )
    assert r.offsets([1.0, 2.5, 9.0], [False, False, False]).tolist() == pytest.approx([0.2, 0.125, 0.0])
    assert r.offsets(2.5, True) == pytest.approx(0.02)
    assert r.systematic([3.5, 3.5], [False, True]).tolist() == pytest.approx(
        [math.hypot(0.007, 0.012), math.hypot(0.006, 0.01)]
    )
    assert EdgeResponse.from_dict(r.to_dict()) == r
    with pytest.raises(ValueError, match="knots_px"):
        EdgeResponse((3.0, 2.0), (0.0, 0.0), (0.0, 0.0), (0.0, 0.0), (0.0, 0.0))
    with pytest.raises(ValueError, match="inner_phase_px"):
        EdgeResponse((2.0, 3.0), (0.0, 0.0), (0.0, 0.0), (-0.1, 0.0), (0.0, 0.0))
    with pytest.raises(ValueError, match="outer_px"):
        EdgeResponse((2.0, 3.0), (0.0, 0.0), (0.0, math.nan), (0.0, 0.0), (0.0, 0.0))
