"""Block coding (JPEG) of a landmark's frame: how far the coding may have moved each edge of the sheet's frame.

An edge that keeps one phase to the block grid along its length -- every vertical or horizontal edge, every edge
of a frontal view -- falls on blocks with the same content, which the coding changes alike: the whole line moves
by one offset, which the line fit's residuals do not show and the per-frame noise does not cover (measured at JPEG
quality 30 on a frontal view 2.8 m away: 23 cm and 4.7 deg off in 6 of 6 frames).

:func:`frame_coding`: the ROI's :func:`vision.block_coding.blockiness` and, for a coded one, its quality
(:func:`vision.block_coding.coding_quality`, the ROI coded again in colour, as the camera coded it, and compared
in grey); the ROI coded again at that quality with the grid shifted by each of
:data:`vision.block_coding.PHASES`, and the frame's lines found again through the detector's last two passes
(:func:`vision.landmark.resense.refound_offsets`); their root mean square about zero, per side, times
:data:`RECODING_FACTOR`, is the standard deviation of the unknown offset the frame carries, fixed at a pose (it
joins the systematic edge offsets of ``cov_sys``).
"""

from __future__ import annotations

import numpy as np

from vision.block_coding import PHASES, BlockCoding, blockiness, coding_quality, recodings
from vision.landmark.config import LandmarkPipelineConfig
from vision.landmark.resense import refound_offsets
from vision.landmark.scan import FrameFit

__all__ = ["RECODING_FACTOR", "frame_coding"]

RECODING_FACTOR = 1.5
"""The coding offsets' root mean square over the phases is multiplied by this: coding an image a second time moves
its edges less than the first coding did, since the first has already taken out what the quantisation takes
(measured on 100 rendered views at 0.8-3 m, seed 7: each side's coded line against the same frame's uncoded one,
over the re-coded RMS, had an RMS of 1.14, 1.29, 1.11, 1.14 and 1.11 at JPEG quality 92, 75, 50, 40 and 30,
720-800 sides each; docs/error-model.md, "A frame blurrier than the calibration's, or JPEG-coded")."""


def frame_coding(
    crop: np.ndarray,
    grey: np.ndarray,
    roi: tuple[int, int, int, int],
    frames: tuple[FrameFit, FrameFit],
    config: LandmarkPipelineConfig,
    measure: bool = True,
) -> BlockCoding:
    """The block coding of the ROI ``crop`` (uint8 RGB or grey, of the window ``roi``) whose grey image ``grey``
    the inner and outer ``frames`` were found in (module docstring): its blockiness; if coded (and ``measure``:
    the edges were found on ``grey``), the quality and, per sheet edge (inner 0-3, outer 4-7, image order; 0 for a
    frame not found, NaN for a side found again in fewer than half the phases), the root mean square over the
    phases of the side's line offset in the ROI coded again at that quality on the shifted grid, times
    :data:`RECODING_FACTOR`."""
    sigma = np.zeros(8)  # per sheet edge: inner 0-3, outer 4-7 (image order); 0 for a frame not found
    coding = BlockCoding(blockiness(grey, roi), None, sigma)
    quality = coding_quality(crop, roi) if coding.coded and measure else None
    if quality is None:
        return coding
    images = recodings(crop, (roi[0], roi[1]), quality).astype(np.float32)
    for frame, base in zip(frames, (0, 4), strict=True):
        if frame.corners is None or frame.edges is None:
            continue
        offset = refound_offsets(images, roi, frame, config)
        seen = np.isfinite(offset)
        n_seen = seen.sum(axis=0)
        rms = np.sqrt(np.where(seen, offset**2, 0.0).sum(axis=0) / np.maximum(n_seen, 1))
        sigma[base : base + 4] = np.where(n_seen >= len(PHASES) // 2, RECODING_FACTOR * rms, np.nan)
    return BlockCoding(coding.blockiness, quality, sigma)
