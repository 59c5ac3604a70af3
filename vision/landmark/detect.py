"""Detection pipeline of the coded A4 landmarks (paper section 2.2), on real or rendered RGB images.

The paper: "The landmark recognition process consists of three steps: the detection of ROIs in the
image, the recognition of landmarks in particular ROIs, and the determination of image-coordinates of
their reference points. ROIs, having the forms of rectangular windows, are determined by using colour
segmentation methods. Further processing is restricted only to ROIs and based on the grey-scale image.
The internal edges of the landmark frame are searched by computing gradient maxima. Straight lines are
fitted to those maxima. Their crossections determine the picture-location of potential frame-corners
with subpixel accuracy. Having determined the image coordinates of the landmark frame corners, one can
establish the centres of chessboard fields, and read the landmark code."

One function per step:

1. :func:`green_regions` -- ROIs by colour segmentation of the green filling (hue + saturation, not
   brightness, so the scene lighting does not matter), external contours of the mask, bounding boxes with
   a margin.
2. :func:`inner_frame_edges` -- on the grey ROI (or, optionally, its green chroma: ``edge_channel``): a
   first quadrilateral from the green contour, then scan
   lines across each of its four sides and the sub-pixel maximum of the green -> black gradient on each;
   :func:`fit_lines` (robust total least squares) and :func:`corners_from_lines` (intersections) give the
   four inner-frame corners TL, TR, BR, BL. :func:`find_inner_frame` chains them (``config.passes`` passes).
3. :func:`read_code` -- the homography of the four corners gives the cell centres; each cell is sampled,
   classified black / green against the sheet's own frame and filling levels and decoded by
   :func:`vision.landmark.codec.decode` (invalid words rejected; an upside-down sheet is reported and its
   corners relabelled).
4. :func:`measurement_vector` -- the corners on the CCD in metres and P = [x1, y1, x2, y2] (eq. 9 context,
   via :func:`uncertainty.landmark.measurement_from_corners`).
5. :func:`detect_landmarks` -- everything, plus L (eq. 9-10), the robot pose (eq. 12-13, corrected, with
   the camera's mounting) and its predicted covariance (eq. 24-29) from :mod:`uncertainty.landmark`.

Pixel convention (OpenCV, docs/conventions.md): u right, v down, pixel (row i, col j) centre at (u, v) = (j, i).
Every position this module returns is in pixels of the whole image in that convention.

No PyBullet here: the pipeline runs on camera images. An ordinary failure (nothing green, no frame, an
unreadable code, an id the scenario does not know) is a result with a ``reason``, never an exception;
malformed inputs raise ``ValueError``.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import cv2
import numpy as np

from uncertainty.ellipse import area95
from uncertainty.landmark import (
    landmark_covariance,
    landmark_vector,
    measurement_from_corners,
    mirror_pose,
    primary_covariance,
)
from uncertainty.onboard_camera import CameraMount
from uncertainty.se2 import wrap_angle
from uncertainty.sheet import SheetCamera, SheetEdges, SheetFit, estimate_pose, residuals
from uncertainty.sheet_errors import EdgeNoise, SheetModel, systematic_covariance
from vision.block_coding import BlockCoding
from vision.jsonable import jsonable
from vision.landmark.backdrop import BackdropCorrection, backdrop_correction, wall_contrast
from vision.landmark.codec import COLS, ROWS, decode
from vision.landmark.coding import frame_coding
from vision.landmark.config import DEFAULT_CONFIG, LandmarkPipelineConfig
from vision.landmark.layout import DEFAULT_LAYOUT, LandmarkLayout
from vision.landmark.offsets_seen import confused_modes, seen_edge_offset
from vision.landmark.phase_bound import coherent_phase_excess
from vision.landmark.resense import edge_point_noise, image_rng
from vision.landmark.scan import NEXT, FrameEdges, FrameFit, bilinear, corners_from_lines, fit_lines, scan_sides
from vision.landmark.sharpness import (
    BlurCorrection,
    FrameSpread,
    band_profiles,
    blur_correction,
    measure_spread,
    sides_without_band,
)
from vision.pinhole import PinholeIntrinsics

__all__ = [
    "ESTIMATORS",
    "REASONS",
    "CodeRead",
    "FrameEdges",
    "FrameFit",
    "GreenRegion",
    "LandmarkDetection",
    "LandmarkPipelineConfig",
    "LandmarkResult",
    "band_widths_px",
    "bilinear",
    "check_rgb",
    "corners_from_lines",
    "detect_landmarks",
    "find_inner_frame",
    "find_outer_frame",
    "fit_lines",
    "green_mask",
    "green_regions",
    "initial_quad",
    "inner_frame_edges",
    "local_band_widths_px",
    "measurement_vector",
    "outer_frame_edges",
    "predicted_outer_quad",
    "quiet_zone_clipped",
    "read_code",
    "settle_roi",
    "sheet_camera",
    "sheet_edges",
]

ESTIMATORS = ("sheet", "paper")
"""The pose estimators of :func:`detect_landmarks`."""

#: Failure reasons, from the earliest step to the latest (a frame's ``reason`` is the latest one reached).
REASONS = (
    "no_green_region",
    "truncated",
    "no_frame",
    "too_small",
    "low_contrast",
    "ambiguous_code",
    "invalid_code",
    "unknown_id",
    "blurred",
    "compressed",
    "bad_geometry",
    "inconsistent",
)


# ==================================================================================== input checks
def check_rgb(rgb: Any, K: PinholeIntrinsics | None = None) -> np.ndarray:
    """The image as a C-contiguous (H, W, 3) uint8 array; ValueError naming the shape / dtype otherwise, or
    when its size differs from the camera's (``K.width`` x ``K.height``)."""
    img = np.asarray(rgb)
    if img.dtype != np.uint8 or img.ndim != 3 or img.shape[2] != 3:
        raise ValueError(
            f"expected an RGB image of shape (H, W, 3) and dtype uint8, got shape {img.shape} and dtype {img.dtype}"
        )
    if img.shape[0] < 8 or img.shape[1] < 8:
        raise ValueError(f"image of shape {img.shape} is too small (at least 8 x 8 pixels)")
    if K is not None and (img.shape[1], img.shape[0]) != (K.width, K.height):
        raise ValueError(
            f"image of shape {img.shape} (W x H = {img.shape[1]} x {img.shape[0]}) does not match "
            f"the camera's {K.width} x {K.height}"
        )
    return np.ascontiguousarray(img)


# ==================================================================================== step 1: ROIs
@dataclass(frozen=True)
class GreenRegion:
    """A candidate landmark: a green blob found by colour segmentation (paper 2.2, "ROIs, having the forms
    of rectangular windows, are determined by using colour segmentation methods").

    Attributes:
        roi: (u0, v0, w, h) the rectangular window in image pixels (the blob's box plus a margin, clipped).
        bbox: (u0, v0, w, h) the blob's own bounding box.
        area_px: area enclosed by the blob's outer contour (its code cells included).
        contour: (N, 2) int32 outer contour in image pixels.
        truncated: the blob touches the image border (the landmark is partly out of view).
    """

    roi: tuple[int, int, int, int]
    bbox: tuple[int, int, int, int]
    area_px: float
    contour: np.ndarray
    truncated: bool

    def crop(self, image: np.ndarray) -> np.ndarray:
        """The ROI window of an image (a view)."""
        u0, v0, w, h = self.roi
        return image[v0 : v0 + h, u0 : u0 + w]


def green_mask(rgb: np.ndarray, config: LandmarkPipelineConfig = DEFAULT_CONFIG) -> np.ndarray:
    """(H, W) uint8 mask (255 = green filling) of an RGB image by hue and saturation (paper 2.2: colour
    segmentation of the "bright green filling").

    Chromaticity, not brightness: a pixel is green when its HSV hue lies in ``config.hue_deg`` and its
    saturation is at least ``config.min_saturation``; ``config.min_value`` only excludes pixels too dark
    for their hue to mean anything (the black frame, deep shadow). Scaling the light by any factor leaves
    hue and saturation unchanged, so a dim corner of the room segments like a bright one.
    """
    hsv = cv2.cvtColor(rgb, cv2.COLOR_RGB2HSV)
    lo, hi = config.hue_deg
    lower = (math.floor(lo / 2.0), math.ceil(config.min_saturation * 255.0), math.ceil(config.min_value * 255.0))
    upper = (min(180, math.ceil(hi / 2.0)), 255, 255)
    mask = cv2.inRange(hsv, lower, upper)
    if config.open_px > 1:
        mask = cv2.morphologyEx(mask, cv2.MORPH_OPEN, np.ones((config.open_px, config.open_px), np.uint8))
    if config.close_px > 1:
        mask = cv2.morphologyEx(mask, cv2.MORPH_CLOSE, np.ones((config.close_px, config.close_px), np.uint8))
    return mask


def green_regions(
    rgb: np.ndarray, config: LandmarkPipelineConfig = DEFAULT_CONFIG, mask: np.ndarray | None = None
) -> list[GreenRegion]:
    """Step 1 (paper 2.2): rectangular ROIs around the green fillings of an RGB image, largest first.

    The green mask (:func:`green_mask`, of every ``segment_decimation``-th pixel and row unless ``mask`` is
    given -- full size or decimated by an integer factor) is split into connected blobs by tracing their
    outer borders (``cv2.findContours`` with ``RETR_EXTERNAL``, Suzuki-Abe border following: the same
    components as a labelling at a tenth of the cost of ``connectedComponentsWithStats`` here, and the outer
    contour ignores the holes of the black code cells). Blobs smaller than ``min_area_px`` or
    ``min_side_px`` (full-resolution pixels) are noise and dropped. Each ROI is the blob's bounding box
    grown by ``roi_margin`` (so it holds the black band and a little of the white quiet zone), clipped to
    the image; ``contour`` and ``area_px`` are in full-resolution pixels.
    """
    img = check_rgb(rgb)
    H, W = img.shape[:2]
    if mask is None:
        f = config.segment_decimation
        small = cv2.resize(img, ((W + f - 1) // f, (H + f - 1) // f), interpolation=cv2.INTER_NEAREST) if f > 1 else img
        m = green_mask(small, config)
    else:
        m = np.asarray(mask, dtype=np.uint8)
        f = max(1, round(H / m.shape[0]))
    h_s, w_s = m.shape
    contours, _ = cv2.findContours(m, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    found: list[GreenRegion] = []
    for c in contours:
        xs, ys, ws, hs = cv2.boundingRect(c)
        x, y, w, h = xs * f, ys * f, ws * f, hs * f
        if w < config.min_side_px or h < config.min_side_px:
            continue
        area = float(cv2.contourArea(c)) * f * f
        if area < config.min_area_px:
            continue
        b = max(1, math.ceil(config.border_px / f))
        truncated = xs < b or ys < b or xs + ws > w_s - b or ys + hs > h_s - b
        found.append(
            GreenRegion(
                _grown_roi(x, y, w, h, W, H, config, extra=f),
                (x, y, w, h),
                area,
                (c.reshape(-1, 2) * f).astype(np.int32),
                bool(truncated),
            )
        )
    found.sort(key=lambda r: -r.area_px)
    return found[: config.max_regions]


def _grown_roi(
    x: int, y: int, w: int, h: int, W: int, H: int, config: LandmarkPipelineConfig, extra: int = 0
) -> tuple[int, int, int, int]:
    mx = math.ceil(config.roi_margin * w) + config.roi_margin_px + extra
    my = math.ceil(config.roi_margin * h) + config.roi_margin_px + extra
    u0, v0 = max(0, x - mx), max(0, y - my)
    return (u0, v0, min(W, x + w + mx) - u0, min(H, y + h + my) - v0)


def settle_roi(
    rgb: np.ndarray, region: GreenRegion, config: LandmarkPipelineConfig = DEFAULT_CONFIG, max_grow: int = 2
) -> tuple[GreenRegion, np.ndarray]:
    """The region with its ROI checked at full resolution, and the ROI's full-resolution green mask.

    The blob enclosing the region's centre is traced in the ROI's own mask; if it reaches the ROI's edge
    (the decimated blob was only a piece of the landmark, or the margin was too small), the ROI is grown
    around it and traced again, up to ``max_grow`` times; a blob at the image border is ``truncated``."""
    img = rgb
    H, W = img.shape[:2]
    b = config.border_px
    for _ in range(max_grow + 1):
        u0, v0, w, h = region.roi
        mask = green_mask(np.ascontiguousarray(region.crop(img)), config)
        bx, by, bw, bh = region.bbox
        c = _largest_contour(mask, (bx + 0.5 * bw - u0, by + 0.5 * bh - v0))
        if c is None:
            return region, mask
        x, y, cw, ch = cv2.boundingRect(c)
        x, y = x + u0, y + v0
        truncated = x < b or y < b or x + cw > W - b or y + ch > H - b
        at_edge = (
            (x <= u0 and u0 > 0)
            or (y <= v0 and v0 > 0)
            or (x + cw >= u0 + w and u0 + w < W)
            or (y + ch >= v0 + h and v0 + h < H)
        )
        region = GreenRegion(
            region.roi,
            (x, y, cw, ch),
            float(cv2.contourArea(c)),
            c.reshape(-1, 2) + np.array([u0, v0], dtype=np.int32),
            bool(truncated),
        )
        if truncated or not at_edge:
            return region, mask
        region = dataclasses.replace(region, roi=_grown_roi(x, y, cw, ch, W, H, config))
    return region, green_mask(np.ascontiguousarray(region.crop(img)), config)


# ==================================================================================== step 2: frame
_CHROMA = np.array([[-0.5, 1.0, -0.5]], dtype=np.float32)


def green_chroma(rgb: np.ndarray) -> np.ndarray:
    """(h, w) uint8 G - (R + B) / 2 of an RGB image (negative values clipped to 0): bright on the green
    filling, ~0 on black print AND on white paper, so the frame's outer black -> white edge vanishes and
    the inner green -> black edge is an isolated step (an optional edge image, ``edge_channel``)."""
    return cv2.transform(np.ascontiguousarray(rgb), _CHROMA)


def _order_corners(quad: np.ndarray) -> np.ndarray:
    """Four corners ordered TL, TR, BR, BL of an upright portrait sheet: clockwise on screen (u right,
    v down), the first side (TL -> TR) one of the two SHORTER opposite sides, the upper one of those two.
    A sheet upside down gets the opposite labelling; :func:`read_code` detects that from the code."""
    q = np.asarray(quad, dtype=float).reshape(4, 2)
    c = q.mean(axis=0)
    q = q[np.argsort(np.arctan2(q[:, 1] - c[1], q[:, 0] - c[0]))]  # ascending angle = clockwise on screen
    side = np.linalg.norm(q[NEXT] - q, axis=1)  # side k: corner k -> k + 1
    start = 0 if side[0] + side[2] <= side[1] + side[3] else 1  # sides start, start + 2 are the short ones
    mid_a = q[start, 1] + q[(start + 1) % 4, 1]
    mid_b = q[(start + 2) % 4, 1] + q[(start + 3) % 4, 1]
    if mid_b < mid_a:
        start += 2
    return q[(np.arange(4) + start) % 4]


def _largest_contour(mask: np.ndarray, inside: tuple[float, float] | None = None) -> np.ndarray | None:
    """The largest outer contour of a mask, or, with ``inside`` (x, y mask pixels), the largest of those
    enclosing that point (another landmark's blob reaching into the ROI is not taken); None if none."""
    contours, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    if inside is not None:
        pt = (float(inside[0]), float(inside[1]))
        enclosing = [c for c in contours if cv2.pointPolygonTest(c, pt, False) >= 0]
        contours = enclosing or list(contours)
    if not contours:
        return None
    return max(contours, key=cv2.contourArea)


def _reduce_to_quad(poly: np.ndarray) -> np.ndarray:
    """Drop, one at a time, the vertex of a convex polygon (n, 2) whose removal loses the least area (the
    triangle it makes with its neighbours), until four remain."""
    p = np.asarray(poly, dtype=float).reshape(-1, 2)
    while len(p) > 4:
        a, b = np.roll(p, 1, axis=0), np.roll(p, -1, axis=0)
        tri = np.abs((p[:, 0] - a[:, 0]) * (b[:, 1] - a[:, 1]) - (p[:, 1] - a[:, 1]) * (b[:, 0] - a[:, 0]))
        p = np.delete(p, int(np.argmin(tri)), axis=0)
    return p


def initial_quad(mask: np.ndarray, contour: np.ndarray | None = None) -> np.ndarray | None:
    """A first estimate (4, 2) of the inner-frame corners TL, TR, BR, BL (mask pixels) from the largest
    outer contour of a green mask (or from ``contour``): its convex hull (the code cells and noise notches
    do not matter), simplified by ``cv2.approxPolyDP`` (tolerance 2 % of the perimeter) and reduced to the
    four vertices that keep the most area (a one-pixel bulge of the mask never becomes a corner; a
    perspective trapezoid stays a trapezoid). None when the mask holds no usable blob."""
    c = _largest_contour(mask) if contour is None else contour
    if c is None or len(c) < 4 or cv2.contourArea(c) < 4.0:
        return None
    hull = cv2.convexHull(c)
    if len(hull) < 4:
        return None
    approx = cv2.approxPolyDP(hull, 0.02 * cv2.arcLength(hull, True), True)
    quad = _reduce_to_quad(approx if len(approx) >= 4 else hull)
    return _order_corners(quad)


def _perpendicular_scales(quad: np.ndarray, layout: LandmarkLayout, frame: str = "inner") -> np.ndarray:
    """Pixels per metre across each side (top, right, bottom, left) of the ``frame`` ("inner" or "outer")
    quadrilateral ``quad``, from the adjacent sides' lengths."""
    side = np.linalg.norm(quad[NEXT] - quad, axis=1)
    iw, ih = layout.inner_frame_size if frame == "inner" else layout.outer_frame_size
    vertical = 0.5 * (side[1] + side[3]) / ih  # across top/bottom: along the vertical sides
    horizontal = 0.5 * (side[0] + side[2]) / iw  # across left/right
    return np.array([vertical, horizontal, vertical, horizontal])


def inner_frame_edges(
    grey: np.ndarray,
    roi: tuple[int, int, int, int],
    mask: np.ndarray | None = None,
    layout: LandmarkLayout = DEFAULT_LAYOUT,
    config: LandmarkPipelineConfig = DEFAULT_CONFIG,
    quad: np.ndarray | None = None,
    search_px: float | None = None,
) -> FrameEdges | None:
    """Step 2a (paper 2.2): "the internal edges of the landmark frame are searched by computing gradient
    maxima", on the grey image of one ROI.

    Args:
        grey: (h, w) uint8 grey image of the ROI window ``roi`` = (u0, v0, w, h) of the whole image (any
            single-channel image in which the green filling is brighter than the black frame).
        mask: (h, w) green mask of the ROI; gives the first quadrilateral (:func:`initial_quad`) unless
            ``quad`` (4, 2, image pixels, TL, TR, BR, BL) is given.
        search_px: search half-width (pixels) each way around ``quad``'s sides; default: from the layout
            (``search_out`` of the black band outwards, ``search_in`` of the green gap inwards, scaled by
            the quadrilateral's own size).

    Scan lines, ``scan_spacing_px`` apart, cross each side of the quadrilateral perpendicularly over the
    middle ``scan_t_range`` of its length. Each is sampled every ``sample_step_px`` by bilinear
    interpolation (:func:`bilinear`, all lines of all sides at once), from inside (green) to outside (black
    band). The inner edge is the maximum of the outward DECREASE of grey level -- the green -> black step;
    the black -> white step of the outer edge and the black code cells have the opposite sign and are never
    taken. Its sub-pixel position is the centroid of the positive differences in a window around the
    maximum (``subpixel="centroid"``: for an area-sampled step, the centroid of the finite differences is
    exactly the edge position whatever the blur, when the window holds the whole transition) or the vertex
    of the parabola through the maximum and its two neighbours (``"parabola"``, biased by up to ~0.2 px on
    axis-aligned edges, measured). Maxima at the ends of the search range, weaker than
    ``min_edge_strength`` or than ``rel_edge_strength`` of their side's mean are dropped. Pixel centres
    are at integer (u, v). None when no quadrilateral can be formed.
    """
    u0, v0 = roi[0], roi[1]
    if quad is None:
        if mask is None:
            raise ValueError("inner_frame_edges needs the ROI's green mask or a quadrilateral")
        q_local = initial_quad(mask)
        if q_local is None:
            return None
        q = q_local + np.array([u0, v0], dtype=float)
    else:
        q = np.asarray(quad, dtype=float).reshape(4, 2)
    scale = _perpendicular_scales(q, layout)
    if search_px is None:
        r_out = np.maximum(config.search_out * layout.frame_band * scale, config.min_search_px)
        r_in = np.maximum(config.search_in * min(layout.gap) * scale, config.min_search_px)
    else:
        r_out = r_in = np.full(4, float(search_px))
    window = _centroid_window(min(layout.frame_band, *layout.gap) * scale, config)
    return scan_sides(grey, roi, q, r_in, r_out, -1.0, config, window)


def outer_frame_edges(
    grey: np.ndarray,
    roi: tuple[int, int, int, int],
    quad: np.ndarray,
    layout: LandmarkLayout = DEFAULT_LAYOUT,
    config: LandmarkPipelineConfig = DEFAULT_CONFIG,
    search_px: float | None = None,
) -> FrameEdges | None:
    """The outer edges of the black frame band (the black -> white step to the quiet zone), scanned like
    :func:`inner_frame_edges` across the sides of ``quad`` (4, 2, image pixels, TL, TR, BR, BL of the OUTER
    frame, e.g. predicted from the inner corners by :func:`predicted_outer_quad`): the maximum of the outward
    INCREASE of grey level, searched ``search_in`` of the band inwards and half the quiet zone outwards (at
    least ``min_search_px`` each way), or ``search_px`` each way."""
    q = np.asarray(quad, dtype=float).reshape(4, 2)
    scale = _perpendicular_scales(q, layout, "outer")
    if search_px is None:
        r_in = np.maximum(config.search_in * layout.frame_band * scale, config.min_search_px)
        r_out = np.maximum(0.5 * layout.margin * scale, config.min_search_px)
    else:
        r_out = r_in = np.full(4, float(search_px))
    window = _centroid_window(min(layout.frame_band, layout.margin) * scale, config)
    return scan_sides(grey, roi, q, r_in, r_out, 1.0, config, window)


def _centroid_window(clear_px: np.ndarray, config: LandmarkPipelineConfig) -> np.ndarray:
    """(4,) half-width of each side's centroid window (pixels): ``wide_centroid_halfwidth_px`` where the
    nearest other edge across the side is ``clear_px`` >= twice as far, else ``centroid_halfwidth_px``."""
    return np.where(
        np.asarray(clear_px) >= config.wide_clear_px, config.wide_centroid_halfwidth_px, config.centroid_halfwidth_px
    )


def _polygon_area(q: np.ndarray) -> float:
    x, y = q[:, 0], q[:, 1]
    return 0.5 * float(np.dot(x, y[NEXT]) - np.dot(y, x[NEXT]))


def find_inner_frame(
    grey: np.ndarray,
    roi: tuple[int, int, int, int],
    mask: np.ndarray,
    layout: LandmarkLayout = DEFAULT_LAYOUT,
    config: LandmarkPipelineConfig = DEFAULT_CONFIG,
    green_area_px: float | None = None,
    centre: tuple[float, float] | None = None,
) -> FrameFit:
    """Step 2 (paper 2.2): the four sub-pixel inner-frame corners of one ROI: :func:`inner_frame_edges`,
    :func:`fit_lines`, :func:`corners_from_lines`, then ``passes - 1`` more rounds of scan lines laid
    perpendicular to the fitted lines (``refine_search_px`` each way), which no longer depend on the
    coarse green contour. The result must be a convex clockwise quadrilateral inside the ROI whose area
    agrees with the green blob's (``green_area_px``, default: the ROI mask's blob; within
    ``max_area_ratio``); otherwise ``reason="no_frame"``. The blob is the ROI mask's largest, or with
    ``centre`` (image pixels, e.g. the centre of :attr:`GreenRegion.bbox`) the largest enclosing it."""
    contour = _largest_contour(mask, None if centre is None else (centre[0] - roi[0], centre[1] - roi[1]))
    if contour is None:
        return _NO_FRAME
    if green_area_px is None:
        green_area_px = float(cv2.contourArea(contour))
    q0 = initial_quad(mask, contour)
    if q0 is None:
        return _NO_FRAME

    def scan(quad: np.ndarray, first: bool) -> FrameEdges | None:
        return inner_frame_edges(
            grey, roi, None, layout, config, quad=quad, search_px=None if first else config.refine_search_px
        )

    return _fit_frame(scan, q0 + np.array([roi[0], roi[1]], dtype=float), roi, green_area_px, config)


def predicted_outer_quad(inner_corners: np.ndarray, layout: LandmarkLayout = DEFAULT_LAYOUT) -> np.ndarray:
    """The outer frame's corners TL, TR, BR, BL (4, 2, image pixels) predicted from the inner-frame corners
    through their homography (the sheet is planar)."""
    Hm = cv2.getPerspectiveTransform(
        layout.inner_corners().astype(np.float32), np.asarray(inner_corners, dtype=np.float32).reshape(4, 2)
    )
    return cv2.perspectiveTransform(layout.outer_corners().reshape(1, 4, 2), Hm).reshape(4, 2)


def find_outer_frame(
    grey: np.ndarray,
    roi: tuple[int, int, int, int],
    inner_corners: np.ndarray,
    layout: LandmarkLayout = DEFAULT_LAYOUT,
    config: LandmarkPipelineConfig = DEFAULT_CONFIG,
) -> FrameFit:
    """The four outer edges of the black frame band of one ROI, started from the quadrilateral that the inner
    corners predict (:func:`predicted_outer_quad`) and refined like :func:`find_inner_frame`
    (:func:`outer_frame_edges`); ``reason="no_frame"`` when they cannot be found (a far sheet whose quiet zone
    is under a pixel, a sheet on a white wall)."""
    start = predicted_outer_quad(inner_corners, layout)

    def scan(quad: np.ndarray, first: bool) -> FrameEdges | None:
        return outer_frame_edges(grey, roi, quad, layout, config, search_px=None if first else config.refine_search_px)

    return _fit_frame(scan, start, roi, None, config)


_NO_FRAME = FrameFit(None, None, (), (), (), "no_frame")
_CLIPPED = FrameFit(None, None, (), (), (), "clipped")


def quiet_zone_clipped(
    rgb_roi: np.ndarray,
    roi: tuple[int, int, int, int],
    inner_corners: np.ndarray,
    layout: LandmarkLayout = DEFAULT_LAYOUT,
    config: LandmarkPipelineConfig = DEFAULT_CONFIG,
) -> bool:
    """Whether the white quiet zone beside the outer frame edges is clipped in ``rgb_roi`` (the ROI's colour
    pixels; ``inner_corners`` in whole-image pixels): the sheet's points halfway across the quiet zone, 32 per
    side, through the inner frame's homography; the fraction of those in the image whose brightest channel
    reaches ``config.clip_level``, against ``config.max_clipped_fraction``."""
    w, h = layout.inner_frame_size
    b = layout.frame_band + 0.5 * layout.margin
    t = (np.arange(32) + 0.5) / 32
    x0, y0, x1, y1 = -b, -b, w + b, h + b
    pts = np.concatenate(
        [
            np.column_stack([x0 + t * (x1 - x0), np.full(32, y0)]),
            np.column_stack([np.full(32, x1), y0 + t * (y1 - y0)]),
            np.column_stack([x0 + t * (x1 - x0), np.full(32, y1)]),
            np.column_stack([np.full(32, x0), y0 + t * (y1 - y0)]),
        ]
    )
    Hm = cv2.getPerspectiveTransform(
        layout.inner_corners().astype(np.float32), np.asarray(inner_corners, dtype=np.float32).reshape(4, 2)
    )
    uv = cv2.perspectiveTransform(pts.reshape(1, -1, 2).astype(np.float64), Hm.astype(np.float64)).reshape(-1, 2)
    cols = np.rint(uv[:, 0] - roi[0]).astype(int)
    rows = np.rint(uv[:, 1] - roi[1]).astype(int)
    inside = (cols >= 0) & (cols < rgb_roi.shape[1]) & (rows >= 0) & (rows < rgb_roi.shape[0])
    if not inside.any():
        return False
    level = rgb_roi[rows[inside], cols[inside]].reshape(int(inside.sum()), -1).max(axis=1)
    return bool(np.mean(level >= config.clip_level) > config.max_clipped_fraction)


def _fit_frame(
    scan: Callable[[np.ndarray, bool], FrameEdges | None],
    corners: np.ndarray,
    roi: tuple[int, int, int, int],
    green_area_px: float | None,
    config: LandmarkPipelineConfig,
) -> FrameFit:
    """``config.passes`` rounds of ``scan`` (edge points across the current quadrilateral), :func:`fit_lines`
    and :func:`corners_from_lines`, with the checks of :func:`find_inner_frame`."""
    previous: FrameEdges | None = None
    edges: FrameEdges | None = None
    for p in range(config.passes):
        previous = edges
        edges = scan(corners, p == 0)
        if edges is None:
            return _NO_FRAME
        counts = edges.counts
        need = np.maximum(config.min_edge_points, config.min_edge_fraction * np.asarray(edges.n_scanned))
        if np.any(np.asarray(counts) < need):
            return FrameFit(None, None, (), counts, (), "no_frame")
        lines, rms, keep = fit_lines(edges.points, edges.side, config)
        inliers = tuple(int(v) for v in np.bincount(edges.side[keep], minlength=4))
        if (
            not np.all(np.isfinite(lines))
            or np.any(np.asarray(inliers) < need)
            or not np.all(rms <= config.max_line_rms_px)
        ):
            return FrameFit(None, None, tuple(float(v) for v in rms), counts, inliers, "no_frame")
        corners = corners_from_lines(lines)
        if not _valid_quad(corners, roi, green_area_px, config):
            return FrameFit(None, lines, tuple(float(v) for v in rms), counts, inliers, "no_frame")
    return FrameFit(corners, lines, tuple(float(v) for v in rms), counts, inliers, None, edges, keep, previous)


def _valid_quad(
    corners: np.ndarray, roi: tuple[int, int, int, int], green_area_px: float | None, config: LandmarkPipelineConfig
) -> bool:
    """A finite, convex, clockwise-on-screen quadrilateral inside the ROI with about the green blob's area."""
    if not np.all(np.isfinite(corners)):
        return False
    u0, v0, w, h = roi
    if (
        corners[:, 0].min() < u0 - 0.5
        or corners[:, 0].max() > u0 + w - 0.5
        or corners[:, 1].min() < v0 - 0.5
        or corners[:, 1].max() > v0 + h - 0.5
    ):
        return False
    e = corners[NEXT] - corners
    f = e[NEXT]
    if not np.all(e[:, 0] * f[:, 1] - e[:, 1] * f[:, 0] > 0.0):  # convex and clockwise on screen (v down)
        return False
    if green_area_px is not None and green_area_px > 0:
        ratio = _polygon_area(corners) / green_area_px
        if not 1.0 / config.max_area_ratio <= ratio <= config.max_area_ratio:
            return False
    return True


# ==================================================================================== step 3: code
@dataclass(frozen=True)
class CodeRead:
    """The code read in one ROI (step 3).

    Attributes:
        id: the landmark id (None unless ``valid``).
        valid: the cells read are exactly a codeword (upright or rotated), with few enough ambiguous cells.
        rotated: the sheet is upside down in the image: the corners given were BR, BL, TL, TR of the sheet.
        corners: (4, 2) the corners relabelled to the sheet's TL, TR, BR, BL (rolled by 2 when ``rotated``).
        bits: (ROWS, COLS) cells as read in the image's orientation (True = black).
        distance: Hamming distance to the nearest codeword (either orientation).
        nearest_id: that codeword's id (diagnostics; not a detection).
        green_level, black_level: grey levels of the sheet's green filling and black frame (medians).
        threshold: the black / green decision level.
        n_ambiguous: cells within ``ambiguity`` x contrast of the threshold.
        min_margin: smallest |cell - threshold| / contrast.
        cell_px: shorter side (pixels) of the smallest projected cell.
        reason: None, or "too_small", "no_frame", "low_contrast", "ambiguous_code", "invalid_code".
    """

    id: int | None
    valid: bool
    rotated: bool
    corners: np.ndarray
    bits: np.ndarray
    distance: int
    nearest_id: int
    green_level: float
    black_level: float
    threshold: float
    n_ambiguous: int
    min_margin: float
    cell_px: float
    reason: str | None


def _ring_points(x0: float, y0: float, x1: float, y1: float, n_side: int) -> np.ndarray:
    """Points along the rectangle [x0, x1] x [y0, y1] (inner-frame metres), n_side per side, not at corners."""
    t = (np.arange(n_side) + 0.5) / n_side
    top = np.column_stack([x0 + t * (x1 - x0), np.full(n_side, y0)])
    bottom = np.column_stack([x0 + t * (x1 - x0), np.full(n_side, y1)])
    left = np.column_stack([np.full(n_side, x0), y0 + t * (y1 - y0)])
    right = np.column_stack([np.full(n_side, x1), y0 + t * (y1 - y0)])
    return np.concatenate([top, right, bottom, left])


@functools.lru_cache(maxsize=16)
def _code_points(layout: LandmarkLayout, fraction: float) -> tuple[np.ndarray, tuple[int, int, int]]:
    """Inner-frame points (1, M, 2) sampled by :func:`read_code`, in this order: a 3 x 3 pattern spanning
    ``fraction`` of each cell around its centre (cells row-major), a ring in the middle of the green gap,
    a ring in the middle of the black frame band, then the four corners of every cell; and the counts of
    the first three groups."""
    cs = layout.cell_size
    ctr = layout.cell_centres()
    f = fraction / 2.0 * cs
    grid = np.array([[dx, dy] for dy in (-f, 0.0, f) for dx in (-f, 0.0, f)])
    cell_pts = (ctr[:, None, :] + grid[None, :, :]).reshape(-1, 2)
    iw, ih = layout.inner_frame_size
    gx, gy = layout.gap
    b = layout.frame_band
    green_pts = _ring_points(gx / 2.0, gy / 2.0, iw - gx / 2.0, ih - gy / 2.0, 6)
    black_pts = _ring_points(-b / 2.0, -b / 2.0, iw + b / 2.0, ih + b / 2.0, 6)
    boxes = layout.cell_boxes()
    cc = np.stack([boxes[:, [0, 1]], boxes[:, [2, 1]], boxes[:, [2, 3]], boxes[:, [0, 3]]], axis=1)
    pts = np.concatenate([cell_pts, green_pts, black_pts, cc.reshape(-1, 2)]).reshape(1, -1, 2)
    pts.setflags(write=False)
    return pts, (len(cell_pts), len(green_pts), len(black_pts))


def _sample(image: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """Bilinear samples of a 2-D image at pixel positions uv (..., 2)."""
    return bilinear(image, uv[..., 0], uv[..., 1])


def read_code(
    image: np.ndarray,
    corners: np.ndarray,
    layout: LandmarkLayout = DEFAULT_LAYOUT,
    config: LandmarkPipelineConfig = DEFAULT_CONFIG,
    offset: tuple[float, float] = (0.0, 0.0),
) -> CodeRead:
    """Step 3 (paper 2.2: "having determined the image coordinates of the landmark frame corners, one can
    establish the centres of chessboard fields, and read the landmark code").

    Args:
        image: grey (h, w) or RGB (h, w, 3) uint8 image (RGB is converted to grey); a window whose top-left
            pixel is at ``offset`` (u0, v0) of the image the ``corners`` refer to.
        corners: (4, 2) inner-frame corners TL, TR, BR, BL (image pixels).

    The homography of the four corners (``cv2.getPerspectiveTransform`` from the layout's inner-frame
    rectangle, metres) maps each cell's centre and a 3 x 3 pattern spanning ``cell_sample_fraction`` of the
    cell into the image; their mean grey level is the cell's value. The black / green threshold comes from
    the sheet itself: midway between the median of samples in the green gap around the grid and the median
    of samples in the middle of the black frame band (so it follows the lighting). The cells are decoded by
    :func:`vision.landmark.codec.decode` (exact codewords only: minimum distance 5 in both orientations, so
    1-4 misread cells give "invalid_code", never another id); a word that matches a codeword upside down
    means the sheet is rotated by 180 deg, and the corners are relabelled accordingly.
    """
    img = image if image.ndim == 2 else cv2.cvtColor(np.ascontiguousarray(image), cv2.COLOR_RGB2GRAY)
    q = np.asarray(corners, dtype=float).reshape(4, 2)
    q_local = (q - np.asarray(offset, dtype=float)).astype(np.float32)
    Hm = cv2.getPerspectiveTransform(layout.inner_corners().astype(np.float32), q_local)

    pts, (n_c, n_g, n_b) = _code_points(layout, config.cell_sample_fraction)
    all_px = cv2.perspectiveTransform(pts, Hm).reshape(-1, 2)
    corners_px = all_px[n_c + n_g + n_b :].reshape(-1, 4, 2)
    e = corners_px[:, NEXT, :] - corners_px
    cell_px = float(np.sqrt((e * e).sum(axis=2).min()))
    values = _sample(img, all_px[: n_c + n_g + n_b])
    cells = values[:n_c].reshape(-1, 9).mean(axis=1)
    green = float(np.median(values[n_c : n_c + n_g]))
    black = float(np.median(values[n_c + n_g :]))
    thr = 0.5 * (green + black)
    contrast = green - black
    bits = (cells < thr).reshape(ROWS, COLS)
    margin = np.abs(cells - thr) / contrast if contrast > 0 else np.zeros_like(cells)
    n_amb = int(np.count_nonzero(margin < config.ambiguity))
    res = decode(bits)

    def out(reason: str | None) -> CodeRead:
        valid = reason is None
        rotated = bool(res.rotated)
        rel = q[[2, 3, 0, 1]] if (valid and rotated) else q.copy()
        return CodeRead(
            res.id if valid else None,
            valid,
            rotated,
            rel,
            bits,
            int(res.distance),
            int(res.nearest_id),
            green,
            black,
            thr,
            n_amb,
            float(margin.min()),
            cell_px,
            reason,
        )

    if cell_px < config.min_cell_px:
        return out("too_small")
    if black > config.max_black_ratio * green:  # no black band around the green: not a landmark frame
        return out("no_frame")
    if contrast < config.min_contrast:
        return out("low_contrast")
    if not res.valid:
        return out("invalid_code")
    if n_amb > config.max_ambiguous_cells:
        return out("ambiguous_code")
    return out(None)


# ==================================================================================== step 4: P
def _pitch(pixel_pitch: float | tuple[float, float]) -> tuple[float, float]:
    if isinstance(pixel_pitch, int | float):
        return float(pixel_pitch), float(pixel_pitch)
    px, py = pixel_pitch
    return float(px), float(py)


def ccd_corners(corners_px: np.ndarray, K: PinholeIntrinsics, pixel_pitch: float | tuple[float, float]) -> np.ndarray:
    """Corners (..., 4, 2) on the CCD in metres relative to the principal point: x = (u - cx) pitch_u,
    y = (v - cy) pitch_v (x right, y down, as the image)."""
    pu, pv = _pitch(pixel_pitch)
    c = np.asarray(corners_px, dtype=float)
    return np.stack([(c[..., 0] - K.cx) * pu, (c[..., 1] - K.cy) * pv], axis=-1)


def measurement_vector(
    corners_px: np.ndarray, K: PinholeIntrinsics, pixel_pitch: float | tuple[float, float] | None = None
) -> np.ndarray:
    """Step 4 (paper 2.2): P = [x1, y1, x2, y2] (metres on the CCD) from the inner-frame corners TL, TR,
    BR, BL in pixels: "the x-coordinates (x1 and x2) of the centres of the left and right frame edge, and
    the half-lengths (y1 and y2) of the vertical left and right landmark frame edge"
    (:func:`uncertainty.landmark.measurement_from_corners` on :func:`ccd_corners`). ``pixel_pitch`` (m,
    scalar or (u, v)) defaults to square pixels of 1 / fx metres per pixel at unit focal length -- pass
    the CCD's real pitch (CCD size / resolution) to get metres."""
    pitch = (1.0 / K.fx, 1.0 / K.fy) if pixel_pitch is None else pixel_pitch
    return np.asarray(measurement_from_corners(ccd_corners(corners_px, K, pitch)), dtype=float)


# ==================================================================================== step 5: all
@dataclass
class LandmarkDetection:
    """One landmark read in an image (a valid code).

    Attributes:
        id: the landmark id read from the code.
        pose: robot pose [x, y, theta] in the world, or None (``reason`` says why: "unknown_id" for an id the
            scenario does not list, "blurred" for a frame outside the calibration's sharpness
            (:mod:`vision.landmark.sharpness`), "compressed" for a block-coded frame whose coding is not
            identified (:mod:`vision.landmark.coding`), "bad_geometry", "inconsistent" for a landmark read twice in
            the frame or whose pose another landmark's contradicts): by the sheet estimator (all the sheet's
            edges, :mod:`uncertainty.sheet`) or the paper's (eq. 9-13 with the camera mounting), see ``estimator``.
        cov: 3x3 covariance of ``pose``, ``cov_frame + cov_sys`` (sheet estimator) or eq. 24-29 (paper's).
        area95_cm2: area of its 95 % position ellipse (cm²), or None.
        corners_px: (4, 2) inner-frame corners TL, TR, BR, BL of the SHEET (relabelled if ``rotated``).
        rotated: the sheet appears upside down in the image (hung upside down: its frame's outline is that of
            an upright sheet, so ``pose`` is computed from the corners in image order, not these).
        reason: None, or why there is no pose.
        diagnostics: ROI, edge points and line fit residuals per side, code read details, P and L, the sheet
            fit (cost, points, modes), the sharpness check (``sharpness``: the measured edge spread, per side and
            the calibration's, the derived extra edge offsets and their uncertainty, the ROI's blockiness and, for
            a block-coded frame, the estimated JPEG quality and the coding offsets' standard deviations).
        cov_frame, cov_sys: the per-frame and systematic parts of ``cov`` (sheet estimator;
            :mod:`uncertainty.sheet_errors`); None for the paper's estimator, whose model has one level.
        estimator: "sheet" or "paper".
    """

    id: int
    pose: np.ndarray | None
    cov: np.ndarray | None
    area95_cm2: float | None
    corners_px: np.ndarray
    rotated: bool
    reason: str | None = None
    diagnostics: dict[str, Any] = field(default_factory=dict)
    cov_frame: np.ndarray | None = None
    cov_sys: np.ndarray | None = None
    estimator: str = "sheet"

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready record (``id``, ``estimator``, ``pose``, ``cov``, ``cov_frame``, ``cov_sys``,
        ``area95_cm2``, ``corners_px``, ``rotated``, ``reason``, ``diagnostics``)."""

        def matrix(m: np.ndarray | None) -> list | None:
            return None if m is None else np.asarray(m, dtype=float).tolist()

        return {
            "id": int(self.id),
            "estimator": self.estimator,
            "pose": None if self.pose is None else [float(v) for v in self.pose],
            "cov": matrix(self.cov),
            "cov_frame": matrix(self.cov_frame),
            "cov_sys": matrix(self.cov_sys),
            "area95_cm2": None if self.area95_cm2 is None else float(self.area95_cm2),
            "corners_px": np.round(np.asarray(self.corners_px, dtype=float), 4).tolist(),
            "rotated": bool(self.rotated),
            "reason": self.reason,
            "diagnostics": jsonable(self.diagnostics),
        }


@dataclass
class LandmarkResult:
    """Result of :func:`detect_landmarks` on one image.

    Attributes:
        ok: at least one detection has a pose.
        reason: None when ``ok``; else the furthest step any candidate reached before it failed
            (:data:`REASONS`: "no_green_region", "truncated", "no_frame", "too_small", "low_contrast",
            "ambiguous_code", "invalid_code", "unknown_id", "blurred", "compressed", "bad_geometry",
            "inconsistent").
        detections: every valid code read (with or without a pose), largest first.
        rejected: the candidates that failed: ROI, reason (one of :data:`REASONS`, or "duplicate" for a second
            ROI around a frame already found) and what was measured.
        timings_ms: time per step (ms), summed over candidates.
    """

    ok: bool
    reason: str | None
    detections: list[LandmarkDetection]
    rejected: list[dict[str, Any]] = field(default_factory=list)
    timings_ms: dict[str, float] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready record (``ok``, ``reason``, ``detections``, ``rejected``, ``timings_ms``)."""
        return {
            "ok": bool(self.ok),
            "reason": self.reason,
            "detections": [d.to_dict() for d in self.detections],
            "rejected": jsonable(self.rejected),
            "timings_ms": {k: round(float(v), 4) for k, v in self.timings_ms.items()},
        }


def _same_quad(a: np.ndarray, b: np.ndarray, tol_px: float = 2.0) -> bool:
    """Two quadrilaterals with the same corner set (in any labelling), within ``tol_px``."""
    d = np.linalg.norm(a[:, None, :] - b[None, :, :], axis=2)
    return bool(np.all(d.min(axis=1) < tol_px))


def _rank(reason: str) -> int:
    return REASONS.index(reason) if reason in REASONS else -1


def detect_landmarks(
    rgb: np.ndarray,
    K: PinholeIntrinsics,
    pixel_pitch: float | tuple[float, float],
    focal: float,
    mount: Any,
    landmark_poses: Mapping[int, Any],
    layout: LandmarkLayout = DEFAULT_LAYOUT,
    config: LandmarkPipelineConfig = DEFAULT_CONFIG,
    sigma_px: float = 1.0,
    *,
    estimator: str = "sheet",
    sheet_model: SheetModel | Mapping[int, SheetModel] | None = None,
) -> LandmarkResult:
    """Steps 1-5 (paper 2.2, 3.3) on one RGB image: every coded landmark in view, its id, inner-frame
    corners, the robot pose from it and the pose's predicted covariance.

    Args:
        rgb: (H, W, 3) uint8 RGB image of the camera ``K`` (same size).
        K: the camera's intrinsics (pixels), :class:`vision.pinhole.PinholeIntrinsics`.
        pixel_pitch: CCD pixel size (m), scalar or (u, v) (eq. 25-26: sigma = pixel size).
        focal: focal length (m), the paper's lambda.
        mount: the camera's mounting on the robot, :class:`uncertainty.onboard_camera.CameraMount` (x, y, yaw; the
            sheet estimator also reads its height z and pitch).
        landmark_poses: id -> ``[x, y, theta]`` or ``[x, y, theta, z]`` of the landmarks known a priori
            (theta = the outward normal, z the sheet centre's height; without z the sheet estimator takes the
            camera's height); an id read but not listed gives a detection with ``pose`` None and reason
            "unknown_id".
        sigma_px: the primary uncertainty of the paper's model, pixels (1 pixel in the paper).
        estimator: "sheet" (default): the robot pose fitted to all the sheet's edges, inner and outer frame
            (:mod:`uncertainty.sheet`), with ``cov = cov_frame + cov_sys`` (:mod:`uncertainty.sheet_errors`);
            "paper": eq. 9-13 on the four inner corners with the covariance of eq. 24-29.
        sheet_model: what the sheet estimator knows of its errors (:class:`uncertainty.sheet_errors.SheetModel`,
            or one per landmark id):
            the calibrated per-frame edge noise (the weights and ``cov_frame``; without it each edge's noise is
            estimated from its line fit's residuals) and the standard deviations of what the estimator takes as
            known but an installation may get wrong (landmark placement, camera mount, edge offsets), for
            ``cov_sys``; None: residual-based weights and no systematic part.

    Paper: L (eq. 9-10, with v_l the physical half-length of the inner frame's vertical edge), the pose (eq.
    12-13 corrected) and C_R = J_L J_P C_P J_P^T J_L^T (eq. 24-29) come from :mod:`uncertainty.landmark`.
    Sheet: the outer frame edges are found from the inner corners (:func:`find_outer_frame`); the fit starts
    from the paper's pose and then from the mirror image of the best solution
    (:func:`uncertainty.landmark.mirror_pose`: the sign of the sheet's yaw is the weakly observed direction,
    and the paper's yaw can put the start face on, between the two modes); when both end in distinct minima
    whose costs do not rule one out, ``cov_frame`` is the second moment of the two-mode mixture about the
    reported (better) mode, so the covariance covers the ambiguity (:func:`_mixture`). A fit
    whose RMS residual exceeds ``config.max_pose_rms_px``, or with ``sheet_model`` whose cost exceeds
    ``config.max_fit_excess`` times what the edges' noise and systematic offsets let it reach (:func:`fit_excess`),
    is "bad_geometry": the edges do not fit the sheet that was decoded. Located
    detections that cannot all be right -- an id read twice, robot poses that disagree beyond
    :data:`INCONSISTENT_D2` -- are "inconsistent" (:func:`_refuse_inconsistent`). Ordinary failures are reported in
    the result; ValueError for an image that is not (H, W,
    3) uint8 or not of the camera's size, or an unknown ``estimator``.
    """
    t_start = time.perf_counter()
    if estimator not in ESTIMATORS:
        raise ValueError(f"estimator must be one of {ESTIMATORS}, got {estimator!r}")
    img = check_rgb(rgb, K)
    timings = {"segment": 0.0, "edges": 0.0, "code": 0.0, "pose": 0.0}
    t0 = time.perf_counter()
    regions = green_regions(img, config)
    timings["segment"] += (time.perf_counter() - t0) * 1e3
    detections: list[LandmarkDetection] = []
    rejected: list[dict[str, Any]] = []
    best_reason = "no_green_region"
    seen: list[np.ndarray] = []

    def reject(region: GreenRegion, reason: str, **extra: Any) -> None:
        nonlocal best_reason
        rejected.append({"roi": list(region.roi), "reason": reason, **extra})
        if _rank(reason) > _rank(best_reason):
            best_reason = reason

    for region in regions:
        if region.truncated:
            reject(region, "truncated")
            continue
        t0 = time.perf_counter()
        region, roi_mask = settle_roi(img, region, config)
        if region.truncated:
            timings["edges"] += (time.perf_counter() - t0) * 1e3
            reject(region, "truncated")
            continue
        crop = region.crop(img)
        grey = cv2.cvtColor(crop, cv2.COLOR_RGB2GRAY)
        edge_img = grey if config.edge_channel == "grey" else green_chroma(crop)
        bx, by, bw, bh = region.bbox
        fit = find_inner_frame(edge_img, region.roi, roi_mask, layout, config, centre=(bx + 0.5 * bw, by + 0.5 * bh))
        timings["edges"] += (time.perf_counter() - t0) * 1e3
        if fit.corners is None:
            reject(region, fit.reason or "no_frame", edge_points=list(fit.n_points))
            continue
        if any(_same_quad(fit.corners, other) for other in seen):
            rejected.append({"roi": list(region.roi), "reason": "duplicate"})
            continue
        seen.append(fit.corners)
        t0 = time.perf_counter()
        code = read_code(grey, fit.corners, layout, config, offset=(region.roi[0], region.roi[1]))
        timings["code"] += (time.perf_counter() - t0) * 1e3
        code_diag = {
            "distance": code.distance,
            "nearest_id": code.nearest_id,
            "bits": code.bits.astype(int).tolist(),
            "green_level": code.green_level,
            "black_level": code.black_level,
            "threshold": code.threshold,
            "n_ambiguous": code.n_ambiguous,
            "min_margin": code.min_margin,
            "cell_px": code.cell_px,
        }
        if not code.valid:
            reject(region, code.reason or "invalid_code", corners_px=fit.corners, code=code_diag)
            continue
        assert code.id is not None  # code.valid: read_code gives the id
        t0 = time.perf_counter()
        diag: dict[str, Any] = {
            "roi": list(region.roi),
            "green_area_px": region.area_px,
            "edge_points": list(fit.n_points),
            "edge_inliers": list(fit.n_inliers),
            "line_rms_px": list(fit.rms_px),
            "code": code_diag,
        }
        det = LandmarkDetection(
            int(code.id), None, None, None, code.corners, code.rotated, None, diag, estimator=estimator
        )
        # the frame is point-symmetric about the sheet's centre: a sheet hung upside down has the outline of an
        # upright one, so the pose comes from the corners and sides in image order (the relabelled ones would
        # put the camera behind the wall)
        _pose(det, fit.corners, K, pixel_pitch, focal, mount, landmark_poses, layout, sigma_px)
        if estimator == "sheet" and det.pose is not None:
            clipped = quiet_zone_clipped(crop, region.roi, fit.corners, layout, config)
            outer = _CLIPPED if clipped else find_outer_frame(edge_img, region.roi, fit.corners, layout, config)
            diag["quiet_zone_clipped"] = clipped
            model = sheet_model.get(det.id) if isinstance(sheet_model, Mapping) else sheet_model
            noise_px = _resensed_noise(edge_img, crop, region.roi, (fit, outer), model, config)
            band = local_band_widths_px(fit.corners, layout)
            spread = measure_spread(band_profiles(edge_img, region.roi, fit, band, layout, config))
            coding = frame_coding(crop, edge_img, region.roi, (fit, outer), config, config.edge_channel == "grey")
            if lost := sides_without_band(spread):
                _bad_geometry(det, f"no black band and white quiet zone beyond side(s) {lost}: not the sheet's edge")
            else:
                _sheet_pose(
                    det, fit, outer, K, mount, landmark_poses[det.id], layout, config, model, noise_px, spread, coding
                )
        timings["pose"] += (time.perf_counter() - t0) * 1e3
        if det.reason is not None and _rank(det.reason) > _rank(best_reason):
            best_reason = det.reason
        detections.append(det)

    if _refuse_inconsistent(detections):
        best_reason = "inconsistent"
    ok = any(d.pose is not None for d in detections)
    timings["total"] = (time.perf_counter() - t_start) * 1e3
    return LandmarkResult(ok, None if ok else best_reason, detections, rejected, timings)


def _pose(
    det: LandmarkDetection,
    corners_px: np.ndarray,
    K: PinholeIntrinsics,
    pixel_pitch: float | tuple[float, float],
    focal: float,
    mount: Any,
    landmark_poses: Mapping[int, Any],
    layout: LandmarkLayout,
    sigma_px: float,
) -> None:
    """Fill a detection's P, L, pose and covariance (eq. 9-13, 24-29) from the inner-frame ``corners_px`` in
    image order (TL, TR, BR, BL on screen), or its reason."""
    v_l = layout.inner_frame_size[1] / 2.0
    P = measurement_vector(corners_px, K, pixel_pitch)
    det.diagnostics["P_m"] = P
    L = np.asarray(landmark_vector(P, focal, v_l), dtype=float)
    det.diagnostics["L"] = L
    if det.id not in landmark_poses:
        det.reason = "unknown_id"
        return
    X_L, _ = _known_landmark(landmark_poses[det.id])
    C_P = np.asarray(primary_covariance(_pitch(pixel_pitch), sigma_px), dtype=float)
    try:
        X_R, C_R = landmark_covariance(P, C_P, focal, v_l, X_L, mount)
        X_R = np.asarray(X_R, dtype=float)
        C_R = np.asarray(C_R, dtype=float)
        if not (np.all(np.isfinite(X_R)) and np.all(np.isfinite(C_R)) and np.all(np.isfinite(L))):
            raise ValueError("non-finite pose or covariance")
        det.area95_cm2 = float(area95(C_R)) * 1e4
    except (ValueError, np.linalg.LinAlgError, FloatingPointError) as exc:
        det.reason = "bad_geometry"
        det.diagnostics["geometry_error"] = str(exc)
        return
    det.pose = X_R
    det.cov = C_R


def _known_landmark(value: Any) -> tuple[np.ndarray, float | None]:
    """``([x, y, theta], z or None)`` of a ``landmark_poses`` entry."""
    a = np.asarray(value, dtype=float).ravel()
    if a.shape not in ((3,), (4,)) or not np.all(np.isfinite(a)):
        raise ValueError(f"a landmark pose must be a finite [x, y, theta] or [x, y, theta, z], got {value!r}")
    return a[:3], (float(a[3]) if a.size == 4 else None)


@functools.lru_cache(maxsize=8)
def sheet_edges(layout: LandmarkLayout = DEFAULT_LAYOUT, t_range: tuple[float, float] = (0.12, 0.88)) -> SheetEdges:
    """The sheet's edges for :mod:`uncertainty.sheet`: the inner frame's four sides (edges 0-3: top, right,
    bottom, left) and the outer frame's (4-7), centred on the sheet."""
    return SheetEdges.rectangles({"inner": layout.inner_frame_size, "outer": layout.outer_frame_size}, t_range)


def sheet_camera(K: PinholeIntrinsics, mount: Any) -> SheetCamera:
    """The estimator's camera: intrinsics ``K`` and the mount (x, y, z, yaw, pitch) of a ``CameraMount``."""
    return SheetCamera(
        K.fx,
        K.fy,
        K.cx,
        K.cy,
        float(mount.x),
        float(mount.y),
        float(getattr(mount, "z", 0.0)),
        float(mount.yaw),
        float(getattr(mount, "pitch", 0.0)),
    )


MAX_BLURRED_UNIT_VARIANCE = 6.0
"""A frame blurrier than the calibration's whose sheet fit leaves a variance of unit weight (cost per degree of
freedom) above this is refused ("blurred"): its edges are not the blurred band the derived bias models (300
sharp fixes at 0.8-3 m: median 1.23, largest 1.96; at 2 px of blur the frontal views 1.9 m away that took a wrong
yaw mode, 15-20 cm off, left 8.9-14)."""

#: Floor (pixels) of an edge's noise estimated from its line fit's residuals.
EDGE_SIGMA_FLOOR_PX = 0.01


def band_widths_px(inner_corners: np.ndarray, layout: LandmarkLayout = DEFAULT_LAYOUT) -> np.ndarray:
    """(4,) the black frame band's width in the image (pixels) across each side (top, right, bottom, left) of
    the inner frame with the corners ``inner_corners`` (4, 2): the band's width times the sheet's image scale
    across that side. What the edge detector's response depends on (:class:`uncertainty.sheet_errors.
    EdgeResponse`)."""
    return _perpendicular_scales(np.asarray(inner_corners, dtype=float), layout) * layout.frame_band


def local_band_widths_px(inner_corners: np.ndarray, layout: LandmarkLayout = DEFAULT_LAYOUT) -> np.ndarray:
    """(4,) the black frame band's width in the image (pixels) at the middle of each side (top, right, bottom,
    left) of the inner frame with the corners ``inner_corners`` (4, 2): the distance from the inner side's line to
    the midpoint of the outer frame's side that the sheet's homography predicts (:func:`predicted_outer_quad`),
    exact under perspective, where :func:`band_widths_px` takes one scale for both opposite sides."""
    inner = np.asarray(inner_corners, dtype=float)
    outer = predicted_outer_quad(inner, layout)
    mid = 0.5 * (outer + outer[NEXT])
    d = inner[NEXT] - inner
    n = np.stack([d[:, 1], -d[:, 0]], axis=1) / np.linalg.norm(d, axis=1, keepdims=True)
    return np.abs(np.einsum("ij,ij->i", mid - inner, n))


def edge_phases(fit: FrameFit) -> np.ndarray:
    """(4,) complex: per side, the mean of ``exp(2 pi i phi)`` over its inlier points, ``phi`` the sub-pixel phase
    of the point's coordinate across the side (u for a side nearer vertical, v otherwise; pixel centres at
    integers). Its modulus is 1 for a side that keeps one phase along its length (an upright edge seen without
    roll) and ~0 for one that crosses the pixel grid; its angle is that phase (:meth:`EdgeNoise.sigma`)."""
    assert fit.edges is not None and fit.lines is not None
    keep = fit.inliers
    side = fit.edges.side[keep]
    pts = fit.edges.points[keep]
    across = np.abs(np.asarray(fit.lines)[:, 0]) >= np.abs(np.asarray(fit.lines)[:, 1])  # normal nearer u
    coord = np.where(across[side], pts[:, 0], pts[:, 1])
    z = np.exp(2j * np.pi * coord)
    count = np.maximum(np.bincount(side, minlength=4), 1)
    return (
        np.bincount(side, weights=z.real, minlength=4) + 1j * np.bincount(side, weights=z.imag, minlength=4)
    ) / count


def _coherence(inner: FrameFit, outer: FrameFit) -> np.ndarray:
    """(8,) how well each edge of the inner and the outer frame keeps one sub-pixel phase along its length:
    ``|z|`` of :func:`edge_phases` (0 for the outer ones where the outer frame was not found)."""
    found = outer.corners is not None and outer.edges is not None
    return np.abs(np.concatenate([edge_phases(inner), edge_phases(outer) if found else np.zeros(4)]))


def _edge_sigma(fit: FrameFit, noise: EdgeNoise | None, outer: bool, config: LandmarkPipelineConfig) -> np.ndarray:
    """(4,) edge-point noise per side (pixels): from the calibrated ``noise`` at each side's gradient strength,
    centroid window and sub-pixel phase (:meth:`EdgeNoise.sigma`, :func:`edge_phases`) or, without it, the line
    fit's inlier RMS with the small-sample correction ``sqrt(n / (n - 2))`` (two line parameters); floored at
    :data:`EDGE_SIGMA_FLOOR_PX`."""
    if noise is not None:
        assert fit.edges is not None  # the caller passes found frames only
        keep = fit.inliers
        side = fit.edges.side[keep]
        strength = np.bincount(side, weights=fit.edges.strength[keep], minlength=4) / np.maximum(
            np.bincount(side, minlength=4), 1
        )
        wide = config.is_wide(fit.edges.window_px)
        sigma = noise.sigma(strength, np.full(4, outer), wide, edge_phases(fit))
        return np.maximum(sigma, EDGE_SIGMA_FLOOR_PX)
    n = np.asarray(fit.n_inliers, dtype=float)
    rms = np.asarray(fit.rms_px, dtype=float)
    return np.maximum(rms * np.sqrt(n / np.maximum(n - 2.0, 1.0)), EDGE_SIGMA_FLOOR_PX)


def _resensed_noise(
    edge_img: np.ndarray,
    crop: np.ndarray,
    roi: tuple[int, int, int, int],
    frames: tuple[FrameFit, FrameFit],
    model: SheetModel | None,
    config: LandmarkPipelineConfig,
) -> np.ndarray | None:
    """(8,) the edge-point noise of the inner (0-3) and outer (4-7) sides as re-sensing the ROI's grey image
    ``edge_img`` measures it (:func:`vision.landmark.resense.edge_point_noise`; NaN where not measured), with
    the pixel noise of the camera's ``model.pixel_noise`` at the ROI's colour pixels ``crop``; None when the
    pixel noise is unknown, ``config.noise_draws`` is 0 or the edges are not searched on the grey image."""
    if model is None or model.pixel_noise is None or config.noise_draws == 0 or config.edge_channel != "grey":
        return None
    pixels = crop if model.pixel_noise.channel_weights is not None else crop[..., 0]
    variance = model.pixel_noise.grey_variance(pixels)
    rng = image_rng(edge_img)
    out = np.full(8, np.nan)
    for frame, base in zip(frames, (0, 4), strict=True):
        if frame.corners is not None and frame.edges is not None:
            out[base : base + 4] = edge_point_noise(edge_img, variance, roi, frame, config, rng)
    return out


def _sheet_pose(
    det: LandmarkDetection,
    inner: FrameFit,
    outer: FrameFit,
    K: PinholeIntrinsics,
    mount: Any,
    landmark: Any,
    layout: LandmarkLayout,
    config: LandmarkPipelineConfig,
    model: SheetModel | None,
    noise_px: np.ndarray | None = None,
    spread: FrameSpread | None = None,
    coding: BlockCoding | None = None,
) -> None:
    """Replace the paper's pose of ``det`` by the sheet estimator's (module :mod:`uncertainty.sheet`), with
    ``cov_frame`` and ``cov_sys`` (:func:`detect_landmarks` explains the modes and the geometry check). The fit
    weighs each edge by its modelled noise (:func:`_edge_sigma`); ``noise_px`` (8,), the noise re-sensing
    measured (:func:`_resensed_noise`), scaled by the model's calibrated correction at the band's median width
    (:class:`uncertainty.sheet_errors.ResenseCorrection`: a factor of the whole ``cov_frame``), replaces it in
    ``cov_frame`` where it is finite. The frame's measured edge ``spread`` adds, where it is blurrier than the
    calibration's frames, the edge detector's extra bias to the response's offsets and its uncertainty to the
    systematic edge offsets, or refuses the frame as "blurred"; a block-coded frame's ``coding``
    (:func:`vision.landmark.coding.frame_coding`) adds the coding offsets' standard deviations to those systematic
    edge offsets, or refuses it as "compressed" where the coding is not identified (:func:`_blur_terms`). A blurrier
    or block-coded frame in which the fit finds two poses whose costs these offsets' uncertainty can swap
    (:func:`vision.landmark.offsets_seen.confused_modes`), or whose residuals exceed
    :data:`MAX_BLURRED_UNIT_VARIANCE` times the edges' noise, is refused too ("blurred", or "compressed" for a
    block-coded frame). With the camera's ``model``, a fit whose cost exceeds ``config.max_fit_excess`` times what
    the edges' noise and systematic offsets let it reach (:func:`fit_excess`) is "bad_geometry": a part of the
    sheet is hidden, or it is not flat; the edges that keep one sub-pixel phase carry the sampling-phase bound of a
    camera unlike the calibration's in their systematic offsets (:mod:`vision.landmark.phase_bound`, scaled by
    :func:`_coherence`); edge offsets beyond the model's that the edges' mean residuals show
    (:func:`vision.landmark.offsets_seen.seen_edge_offset`) join the systematic ones, and modes whose order all
    these offsets can swap weigh alike in ``cov_frame`` (:func:`_mixture`)."""
    assert det.pose is not None and inner.corners is not None  # the caller: the paper's pose from a found frame
    X_L, z_l = _known_landmark(landmark)
    cam = sheet_camera(K, mount)
    z_l = cam.z if z_l is None else z_l
    edges = sheet_edges(layout, config.scan_t_range)
    pts, lab, sigma = [], [], np.full(len(edges), np.inf)
    band = np.zeros(len(edges))  # the band's width in the image across each edge
    band_px = band_widths_px(inner.corners, layout)
    for frame, base in ((inner, 0), (outer, 4)):
        if frame.corners is None or frame.edges is None:
            continue
        keep = frame.inliers
        pts.append(frame.edges.points[keep])
        lab.append(base + frame.edges.side[keep])  # image side k is sheet edge k (see detect_landmarks)
        label = base + np.arange(4)
        sigma[label] = _edge_sigma(frame, None if model is None else model.noise, base == 4, config)
        band[label] = band_px
    points, labels = np.concatenate(pts), np.concatenate(lab)
    use = np.isfinite(sigma)
    outer_edge = np.arange(len(edges)) >= 4
    response = None if model is None else model.response
    blur = _blur_terms(det, spread, coding, inner, outer, model, config)
    if blur.reason is not None:
        sharp = det.diagnostics["sharpness"]
        _refuse(det, blur.reason, f"edge spread {sharp['spread_px']:.2f} px, blockiness {sharp['blockiness']:.3f}")
        return
    degraded = "compressed" if coding is not None and coding.coded else "blurred"
    backdrop = _backdrop_terms(det, spread, inner, outer, band_px, model, config)
    extra_offset, extra_sigma = blur.offset_px, blur.sigma_px
    if backdrop is not None:
        extra_offset, extra_sigma = extra_offset + backdrop.offset_px, np.hypot(extra_sigma, backdrop.sigma_px)
    offset = None if response is None else np.where(use, response.offsets(band, outer_edge) + extra_offset, 0.0)
    factor = 1.0
    if noise_px is not None and model is not None and model.resense is not None:
        factor = float(model.resense.at(np.median(band_px)))
        noise_px = noise_px * math.sqrt(factor)
    noise = sigma if noise_px is None else np.where(use & np.isfinite(noise_px), noise_px, sigma)
    noise = np.where(use, np.maximum(noise, EDGE_SIGMA_FLOOR_PX), sigma)
    view = CameraMount(mount.x, mount.y, mount.yaw)
    try:
        fit = estimate_pose(
            points,
            labels,
            sigma,
            det.pose[None],
            X_L,
            z_l,
            edges,
            cam,
            pitch_sigma=None if model is None else model.pitch_sigma,
            offset_px=offset,
            noise_px=None if noise_px is None else noise,
            mirror=lambda pose: mirror_pose(X_L, pose, view),
        )
    except (ValueError, np.linalg.LinAlgError) as exc:
        _bad_geometry(det, str(exc))
        return
    r = residuals(fit.pose, X_L, z_l, edges, cam.shift(pitch=fit.pitch), points, labels, offset)
    rms = float(np.sqrt(np.mean(r * r)))
    weights_px = np.where(use, sigma, 1.0)
    det.diagnostics["sheet"] = {
        "outer_found": outer.corners is not None,
        "outer_rms_px": list(outer.rms_px),
        "band_px": [float(v) for v in band_px],
        "edges": {"inner": _edge_summary(inner), "outer": _edge_summary(outer)},
        "n_points": fit.n_points,
        "cost": fit.cost,
        "rms_px": rms,
        "iterations": fit.iterations,
        "converged": fit.converged,
        "pitch_rad": fit.pitch,
        "sigma_px": [None if not np.isfinite(v) else float(v) for v in sigma],
        "noise_px": None if noise_px is None else [None if not np.isfinite(v) else float(v) for v in noise],
        "noise_source": "model" if noise_px is None else "resensed",
        "resense_factor": factor,
        "paper_pose": [float(v) for v in det.pose],
    }
    if not (fit.converged and rms <= config.max_pose_rms_px and np.all(np.isfinite(fit.cov))):
        _bad_geometry(det, f"the sheet's edges do not fit: RMS residual {rms:.3f} px, converged {fit.converged}")
        return
    shifted = cam.shift(pitch=fit.pitch)

    def resid(pose: np.ndarray) -> np.ndarray:
        return residuals(pose, X_L, z_l, edges, shifted, points, labels, offset)

    s2 = fit.cost / max(fit.n_points - 3, 1)
    # the detector's own edge offsets beside the declared ones (cov_sys: uncertainty.sheet_errors.systematic_covariance)
    edge_own = None if response is None else np.hypot(response.systematic(band, outer_edge), extra_sigma)
    if edge_own is not None:  # a camera unlike the calibration's samples edges that keep one phase worse
        edge_own = np.hypot(edge_own, coherent_phase_excess(band, outer_edge, _coherence(inner, outer)))
    edge_sys = np.zeros(len(edges)) if edge_own is None else edge_own
    if model is not None:
        edge_sys = np.hypot(model.systematics.edge_offset_px, edge_sys)
        excess = fit_excess(fit.cost, labels, sigma, noise, edge_sys)
        det.diagnostics["sheet"]["fit_excess"] = excess
        if excess > config.max_fit_excess:
            _bad_geometry(
                det,
                f"the sheet's edges fit {excess:.1f} x worse than their noise and offsets allow (at most "
                f"{config.max_fit_excess:g}): a part of the sheet is hidden, or it is not flat",
            )
            return
    if degraded == "blurred" and np.any(blur.sigma_px > 0) and s2 > MAX_BLURRED_UNIT_VARIANCE:
        _refuse(det, degraded, f"the edges of a {degraded} frame fit {s2:.1f} x their noise")
        return
    blur_confused = len(fit.modes) > 1 and np.any(blur.sigma_px > 0)
    if blur_confused and len(confused_modes(fit.modes, blur.sigma_px, labels, sigma, resid, whole_cost=True)) > 1:
        _refuse(det, degraded, f"two poses fit the edges of a {degraded} frame")
        return
    # offsets beyond the model's, seen in the edges' mean residuals, join the systematic ones (module offsets_seen)
    seen = 0.0 if model is None else seen_edge_offset(r, labels, noise, edge_sys)
    det.diagnostics["sheet"]["seen_offset_px"] = seen
    if seen > 0.0:
        edge_own = np.hypot(0.0 if edge_own is None else edge_own, seen)
        edge_sys = np.hypot(edge_sys, seen)
    even = [] if len(fit.modes) < 2 else confused_modes(fit.modes, edge_sys, labels, sigma, resid)
    cov_frame, weights = _mixture(fit, even)
    det.diagnostics["sheet"]["modes"] = [
        {"pose": m.tolist(), "cost": c, "weight": w} for (m, c), w in zip(fit.modes, weights, strict=True)
    ]
    cov_sys = (
        np.zeros((3, 3))
        if model is None
        else systematic_covariance(
            fit.pose,
            X_L,
            z_l,
            edges,
            cam,
            weights_px,
            model.systematics,
            use=use,
            pitch_sigma=model.pitch_sigma,
            edge_px=edge_own,
        )[0]
    )
    det.pose, det.cov_frame, det.cov_sys = fit.pose, cov_frame, cov_sys
    det.cov = cov_frame + cov_sys
    det.area95_cm2 = float(area95(det.cov)) * 1e4


def _edge_summary(fit: FrameFit) -> dict[str, Any] | None:
    """Per side (image order top, right, bottom, left): the fitted line [a, b, c], its inliers, their RMS
    distance, mean gradient strength (grey levels per pixel), centroid window half-width (pixels) and sub-pixel
    phase [re, im] (:func:`edge_phases`) -- for the on-board camera's noise calibration."""
    if fit.corners is None or fit.edges is None:
        return None
    keep = fit.inliers
    side = fit.edges.side[keep]
    strength = np.bincount(side, weights=fit.edges.strength[keep], minlength=4) / np.maximum(
        np.bincount(side, minlength=4), 1
    )
    return {
        "lines": np.asarray(fit.lines).tolist(),
        "n_inliers": list(fit.n_inliers),
        "rms_px": list(fit.rms_px),
        "strength": strength.tolist(),
        "window_px": list(fit.edges.window_px),
        "corners_px": np.asarray(fit.corners).tolist(),
        "phase": [[float(z.real), float(z.imag)] for z in edge_phases(fit)],
    }


def _mixture(fit: SheetFit, even: Sequence[int] = ()) -> tuple[np.ndarray, list[float]]:
    """The covariance of the fit about its best mode and the modes' weights: with one mode ``fit.cov``; with
    several, weights ``exp(-(cost_i - cost_best) / (2 s^2))`` (normalised) and ``sum_i w_i (C + d_i d_i^T)``,
    ``d_i`` the mode's offset from the best (``C`` the fit's covariance, the same at nearby minima). The modes
    ``even`` (indices, the best among them: :func:`vision.landmark.offsets_seen.confused_modes`) whose order the
    edges' systematic offsets can swap weigh as the best one.

    ``s^2 = max(1, cost_best / (n_points - 3))`` is the fit's variance of unit weight: the residuals of a
    sheet's edges carry its fixed errors (sub-pixel edge offsets, the installation's placement), typically
    2-4 times the per-frame noise the weights assume, and such errors shift the two modes' costs alike, so a
    cost difference is judged against the residuals' actual scale (measured on a sheet 5.8 m away, 12 deg off its
    normal: the true mode's cost 10.4 above its mirror's with ``s^2`` = 3.9; unscaled the true mode's weight was
    0.005 and the fix a confident ellipse 2.4 m off, scaled it is 0.21 and the ellipse covers both)."""
    costs = np.array([c for _, c in fit.modes])
    scale = max(1.0, fit.cost / max(fit.n_points - 3, 1))
    w = np.exp(-0.5 * (costs - costs.min()) / scale)
    w[list(even)] = 1.0
    w /= w.sum()
    C = fit.cov.copy()
    for (m, _), wi in zip(fit.modes, w, strict=True):
        d = m - fit.pose
        d[2] = wrap_angle(d[2])
        C += wi * np.outer(d, d)
    return 0.5 * (C + C.T), [float(v) for v in w]


def fit_excess(
    cost: float, labels: np.ndarray, sigma_px: np.ndarray, noise_px: np.ndarray, offset_px: np.ndarray
) -> float:
    """The sheet fit's ``cost`` over what the model lets it reach: its expected value
    ``sum_k n_k (noise_k^2 + s_k^2) / sigma_k^2`` when edge ``k``'s ``n_k`` points (``labels``) carry their
    noise ``noise_px`` and one shared offset of standard deviation ``offset_px`` (``s_k``, the systematic edge
    offsets of ``cov_sys``), weighted by ``sigma_px``. About 1 (or less: the pose absorbs part of the offsets)
    for a whole, flat sheet; an edge that the model does not explain, as a side partly hidden behind an obstacle's
    edge, adds its own squared offset over its weight for each of its points."""
    n = np.bincount(labels, minlength=len(sigma_px)).astype(float)
    used = n > 0
    expected = float(np.sum(n[used] * (noise_px[used] ** 2 + offset_px[used] ** 2) / sigma_px[used] ** 2))
    return float(cost) / max(expected, 1e-12)


INCONSISTENT_D2 = 16.27
"""Two landmarks' robot poses in one frame that differ by more than this squared Mahalanobis distance under the
sum of their covariances (the chi-square quantile of 3 degrees of freedom at 0.999) cannot both be right."""


def _pose_distance2(a: LandmarkDetection, b: LandmarkDetection) -> float:
    """Squared Mahalanobis distance between the robot poses of two located detections under ``a.cov + b.cov``."""
    assert a.pose is not None and b.pose is not None and a.cov is not None and b.cov is not None
    e = np.asarray(a.pose, dtype=float) - np.asarray(b.pose, dtype=float)
    e[2] = wrap_angle(e[2])
    try:
        return float(e @ np.linalg.solve(np.asarray(a.cov) + np.asarray(b.cov), e))
    except np.linalg.LinAlgError:
        return math.inf


def _refuse_inconsistent(detections: list[LandmarkDetection]) -> bool:
    """Refuse ("inconsistent") the located detections of one frame that cannot all be right: an id read on two
    sheets (the map holds each landmark once, so one of them is not where the map says) and two landmarks whose
    robot poses differ beyond :data:`INCONSISTENT_D2` (a sheet moved or another one's copy); which one is wrong the
    frame does not say, so every one involved loses its pose. True when any was refused."""
    located = [d for d in detections if d.pose is not None]
    bad: dict[int, str] = {}
    for i, a in enumerate(located):
        for b in located[i + 1 :]:
            if a.id == b.id:
                why = f"landmark {a.id} read on two sheets in one frame"
            elif (d2 := _pose_distance2(a, b)) > INCONSISTENT_D2:
                why = f"the robot poses from landmarks {a.id} and {b.id} differ by {math.sqrt(d2):.1f} sigma"
            else:
                continue
            bad.setdefault(id(a), why)
            bad.setdefault(id(b), why)
    for det in located:
        if id(det) in bad:
            _refuse(det, "inconsistent", bad[id(det)])
    return bool(bad)


def _bad_geometry(det: LandmarkDetection, why: str) -> None:
    _refuse(det, "bad_geometry", why)


def _refuse(det: LandmarkDetection, reason: str, why: str) -> None:
    """No pose for ``det``: ``reason`` (one of :data:`REASONS`), and ``why`` in its diagnostics (``geometry_error``
    for "bad_geometry", else ``refused``)."""
    det.reason = reason
    det.pose = det.cov = det.cov_frame = det.cov_sys = det.area95_cm2 = None
    det.diagnostics["geometry_error" if reason == "bad_geometry" else "refused"] = why


def _blur_terms(
    det: LandmarkDetection,
    spread: FrameSpread | None,
    coding: BlockCoding | None,
    inner: FrameFit,
    outer: FrameFit,
    model: SheetModel | None,
    config: LandmarkPipelineConfig,
) -> BlurCorrection:
    """The frame's sharpness check (:func:`vision.landmark.sharpness.blur_correction` against the calibration's
    ``model.spread``, with the sides' centroid windows; none without a measured spread, a calibrated spread or
    a calibrated response, which it corrects), with a block-coded frame's ``coding`` offsets (:mod:`vision.landmark.
    coding`) added in quadrature to its edge offsets' standard deviations, and both in ``det``'s diagnostics
    (``sharpness``). A block-coded frame whose quality is not identified, or whose found sides' coding offsets
    could not all be measured, is refused as "compressed": the coding moves an edge that keeps one phase to the
    blocks by an offset shared along its length, which the residuals do not show (measured at JPEG quality 30 on
    a frontal view 2.8 m away: 23 cm and 4.7 deg off in 6 of 6 frames, 66-107 squared Mahalanobis units with
    ``cov_frame`` scaled by the residuals' block-correlated excess)."""
    none = BlurCorrection(np.zeros(8), np.zeros(8))
    if spread is None:
        return none
    calibrated = None if model is None or model.response is None else model.spread
    blur = none
    if calibrated is not None:
        if coding is not None and not coding.covered:
            blur = dataclasses.replace(none, reason="compressed")
        else:
            windows = _side_windows(inner, outer)
            blur = blur_correction(spread, (calibrated.sigma_px, calibrated.upper_px), windows, config)
            if coding is not None and coding.coded and blur.reason is None:
                blur = dataclasses.replace(blur, sigma_px=np.hypot(blur.sigma_px, coding.sigma_px))
    det.diagnostics["sharpness"] = {
        "spread_px": spread.sigma_px_median,
        "side_spread_px": [None if not np.isfinite(v) else float(v) for v in spread.sigma_px],
        "calibrated_px": None if calibrated is None else [calibrated.sigma_px, calibrated.upper_px],
        "profile_misfit": [None if not np.isfinite(v) else float(v) for v in spread.misfit],
        "wall_contrast": wall_contrast(spread),
        "offset_px": blur.offset_px.tolist(),
        "offset_sigma_px": blur.sigma_px.tolist(),
        "blockiness": math.nan if coding is None else coding.blockiness,
        "jpeg_quality": None if coding is None else coding.quality,
        "coding_sigma_px": None if coding is None or not coding.coded else jsonable(coding.sigma_px),
    }
    return blur


def _side_windows(inner: FrameFit, outer: FrameFit) -> np.ndarray:
    """(8,) the edge detector's centroid half-windows of the inner and the outer sides (NaN for the outer ones
    where the outer frame was not found)."""
    assert inner.edges is not None
    outer_windows = (math.nan,) * 4 if outer.corners is None or outer.edges is None else outer.edges.window_px
    return np.asarray(inner.edges.window_px + outer_windows, dtype=float)


def _backdrop_terms(
    det: LandmarkDetection,
    spread: FrameSpread | None,
    inner: FrameFit,
    outer: FrameFit,
    band_px: np.ndarray,
    model: SheetModel | None,
    config: LandmarkPipelineConfig,
) -> BackdropCorrection | None:
    """The change of the outer edges' offsets that the frame's wall makes against the calibration's
    (:func:`vision.landmark.backdrop.backdrop_correction`, at the frame's measured spread, no sharper than the
    calibration's median, against the calibration frames' range of wall contrasts where their band was as wide as
    the median of this frame's ``band_px``), in ``det``'s diagnostics (``sharpness``); None without a measured
    spread, a calibrated response or the calibration's wall contrast."""
    calibrated = None if model is None or model.response is None else model.spread
    if spread is None or calibrated is None or calibrated.wall_contrast_range is None:
        return None
    measured = spread.sigma_px_median
    sigma = max(measured, calibrated.sigma_px) if math.isfinite(measured) else calibrated.sigma_px
    contrast_range = calibrated.wall_contrast_range.at(float(np.median(band_px)))
    backdrop = backdrop_correction(spread, contrast_range, sigma, _side_windows(inner, outer), config)
    det.diagnostics["sharpness"]["backdrop_offset_px"] = backdrop.offset_px.tolist()
    det.diagnostics["sharpness"]["wall_contrast_range"] = list(contrast_range)
    return backdrop
