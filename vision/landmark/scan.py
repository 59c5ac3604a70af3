"""Step 2 of the landmark pipeline, its numerical core: scan lines across the sides of a quadrilateral, the
sub-pixel edge on each (the centroid of the grey-level differences of the sought sign), and robust straight lines
through them (paper 2.2: "the internal edges of the landmark frame are searched by computing gradient maxima.
Straight lines are fitted to those maxima"). :mod:`vision.landmark.detect` lays the quadrilaterals and chains
the passes; :mod:`vision.landmark.resense` lays them again on re-sensed images, several images at once.

Pixel convention (OpenCV, docs/conventions.md): u right, v down, pixel centres at integer (u, v).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from vision.landmark.config import DEFAULT_CONFIG, LandmarkPipelineConfig

__all__ = [
    "NEXT",
    "FrameEdges",
    "FrameFit",
    "ScanLines",
    "bilinear",
    "corners_from_lines",
    "edge_positions",
    "fit_lines",
    "scan_lines",
    "scan_sides",
]

NEXT = np.array([1, 2, 3, 0])
"""Index of the next corner (and side) of a quadrilateral TL, TR, BR, BL: side k runs from corner k to k + 1."""
PREV = np.array([3, 0, 1, 2])
"""Index of the previous corner (and side): corner k is where side k - 1 meets side k."""


@dataclass(frozen=True)
class FrameEdges:
    """Edge points of the four inner-frame sides found on scan lines (step 2, first half).

    Attributes:
        points: (N, 2) sub-pixel edge points (image pixels) of all sides.
        side: (N,) side of each point: 0 top (TL->TR), 1 right (TR->BR), 2 bottom (BR->BL), 3 left (BL->TL).
        strength: (N,) the gradient maxima (grey levels per pixel) at those points.
        n_scanned: scan lines per side.
        quad: (4, 2) the quadrilateral the scan lines were laid across (image pixels).
        window_px: per side, the half-width of the centroid window used (pixels).
        polarity: the sign of the outward grey-level change sought (-1 inner edges, +1 outer).
        search_px: per side, how far the scan lines reached inwards and outwards (pixels): with ``quad``,
            ``window_px`` and ``polarity``, what lays the same scan lines again (:func:`scan_lines`).
    """

    points: np.ndarray
    side: np.ndarray
    strength: np.ndarray
    n_scanned: tuple[int, ...]
    quad: np.ndarray
    window_px: tuple[float, ...]
    polarity: float
    search_px: tuple[tuple[float, ...], tuple[float, ...]]

    @property
    def counts(self) -> tuple[int, ...]:
        """Edge points per side."""
        return tuple(int(v) for v in np.bincount(self.side, minlength=4))

    def by_side(self) -> tuple[np.ndarray, ...]:
        """The points as four (n_k, 2) arrays, sides top, right, bottom, left."""
        return tuple(self.points[self.side == k] for k in range(4))


def bilinear(image: np.ndarray, u: np.ndarray, v: np.ndarray, index: np.ndarray | None = None) -> np.ndarray:
    """Bilinear samples (float64, the shape of ``u``) of a 2-D image at pixel positions (``u``, ``v``), pixel
    centres at integers, positions outside the image clamped to its border; of a stack of images (D, h, w) at
    once, (D, *u.shape), or with ``index`` (broadcast with ``u``) each position in its own image of the stack,
    the shape of ``u``.

    The weights are exact: ``cv2.remap`` quantises them to 1/32 pixel, which moves a sampled edge by up to
    1/64 px with the sub-pixel phase of the scan line -- measured +-0.03 px on the fitted sides of an ideal
    blurred frame, a bias that changes from one robot pose to the next."""
    img = np.asarray(image)
    h, w = img.shape[-2:]
    uu = np.clip(np.asarray(u, dtype=np.float64), 0.0, w - 1.0)
    vv = np.clip(np.asarray(v, dtype=np.float64), 0.0, h - 1.0)
    u0 = np.minimum(np.floor(uu).astype(np.intp), max(w - 2, 0))
    v0 = np.minimum(np.floor(vv).astype(np.intp), max(h - 2, 0))
    fu, fv = uu - u0, vv - v0
    u1, v1 = np.minimum(u0 + 1, w - 1), np.minimum(v0 + 1, h - 1)
    at = (lambda r, c: img[..., r, c]) if index is None else (lambda r, c: img[index, r, c])
    top = (1.0 - fu) * at(v0, u0) + fu * at(v0, u1)
    bottom = (1.0 - fu) * at(v1, u0) + fu * at(v1, u1)
    return (1.0 - fv) * top + fv * bottom


@dataclass(frozen=True)
class ScanLines:
    """The scan lines of one frame's four sides (:func:`scan_lines`): ``base`` (N, 2) where each crosses its
    side's quadrilateral edge (ROI pixels), ``normal`` (N, 2) its outward direction, ``s`` (S,) the sample
    offsets along it (pixels), ``side`` (N,) its side (0-3, or ``4 d + side`` for image ``d`` of a stack),
    ``lo`` / ``hi`` (N,) the admissible sample range, ``window`` (N,) the centroid window's
    half-width (pixels), ``n_sides`` the labels in use, ``n_scanned`` the lines per label, ``offset`` the ROI's
    top-left pixel and ``image`` (N,) which image of a stack each line samples (None: one image)."""

    base: np.ndarray
    normal: np.ndarray
    s: np.ndarray
    side: np.ndarray
    lo: np.ndarray
    hi: np.ndarray
    window: np.ndarray
    n_sides: int
    n_scanned: tuple[int, ...]
    offset: np.ndarray
    image: np.ndarray | None = None

    def profiles(self, image: np.ndarray) -> np.ndarray:
        """(N, S) float32 grey levels along the scan lines (:func:`bilinear`) of ``image``: the (h, w) ROI, or
        with :attr:`image` set the (D, h, w) stack whose image each line samples."""
        mapx = self.base[:, 0:1] + self.s[None, :] * self.normal[:, 0:1]
        mapy = self.base[:, 1:2] + self.s[None, :] * self.normal[:, 1:2]
        index = None if self.image is None else self.image[:, None]
        return bilinear(image, mapx, mapy, index).astype(np.float32)


def scan_lines(
    q: np.ndarray,
    roi: tuple[int, int, int, int],
    r_in: np.ndarray,
    r_out: np.ndarray,
    config: LandmarkPipelineConfig,
    window: np.ndarray,
) -> ScanLines | None:
    """Scan lines across the sides of the quadrilateral ``q`` (4, 2) (image pixels) of the ROI ``roi``, ``r_in`` /
    ``r_out`` (4,) pixels inwards / outwards, with centroid windows of half-width ``window`` (4,) pixels
    (:func:`inner_frame_edges` explains them); None when a side is shorter than 2 px. With ``q`` (D, 4, 2), one
    quadrilateral per image of a (D, h, w) stack, all at once: image ``d``'s sides labelled ``4 d + side``
    (:attr:`ScanLines.image` ``d``), none for a quadrilateral that is not finite or has a side shorter than
    2 px; None when no quadrilateral has lines."""
    offset = np.array([roi[0], roi[1]], dtype=float)
    quads = np.asarray(q, dtype=float)
    a = quads.reshape(-1, 4, 2) - offset
    d = a[:, NEXT] - a
    length = np.sqrt((d * d).sum(axis=-1))  # (D, 4)
    usable = np.all(np.isfinite(length) & (length >= 2.0), axis=1)
    if not usable.any():
        return None
    length = np.where(usable[:, None], length, 2.0)
    t_hat = np.nan_to_num(d / length[..., None])
    normal = np.stack([t_hat[..., 1], -t_hat[..., 0]], axis=-1)  # outward for a clockwise (on screen) quad
    h = config.sample_step_px
    n_in = np.ceil(r_in / h).astype(int) + 1  # one extra sample each way for the derivative
    n_out = np.ceil(r_out / h).astype(int) + 1
    w_c = max(1, math.ceil(float(np.max(window)) / h))  # centroid window (samples)
    n_in_max, n_out_max = int(n_in.max()) + w_c, int(n_out.max()) + w_c  # room for the window at the ends
    s = np.arange(-n_in_max, n_out_max + 1, dtype=np.float32) * np.float32(h)  # (S,) outward offsets
    t0, t1 = config.scan_t_range
    n_lines = np.clip(
        (length * (t1 - t0) / config.scan_spacing_px).astype(int) + 1, config.min_scan_lines, config.max_scan_lines
    )
    n_lines = np.where(usable[:, None], n_lines, 0).ravel()  # per label 4 d + side
    label = np.repeat(np.arange(n_lines.size), n_lines)
    first = np.concatenate([[0], np.cumsum(n_lines)[:-1]])
    frac = t0 + (t1 - t0) * ((np.arange(label.size) - first[label]) + 0.5) / n_lines[label]
    side = label % 4
    return ScanLines(
        (a.reshape(-1, 2)[label] + frac[:, None] * d.reshape(-1, 2)[label]).astype(np.float32),
        normal.reshape(-1, 2)[label].astype(np.float32),
        s,
        label,
        n_in_max - n_in[side] + 1,  # per-line admissible window [-r_in, r_out]
        n_in_max + n_out[side] - 1,
        np.asarray(window, dtype=float)[side],
        n_lines.size,
        tuple(int(n) for n in n_lines),
        offset,
        None if quads.ndim == 2 else label // 4,
    )


def corners_from_lines(lines: np.ndarray) -> np.ndarray:
    """Step 2c (paper 2.2: "their crossections determine the picture-location of potential frame-corners
    with subpixel accuracy"): corners TL, TR, BR, BL (..., 4, 2) of the lines top, right, bottom, left
    (..., 4, 3) ([a, b, c], a u + b v = c): corner k is where side k - 1 meets side k. NaN where two lines are
    parallel."""
    L = np.asarray(lines, dtype=float)
    a1, b1, c1 = L[..., PREV, 0], L[..., PREV, 1], L[..., PREV, 2]  # (left, top), (top, right), ...
    a2, b2, c2 = L[..., 0], L[..., 1], L[..., 2]
    det = a1 * b2 - a2 * b1  # Cramer's rule
    ok = np.abs(det) > 1e-12
    den = np.where(ok, det, 1.0)
    out = np.stack([(c1 * b2 - c2 * b1) / den, (a1 * c2 - a2 * c1) / den], axis=-1)
    out[~ok] = np.nan
    return out


def edge_positions(
    prof: np.ndarray, lines: ScanLines, polarity: float, config: LandmarkPipelineConfig
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The edge on each scan line of ``lines`` from its grey-level profile ``prof`` (N, S): the maximum of the
    outward change of grey level of sign ``polarity`` (-1: a decrease, +1: an increase) at sub-pixel precision
    (:func:`inner_frame_edges` explains the steps). Returns (points (N, 2) image pixels, found (N,) bool,
    gradient maxima (N,) grey levels per pixel)."""
    h = config.sample_step_px
    s = lines.s
    diff = (prof[:, 1:] - prof[:, :-1]) * np.float32(polarity)  # outward change of the sought sign
    grad = np.empty_like(prof)
    grad[:, 0] = grad[:, -1] = -np.inf
    grad[:, 1:-1] = (diff[:, :-1] + diff[:, 1:]) * np.float32(0.5 / h)  # central difference, levels / px
    idx = np.arange(s.size)[None, :]
    g = np.where((idx >= lines.lo[:, None]) & (idx <= lines.hi[:, None]), grad, -np.inf)
    k = np.argmax(g, axis=1)
    rows = np.arange(prof.shape[0])
    peak = g[rows, k]
    ok = (k > lines.lo) & (k < lines.hi) & (peak >= config.min_edge_strength)
    if config.subpixel == "parabola":
        kk = np.clip(k, 1, s.size - 2)
        gm, g0, gp = grad[rows, kk - 1], grad[rows, kk], grad[rows, kk + 1]
        den = gm - 2.0 * g0 + gp
        off = np.where(den < 0.0, 0.5 * (gm - gp) / np.where(den < 0.0, den, -1.0), 0.0)
        pos = s[kk] + np.clip(off, -0.5, 0.5) * h
    else:
        pos, found = _recentred_centroid(diff, s, s[k], lines.window, config.centroid_iterations)
        ok &= found
    # drop maxima much weaker than their side's mean (a stray edge, a shadow)
    cnt = np.bincount(lines.side, weights=ok, minlength=lines.n_sides)
    mean = np.bincount(lines.side, weights=np.where(ok, peak, 0.0), minlength=lines.n_sides) / np.maximum(cnt, 1)
    ok &= peak >= config.rel_edge_strength * mean[lines.side]
    pts = lines.base + pos[:, None] * lines.normal + lines.offset.astype(np.float32)
    return pts.astype(float), ok, peak.astype(float)


def scan_sides(
    grey: np.ndarray,
    roi: tuple[int, int, int, int],
    q: np.ndarray,
    r_in: np.ndarray,
    r_out: np.ndarray,
    polarity: float,
    config: LandmarkPipelineConfig,
    window: np.ndarray,
) -> FrameEdges | None:
    """The edge points on scan lines across the sides of the quadrilateral ``q`` (:func:`scan_lines`,
    :func:`edge_positions`)."""
    lines = scan_lines(q, roi, r_in, r_out, config, window)
    if lines is None:
        return None
    pts, ok, peak = edge_positions(lines.profiles(grey), lines, polarity, config)
    return FrameEdges(
        pts[ok],
        lines.side[ok],
        peak[ok],
        lines.n_scanned,
        q,
        tuple(float(w) for w in np.broadcast_to(window, (4,))),
        polarity,
        (tuple(float(v) for v in r_in), tuple(float(v) for v in r_out)),
    )


def _recentred_centroid(
    diff: np.ndarray, s: np.ndarray, start: np.ndarray, half: np.ndarray, iterations: int
) -> tuple[np.ndarray, np.ndarray]:
    """Sub-pixel edge positions along scan lines: the centroid of the positive differences ``diff`` (N, S-1)
    of profiles sampled at offsets ``s`` (S,), in a window of half-width ``half`` (N,) that is centred on the
    estimate itself (``iterations`` rounds from ``start`` (N,)).

    Each difference is the density of the edge over its sample interval [s_j, s_j + h]; the window takes the
    part of each interval it covers, so the centroid moves continuously with the window. Centred on the
    estimate, the window cuts the edge's tails and the noise floor's positive differences symmetrically, and
    the fixed point is the edge position whatever the phase of the samples. A window anchored on the sampled
    maximum instead cuts them where the sample grid happens to fall: on rendered sheets that moved a fitted
    side by +-0.05-0.1 px as the scan lines shifted by a fraction of a sample, a bias shared by every point
    of the side, and by the outer side scanned from the same corners (``docs/error-model.md``). Returns
    (positions (N,), found (N,) bool: the window held positive differences).
    """
    h = float(s[1] - s[0])
    lo_j = s[:-1].astype(np.float64)[None, :]
    wts = np.maximum(diff, 0.0).astype(np.float64)
    pos = start.astype(np.float64)
    found = np.ones(pos.shape, dtype=bool)
    for _ in range(iterations):
        a = np.maximum(lo_j, (pos - half)[:, None])
        b = np.minimum(lo_j + h, (pos + half)[:, None])
        mass = wts * np.clip(b - a, 0.0, None) / h
        sw = mass.sum(axis=1)
        found = sw > 0
        pos = np.where(found, (mass * 0.5 * (a + b)).sum(axis=1) / np.where(found, sw, 1.0), pos)
    return pos, found


@dataclass(frozen=True)
class FrameFit:
    """The inner frame found in one ROI (step 2).

    Attributes:
        corners: (4, 2) sub-pixel corners TL, TR, BR, BL (image pixels), or None with ``reason``.
        lines: (4, 3) lines [a, b, c] with a u + b v = c, (a, b) a unit normal (top, right, bottom, left).
        rms_px: per side, RMS distance of the inlier edge points from the fitted line.
        n_points, n_inliers: per side, edge points found and kept.
        reason: None, or why no frame was found ("no_frame").
        edges: the last pass's edge points, and ``inliers`` (N,) the ones the line fit kept.
        previous: the edge points of the pass before the last, whose lines laid the last pass's scan lines
            (None with one pass).
    """

    corners: np.ndarray | None
    lines: np.ndarray | None
    rms_px: tuple[float, ...]
    n_points: tuple[int, ...]
    n_inliers: tuple[int, ...]
    reason: str | None = None
    edges: FrameEdges | None = None
    inliers: np.ndarray | None = None
    previous: FrameEdges | None = None


def fit_lines(
    points: np.ndarray | list[np.ndarray] | tuple[np.ndarray, ...],
    side: np.ndarray | None = None,
    config: LandmarkPipelineConfig = DEFAULT_CONFIG,
    n_lines: int = 4,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Step 2b (paper 2.2: "straight lines are fitted to those maxima"): a robust total-least-squares line
    per side, all sides at once.

    Args:
        points: (N, 2) edge points with ``side`` (N,) labels 0..n_lines-1, or a sequence of (n_k, 2) arrays.

    Each line minimises the sum of squared PERPENDICULAR distances: its normal is the minor axis of the
    points' scatter matrix, in closed form (angle 0.5 atan2(2 S_uv, S_uu - S_vv)), per side via
    ``np.bincount``. Points farther than max(``outlier_k`` x the inliers' RMS distance,
    ``outlier_floor_px``) are then dropped and the lines refitted, ``fit_iterations`` times, so that a stray
    maximum (a code cell, a noise spike) cannot pull a line. Returns (lines (n, 3) [a, b, c] with
    a u + b v = c and (a, b) a unit normal -- NaN for a side with fewer than 2 points --, rms (n,) of the
    inliers' distances, inlier mask (N,)).
    """
    if side is None:
        seq = [np.asarray(p, dtype=float).reshape(-1, 2) for p in points]
        n_lines = len(seq)
        p = np.concatenate(seq) if seq else np.zeros((0, 2))
        side = np.repeat(np.arange(n_lines), [len(x) for x in seq])
    else:
        p = np.asarray(points, dtype=float).reshape(-1, 2)
        side = np.asarray(side, dtype=int)
    keep = np.ones(len(p), dtype=bool)
    u, v = p[:, 0], p[:, 1]
    lines = np.full((n_lines, 3), np.nan)
    rms = np.full(n_lines, np.nan)
    for it in range(config.fit_iterations + 1):
        w = keep.astype(float)
        n = np.bincount(side, weights=w, minlength=n_lines)
        good = n >= 2
        nn = np.maximum(n, 1.0)
        cu = np.bincount(side, weights=w * u, minlength=n_lines) / nn
        cv = np.bincount(side, weights=w * v, minlength=n_lines) / nn
        du, dv = u - cu[side], v - cv[side]
        suu = np.bincount(side, weights=w * du * du, minlength=n_lines)
        svv = np.bincount(side, weights=w * dv * dv, minlength=n_lines)
        suv = np.bincount(side, weights=w * du * dv, minlength=n_lines)
        ang = 0.5 * np.arctan2(2.0 * suv, suu - svv)  # direction of the major axis
        a, b = -np.sin(ang), np.cos(ang)  # unit normal
        r = du * a[side] + dv * b[side]
        rms = np.sqrt(np.bincount(side, weights=w * r * r, minlength=n_lines) / nn)
        lines = np.column_stack([a, b, a * cu + b * cv])
        lines[~good] = np.nan
        rms[~good] = np.nan
        if it == config.fit_iterations:
            break
        thr = np.maximum(config.outlier_k * np.nan_to_num(rms[side]), config.outlier_floor_px)
        new = np.abs(r) <= thr
        if np.array_equal(new, keep):
            break
        keep = new
    return lines, rms, keep
