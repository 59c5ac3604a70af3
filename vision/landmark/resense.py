"""The per-frame noise of a detection's edges, measured on the image itself by re-sensing it.

The sheet estimator's ``C_frame`` is the covariance its edge points' noise gives the pose
(:mod:`uncertainty.sheet`). A calibrated model of that noise (:class:`uncertainty.sheet_errors.EdgeNoise`:
gradient strength, centroid window, sub-pixel phase) is right on average and wrong edge by edge: at one render
sensed many times, single edges scatter 0.3-3 times what it gives, by the exact grey levels across and along
the edge -- where each scan line falls between pixel rows, where the centroid window's ends fall on the
profile -- so a pose's frame-to-frame scatter is 20-30 % off the model in either direction, the same in every
frame of that view (``docs/error-model.md``, "Per frame").

Re-sensing measures it where it is: the camera's pixel noise is known (:class:`uncertainty.sheet_errors.
PixelNoise`), so ``draws`` new noise fields of that variance at the image's own grey levels are added to the
grey image the edges were found on, and the detector's last two passes are run again on each, all draws at
once: the pass before the last lays its scan lines where it laid them (:func:`vision.landmark.scan.
scan_lines`), finds its edge points and lines again, and the last pass's scan lines follow those lines, as in
a new frame they follow the previous pass's (where the frame band is narrow in the image, the edge detector's
sampling-phase error moves with them). Each side's line offset at its midpoint varies over the draws by what
the image's noise does to it; its variance times the side's point count is the side's effective point noise, in
the units of ``EdgeNoise``. Adding noise to an image that already holds one draw of it leaves the rectified
noise in the centroid windows' tails as it is on average, and the scatter of the re-found lines matches that of
new frames of the clean render (``docs/error-model.md``). What it cannot see -- the first pass's quadrilateral,
from the green contour, moving from frame to frame; the band's two edges sharing pixels -- the calibration
measures on the pose and the detector applies (:class:`uncertainty.sheet_errors.ResenseCorrection`).

The draws are seeded by the image's bytes: the same image gives the same covariance.
"""

from __future__ import annotations

import zlib

import numpy as np

from vision.landmark.config import LandmarkPipelineConfig
from vision.landmark.scan import (
    FrameEdges,
    FrameFit,
    ScanLines,
    corners_from_lines,
    edge_positions,
    fit_lines,
    scan_lines,
)

__all__ = ["MIN_DRAWS", "edge_point_noise", "image_rng", "refound_offsets"]

MIN_DRAWS = 8
"""A side whose line is found again in fewer draws than this gets NaN (its noise not measured)."""


def image_rng(image: np.ndarray) -> np.random.Generator:
    """The generator of an image's re-sensing draws, seeded by its bytes and shape."""
    img = np.ascontiguousarray(image)
    return np.random.default_rng([zlib.crc32(img.tobytes()), *img.shape])


def _lines_across(
    quads: np.ndarray, edges: FrameEdges, roi: tuple[int, int, int, int], config: LandmarkPipelineConfig
) -> ScanLines | None:
    """The scan lines ``edges``' pass laid, laid across each of the quadrilaterals ``quads`` (D, 4, 2) instead,
    one per image of a stack (:func:`vision.landmark.scan.scan_lines`)."""
    r_in, r_out = (np.asarray(r) for r in edges.search_px)
    return scan_lines(quads, roi, r_in, r_out, config, np.asarray(edges.window_px))


def _lines_found(images: np.ndarray, lines: ScanLines, polarity: float, config: LandmarkPipelineConfig) -> np.ndarray:
    """The lines (D, 4, 3) of the sides that ``lines`` (laid over the D images) find in the (D, h, w) ``images``
    (NaN for a side found on fewer than two of its lines)."""
    pts, ok, _ = edge_positions(lines.profiles(images), lines, polarity, config)
    return fit_lines(pts[ok], lines.side[ok], config, n_lines=lines.n_sides)[0].reshape(images.shape[0], 4, 3)


def edge_point_noise(
    grey: np.ndarray,
    variance: np.ndarray,
    roi: tuple[int, int, int, int],
    fit: FrameFit,
    config: LandmarkPipelineConfig,
    rng: np.random.Generator,
) -> np.ndarray:
    """(4,) effective edge-point noise (pixels) of the sides of ``fit`` (a found frame, inner or outer), from
    ``config.noise_draws`` re-sensings of ``grey`` (the (h, w) ROI image ``roi`` the frame was found on) with
    pixel noise of ``variance`` (h, w) grey levels squared, through the last two passes (module docstring);
    NaN for a side found again in fewer than :data:`MIN_DRAWS` draws."""
    draws = config.noise_draws
    if draws < MIN_DRAWS:
        return np.full(4, np.nan)
    noise = rng.standard_normal((draws, *grey.shape), dtype=np.float32) * np.sqrt(variance).astype(np.float32)
    offset = refound_offsets(noise + grey.astype(np.float32), roi, fit, config)
    seen = np.isfinite(offset)
    n_seen = seen.sum(axis=0)
    mean = np.where(seen, offset, 0.0).sum(axis=0) / np.maximum(n_seen, 1)
    var = np.where(seen, (offset - mean) ** 2, 0.0).sum(axis=0) / np.maximum(n_seen - 1, 1)
    sigma = np.sqrt(var * np.asarray(fit.n_inliers, dtype=float))
    return np.where(n_seen >= MIN_DRAWS, sigma, np.nan)


def refound_offsets(
    images: np.ndarray, roi: tuple[int, int, int, int], fit: FrameFit, config: LandmarkPipelineConfig
) -> np.ndarray:
    """(D, 4) how far each side's line of ``fit`` (a found frame) moves, at the midpoint of its inlier edge
    points and along its normal, when the detector's last two passes are run again on each of the (D, h, w)
    ``images`` of the ROI ``roi`` (module docstring: the pass before the last finds its lines again, the last
    pass's scan lines follow them); NaN for a side not found again in an image."""
    edges = fit.edges
    assert edges is not None and fit.lines is not None and fit.inliers is not None  # a found frame
    draws = images.shape[0]
    quads = np.broadcast_to(edges.quad, (draws, 4, 2))
    if fit.previous is not None:  # the pass before the last, found again: where the last pass's lines go
        before = _lines_across(np.broadcast_to(fit.previous.quad, (draws, 4, 2)), fit.previous, roi, config)
        if before is not None:
            quads = corners_from_lines(_lines_found(images, before, fit.previous.polarity, config))
    again = _lines_across(quads, edges, roi, config)
    if again is None:
        return np.full((draws, 4), np.nan)
    found = _lines_found(images, again, edges.polarity, config)
    keep = fit.inliers
    side = edges.side[keep]
    count = np.bincount(side, minlength=4)
    sums = np.stack([np.bincount(side, weights=edges.points[keep, j], minlength=4) for j in (0, 1)], axis=1)
    mid = sums.astype(float) / np.maximum(count, 1)[:, None]
    ref = np.asarray(fit.lines)
    sign = np.sign(found[..., 0] * ref[:, 0] + found[..., 1] * ref[:, 1])
    return sign * (found[..., 0] * mid[:, 0] + found[..., 1] * mid[:, 1] - found[..., 2])
