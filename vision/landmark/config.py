"""The landmark pipeline's parameters (:class:`LandmarkPipelineConfig`), shared by its steps
(:mod:`vision.landmark.detect`, :mod:`vision.landmark.scan`, :mod:`vision.landmark.resense`); the functions its
attributes name are in the first two."""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

__all__ = ["DEFAULT_CONFIG", "EDGE_CHANNELS", "SIDE_NAMES", "LandmarkPipelineConfig"]

SIDE_NAMES = ("top", "right", "bottom", "left")
EDGE_CHANNELS = ("grey", "green_chroma")


# ==================================================================================== configuration
@dataclass(frozen=True)
class LandmarkPipelineConfig:
    """Parameters of the landmark pipeline (defaults tuned on the testbed's 640x480 on-board camera, 1-5 m).

    Colour segmentation (step 1, :func:`green_regions`); OpenCV 8-bit HSV, hue in degrees here:

    Attributes:
        hue_deg: (low, high) hue of the green filling in degrees (pure green is 120; the default sheet
            green (40, 200, 60) is 127). Hue and saturation do not change when the light gets brighter or
            dimmer, so the segmentation does not depend on the scene's illumination level.
        min_saturation: minimum HSV saturation (0..1) of a green pixel; grey walls and white paper are < 0.15.
        min_value: minimum HSV value (0..1): below it the hue of a dark pixel is noise (the black frame).
        close_px: side of the square closing kernel (morphological clean-up, at the segmentation's
            resolution): bridges the one-pixel gaps that decimation and noise leave in the thin green strips
            around the code of a distant, oblique landmark, so that it stays one blob (0 or 1: none).
        open_px: side of the square opening kernel applied before the closing (0 or 1: none, the default:
            at the decimated resolution a 3 x 3 opening erases those strips and splits a landmark at 4-5 m
            into pieces; isolated noise pixels are dropped by ``min_area_px`` anyway).
        segment_decimation: the ROI search segments every n-th pixel of every n-th row (2: a quarter of the
            pixels; a landmark at 5 m is still ~8 x 13 samples); the ROIs are then segmented again at full
            resolution for the contour. 1 segments the full image.
        min_area_px: smallest green blob (filled contour area, pixels) kept as a candidate.
        min_side_px: smallest bounding-box side (pixels) of a candidate.
        max_regions: at most this many candidates (largest first) are examined per image.
        roi_margin: the ROI is the blob's bounding box grown by this fraction of its size on every side
            (plus ``roi_margin_px``), so that it holds the black frame band and the white quiet zone.
        roi_margin_px: fixed extra margin (pixels).
        border_px: a blob within this many pixels of the image border is cut off ("truncated").

    Inner frame edges (step 2, :func:`inner_frame_edges`, :func:`fit_lines`):

    Attributes:
        scan_spacing_px: spacing of the scan lines along a side (pixels); at least ``min_scan_lines`` and
            at most ``max_scan_lines`` lines per side.
        min_scan_lines, max_scan_lines: bounds on the number of scan lines per side.
        scan_t_range: the scan lines cover this fraction range of each side, away from the corners, where
            the neighbouring side's edge would spoil the profile.
        sample_step_px: step of the samples along a scan line (exact bilinear interpolation, :func:`bilinear`).
        search_out: the search reaches this fraction of the frame band's width outwards (into the black
            band) from the current side estimate; ``search_in``: this fraction of the green gap inwards.
        min_search_px: but at least this far each way (pixels): the first quadrilateral, from the green
            mask, can be 2 px off at a corner of a small landmark.
        refine_search_px: half-width of the search in the second pass, around the first pass's lines.
        passes: scan / fit passes; each pass after the first rescans perpendicular to the previous pass's lines,
            within ``refine_search_px``, so the result no longer depends on the coarse green contour. Three: the
            first pass's quadrilateral, from the green contour, takes 2-5 distinct shapes between frames of one
            view (corners 0.3-1.4 px apart), and where the frame band is narrow the edges' sampling-phase error
            follows the scan lines; after two passes the final lines' offsets vary 1.23 times (log +0.20) what
            scan lines at fixed positions give at bands under 2.5 px, after three 1.07 times (24 views x 60
            frames); re-sensing an image re-runs the last two (:mod:`vision.landmark.resense`).
        subpixel: "centroid" (default): centroid of the positive differences in a window around the gradient
            maximum (exact for an area-sampled step, see :func:`inner_frame_edges`); "parabola": vertex of
            the parabola through the maximum and its two neighbours (measured up to ~0.25 px biased on
            axis-aligned edges at 1 m, where every scan line has the same sampling phase).
        centroid_halfwidth_px: half-width of the centroid window (pixels) where another edge is near;
            ``wide_centroid_halfwidth_px`` where the nearest other edge across the side (the band's far edge,
            the green gap's code cells or the quiet zone's end, at the layout's scale) is at least twice as far:
            the window then holds the whole blurred, interpolated step and the position no longer depends on
            the sampling phase (measured 0.000 against +-0.010 px at 1.5 px on an exact 8 px band).
        centroid_iterations: rounds of re-centring the centroid window on its own estimate (the first is
            centred on the gradient maximum's sample).
        min_edge_strength: weakest accepted gradient maximum (grey levels per pixel).
        rel_edge_strength: a maximum weaker than this fraction of its side's mean is rejected.
        min_edge_points, min_edge_fraction: fewest accepted edge points per side, and fewest as a fraction of
            its scan lines, before and after the outlier rejection ("no_frame" below).
        max_line_rms_px: largest RMS distance of a side's inliers from its line ("no_frame" above: not a
            straight edge; measured <= 0.15 px on landmarks).
        outlier_k: robust line fit: points farther than ``outlier_k`` x the inliers' RMS distance from the
            line are dropped (iterated ``fit_iterations`` times), never those closer than ``outlier_floor_px``.
        outlier_floor_px, fit_iterations: see ``outlier_k``.
        max_area_ratio: the fitted quadrilateral's area and the green blob's must agree within this factor.
        edge_channel: the image the edges are searched on: "grey" (the paper's grey-scale image, default) or
            "green_chroma" (G - (R + B) / 2, :func:`green_chroma`): white paper and black print are both ~0
            there, so the frame's outer black -> white edge vanishes and cannot pull the inner edge; measured
            on exact synthetic images at 2 m and 55 deg off the normal, the far side's corners move from
            0.24 px to 0.04 px off (grey's bias: the band is only ~2 px wide there), and on renders at
            supersample 4 the median corner error at 4-5 m drops from 0.34 to 0.16 px; on the default
            scenario's supersample-2 renders the renderer's aliasing dominates and both are alike.

    Code reading (step 3, :func:`read_code`):

    Attributes:
        cell_sample_fraction: the cell is sampled on a 3 x 3 grid spanning this fraction of its side,
            centred on its centre (mapped through the homography, so the pattern follows the perspective).
        min_cell_px: a projected cell smaller than this (pixels, its shorter side) is not read ("too_small").
        min_contrast: the green filling must be at least this many grey levels brighter than the black
            frame ("low_contrast").
        max_black_ratio: the frame band must be darker than this fraction of the green filling's grey level
            (black print reflects ~0.1 of the green's light, whatever the lighting), else "no_frame": a green
            object that is not a landmark.
        ambiguity: a cell closer to the black/green threshold than this fraction of the contrast is
            ambiguous; more than ``max_ambiguous_cells`` ambiguous cells reject the read ("ambiguous_code"),
            so that a wrong id would need MIN_DISTANCE cells misread with confidence.
        max_ambiguous_cells: see ``ambiguity``.

    Pose (step 5, sheet estimator):

    Attributes:
        max_pose_rms_px: largest RMS distance (pixels) of the edge points from the projected sheet edges at the
            fitted pose; above it the detection is "bad_geometry" (measured: <= 0.15 px on landmarks).
        max_fit_excess: largest ratio of the sheet fit's cost to what the camera's model lets it reach (the
            edges' noise and their systematic offsets, :func:`vision.landmark.detect.fit_excess`); above it the
            detection is "bad_geometry": the edges are not those of a whole, flat sheet, as where an obstacle's
            edge hides a sliver of the sheet along one side. Measured in the lab: 346 sharp fixes at 0.8-5.5 m,
            up to 60 deg off the normal and 30 deg off the optical axis, median 0.78, 99 % 2.1, largest 7.0
            (its pose within its covariance); a sheet whose side the partition hides by up to a pixel 11-105
            where its pose was off by more than its covariance allows (squared Mahalanobis distance 19-340).
            Judged only with the camera's model (without it the noise is the line fits' own and there are no
            systematic offsets to judge against).
        clip_level, max_clipped_fraction: the outer edges (black band -> white quiet zone) are not used when
            more than ``max_clipped_fraction`` of the quiet zone's samples reach ``clip_level`` in a colour
            channel (:func:`quiet_zone_clipped`): a clipped white has another edge profile than the one the
            edge response was calibrated on, and its bias is not in the covariance (measured at 2x exposure on
            160 fixes: 10 outside a squared Mahalanobis distance of 50 with the outer edges, 0 without).
        noise_draws: re-sensings of the image that measure each detection's own edge noise when the camera's
            pixel noise is known (:mod:`vision.landmark.resense`; 0: the calibrated edge-noise model instead).
            The per-frame covariance then scatters by ~sqrt(2 / (draws - 1)) per edge about what it measures
            (0.25 at 32, ~0.1 on the pose, whose eight edges average it), and costs ~1 ms per draw (two passes).
    """

    hue_deg: tuple[float, float] = (75.0, 165.0)
    min_saturation: float = 0.35
    min_value: float = 0.08
    close_px: int = 3
    open_px: int = 0
    segment_decimation: int = 2
    min_area_px: float = 40.0
    min_side_px: int = 5
    max_regions: int = 16
    roi_margin: float = 0.3
    roi_margin_px: int = 4
    border_px: int = 1

    scan_spacing_px: float = 1.5
    min_scan_lines: int = 6
    max_scan_lines: int = 48
    scan_t_range: tuple[float, float] = (0.12, 0.88)
    sample_step_px: float = 0.25
    search_out: float = 0.75
    search_in: float = 0.6
    min_search_px: float = 2.5
    refine_search_px: float = 1.5
    passes: int = 3
    subpixel: str = "centroid"
    centroid_halfwidth_px: float = 1.5
    wide_centroid_halfwidth_px: float = 2.5
    centroid_iterations: int = 4
    min_edge_strength: float = 4.0
    rel_edge_strength: float = 0.3
    min_edge_points: int = 4
    min_edge_fraction: float = 0.4
    max_line_rms_px: float = 0.6
    outlier_k: float = 3.0
    outlier_floor_px: float = 0.25
    fit_iterations: int = 3
    max_area_ratio: float = 1.6
    edge_channel: str = "grey"

    cell_sample_fraction: float = 0.4
    min_cell_px: float = 1.5
    min_contrast: float = 12.0
    max_black_ratio: float = 0.5
    ambiguity: float = 0.12
    max_ambiguous_cells: int = 1

    max_pose_rms_px: float = 0.5
    max_fit_excess: float = 8.0
    clip_level: int = 250
    max_clipped_fraction: float = 0.05
    noise_draws: int = 32

    def __post_init__(self) -> None:
        lo, hi = self.hue_deg
        if not 0.0 <= lo < hi <= 360.0:
            raise ValueError(f"hue_deg must be (low, high) with 0 <= low < high <= 360, got {self.hue_deg!r}")
        for name in (
            "min_saturation",
            "min_value",
            "cell_sample_fraction",
            "ambiguity",
            "max_black_ratio",
            "min_edge_fraction",
        ):
            v = getattr(self, name)
            if not 0.0 <= v <= 1.0:
                raise ValueError(f"LandmarkPipelineConfig.{name} must be in [0, 1], got {v!r}")
        t0, t1 = self.scan_t_range
        if not 0.0 <= t0 < t1 <= 1.0:
            raise ValueError(f"scan_t_range must satisfy 0 <= t0 < t1 <= 1, got {self.scan_t_range!r}")
        for name in (
            "sample_step_px",
            "scan_spacing_px",
            "min_search_px",
            "refine_search_px",
            "centroid_halfwidth_px",
            "wide_centroid_halfwidth_px",
            "outlier_k",
            "max_area_ratio",
            "max_line_rms_px",
            "max_fit_excess",
        ):
            if not getattr(self, name) > 0.0:
                raise ValueError(f"LandmarkPipelineConfig.{name} must be > 0, got {getattr(self, name)!r}")
        if (
            self.passes < 1
            or self.fit_iterations < 1
            or self.centroid_iterations < 1
            or self.min_scan_lines < 2
            or self.min_edge_points < 2
        ):
            raise ValueError(
                "passes, fit_iterations and centroid_iterations must be >= 1, min_scan_lines and min_edge_points >= 2"
            )
        if self.noise_draws < 0:
            raise ValueError(f"noise_draws must be >= 0, got {self.noise_draws!r}")
        if self.segment_decimation < 1:
            raise ValueError(f"segment_decimation must be >= 1, got {self.segment_decimation!r}")
        if self.max_scan_lines < self.min_scan_lines:
            raise ValueError("max_scan_lines must be >= min_scan_lines")
        if self.edge_channel not in EDGE_CHANNELS:
            raise ValueError(f"edge_channel must be one of {EDGE_CHANNELS}, got {self.edge_channel!r}")
        if self.subpixel not in ("parabola", "centroid"):
            raise ValueError(f"subpixel must be 'parabola' or 'centroid', got {self.subpixel!r}")

    @property
    def wide_clear_px(self) -> float:
        """How far (pixels) the nearest other edge across a side must be for the wide centroid window: twice its
        half-width."""
        return 2.0 * self.wide_centroid_halfwidth_px

    def is_wide(self, window_px: Any) -> np.ndarray:
        """Which of the centroid windows of half-widths ``window_px`` (pixels) are the wide one."""
        return np.asarray(window_px, dtype=float) >= self.wide_centroid_halfwidth_px

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready parameters."""
        return {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(self).items()}


DEFAULT_CONFIG = LandmarkPipelineConfig()
