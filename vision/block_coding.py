"""Block coding (JPEG) of an image: whether it was block-coded, at what quality, and the same image coded again on
shifted block grids, from which a pipeline measures how far the coding may have moved what it locates.

Transform coding quantises each 8 x 8 block of the image on its own (:data:`BLOCK_PX`, aligned with the image's
origin in a JPEG file). A feature whose position is found from a few blocks -- a straight edge that keeps one
phase to the block grid along its length, an LED blob a few pixels across -- is moved by an offset the coding
drew once for the frame, which neither the residuals of a fit nor the per-frame noise show.

- **Was it coded?** (:func:`blockiness`) The fraction of equal neighbouring pixels inside the blocks less that
  across their borders: coding smooths the sensor's noise inside a block and leaves steps at its borders.
- **At what quality?** (:func:`coding_quality`) An image coded at quality ``Q0`` and coded again at ``Q0``, on
  the same block grid, comes back nearly unchanged: its block transforms already sit on that quality's
  quantisation steps. Coded again at a coarser quality it changes by much more (a "JPEG ghost", Farid, *Exposing
  digital forgeries from JPEG ghosts*, IEEE TIFS 2009). The estimate is the lowest quality of
  :data:`QUALITIES` at which the re-coded image changes by less than :data:`GHOST_RATIO` of what it changes at
  :data:`GHOST_BACK` qualities below and by less than :data:`GHOST_RISE` of the change as many above; a quality
  plateau (tables equal after rounding) gives its first quality, a table between the standard ones the next one
  below: the estimate errs coarse, which overstates the coding's offsets, never the other way.
- **How far may it have moved a feature?** The offsets the coding brings depend on the feature's phase to the
  block grid, which the frame's own coding drew once. The image coded again at the estimated quality with the
  grid shifted by each of :data:`PHASES` (:func:`recode`), and the feature measured again on each, samples the
  offsets over the phases; a second coding may move a feature less than the first (which has already taken out
  what the quantisation takes), so each pipeline scales their root mean square by a factor measured against the
  uncoded frames (:mod:`vision.landmark.coding`, :mod:`vision.overhead.coding`).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import cv2
import numpy as np

__all__ = [
    "BLOCKY",
    "BLOCK_PX",
    "GHOST_BACK",
    "GHOST_RATIO",
    "GHOST_RISE",
    "HARMONICS",
    "HARMONIC_FLOOR",
    "HARMONIC_SLACK",
    "PHASES",
    "QUALITIES",
    "BlockCoding",
    "blockiness",
    "coding_quality",
    "recode",
    "recodings",
]

BLOCK_PX = 8
"""The block size of JPEG-like transform coding (8 x 8 pixels; in a JPEG file aligned with the image's origin)."""

BLOCKY = 0.06
"""A ROI whose :func:`blockiness` exceeds this was block-coded (measured on 30 landmark ROIs at 0.8-3 m: sensor
frames -0.028 to 0.018, blurred by 1 px up to 0.047; JPEG quality 90 0.107-0.204, 75 0.285-0.414, 50 0.234-0.345,
30 0.207-0.306)."""

QUALITIES = range(10, 101)
"""The JPEG qualities (IJG scale) :func:`coding_quality` tries, coarsest first; it tells 13-97 (the rule below
needs the change :data:`GHOST_BACK` qualities either side)."""

GHOST_BACK = 3
GHOST_RATIO = 0.7
GHOST_RISE = 0.85
""":func:`coding_quality`'s rule: the first quality whose re-coding changes the image by less than
``GHOST_RATIO`` times the change ``GHOST_BACK`` qualities below AND less than ``GHOST_RISE`` times the change as
many above: a dip, not the steep decline of the change at low qualities nor its smooth decline at high ones for a
coding finer than JPEG's (a uniform quantisation step of 24 on every coefficient declines to 0.48 grey levels at
86 and 0.34 at 89, and has no dip). On 100 rendered views (seed 7) coded at 92, 75, 50, 40 and 30, the estimate
of the fixes is the coded quality or one below at 96-100 % of them and at most 6 below at the rest (a coarser
estimate overstates the coding's offsets)."""

HARMONICS = (3, 2)
HARMONIC_SLACK = 1.5
HARMONIC_FLOOR = 0.05
""":func:`coding_quality` takes the coarser of a ghost and its harmonic (tables ``k`` times as coarse, ``k`` of
``HARMONICS``) where re-coding at the harmonic changes the image by at most ``HARMONIC_SLACK`` times as much plus
``HARMONIC_FLOOR`` grey levels: a coarser table than the one the image was coded with changes it by much more."""

GHOST_WINDOW_PX = 128
""":func:`coding_quality` compares the re-coded image over at most this many pixels square about the ROI's
centre (the sheet and its frame: content whose blocks the quantisation changes)."""

PHASES = tuple((k, (3 * k + 5) % BLOCK_PX) for k in range(BLOCK_PX)) + tuple(
    (k, (5 * k + 2) % BLOCK_PX) for k in range(BLOCK_PX)
)
"""The 16 shifts (along, down; pixels) of the block grid at which a pipeline codes its image again:
every column phase and every row phase twice, never the frame's own (0, 0)."""


def blockiness(grey: np.ndarray, roi: tuple[int, int, int, int]) -> float:
    """How much the ROI's grey image ``grey`` (of the window ``roi`` of the whole image) looks block-coded: the
    fraction of neighbouring pixel pairs with equal grey levels inside the image's :data:`BLOCK_PX` blocks less
    that across the blocks' borders, along rows and columns. Transform coding quantises each block on its own:
    it smooths the sensor's noise inside a block, so equal neighbours become common there, and leaves steps at
    the borders; a frame straight from the sensor has the same fraction at every phase (~0, within +-0.02 over a
    landmark's ROI). NaN for a ROI without a border pair."""
    g = np.asarray(grey, dtype=np.int16)
    inside, border = [], []
    for a, off in ((g, roi[0]), (g.T, roi[1])):
        equal = np.diff(a, axis=1) == 0  # pair (j, j + 1): across a border where off + j + 1 is a multiple
        at_border = (off + np.arange(equal.shape[1]) + 1) % BLOCK_PX == 0
        inside.append(equal[:, ~at_border].ravel())
        border.append(equal[:, at_border].ravel())
    b, i = np.concatenate(border), np.concatenate(inside)
    return float(i.mean() - b.mean()) if b.size and i.size else math.nan


def recode(image: np.ndarray, origin: tuple[int, int], quality: int, shift: tuple[int, int] = (0, 0)) -> np.ndarray:
    """The grey image of ``image`` (h, w) grey or (h, w, 3) RGB, whose pixel (0, 0) is the whole image's pixel
    ``origin`` (u, v), coded at JPEG ``quality`` on the image's block grid shifted by ``shift`` (along, down)
    pixels and decoded (the borders padded by replication to whole blocks, then cut off again). A colour image is
    coded in colour, as a camera codes it (OpenCV's YCbCr with its chroma subsampled 2 x 2), and turned grey after
    decoding, as the detector turns it: its grey levels then carry the colour conversions' rounding as the
    frame's do."""
    h, w = image.shape[:2]
    px, py = (origin[0] + shift[0]) % BLOCK_PX, (origin[1] + shift[1]) % BLOCK_PX
    colour = image.ndim == 3
    src = cv2.cvtColor(np.ascontiguousarray(image), cv2.COLOR_RGB2BGR) if colour else np.ascontiguousarray(image)
    padded = cv2.copyMakeBorder(src, py, -(h + py) % BLOCK_PX, px, -(w + px) % BLOCK_PX, cv2.BORDER_REPLICATE)
    ok, buf = cv2.imencode(".jpg", padded, [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    decoded = cv2.imdecode(buf, cv2.IMREAD_COLOR if colour else cv2.IMREAD_GRAYSCALE) if ok else None
    if decoded is None:
        raise RuntimeError(f"OpenCV could not JPEG-code a {padded.shape} image")
    decoded = decoded[py : py + h, px : px + w]
    return cv2.cvtColor(decoded, cv2.COLOR_BGR2GRAY) if colour else decoded


def recodings(image: np.ndarray, origin: tuple[int, int], quality: int) -> np.ndarray:
    """(P, h, w) uint8 grey: ``image`` (of :func:`recode`) coded again at ``quality`` on the block grid shifted by
    each of :data:`PHASES`."""
    return np.stack([recode(image, origin, quality, shift) for shift in PHASES])


@dataclass(frozen=True)
class BlockCoding:
    """What block coding did to what a pipeline located: the ``blockiness`` of the image about it; for a coded one
    (``coded``) the estimated ``quality`` (None when not identified) and ``sigma_px``, the standard deviation of the
    coding's offset of each located feature (pixels; NaN where it could not be measured, 0 where not coded)."""

    blockiness: float
    quality: int | None = None
    sigma_px: np.ndarray = field(default_factory=lambda: np.zeros(1))

    @property
    def coded(self) -> bool:
        """The :func:`blockiness` is above :data:`BLOCKY`."""
        return self.blockiness > BLOCKY

    @property
    def covered(self) -> bool:
        """Not coded, or coded at an identified quality with every offset measured."""
        return not self.coded or (self.quality is not None and bool(np.all(np.isfinite(self.sigma_px))))


def coding_quality(image: np.ndarray, roi: tuple[int, int, int, int]) -> int | None:
    """The JPEG quality the ROI's ``image`` (uint8 grey or RGB, of the window ``roi`` of the whole image) was coded
    at, by its ghost (module docstring), or None when no quality of :data:`QUALITIES` re-codes it nearly unchanged
    (a quantisation unlike JPEG's, or an image too flat to tell)."""
    h, w = image.shape[:2]
    n = GHOST_WINDOW_PX
    v0, u0 = max((h - n) // 2, 0), max((w - n) // 2, 0)
    window = np.asarray(image[v0 : v0 + n, u0 : u0 + n], dtype=np.uint8)
    if min(window.shape[:2]) < 3 * BLOCK_PX:
        return None
    grey = (cv2.cvtColor(window, cv2.COLOR_RGB2GRAY) if window.ndim == 3 else window).astype(float)
    inner = (slice(BLOCK_PX, -BLOCK_PX), slice(BLOCK_PX, -BLOCK_PX))  # clear of the padded border blocks
    origin = (roi[0] + u0, roi[1] + v0)
    change: dict[int, float] = {}

    def changed(q: int) -> float:
        if q not in change:
            d = recode(window, origin, q) - grey
            change[q] = float(np.sqrt(np.mean(d[inner] ** 2)))
        return change[q]

    for q in QUALITIES:
        if q - GHOST_BACK < QUALITIES.start or changed(q) >= GHOST_RATIO * changed(q - GHOST_BACK):
            continue
        if q + GHOST_BACK in QUALITIES and changed(q) < GHOST_RISE * changed(q + GHOST_BACK):
            return _fundamental(q, changed)
    return None


def _table_scale(quality: float) -> float:
    """The IJG scale of the standard quantisation tables at ``quality`` (1 at 50; 50 / Q below, 2 - Q / 50 above)."""
    return 50.0 / quality if quality < 50 else 2.0 - quality / 50.0


def _quality_at(scale: float) -> int:
    """The quality whose tables have the IJG ``scale`` (the inverse of :func:`_table_scale`), rounded."""
    return round(50.0 / scale if scale > 1.0 else 100.0 - 50.0 * scale)


def _fundamental(quality: int, changed: Callable[[int], float]) -> int:
    """``quality``, a ghost found by :func:`coding_quality`, or the coarser quality whose tables are
    :data:`HARMONICS` times as coarse where that one re-codes the image about as unchanged: an image coded at 50
    sits on the steps of 75's tables too, which are half as large, and where the colour conversions' rounding makes
    the dip at 50 shallow the scan may find 75 first (2 of 100 rendered views coded at 50, seed 8)."""
    for k in HARMONICS:
        coarser = _quality_at(k * _table_scale(quality))
        near = [q for q in (coarser - 1, coarser, coarser + 1) if q in QUALITIES]
        if near:
            best = min(near, key=changed)
            if changed(best) <= HARMONIC_SLACK * changed(quality) + HARMONIC_FLOOR:
                return best
    return quality
