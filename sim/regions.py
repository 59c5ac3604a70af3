"""Regions of a pinhole frame rendered with more samples per pixel, pasted over the frame (docs/renderer.md).

TinyRenderer does not anti-alias: a frame rendered k x k times finer and area-averaged places an edge on a
1/k-pixel grid. An edge that lies along a sampling row or column keeps the same sampling phase along its
whole length, so a line fitted to it inherits that error whole (up to 1/(2k) px): the vertical edges of a
landmark sheet seen by a level camera are such edges, at every pose. A region of interest (a sheet's
projected bounding box) is therefore rendered on a finer :class:`SampleLattice` and pasted over the frame
rendered at the camera's own supersample factor, in every layer (reflectance, emission, segmentation), so
the ground truth that reads the segmentation stays consistent.

The lattice of a region is a square grid of ``factor`` x ``factor`` samples per pixel turned by ``angle``
about the principal point (a camera roll, so non-square pixels are handled). With ``angle`` = 0 it is the
regular grid of :func:`sim.render.supersampled` and a region equals the crop of a whole frame rendered at
that factor. Turned by :data:`LATTICE_TURN` (10.1 deg), the samples that a sampling row or column of the
regular grid would line up are spread over every phase: along an axis-aligned edge the lattice meets the
edge at a phase that drifts from pixel to pixel, so the per-pixel errors of the box filter average out
along the edge instead of adding up. The turn's tangent, 1 / (4 + golden ratio), has the continued fraction
[0; 5, 1, 1, 1, ...], the worst approximable by ratios of small integers, so the drift has no short period
(turned by atan(1/2) = 26.6 deg, a rational slope, the sheets' edges come out 7 to 12 times farther off at
4 x 4, docs/renderer.md). The turned lattice is rendered as one rolled, finer pinhole view over the lattice
window that covers the region, and each sample is averaged into the output pixel it falls in (the box filter
on an irregular sample set).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from sim.render import Layers, RawImage, downsample, raw_layers, reflectance_of, render_pinhole, render_raw
from vision.pinhole import PinholeIntrinsics

__all__ = [
    "LATTICE_TURN",
    "REGION_MARGIN_PX",
    "RegionLayers",
    "SampleLattice",
    "nearest_samples",
    "paste_regions",
    "quad_region",
    "region_layers",
    "render_region",
    "render_with_regions",
]

REGION_MARGIN_PX = 3
"""Margin (output pixels) around a sheet's projected bounding box: the optical blur (sigma 0.5 px) and the
pipeline's scan lines reach about 2 px past the sheet edge."""

LATTICE_TURN = float(np.arctan(1.0 / (4.0 + (1.0 + np.sqrt(5.0)) / 2.0)))
"""Turn (rad) of the region lattices, atan(1 / (4 + golden ratio)) = 10.09 deg (module docstring)."""

Region = tuple[int, int, int, int]


def _roll(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


@dataclass(frozen=True)
class SampleLattice:
    """The sample positions of a pinhole view ``K`` sampled ``factor`` times finer, turned by ``angle`` (rad):
    sample (a, b) (integers) lies at image position p = origin + A [a, b] (output pixels, pixel centres at
    integers), A = (1 / factor) S R(angle) S^-1 with S = diag(fx, fy). ``origin`` is the first sample of the
    regular grid, ((0.5 / factor) - 0.5) on both axes, so ``angle`` = 0 gives :func:`sim.render.supersampled`'s
    samples."""

    K: PinholeIntrinsics
    factor: int
    angle: float = 0.0

    def __post_init__(self) -> None:
        if int(self.factor) != self.factor or self.factor < 1:
            raise ValueError(f"SampleLattice.factor must be an integer >= 1, got {self.factor!r}")

    @property
    def origin(self) -> np.ndarray:
        """Image position of sample (0, 0)."""
        return np.full(2, 0.5 / self.factor - 0.5)

    @property
    def matrix(self) -> np.ndarray:
        """A (2, 2): image displacement per lattice step along a (column 0) and b (column 1)."""
        S = np.diag([self.K.fx, self.K.fy])
        return S @ _roll(self.angle)[:2, :2] @ np.linalg.inv(S) / self.factor

    def window(self, region: Region) -> tuple[int, int, int, int]:
        """Lattice index window (a0, b0, na, nb) holding every sample inside ``region`` (u0, v0, w, h)."""
        u0, v0, w, h = region
        box = np.array(
            [[u0 - 0.5, v0 - 0.5], [u0 + w - 0.5, v0 - 0.5], [u0 + w - 0.5, v0 + h - 0.5], [u0 - 0.5, v0 + h - 0.5]]
        )
        ab = (box - self.origin) @ np.linalg.inv(self.matrix).T
        a0, b0 = np.floor(ab.min(axis=0)).astype(int)
        a1, b1 = np.ceil(ab.max(axis=0)).astype(int)
        return int(a0), int(b0), int(a1 - a0 + 1), int(b1 - b0 + 1)

    def view(self, R_wc: np.ndarray, window: tuple[int, int, int, int]) -> tuple[np.ndarray, PinholeIntrinsics]:
        """The rolled, finer pinhole view whose pixel (row i, col j) samples lattice point (a0 + j, b0 + i):
        camera rotation (world) and intrinsics."""
        a0, b0, na, nb = window
        K, k, R = self.K, self.factor, _roll(self.angle)
        # the normalised ray of p = origin + A q is R [S^-1 (origin - c) + S^-1 q / k]: in the rolled frame a
        # pinhole of focal k (fx, fy) whose principal point absorbs the origin's offset and the window start
        offset = R[:2, :2].T @ ((self.origin - np.array([K.cx, K.cy])) / np.array([K.fx, K.fy]))
        cx = -a0 - k * K.fx * offset[0]
        cy = -b0 - k * K.fy * offset[1]
        return np.asarray(R_wc, dtype=float) @ R, PinholeIntrinsics(na, nb, k * K.fx, k * K.fy, cx, cy)

    def nearest(self, points: np.ndarray, window: tuple[int, int, int, int]) -> tuple[np.ndarray, np.ndarray]:
        """(row, column) indices into a window of the sample nearest each image point (..., 2), clipped."""
        a0, b0, na, nb = window
        ab = np.rint((np.asarray(points, dtype=float) - self.origin) @ np.linalg.inv(self.matrix).T).astype(int)
        return np.clip(ab[..., 1] - b0, 0, nb - 1), np.clip(ab[..., 0] - a0, 0, na - 1)


@dataclass(frozen=True)
class RegionLayers:
    """The layers of one region (u0, v0, w, h): reflectance and emission (h, w[, 3]) and the segmentation at
    the frame's sample positions (h * seg_factor, w * seg_factor)."""

    region: Region
    reflectance: np.ndarray
    emission: np.ndarray
    seg: np.ndarray


def _box_filter(
    raw: RawImage,
    lattice: SampleLattice,
    window: tuple[int, int, int, int],
    region: Region,
    emitters: dict[int, float],
    grey: bool,
) -> tuple[np.ndarray, np.ndarray]:
    """Reflectance and emission (h, w[, 3]) of ``region``: the mean of the lattice samples (a raw render of
    ``window``) whose position falls in each pixel."""
    u0, v0, w, h = region
    a0, b0, na, nb = window
    A, o = lattice.matrix, lattice.origin
    a = np.arange(a0, a0 + na, dtype=float)[None, :]
    b = np.arange(b0, b0 + nb, dtype=float)[:, None]
    col = np.rint(o[0] + A[0, 0] * a + A[0, 1] * b).astype(np.int64) - u0
    row = np.rint(o[1] + A[1, 0] * a + A[1, 1] * b).astype(np.int64) - v0
    inside = ((col >= 0) & (col < w) & (row >= 0) & (row < h)).ravel()
    bins = (row * w + col).ravel()[inside]
    count = np.maximum(np.bincount(bins, minlength=w * h), 1)

    def mean(values: np.ndarray) -> np.ndarray:
        return np.bincount(bins, weights=values.ravel()[inside], minlength=w * h) / count

    rgb = np.stack([mean(raw.rgb[..., c]) for c in range(3)], axis=-1).reshape(h, w, 3)
    emission = np.zeros((h, w), dtype=np.float32)
    if emitters:
        per_sample = np.zeros(raw.seg.shape, dtype=np.float32)
        for seg_id, radiance in emitters.items():
            per_sample[raw.seg == seg_id] = radiance
        emission = mean(per_sample).reshape(h, w).astype(np.float32)
    if not grey:
        emission = np.repeat(emission[:, :, None], 3, axis=2)
    return reflectance_of(rgb, grey), emission


def render_region(
    client: int,
    K: PinholeIntrinsics,
    R_wc: np.ndarray,
    t_wc: np.ndarray,
    emitters: dict[int, float],
    region: Region,
    lattice: SampleLattice,
    *,
    seg_factor: int,
    grey: bool = False,
) -> RegionLayers:
    """Clean layers of ``region`` (u0, v0, w, h) of the pinhole view ``K`` sampled on ``lattice``: each output
    pixel is the mean of the lattice samples inside it; the segmentation is read at the positions of a
    ``seg_factor`` regular grid (the frame's) from the nearest lattice sample."""
    u0, v0, w, h = region
    window = lattice.window(region)
    R_h, K_h = lattice.view(R_wc, window)
    raw = render_raw(client, K_h, R_h, t_wc)
    k = lattice.factor
    if lattice.angle == 0.0:  # the regular grid: the window is the region's k x k blocks
        refl, emis = raw_layers(raw, emitters, grey)
        a0, b0 = window[:2]
        rows, cols = slice(v0 * k - b0, (v0 + h) * k - b0), slice(u0 * k - a0, (u0 + w) * k - a0)
        reflectance, emission = downsample(refl[rows, cols], k), downsample(emis[rows, cols], k)
    else:
        reflectance, emission = _box_filter(raw, lattice, window, region, emitters, grey)
    s = int(seg_factor)
    jj, ii = np.meshgrid(
        (np.arange(u0 * s, (u0 + w) * s) + 0.5) / s - 0.5, (np.arange(v0 * s, (v0 + h) * s) + 0.5) / s - 0.5
    )
    seg = raw.seg[lattice.nearest(np.stack([jj, ii], axis=-1), window)]
    return RegionLayers(region, reflectance, emission, seg)


def nearest_samples(n: int, fine: int, coarse: int) -> np.ndarray:
    """Indices (n * coarse,) of the samples of a ``fine`` regular grid nearest those of a ``coarse`` one, along
    one axis of ``n`` pixels (the segmentation of a finer region at the frame's sample positions)."""
    return np.floor((np.arange(n * coarse) + 0.5) * fine / coarse).astype(int)


def paste_regions(layers: Layers, regions: Sequence[RegionLayers], origin: tuple[int, int] = (0, 0)) -> Layers:
    """``layers`` with every region's layers pasted over it (in order); ``layers`` cover the image from the
    pixel ``origin`` (u, v) on (a region of interest), the regions are in whole-image pixels."""
    refl, emis, seg = layers.reflectance.copy(), layers.emission.copy(), layers.seg.copy()
    s = layers.supersample
    for r in regions:
        u0, v0, w, h = r.region
        u0, v0 = u0 - origin[0], v0 - origin[1]
        refl[v0 : v0 + h, u0 : u0 + w] = r.reflectance
        emis[v0 : v0 + h, u0 : u0 + w] = r.emission
        seg[v0 * s : (v0 + h) * s, u0 * s : (u0 + w) * s] = r.seg
    return Layers(refl, emis, seg, s)


def region_layers(layers: Layers, region: Region, seg_factor: int) -> RegionLayers:
    """The :class:`RegionLayers` of ``region`` from its own layers rendered at a finer regular factor (e.g. a
    fish-eye region of interest), the segmentation taken at the positions of a ``seg_factor`` grid."""
    _, _, w, h = region
    k = layers.supersample
    seg = layers.seg[np.ix_(nearest_samples(h, k, seg_factor), nearest_samples(w, k, seg_factor))]
    return RegionLayers(region, layers.reflectance, layers.emission, seg)


def quad_region(
    corners_cam: np.ndarray, K: PinholeIntrinsics, near: float, margin_px: int = REGION_MARGIN_PX
) -> Region | None:
    """The bounding box (u0, v0, w, h), grown by ``margin_px`` and clipped to the image, of a planar polygon
    with camera-frame vertices ``corners_cam`` (n, 3) cut at the plane z = ``near``; None when nothing of it
    is in front of the camera or inside the image."""
    q = np.asarray(corners_cam, dtype=float)
    kept = []
    for a, b in zip(q, np.roll(q, -1, axis=0), strict=True):
        if a[2] >= near:
            kept.append(a)
        if (a[2] >= near) != (b[2] >= near):
            kept.append(a + (near - a[2]) / (b[2] - a[2]) * (b - a))
    if not kept:
        return None
    uv = K.project(np.array(kept))
    lo = np.floor(uv.min(axis=0)).astype(int) - margin_px
    hi = np.ceil(uv.max(axis=0)).astype(int) + margin_px
    lo = np.maximum(lo, 0)
    hi = np.minimum(hi, np.array([K.width - 1, K.height - 1]))
    if np.any(hi < lo):
        return None
    return int(lo[0]), int(lo[1]), int(hi[0] - lo[0] + 1), int(hi[1] - lo[1] + 1)


def render_with_regions(
    client: int,
    K: PinholeIntrinsics,
    R_wc: np.ndarray,
    t_wc: np.ndarray,
    emitters: dict[int, float],
    *,
    supersample: int,
    regions: Sequence[Region] = (),
    region_supersample: int | None = None,
    turn: float = LATTICE_TURN,
    grey: bool = False,
) -> Layers:
    """:func:`sim.render.render_pinhole` at ``supersample``, with each of ``regions`` rendered on the lattice of
    ``region_supersample`` turned by ``turn`` (:data:`LATTICE_TURN`) and pasted over it (module docstring). No
    regions, or ``region_supersample`` <= ``supersample``, is the plain frame."""
    layers = render_pinhole(client, K, R_wc, t_wc, emitters, supersample=supersample, grey=grey)
    if not regions or region_supersample is None or region_supersample <= supersample:
        return layers
    lattice = SampleLattice(K, int(region_supersample), float(turn))
    return paste_regions(
        layers,
        [
            render_region(client, K, R_wc, t_wc, emitters, r, lattice, seg_factor=supersample, grey=grey)
            for r in regions
        ],
    )
