"""The wall beside a landmark sheet and its pull on the frame band's outer edges (:mod:`vision.landmark.backdrop`),
on model profiles of the band and on the lab's own rendered frames."""

from __future__ import annotations

import math

import numpy as np
import pytest

from vision.landmark.backdrop import MODEL_UNCERTAINTY, backdrop_correction, wall_contrast
from vision.landmark.config import DEFAULT_CONFIG
from vision.landmark.layout import DEFAULT_LAYOUT
from vision.landmark.sharpness import BandProfile, FrameSpread
from vispos.studies.landmark_eval import observe_onboard, onboard_detector

SIGMA = 0.7
WINDOWS = np.full(8, DEFAULT_CONFIG.centroid_halfwidth_px, dtype=float)


def _spread(band_px: float, wall: float, black: float = 10.0, white: float = 130.0) -> FrameSpread:
    """Four sides of one band ``band_px`` wide (the layout's quiet zone and green gap in proportion) whose wall
    beside the sheet is at ``wall`` grey levels (the profiles' samples are not used by the correction)."""
    margin = band_px * DEFAULT_LAYOUT.margin / DEFAULT_LAYOUT.frame_band
    gap = band_px * min(DEFAULT_LAYOUT.gap) / DEFAULT_LAYOUT.frame_band
    s = np.arange(-0.8 * gap, band_px + margin + 3.0, 0.25)
    profile = BandProfile(s, np.zeros_like(s), band_px, margin, gap)
    levels = np.tile([75.0, black, white, wall], (4, 1))
    return FrameSpread(np.full(4, SIGMA), levels, np.zeros(4), (profile,) * 4)


def test_the_wall_contrast_runs_from_the_bands_black_to_the_papers_white() -> None:
    assert wall_contrast(_spread(2.0, 76.0)) == pytest.approx(0.55)
    assert wall_contrast(_spread(2.0, 130.0)) == pytest.approx(1.0)
    spread = _spread(2.0, 76.0)
    unfit = FrameSpread(spread.sigma_px, np.full((4, 4), np.nan), spread.misfit, spread.profiles)
    assert math.isnan(wall_contrast(unfit))


def test_a_wall_within_the_calibrations_range_needs_no_correction() -> None:
    for calibrated in ((0.55, 0.55), (0.5, 0.6)):
        c = backdrop_correction(_spread(1.7, 76.0), calibrated, SIGMA, WINDOWS, DEFAULT_CONFIG)
        assert np.all(c.offset_px == 0.0) and np.all(c.sigma_px == 0.0)


def test_a_darker_wall_pulls_the_outer_edges_where_the_quiet_zone_is_narrow() -> None:
    """A band 1.7 px wide (a sheet about 5 m away: its quiet zone about 1 px) on a wall at 0.55 of the paper's white
    where the calibration's was at 0.85: the outer edges move by a tenth of a pixel or more, the inner ones hardly;
    with a quiet zone three times as wide the pull is smaller."""
    near = backdrop_correction(_spread(1.7, 76.0), (0.85, 0.85), SIGMA, WINDOWS, DEFAULT_CONFIG)
    assert np.all(np.abs(near.offset_px[4:]) > 0.05)
    assert np.all(np.abs(near.offset_px[:4]) < 0.2 * np.abs(near.offset_px[4:]))
    assert np.allclose(near.sigma_px, MODEL_UNCERTAINTY * np.abs(near.offset_px))
    wide = backdrop_correction(_spread(5.1, 76.0), (0.85, 0.85), SIGMA, WINDOWS, DEFAULT_CONFIG)
    assert np.all(np.abs(wide.offset_px[4:]) < 0.5 * np.abs(near.offset_px[4:]))
    brighter = backdrop_correction(_spread(1.7, 124.0), (0.85, 0.85), SIGMA, WINDOWS, DEFAULT_CONFIG)
    assert np.all(np.sign(brighter.offset_px[4:]) == -np.sign(near.offset_px[4:]))
    from_range = backdrop_correction(_spread(1.7, 76.0), (0.75, 0.95), SIGMA, WINDOWS, DEFAULT_CONFIG)
    assert np.all(from_range.offset_px[4:] / near.offset_px[4:] > 0.0) and np.all(
        from_range.offset_px[4:] / near.offset_px[4:] < 1.0
    )  # from the range's nearer end, 0.75: less than from 0.85


def test_no_outer_frame_and_no_measured_contrast_give_no_correction() -> None:
    windows = WINDOWS.copy()
    windows[4:] = np.nan
    c = backdrop_correction(_spread(1.7, 76.0), (0.85, 0.85), SIGMA, windows, DEFAULT_CONFIG)
    assert np.all(c.offset_px == 0.0)
    spread = _spread(1.7, 76.0)
    unfit = FrameSpread(spread.sigma_px, np.full((4, 4), np.nan), spread.misfit, spread.profiles)
    assert np.all(backdrop_correction(unfit, (0.85, 0.85), SIGMA, WINDOWS, DEFAULT_CONFIG).offset_px == 0.0)


# ------------------------------------------------------------------------------------ rendered frames
LAB_FAR_VIEWS = [
    (3, (7.691212, 4.476999, -0.57449), 681830459933929381),
    (3, (8.158951, 5.131029, -0.620168), 6147359358018001163),
    (17, (8.533208, 4.826507, -1.34678), 5233179488214911331),
]
"""Poses 4.5-4.6 m from the lab's landmarks 3 and 17 and the sensing seeds of frames whose band profiles give
wall contrasts of 0.95-1.05, beyond the 0.81-0.88 of the calibration's frames over all band widths though the wall
is the calibration's own: a band of 2 px leaves the quiet zone's white partly unresolved."""


@pytest.mark.slow
@pytest.mark.parametrize(("landmark_id", "pose", "seed"), LAB_FAR_VIEWS)
def test_the_labs_own_far_frames_get_no_backdrop_correction(
    lab_testbed, landmark_id: int, pose: tuple[float, float, float], seed: int
) -> None:
    """Against one contrast range over all band widths these frames were corrected by 0.07-0.12 px on their outer
    edges and their fixes moved from 0.8-1.9 cm to 1.8-11 cm off; against the calibration's range where its bands
    were as narrow, they are as the calibration's frames: no correction, the truth within the covariance."""
    truth = np.asarray(pose)
    lab_testbed.place("labmate", truth)
    obs = observe_onboard(lab_testbed, "labmate", landmark_id, np.random.default_rng(seed))
    result = onboard_detector(lab_testbed.scenario, "labmate")(obs.image)
    fix = next(d for d in result.detections if d.id == landmark_id and d.pose is not None)
    assert not np.any(fix.diagnostics["sharpness"]["backdrop_offset_px"])
    e = np.asarray(fix.pose) - truth
    e[2] = math.remainder(e[2], 2.0 * math.pi)
    assert float(e @ np.linalg.solve(fix.cov, e)) < 11.34  # chi-square(3) at 0.99
