"""The overhead LED pipeline (vision.overhead.leds, paper 2.1 and 3.2) on rendered pairs of the default scenario.

Robot ``labmate`` under ``cam_west`` (equisolid, sensor effects on, fixed seeds). The pipeline reads the
calibration shipped in assets/calibration/lab/, loaded as ``vispos detect leds`` loads it (the shared
``shipped_calibrations`` fixture), never the simulator's lens; the prior it is given is the truth plus the
campaigns' odometry noise (vispos.studies.overhead_eval.PRIOR_SIGMA: 5 cm, 5 cm, 10 deg), seeded per test.
"""

from __future__ import annotations

import dataclasses
import json
import math
import pickle
from pathlib import Path

import cv2
import numpy as np
import pytest

from sim import testbed
from sim.sensor import CleanFrame, sense_pair
from sim.systematics import overhead_systematics
from uncertainty.ellipse import area95
from uncertainty.fast_camera import FastCalibration
from uncertainty.overhead import led_world
from vision.overhead import leds as L  # noqa: N812
from vispos import cli
from vispos.studies.overhead_eval import PRIOR_SIGMA, sample_prior

pytestmark = pytest.mark.slow

ROBOT = "labmate"
OTHER = "labmate_b"  # starts at (4.0, 4.5), in view of cam_west
CAMERA = "cam_west"
SEED = 20240611
NEAR_AXIS = [(2.75, 3.1, 0.4), (2.3, 2.6, -1.2), (3.1, 3.4, 2.6), (2.6, 3.0, 1.0)]  # LEDs within ~15 deg
POSE = (3.3, 2.2, -2.0)  # ~20 deg off axis
FAR_POSE = (8.848858, 5.406886, -0.346652)  # 69 deg off axis, an LED at 70 deg (r_max 77.0 deg)
JSON_KEYS = {"ok", "pose", "cov", "area95_cm2", "leds_matched", "reason", "diagnostics"}


def prior_of(pose, seed: int) -> np.ndarray:
    """The prior a positioning request carries: ``pose`` plus the campaigns' odometry noise, seeded."""
    return sample_prior(np.asarray(pose, dtype=float), np.random.default_rng(seed), PRIOR_SIGMA)


@pytest.fixture(scope="module")
def calib(shipped_calibrations):
    return shipped_calibrations[CAMERA]


@pytest.fixture(scope="module")
def layout(lab):
    return lab.robot(ROBOT).leds


@pytest.fixture(scope="module")
def bed(lab_testbed):
    return lab_testbed


@pytest.fixture(scope="module")
def prior():
    """The prior of POSE used throughout (2.8 cm and 1.5 deg off the truth)."""
    return prior_of(POSE, SEED)


def render_pair(tb: testbed.Testbed, pose, seed: int, on_leds=True, blink=(ROBOT,), steady=()) -> tuple:
    """A sensed (on, off) pair with ``ROBOT`` at ``pose``: the robots in ``blink`` switch their LEDs between
    the frames (``on_leds``: the on-frame state of ``ROBOT``'s four), those in ``steady`` keep them on. (Like
    ``Testbed.overhead_pair``, which blinks one robot with all four LEDs.)"""
    fe = tb.fisheye(CAMERA)
    tb.place(ROBOT, np.asarray(pose, dtype=float))
    names = [spec.name for spec in tb.scenario.robots]
    for name in names:
        tb.leds(name, name in steady)
    for name in blink:
        tb.leds(name, on_leds if name == ROBOT else True)
    on = tb.overhead_clean(fe)
    for name in blink:
        tb.leds(name, False)
    off = tb.overhead_clean(fe)
    for name in names:
        tb.leds(name, False)
    return sense_pair(
        CleanFrame(on.reflectance, on.emission),
        CleanFrame(off.reflectance, off.emission),
        tb.scenario.overhead_sensor,
        np.random.default_rng(seed),
    )


def robot_leds(layout, pose) -> np.ndarray:
    """World positions (4, 3) of the LEDs of a robot at ``pose``."""
    x, y, th = pose
    P = layout.positions()
    c, s = math.cos(th), math.sin(th)
    return np.column_stack([x + c * P[:, 0] - s * P[:, 1], y + s * P[:, 0] + c * P[:, 1], P[:, 2]])


def errors(result: L.LedResult, pose) -> tuple[float, float]:
    """(position error m, heading error deg) of a result against the true pose."""
    assert result.ok, (result.reason, result.diagnostics)
    d = result.pose - np.asarray(pose)
    return float(np.hypot(d[0], d[1])), abs(math.degrees(math.remainder(d[2], 2 * math.pi)))


@pytest.fixture(scope="module")
def pose_pair(bed):
    return render_pair(bed, POSE, SEED)


# ------------------------------------------------------------------------------------------ accuracy
def test_near_axis_pose_error_and_four_led_fusion(bed, calib, layout):
    worst_xy = worst_th = 0.0
    for k, pose in enumerate(NEAR_AXIS):
        on, off = render_pair(bed, pose, SEED + k)
        res = L.locate_robot(on, off, calib, layout, prior=prior_of(pose, SEED + k))
        e_xy, e_th = errors(res, pose)
        worst_xy, worst_th = max(worst_xy, e_xy), max(worst_th, e_th)
        assert res.leds_matched == (0, 1, 2, 3) and res.reason is None
        d = res.diagnostics
        assert d["clusters_found"] == d["clusters_kept"] == 4 and len(d["triangles_used"]) == 4
        assert len(d["diagonals"]) == 2
        # eq. 23: the fused 4-LED estimate's per-frame part is tighter than either diagonal alone
        assert area95(res.cov_frame) * 1e4 < min(d["diagonal_area95_cm2"])
        assert np.allclose(res.cov, res.cov.T) and np.all(np.linalg.eigvalsh(res.cov) > 0)
    # measured: worst 0.38 mm and 0.050 deg over these four poses, seeds and priors (area95 0.003 cm2 fused,
    # 0.004-0.005 cm2 per diagonal: the shipped calibration's per-frame centroid noise)
    assert worst_xy < 0.0012 and worst_th < 0.15


def test_frame_covariance_carries_the_leds_shared_radial_error(pose_pair, calib, layout, prior):
    """The reported cov_frame is the chain's LED-by-LED covariance at the measured LEDs plus the cross terms of
    the LEDs' correlated radial errors that the calibration measured (FrameNoise.radial_correlation); with the
    correlation set to 0 the cross terms vanish and the rest is unchanged."""
    from uncertainty.overhead_errors import predict_fix

    on, off = pose_pair
    # the characterisation (64 x 40 pairs) measures 0.004 on cam_west (0.15 when its LEDs clipped, docs/error-model.md)
    assert abs(calib.frame_noise.radial_correlation) < 0.1
    # a correlation as large as the lab cameras had when their LEDs clipped (0.15), to see the cross terms well
    calib = dataclasses.replace(calib, frame_noise=dataclasses.replace(calib.frame_noise, radial_correlation=0.15))
    res = L.locate_robot(on, off, calib, layout, prior=prior)
    alone = dataclasses.replace(calib, frame_noise=dataclasses.replace(calib.frame_noise, radial_correlation=0.0))
    res0 = L.locate_robot(on, off, alone, layout, prior=prior)
    assert np.allclose(res.pose, res0.pose, atol=1e-12)
    shared = predict_fix(
        calib.fast, calib.frame_noise, calib.errors, res.pose[None], layout, visible=np.ones((1, 4), bool)
    ).frame_shared[0]
    assert np.abs(shared).max() > 0.05 * np.abs(res0.cov_frame).max()
    assert np.allclose(res.cov_frame - res0.cov_frame, shared, rtol=1e-6, atol=1e-16)
    assert np.allclose(res.cov, res.cov_frame + res.cov_sys)


def test_steps_are_exposed_and_consistent(pose_pair, calib, layout, prior):
    on, off = pose_pair
    f_on, f_off = L.homomorphic_filter(on, 5.0), L.homomorphic_filter(off, 5.0)
    assert f_on.dtype == np.float32 and f_on.shape == on.shape
    diff = L.difference_image(f_on, f_off)
    assert L.auto_threshold(diff) < 60.0  # the fixed default sits above the background
    clusters = L.label_clusters(L.threshold(diff, 60.0), diff)
    assert len(clusters) == 4
    expected = L.expected_led_area(calib, clusters.centroid_full, layout.diameter, layout.height)
    kept, keep = L.prune_clusters(clusters, expected)
    assert keep.all() and np.all((clusters.area > 0.2 * expected) & (clusters.area < 4 * expected))
    weighted, plain = L.cluster_centres(kept), L.cluster_centres(kept, "binary")
    assert np.allclose(plain, kept.centroid_full) and np.abs(weighted - plain).max() < 0.5
    search = L.find_patterns(L.correct_points(calib, weighted), calib, (0.7, 0.5), layout.height, uv_raw=weighted)
    assert len(search.triangles) == 4 and len(search.patterns) == 1 and not search.patterns[0].ambiguous
    # the options: automatic threshold, unweighted centroids (eq. 2 exactly)
    for cfg in (L.LedPipelineConfig(threshold="auto"), L.LedPipelineConfig(centroid="binary")):
        res = L.locate_robot(on, off, calib, layout, prior=prior, config=cfg)
        assert errors(res, POSE)[0] < 0.0035 and res.leds_matched == (0, 1, 2, 3)  # measured 0.62 / 1.13 mm


def test_saturated_pixels_are_counted_in_each_centroid_window(bed, pose_pair, calib, layout, prior):
    """``centres_saturated_px`` counts the ON frame's full-scale pixels in each kept cluster's soft-centroid
    window; at the exposure the lab camera had before (0.85) the LEDs' cores clip far more than at its own."""
    on, off = pose_pair
    res = L.locate_robot(on, off, calib, layout, prior=prior)
    assert res.ok
    diff = L.difference_image(L.homomorphic_filter(on, 5.0), L.homomorphic_filter(off, 5.0))
    clusters = L.label_clusters(L.threshold(diff, 60.0), diff)
    grow = L.LedPipelineConfig().centroid_grow_px
    brute = []
    for bu, bv, bw, bh in clusters.bbox:
        u0, v0 = max(int(bu) - grow, 0), max(int(bv) - grow, 0)
        brute.append(int((on[v0 : int(bv + bh) + grow, u0 : int(bu + bw) + grow] == 255).sum()))
    assert sorted(res.diagnostics["centres_saturated_px"]) == sorted(brute)
    assert L.saturated_pixels(clusters, on, grow).tolist() == brute
    fe = bed.fisheye(CAMERA)
    bed.place(ROBOT, np.asarray(POSE, dtype=float))
    bed.leds(ROBOT, True)
    lit = bed.overhead_clean(fe)
    bed.leds(ROBOT, False)
    dark = bed.overhead_clean(fe)
    bright = dataclasses.replace(bed.scenario.overhead_sensor, exposure=0.85)
    on85, off85 = sense_pair(
        CleanFrame(lit.reflectance, lit.emission),
        CleanFrame(dark.reflectance, dark.emission),
        bright,
        np.random.default_rng(SEED),
    )
    res85 = L.locate_robot(on85, off85, calib, layout, prior=prior)
    assert min(brute) > 0  # measured 2-4 a LED at this pose; 7-9 at exposure 0.85
    assert res85.ok and sum(res85.diagnostics["centres_saturated_px"]) > 1.5 * sum(brute)


# ------------------------------------------------------------------------------------------ occlusion
def test_three_leds_give_a_pose_and_two_give_a_clear_reason(bed, calib, layout, prior):
    on, off = render_pair(bed, POSE, SEED + 10, on_leds=[True, True, True, False])
    res = L.locate_robot(on, off, calib, layout, prior=prior)
    e_xy, e_th = errors(res, POSE)
    assert res.leds_matched == (0, 1, 2) and len(res.diagnostics["triangles_used"]) == 1
    assert res.diagnostics["diagonals"] == [[2, 0]]
    assert e_xy < 0.0025 and e_th < 0.1  # measured 0.77 mm, 0.034 deg
    # a reflection where LED 1 mirrored across the diagonal 0-2 would be: a second right-angled triangle on the
    # same hypotenuse that fits as well -- two candidate rectangles for one robot, reported as ambiguous
    world = robot_leds(layout, POSE)
    a, b, c = world[0, :2], world[2, :2], world[1, :2]
    d = (b - a) / np.linalg.norm(b - a)
    mirror = a + 2 * np.dot(c - a, d) * d - (c - a)
    u, v = calib.project_world(np.array([*mirror, layout.height])).round().astype(int)
    spotted = on.copy()
    spotted[v - 1 : v + 2, u - 1 : u + 2] = 255
    res = L.locate_robot(spotted, off, calib, layout, prior=prior)
    assert res.reason == "ambiguous" and res.diagnostics["clusters_kept"] == 4
    on, off = render_pair(bed, POSE, SEED + 11, on_leds=[True, False, True, False])
    res = L.locate_robot(on, off, calib, layout, prior=prior)
    assert not res.ok and res.reason == "too_few_leds" and res.pose is None and res.cov is None


def test_matched_centres_are_the_leds_projections(bed, pose_pair, calib, layout, prior):
    """``centres_px``: each LED's matched cluster centre in layout order, next to its projection through the
    calibration at the true pose (within a pixel), and in the JSON record; none for an LED left out."""
    on, off = pose_pair
    res = L.locate_robot(on, off, calib, layout, prior=prior)
    assert res.ok and len(res.centres_px) == 4
    truth = calib.project_world(led_world(np.asarray(POSE)[None], np.asarray(layout.positions()))[0])
    for k, c in enumerate(res.centres_px):
        assert c is not None and np.hypot(*(np.asarray(c) - truth[k])) < 1.0, k
        assert list(c) == res.diagnostics["centres_raw"][res.diagnostics["led_clusters"][str(k)]]
    assert res.to_dict()["centres_px"] == [list(c) for c in res.centres_px]
    on, off = render_pair(bed, POSE, SEED + 12, on_leds=[True, True, True, False])
    three = L.locate_robot(on, off, calib, layout, prior=prior)
    assert three.ok and three.leds_matched == (0, 1, 2) and three.centres_px[3] is None
    assert all(three.centres_px[k] is not None for k in range(3))


def test_spurious_blobs_are_rejected(pose_pair, calib, layout, prior):
    on, off = pose_pair
    clean = L.locate_robot(on, off, calib, layout, prior=prior)
    uv = np.array(clean.diagnostics["centres_raw"])
    spotted = on.copy()
    # a LED-sized reflection at the middle of the robot (kept by pruning, rejected by the pattern search) and a
    # lamp switched on, far larger than a LED: the homomorphic high-pass leaves only fragments of its rim,
    # found and pruned (on the lab camera's exposure all of them), none of them a LED pattern
    u, v = uv.mean(axis=0).round().astype(int)
    cv2.circle(spotted, (int(u), int(v)), 1, 255, -1)
    cv2.circle(spotted, (200, 250), 15, 255, -1)
    res = L.locate_robot(spotted, off, calib, layout, prior=prior)
    assert res.ok and res.leds_matched == (0, 1, 2, 3)
    d = res.diagnostics
    assert d["clusters_found"] > d["clusters_kept"] >= 5  # the four LEDs and the reflection kept
    assert np.allclose(res.pose, clean.pose, atol=1e-9) and np.allclose(res.cov, clean.cov)
    # pruning by size: a 12 x 12 cluster is far too large for a LED anywhere in this image
    binary = np.zeros(on.shape, np.uint8)
    binary[100:112, 300:312] = 1
    blobs = L.label_clusters(binary, binary.astype(np.float32))
    area = L.expected_led_area(calib, blobs.centroid_full, layout.diameter, layout.height)
    assert float(area[0]) < 20 and len(L.prune_clusters(blobs, area)[0]) == 0


# ------------------------------------------------------------------------------------------ two robots
def test_two_robots_in_view(bed, calib, layout, lab, prior):
    other = np.asarray(lab.robot(OTHER).start)
    # the other robot's LEDs on in both frames: the difference image shows only the blinking robot
    on, off = render_pair(bed, POSE, SEED + 20, steady=(OTHER,))
    res = L.locate_robot(on, off, calib, layout, prior=prior)
    assert res.ok and res.diagnostics["rectangles"] == 1 and errors(res, POSE)[0] < 0.0015  # measured 0.46 mm
    # both blink: two rectangles; the prior picks the robot; without a prior it is ambiguous
    on, off = render_pair(bed, POSE, SEED + 21, blink=(ROBOT, OTHER))
    mine = L.locate_robot(on, off, calib, layout, prior=prior)
    assert mine.diagnostics["rectangles"] == 2 and errors(mine, POSE)[0] < 0.0015  # measured 0.45 mm
    centres = np.array(mine.diagnostics["rectangle_centres"])
    assert np.sort(np.hypot(*(centres - other[:2]).T))[0] < 0.0035  # measured 1.05 mm
    theirs = L.locate_robot(on, off, calib, lab.robot(OTHER).leds, prior=prior_of(other, SEED + 22))
    assert errors(theirs, other)[0] < 0.0035  # measured 1.11 mm
    assert L.locate_robot(on, off, calib, layout).reason == "ambiguous"


# ------------------------------------------------------------------------------------------ pi ambiguity
def test_pi_ambiguity_resolved_by_the_prior(pose_pair, calib, layout):
    on, off = pose_pair
    truth = np.asarray(POSE)
    # measured: 0.62 mm and 0.0064 deg from the truth (or from the truth turned by pi) for every prior here
    for off_deg in (0.0, 55.0, -55.0):
        res = L.locate_robot(on, off, calib, layout, prior=truth + np.array([0.05, -0.05, math.radians(off_deg)]))
        assert errors(res, POSE)[1] < 0.02
    flipped = L.locate_robot(on, off, calib, layout, prior=truth + np.array([0.0, 0.0, math.radians(170.0)]))
    e_xy, e_th = errors(flipped, POSE)
    assert e_xy < 0.002 and abs(e_th - 180.0) < 0.02
    assert flipped.leds_matched == (0, 1, 2, 3)
    perpendicular = L.locate_robot(on, off, calib, layout, prior=truth + np.array([0.0, 0.0, math.radians(89.5)]))
    assert perpendicular.reason == "ambiguous"
    assert L.locate_robot(on, off, calib, layout).reason == "ambiguous"
    forced = L.locate_robot(on, off, calib, layout, config=L.LedPipelineConfig(force_without_prior=True))
    assert forced.ok and abs(forced.pose[2]) <= math.pi / 2 and "forced" in forced.diagnostics["note"]
    assert abs(math.remainder(forced.pose[2] - truth[2], math.pi)) < math.radians(0.02)


# ------------------------------------------------------------------------------------------ ROI
def test_roi_result_equals_full_frame(pose_pair, calib, layout, prior):
    on, off = pose_pair
    cfg = L.LedPipelineConfig()
    full = L.locate_robot(on, off, calib, layout, prior=prior)
    roi = L.roi_for_prior(calib, prior, layout, cfg.roi_margin_m, pad_px=cfg.filter_radius_px + 1)
    u0, v0, w, h = roi
    assert w <= 128 and h <= 128
    cropped = L.locate_robot(
        on[v0 : v0 + h, u0 : u0 + w], off[v0 : v0 + h, u0 : u0 + w], calib, layout, prior=prior, roi=roi
    )
    whole = L.locate_robot(on, off, calib, layout, prior=prior, roi=roi)  # whole frames, cropped inside
    for res in (cropped, whole):
        assert res.ok and res.diagnostics["roi"] == list(roi)
        assert np.abs(res.pose - full.pose).max() < 1e-6 and np.allclose(res.cov, full.cov, rtol=1e-9)
        assert np.allclose(res.diagnostics["centres_raw"], full.diagnostics["centres_raw"], atol=1e-6)


# ------------------------------------------------------------------------------------------ failures and bad input
def test_ordinary_failures_have_reasons(pose_pair, calib, layout, prior):
    on, off = pose_pair
    assert L.locate_robot(on, on, calib, layout, prior=prior).reason == "no_clusters"
    far = L.locate_robot(on, off, calib, layout, prior=(40.0, 3.0, 0.0))  # 86 deg: beyond r_max
    assert far.reason == "outside_fov" and not far.ok
    elsewhere = L.locate_robot(on, off, calib, layout, prior=(POSE[0] + 1.5, POSE[1], POSE[2]))
    assert elsewhere.reason == "no_pattern"
    # the difference of eq. 1 has no sign: swapped frames find the same rectangle, and are refused as such
    swapped = L.locate_robot(off, on, calib, layout, prior=prior)
    assert swapped.reason == "frames_swapped" and not swapped.ok and swapped.pose is None
    assert max(swapped.diagnostics["led_signed_difference"]) < 0.0
    right = L.locate_robot(on, off, calib, layout, prior=prior)
    assert right.ok and min(right.diagnostics["led_signed_difference"]) > 0.0


@pytest.mark.parametrize("force", [False, True])
def test_noise_is_no_robot(calib, layout, force):
    """Frames of pure noise (uniform and Gaussian grey levels, 20 seeds) differ everywhere (724 or more clusters
    before pruning, against the 4 LEDs of a robot and a few strays) and, by chance, hold loose rectangles (31-36
    mm RMS off the LED layout, where a robot's are at most 2.1 mm near the axis): the answer is no_pattern, never
    a pose, with or without ``force_without_prior`` (measured on 800 pairs of both cameras)."""
    cfg = L.LedPipelineConfig(force_without_prior=force)
    for seed in range(20):
        g = np.random.default_rng(seed)
        if seed % 2:
            on, off = (g.integers(0, 256, (480, 640), dtype=np.uint8) for _ in range(2))
        else:
            on, off = (np.clip(g.normal(128.0, 40.0, (480, 640)), 0, 255).astype(np.uint8) for _ in range(2))
        res = L.locate_robot(on, off, calib, layout, config=cfg)
        assert not res.ok and res.pose is None and res.reason in ("no_pattern", "no_clusters", "too_few_leds"), (
            seed,
            res.reason,
        )


def test_noise_in_a_region_of_interest_with_a_prior_is_no_robot(calib, layout, prior):
    """Noise in the region of interest of a robot's prior (what a request carries): the frames differ at ~46 % of
    the pixels, where a robot's pair differs at under 1 % (its LEDs), so no_pattern. Without that test 1 of these
    40 pairs is located (13 of 40 in the golden lab set's region of cam_west, with the mount-tilt allowance of
    the systematic model), and before the layout test saw a rectangle's rivals, the prior's pick of one raised a
    KeyError."""
    roi = L.pipeline_roi(calib, prior, layout, L.LedPipelineConfig())
    assert roi is not None
    _, _, w, h = roi
    for seed in range(40):
        g = np.random.default_rng(seed)
        on, off = (g.integers(0, 256, (h, w), dtype=np.uint8) for _ in range(2))
        res = L.locate_robot(on, off, calib, layout, prior=prior, roi=roi)
        assert not res.ok and res.reason == "no_pattern" and res.diagnostics["changed_fraction"] > 0.3, seed
    with pytest.raises(ValueError, match="max_changed_fraction"):
        L.LedPipelineConfig(max_changed_fraction=0.0)


def test_bad_inputs_raise_value_errors(pose_pair, calib, layout, prior):
    on, off = pose_pair
    with pytest.raises(ValueError, match=r"float32.*\(480, 640\)"):
        L.locate_robot(on.astype(np.float32), off, calib, layout)
    with pytest.raises(ValueError, match=r"\(480, 640, 5\)"):
        L.locate_robot(np.dstack([on] * 5), off, calib, layout)
    with pytest.raises(ValueError, match=r"\(480, 639\)"):
        L.locate_robot(on, off[:, :639], calib, layout)
    with pytest.raises(ValueError, match="320x240"):
        L.locate_robot(on[:240, :320], off[:240, :320], calib, layout)
    with pytest.raises(ValueError, match="roi"):
        L.locate_robot(on, off, calib, layout, roi=(600, 0, 100, 100))
    bgr = L.locate_robot(
        cv2.cvtColor(on, cv2.COLOR_GRAY2BGR), cv2.cvtColor(off, cv2.COLOR_GRAY2BGR), calib, layout, prior=prior
    )
    assert bgr.ok
    # a PNG with an alpha channel, as the landmark pipeline takes it: the same pose
    bgra = L.locate_robot(
        cv2.cvtColor(on, cv2.COLOR_GRAY2BGRA), cv2.cvtColor(off, cv2.COLOR_GRAY2BGRA), calib, layout, prior=prior
    )
    assert bgra.ok and np.allclose(bgra.pose, bgr.pose)


# ------------------------------------------------------------------------------------------ CLI
def test_cli_detect_leds(pose_pair, calib, layout, prior, tmp_path: Path, capsys: pytest.CaptureFixture[str]):
    on, off = pose_pair
    cv2.imwrite(str(tmp_path / "on.png"), on)
    cv2.imwrite(str(tmp_path / "off.png"), off)
    args = ["detect", "leds", str(tmp_path / "on.png"), str(tmp_path / "off.png"), "--camera", CAMERA]
    prior_args = ["--prior", *(str(v) for v in prior)]
    assert cli.main([*args, *prior_args]) == 0  # the shipped calibration
    record = json.loads(capsys.readouterr().out)
    assert record.keys() >= JSON_KEYS and record["ok"] is True and record["reason"] is None
    assert np.hypot(record["pose"][0] - POSE[0], record["pose"][1] - POSE[1]) < 0.002  # measured 0.62 mm
    assert np.array(record["cov"]).shape == (3, 3) and record["leds_matched"] == [0, 1, 2, 3]
    assert record["calibration"] == "shipped default"
    # the same calibration from a file gives the same pose and covariance
    cal = calib.save(tmp_path / "cal.json")
    assert cli.main([*args, "--calibration", str(cal), *prior_args]) == 0
    from_file = json.loads(capsys.readouterr().out)
    assert from_file["calibration"] == str(cal)
    assert from_file["pose"] == record["pose"] and from_file["cov"] == record["cov"]
    # a region-of-interest crop with its offset gives the whole frame's pose
    roi = L.roi_for_prior(calib, prior, layout, 0.25, pad_px=10)
    u0, v0, w, h = roi
    cv2.imwrite(str(tmp_path / "on_roi.png"), on[v0 : v0 + h, u0 : u0 + w])
    cv2.imwrite(str(tmp_path / "off_roi.png"), off[v0 : v0 + h, u0 : u0 + w])
    assert (
        cli.main(
            [
                "detect",
                "leds",
                str(tmp_path / "on_roi.png"),
                str(tmp_path / "off_roi.png"),
                *args[4:],
                "--roi",
                *(str(v) for v in roi),
                *prior_args,
            ]
        )
        == 0
    )
    cropped = json.loads(capsys.readouterr().out)
    assert cropped["ok"] and np.allclose(cropped["pose"], record["pose"], atol=1e-6) and cropped["roi"] == list(roi)
    assert cli.main(args) == 1  # no prior: ambiguous, a result (exit 1), not an error
    record = json.loads(capsys.readouterr().out)
    assert record["ok"] is False and record["reason"] == "ambiguous" and record["pose"] is None
    cv2.imwrite(str(tmp_path / "small.png"), off[:240, :320])
    bad = [*args[:3], str(tmp_path / "small.png"), *args[4:]]
    assert cli.main(bad) == 2
    assert capsys.readouterr().err.startswith("error: ")
    assert cli.main([*args[:2], str(tmp_path / "missing.png"), *args[3:]]) == 2
    assert "missing.png" in capsys.readouterr().err


# ------------------------------------------------------------------------------------------ calibrations
def test_far_off_axis_pose(bed, calib, layout):
    """At 69 deg off axis an LED at 70 deg lies within the shipped calibration's reach (its pattern lies in the
    LED plane and continues on the walls: r_max 77.0 deg), and all three visible LEDs are used."""
    on, off = render_pair(bed, FAR_POSE, SEED + 30)
    assert np.all(calib.calibrated(calib.project_world(robot_leds(layout, FAR_POSE))))
    res = L.locate_robot(on, off, calib, layout, prior=prior_of(FAR_POSE, SEED + 30))
    e_xy, e_th = errors(res, FAR_POSE)
    # measured 4.7 mm and 0.20 deg; over ten other seeds and priors at this pose 6.1 mm RMS, 10.1 mm and
    # 0.26 deg at worst
    assert len(res.leds_matched) >= 3 and e_xy < 0.015 and e_th < 0.6


def test_shipped_calibrations_take_the_tabulated_path(shipped_calibrations, pose_pair, calib, layout, prior):
    """Every shipped calibration is tabulated (uncertainty.fast_camera.FastCalibration, the calibration's ``fast``
    form, built once per calibration and not pickled with it) for the pipeline, and the table agrees with the
    calibration's own projection; one that cannot be tabulated is refused, naming it."""
    assert set(shipped_calibrations) == {"cam_west", "cam_east"}
    for name, c in shipped_calibrations.items():
        assert type(c.fast) is FastCalibration and c.fast is c.fast, name
        assert c.image_circle.shape == (c.image_size[1], c.image_size[0]) and not c.image_circle.flags.writeable
        copy = pickle.loads(pickle.dumps(c))
        assert "fast" not in copy.__dict__ and copy.fast is not c.fast and copy.to_dict() == c.to_dict(), name
        grid = np.stack(np.meshgrid(np.linspace(0.5, 11.5, 12), np.linspace(0.5, 5.5, 6), [0.0, 0.37]), -1)
        points = grid.reshape(-1, 3)
        uv = c.project_world(points)
        inside = c.calibrated(uv)
        assert inside.sum() > 20, name
        assert np.abs(c.fast.project_world(points)[inside] - uv[inside]).max() < 1e-3, name
    on, off = pose_pair
    broken = dataclasses.replace(calib, theta_coeffs=(-abs(calib.theta_coeffs[0]), *calib.theta_coeffs[1:]))
    with pytest.raises(ValueError, match=f"camera '{CAMERA}'.*cannot be tabulated"):
        L.locate_robot(on, off, broken, layout, prior=prior)


# ------------------------------------------------------------------------------------------ the adversarial set
CONFIDENT_WRONG_D2 = 50.0
"""A fix with ``ok`` whose squared Mahalanobis distance to the truth exceeds this is a confident wrong answer."""


def _jpeg(img: np.ndarray, quality: int) -> np.ndarray:
    """A grey frame coded as a JPEG file at ``quality`` and decoded."""
    return cv2.imdecode(cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, quality])[1], cv2.IMREAD_GRAYSCALE)


def _adversarial_pairs(on: np.ndarray, off: np.ndarray, layout, pose, calib, rng: np.random.Generator) -> dict:
    """Variants of one sensed pair, made here: the frames swapped or identical, noise for one or both frames,
    one LED hidden (its pixels taken from the off frame), a stray bright blob beside the robot, a light just outside
    one LED (its cluster's centre moved by a part of their distance), the off frame
    shifted by a pixel or half a pixel (the camera shook), the exposure changed between the frames, both frames
    blurred or JPEG-coded (quality 75, 50, 30), the frames as RGBA."""
    uv = calib.project_world(robot_leds(layout, pose))
    hidden = on.copy()
    u, v = (int(np.rint(c)) for c in uv[int(rng.integers(4))])
    hidden[v - 5 : v + 6, u - 5 : u + 6] = off[v - 5 : v + 6, u - 5 : u + 6]
    stray = on.copy()
    centre = uv.mean(axis=0) + rng.uniform(-12.0, 12.0, 2)
    cv2.circle(stray, (int(centre[0]), int(centre[1])), 2, 255, -1)
    beside = on.copy()  # a light a LED's size just outside one LED (a reflection on the robot): one cluster with it
    k = int(rng.integers(4))
    size = math.sqrt(
        4.0 / math.pi * float(L.expected_led_area(calib, uv[k : k + 1], layout.diameter, layout.height)[0])
    )
    out = (uv[k] - uv.mean(axis=0)) / np.linalg.norm(uv[k] - uv.mean(axis=0))
    u, v = (int(np.rint(c)) for c in uv[k] + out * max(2.0, 0.9 * size))
    cv2.circle(beside, (u, v), max(1, int(size // 3)), 255, -1)
    noise = rng.integers(0, 256, on.shape, dtype=np.uint8)
    half = cv2.warpAffine(off, np.float32([[1, 0, 0.5], [0, 1, 0.0]]), off.shape[::-1], borderMode=cv2.BORDER_REPLICATE)

    return {
        "plain": (on, off),
        "swapped": (off, on),
        "identical": (on, on),
        "noise_on": (noise, off),
        "noise_both": (noise, rng.integers(0, 256, on.shape, dtype=np.uint8)),
        "led_hidden": (hidden, off),
        "stray_blob": (stray, off),
        "light_beside_led": (beside, off),
        "off_shifted_1px": (on, np.roll(off, 1, axis=1)),
        "off_shifted_0.5px": (on, half),
        "exposure_1.4": (np.clip(on * 1.4, 0, 255).astype(np.uint8), off),
        "blur_0.7px": (cv2.GaussianBlur(on, (0, 0), 0.7), cv2.GaussianBlur(off, (0, 0), 0.7)),
        **{f"jpeg_q{q}": (_jpeg(on, q), _jpeg(off, q)) for q in (75, 50, 30)},
        "rgba": tuple(cv2.cvtColor(f, cv2.COLOR_GRAY2BGRA) for f in (on, off)),
    }


def test_no_confident_wrong_answer_over_the_adversarial_set(bed, calib, layout, lab):
    """Over the adversarial variants of six poses from the axis to 69 deg off it (16 variants each), given the
    prior a positioning request carries and with the covariance `vispos detect leds` reports (the scenario's
    systematic terms included): every answer is a fix within its covariance of the truth (squared Mahalanobis
    distance <= 50) or a refusal with a reason; none is a confident wrong answer; the plain pairs all give fixes.
    The counts are printed. (Against the per-frame and calibration terms alone, the shifted, re-exposed,
    compressed and stray-blob pairs would be confidently wrong at some poses: their errors are of the size of
    the centroid offsets the systematic part declares.)"""
    rng = np.random.default_rng(77)
    systematics = overhead_systematics(lab, CAMERA, ROBOT)  # the covariance `vispos detect leds` reports
    counts: dict[str, dict[str, int]] = {}
    wrong = []
    for k, pose in enumerate([*NEAR_AXIS[:2], POSE, (4.6, 4.2, 0.9), (6.2, 1.6, -2.4), FAR_POSE]):
        on, off = render_pair(bed, pose, SEED + 50 + k)
        prior = prior_of(pose, SEED + 50 + k)
        for name, (a, b) in _adversarial_pairs(on, off, layout, pose, calib, rng).items():
            res = L.locate_robot(a, b, calib, layout, prior=prior, systematics=systematics)
            tally = counts.setdefault(name, {"right": 0, "refused": 0, "confident_wrong": 0})
            if not res.ok:
                assert res.reason in L.REASONS and res.pose is None, (pose, name, res.reason)
                tally["refused"] += 1
                continue
            e = res.pose - np.asarray(pose)
            e[2] = math.remainder(e[2], 2 * math.pi)
            d2 = float(e @ np.linalg.solve(res.cov, e))
            if d2 > CONFIDENT_WRONG_D2:
                tally["confident_wrong"] += 1
                wrong.append((pose, name, round(d2, 1)))
            else:
                tally["right"] += 1
    print("\nLED adversarial set:", json.dumps(counts))
    assert not wrong, wrong
    assert counts["plain"]["right"] == 6


def test_the_coding_offsets_cover_what_the_coding_did(bed, calib, layout, lab):
    """Each LED centroid of a JPEG-coded pair (quality 75, 50, 30) lies from the same pair's uncoded centroid by
    what the coding did to it; over six poses from the axis to 69 deg off it, that offset over the coding's
    centroid standard deviation the coded pair's result reports has a root mean square near 1 (0.59-0.88 over 20
    pairs per camera, docs/error-model.md) and no large values; the coded pairs' fixes carry the quality they were
    coded at (or one below) and are within their covariance."""
    systematics = overhead_systematics(lab, CAMERA, ROBOT)
    z = []
    for k, pose in enumerate([*NEAR_AXIS[:2], POSE, (4.6, 4.2, 0.9), (6.2, 1.6, -2.4), FAR_POSE]):
        on, off = render_pair(bed, pose, SEED + 70 + k)
        prior = prior_of(pose, SEED + 70 + k)
        plain = L.locate_robot(on, off, calib, layout, prior=prior, systematics=systematics)
        assert plain.ok and plain.diagnostics["coding"]["jpeg_quality"] is None, pose
        uncoded = np.asarray(plain.diagnostics["centres_raw"])
        for quality in (75, 50, 30):
            res = L.locate_robot(
                _jpeg(on, quality), _jpeg(off, quality), calib, layout, prior=prior, systematics=systematics
            )
            assert res.ok, (pose, quality, res.reason)
            coding = res.diagnostics["coding"]
            assert quality - 1 <= coding["jpeg_quality"] <= quality, (pose, quality, coding)
            e = res.pose - np.asarray(pose)
            e[2] = math.remainder(e[2], 2 * math.pi)
            assert float(e @ np.linalg.solve(res.cov, e)) < 16.27, (pose, quality)
            for c in np.asarray(res.diagnostics["centres_raw"]):
                nearest = uncoded[np.argmin(np.linalg.norm(uncoded - c, axis=1))]
                if np.linalg.norm(nearest - c) < 1.0:  # the same LED
                    z += list((c - nearest) / coding["centroid_sigma_px"])
    z = np.asarray(z)
    rms = float(np.sqrt(np.mean(z**2)))
    print(f"\ncoded LED centroids: {z.size // 2}, RMS offset / sigma {rms:.2f}, largest {np.abs(z).max():.2f}")
    assert z.size >= 100
    assert 0.4 < rms < 1.25
    assert np.abs(z).max() < 4.0


def test_a_block_coding_unlike_jpegs_is_refused(bed, calib, layout, lab):
    """Frames quantised block by block with one step (24) for every transform coefficient are block-coded but have no
    JPEG quality: the pair is refused as "compressed", not given a fix whose covariance knows nothing of the coding."""
    on, off = render_pair(bed, POSE, SEED + 90)

    def quantised(img: np.ndarray) -> np.ndarray:
        g = img.astype(np.float32)
        out = g.copy()
        for i in range(0, g.shape[0] - 7, 8):
            for j in range(0, g.shape[1] - 7, 8):
                block = cv2.dct(g[i : i + 8, j : j + 8] - 128.0)
                out[i : i + 8, j : j + 8] = cv2.idct(np.round(block / 24.0) * 24.0) + 128.0
        return np.clip(np.round(out), 0, 255).astype(np.uint8)

    res = L.locate_robot(quantised(on), quantised(off), calib, layout, prior=prior_of(POSE, SEED + 90))
    assert not res.ok and res.reason == "compressed", res.reason
    assert res.diagnostics["coding"]["blockiness"] > 0.06 and res.diagnostics["coding"]["jpeg_quality"] is None


def test_a_camera_mounted_with_a_tilt_its_calibration_did_not_see(lab, calib, layout):
    """A camera calibrated on a stand and mounted 1.3 deg off the vertical (within 3 sigma of the lab's 0.5 deg
    tolerance) shows a robot at 45-60 deg off axis as a rectangle 13-30 mm (RMS) off the LED layout. Told of
    the tilt tolerance, the rectangle check allows what such a tilt leaves and the robot is found, its pose
    within the reported covariance; not told, the rectangle is refused (no_pattern), never a confident wrong
    fix. Calibrated in place, the same tolerance leaves at most ~3 mm (the tilt in its worst direction), far below
    the check's plain 10 mm, and loosens nothing."""
    tilted = dataclasses.replace(lab.camera(CAMERA), tilt=math.radians(1.3), tilt_azimuth=math.radians(30.0))
    world = dataclasses.replace(lab, cameras=tuple(tilted if c.name == CAMERA else c for c in lab.cameras))
    n = np.asarray(calib.errors.parameter_cov).shape[0]  # mounted after calibration: nothing refitted
    stand = dataclasses.replace(
        calib,
        errors=dataclasses.replace(
            calib.errors, workflow="on_stand", modes={m: (0.0,) * n for m in ("tilt_x", "tilt_y", "height")}
        ),
    )
    systematics = overhead_systematics(lab, CAMERA, ROBOT)
    found = refused = 0
    with testbed.Testbed(world) as tb:
        for k, pose in enumerate([(5.1, 4.4, 0.3), (5.6, 1.4, 2.0), (0.9, 5.2, -1.0)]):
            on, off = render_pair(tb, pose, SEED + 70 + k)
            prior = prior_of(pose, SEED + 70 + k)
            told = L.locate_robot(on, off, stand, layout, prior=prior, systematics=systematics)
            assert told.ok, (pose, told.reason, told.diagnostics.get("note"))
            e = told.pose - np.asarray(pose)
            e[2] = math.remainder(e[2], 2 * math.pi)
            assert float(e @ np.linalg.solve(told.cov, e)) < CONFIDENT_WRONG_D2
            found += 1
            blind = L.locate_robot(on, off, stand, layout, prior=prior)
            refused += blind.reason == "no_pattern"
            assert blind.ok or blind.reason == "no_pattern"
            pattern = L.Pattern(
                (0, 1, 2, 3),
                None,
                None,
                calib.world_to_camera_floor(robot_leds(layout, pose)[:, :2]),
                (),
                0.0,
                np.zeros(2),
            )
            assert L._tilt_residual_m(calib, pattern, layout.positions()[:, :2], layout.height, systematics) < 0.004
    assert found == 3 and refused >= 1
