"""How faithful the rendered landmark sheets and LEDs are: measurements on the clean render and through the pipeline.

Landmark sheets. Two measurements of the edges of a sheet in an on-board frame, both against the analytic
projection of the layout (:mod:`vision.landmark.layout`, :func:`sim.landmarks.sheet_points_world`):

* :func:`edge_offsets` reads the renderer's clean reflectance layer (grey, before the sensor model) with no
  estimator at all: on every pixel row (a near-vertical edge) or column (near-horizontal) that the edge
  crosses, the area of one side's material in a window spanning the edge's pixels plus one pure pixel on each
  side is the exact crossing position for an area-sampled image (the window's end pixels give the two
  materials' levels). Rows whose window another edge touches (the other side of the black band, the quiet
  zone's outer edge, the code grid) are skipped. This is the renderer's own error, per edge.
* :func:`outer_frame_corners` runs the pipeline's own edge machinery (:func:`vision.landmark.detect.
  inner_frame_edges`, :func:`~vision.landmark.detect.fit_lines`, :func:`~vision.landmark.detect.
  corners_from_lines`) on the OUTER black -> white edge: the grey image is inverted, so the outward black ->
  white step becomes the outward decrease the scan lines look for, and the quadrilateral to scan across is
  the layout's outer frame mapped through the homography of the detected inner corners. The pipeline itself
  measures the inner frame only.

LEDs (overhead fish-eye). The analytic image of an LED through the TRUE lens, its area and area centroid from
the projected outline (the shoelace formula, :func:`polygon_moments`): :func:`disc_image` for a horizontal
disc (a flat diffuser, the shape :func:`vision.overhead.calibrate.disc_centroid_offset` assumes),
:func:`sphere_image` for a sphere (the diffuser :mod:`sim.world` builds), whose outline is the cone of rays
tangent to it. :func:`emission_centroid` is the rendered LED's area centroid in the clean emission layer: what
the renderer drew, before the sensor model and the pipeline.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import cv2
import numpy as np

from sim.frames import onboard_pose
from sim.landmarks import sheet_points_world
from sim.scenario.model import SensorEffects
from sim.sensor import CleanFrame, mean_signal
from vision.landmark.detect import (
    DEFAULT_CONFIG,
    LandmarkPipelineConfig,
    corners_from_lines,
    fit_lines,
    inner_frame_edges,
)
from vision.landmark.layout import DEFAULT_LAYOUT, LandmarkLayout

if TYPE_CHECKING:
    from sim.render import Layers
    from sim.testbed import Testbed

__all__ = [
    "EDGES",
    "SheetOutline",
    "clean_effects",
    "clean_signal",
    "disc_image",
    "dither_codes",
    "edge_offsets",
    "emission_centroid",
    "fitted_corners",
    "outer_frame_corners",
    "pipeline_corners",
    "polygon_moments",
    "quantised",
    "sheet_outline",
    "sphere_image",
]

EDGES = ("inner", "outer")
SCAN_RANGE = (0.12, 0.88)  # the part of an edge measured, away from the corners (the pipeline's scan_t_range)
OUTLINE_POINTS = 720  # vertices of a projected LED outline: its centroid to < 1e-5 px


@dataclass(frozen=True)
class SheetOutline:
    """Analytic image quadrilaterals (4, 2) px, TL, TR, BR, BL, of a sheet's nested rectangles: the code grid's
    bounding box, the inner frame, the outer frame and the sheet."""

    grid: np.ndarray
    inner: np.ndarray
    outer: np.ndarray
    sheet: np.ndarray

    def guards(self, edge: str) -> tuple[np.ndarray, np.ndarray]:
        """The two quadrilaterals whose sides bound the two materials of ``edge``'s sides."""
        return (self.grid, self.outer) if edge == "inner" else (self.inner, self.sheet)


def sheet_outline(
    testbed: Testbed, robot: str, landmark_id: int, layout: LandmarkLayout = DEFAULT_LAYOUT
) -> SheetOutline:
    """The :class:`SheetOutline` of wall landmark ``landmark_id`` in ``robot``'s current on-board view."""
    from sim.testbed import onboard_intrinsics

    rb = testbed.world.robots[robot]
    R_wc, t_wc = onboard_pose(rb.spec.camera, rb.pose)
    K = onboard_intrinsics(testbed.scenario, robot)
    quad = testbed.world.landmark_quads[landmark_id].corners
    gx, gy = layout.grid_origin
    gw, gh = layout.grid_size
    grid = np.array([[gx, gy], [gx + gw, gy], [gx + gw, gy + gh], [gx, gy + gh]])

    def px(points: np.ndarray) -> np.ndarray:
        return K.project((sheet_points_world(quad, points, layout) - t_wc) @ R_wc)

    return SheetOutline(px(grid), px(layout.inner_corners()), px(layout.outer_corners()), px(layout.sheet_corners()))


def _touched(p0: np.ndarray, p1: np.ndarray, lines: np.ndarray, axis: int) -> tuple[np.ndarray, np.ndarray]:
    """Per line index ``lines`` (pixel rows for ``axis`` = 1, columns for 0): the first and last pixel (along
    the other axis) that the segment p0 -> p1, extended, crosses within that row's (column's) band."""
    o = 1 - axis
    slope = (p1[o] - p0[o]) / (p1[axis] - p0[axis])
    at = p0[o] + (np.stack([lines - 0.5, lines + 0.5]) - p0[axis]) * slope
    return np.rint(at.min(axis=0)).astype(int), np.rint(at.max(axis=0)).astype(int)


def _edge_crossings(
    grey: np.ndarray, p0: np.ndarray, p1: np.ndarray, guards: list[tuple[np.ndarray, np.ndarray]]
) -> tuple[np.ndarray, np.ndarray]:
    """Measured crossing points (n, 2) of the edge p0 -> p1 and their offsets (n,) from it along the edge's
    normal (px), on the rows or columns of the middle :data:`SCAN_RANGE` of the edge (module docstring)."""
    d = p1 - p0
    axis = 1 if abs(d[1]) >= abs(d[0]) else 0  # 1: near-vertical edge, one crossing per pixel row
    o = 1 - axis
    a, b = p0 + SCAN_RANGE[0] * d, p0 + SCAN_RANGE[1] * d
    lines = np.arange(int(np.ceil(min(a[axis], b[axis]))), int(np.floor(max(a[axis], b[axis]))) + 1)
    lo, hi = _touched(p0, p1, lines, axis)
    first, last = lo - 1, hi + 1
    n_o = grey.shape[1 - o]
    ok = (first >= 0) & (last < n_o) & (lines >= 0) & (lines < grey.shape[o])
    for g0, g1 in guards:
        if abs(g1[axis] - g0[axis]) <= abs(g1[o] - g0[o]):  # only edges running the same way can get close
            continue
        glo, ghi = _touched(g0, g1, lines, axis)
        ok &= (ghi < first) | (glo > last)
    pts, offs = [], []
    unit_n = np.array([-d[1], d[0]]) / np.hypot(*d)
    for line, j0, j1 in zip(lines[ok], first[ok], last[ok], strict=True):
        profile = grey[line, j0 : j1 + 1] if axis == 1 else grey[j0 : j1 + 1, line]
        lo_level, hi_level = float(profile[0]), float(profile[-1])
        if abs(hi_level - lo_level) < 1e-3:
            continue
        area = float(np.sum((profile - hi_level) / (lo_level - hi_level)))  # the first material's share
        cross = j0 - 0.5 + area
        true = p0[o] + (line - p0[axis]) * d[o] / d[axis]
        point = np.empty(2)
        point[axis], point[o] = line, cross
        pts.append(point)
        offs.append((cross - true) * unit_n[o])
    return np.array(pts).reshape(-1, 2), np.array(offs)


def edge_offsets(grey: np.ndarray, outline: SheetOutline, edge: str) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """Per side (top, right, bottom, left) of the ``edge`` ("inner" or "outer") frame: the measured crossing
    points (n, 2) and their offsets (n,) px from the analytic side along its normal, pointing out of the
    sheet, on the clean grey layer ``grey`` (H, W) float (module docstring)."""
    quad = outline.inner if edge == "inner" else outline.outer
    centre = quad.mean(axis=0)
    sides = [np.stack([quad[k], quad[(k + 1) % 4]]) for k in range(4)]
    guards = [np.stack([g[k], g[(k + 1) % 4]]) for g in outline.guards(edge) for k in range(4)]
    points, offsets = [], []
    for k, (p0, p1) in enumerate(sides):
        others = [tuple(s) for j, s in enumerate(sides) if j != k] + [tuple(g) for g in guards]
        pts, off = _edge_crossings(grey, p0, p1, others)
        normal = np.array([-(p1 - p0)[1], (p1 - p0)[0]])
        outward = 1.0 if np.dot(normal, (p0 + p1) / 2 - centre) > 0 else -1.0
        points.append(pts)
        offsets.append(outward * off)
    return points, offsets


def outer_frame_corners(
    grey: np.ndarray,
    inner_px: np.ndarray,
    layout: LandmarkLayout = DEFAULT_LAYOUT,
    config: LandmarkPipelineConfig = DEFAULT_CONFIG,
) -> np.ndarray | None:
    """Outer-frame corners (4, 2) px TL, TR, BR, BL from the pipeline's edge machinery on the inverted grey
    image (H, W) uint8, scanning across the outer frame predicted by the homography of the measured inner
    corners ``inner_px`` (module docstring); ``config.passes`` passes of ``config.refine_search_px`` each way.
    None when a side finds too few edge points."""
    Hm = cv2.getPerspectiveTransform(layout.inner_corners().astype(np.float32), np.asarray(inner_px, np.float32))
    quad = cv2.perspectiveTransform(layout.outer_corners().astype(np.float32)[None], Hm)[0].astype(float)
    h, w = grey.shape
    pad = int(np.ceil(config.refine_search_px)) + 3
    u0, v0 = (max(int(np.floor(quad[:, i].min())) - pad, 0) for i in (0, 1))
    u1, v1 = (min(int(np.ceil(quad[:, i].max())) + pad, n - 1) for i, n in ((0, w), (1, h)))
    roi = (u0, v0, u1 - u0 + 1, v1 - v0 + 1)
    inverted = 255 - grey[v0 : v1 + 1, u0 : u1 + 1]
    for _ in range(config.passes):
        edges = inner_frame_edges(inverted, roi, None, layout, config, quad=quad, search_px=config.refine_search_px)
        if edges is None or min(edges.counts) < config.min_edge_points:
            return None
        lines, _, _ = fit_lines(edges.points, edges.side, config)
        if not np.all(np.isfinite(lines)):
            return None
        quad = corners_from_lines(lines)
    return quad


def fitted_corners(points: list[np.ndarray]) -> np.ndarray:
    """Corners (4, 2) TL, TR, BR, BL of total-least-squares lines (:func:`vision.landmark.detect.fit_lines`)
    through each side's measured crossings (top, right, bottom, left); NaN with fewer than 3 on a side."""
    if min(len(p) for p in points) < 3:
        return np.full((4, 2), np.nan)
    lines, _, _ = fit_lines(points)
    return corners_from_lines(lines)


def pipeline_corners(detect: Any, image: np.ndarray, target: int) -> np.ndarray:
    """(2, 4, 2) inner corners (``detect(image)``, :func:`vision.landmark.detect.detect_landmarks` bound to a
    camera) and outer corners (:func:`outer_frame_corners`) of landmark ``target`` in an RGB ``image``; NaN
    where not found."""
    out = np.full((2, 4, 2), np.nan)
    det = next((d for d in detect(image).detections if d.id == target), None)
    if det is not None:
        out[0] = det.corners_px
        outer = outer_frame_corners(cv2.cvtColor(image, cv2.COLOR_RGB2GRAY), det.corners_px)
        if outer is not None:
            out[1] = outer
    return out


# ==================================================================================== clean frames
def clean_effects(effects: SensorEffects) -> SensorEffects:
    """The sensor model with its optical blur and exposure only: no illumination field or change, vignetting
    or noise (the 8-bit rounding stays)."""
    return dataclasses.replace(
        effects,
        illumination_amplitude=0.0,
        illumination_pair_change=0.0,
        vignetting=0.0,
        shot_noise_gain=0.0,
        read_noise_sigma=0.0,
    )


def clean_signal(layers: Layers, effects: SensorEffects) -> np.ndarray:
    """The noise-free signal (grey levels, unclipped) of clean render ``layers`` under uniform light."""
    frame = CleanFrame(layers.reflectance, layers.emission)
    return mean_signal(frame, effects, np.ones(frame.shape[:2], dtype=np.float32))


def dither_codes(rng: np.random.Generator, n: int, shape: tuple[int, ...]) -> np.ndarray:
    """``n`` arrays of ``shape`` of uniform dither codes 0..255 for :func:`quantised` (uint8)."""
    return rng.integers(0, 256, (n, *shape), dtype=np.uint8)


def quantised(signal: np.ndarray, dither: np.ndarray | None = None) -> np.ndarray:
    """The 8-bit frame of a noise-free signal: rounded, or with a uniform dither of one grey level given as
    uint8 codes (level = floor(signal + (code + 0.5) / 256)). Rounded, a noise-free frame rounds the same way
    on every row along an edge, a bias of its own; dithered, the mean over dithers has none (a real frame's
    noise dithers it)."""
    level = np.rint(signal) if dither is None else np.floor(signal + (dither.astype(np.float32) + 0.5) / 256.0)
    return np.clip(level, 0, 255).astype(np.uint8)


# ==================================================================================== LEDs
def polygon_moments(points: np.ndarray) -> tuple[float, np.ndarray]:
    """Area and area centroid (2,) of the simple polygon with vertices ``points`` (n, 2), in order."""
    x, y = np.asarray(points, dtype=float).T
    x1, y1 = np.roll(x, -1), np.roll(y, -1)
    cross = x * y1 - x1 * y
    area = 0.5 * cross.sum()
    return abs(float(area)), np.array([((x + x1) * cross).sum(), ((y + y1) * cross).sum()]) / (6.0 * area)


def _ring(axis: np.ndarray, n: int) -> np.ndarray:
    """``n`` unit vectors (n, 3) around the circle perpendicular to the unit ``axis``."""
    e1 = np.cross(axis, [1.0, 0.0, 0.0] if abs(axis[0]) < 0.9 else [0.0, 1.0, 0.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(axis, e1)
    t = np.arange(n) * 2.0 * np.pi / n
    return np.cos(t)[:, None] * e1 + np.sin(t)[:, None] * e2


def disc_image(
    project: Any, R_wc: np.ndarray, t_wc: np.ndarray, centre_w: np.ndarray, diameter: float
) -> tuple[float, np.ndarray]:
    """Image area (px^2) and area centroid (2,) px of a horizontal disc (world centre ``centre_w``, ``diameter``
    m) seen by a camera at (``R_wc``, ``t_wc``) whose ``project`` maps camera-frame points (n, 3) to pixels."""
    rim = np.asarray(centre_w, dtype=float) + 0.5 * diameter * _ring(np.array([0.0, 0.0, 1.0]), OUTLINE_POINTS)
    return polygon_moments(project((rim - t_wc) @ R_wc))


def sphere_image(
    project: Any, R_wc: np.ndarray, t_wc: np.ndarray, centre_w: np.ndarray, diameter: float
) -> tuple[float, np.ndarray]:
    """Image area and area centroid of a sphere (world centre ``centre_w``, ``diameter`` m): the outline is the
    cone of rays from the camera centre tangent to the sphere (``project`` as in :func:`disc_image`)."""
    c = (np.asarray(centre_w, dtype=float) - t_wc) @ R_wc
    dist = float(np.linalg.norm(c))
    half = np.arcsin(min(0.5 * diameter / dist, 1.0))
    axis = c / dist
    return polygon_moments(project(np.cos(half) * axis + np.sin(half) * _ring(axis, OUTLINE_POINTS)))


def emission_centroid(
    emission: np.ndarray,
    seg: np.ndarray,
    seg_id: int,
    supersample: int,
    origin: tuple[int, int] = (0, 0),
    pad_px: int = 2,
) -> np.ndarray | None:
    """Area centroid (2,) whole-image px of an LED in a clean emission layer (H, W) of a frame or region whose
    top-left pixel is ``origin``: the emission-weighted mean position over the LED's segmentation bounding box
    (``seg`` at ``supersample``) grown by ``pad_px``; None when the segmentation does not show it."""
    rows, cols = np.nonzero(seg == seg_id)
    if len(rows) == 0:
        return None
    h, w = emission.shape
    i0, i1 = max(int(rows.min()) // supersample - pad_px, 0), min(int(rows.max()) // supersample + pad_px + 1, h)
    j0, j1 = max(int(cols.min()) // supersample - pad_px, 0), min(int(cols.max()) // supersample + pad_px + 1, w)
    patch = emission[i0:i1, j0:j1].astype(float)
    total = patch.sum()
    if total <= 0.0:
        return None
    ii, jj = np.mgrid[i0:i1, j0:j1]
    return np.array([(patch * jj).sum() / total + origin[0], (patch * ii).sum() / total + origin[1]])
