"""The surface a landmark sheet hangs on, as the outer edges of its frame band see it.

The band's outer edge is a black -> white step, and a quiet zone further out the paper's own edge is a white ->
wall step. Where the quiet zone is a pixel or two wide in the image (a sheet 4-6 m away), the blurred paper edge
reaches into the edge detector's centroid window of the outer edge and pulls the position it finds, by an amount
that grows with the step's height: the wall's grey level against the paper's. The calibrated edge response
(:class:`uncertainty.sheet_errors.EdgeResponse`) holds the pull of the calibration's own walls; another wall pulls
otherwise. Measured on frames made outside the renderer with a wall at 0.55 of the paper's white (the lab's walls
are at 0.80): fixes 4.3-5.6 m away came out 3.8-6.4 cm too far, at squared Mahalanobis distances of 64-114.

The frame's own band profiles (:mod:`vision.landmark.sharpness`) give the wall's level beside each side: its
contrast ``(wall - black) / (white - black)`` (:func:`wall_contrast`; 1 for a wall as white as the paper, 0 as
black as the band). :func:`backdrop_correction` is, per side, the detector's offsets on the side's model profile
with its measured levels less those with the wall at the calibration's contrast, at the frame's measured spread:
the change of the pull. A frame whose contrast lies within the calibration frames' own range
(``EdgeSpread.wall_contrast_range``: their 2.5 and 97.5 percentiles among calibration frames whose band was about
as wide in the image, :class:`uncertainty.sheet_errors.WallContrastRange`) is as the calibration's and has none
(within it the correction would follow the contrast estimate's noise from frame to frame: on the lab's frames that
doubled the spread of a pose's fixes beyond what ``C_frame`` holds; and that noise grows as the band narrows: with
one range over all widths, 6 of 96 of the lab's own frames 3-5 m away were corrected, one fix moved 0.8 -> 11 cm);
beyond it the change is from the range's nearer end.
Its standard deviation is half its size (:data:`MODEL_UNCERTAINTY`): the profile model (a Gaussian blur, a sharp
paper edge) predicted about 70 % of the error a wall at 0.55 caused, and over-predicted the one of a white wall.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from vision.landmark.config import LandmarkPipelineConfig
from vision.landmark.sharpness import FrameSpread, shows_band, side_offsets

MODEL_UNCERTAINTY = 0.5
"""The standard deviation of a backdrop correction over its size (module docstring)."""

SIGNIFICANCE = 2.0
"""A frame's wall contrast is beyond the calibration's range where it lies beyond it by more than this many standard
errors of the sides' contrasts (fewer than two sides that show the band: not judged)."""


@dataclass(frozen=True)
class BackdropCorrection:
    """Per sheet edge (inner 0-3, outer 4-7) the change ``offset_px`` of the edge detector's offset that the frame's
    wall makes against the calibration's, along the estimator's edge normals (towards the sheet's centre), and its
    standard deviation ``sigma_px``; ``contrast`` the frame's wall contrast (:func:`wall_contrast`)."""

    offset_px: np.ndarray
    sigma_px: np.ndarray
    contrast: float


def _band_sides(spread: FrameSpread) -> list[int]:
    """The sides whose profile fit gave finite levels (green, black, white, wall) that show the band
    (:func:`vision.landmark.sharpness.shows_band`): an oblique view's far sides, a band of little more than a
    pixel, merge the steps and their levels are the fit's guess."""
    levels = np.asarray(spread.levels, dtype=float).reshape(-1, 4)
    return [k for k, lv in enumerate(levels) if np.all(np.isfinite(lv)) and lv[2] > lv[1] and shows_band(levels, k)]


def _side_contrasts(spread: FrameSpread, sides: list[int]) -> np.ndarray:
    """``(wall - black) / (white - black)`` of the fitted levels of each of the ``sides`` (:func:`_band_sides`)."""
    lv = np.asarray(spread.levels, dtype=float).reshape(-1, 4)[sides]
    return (lv[:, 3] - lv[:, 1]) / (lv[:, 2] - lv[:, 1])


def wall_contrast(spread: FrameSpread) -> float:
    """The wall's grey level beside the sheet over the paper's, from black (0) to white (1): the median over the
    sides that show the band (:func:`_band_sides`) of ``(wall - black) / (white - black)`` of their fitted levels
    (:class:`vision.landmark.sharpness.FrameSpread`); NaN where none does."""
    c = _side_contrasts(spread, _band_sides(spread))
    return float(np.median(c)) if c.size else math.nan


def backdrop_correction(
    spread: FrameSpread,
    calibrated: tuple[float, float],
    sigma_px: float,
    windows: np.ndarray,
    config: LandmarkPipelineConfig,
) -> BackdropCorrection:
    """The change of the detector's edge offsets from a wall of the calibration's contrast to the frame's (module
    docstring): zero for a frame whose contrast is within the ``calibrated`` range of the calibration's frames
    (their 2.5 and 97.5 percentiles where the band was as wide as in this frame: the response holds those walls,
    and a correction there would be the contrast estimate's noise) or beyond it by no more than
    :data:`SIGNIFICANCE` standard errors of the sides' contrasts, else from the range's nearer end. At the edge
    spread ``sigma_px``, with the sides' centroid half-``windows`` (8,) of the inner and the outer sides (NaN for
    the outer ones where the outer frame was not found: no correction there). A side that does not show the band
    (:func:`_band_sides`) takes the median levels of those that do. Zero where no side shows it.
    """
    zero = np.zeros(8)
    good = _band_sides(spread)
    sides = _side_contrasts(spread, good)
    contrast = float(np.median(sides)) if sides.size else math.nan
    nearest = min(max(contrast, calibrated[0]), calibrated[1])
    if (
        sides.size < 2
        or not math.isfinite(sigma_px)
        or abs(contrast - nearest) <= SIGNIFICANCE * float(np.std(sides, ddof=1) / math.sqrt(sides.size))
    ):
        return BackdropCorrection(zero, zero, contrast)
    levels = np.asarray(spread.levels, dtype=float).reshape(-1, 4)
    typical = np.median(levels[good], axis=0)
    offset = np.zeros(8)
    for k, profile in enumerate(spread.profiles):
        win = (float(windows[k]), float(windows[4 + k]))
        if not math.isfinite(win[1]):
            continue
        seen = levels[k] if k in good else typical
        as_calibrated = seen.copy()
        as_calibrated[3] = seen[1] + nearest * (seen[2] - seen[1])
        change = side_offsets(sigma_px, profile, seen, win, config) - side_offsets(
            sigma_px, profile, as_calibrated, win, config
        )
        if np.all(np.isfinite(change)):
            offset[[k, 4 + k]] = change
    return BackdropCorrection(offset, MODEL_UNCERTAINTY * np.abs(offset), contrast)
