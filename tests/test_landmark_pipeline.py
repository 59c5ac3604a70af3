"""The coded-landmark detection pipeline (paper section 2.2) on rendered on-board frames and synthetic images.

Rendered frames: the default scenario's robot "labmate" (640x480, f = 4 mm, 7.5 um pixels, the frame at
supersample 1 with each sheet's region at 6 x 6 on a turned lattice, sensor effects on, fixed seeds) with its
CAMERA placed at a distance d from the centre of landmark 3 (on the east wall) or 17 (south wall), at an angle
a off the landmark's normal, turned on the spot to face it (Testbed.facing). Ground truth: the INNER-frame
corners projected through the true pinhole model (sim.landmarks.inner_frame_corners_px) and the robot pose.

The renderer's own edge error is a few thousandths of a pixel at this setting (tests/test_render_regions.py);
what is left is the pipeline's. Measured max corner error on these frames: NEAR 0.13 px, FAR 0.45 px (at 4-5 m
the black band is 2 px wide and its blurred edges pull the inner lines by up to ~0.2 px, the bias the sheet
estimator's calibrated edge response removes, docs/error-model.md), FINE (the whole frame at supersample 4)
0.13 px. Bounds NEAR_TOL_PX / FAR_TOL_PX / FINE_TOL_PX at ~1.3-3x these.
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import cv2
import numpy as np
import pytest

from sim.frames import onboard_pose
from sim.landmarks import inner_frame_corners_px, sheet_visible_fraction, turn_sheet
from sim.scenario import load_scenario
from sim.sensor import CleanFrame, apply_sensor
from sim.world import LANDMARK_STANDOFF
from uncertainty.landmark import landmark_vector, robot_pose
from uncertainty.onboard_camera import CameraMount
from vision.landmark.detect import (
    LandmarkPipelineConfig,
    bilinear,
    detect_landmarks,
    fit_lines,
    green_regions,
    inner_frame_edges,
    measurement_vector,
    outer_frame_edges,
)
from vision.landmark.generator import inner_to_pixel, render_landmark
from vision.landmark.layout import DEFAULT_LAYOUT
from vision.landmark.scan import scan_lines
from vision.pinhole import PinholeIntrinsics
from vispos import cli
from vispos.studies.landmark_eval import onboard_detector

ROBOT = "labmate"
SCENARIO = load_scenario(None)
CAM = SCENARIO.robot(ROBOT).camera
K = PinholeIntrinsics.from_ccd(CAM.resolution, CAM.ccd_size, CAM.focal)
MOUNT = CameraMount.of(CAM)
POSES = {lm.id: lm.pose for lm in SCENARIO.landmarks}
PITCH = CAM.pixel_pitch
V_L = DEFAULT_LAYOUT.inner_frame_size[1] / 2.0

# (landmark id, camera distance m, angle off the normal deg): in view and unoccluded (checked below).
NEAR = [
    (3, 1.0, 0.0),
    (3, 1.0, -45.0),
    (3, 1.5, -60.0),
    (3, 2.0, 0.0),
    (3, 2.0, -30.0),
    (3, 2.0, -60.0),
    (17, 1.5, 20.0),
    (17, 2.0, -30.0),
]
FAR = [(3, 3.0, -45.0), (3, 4.0, -20.0), (3, 5.0, -30.0), (3, 5.0, -40.0)]
# the whole frame rendered at supersample 4 (no sheet regions): near-frontal poses, where both edge directions
# are nearly axis-aligned
FINE = [(3, 1.0, 0.0), (17, 1.6, 2.5), (3, 2.0, -30.0), (3, 1.5, -60.0)]
FINE_SUPERSAMPLE = 4
FINE_TOL_PX = 0.3  # measured <= 0.13 px
NEAR_TOL_PX = 0.4  # measured <= 0.13 px on NEAR
FAR_TOL_PX = 0.6  # measured <= 0.45 px on FAR


def _wrap(a: float) -> float:
    return float(np.arctan2(np.sin(a), np.cos(a)))


def _place_camera(tb, landmark_id: int, dist: float, angle_deg: float) -> np.ndarray:
    """Robot pose whose camera is ``dist`` from the landmark centre, ``angle_deg`` off its normal, facing it."""
    lm = SCENARIO.landmark(landmark_id)
    centre = np.asarray(lm.position[:2])
    n = lm.normal + np.radians(angle_deg)
    want = centre + dist * np.array([np.cos(n), np.sin(n)])
    pos = want.copy()
    for _ in range(20):
        heading = tb.facing(ROBOT, pos, centre)
        _, t_wc = onboard_pose(CAM, np.array([pos[0], pos[1], heading]))
        pos = pos + (want - t_wc[:2])
    return np.array([pos[0], pos[1], tb.facing(ROBOT, pos, centre)])


@pytest.fixture(scope="module")
def frames(lab_testbed) -> dict:
    """Rendered, sensed frames of every pose in NEAR + FAR: {(id, d, a): (image, truth corners, pose)}, of
    FINE at supersample 4 under ("fine", id, d, a), plus "away": a frame with no landmark in view."""
    from sim.render import render_pinhole

    out: dict = {}
    tb = lab_testbed
    for i, case in enumerate(NEAR + FAR):
        pose = _place_camera(tb, *case)
        tb.place(ROBOT, pose)
        layers = tb.onboard_clean(ROBOT)
        assert sheet_visible_fraction(tb, ROBOT, case[0], layers) > 0.97, f"{case}: landmark occluded"
        rng = np.random.default_rng(np.random.SeedSequence([4, i]))
        image = apply_sensor(CleanFrame(layers.reflectance, layers.emission), SCENARIO.onboard_sensor, rng)
        out[case] = (image, inner_frame_corners_px(tb, ROBOT, case[0]), pose)
    for i, case in enumerate(FINE):
        pose = _place_camera(tb, *case)
        tb.place(ROBOT, pose)
        R_wc, t_wc = onboard_pose(CAM, pose)
        layers = render_pinhole(tb.world.client, K, R_wc, t_wc, {}, supersample=FINE_SUPERSAMPLE)
        rng = np.random.default_rng(np.random.SeedSequence([5, i]))
        image = apply_sensor(CleanFrame(layers.reflectance, layers.emission), SCENARIO.onboard_sensor, rng)
        out[("fine", *case)] = (image, inner_frame_corners_px(tb, ROBOT, case[0]), pose)
    tb.place(ROBOT, np.array([3.0, 3.0, np.pi]))  # facing the west wall: no landmark
    image, truth = tb.onboard_frame(ROBOT, np.random.default_rng(7))
    assert not any(q.visible for q in truth)
    out["away"] = image
    return out


def _detect(image: np.ndarray, poses: dict | None = None, config: LandmarkPipelineConfig | None = None):
    return detect_landmarks(
        image, K, PITCH, CAM.focal, MOUNT, POSES if poses is None else poses, config=config or LandmarkPipelineConfig()
    )


# ------------------------------------------------------------------------------------ rendered frames
@pytest.mark.slow
@pytest.mark.parametrize("case", NEAR, ids=[f"lm{c[0]}-{c[1]}m-{c[2]:g}deg" for c in NEAR])
def test_near_id_and_corners(frames: dict, case: tuple) -> None:
    image, truth, _ = frames[case]
    res = _detect(image)
    assert res.ok and res.reason is None
    assert [d.id for d in res.detections] == [case[0]]
    det = res.detections[0]
    assert not det.rotated
    err = np.linalg.norm(det.corners_px - truth, axis=1)
    assert err.max() < NEAR_TOL_PX, f"{case}: corner errors {np.round(err, 3)} px"


@pytest.mark.slow
@pytest.mark.parametrize("case", FINE, ids=[f"lm{c[0]}-{c[1]}m-{c[2]:g}deg" for c in FINE])
def test_fine_render_corners(frames: dict, case: tuple) -> None:
    image, truth, _ = frames[("fine", *case)]
    res = _detect(image)
    assert [d.id for d in res.detections] == [case[0]]
    err = np.linalg.norm(res.detections[0].corners_px - truth, axis=1)
    assert err.max() < FINE_TOL_PX, f"{case}: corner errors {np.round(err, 3)} px"


@pytest.mark.slow
@pytest.mark.parametrize("case", FAR, ids=[f"lm{c[0]}-{c[1]}m-{c[2]:g}deg" for c in FAR])
def test_far_id_and_corners(frames: dict, case: tuple) -> None:
    image, truth, _ = frames[case]
    res = _detect(image)
    assert all(d.id == case[0] for d in res.detections)  # never a wrong id
    assert res.ok, res.rejected
    err = np.linalg.norm(res.detections[0].corners_px - truth, axis=1)
    assert err.max() < FAR_TOL_PX, f"{case}: corner errors {np.round(err, 3)} px"


@pytest.mark.slow
@pytest.mark.parametrize("case", NEAR + FAR, ids=[f"lm{c[0]}-{c[1]}m-{c[2]:g}deg" for c in NEAR + FAR])
def test_pose_agrees_with_truth(frames: dict, case: tuple) -> None:
    image, truth, pose = frames[case]
    # the paper's chain (CCD metres, v_l, mount, eq. 9-13 corrected) is exact on the true corners
    # (the sheet hangs LANDMARK_STANDOFF in front of the wall the scenario's landmark pose is on)
    lm = POSES[case[0]]
    sheet = lm + LANDMARK_STANDOFF * np.array([np.cos(lm[2]), np.sin(lm[2]), 0.0])
    L = landmark_vector(measurement_vector(truth, K, PITCH), CAM.focal, V_L)
    exact = robot_pose(sheet, L, MOUNT)
    np.testing.assert_allclose(exact[:2], pose[:2], atol=1e-6)
    assert abs(_wrap(exact[2] - pose[2])) < 1e-6
    # on the detected corners its l (eq. 9) and phi1 are well conditioned at every distance
    L_det = _detect(image).detections[0].diagnostics["L"]
    assert abs(L_det[0] - L[0]) < 0.02 * L[0] and abs(L_det[1] - L[1]) < 2e-3, f"{case}: L {L_det} vs {L}"
    # the default (sheet) estimator with the shipped calibration: within its two-level covariance, and close.
    # Measured on these frames: position <= 1.14 cm (2 m head-on, where the yaw about the sheet is weakest) up to
    # 2 m, <= 3.1 cm at 3-5 m; heading <= 0.27 / 0.33 deg; NEES against cov <= 0.8.
    det = next(d for d in onboard_detector(SCENARIO, ROBOT)(image).detections if d.id == case[0])
    e = det.pose - pose
    e[2] = _wrap(e[2])
    assert det.estimator == "sheet" and np.allclose(det.cov, det.cov_frame + det.cov_sys)
    assert np.all(np.linalg.eigvalsh(det.cov_frame) > 0) and np.all(np.linalg.eigvalsh(det.cov_sys) > 0)
    nees = float(e @ np.linalg.solve(det.cov, e))
    assert nees < 16.27, f"{case}: error {np.round(e, 4)}, NEES {nees:.2f} (chi2_3 0.999 = 16.27)"
    pos_bound, heading_bound = (0.035, np.radians(0.9)) if case[1] <= 2.0 else (0.10, np.radians(1.0))
    assert np.hypot(*e[:2]) < pos_bound and abs(e[2]) < heading_bound, f"{case}: pose error {np.round(e, 4)}"


@pytest.mark.slow
def test_a_far_oblique_sheet_gives_the_true_mirror_mode(lab_testbed, monkeypatch) -> None:
    """Landmark 3 from 6.3 m, 30 deg off its normal (12 x 21 px): the paper's yaw about the sheet (eq. 10-11, a
    length difference of two edges) once came out near 0, between the sheet's two mirror modes, and fitted from
    there the sheet estimator found the mirror pose 3.9 m off with a 131 cm2 ellipse (a closed-loop run). With
    the paper's yaw forced to 0 in every draw, the pose is the true one, within its covariance."""
    import vision.landmark.detect as detect_module

    paper_vector, paper_pose = detect_module.landmark_vector, detect_module.landmark_covariance

    def face_on(P, focal, v_l):
        return np.array([*paper_vector(P, focal, v_l)[:2], 0.0])

    def face_on_pose(P, C_P, focal, v_l, X_L, mount):
        _, C_R = paper_pose(P, C_P, focal, v_l, X_L, mount)
        return robot_pose(X_L, face_on(P, focal, v_l), mount), C_R

    monkeypatch.setattr(detect_module, "landmark_vector", face_on)
    monkeypatch.setattr(detect_module, "landmark_covariance", face_on_pose)
    tb = lab_testbed
    pose = np.array([6.466, 5.1397, -0.5617])  # the closed-loop run's true pose
    tb.place(ROBOT, pose)
    layers = tb.onboard_clean(ROBOT)
    detect = onboard_detector(SCENARIO, ROBOT)
    for i in range(4):
        rng = np.random.default_rng(np.random.SeedSequence([6, i]))
        image = apply_sensor(CleanFrame(layers.reflectance, layers.emission), SCENARIO.onboard_sensor, rng)
        det = next(d for d in detect(image).detections if d.id == 3)
        assert abs(det.diagnostics["sheet"]["paper_pose"][2] - pose[2]) > 0.4  # the start is face on
        e = det.pose - pose
        e[2] = _wrap(e[2])
        nees = float(e @ np.linalg.solve(det.cov, e))
        assert nees < 16.27 and np.hypot(*e[:2]) < 0.3, f"draw {i}: error {np.round(e, 3)}, NEES {nees:.1f}"


@pytest.mark.slow
def test_a_sheet_partly_hidden_by_the_partition_gives_no_confident_pose(lab_testbed) -> None:
    """Landmark 17 from 4.3 m, the line of sight to its west side grazing the end of the partition (a closed-loop
    run's true pose): the partition hides a sliver of that side, 0.7-0.9 px, and the fit once moved the side
    inward and gave a pose 22 cm off at a squared Mahalanobis distance of 52. Robots a few millimetres apart
    see more or less of the sliver: each fix is refused as "bad_geometry" (that side's profile shows no quiet zone,
    or its edges fit far worse than their noise and systematic offsets allow) or lies within its covariance;
    where nothing is hidden (2-5 cm east) the fix is taken."""
    tb = lab_testbed
    detect = onboard_detector(SCENARIO, ROBOT)
    refused, taken = 0, 0
    for k, dx in enumerate((-0.005, 0.0, 0.0, 0.02, 0.05)):
        pose = np.array([8.023 + dx, 4.02, -1.626 + 0.003 * (k == 2)])
        tb.place(ROBOT, pose)
        layers = tb.onboard_clean(ROBOT)
        image = apply_sensor(
            CleanFrame(layers.reflectance, layers.emission), SCENARIO.onboard_sensor, np.random.default_rng(k)
        )
        det = next(d for d in detect(image).detections if d.id == 17)
        if det.pose is None:
            assert det.reason == "bad_geometry" and dx < 0.01, (dx, det.reason)
            refused += 1
            continue
        e = det.pose - pose
        e[2] = _wrap(e[2])
        d2 = float(e @ np.linalg.solve(det.cov, e))
        assert d2 < 16.27, f"dx {dx}: error {np.round(e, 3)}, squared Mahalanobis distance {d2:.1f}"
        taken += dx > 0.01
    assert refused >= 2 and taken == 2, (refused, taken)


@pytest.mark.slow
def test_sheet_upside_down_is_reported_and_relabelled(frames: dict) -> None:
    image, truth, _ = frames[(3, 1.0, -45.0)]
    rot = np.ascontiguousarray(image[::-1, ::-1])  # the view turned by 180 deg
    truth_rot = np.column_stack([K.width - 1 - truth[:, 0], K.height - 1 - truth[:, 1]])
    res = _detect(rot)
    assert [d.id for d in res.detections] == [3]
    det = res.detections[0]
    assert det.rotated
    assert np.linalg.norm(det.corners_px - truth_rot, axis=1).max() < NEAR_TOL_PX


@pytest.mark.slow
@pytest.mark.parametrize(
    "case", [(3, 1.0, -45.0), (3, 2.0, 0.0), (3, 2.0, -30.0)], ids=["1m-45deg", "2m-0deg", "2m-30deg"]
)
def test_a_sheet_hung_upside_down_gives_the_same_pose(frames: dict, case: tuple) -> None:
    """The frame is point-symmetric about the sheet's centre: turned by 180 deg, the sheet reads ``rotated`` with
    its id and its corners relabelled, and the pose -- from the outline in image order -- is within its
    covariance of the truth and of the upright sheet's (measured 0.0-2.4 cm apart, the most at 2 m head-on,
    where the yaw about the sheet is weakest; the relabelled corners put the camera behind the wall, 2 d +
    0.76 m away)."""
    image, truth, pose = frames[case]
    detector = onboard_detector(SCENARIO, ROBOT)
    upright = next(d for d in detector(image).detections if d.id == case[0])
    res = detector(turn_sheet(image, truth, 2))
    assert [d.id for d in res.detections] == [case[0]] and res.ok
    det = res.detections[0]
    assert det.rotated and not upright.rotated
    assert np.linalg.norm(det.corners_px - truth[[2, 3, 0, 1]], axis=1).max() < NEAR_TOL_PX
    e = det.pose - pose
    e[2] = _wrap(e[2])
    assert float(e @ np.linalg.solve(det.cov, e)) < 16.27, f"error {np.round(e, 4)}"
    d = det.pose - upright.pose  # the turned image is resampled: the edges' phases change
    d[2] = _wrap(d[2])
    assert float(d @ np.linalg.solve(det.cov, d)) < 16.27 and np.hypot(*d[:2]) < 0.03, f"difference {np.round(d, 4)}"


@pytest.mark.slow
@pytest.mark.parametrize(
    "case", [(3, 1.0, 0.0), (3, 2.0, -30.0), (3, 3.0, -45.0)], ids=["1m-0deg", "2m-30deg", "3m-45deg"]
)
@pytest.mark.parametrize("quarter_turns", [1, 3])
def test_a_sheet_hung_sideways_gives_no_pose(frames: dict, case: tuple, quarter_turns: int) -> None:
    """A sheet turned by 90 deg is not the sheet the map describes: its outline cannot be fitted by any robot
    pose (measured RMS residual 5-23 px against the 0.5 px limit), so it gives no pose, whatever its code reads."""
    image, truth, _ = frames[case]
    res = onboard_detector(SCENARIO, ROBOT)(turn_sheet(image, truth, quarter_turns))
    assert not res.ok and all(d.pose is None for d in res.detections)
    assert res.reason in ("bad_geometry", "invalid_code", "ambiguous_code")


def _paint_cells(image: np.ndarray, truth: np.ndarray, cells: list[int]) -> np.ndarray:
    """Flip the colour of the given code cells (paint black cells green and green cells black)."""
    from vision.landmark.codec import encode

    out = image.copy()
    H = cv2.getPerspectiveTransform(DEFAULT_LAYOUT.inner_corners().astype(np.float32), truth.astype(np.float32))
    bits = encode(3).ravel()
    lay = DEFAULT_LAYOUT
    gx = lay.gap[0]
    green_at = cv2.perspectiveTransform(np.array([[[gx / 2, lay.inner_frame_size[1] / 2]]]), H).reshape(2)
    black_at = cv2.perspectiveTransform(np.array([[[-lay.frame_band / 2, lay.inner_frame_size[1] / 2]]]), H).reshape(2)
    green = image[round(green_at[1]), round(green_at[0])].tolist()
    black = image[round(black_at[1]), round(black_at[0])].tolist()
    for k in cells:
        x0, y0, x1, y1 = lay.cell_boxes()[k]
        grow = 0.1 * lay.cell_size
        box = np.array(
            [[[x0 - grow, y0 - grow], [x1 + grow, y0 - grow], [x1 + grow, y1 + grow], [x0 - grow, y1 + grow]]]
        )
        poly = cv2.perspectiveTransform(box, H).reshape(-1, 2)
        cv2.fillConvexPoly(out, np.round(poly * 16).astype(np.int32), green if bits[k] else black, cv2.LINE_AA, 4)
    return out


@pytest.mark.slow
@pytest.mark.parametrize("n_cells", [1, 2, 4])
def test_damaged_code_reads_invalid_never_a_wrong_id(frames: dict, n_cells: int) -> None:
    image, truth, _ = frames[(3, 1.0, 0.0)]
    rng = np.random.default_rng(n_cells)
    for _ in range(3):
        cells = sorted(rng.choice(DEFAULT_LAYOUT.n_cells, size=n_cells, replace=False).tolist())
        res = _detect(_paint_cells(image, truth, cells))
        assert res.detections == [], f"cells {cells}: read {[d.id for d in res.detections]}"
        assert not res.ok and res.reason in ("invalid_code", "ambiguous_code")
        assert res.rejected and res.rejected[0]["code"]["distance"] >= 1


@pytest.mark.slow
def test_unknown_id_is_a_detection_without_pose(frames: dict) -> None:
    image, _, _ = frames[(3, 2.0, 0.0)]
    res = _detect(image, poses={17: POSES[17]})
    assert not res.ok and res.reason == "unknown_id"
    assert [(d.id, d.pose, d.cov, d.reason) for d in res.detections] == [(3, None, None, "unknown_id")]


@pytest.mark.slow
def test_no_landmark_in_view(frames: dict) -> None:
    res = _detect(frames["away"])
    assert not res.ok and res.reason == "no_green_region" and res.detections == []


@pytest.mark.slow
def test_landmark_cut_by_the_image_border_is_truncated(frames: dict) -> None:
    image, truth, _ = frames[(3, 1.0, 0.0)]
    shift = int(truth[:, 0].min()) + 20  # the left part of the sheet leaves the image
    cut = np.zeros_like(image)
    cut[:, :-shift] = image[:, shift:]
    res = _detect(cut)
    assert not res.ok and res.reason == "truncated" and res.detections == []


@pytest.mark.slow
def test_lighting_does_not_matter(frames: dict) -> None:
    image, truth, _ = frames[(3, 2.0, -30.0)]
    for gain in (0.45, 1.6):
        dim = np.clip(image.astype(np.float32) * gain, 0, 255).astype(np.uint8)
        res = _detect(dim)
        assert [d.id for d in res.detections] == [3], gain
        assert np.linalg.norm(res.detections[0].corners_px - truth, axis=1).max() < 0.4


def test_bad_inputs_raise() -> None:
    with pytest.raises(ValueError, match=r"shape \(480, 640\)"):
        _detect(np.zeros((480, 640), np.uint8))
    with pytest.raises(ValueError, match="float32"):
        _detect(np.zeros((480, 640, 3), np.float32))
    with pytest.raises(ValueError, match="320 x 240"):
        _detect(np.zeros((240, 320, 3), np.uint8))


# ------------------------------------------------------------------------------------ synthetic images
def _synthetic(corners: np.ndarray, landmark_id: int = 3, ss: int = 4) -> np.ndarray:
    """A 640x480 image of a landmark whose inner-frame corners are at ``corners`` (exact area sampling:
    the sheet warped onto a 4x finer grid and box-averaged), dimly lit, blurred and noisy."""
    tex = render_landmark(landmark_id, 6000.0)
    src = inner_to_pixel(DEFAULT_LAYOUT.inner_corners(), tex.shape).astype(np.float32)
    dst = ((corners + 0.5) * ss - 0.5).astype(np.float32)
    big = cv2.warpPerspective(
        tex,
        cv2.getPerspectiveTransform(src, dst),
        (640 * ss, 480 * ss),
        flags=cv2.INTER_AREA,
        borderValue=(110, 115, 120),
    )
    img = cv2.resize(big, (640, 480), interpolation=cv2.INTER_AREA).astype(np.float32) * 0.6
    img = cv2.GaussianBlur(img, (0, 0), 0.5) + np.random.default_rng(0).normal(0.0, 1.5, img.shape)
    return np.clip(np.rint(img), 0, 255).astype(np.uint8)


SYNTH_CASES = [(533.0, 0.0), (533.0, 40.0), (400.0, 50.0), (266.0, 0.0), (266.0, 55.0), (300.0, 60.0)]


@pytest.mark.slow
@pytest.mark.parametrize("channel,tol_px", [("grey", 0.3), ("green_chroma", 0.2)])
def test_synthetic_corners(channel: str, tol_px: float) -> None:
    """Exact area-sampled images (no renderer aliasing), 1-2 m (533-266 px/m), up to 60 deg oblique. On the
    grey image the narrow black band's outer (black -> white) edge pulls the far side's inner edge inwards by
    up to ~0.25 px at 2 m and 55 deg (measured); the G - (R + B) / 2 image has no outer edge and stays
    within ~0.18 px."""
    config = LandmarkPipelineConfig(edge_channel=channel)
    iw, ih = DEFAULT_LAYOUT.inner_frame_size
    x = DEFAULT_LAYOUT.inner_corners()[:, 0] - iw / 2
    y = DEFAULT_LAYOUT.inner_corners()[:, 1] - ih / 2
    for scale, yaw_deg in SYNTH_CASES:
        z = 1.0 + 0.3 * np.sin(np.radians(yaw_deg)) * x / iw  # the far side is smaller
        corners = np.column_stack([317.3 + scale * np.cos(np.radians(yaw_deg)) * x / z, 243.6 + scale * y / z])
        res = _detect(_synthetic(corners), config=config)
        assert [d.id for d in res.detections] == [3], (scale, yaw_deg)
        err = np.linalg.norm(res.detections[0].corners_px - corners, axis=1)
        assert err.max() < tol_px, f"{scale} px/m, {yaw_deg} deg: {np.round(err, 3)}"


def _cover(lo: float, hi: float, n: int) -> np.ndarray:
    """Fraction of each pixel [i - 1/2, i + 1/2] inside [lo, hi]: exact area sampling along one axis."""
    c = np.arange(n, dtype=float)
    return np.clip(np.minimum(c + 0.5, hi) - np.maximum(c - 0.5, lo), 0.0, 1.0)


@pytest.mark.parametrize("quantise", [False, True])
def test_edge_positions_do_not_depend_on_the_sampling_phase(quantise: bool) -> None:
    """An exact area-sampled frame band of the layout's proportions at 600 px/m (green 150 inside, black 20,
    10.8 px wide, white 230 outside), blurred by 0.6 px, moved by tenths of a pixel: the fitted inner and outer
    sides stay on the true edges to 0.002 px (0.012 px once rounded to 8 bits). Scan lines sampled through
    cv2.remap's 1/32-px weights and a centroid window anchored on the sampled maximum moved them by
    +-0.02-0.1 px with the phase."""
    scale = 600.0
    iw, ih = (scale * v / 2.0 for v in DEFAULT_LAYOUT.inner_frame_size)
    band = scale * DEFAULT_LAYOUT.frame_band
    H, W = int(2 * (ih + band)) + 24, int(2 * (iw + band)) + 24
    tol = 0.012 if quantise else 0.002
    for phi in np.linspace(0.0, 1.0, 10, endpoint=False):
        cx, cy = W / 2 + phi, H / 2 + 0.37
        inner = np.outer(_cover(cy - ih, cy + ih, H), _cover(cx - iw, cx + iw, W))
        outer = np.outer(_cover(cy - ih - band, cy + ih + band, H), _cover(cx - iw - band, cx + iw + band, W))
        img = cv2.GaussianBlur(230.0 - 210.0 * outer + 130.0 * inner, (0, 0), 0.6).astype(np.float32)
        if quantise:
            img = np.rint(img).astype(np.uint8)
        for hw, hh, scan in ((iw, ih, inner_frame_edges), (iw + band, ih + band, outer_frame_edges)):
            q = np.array([[cx - hw, cy - hh], [cx + hw, cy - hh], [cx + hw, cy + hh], [cx - hw, cy + hh]]) + 0.3
            e = scan(img, (0, 0, W, H), quad=q, search_px=1.5)
            lines, _, _ = fit_lines(e.points, e.side)
            at = np.abs(lines[:, 2] - lines[:, :2] @ np.array([cx, cy]))  # each line's distance from the centre
            err = at - np.array([hh, hw, hh, hw])
            assert np.all(np.abs(err) < tol), f"phase {phi:.1f}: sides off by {np.round(err, 4)} px"


def test_bilinear_is_exact_on_a_bilinear_surface() -> None:
    """The scan lines' interpolation reproduces a + b u + c v + d u v exactly (cv2.remap is off by up to
    1/64 of the gradient per pixel), and clamps outside the image."""
    v, u = np.mgrid[0:12, 0:17].astype(float)
    img = 3.0 + 0.7 * u - 1.3 * v + 0.05 * u * v
    rng = np.random.default_rng(0)
    pu, pv = rng.uniform(0.0, 16.0, 200), rng.uniform(0.0, 11.0, 200)
    assert np.allclose(bilinear(img, pu, pv), 3.0 + 0.7 * pu - 1.3 * pv + 0.05 * pu * pv, atol=1e-12)
    assert bilinear(img, np.array([-5.0, 40.0]), np.array([-1.0, 30.0])).tolist() == [img[0, 0], img[11, 16]]


def test_bilinear_samples_each_position_in_its_own_image_of_a_stack() -> None:
    """With ``index``, a stack of images is sampled position by position in the image each names: the same as
    sampling that image alone."""
    rng = np.random.default_rng(1)
    stack = rng.uniform(0.0, 255.0, (5, 12, 17))
    pu, pv = rng.uniform(-1.0, 17.0, (40, 6)), rng.uniform(-1.0, 12.0, (40, 6))
    index = rng.integers(0, 5, (40, 1))
    expected = np.array([bilinear(stack[i[0]], u, v) for i, u, v in zip(index, pu, pv, strict=True)])
    assert np.array_equal(bilinear(stack, pu, pv, index), expected)


def test_scan_lines_of_several_quadrilaterals_at_once_are_each_ones_own() -> None:
    """Scan lines laid across D quadrilaterals at once (one per image of a stack) are, image by image, the lines
    of that quadrilateral alone, its sides labelled 4 d + side; a quadrilateral that is not finite gets none."""
    config = LandmarkPipelineConfig()
    roi = (10, 20, 120, 160)
    rng = np.random.default_rng(2)
    base = np.array([[40.0, 50.0], [95.0, 48.0], [98.0, 150.0], [37.0, 152.0]])
    quads = base + rng.normal(0.0, 0.8, (4, 4, 2))
    quads[2] = np.nan
    r = np.full(4, 2.5)
    window = np.array([1.5, 1.5, 2.0, 1.5])
    many = scan_lines(quads, roi, r, r, config, window)
    assert many is not None and many.n_sides == 16 and many.image is not None
    assert not np.any(many.image == 2)
    for d in (0, 1, 3):
        one = scan_lines(quads[d], roi, r, r, config, window)
        assert one is not None and one.image is None
        mine = many.image == d
        assert np.array_equal(many.side[mine], one.side + 4 * d)
        for name in ("base", "normal", "lo", "hi", "window"):
            assert np.array_equal(getattr(many, name)[mine], getattr(one, name)), name
        assert many.n_scanned[4 * d : 4 * d + 4] == one.n_scanned
    stack = rng.uniform(0.0, 255.0, (4, 160, 120)).astype(np.float32)
    one = scan_lines(quads[1], roi, r, r, config, window)
    assert one is not None
    assert np.array_equal(many.profiles(stack)[many.image == 1], one.profiles(stack[1]))


@pytest.mark.slow
def test_green_regions_finds_each_sheet() -> None:
    img = np.full((480, 640, 3), 120, np.uint8)
    for u0 in (60, 380):
        c = np.array([[u0, 100], [u0 + 120, 100], [u0 + 120, 290], [u0, 290]], float)
        one = _synthetic(c)
        img[:, u0 - 40 : u0 + 160] = one[:, u0 - 40 : u0 + 160]
    regions = green_regions(img)
    assert len(regions) == 2 and not any(r.truncated for r in regions)
    res = _detect(img)
    assert sorted(d.id for d in res.detections) == [3, 3]


def test_other_green_next_to_a_landmark() -> None:
    """A larger green object reaching into a landmark's ROI is neither taken for it nor read as a landmark."""
    c = np.array([[300.0, 200.0], [341.0, 200.0], [341.0, 264.0], [300.0, 264.0]])
    img = _synthetic(c)
    green = [int(v) for v in img[232, 305]]
    img[150:330, 353:600] = green  # 12 px right of the inner frame, inside the ROI
    res = _detect(img)
    assert [d.id for d in res.detections] == [3]
    assert np.linalg.norm(res.detections[0].corners_px - c, axis=1).max() < 0.3
    assert [r["reason"] for r in res.rejected] == ["no_frame"]


# ------------------------------------------------------------------------------------ command line
@pytest.mark.slow
def test_cli_detect_landmark(frames: dict, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    image, truth, _ = frames[(3, 2.0, -30.0)]
    path = tmp_path / "frame.png"
    cv2.imwrite(str(path), cv2.cvtColor(image, cv2.COLOR_RGB2BGR))
    assert cli.main(["detect", "landmark", str(path)]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["ok"] is True and out["reason"] is None
    det = out["detections"][0]
    assert {"id", "pose", "cov", "area95_cm2", "corners_px", "rotated"} <= set(det)
    assert det["id"] == 3 and len(det["pose"]) == 3 and np.asarray(det["cov"]).shape == (3, 3)
    assert np.linalg.norm(np.asarray(det["corners_px"]) - truth, axis=1).max() < NEAR_TOL_PX
    coded = tmp_path / "frame.jpg"  # a camera's JPEG file: a fix with the quality it was coded at
    cv2.imwrite(str(coded), cv2.cvtColor(image, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, 85])
    assert cli.main(["detect", "landmark", str(coded)]) == 0
    out = json.loads(capsys.readouterr().out)
    sharpness = out["detections"][0]["diagnostics"]["sharpness"]
    assert out["ok"] is True and 82 <= sharpness["jpeg_quality"] <= 85 and min(sharpness["coding_sigma_px"]) > 0


def test_cli_detect_landmark_errors(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    empty = tmp_path / "empty.png"  # a valid frame without a landmark: a result, exit 1
    cv2.imwrite(str(empty), np.full((480, 640, 3), 128, np.uint8))
    assert cli.main(["detect", "landmark", str(empty)]) == 1
    out = json.loads(capsys.readouterr().out)
    assert out["ok"] is False and out["reason"] and out["detections"] == []
    grey = tmp_path / "grey.png"
    cv2.imwrite(str(grey), np.full((480, 640), 128, np.uint8))
    assert cli.main(["detect", "landmark", str(grey)]) == 2
    assert capsys.readouterr().err.startswith("error: ")
    assert cli.main(["detect", "landmark", str(tmp_path / "missing.png")]) == 2
    assert capsys.readouterr().err.startswith("error: ")
    small = tmp_path / "small.png"
    cv2.imwrite(str(small), np.full((240, 320, 3), 128, np.uint8))
    assert cli.main(["detect", "landmark", str(small)]) == 2
    assert "640x480" in capsys.readouterr().err


def test_cli_landmarks_print_and_image(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    pdf = tmp_path / "sub" / "marks.pdf"
    assert cli.main(["landmarks", "print", "--ids", "0-2", "--out", str(pdf)]) == 0
    data = pdf.read_bytes()
    assert len(re.findall(rb"/Type\s*/Page(?![a-zA-Z])", data)) == 3
    boxes = re.findall(rb"/MediaBox\s*\[\s*([-\d.]+)\s+([-\d.]+)\s+([-\d.]+)\s+([-\d.]+)\s*\]", data)
    assert len(boxes) == 3
    for box in boxes:
        x0, y0, x1, y1 = map(float, box)
        assert abs(x1 - x0 - 595.28) < 0.5 and abs(y1 - y0 - 841.89) < 0.5  # A4 in points
    assert not [p for p in pdf.parent.iterdir() if p.name.endswith(".tmp")]
    capsys.readouterr()
    assert cli.main(["landmarks", "print", "--ids", "0-300", "--out", str(tmp_path / "bad.pdf")]) == 2
    assert "255" in capsys.readouterr().err and not (tmp_path / "bad.pdf").exists()
    png = tmp_path / "l7.png"
    assert cli.main(["landmarks", "image", "--id", "7", "--px-per-mm", "2", "--out", str(png)]) == 0
    assert cv2.imread(str(png)).shape == (594, 420, 3)
    assert cli.main(["landmarks", "image", "--id", "256", "--out", str(png)]) == 2
    assert capsys.readouterr().err.splitlines()[-1].startswith("error: ")


# ------------------------------------------------------------------------------------ the adversarial set
CONFIDENT_WRONG_D2 = 50.0
"""A fix with ``ok`` whose squared Mahalanobis distance to the truth exceeds this is a confident wrong answer."""


def _adversarial(image: np.ndarray, truth: np.ndarray, rng: np.random.Generator) -> dict[str, np.ndarray]:
    """Variants of one rendered frame that a careless pipeline answers wrongly with confidence, made here: the
    sheet turned in its plane, code cells painted over, part of the sheet covered, the sheet cut by the border,
    heavy noise, under-exposure, the colour channels swapped, pure noise, 2.5x exposure (the paper clipped: the
    outer edges are then not used); JPEG quality 75 (the coding's edge offsets carried), a 0.7 px blur on top of the
    lens's (blurrier than the calibration's frames: the edge detector's derived extra bias corrected and its
    uncertainty carried) and 1.6x exposure. Stronger blur and JPEG: tests/test_landmark_sharpness.py and
    docs/error-model.md, "Images outside the calibration"."""
    out = {f"turned_{q * 90}": turn_sheet(image, truth, q) for q in (1, 2, 3)}
    out["code_damaged"] = _paint_cells(image, truth, sorted(rng.choice(DEFAULT_LAYOUT.n_cells, 2, replace=False)))
    covered = image.copy()
    x0, y0 = truth.min(axis=0)
    x1, y1 = truth.max(axis=0)
    w, h = x1 - x0, y1 - y0
    u, v = int(x0 + rng.uniform(0.0, 0.6) * w), int(y0 + rng.uniform(0.0, 0.6) * h)
    covered[v : v + int(0.4 * h) + 1, u : u + int(0.4 * w) + 1] = rng.integers(40, 200, 3)
    out["covered"] = covered
    shift = max(int(x0) + int(0.3 * w), 1)
    cut = np.zeros_like(image)
    cut[:, :-shift] = image[:, shift:]
    out["cut_by_border"] = cut
    out["noise_sigma_25"] = np.clip(image + rng.normal(0.0, 25.0, image.shape), 0, 255).astype(np.uint8)
    out["dim_0.25"] = (image * 0.25).astype(np.uint8)
    out["channels_swapped"] = np.ascontiguousarray(image[..., ::-1])
    out["pure_noise"] = rng.integers(0, 256, image.shape, dtype=np.uint8)
    coded = cv2.imencode(".jpg", cv2.cvtColor(image, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, 75])[1]
    out["jpeg_q75"] = cv2.cvtColor(cv2.imdecode(coded, cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)
    out["blur_0.7px"] = cv2.GaussianBlur(image, (0, 0), 0.7)
    out["bright_1.6"] = np.clip(image * 1.6, 0, 255).astype(np.uint8)
    out["bright_2.5"] = np.clip(image * 2.5, 0, 255).astype(np.uint8)  # the white paper clipped
    return out


@pytest.mark.slow
def test_a_clipped_quiet_zone_leaves_the_outer_edges_out(frames: dict) -> None:
    """At 2.5x exposure the white paper is clipped: the outer edges (black band -> white) are not used, the pose
    comes from the inner edges and is within its covariance (with them it was 400 squared Mahalanobis units
    off); at the frame's own exposure the quiet zone is not clipped and both edge sets are used."""
    image, _, pose = frames[(3, 2.0, 0.0)]
    detector = onboard_detector(SCENARIO, ROBOT)
    for gain, clipped in ((1.0, False), (2.5, True)):
        res = detector(np.clip(image * gain, 0, 255).astype(np.uint8))
        det = next(d for d in res.detections if d.pose is not None)
        assert det.diagnostics["quiet_zone_clipped"] is clipped
        assert det.diagnostics["sheet"]["outer_found"] is not clipped
        e = det.pose - pose
        e[2] = _wrap(e[2])
        assert float(e @ np.linalg.solve(det.cov, e)) < 16.27


@pytest.mark.slow
def test_no_confident_wrong_answer_over_the_adversarial_set(frames: dict) -> None:
    """Over the adversarial variants of every rendered pose (NEAR + FAR: 12 poses x 15 variants), each answer
    is either a fix within its covariance of the truth (squared Mahalanobis distance <= 50) or a refusal with a
    reason; none is a confident wrong answer. The counts are printed."""
    detector = onboard_detector(SCENARIO, ROBOT)
    rng = np.random.default_rng(2024)
    counts: dict[str, dict[str, int]] = {}
    wrong = []
    for case in NEAR + FAR:
        image, truth, pose = frames[case]
        for name, variant in _adversarial(image, truth, rng).items():
            res = detector(variant)
            tally = counts.setdefault(name, {"right": 0, "refused": 0, "confident_wrong": 0})
            fixes = [d for d in res.detections if d.pose is not None]
            if not res.ok:
                assert res.reason, (case, name)
                tally["refused"] += 1
                continue
            for det in fixes:
                e = det.pose - pose
                e[2] = _wrap(e[2])
                d2 = float(e @ np.linalg.solve(det.cov, e))
                if d2 > CONFIDENT_WRONG_D2 or det.id != case[0]:
                    tally["confident_wrong"] += 1
                    wrong.append((case, name, det.id, round(d2, 1)))
                else:
                    tally["right"] += 1
    print("\nlandmark adversarial set:", json.dumps(counts))
    assert not wrong, wrong
    assert sum(t["refused"] for t in counts.values()) > 0 and sum(t["right"] for t in counts.values()) > 0
