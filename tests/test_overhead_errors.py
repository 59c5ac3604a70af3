"""Tests for uncertainty.overhead_errors: the two-level error model of an overhead fix.

Every systematic term is checked against a Monte Carlo of its source through the real estimation chain (eq.
3-8, 20-23 with the calibrated spherical transformation): draws of the source, the LEDs' raw pixels as the
perturbed world would image them, the estimate with what the pipeline knows, and the sample covariance against
the predicted one, judged by its mean NEES in the chi-square band. The calibration is the shipped cam_west one.
"""

import math
from dataclasses import replace

import numpy as np
import pytest
from scipy import stats

from uncertainty.fast_camera import FastCalibration
from uncertainty.overhead import (
    RADIUS_NORM,
    chain_estimate,
    diagonal_alphas,
    fuse_two,
    hypotenuse_pose,
    parameter_names,
    untilt,
)
from uncertainty.overhead_errors import FrameNoise, OverheadSystematics, correct_with, frame_cov, predict_fix
from uncertainty.se2 import wrap_angle


@pytest.fixture(scope="module")
def setup(lab, shipped_calibrations):
    calib = shipped_calibrations["cam_west"]
    return lab, calib, FastCalibration.from_calibration(calib), lab.robot().leds


POSES = np.array([[2.6, 3.0, 0.3], [3.9, 2.1, 1.2], [1.2, 4.6, -2.0]])


def _band(n_samples: int) -> tuple[float, float]:
    lo, hi = stats.chi2.ppf([0.001, 0.999], 3 * n_samples)
    return lo / n_samples, hi / n_samples


def _estimate(fast, raw, leds, CD):
    n = raw.shape[0]
    usable = np.ones((n, 4), dtype=bool)
    valid = np.ones(n, dtype=bool)
    L = leds.positions()
    s = fast.scale(float(leds.height))
    mean, _, _, _ = chain_estimate(
        fast.correct(raw), CD, usable, valid, s, fast.center, diagonal_alphas(L), fast.position, float(fast.yaw)
    )
    return mean


def _parameters(calib):
    """The calibration's parameter vector, built from its fields by name (uncertainty.overhead.parameter_names)."""
    values = {"c_u": calib.center[0], "c_v": calib.center[1], "x": calib.position[0], "y": calib.position[1]}
    values.update(yaw=calib.yaw, tilt_x=calib.tilt[0], tilt_y=calib.tilt[1])
    values.update({f"b{2 * k + 1}": a * RADIUS_NORM ** (2 * k + 1) for k, a in enumerate(calib.theta_coeffs)})
    return np.array([values[n] for n in parameter_names(len(calib.theta_coeffs))])


def _estimate_with(calib, p, raw, leds, CD):
    """The chain's estimate from raw LED pixels with the calibration given by its parameter vector ``p``."""
    nt = len(calib.theta_coeffs)
    ix = {n: i for i, n in enumerate(parameter_names(nt))}
    coeffs = p[2 : 2 + nt] / RADIUS_NORM ** (2 * np.arange(nt) + 1)
    yaw = float(p[ix["yaw"]])
    n = raw.shape[0]
    est, _, _, _ = chain_estimate(
        correct_with(raw, p[:2], coeffs, yaw, p[[ix["tilt_x"], ix["tilt_y"]]]),
        CD,
        np.ones((n, 4), bool),
        np.ones(n, bool),
        (calib.position[2] - leds.height) * coeffs[0],
        p[:2],
        diagonal_alphas(leds.positions()),
        (p[ix["x"]], p[ix["y"]], calib.position[2]),
        yaw,
    )
    return est


def _led_world(poses, L):
    c, s = np.cos(poses[:, 2]), np.sin(poses[:, 2])
    return np.stack(
        [
            poses[:, 0, None] + c[:, None] * L[:, 0] - s[:, None] * L[:, 1],
            poses[:, 1, None] + s[:, None] * L[:, 0] + c[:, None] * L[:, 1],
            np.broadcast_to(L[:, 2], (poses.shape[0], 4)),
        ],
        axis=-1,
    )


def _nees(errors, C):
    e = np.asarray(errors)
    e[:, 2] = wrap_angle(e[:, 2])
    return float(np.mean(np.einsum("ni,ij,nj->n", e, np.linalg.inv(C), e)))


def test_frame_cov_is_radial_and_tangential(setup):
    """In the radial part of the correction (the tilt's rectification: tests/test_tilted_camera.py)."""
    _, calib, _, _ = setup
    calib = replace(calib, tilt=(0.0, 0.0))
    fast = FastCalibration.from_calibration(calib)
    noise = calib.frame_noise
    cu, cv = calib.center
    for ang in (0.0, 0.7, 2.0):
        r = 120.0
        uv = np.array([cu + r * math.cos(ang), cv + r * math.sin(ang)])
        C = frame_cov(calib, noise, uv)
        n = np.array([math.cos(ang), math.sin(ang)])
        t = np.array([-n[1], n[0]])
        p_r, p_t = noise.raw_variances(np.array(r))
        # the gains of the spherical transformation, by finite differences of the correction
        h = 1e-4
        g_r = np.linalg.norm(
            correct_with(uv + h * n, calib.center, calib.theta_coeffs)
            - correct_with(uv - h * n, calib.center, calib.theta_coeffs)
        ) / (2 * h)
        g_t = np.linalg.norm(
            correct_with(uv + h * t, calib.center, calib.theta_coeffs)
            - correct_with(uv - h * t, calib.center, calib.theta_coeffs)
        ) / (2 * h)
        assert math.isclose(n @ C @ n, g_r**2 * p_r, rel_tol=1e-5)
        assert math.isclose(t @ C @ t, g_t**2 * p_t, rel_tol=1e-5)
        assert abs(n @ C @ t) < 1e-9 * (n @ C @ n)
    uv = np.array([cu + 50.0, cv])
    assert np.allclose(frame_cov(fast, noise, uv), frame_cov(calib, noise, uv))


def test_frame_part_is_the_papers_chain_with_the_frame_noise(setup):
    """C_frame of predict_fix = eq. 20-23 (hypotenuse_pose + fuse_two) with C_D the per-frame noise, for LEDs
    whose errors are independent; without systematic sources (nor measured centroid offsets) C_sys is 0."""
    _, calib, fast, leds = setup
    noise = replace(
        calib.frame_noise, radial_correlation=0.0, offset_radii_px=(), offset_radial_px2=(), offset_tangential_px2=()
    )
    pred = predict_fix(fast, noise, None, POSES, leds)
    L = leds.positions()
    for i, pose in enumerate(POSES):
        raw = fast.project_world(_led_world(pose[None], L))[0]
        CD = frame_cov(calib, calib.frame_noise, raw)
        uvc = fast.correct(raw)
        X_K = (fast.position[0], fast.position[1], fast.yaw)
        X, C = hypotenuse_pose(
            uvc[[2, 3]],
            uvc[[0, 1]],
            CD[[2, 3]],
            CD[[0, 1]],
            fast.center,
            fast.scale(leds.height),
            diagonal_alphas(L),
            X_K,
        )
        x, Cf = fuse_two(X[0], C[0], X[1], C[1])
        assert np.allclose(pred.cov_frame[i], Cf, rtol=1e-6, atol=1e-14)
        assert np.allclose(pred.mean[i][:2], x[:2], atol=1e-9)
        assert np.allclose(pred.cov_sys[i], 0.0)


def test_correlated_radial_errors_are_the_monte_carlo(setup):
    """With the LEDs' radial errors correlated (rho = 0.3 here, the lab's measured ~0.15 doubled to be seen) the
    frame part of predict_fix matches a Monte Carlo of the raw pixels: each LED's radial and tangential errors
    with the FrameNoise variances, the radial ones equicorrelated between LEDs, through the real chain."""
    _, calib, fast, leds = setup
    noise = replace(calib.frame_noise, radial_correlation=0.3)
    pred = predict_fix(fast, noise, None, POSES, leds)
    independent = predict_fix(fast, replace(noise, radial_correlation=0.0), None, POSES, leds)
    L = leds.positions()
    raw = fast.project_world(_led_world(POSES, L))
    CD = frame_cov(calib, noise, raw)
    base = _estimate(fast, raw, leds, CD)
    d = raw - np.asarray(fast.center)
    r = np.hypot(d[..., 0], d[..., 1])
    n_r = d / r[..., None]
    n_t = np.stack([-n_r[..., 1], n_r[..., 0]], axis=-1)
    p_r, p_t = noise.raw_variances(r)
    rho = noise.radial_correlation
    R = np.linalg.cholesky((1 - rho) * np.eye(4) + rho * np.ones((4, 4)))
    rng = np.random.default_rng(5)
    m = 3000
    errs = []
    for _ in range(m):
        zr = R @ rng.standard_normal(4)
        zt = rng.standard_normal(4)
        e = (zr * np.sqrt(p_r))[..., None] * n_r + (zt * np.sqrt(p_t))[..., None] * n_t
        errs.append(_estimate(fast, raw + e, leds, CD) - base)
    errs = np.array(errs)
    lo, hi = _band(m)
    nees = [_nees(errs[:, i].copy(), pred.cov_frame[i]) for i in range(len(POSES))]
    assert all(lo < v < hi for v in nees), nees
    # the independent model fails on the same draws, both ways: under the camera the four radial directions
    # point apart and a shared outward error mostly rescales the pattern (it overestimates); off axis they point
    # alike and the shared error moves the pattern (it underestimates)
    alone = [_nees(errs[:, i].copy(), independent.cov_frame[i]) for i in range(len(POSES))]
    assert alone[0] < lo and alone[1] > hi and alone[2] > hi, alone


def test_led_placement_term_is_the_monte_carlo(setup):
    _, calib, fast, leds = setup
    sigma = 0.002
    pred = predict_fix(fast, calib.frame_noise, None, POSES, leds, OverheadSystematics(led_position_m=sigma))
    L = leds.positions()
    rng = np.random.default_rng(11)
    CD = frame_cov(calib, calib.frame_noise, fast.project_world(_led_world(POSES, L)))
    base = _estimate(fast, fast.project_world(_led_world(POSES, L)), leds, CD)
    errs = [[] for _ in POSES]
    for _ in range(400):
        Lm = L.copy()
        Lm[:, :2] += rng.normal(0.0, sigma, (4, 2))
        est = _estimate(fast, fast.project_world(_led_world(POSES, Lm)), leds, CD)
        for i in range(len(POSES)):
            errs[i].append(est[i] - base[i])
    lo, hi = _band(400)
    for i in range(len(POSES)):
        assert lo < _nees(errs[i], pred.sources["led_placement"][i]) < hi


def test_calibration_term_is_the_monte_carlo(setup):
    """Parameters drawn from the calibration's own covariance, the LEDs imaged by the unperturbed camera and
    estimated with the perturbed calibration."""
    _, calib, fast, leds = setup
    pred = predict_fix(fast, calib.frame_noise, calib.errors, POSES, leds)
    L = leds.positions()
    raw = fast.project_world(_led_world(POSES, L))
    CD = frame_cov(calib, calib.frame_noise, raw)
    S = np.asarray(calib.errors.parameter_cov)
    rng = np.random.default_rng(12)
    p0 = _parameters(calib)
    base = _estimate(fast, raw, leds, CD)
    errs = [[] for _ in POSES]
    draws = rng.multivariate_normal(np.zeros(p0.size), S, 400)
    for d in draws:
        est = _estimate_with(calib, p0 + d, raw, leds, CD)
        for i in range(len(POSES)):
            errs[i].append(est[i] - base[i])
    lo, hi = _band(400)
    for i in range(len(POSES)):
        assert lo < _nees(errs[i], pred.sources["calibration"][i]) < hi


def test_tilt_is_absorbed_by_the_in_place_fit(setup):
    """A camera calibrated as mounted has its tilt fitted: a further tilt of the world is refitted into the tilt
    parameters (the refit mode), which leaves the estimate where it was, while the same tilt unmodelled moves it by
    centimetres; its predicted systematic term is nil beside the LEDs' placement."""
    _, calib, fast, leds = setup
    tilt = math.radians(0.5)
    sy = OverheadSystematics(tilt=tilt, led_position_m=0.002)
    pred = predict_fix(fast, calib.frame_noise, calib.errors, POSES, leds, sy)
    L = leds.positions()
    world = _led_world(POSES, L)
    raw = fast.project_world(world)
    CD = frame_cov(calib, calib.frame_noise, raw)
    base = _estimate(fast, raw, leds, CD)
    tilted = fast.project_world(untilt(world, calib.position, (tilt, 0.0)))
    unabsorbed = _estimate(fast, tilted, leds, CD) - base
    refit = np.asarray(calib.errors.modes["tilt_x"]) * tilt
    left = _estimate_with(calib, _parameters(calib) + refit, tilted, leds, CD) - base
    for i in range(len(POSES)):
        assert np.linalg.norm(unabsorbed[i, :2]) > 0.01
        assert np.linalg.norm(left[i, :2]) < 0.02 * np.linalg.norm(unabsorbed[i, :2])
        assert np.trace(pred.sources["tilt_x"][i]) < 1e-3 * np.trace(pred.sources["led_placement"][i])


def test_centroid_term_and_total(setup):
    """The scenario's declared centroid offset (a calibration whose frames did not measure the offsets)."""
    _, calib, fast, leds = setup
    noise = replace(calib.frame_noise, offset_radii_px=(), offset_radial_px2=(), offset_tangential_px2=())
    sy = OverheadSystematics(tilt=math.radians(0.3), height_m=0.01, led_position_m=0.002, centroid_px=0.05)
    pred = predict_fix(fast, noise, calib.errors, POSES, leds, sy)
    assert set(pred.sources) == {"calibration", "tilt_x", "tilt_y", "height", "led_placement", "centroid"}
    total = sum(pred.sources.values())
    assert np.allclose(pred.cov_sys, 0.5 * (total + np.swapaxes(total, 1, 2)))
    assert np.allclose(pred.cov, pred.cov_frame + pred.cov_sys)
    # in place, the fit on the pattern in the LED plane absorbs a height error
    assert np.max(np.abs(pred.sources["height"])) < 1e-3 * np.max(np.abs(pred.sources["led_placement"]))
    L = leds.positions()
    raw = fast.project_world(_led_world(POSES, L))
    CD = frame_cov(calib, calib.frame_noise, raw)
    base = _estimate(fast, raw, leds, CD)
    rng = np.random.default_rng(13)
    errs = [_estimate(fast, raw + rng.normal(0.0, 0.05, raw.shape), leds, CD) - base for _ in range(400)]
    lo, hi = _band(400)
    for i in range(len(POSES)):
        assert lo < _nees([e[i] for e in errs], pred.sources["centroid"][i]) < hi


def test_measured_centroid_offsets_replace_the_declared_constant(setup):
    """With the offsets the characterisation frames measured (radial and tangential mean squares by radius), the
    centroid term is the Monte Carlo of offsets drawn so, LED by LED, along and across each LED's radius; the
    scenario's declared constant no longer enters."""
    _, calib, fast, leds = setup
    noise = calib.frame_noise
    assert noise.offset_radii_px, "the shipped characterisation measures the offsets"
    pred = predict_fix(fast, noise, None, POSES, leds, OverheadSystematics(centroid_px=0.3))
    L = leds.positions()
    raw = fast.project_world(_led_world(POSES, L))
    CD = frame_cov(calib, noise, raw)
    base = _estimate(fast, raw, leds, CD)
    d = raw - np.asarray(calib.center)
    r = np.hypot(d[..., 0], d[..., 1])
    n_r = d / r[..., None]
    n_t = np.stack([-n_r[..., 1], n_r[..., 0]], axis=-1)
    o_r, o_t = noise.raw_offset_variances(r)
    rng = np.random.default_rng(14)
    errs = []
    for _ in range(400):
        a, b = rng.normal(size=r.shape) * np.sqrt(o_r), rng.normal(size=r.shape) * np.sqrt(o_t)
        errs.append(_estimate(fast, raw + a[..., None] * n_r + b[..., None] * n_t, leds, CD) - base)
    lo, hi = _band(400)
    for i in range(len(POSES)):
        assert lo < _nees([e[i] for e in errs], pred.sources["centroid"][i]) < hi
    declared = predict_fix(fast, noise, None, POSES, leds, OverheadSystematics(centroid_px=0.01))
    assert np.allclose(declared.sources["centroid"], pred.sources["centroid"])


def test_frame_noise_offsets_round_trip_and_are_checked(setup):
    noise = setup[1].frame_noise
    assert FrameNoise.from_dict(noise.to_dict()) == noise
    assert (
        FrameNoise.from_dict({k: v for k, v in noise.to_dict().items() if not k.startswith("offset")}).offset_radii_px
        == ()
    )
    with pytest.raises(ValueError, match="offsets"):
        replace(noise, offset_radial_px2=noise.offset_radial_px2[:-1])
    with pytest.raises(ValueError, match="offsets"):
        replace(noise, offset_radii_px=tuple(reversed(noise.offset_radii_px)))
