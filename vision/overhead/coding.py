"""Block coding (JPEG) of an overhead frame pair: how far the coding may have moved the LED centroids.

An LED blob is a few pixels across and falls on one to four 8 x 8 blocks; JPEG quantises the blob's blocks of the
ON and OFF frames, and the difference image's soft centroid (:func:`vision.overhead.leds.cluster_centres`) moves
by an offset the coding drew once for the pair (on 20 rendered pairs per camera in the nominal world, seed 5, the
fixes' mean squared Mahalanobis distance to the truth was 0.12-0.35 uncoded and 2.3-3.2 at quality 30 before this
term: the coding's error alone was of the size of the whole covariance; docs/error-model.md, "JPEG-coded LED
frames").

:func:`centroid_coding`: on a window about the LEDs, the ON frame's :func:`vision.block_coding.blockiness`; for a
coded pair, its quality (:func:`vision.block_coding.coding_quality`); both frames of that window coded again at
that quality with the block grid shifted by each of :data:`vision.block_coding.PHASES`, and the LED centroids
measured again on each pair by the pipeline's own centroid (a callable, so that this module needs nothing of the
pipeline's); the root mean square of their offsets from the centroids of the window as it is, over the phases,
the LEDs and both axes, times :data:`RECODING_FACTOR`, is the standard deviation of a constant offset of each LED
centroid -- the systematic term ``centroid_px`` of :class:`uncertainty.overhead_errors.OverheadSystematics`, to
which it is added in quadrature.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from vision.block_coding import BlockCoding, blockiness, coding_quality, recodings

__all__ = ["RECODING_FACTOR", "centroid_coding"]

RECODING_FACTOR = 1.2
"""The centroid offsets' root mean square over the phases is multiplied by this margin (on 20 rendered pairs per
camera, seed 5, each LED's coded centroid against the same pair's uncoded one, over the re-coded RMS, had an RMS
of 0.80-0.96 at JPEG quality 90, 75, 50 and 30: unlike an edge's, an LED's blocks change about as much under a
second coding as under the first; docs/error-model.md, "JPEG-coded LED frames")."""

Centres = Callable[[np.ndarray, np.ndarray, tuple[int, int]], np.ndarray]
"""The pipeline's centroid of its kept clusters: ``(on, off, at)`` -> (n, 2) whole-image raw pixels, ``on`` and
``off`` a window of the processed region's grey frames whose top-left pixel is ``at`` (u, v) in that region."""


def centroid_coding(
    on: np.ndarray,
    off: np.ndarray,
    region: tuple[int, int, int, int],
    bbox: np.ndarray,
    margin_px: int,
    centres: Centres,
    measure: bool = True,
) -> BlockCoding:
    """The block coding of the grey ``on`` / ``off`` frames of the processed ``region`` (u0, v0, w, h of the whole
    image) at LED clusters of bounding boxes ``bbox`` (n, 4: u, v, w, h in the region's pixels), on a window of
    the clusters grown by ``margin_px`` (at least the centroid's filter reach, so that the window's centroids are
    the region's), its centroids measured by ``centres`` (module docstring); ``sigma_px`` (1,) the one standard
    deviation of every LED centroid's offset on each axis. A coded pair is not measured (no quality) where not
    ``measure``."""
    h, w = on.shape
    b = np.asarray(bbox, dtype=int).reshape(-1, 4)
    u_lo = max(int(b[:, 0].min()) - margin_px, 0)
    v_lo = max(int(b[:, 1].min()) - margin_px, 0)
    u_hi = min(int((b[:, 0] + b[:, 2]).max()) + margin_px, w)
    v_hi = min(int((b[:, 1] + b[:, 3]).max()) + margin_px, h)
    at = (u_lo, v_lo)
    win_on, win_off = on[v_lo:v_hi, u_lo:u_hi], off[v_lo:v_hi, u_lo:u_hi]
    origin = (region[0] + u_lo, region[1] + v_lo)
    window = (*origin, u_hi - u_lo, v_hi - v_lo)
    coding = BlockCoding(blockiness(win_on, window))
    quality = coding_quality(win_on, window) if coding.coded and measure else None
    if quality is None:
        return coding
    base = centres(win_on, win_off, at)
    pairs = zip(recodings(win_on, origin, quality), recodings(win_off, origin, quality), strict=True)
    shifts = np.stack([centres(on_k, off_k, at) - base for on_k, off_k in pairs])
    rms = np.sqrt(np.nanmean(shifts**2)) if np.isfinite(shifts).any() else np.nan
    return BlockCoding(coding.blockiness, quality, np.array([RECODING_FACTOR * rms]))
