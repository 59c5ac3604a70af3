"""The block-coding checks of the pipelines (:mod:`vision.block_coding`) on images made here: whether an
image was block-coded, the JPEG quality read from its ghost, and a coding unlike JPEG's given no quality. On
rendered frames: tests/test_landmark_sharpness.py."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from vision.block_coding import BLOCK_PX, BLOCKY, blockiness, coding_quality


def _scene(size: int = 200) -> np.ndarray:
    """An RGB image with steps, a disc, a slow shading and sensor noise (uint8)."""
    rng = np.random.default_rng(3)
    x = np.linspace(0.0, 1.0, size)
    disc = (x[:, None] - 0.5) ** 2 + (x[None, :] - 0.6) ** 2 < 0.05
    grey = 60.0 + 120.0 * (x[None, :] > 0.4) + 40.0 * np.sin(6.0 * x[:, None]) + 50.0 * disc
    rgb = np.stack([grey, 0.8 * grey + 20.0, 0.5 * grey + 40.0 * (x[None, :] > 0.7)], axis=-1)
    return np.clip(rgb + rng.normal(0.0, 3.0, rgb.shape), 0, 255).astype(np.uint8)


def _jpeg(image: np.ndarray, quality: int) -> np.ndarray:
    """``image`` (RGB or grey) coded at JPEG ``quality`` and decoded."""
    if image.ndim == 2:
        return cv2.imdecode(cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, quality])[1], 0)
    buf = cv2.imencode(".jpg", cv2.cvtColor(image, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, quality])[1]
    return cv2.cvtColor(cv2.imdecode(buf, cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)


def test_blockiness_tells_a_coded_image_from_a_sensed_one() -> None:
    """A noisy image straight from a sensor has as many equal neighbours across the 8 x 8 block borders as inside
    them; coded at JPEG quality 75 or 30 it has many more inside (above :data:`BLOCKY`), whatever the ROI's
    offset in the image."""
    image = cv2.cvtColor(_scene(160), cv2.COLOR_RGB2GRAY)
    for roi in ((0, 0, 160, 160), (13, 5, 120, 90)):
        u0, v0, w, h = roi
        assert abs(blockiness(image[v0 : v0 + h, u0 : u0 + w], roi)) < BLOCKY / 2
        for quality in (75, 30):
            coded = _jpeg(image, quality)[v0 : v0 + h, u0 : u0 + w]
            assert blockiness(coded, roi) > BLOCKY, (roi, quality)


@pytest.mark.parametrize("colour", [True, False])
@pytest.mark.parametrize("quality", [20, 30, 50, 75, 92])
def test_the_quality_is_read_from_the_ghost(colour: bool, quality: int) -> None:
    """The quality a colour or grey image was coded at is estimated as that quality or at most 3 below (tables
    equal after rounding form plateaus; coarser errs safe), from a ROI at the image's origin or off the block
    grid."""
    image = _scene() if colour else cv2.cvtColor(_scene(), cv2.COLOR_RGB2GRAY)
    coded = _jpeg(image, quality)
    for roi in ((0, 0, 200, 200), (13, 5, 150, 120)):
        u0, v0, w, h = roi
        estimate = coding_quality(coded[v0 : v0 + h, u0 : u0 + w], roi)
        assert estimate is not None and quality - 3 <= estimate <= quality, (roi, estimate)


def test_a_coding_unlike_jpegs_gets_no_quality() -> None:
    """A block coding with one quantisation step (24) for every transform coefficient is block-coded but has no
    JPEG quality: none is estimated (the detector then refuses the frame as "compressed")."""
    grey = cv2.cvtColor(_scene(), cv2.COLOR_RGB2GRAY).astype(np.float32)
    out = grey.copy()
    for i in range(0, grey.shape[0], BLOCK_PX):
        for j in range(0, grey.shape[1], BLOCK_PX):
            block = cv2.dct(grey[i : i + BLOCK_PX, j : j + BLOCK_PX] - 128.0)
            out[i : i + BLOCK_PX, j : j + BLOCK_PX] = cv2.idct(np.round(block / 24.0) * 24.0) + 128.0
    coded = np.clip(np.round(out), 0, 255).astype(np.uint8)
    roi = (0, 0, *coded.shape[::-1])
    assert blockiness(coded, roi) > BLOCKY
    assert coding_quality(coded, roi) is None


def test_a_flat_or_tiny_roi_gets_no_quality() -> None:
    """A ROI smaller than three blocks, or without content, gets no quality."""
    assert coding_quality(np.full((16, 200), 128, np.uint8), (0, 0, 200, 16)) is None
    assert coding_quality(np.full((64, 64), 128, np.uint8), (0, 0, 64, 64)) is None
