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

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from vision.block_coding import BLOCK_PX, BLOCKY, PHASES, blockiness, coding_quality, recode

__all__ = ["RECODING_FACTOR", "CentroidCoding", "centroid_coding"]

RECODING_FACTOR = 1.2
"""The centroid offsets' root mean square over the phases is multiplied by this margin (on 20 rendered pairs per
camera, seed 5, each LED's coded centroid against the same pair's uncoded one, over the re-coded RMS, had an RMS
of 0.80-0.96 at JPEG quality 90, 75, 50 and 30: unlike an edge's, an LED's blocks change about as much under a
second coding as under the first; docs/error-model.md, "JPEG-coded LED frames")."""

Centres = Callable[[np.ndarray, np.ndarray, tuple[int, int]], np.ndarray]
"""The pipeline's centroid of its kept clusters: ``(on, off, at)`` -> (n, 2) whole-image raw pixels, ``on`` and
``off`` a window of the processed region's grey frames whose top-left pixel is ``at`` (u, v) in that region."""


@dataclass(frozen=True)
class CentroidCoding:
    """What block coding did to an overhead pair's LED centroids: the ON frame's ``blockiness`` about the LEDs; for
    a coded pair
    (``coded``) the estimated ``quality`` (None when not identified) and ``sigma_px``, the standard deviation of
    the coding's constant offset of each LED centroid (pixels, each axis; 0 for a pair not coded)."""

    blockiness: float
    quality: int | None = None
    sigma_px: float = 0.0

    @property
    def coded(self) -> bool:
        """The ON frame's blockiness is above :data:`vision.block_coding.BLOCKY`."""
        return self.blockiness > BLOCKY

    @property
    def covered(self) -> bool:
        """Not coded, or coded at an identified quality with its centroid offsets measured."""
        return not self.coded or (self.quality is not None and math.isfinite(self.sigma_px))


def centroid_coding(
    on: np.ndarray,
    off: np.ndarray,
    region: tuple[int, int, int, int],
    bbox: np.ndarray,
    margin_px: int,
    centres: Centres,
) -> CentroidCoding:
    """The block coding of the grey ``on`` / ``off`` frames of the processed ``region`` (u0, v0, w, h of the whole
    image) at LED clusters of bounding boxes ``bbox`` (n, 4: u, v, w, h in the region's pixels), on a window of
    the clusters grown by ``margin_px`` (at least the centroid's filter reach, so that the window's centroids are
    the region's), its centroids measured by ``centres`` (module docstring)."""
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
    coding = CentroidCoding(blockiness(win_on, window))
    if not coding.coded:
        return coding
    quality = coding_quality(win_on, window)
    if quality is None or min(win_on.shape) < 2 * BLOCK_PX:
        return CentroidCoding(coding.blockiness)
    base = centres(win_on, win_off, at)
    shifts = np.stack(
        [centres(recode(win_on, origin, quality, s), recode(win_off, origin, quality, s), at) - base for s in PHASES]
    )
    rms = float(np.sqrt(np.nanmean(shifts**2))) if np.isfinite(shifts).any() else math.nan
    return CentroidCoding(coding.blockiness, quality, RECODING_FACTOR * rms)
