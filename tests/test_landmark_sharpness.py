"""The landmark pipeline's sharpness check (:mod:`vision.landmark.sharpness`) and its block-coding check
(:mod:`vision.landmark.coding`) on rendered frames: the frame band's edge spread measured on each detection against
the on-board calibration's, and what a blurrier or JPEG-coded frame then gets -- the edge detector's derived extra
bias and its uncertainty, the coding's edge offsets, or the reason "blurred" / "compressed" -- never a confident
wrong fix.

Rendered frames of the default scenario's robot "labmate" (sensor effects on, fixed seeds) standing at a distance
from landmark 3 (east wall) or 17 (south wall), off its normal, turned to face it; the degraded variants are made
here with OpenCV (Gaussian blur on the sensed frame, JPEG).
"""

from __future__ import annotations

import dataclasses
import json
import math

import cv2
import numpy as np
import pytest

from sim.landmarks import sheet_visible_fraction
from sim.scenario import load_scenario
from uncertainty.sheet_errors import EdgeSpread, WallContrastRange
from vision.block_coding import BLOCKY
from vision.landmark.config import DEFAULT_CONFIG
from vision.landmark.layout import DEFAULT_LAYOUT
from vision.landmark.noise import OnboardNoise, find_onboard_noise
from vision.landmark.sharpness import detector_offsets
from vision.overhead.calibration import CalibrationError
from vispos.studies.calibrate_onboard import CONTRAST_WIDTH_CLASSES, fit_spread
from vispos.studies.landmark_eval import onboard_detector

ROBOT = "labmate"
SCENARIO = load_scenario(None)
CALIBRATION = find_onboard_noise(SCENARIO, ROBOT)
CONFIDENT_WRONG_D2 = 50.0
"""A fix whose squared Mahalanobis distance to the truth exceeds this is a confident wrong answer."""

# (landmark id, robot distance m, angle off the normal deg)
POSES = [(3, 1.2, 0.0), (3, 2.0, -30.0), (3, 2.6, 20.0), (3, 3.0, -45.0), (17, 1.8, 25.0), (17, 2.8, -10.0)]
DEGRADED = {
    "blur_1px": lambda im: cv2.GaussianBlur(im, (0, 0), 1.0),
    "blur_2px": lambda im: cv2.GaussianBlur(im, (0, 0), 2.0),
    "jpeg_75": lambda im: _jpeg(im, 75),
    "jpeg_50": lambda im: _jpeg(im, 50),
    "jpeg_30": lambda im: _jpeg(im, 30),
}


def _jpeg(image: np.ndarray, quality: int) -> np.ndarray:
    """The RGB ``image`` as a camera's JPEG file at ``quality`` decodes (OpenCV codes BGR)."""
    ok, buf = cv2.imencode(".jpg", cv2.cvtColor(image, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, quality])
    assert ok
    return cv2.cvtColor(cv2.imdecode(buf, cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)


def _facing(landmark_id: int, dist: float, angle_deg: float) -> np.ndarray:
    """The robot pose ``dist`` from the landmark's centre, ``angle_deg`` off its normal, heading at it."""
    lm = SCENARIO.landmark(landmark_id)
    centre = np.asarray(lm.position[:2], dtype=float)
    a = lm.normal + np.radians(angle_deg)
    p = centre + dist * np.array([np.cos(a), np.sin(a)])
    return np.array([p[0], p[1], np.arctan2(*(centre - p)[::-1])])


@pytest.fixture(scope="module")
def frames(lab_testbed) -> dict:
    """Sensed frames of every pose of POSES: {case: (image, robot pose)}."""
    out = {}
    for i, case in enumerate(POSES):
        pose = _facing(*case)
        lab_testbed.place(ROBOT, pose)
        image, _ = lab_testbed.onboard_frame(ROBOT, np.random.default_rng(np.random.SeedSequence([31, i])))
        assert sheet_visible_fraction(lab_testbed, ROBOT, case[0], lab_testbed.onboard_clean(ROBOT)) > 0.97, case
        out[case] = (image, pose)
    return out


def _fix(result, landmark_id: int):
    return next((d for d in result.detections if d.id == landmark_id), None)


def _d2(det, pose: np.ndarray) -> float:
    e = det.pose - pose
    e[2] = np.arctan2(np.sin(e[2]), np.cos(e[2]))
    return float(e @ np.linalg.solve(det.cov, e))


# ------------------------------------------------------------------------------------ the derived bias
def test_the_model_detector_reproduces_the_calibrated_response() -> None:
    """At the calibration frames' spread, the edge detector run on the model profile of a narrow band pulls the
    inner edge by about what the calibration measured on rendered frames (its response table: 0.25, 0.14, 0.09,
    0.03 px at band widths 1.5, 2, 2.5, 3 px; the model 0.32, 0.18, 0.08, 0.03 px at these grey levels), and at
    a larger spread by more."""
    assert CALIBRATION is not None and CALIBRATION.spread is not None and CALIBRATION.response is not None
    r, sigma = CALIBRATION.response, CALIBRATION.spread.sigma_px
    levels = np.array([64.0, 6.0, 115.0, 95.0])  # green, black, white, wall as the profile fits measure them
    h = DEFAULT_CONFIG.refine_search_px
    for band, table in zip(r.knots_px[:4], r.inner_px[:4], strict=True):
        margin = band * DEFAULT_LAYOUT.margin / DEFAULT_LAYOUT.frame_band
        args = (band, margin, levels, (DEFAULT_CONFIG.centroid_halfwidth_px,) * 2, ((h, h), (h, h)), DEFAULT_CONFIG)
        inner = -detector_offsets(sigma, *args)[0]  # towards the sheet's centre, as the table
        assert inner == pytest.approx(table, abs=0.08), band
        assert -detector_offsets(2.0 * sigma, *args)[0] > inner + 0.05, band


def test_the_calibration_file_keeps_the_spread(tmp_path) -> None:
    """The calibration frames' spread and wall contrast round-trip through the calibration file; a file of the
    format before the spread (version 4) reads with none, one before the contrast (version 5) with no contrast, one
    with a single contrast range (version 6) with that range at every band width."""
    assert CALIBRATION is not None and CALIBRATION.spread is not None
    path = CALIBRATION.save(tmp_path / "onboard.json")
    assert OnboardNoise.load(path).spread == CALIBRATION.spread
    old = json.loads(path.read_text())
    old["version"] = 4
    del old["spread"]
    assert OnboardNoise.from_dict(old).spread is None
    assert CALIBRATION.spread.wall_contrast_range is not None  # the shipped file (version 7) has the wall's contrast
    v5 = json.loads(path.read_text())
    v5["version"] = 5
    del v5["spread"]["wall_contrast"], v5["spread"]["wall_contrast_range"]
    assert OnboardNoise.from_dict(v5).spread == dataclasses.replace(
        CALIBRATION.spread, wall_contrast=None, wall_contrast_range=None
    )
    v6 = json.loads(path.read_text())
    v6["version"] = 6
    v6["spread"]["wall_contrast_range"] = [0.81, 0.88]
    one = OnboardNoise.from_dict(v6).spread.wall_contrast_range  # type: ignore[union-attr]
    assert one is not None and one.at(1.5) == one.at(9.0) == (0.81, 0.88)
    for bad in ([0.81], "0.81", {"knots_px": [2.0]}, {"knots_px": [2.0, 1.0], "low": [0.8, 0.8], "high": [0.9, 0.9]}):
        v6["spread"]["wall_contrast_range"] = bad
        with pytest.raises(CalibrationError, match=r"wall_contrast_range|knots_px"):
            OnboardNoise.from_dict(v6)
    with pytest.raises(ValueError):
        EdgeSpread(0.6, 0.7, 3, float("nan"))
    with pytest.raises(ValueError):
        EdgeSpread(0.6, 0.7, 3, None, WallContrastRange((2.0,), (0.8,), (0.9,)))
    with pytest.raises(ValueError):
        WallContrastRange((2.0, 3.0), (0.8, 0.95), (0.9, 0.9))
    with pytest.raises(ValueError):
        EdgeSpread(0.8, 0.7)


def test_the_wall_contrast_range_follows_the_bands_width() -> None:
    """:func:`fit_spread` is the median and largest of the finite spreads and the median of the finite contrasts;
    their range is taken by band width, in classes of equal count, never narrower than over all frames: where the
    contrasts of narrow bands scatter more, their range is wider, and a frame's range is interpolated between the
    classes' median widths and constant beyond them."""
    assert fit_spread([0.5, 0.7, float("nan"), 0.6]) == EdgeSpread(0.6, 0.7, 3)
    few = fit_spread([0.5, 0.7, 0.6], [0.8, float("nan"), 0.9], [3.0, 4.0, 5.0])
    assert few.wall_contrast == pytest.approx(0.85)
    assert few.wall_contrast_range is not None and few.wall_contrast_range.knots_px == (4.0,)
    assert few.wall_contrast_range.at(2.0) == pytest.approx((0.8025, 0.8975))
    with pytest.raises(ValueError, match="one band width per wall contrast"):
        fit_spread([0.5], [0.8, 0.9], [3.0])
    rng = np.random.default_rng(3)
    width = rng.uniform(1.5, 9.0, 960)
    contrast = 0.84 + rng.standard_normal(960) * (0.01 + 0.1 / width**2)  # the scatter grows as the band narrows
    table = fit_spread(list(np.full(960, 0.6)), list(contrast), list(width)).wall_contrast_range
    assert table is not None and len(table.knots_px) == CONTRAST_WIDTH_CLASSES
    narrow, wide = table.at(1.0), table.at(20.0)
    whole = tuple(np.percentile(contrast, [2.5, 97.5]))
    assert wide == pytest.approx(whole) and all(table.at(w)[0] <= whole[0] <= whole[1] <= table.at(w)[1] for w in width)
    assert narrow[1] - narrow[0] > 1.5 * (whole[1] - whole[0])
    assert narrow == (table.low[0], table.high[0]) and wide == (table.low[-1], table.high[-1])
    mid = 0.5 * (table.knots_px[2] + table.knots_px[3])
    assert table.at(mid)[1] == pytest.approx(0.5 * (table.high[2] + table.high[3]))
    same = fit_spread(list(np.full(960, 0.6)), list(contrast), list(np.full(960, 4.0))).wall_contrast_range
    assert same is not None and same.knots_px == (4.0,)


# ------------------------------------------------------------------------------------ rendered frames
@pytest.mark.slow
def test_sharp_frames_are_unaffected(frames: dict) -> None:
    """On the camera's own frames the measured spread is within the calibration's and so is the wall's contrast: the
    fix is exactly the one without the check (same pose, same covariance: no blur and no backdrop correction); the
    spread is in the diagnostics."""
    assert CALIBRATION is not None and CALIBRATION.spread is not None
    checked = onboard_detector(SCENARIO, ROBOT)
    unchecked = onboard_detector(SCENARIO, ROBOT)
    models = unchecked.keywords["sheet_model"]
    unchecked.keywords["sheet_model"] = {k: dataclasses.replace(m, spread=None) for k, m in models.items()}
    for case, (image, _) in frames.items():
        a, b = _fix(checked(image), case[0]), _fix(unchecked(image), case[0])
        assert a is not None and b is not None and a.pose is not None, case
        spread = a.diagnostics["sharpness"]["spread_px"]
        assert 0.4 < spread <= CALIBRATION.spread.upper_px, (case, spread)
        assert a.diagnostics["sharpness"]["blockiness"] < BLOCKY, case
        assert not np.any(a.diagnostics["sharpness"]["offset_px"]), case
        assert not np.any(a.diagnostics["sharpness"]["offset_sigma_px"]), case
        assert not np.any(a.diagnostics["sharpness"]["backdrop_offset_px"]), case
        np.testing.assert_array_equal(a.pose, b.pose)
        np.testing.assert_array_equal(a.cov, b.cov)


@pytest.mark.slow
def test_degraded_frames_give_no_confident_wrong_fix(frames: dict) -> None:
    """Blurred by 1 and 2 px and coded at JPEG quality 75, 50 and 30, every frame of POSES is a fix within its
    covariance (squared Mahalanobis distance <= 50) or refused with a reason; a blurred frame's spread is
    measured above the calibration's and its fix carries the derived extra bias and its uncertainty, or it is
    refused as "blurred"; a coded frame's fix carries its estimated quality (the coded one or below: a coarser
    estimate overstates the coding) and the coding offsets' uncertainty, or it is refused as "compressed"."""
    assert CALIBRATION is not None and CALIBRATION.spread is not None
    detector = onboard_detector(SCENARIO, ROBOT)
    wrong, counts = [], {}
    for name, degrade in DEGRADED.items():
        tally = counts.setdefault(name, {"right": 0, "refused": 0})
        coded = name.startswith("jpeg")
        for case, (image, pose) in frames.items():
            det = _fix(detector(degrade(image)), case[0])
            if det is None or det.pose is None:
                assert det is None or det.reason in (("compressed", "blurred") if coded else ("blurred",)), (
                    name,
                    case,
                    det.reason,
                )
                tally["refused"] += 1
                continue
            tally["right"] += 1
            sharp = det.diagnostics["sharpness"]
            if coded:
                assert int(name[5:]) - 8 <= sharp["jpeg_quality"] <= int(name[5:]) + 1, (name, case, sharp)
                assert min(sharp["coding_sigma_px"]) > 0.0, (name, case)
            else:
                assert sharp["spread_px"] > CALIBRATION.spread.upper_px, (name, case)
            assert max(sharp["offset_sigma_px"]) > 0.0, (name, case)
            if _d2(det, pose) > CONFIDENT_WRONG_D2:
                wrong.append((name, case, round(_d2(det, pose), 1)))
    print("\nlandmark degraded frames:", json.dumps(counts))
    assert not wrong, wrong
    assert counts["blur_1px"]["right"] >= len(POSES) - 1 and counts["blur_2px"]["right"] > 0, counts
    assert counts["jpeg_75"]["right"] == len(POSES) and counts["jpeg_50"]["right"] >= len(POSES) - 1, counts
    assert counts["jpeg_30"]["right"] >= len(POSES) // 2, counts


def _line_offsets(coded, sharp) -> list[float]:
    """Per found side of both detections (inner 0-3, outer 4-7): how far ``coded``'s line lies from ``sharp``'s
    at the midpoint of ``sharp``'s side (pixels, along the line's normal); NaN where a side is missing."""
    out = []
    for frame in ("inner", "outer"):
        a, b = (d.diagnostics["sheet"]["edges"][frame] for d in (sharp, coded))
        if a is None or b is None:
            out += [math.nan] * 4
            continue
        corners = np.asarray(a["corners_px"])
        mid = 0.5 * (corners + np.roll(corners, -1, axis=0))  # side k between corners k and k + 1
        lines = np.asarray(b["lines"])
        out += list(lines[:, 0] * mid[:, 0] + lines[:, 1] * mid[:, 1] - lines[:, 2])
    return out


@pytest.mark.slow
def test_the_coding_offsets_cover_what_the_coding_did(frames: dict) -> None:
    """Each side's line in a JPEG-coded frame (quality 75, 50, 30) lies from the same frame's uncoded line by what
    the coding did to it; over the sides of POSES, that offset over the coding offset's standard deviation the
    coded frame's detection reports has a root mean square near 1 (0.7-0.9 over 100 views, docs/error-model.md)
    and few large values."""
    detector = onboard_detector(SCENARIO, ROBOT)
    z = []
    for case, (image, _) in frames.items():
        sharp = _fix(detector(image), case[0])
        assert sharp is not None and sharp.pose is not None, case
        for quality in (75, 50, 30):
            coded = _fix(detector(_jpeg(image, quality)), case[0])
            if coded is None or coded.pose is None:
                continue
            sigma = np.asarray(coded.diagnostics["sharpness"]["coding_sigma_px"], dtype=float)
            offset = np.asarray(_line_offsets(coded, sharp))
            keep = np.isfinite(offset) & (sigma > 0)
            z += list(offset[keep] / sigma[keep])
    z = np.asarray(z)
    rms = float(np.sqrt(np.mean(z**2)))
    print(f"\ncoded sides: {z.size}, RMS offset / sigma {rms:.2f}, beyond 3 sigma {np.mean(abs(z) > 3):.3f}")
    assert z.size >= 100
    assert 0.4 < rms < 1.25
    assert np.mean(abs(z) > 3) < 0.03


@pytest.mark.slow
def test_a_frame_beyond_the_model_is_refused_as_blurred(frames: dict) -> None:
    """A far frame blurred by 3 px: no pose, the reason "blurred" and the measured spread in the diagnostics."""
    image, _ = frames[(3, 3.0, -45.0)]
    det = _fix(onboard_detector(SCENARIO, ROBOT)(cv2.GaussianBlur(image, (0, 0), 3.0)), 3)
    assert det is None or det.pose is None
    if det is not None:
        assert det.reason == "blurred", det.reason
        assert det.diagnostics["sharpness"]["spread_px"] > 2.0
