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
grey image the edges were found on, the last pass's scan lines are laid again exactly where they were
(:func:`vision.landmark.scan.scan_lines`), the edge points and lines found again, all draws at once, and each
side's line offset at its midpoint varies over the draws by what the image's noise does to it. Its variance
times the side's point count is the side's effective point noise, in the units of ``EdgeNoise``. Adding noise
to an image that already holds one draw of it leaves the rectified noise in the centroid windows' tails as it
is on average, and the scatter of the re-found lines matches that of new frames of the clean render: per edge
the log variance ratio is -0.04 with a spread of 0.37 where 40 frames against 40 draws give 0.32 from
sampling alone (48 renders, 1-5 m). What it cannot see -- the scan lines following the earlier pass's lines
from frame to frame, the band's two edges sharing pixels -- the calibration measures on the pose and the
detector applies (:class:`uncertainty.sheet_errors.ResenseCorrection`).

The draws are seeded by the image's bytes: the same image gives the same covariance.
"""

from __future__ import annotations

import zlib

import numpy as np

from vision.landmark.config import LandmarkPipelineConfig
from vision.landmark.scan import FrameFit, edge_positions, fit_lines, scan_lines

__all__ = ["MIN_DRAWS", "edge_point_noise", "image_rng"]

MIN_DRAWS = 8
"""A side whose line is found again in fewer draws than this gets NaN (its noise not measured)."""


def image_rng(image: np.ndarray) -> np.random.Generator:
    """The generator of an image's re-sensing draws, seeded by its bytes and shape."""
    img = np.ascontiguousarray(image)
    return np.random.default_rng([zlib.crc32(img.tobytes()), *img.shape])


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
    pixel noise of ``variance`` (h, w) grey levels squared (module docstring); NaN for a side found again in
    fewer than :data:`MIN_DRAWS` draws."""
    draws = config.noise_draws
    edges = fit.edges
    assert edges is not None and fit.lines is not None and fit.inliers is not None  # a found frame
    lines = scan_lines(
        edges.quad,
        roi,
        np.asarray(edges.search_px[0]),
        np.asarray(edges.search_px[1]),
        config,
        np.asarray(edges.window_px),
    )
    if lines is None or draws < MIN_DRAWS:
        return np.full(4, np.nan)
    noise = rng.standard_normal((draws, *grey.shape), dtype=np.float32) * np.sqrt(variance).astype(np.float32)
    prof = lines.profiles(grey)[None] + lines.profiles(noise)  # (draws, N, S): bilinear is linear
    again = lines.repeated(draws)
    pts, ok, _ = edge_positions(prof.reshape(-1, prof.shape[-1]), again, edges.polarity, config)
    found, _, _ = fit_lines(pts[ok], again.side[ok], config, n_lines=again.n_sides)
    found = found.reshape(draws, 4, 3)
    keep = fit.inliers
    side = edges.side[keep]
    count = np.bincount(side, minlength=4)
    sums = np.stack([np.bincount(side, weights=edges.points[keep, j], minlength=4) for j in (0, 1)], axis=1)
    mid = sums.astype(float) / np.maximum(count, 1)[:, None]
    ref = np.asarray(fit.lines)
    sign = np.sign(found[..., 0] * ref[:, 0] + found[..., 1] * ref[:, 1])
    offset = sign * (found[..., 0] * mid[:, 0] + found[..., 1] * mid[:, 1] - found[..., 2])  # (draws, 4)
    seen = np.isfinite(offset)
    n_seen = seen.sum(axis=0)
    mean = np.where(seen, offset, 0.0).sum(axis=0) / np.maximum(n_seen, 1)
    var = np.where(seen, (offset - mean) ** 2, 0.0).sum(axis=0) / np.maximum(n_seen - 1, 1)
    sigma = np.sqrt(var * np.asarray(fit.n_inliers, dtype=float))
    return np.where(n_seen >= MIN_DRAWS, sigma, np.nan)
