"""The overhead-camera LED pipeline (paper section 2.1, eq. 1-8; uncertainty section 3.2, eq. 18-23).

A robot carries four LEDs at the corners of a rectangle; a ceiling camera takes a frame with the LEDs on
and one with them off. Each step of the paper's procedure is one function here:

1. :func:`homomorphic_filter` -- "elimination of the uneven natural lighting" (both frames);
2. :func:`difference_image`, :func:`threshold` (eq. 1), :func:`auto_threshold` (optional I_T);
3. :func:`label_clusters`, :func:`expected_led_area`, :func:`prune_clusters` -- labelling and pruning of
   clusters too small or too large for a LED at that image position;
4. :func:`cluster_centres` -- first moments (eq. 2), by default of the difference image above a low floor
   over each cluster's box grown by two pixels (a soft-edged weight, no pixel jumps in or out);
5. :func:`correct_points` -- the spherical transformation of the few centres only, with the CALIBRATED lens;
6. :func:`find_patterns` -- right-angled triangles that fit the LED rectangle, grouped into rectangles;
7. :func:`pose_from_pattern` -- which LED is which (the pi ambiguity resolved by the prior heading), the pose
   and covariance of each hypotenuse (eq. 3-8, 20-22) and, with four LEDs, their fusion (eq. 23);
8. :func:`roi_for_prior` -- the region of interest around a prior pose;
9. :func:`locate_robot` -- all of it on a frame pair (or a region of interest), returning a :class:`LedResult`.

No PyBullet here: the pipeline reads only the images and an :class:`~vision.overhead.calibration.
OverheadCalibration`, so it runs on real image files as well as on rendered ones.

Frames. Raw pixels (u right, v down, pixel (row i, col j) centred at (u, v) = (j, i)) are always those of
the WHOLE image, also when a region of interest is processed. Corrected pixels are the calibration's.
Camera floor coordinates (x', y') (eq. 6) are right-handed seen from above: x' = s (u_c - c_u),
y' = -s (v_c - c_v), s = calib.scale(LED height). World (eq. 7): theta_k = calib.yaw. The robot heading
from a hypotenuse A -> B is theta = yaw - vartheta - alpha_AB, with vartheta = atan2(v_B - v_A, u_B - u_A)
in corrected pixels (eq. 4, the image v axis points to -y') and alpha_AB the angle of A -> B in the robot
frame.

Choices (the paper leaves them open):

* Homomorphic filter: log(I + c), high-pass = minus a box-filter low-pass of the log image, exp. The
  pedestal c (``dark_offset``, 32 grey levels) keeps the logarithm from amplifying the noise of black pixels
  (the dark ring outside the fish-eye circle) into false clusters. The box filter is computed exactly in
  integer arithmetic on a 16-bit log image, so it is fast (O(1) per pixel) and strictly local: a pixel's
  output depends only on the pixels within the box radius, which is why processing a region of interest
  that contains the robot plus that radius gives bit-identical centres to processing the whole frame.
* Threshold: a fixed I_T (default 60, in units where the local geometric mean of the filtered image is 100)
  -- measured on 150 sensed pairs of the default scenario (random poses 0-72 deg off axis): background
  |difference| <= 28 (median of the per-frame maxima 21), LED cluster peaks >= 97 within 65 deg and >= 72
  beyond. ``threshold="auto"`` instead takes median + k * 1.4826 * MAD of the difference image (the robust
  background statistics, about 32 on these frames), never below a floor; it is global (a region of interest
  would get another value), so it is not the default.
* Eq. 1 as printed: |I_1 - I_2| >= I_T (an absolute difference).
* Centres: first moments of soft weights, ``max(diff - centroid_floor, 0)`` over the cluster's bounding box
  grown by ``centroid_grow_px`` (eq. 2 with I_B replaced by the floored difference, ``centroid="soft"``).
  A LED blob is only 3-8 pixels off axis; with the threshold's hard membership (``centroid="cluster"``: the
  difference over the cluster's pixels; ``"binary"``: eq. 2 exactly) a rim pixel that crosses I_T from one
  frame to the next moves the centroid by a large step. Measured on 64 LEDs at 16 poses of cam_west, 12
  sensed pairs each: per-frame centroid sd (median) 0.071 px with "cluster", 0.061 px with "soft" (0.124 vs
  0.071 px beyond 160 px from the centre), and the LED-to-LED spread of the noise about a smooth function of
  the radius (log variance) 0.67 vs 0.40 (0.30 from the finite sample alone): the soft centroid is more
  precise and its noise is predictable from where the LED is, which the two-level error model needs.
  Where another cluster's box is as near to a window pixel as the cluster's own, the pixel counts only for the
  cluster whose box is nearest (a tie split evenly): far off axis two LEDs of a short side lie 3-5 px apart and
  light each other's windows, which pulled both centres together by up to 1.3 px and broke the rectangle
  (``docs/error-model.md``, "Two LEDs a few pixels apart"); an isolated cluster's centre is unchanged.
* Which LED is which: a rigid (rotation + translation, no reflection) least-squares fit of the LED layout
  to the matched points for every assignment of LED labels; for a rectangle that is not a square exactly two
  assignments fit, related by a rotation by pi (the symmetric pattern's ambiguity), and the prior heading
  picks one.

Accuracy and cost are measured, not stated here (they would go stale): ``vispos reproduce`` tabulates the
position and heading errors by angle off axis, ``vispos bench overhead`` times the whole pair and the region of
interest side by side with ArUco (``docs/benchmarks.md``), and every result carries its own per-step times
(``diagnostics["timings_ms"]``). Frame-sized scratch arrays are reused per thread (fresh ones cost page faults).
"""

from __future__ import annotations

import itertools
import math
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field, replace
from functools import lru_cache
from typing import Any

import cv2
import numpy as np

from uncertainty.ellipse import area95
from uncertainty.overhead import DIAGONALS, diagonal_alphas, fuse_two, hypotenuse_pose, untilt
from uncertainty.overhead_errors import OverheadSystematics, frame_cov, predict_fix, refitted
from uncertainty.se2 import wrap_angle
from vision.block_coding import BLOCK_PX, BlockCoding
from vision.jsonable import jsonable
from vision.overhead.calibration import OverheadCalibration
from vision.overhead.coding import centroid_coding

__all__ = [
    "CENTROIDS",
    "REASONS",
    "Clusters",
    "LedPipelineConfig",
    "LedResult",
    "Pattern",
    "PatternSearch",
    "PatternTolerances",
    "PoseFromPattern",
    "as_grey",
    "auto_threshold",
    "box_side",
    "cluster_centres",
    "correct_points",
    "difference_image",
    "expected_led_area",
    "find_patterns",
    "homomorphic_filter",
    "label_clusters",
    "locate_robot",
    "pipeline_roi",
    "pose_from_pattern",
    "prune_clusters",
    "roi_for_prior",
    "saturated_pixels",
    "threshold",
]

REASONS = ("no_clusters", "no_pattern", "ambiguous", "outside_fov", "too_few_leds", "frames_swapped", "compressed")
"""Failure reasons of :class:`LedResult` (``reason`` is None when ``ok``)."""
CENTROIDS = ("soft", "cluster", "binary")
"""The centroid modes of :func:`cluster_centres` (step 4)."""

MAD_TO_SIGMA = 1.4826
"""MAD of a Gaussian times this is its standard deviation."""


# ================================================================================================ configuration
@dataclass(frozen=True)
class PatternTolerances:
    """Tolerances of the pattern search (step 6).

    ``side``: relative error allowed on each side of a triangle (length, width, diagonal of the rectangle);
    ``angle_deg``: allowed error of the right angle; ``corner``: distance allowed between the fourth corner
    predicted by A + B - C and a found point, relative to the rectangle's width; ``ambiguity_margin``: two
    rectangles that share points and whose scores (RMS relative side error) differ by less than this fit
    "equally" and are reported as ambiguous.
    """

    side: float = 0.15
    angle_deg: float = 12.0
    corner: float = 0.25
    ambiguity_margin: float = 0.02

    def __post_init__(self) -> None:
        for name in ("side", "angle_deg", "corner"):
            if not getattr(self, name) > 0:
                raise ValueError(f"PatternTolerances.{name} must be > 0, got {getattr(self, name)!r}")


@dataclass(frozen=True)
class LedPipelineConfig:
    """Parameters of :func:`locate_robot`, with their defaults.

    Filter (step 1): ``homomorphic_sigma_px`` (5 px) the standard deviation of the box low-pass of the log
    image (box side :func:`box_side`, 19 px); ``dark_offset`` (32 grey levels) the pedestal c of log(I + c);
    ``reference_level`` (100) the value the filtered image takes at its local geometric mean.

    Threshold (step 2): ``threshold`` I_T (60, in filtered units) or ``"auto"`` (median + ``auto_k`` (15) x
    1.4826 MAD of the difference image, never below ``auto_floor`` (30)); ``mask_outside_fov`` (True) ignores
    pixels beyond the calibration's ``r_max``. Where more than ``max_changed_fraction`` (0.05) of the pixels pass
    the threshold the frames differ everywhere, not at LEDs, and the answer is ``no_pattern`` (measured: the
    LED pairs of the golden lab set, regions of interest at 0-70 deg off axis, 0.34-0.54 %; uniform noise in
    the same regions 45-46 %, which without this test was located in 13 of 40 pairs, confidently).

    Pruning (step 3): a cluster is deleted if its area is below ``area_min_factor`` (0.2) or above
    ``area_max_factor`` (4.0) times the expected area of a LED there (:func:`expected_led_area`, with a
    ``area_halo_px`` (0.5 px) rim for the optics' blur); at most ``max_clusters`` (40) of the strongest are
    kept. Measured on 150 sensed pairs of the default scenario (0-72 deg off axis): LED cluster area / expected
    area 0.27 - 2.1 (median 1.2). More than ``max_clusters_found`` (200) clusters before pruning means the two
    frames differ everywhere (pure noise gives 800-3000), and the answer is ``no_pattern``.

    Centres (step 4): ``centroid`` ("soft"; "cluster", "binary"), ``centroid_floor`` (10, filtered units) and
    ``centroid_grow_px`` (2) of the soft centroid (module docstring, :func:`cluster_centres`).

    Pattern (step 6): ``pattern``, a :class:`PatternTolerances` (sides 0.15 relative, right angle 12 deg,
    fourth corner 0.25 x width, ambiguity margin 0.02).

    Pose (step 7): ``max_pattern_rms_m`` (0.01 m) and ``max_pattern_rms_px`` (0.3): the RMS distance of the
    rectangle's corners from the LED layout fitted to them, on the floor, may be the larger of 10 mm and 0.3 raw
    pixels at the corners' floor scale (``(H - h) theta'(r) / cos^2 theta``: 15 mm per pixel on the axis, ~160
    mm at 70 deg); a larger one is not the robot (measured: robots at most 2.1 mm to 50 deg off axis and ~0.1 px
    at 65-70 deg; rectangles that frames of pure noise happen to hold, 31-36 mm);
    ``prior_gate_m`` (0.6 m) a rectangle's centre must lie this close to the prior position;
    two rivals for one robot closer to each other than ``prior_separation_m`` (0.1 m) relative to the prior
    stay ambiguous; ``prior_heading_tol_deg`` (80): the chosen heading hypothesis must lie within this of the
    prior heading (a prior nearly perpendicular to both is ambiguous); ``force_without_prior`` (False): without
    a prior, pick the only (or best) rectangle and the heading hypothesis nearest 0 instead of reporting
    ``ambiguous``.

    ROI (step 8): ``roi_margin_m`` (0.25 m) by which :func:`roi_for_prior` grows the LED rectangle.
    """

    threshold: float | str = 60.0
    auto_k: float = 15.0
    auto_floor: float = 30.0
    homomorphic_sigma_px: float = 5.0
    dark_offset: float = 32.0
    reference_level: float = 100.0
    mask_outside_fov: bool = True
    area_min_factor: float = 0.2
    area_max_factor: float = 4.0
    area_halo_px: float = 0.5
    max_clusters: int = 40
    max_clusters_found: int = 200
    max_changed_fraction: float = 0.05
    centroid: str = "soft"
    centroid_floor: float = 10.0
    centroid_grow_px: int = 2
    pattern: PatternTolerances = field(default_factory=PatternTolerances)
    max_pattern_rms_m: float = 0.01
    max_pattern_rms_px: float = 0.3
    prior_gate_m: float = 0.6
    prior_separation_m: float = 0.1
    prior_heading_tol_deg: float = 80.0
    force_without_prior: bool = False
    roi_margin_m: float = 0.25

    def __post_init__(self) -> None:
        if isinstance(self.threshold, str):
            if self.threshold != "auto":
                raise ValueError(f"LedPipelineConfig.threshold must be a number or 'auto', got {self.threshold!r}")
        elif not (math.isfinite(float(self.threshold)) and float(self.threshold) > 0):
            raise ValueError(f"LedPipelineConfig.threshold must be > 0, got {self.threshold!r}")
        positive = (
            "homomorphic_sigma_px",
            "dark_offset",
            "reference_level",
            "area_max_factor",
            "prior_gate_m",
            "auto_k",
            "max_pattern_rms_m",
            "max_pattern_rms_px",
        )
        for name in positive:
            if not getattr(self, name) > 0:
                raise ValueError(f"LedPipelineConfig.{name} must be > 0, got {getattr(self, name)!r}")
        if not 0.0 < self.max_changed_fraction <= 1.0:
            raise ValueError(
                f"LedPipelineConfig.max_changed_fraction must be in (0, 1], got {self.max_changed_fraction!r}"
            )
        if not 0 <= self.area_min_factor < self.area_max_factor:
            raise ValueError("LedPipelineConfig.area_min_factor must be in [0, area_max_factor)")
        if not 3 <= self.max_clusters <= self.max_clusters_found:
            raise ValueError(
                f"LedPipelineConfig.max_clusters must be in [3, max_clusters_found = "
                f"{self.max_clusters_found}], got {self.max_clusters}"
            )
        if self.centroid not in CENTROIDS:
            raise ValueError(f"LedPipelineConfig.centroid must be one of {CENTROIDS}, got {self.centroid!r}")
        if not (self.centroid_floor >= 0 and self.centroid_grow_px >= 0):
            raise ValueError("LedPipelineConfig.centroid_floor and centroid_grow_px must be >= 0")

    @property
    def filter_radius_px(self) -> int:
        """Radius (px) of the homomorphic filter's box: a ROI needs this margin beyond the LED clusters for
        its result to equal the full frame's."""
        return box_side(self.homomorphic_sigma_px) // 2


# ================================================================================================ input checks
def as_grey(image: Any, name: str = "image") -> np.ndarray:
    """A uint8 grey (H, W) image; a uint8 (H, W, 3) image is taken as OpenCV's BGR (what ``cv2.imread``
    gives) and converted with ``cv2.COLOR_BGR2GRAY`` (weights 0.114 B, 0.587 G, 0.299 R), a (H, W, 4) one as
    BGRA (its alpha dropped, as the landmark pipeline does), a (H, W, 1) one as grey. Anything else raises
    ValueError naming the shape and dtype."""
    if not isinstance(image, np.ndarray):
        raise ValueError(f"{name} must be a numpy array (uint8 grey or BGR), got {type(image).__name__}")
    if image.dtype != np.uint8:
        raise ValueError(f"{name} must be uint8 (8-bit grey or BGR), got dtype {image.dtype} with shape {image.shape}")
    if image.ndim == 3 and image.shape[2] in (3, 4):
        return cv2.cvtColor(image, cv2.COLOR_BGR2GRAY if image.shape[2] == 3 else cv2.COLOR_BGRA2GRAY)
    if image.ndim == 3 and image.shape[2] == 1:
        image = image[:, :, 0]
    if image.ndim != 2:
        raise ValueError(
            f"{name} must be a 2-D grey image (H, W) or a BGR image (H, W, 3), got shape "
            f"{image.shape} (dtype {image.dtype})"
        )
    if image.shape[0] < 1 or image.shape[1] < 1:
        raise ValueError(f"{name} is empty, shape {image.shape}")
    return np.ascontiguousarray(image)


# ================================================================================================ step 1
def box_side(sigma_px: float) -> int:
    """Odd side k of the box whose standard deviation k / sqrt(12) is nearest ``sigma_px`` (>= 3)."""
    if not sigma_px > 0:
        raise ValueError(f"sigma_px must be > 0, got {sigma_px!r}")
    return max(3, 2 * round(math.sqrt(3.0) * float(sigma_px)) + 1)


@lru_cache(maxsize=8)
def _log_lut(dark_offset: float) -> tuple[np.ndarray, float]:
    """(uint16 table of K log(I + c) for I = 0..255, K): K maps log(255 + c) to 65535."""
    scale = 65535.0 / math.log(255.0 + dark_offset)
    table = np.rint(scale * np.log(np.arange(256, dtype=np.float64) + dark_offset)).astype(np.uint16)
    table.flags.writeable = False
    return table, scale


_WORKSPACE = threading.local()


def _buffer(name: str, shape: tuple[int, ...], dtype: type) -> np.ndarray:
    """A per-thread scratch array, reused between calls (fresh frame-sized arrays cost page faults: about
    0.3 ms per 640x480 float32 array here, more than the filter arithmetic). Never returned to a caller."""
    cache = getattr(_WORKSPACE, "arrays", None)
    if cache is None:
        cache = _WORKSPACE.arrays = {}
    key = (name, shape, np.dtype(dtype).str)
    arr = cache.get(key)
    if arr is None:
        if len(cache) > 32:
            cache.clear()
        arr = cache[key] = np.empty(shape, dtype=dtype)
    return arr


def homomorphic_filter(
    image: np.ndarray,
    sigma_px: float,
    *,
    dark_offset: float = 32.0,
    reference: float = 100.0,
    out: np.ndarray | None = None,
) -> np.ndarray:
    """Homomorphic filter against uneven illumination (paper 2.1, after Kasinski and Hamdy 2003).

    An image is illumination times reflectance, I = L R; in the log domain the product is a sum, and the
    illumination varies slowly while the reflectance changes fast. So: take log(I + c), subtract its
    low-pass (a box filter of standard deviation ``sigma_px``, i.e. remove the illumination component), and
    return exp of the rest scaled so that the local geometric mean of I + c maps to ``reference``:

        f = reference * exp(log(I + c) - box(log(I + c)))

    float32, same shape (written into ``out`` if given, a float32 array of that shape). ``image`` is uint8
    (H, W). The pedestal c = ``dark_offset`` bounds the gain of dark pixels. The log image is a 16-bit table
    look-up (``cv2.LUT``) and the box filter runs on it in exact integer arithmetic (``cv2.blur``, reflected
    borders): fast and strictly local (see the module docstring). We return to the linear domain (exp) so
    that the threshold I_T of eq. 1 is a grey-level difference, as in the paper.
    """
    img = as_grey(image)
    if not dark_offset > 0 or not reference > 0:
        raise ValueError(f"dark_offset and reference must be > 0, got {dark_offset!r}, {reference!r}")
    if out is not None and (out.shape != img.shape or out.dtype != np.float32):
        raise ValueError(f"out must be a float32 array of shape {img.shape}, got {out.dtype} {out.shape}")
    table, scale = _log_lut(float(dark_offset))
    k = box_side(sigma_px)
    log_img = cv2.LUT(img, table, dst=_buffer("log", img.shape, np.uint16))
    low = cv2.blur(log_img, (k, k), dst=_buffer("low", img.shape, np.uint16), borderType=cv2.BORDER_REFLECT)
    if out is None:
        out = np.empty(img.shape, dtype=np.float32)
    cv2.addWeighted(log_img, 1.0 / scale, low, -1.0 / scale, math.log(reference), dst=out, dtype=cv2.CV_32F)
    return cv2.exp(out, dst=out)


# ================================================================================================ step 2
def difference_image(on_f: np.ndarray, off_f: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
    """|I_1 - I_2| of the two filtered frames (eq. 1), float32 (into ``out`` if given)."""
    if on_f.shape != off_f.shape:
        raise ValueError(f"the on frame has shape {on_f.shape} but the off frame has {off_f.shape}")
    a = np.asarray(on_f, dtype=np.float32)
    b = np.asarray(off_f, dtype=np.float32)
    return cv2.absdiff(a, b) if out is None else cv2.absdiff(a, b, dst=out)


def threshold(diff: np.ndarray, I_T: float) -> np.ndarray:
    """The binary image I_B of eq. 1: 1 where ``diff`` >= ``I_T``, else 0 (uint8)."""
    # OpenCV takes a scalar operand; its stubs accept arrays only
    mask = cv2.compare(np.asarray(diff, dtype=np.float32), float(I_T), cv2.CMP_GE)  # type: ignore[call-overload]
    return cv2.bitwise_and(mask, 1, dst=mask)  # type: ignore[call-overload]


def auto_threshold(
    diff: np.ndarray, k: float = 15.0, floor: float = 30.0, mask: np.ndarray | None = None, step: int = 4
) -> float:
    """A threshold from the robust background statistics of the difference image: median + k x 1.4826 MAD
    (on every ``step``-th pixel in each direction, within ``mask`` if given), never below ``floor``.

    The LEDs cover a tiny fraction of the frame, so median and MAD are the background's."""
    d = np.asarray(diff)[::step, ::step]
    if mask is not None:
        d = d[np.asarray(mask)[::step, ::step] > 0]
    d = d.ravel()
    if d.size == 0:
        return float(floor)
    med = float(np.median(d))
    mad = float(np.median(np.abs(d - med)))
    return max(float(floor), med + k * MAD_TO_SIGMA * mad)


# ================================================================================================ step 3
@dataclass(frozen=True)
class Clusters:
    """Connected clusters of a binary image (8-connectivity), computed on the bounding box of its
    non-zero pixels.

    ``labels`` is that box's label image (0 = background, cluster k has label ``ids[k]``), ``offset`` (u, v)
    the box's top-left pixel in the processed frame, ``weights`` the difference image over the box; ``area``
    (pixels), ``bbox`` (u, v, w, h in processed-frame pixels), ``centroid`` (unweighted, processed-frame
    pixels) and ``peak`` (max difference) per cluster. ``origin`` (u0, v0) is where the processed frame sits
    in the whole image (non-zero for a ROI).
    """

    labels: np.ndarray
    offset: tuple[int, int]
    weights: np.ndarray
    ids: np.ndarray
    area: np.ndarray
    bbox: np.ndarray
    centroid: np.ndarray
    peak: np.ndarray
    origin: tuple[int, int] = (0, 0)

    def __len__(self) -> int:
        return int(self.ids.size)

    @property
    def centroid_full(self) -> np.ndarray:
        """Unweighted centroids in whole-image raw pixels (n, 2)."""
        return self.centroid + np.asarray(self.origin, dtype=float)

    def select(self, keep: np.ndarray) -> Clusters:
        """The clusters where ``keep`` (bool or index array) holds."""
        return replace(
            self,
            ids=self.ids[keep],
            area=self.area[keep],
            bbox=self.bbox[keep],
            centroid=self.centroid[keep],
            peak=self.peak[keep],
        )


def label_clusters(binary: np.ndarray, diff: np.ndarray, origin: tuple[int, int] = (0, 0)) -> Clusters:
    """Label the connected clusters of the binary image (``cv2.connectedComponentsWithStats``, 8-connected,
    as in Jain et al. 1995) on the bounding box of its non-zero pixels only (the LEDs are few and small).
    ``diff`` (the difference image) gives each cluster's peak and, later, the centroid weights; ``origin``
    is the processed frame's place in the whole image."""
    if binary.shape != diff.shape:
        raise ValueError(f"binary has shape {binary.shape} but diff has {diff.shape}")
    u, v, w, h = cv2.boundingRect(binary)
    if w == 0 or h == 0:
        empty = np.zeros((0,), dtype=np.int32)
        return Clusters(
            np.zeros((0, 0), np.int32),
            (0, 0),
            np.zeros((0, 0), np.float32),
            empty,
            empty,
            np.zeros((0, 4), np.int32),
            np.zeros((0, 2)),
            np.zeros((0,), np.float32),
            origin,
        )
    sub = binary[v : v + h, u : u + w]
    n, labels, stats, cents = cv2.connectedComponentsWithStats(sub, connectivity=8, ltype=cv2.CV_32S)
    weights = np.array(diff[v : v + h, u : u + w], dtype=np.float32)  # a copy: diff may be scratch
    pix = np.flatnonzero(labels)
    peak = np.zeros(n, dtype=np.float32)
    # labels are CV_32S (ltype); the stubs type every returned Mat as integer | floating
    np.maximum.at(peak, labels.ravel()[pix], weights.ravel()[pix])  # type: ignore[arg-type]
    bbox = stats[1:, :4].copy()
    bbox[:, 0] += u
    bbox[:, 1] += v
    return Clusters(
        labels,
        (u, v),
        weights,
        np.arange(1, n, dtype=np.int32),
        stats[1:, cv2.CC_STAT_AREA].copy(),
        bbox,
        cents[1:] + np.array([u, v], dtype=float),
        peak[1:],
        origin,
    )


def expected_led_area(
    calib: OverheadCalibration, uv: np.ndarray, diameter: float, height: float, halo_px: float = 0.5
) -> np.ndarray:
    """Expected cluster area (pixels) of a LED at raw whole-image pixels ``uv`` (..., 2), from the
    calibration only.

    A spherical diffuser of ``diameter`` at ``height`` is seen as a disc of angular radius
    rho = asin(R / d), d = (z_k - height) / cos(theta) its distance; the lens stretches a small solid angle
    by dr/dtheta radially and r / sin(theta) tangentially, so its image covers
    pi rho^2 (dr/dtheta) (r / sin theta) pixels (theta(r) the calibrated polynomial). The optics' blur and the
    threshold add a rim: the expected cluster is that disc grown by ``halo_px``."""
    q = np.asarray(uv, dtype=float)
    r = np.minimum(np.hypot(q[..., 0] - calib.center[0], q[..., 1] - calib.center[1]), calib.r_max)
    theta = calib.theta(r)
    dist = (calib.position[2] - height) / np.maximum(np.cos(theta), 1e-3)
    rho = np.arcsin(np.clip(0.5 * diameter / dist, 0.0, 1.0))
    radial = 1.0 / calib.dtheta(r)
    with np.errstate(invalid="ignore", divide="ignore"):
        tangential = np.where(theta > 1e-9, r / np.sin(np.maximum(theta, 1e-12)), 1.0 / calib.theta_coeffs[0])
    area = np.pi * rho**2 * radial * tangential
    return np.pi * (np.sqrt(area / np.pi) + halo_px) ** 2


def prune_clusters(
    clusters: Clusters,
    expected_area: np.ndarray | Callable[[np.ndarray], np.ndarray],
    min_factor: float = 0.2,
    max_factor: float = 4.0,
    max_count: int | None = None,
) -> tuple[Clusters, np.ndarray]:
    """Delete the clusters too small (< ``min_factor`` x expected) or too large (> ``max_factor`` x expected)
    for a LED where they are (paper 2.1, Fig. 2C). ``expected_area`` is one value per cluster or a function
    of whole-image raw pixels (n, 2) (e.g. :func:`expected_led_area` bound to a calibration). At most
    ``max_count`` clusters are kept (the highest peaks). Returns (kept clusters, boolean keep mask)."""
    if len(clusters) == 0:
        return clusters, np.zeros(0, dtype=bool)
    exp = expected_area(clusters.centroid_full) if callable(expected_area) else np.asarray(expected_area, float)
    area = clusters.area.astype(float)
    keep = (area >= min_factor * exp) & (area <= max_factor * exp)
    if max_count is not None and np.count_nonzero(keep) > max_count:
        order = np.argsort(-np.where(keep, clusters.peak, -np.inf), kind="stable")
        keep = np.zeros_like(keep)
        keep[order[:max_count]] = True
    return clusters.select(keep), keep


# ================================================================================================ step 4
def _centroid_windows(
    clusters: Clusters, shape_hw: tuple[int, ...], grow_px: int
) -> Iterator[tuple[int, int, int, int]]:
    """The soft centroid's window of each cluster: its bounding box grown by ``grow_px`` and clipped to the
    processed frame of shape ``shape_hw``, as (u0, v0, u1, v1) (processed-frame pixels, end exclusive)."""
    H, W = shape_hw[:2]
    for bu, bv, bw, bh in clusters.bbox:
        yield (
            max(int(bu) - grow_px, 0),
            max(int(bv) - grow_px, 0),
            min(int(bu + bw) + grow_px, W),
            min(int(bv + bh) + grow_px, H),
        )


def _neighbours(bbox: np.ndarray, grow_px: int) -> list[list[int]]:
    """For each cluster, the other clusters whose boxes may be as near as its own box to a pixel of its
    soft-centroid window (the box grown by ``grow_px``): boxes ``bbox`` (u, v, w, h) whose gap along each axis is
    at most ``grow_px + floor(sqrt(2) grow_px)`` pixels (a window pixel lies within ``sqrt(2) grow_px`` of its own
    box). A sweep along u: a region of interest holds a few clusters, a whole frame at most ``max_clusters``."""
    limit = grow_px + math.isqrt(2 * grow_px * grow_px)
    boxes = bbox.tolist()
    out: list[list[int]] = [[] for _ in boxes]
    if len(boxes) < 2:
        return out
    order = sorted(range(len(boxes)), key=lambda i: boxes[i][0])
    widest = max(b[2] for b in boxes)
    for a, i in enumerate(order):
        ui, vi, wi, hi = boxes[i]
        for j in order[a + 1 :]:
            uj, vj, wj, hj = boxes[j]
            if uj - ui - widest >= limit:  # this box and every later one lie beyond the limit along u
                break
            if max(uj - ui - wi, ui - uj - wj, vj - vi - hi, vi - vj - hj) < limit:
                out[i].append(j)
                out[j].append(i)
    return out


def _window_share(bbox: np.ndarray, k: int, others: Sequence[int], window: tuple[int, int, int, int]) -> np.ndarray:
    """The share of each pixel of cluster ``k``'s soft-centroid ``window`` (u0, v0, u1, v1) that is cluster
    ``k``'s light: 1 where its box (``bbox``) is nearer than every box of ``others`` (Euclidean distance from the
    pixel to the box), 0 where another is nearer, 1 / m where m boxes tie (a tied pixel's light is split, so the
    windows of two neighbours together count each pixel once)."""
    u0, v0, u1, v1 = window
    uu = np.arange(u0, u1)[None, :]
    vv = np.arange(v0, v1)[:, None]

    def dist2(m: int) -> np.ndarray:
        bu, bv, bw, bh = (int(x) for x in bbox[m])
        du = np.maximum(np.maximum(bu - uu, uu - (bu + bw - 1)), 0)
        dv = np.maximum(np.maximum(bv - vv, vv - (bv + bh - 1)), 0)
        return du * du + dv * dv

    own = dist2(k)
    share = np.ones(own.shape)
    for m in others:
        rival = dist2(int(m))
        share += rival == own
        share[rival < own] = np.inf
    return 1.0 / share


def cluster_centres(
    clusters: Clusters, mode: str = "cluster", diff: np.ndarray | None = None, floor: float = 10.0, grow_px: int = 2
) -> np.ndarray:
    """Cluster centres by first moments (eq. 2), in whole-image raw pixels (n, 2) as (u, v).

    ``mode`` (:data:`CENTROIDS`): "cluster" -- each pixel of the cluster counts with its difference-image value
    (a grey-weighted centroid); "binary" -- every pixel counts 1 (eq. 2 exactly); "soft" -- over the cluster's
    bounding box grown by ``grow_px`` pixels of the processed frame's difference image ``diff`` (required),
    each pixel counts ``max(diff - floor, 0)`` (module docstring), times its share of the cluster's light where
    another cluster's box is as near (:func:`_window_share`): two LEDs a few pixels apart (far off axis) light each
    other's windows, and without the split each centre is pulled towards the other."""
    if len(clusters) == 0:
        return np.zeros((0, 2))
    if mode not in CENTROIDS:
        raise ValueError(f"centroid mode must be one of {CENTROIDS}, got {mode!r}")
    origin = np.array(clusters.origin, dtype=float)
    if mode == "soft":
        if diff is None:
            raise ValueError("the soft centroid needs the difference image")
        out = np.empty((len(clusters), 2))
        near = _neighbours(clusters.bbox, grow_px)
        for k, (u0, v0, u1, v1) in enumerate(_centroid_windows(clusters, diff.shape, grow_px)):
            w = np.maximum(diff[v0:v1, u0:u1].astype(np.float64) - floor, 0.0)
            if near[k]:
                w *= _window_share(clusters.bbox, k, near[k], (u0, v0, u1, v1))
            s0 = w.sum()
            out[k] = (w.sum(axis=0) @ np.arange(u0, u1) / s0, w.sum(axis=1) @ np.arange(v0, v1) / s0)
        return out + origin
    flat = clusters.labels.ravel()
    pix = np.flatnonzero(flat)  # the clusters' pixels only
    lab = flat[pix]
    n_labels = int(lab.max()) + 1
    ii, jj = np.divmod(pix, clusters.labels.shape[1])
    wts = clusters.weights.ravel()[pix].astype(np.float64) if mode == "cluster" else np.ones(pix.size)
    s0 = np.bincount(lab, weights=wts, minlength=n_labels)
    su = np.bincount(lab, weights=wts * jj, minlength=n_labels)
    sv = np.bincount(lab, weights=wts * ii, minlength=n_labels)
    ids = clusters.ids
    off = np.array(clusters.offset, dtype=float) + origin
    return np.column_stack([su[ids] / s0[ids], sv[ids] / s0[ids]]) + off


def saturated_pixels(clusters: Clusters, on: np.ndarray, grow_px: int = 2) -> np.ndarray:
    """Per cluster, how many pixels of the ON frame ``on`` (uint8 grey, the processed frame) are at full scale
    (255) in the cluster's bounding box grown by ``grow_px`` -- the soft centroid's window (int array (n,)).

    A clipped LED core weighs full scale minus the room's light under it in the difference image, so its
    centroid moves with the light from one fix to the next by an amount the frame-noise model cannot know
    (``docs/error-model.md``, "Saturated LEDs"): the count says how far a frame pair is from the exposure its
    calibration assumed."""
    windows = _centroid_windows(clusters, on.shape, grow_px)
    return np.array([np.count_nonzero(on[v0:v1, u0:u1] == 255) for u0, v0, u1, v1 in windows], dtype=np.int64)


# ================================================================================================ step 5
def correct_points(calib: OverheadCalibration, uv: np.ndarray) -> np.ndarray:
    """The spherical transformation (paper 2.1, Baczyk 2001) of the few cluster centres only: raw
    whole-image pixels (n, 2) -> corrected pixels, with the CALIBRATED radial model (never the simulator's
    lens)."""
    return calib.correct(np.asarray(uv, dtype=float).reshape(-1, 2))


# ================================================================================================ step 6
@dataclass(frozen=True)
class Pattern:
    """A group of 3 or 4 points consistent with ONE LED rectangle.

    ``points``: indices into the searched point list; ``uv_raw`` / ``uv_c`` / ``xy``: their raw pixels,
    corrected pixels and camera floor coordinates (m, on the LED plane); ``triangles``: the right-angled
    triangles found among them, as (A, B, C) point indices (A, B the hypotenuse, C the right angle);
    ``score``: RMS relative side error of those triangles; ``centre_xy``: the pattern centre in camera floor
    coordinates (mean of the hypotenuse midpoints); ``rivals``: other patterns sharing points with this one
    that fit equally well (ambiguity)."""

    points: tuple[int, ...]
    uv_raw: np.ndarray
    uv_c: np.ndarray
    xy: np.ndarray
    triangles: tuple[tuple[int, int, int], ...]
    score: float
    centre_xy: np.ndarray
    rivals: tuple[Pattern, ...] = ()

    @property
    def ambiguous(self) -> bool:
        """Whether another pattern for the same points fits equally well."""
        return bool(self.rivals)


@dataclass(frozen=True)
class PatternSearch:
    """Everything :func:`find_patterns` found: ``triangles`` (k, 3) (A, B, C) point indices with their
    ``triangle_scores``; ``patterns`` the selected, mutually disjoint rectangles (one per robot in view),
    best first, each with its equally fitting ``rivals``."""

    triangles: np.ndarray
    triangle_scores: np.ndarray
    patterns: tuple[Pattern, ...]


@lru_cache(maxsize=64)
def _triples(n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Index arrays (A, B, C) of every triangle of n points with A < B (the hypotenuse) and C the third."""
    a, b, c = np.meshgrid(np.arange(n), np.arange(n), np.arange(n), indexing="ij")
    valid = (a < b) & (c != a) & (c != b)
    out = (a[valid], b[valid], c[valid])
    for arr in out:
        arr.flags.writeable = False
    return out


def _triangle_table(
    xy: np.ndarray, length: float, width: float, tol: PatternTolerances
) -> tuple[np.ndarray, np.ndarray]:
    """All right-angled triangles (A, B, C) with A < B the hypotenuse ends and C the right-angle vertex
    whose sides fit (length, width, diagonal) within ``tol`` (relative), and whose angle at C fits 90 deg
    within ``tol.angle_deg``; and their scores (RMS relative side error)."""
    n = len(xy)
    if n < 3:
        return np.zeros((0, 3), dtype=int), np.zeros(0)
    diag = math.hypot(length, width)
    a, b, c = _triples(n)
    va, vb = xy[a] - xy[c], xy[b] - xy[c]
    la, lb = np.hypot(va[:, 0], va[:, 1]), np.hypot(vb[:, 0], vb[:, 1])
    hv = xy[b] - xy[a]
    e_hyp = np.hypot(hv[:, 0], hv[:, 1]) / diag - 1.0
    # legs: (C-A, C-B) = (width, length) or (length, width), whichever fits better
    w_a, l_a, w_b, l_b = la / width - 1.0, la / length - 1.0, lb / width - 1.0, lb / length - 1.0
    swap = l_a * l_a + w_b * w_b < w_a * w_a + l_b * l_b
    ea = np.where(swap, l_a, w_a)
    eb = np.where(swap, w_b, l_b)
    sin_err = np.abs(va[:, 0] * vb[:, 0] + va[:, 1] * vb[:, 1]) / np.maximum(la * lb, 1e-12)
    ok = (
        (np.abs(e_hyp) <= tol.side)
        & (np.abs(ea) <= tol.side)
        & (np.abs(eb) <= tol.side)
        & (sin_err <= math.sin(math.radians(tol.angle_deg)))
    )
    score = np.sqrt((e_hyp**2 + ea**2 + eb**2) / 3.0)
    return np.column_stack([a[ok], b[ok], c[ok]]), score[ok]


def find_patterns(
    uv_c: np.ndarray,
    calib: OverheadCalibration,
    rectangle: tuple[float, float],
    led_height: float,
    tolerances: PatternTolerances | None = None,
    uv_raw: np.ndarray | None = None,
) -> PatternSearch:
    """Search the corrected points for the LED pattern (paper 2.1, Fig. 2F).

    The points are taken to the LED plane (camera floor coordinates, metres, ``calib.scale(led_height)`` per
    corrected pixel). A triangle of three points qualifies when its hypotenuse fits the rectangle's diagonal,
    its legs its ``rectangle`` = (length, width) and its right angle 90 deg, within ``tolerances``: 3 LEDs of
    a robot give 1 triangle, 4 give 4. Triangles are grouped into rectangles: the fourth corner predicted by
    A + B - C must match a found point (then the group has 4 points and every triangle of the group must
    predict that same point), else the group is the 3 points. Groups that share points compete: the one with
    more points, then the lower score, wins; a loser with as many points and a score within
    ``ambiguity_margin`` of the winner is kept as its rival (ambiguous). Disjoint groups are different robots
    and are all returned (the caller picks by the prior). Points that belong to no group (reflections,
    another robot's stray LEDs, noise) are thereby rejected. ``uv_raw`` (raw pixels of the same points) is
    carried into the patterns for the covariance step.
    """
    tol = tolerances or PatternTolerances()
    uv_c = np.asarray(uv_c, dtype=float).reshape(-1, 2)
    raw = uv_c if uv_raw is None else np.asarray(uv_raw, dtype=float).reshape(-1, 2)
    length, width = (float(v) for v in rectangle)
    xy = calib.to_camera_floor(uv_c, led_height)
    tri, score = _triangle_table(xy, length, width, tol)
    if len(tri) == 0:
        return PatternSearch(tri, score, ())
    # the found point nearest each triangle's predicted fourth corner A + B - C, if within tolerance
    pred = xy[tri[:, 0]] + xy[tri[:, 1]] - xy[tri[:, 2]]
    dist = np.hypot(pred[:, None, 0] - xy[None, :, 0], pred[:, None, 1] - xy[None, :, 1])
    rows = np.arange(len(tri))[:, None]
    dist[rows, tri] = np.inf
    nearest = np.argmin(dist, axis=1)
    near_ok = dist[np.arange(len(tri)), nearest] <= tol.corner * min(length, width)
    fourths = [int(k) if good else -1 for k, good in zip(nearest, near_ok, strict=True)]
    corners = [frozenset(int(v) for v in t) for t in tri]
    groups: dict[frozenset[int], list[int]] = {}
    for i, pts in enumerate(corners):
        groups.setdefault(pts if fourths[i] < 0 else pts | {fourths[i]}, []).append(i)
    candidates: list[Pattern] = []
    fours = [g for g in groups if len(g) == 4]
    valid_fours = []
    for pts in fours:
        # every triangle of the group must be consistent with this ONE rectangle: keep the triangles on 3 of
        # its points whose predicted fourth corner is the remaining point
        members = [i for i, c in enumerate(corners) if c <= pts and fourths[i] >= 0 and c | {fourths[i]} == pts]
        valid_fours.append(pts)
        candidates.append(_pattern(pts, members, tri, score, raw, uv_c, xy))
    for pts, members in groups.items():
        if len(pts) == 3 and not any(pts < four for four in valid_fours):
            candidates.append(_pattern(pts, members, tri, score, raw, uv_c, xy))
    candidates.sort(key=lambda p: (-len(p.points), p.score, p.points))
    selected: list[Pattern] = []
    rivals: list[list[Pattern]] = []
    for cand in candidates:
        clash = [i for i, sel in enumerate(selected) if not set(sel.points).isdisjoint(cand.points)]
        if not clash:
            selected.append(cand)
            rivals.append([])
            continue
        for i in clash:
            best = selected[i]
            if len(cand.points) == len(best.points) and cand.score <= best.score + tol.ambiguity_margin:
                rivals[i].append(cand)
    patterns = tuple(replace(sel, rivals=tuple(r)) for sel, r in zip(selected, rivals, strict=True))
    return PatternSearch(tri, score, patterns)


def _pattern(
    pts: frozenset[int],
    members: list[int],
    tri: np.ndarray,
    score: np.ndarray,
    raw: np.ndarray,
    uv_c: np.ndarray,
    xy: np.ndarray,
) -> Pattern:
    """A :class:`Pattern` of the points ``pts`` with the triangles ``members``."""
    triangles = tuple((int(tri[j, 0]), int(tri[j, 1]), int(tri[j, 2])) for j in members)
    idx = sorted(pts)
    mids = np.array([(xy[t[0]] + xy[t[1]]) / 2.0 for t in triangles])
    return Pattern(
        tuple(idx),
        raw[idx],
        uv_c[idx],
        xy[idx],
        triangles,
        float(np.sqrt(np.mean(score[members] ** 2))),
        mids.mean(axis=0),
    )


# ================================================================================================ step 7
@dataclass(frozen=True)
class PoseFromPattern:
    """The pose of one pattern: ``ok``, ``pose`` [x, y, theta] (world), ``cov`` (3, 3), ``labels`` (LED index
    of each pattern point), ``diagonals`` ((LED i, LED j) of each hypotenuse used), ``reason`` and
    ``details`` (heading hypotheses, per-diagonal poses), ``centres_cov`` the covariance (n, 2, 2) of each pattern
    point's centre the pose was computed with (None without a pose)."""

    ok: bool
    pose: np.ndarray | None
    cov: np.ndarray | None
    labels: tuple[int, ...]
    diagonals: tuple[tuple[int, int], ...]
    reason: str | None
    details: dict = field(default_factory=dict)
    centres_cov: np.ndarray | None = None


@lru_cache(maxsize=4)
def _assignments(m: int) -> np.ndarray:
    """Every injective assignment of LED labels 0..3 to m points, (k, m)."""
    return np.array(list(itertools.permutations(range(4), m)), dtype=int)


def _rigid_fits(model: np.ndarray, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rigid least-squares fits (2-D Kabsch: rotation, translation, no reflection) of each point set of ``model``
    (k, m, 2) to the points ``xy`` (m, 2): the rotation angles (k,) and the fitted model points (k, m, 2)."""
    mc = model - model.mean(axis=1, keepdims=True)
    qc = xy - xy.mean(axis=0)
    sxx = np.einsum("km,m->k", mc[..., 0], qc[:, 0])
    syy = np.einsum("km,m->k", mc[..., 1], qc[:, 1])
    sxy = np.einsum("km,m->k", mc[..., 0], qc[:, 1])
    syx = np.einsum("km,m->k", mc[..., 1], qc[:, 0])
    phi = np.arctan2(sxy - syx, sxx + syy)
    c, s = np.cos(phi)[:, None], np.sin(phi)[:, None]
    fitted = np.stack([c * mc[..., 0] - s * mc[..., 1], s * mc[..., 0] + c * mc[..., 1]], axis=-1)
    return phi, fitted + xy.mean(axis=0)


def _label_hypotheses(xy: np.ndarray, leds_xy: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The LED layout fitted rigidly to the points ``xy`` (m, 2) for every label assignment (:func:`_rigid_fits`).
    Returns (assignments (k, m), rotation angles (k,) of the robot frame in the camera floor frame, RMS residuals
    (k,))."""
    perms = _assignments(len(xy))
    phi, fitted = _rigid_fits(leds_xy[perms], xy)
    rms = np.sqrt(np.mean(np.sum((fitted - xy) ** 2, axis=-1), axis=1))
    return perms, phi, rms


TILT_BOUND_SIGMAS = 3.0
"""A mount tilt within its tolerance: the tolerances are drawn as normals truncated at this many sigmas."""
TILT_MARGIN = 1.25
"""The rectangle check allows this times the residual such a tilt would leave (:func:`_tilt_residual_m`)."""
TILT_DIRECTIONS = 8
"""Directions of the tilt :func:`_tilt_residual_m` tries, equally spaced over half a turn."""


def _tilt_residual_m(
    calib: OverheadCalibration,
    pattern: Pattern,
    leds_xy: np.ndarray,
    height: float,
    systematics: OverheadSystematics | None,
) -> float:
    """RMS residual (m) of the LED layout fitted to the pattern's corners as the camera would show them tilted by
    :data:`TILT_BOUND_SIGMAS` x the systematics' tilt, in the worst of :data:`TILT_DIRECTIONS` directions, after
    its calibration absorbed what its workflow lets it (:func:`uncertainty.overhead_errors.refitted`, linear in
    the tilt's two components; a camera calibrated on a stand keeps its tilt): a robot under such a camera does
    not look like its layout by this much, which the rectangle check must allow. The bend is largest for a tilt
    about the axis across the line from the nadir to the robot, which the floor axes alone miss by up to 1/cos 45
    deg (measured: a 1.29 deg tilt bent a robot 35 deg off cam_west's axis 11.6 mm, where the worse floor axis
    at 1.48 deg gave 8.4 mm). 0 without a two-level calibration or a tilt."""
    if systematics is None or systematics.tilt <= 0.0 or calib.errors is None:
        return 0.0
    amount = TILT_BOUND_SIGMAS * systematics.tilt
    world = np.column_stack([calib.camera_floor_to_world(pattern.xy), np.full(len(pattern.xy), height)])
    worst = 0.0
    for a in np.arange(TILT_DIRECTIONS) * (math.pi / TILT_DIRECTIONS):  # a tilt and its opposite bend alike
        tx, ty = amount * math.cos(a), amount * math.sin(a)
        seen = calib.project_world(untilt(world, calib.position, (tx, ty)))
        if not np.all(np.isfinite(seen)):
            continue
        fitted = refitted(refitted(calib, calib.errors, "tilt_x", tx), calib.errors, "tilt_y", ty)
        xy = fitted.to_camera_floor(fitted.correct(seen), height)
        worst = max(worst, float(_label_hypotheses(xy, leds_xy)[2].min()))
    return worst


PATTERN_MISFIT_SIGMAS = 2.0
"""A fix's LED rectangle may fit the robot's layout this many times worse (RMS) than its LEDs' modelled errors
predict before its covariance is scaled up to the misfit (:func:`_misfit_factor`; the increase joins the per-frame
part). Under the model the RMS exceeds twice its expectation with probability 0.1 % (chi-square of 5 degrees of
freedom above 20)."""


def _misfit_factor(
    fit_rms_m: float,
    calib: OverheadCalibration,
    C_D: np.ndarray,
    pattern: Pattern,
    labels: Sequence[int],
    leds_xy: np.ndarray,
    height: float,
    systematics: OverheadSystematics | None,
) -> float:
    """The factor (>= 1) on a fix's covariance when the rectangle of its LED centres fits the layout
    worse than the model lets it: ``(fit_rms_m / (PATTERN_MISFIT_SIGMAS r_model))^2`` where above 1 (Birge's
    ratio), ``r_model = sqrt(5/4) sigma`` the RMS residual a rigid fit to four points (3 of their 8 coordinates)
    leaves under an error ``sigma`` per point and axis on the LED plane: the per-frame centroid noise (``C_D`` of
    the pattern's points, :attr:`PoseFromPattern.centres_cov`), the centroid
    offsets and the LEDs' placement of ``systematics``, and a third of the bend the rectangle check allows for a
    tilt at its bound (:func:`_tilt_residual_m` of the layout fitted to the centres, ``labels`` the LED of each
    of the ``pattern``'s points). A cluster that holds a LED and a light beside it (a reflection on
    the robot, a lamp) moves the LED's centre by part of their distance, which no term of the model holds: fixes
    0.5-1.3 cm off with 1 mm standard deviations left rectangles 24 mm off the layout against 0.4-1.1 mm."""
    sys_ = systematics or OverheadSystematics()
    noise = calib.scale(height) ** 2 * float(np.mean(np.trace(C_D, axis1=-2, axis2=-1))) / 2.0
    offsets = (_floor_per_raw_px(calib, pattern.uv_raw, height) * sys_.centroid_px) ** 2
    r_model = math.sqrt(1.25 * (noise + offsets + sys_.led_position_m**2))
    if fit_rms_m <= PATTERN_MISFIT_SIGMAS * r_model:
        return 1.0
    ideal = replace(pattern, xy=_rigid_fits(leds_xy[list(labels)][None], pattern.xy)[1][0])
    bend = _tilt_residual_m(calib, ideal, leds_xy, height, systematics) / TILT_BOUND_SIGMAS
    r_model = math.hypot(r_model, bend)
    return max(1.0, (fit_rms_m / (PATTERN_MISFIT_SIGMAS * r_model)) ** 2)


def _floor_per_raw_px(calib: OverheadCalibration, uv_raw: np.ndarray, height: float) -> float:
    """RMS over the points ``uv_raw`` of how far (m) a raw pixel of radial error moves a point on the plane at
    ``height``: ``(H - h) theta'(r) / cos^2 theta(r)`` (the floor radius is ``(H - h) tan theta``)."""
    r = np.hypot(*(np.asarray(uv_raw, dtype=float) - np.asarray(calib.center)).T)
    theta = calib.theta(r)
    g = (calib.position[2] - height) * calib.dtheta(r) / np.cos(np.minimum(theta, 1.55)) ** 2
    return float(np.sqrt(np.mean(g * g)))


def pose_from_pattern(
    pattern: Pattern,
    calib: OverheadCalibration,
    leds_layout: Any,
    prior: Sequence[float] | None = None,
    config: LedPipelineConfig | None = None,
    *,
    hypotheses: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None,
) -> PoseFromPattern:
    """Pose and covariance of a robot from its LED pattern (paper eq. 3-8, 20-23).

    Which LED is which: every assignment of LED labels to the pattern's points is fitted rigidly to the
    layout (``leds_layout.positions()``, order (+x,+y), (+x,-y), (-x,-y), (-x,+y); ``hypotheses``: these fits,
    when the caller has made them already); for a rectangle that is
    not a square the best two are the same up to a rotation by pi -- the symmetric pattern's ambiguity: on
    which side of the diagonal A -> B the right-angle vertex C lies, and which leg is the long one, fix the
    diagonal (0-2 or 1-3) and alpha_AB up to pi. The hypothesis whose heading is nearest the ``prior``
    heading is taken (none within ``prior_heading_tol_deg``, or no prior without ``force_without_prior``:
    ``ambiguous``). Then each diagonal present (:data:`uncertainty.overhead.DIAGONALS`: LED 2 -> 0 and
    3 -> 1) gives a pose and covariance through :func:`uncertainty.overhead.hypotenuse_pose` (eq. 3-8,
    20-22: C_D at the raw pixels -- the per-frame centroid noise of the calibration's two-level model
    (:func:`uncertainty.overhead_errors.frame_cov`) or, for a calibration without one, the paper's primary maps
    --, s = calib.scale(LED height), X_K = camera position and yaw); two diagonals are fused by the static
    Kalman filter (eq. 23,
    :func:`uncertainty.overhead.fuse_two`). A diagonal with an LED outside the calibrated area is not used;
    with none left the reason is ``outside_fov``.
    """
    cfg = config or LedPipelineConfig()
    leds = np.asarray(leds_layout.positions(), dtype=float)
    height = float(np.mean(leds[:, 2]))
    perms, phi, rms = _label_hypotheses(pattern.xy, leds[:, :2]) if hypotheses is None else hypotheses
    best = float(rms.min())
    hyp = np.flatnonzero(rms <= best + 1e-6)
    headings = np.pi - np.remainder(np.pi - (calib.yaw + phi[hyp]), 2.0 * np.pi)  # wrapped to (-pi, pi]
    details: dict[str, Any] = {"heading_hypotheses": headings.tolist(), "fit_rms_m": best}
    if prior is not None:
        dist = np.abs(np.remainder(headings - float(prior[2]) + np.pi, 2.0 * np.pi) - np.pi)
        pick = int(np.argmin(dist))
        details["prior_heading_error_deg"] = math.degrees(dist[pick])
        if dist[pick] > math.radians(cfg.prior_heading_tol_deg) or np.count_nonzero(dist <= dist[pick] + 1e-9) > 1:
            return PoseFromPattern(False, None, None, (), (), "ambiguous", details)
    elif cfg.force_without_prior:
        pick = int(np.argmin(np.abs(headings)))
        details["heading_forced"] = True
    else:
        return PoseFromPattern(False, None, None, (), (), "ambiguous", details)
    labels = tuple(int(v) for v in perms[hyp[pick]])
    where = {lab: i for i, lab in enumerate(labels)}
    fast = calib.fast
    in_cal = np.asarray(fast.calibrated(pattern.uv_raw), dtype=bool)
    alphas = diagonal_alphas(leds)
    ia, ib, use, skipped = [], [], [], []
    for k, (a, b) in enumerate(DIAGONALS):
        if a not in where or b not in where:
            continue
        if in_cal[where[a]] and in_cal[where[b]]:
            ia.append(where[a])
            ib.append(where[b])
            use.append(k)
        else:
            skipped.append((a, b))
    if skipped:
        details["diagonals_outside_calibration"] = skipped
    if not use:
        return PoseFromPattern(False, None, None, labels, (), "outside_fov", details)
    if calib.frame_noise is None:  # the paper's model: C_D from the primary maps
        C_D = np.asarray(fast.primary_cov(pattern.uv_raw), dtype=float)
    else:  # two-level model: the per-frame centroid noise
        C_D = frame_cov(calib, calib.frame_noise, pattern.uv_raw)
    X_K = (float(calib.position[0]), float(calib.position[1]), float(calib.yaw))
    # both diagonals in one vectorised call of eq. 3-8, 20-22
    X, C = hypotenuse_pose(
        pattern.uv_c[ia], pattern.uv_c[ib], C_D[ia], C_D[ib], calib.center, calib.scale(height), alphas[use], X_K
    )
    details["diagonal_poses"] = np.asarray(X).tolist()
    details["diagonal_area95_cm2"] = (np.asarray(area95(np.asarray(C))) * 1e4).tolist()
    if len(use) == 2:
        x, cov = fuse_two(X[0], C[0], X[1], C[1])  # eq. 23
    else:
        x, cov = X[0], C[0]
    x = np.array([x[0], x[1], float(wrap_angle(x[2]))], dtype=float)
    cov = np.asarray(cov, dtype=float)
    diagonals = tuple(DIAGONALS[k] for k in use)
    return PoseFromPattern(True, x, 0.5 * (cov + cov.T), labels, diagonals, None, details, C_D)


# ================================================================================================ step 8
def roi_for_prior(
    calib: OverheadCalibration,
    prior_pose: Sequence[float],
    leds_layout: Any,
    margin_m: float,
    image_size: tuple[int, int] | None = None,
    pad_px: int = 0,
) -> tuple[int, int, int, int] | None:
    """The region of interest (u0, v0, w, h) around a prior pose: the LED rectangle grown by ``margin_m`` on
    every side, at the LED height, projected with ``calib.project_world`` (corners and points along the
    edges, since the fish-eye bends straight lines), bounded, grown by ``pad_px`` pixels (give
    :attr:`LedPipelineConfig.filter_radius_px` + 1 for a result identical to the full frame's) and clipped to
    the image (``image_size`` (W, H), default the calibration's). None when nothing of it is in view."""
    W, H = calib.image_size if image_size is None else image_size
    leds = np.asarray(leds_layout.positions(), dtype=float)
    a = float(np.max(np.abs(leds[:, 0]))) + margin_m
    b = float(np.max(np.abs(leds[:, 1]))) + margin_m
    t = np.linspace(-1.0, 1.0, 9)
    edge = np.concatenate(
        [
            np.column_stack([a * t, np.full_like(t, b)]),
            np.column_stack([a * t, np.full_like(t, -b)]),
            np.column_stack([np.full_like(t, a), b * t]),
            np.column_stack([np.full_like(t, -a), b * t]),
            [[0.0, 0.0]],
        ]
    )
    x, y, th = (float(v) for v in prior_pose)
    c, s = math.cos(th), math.sin(th)
    world = np.column_stack(
        [
            x + c * edge[:, 0] - s * edge[:, 1],
            y + s * edge[:, 0] + c * edge[:, 1],
            np.full(len(edge), float(np.mean(leds[:, 2]))),
        ]
    )
    uv = calib.project_world(world)
    uv = uv[np.all(np.isfinite(uv), axis=1)]
    if len(uv) == 0:
        return None
    u0 = max(0, math.floor(uv[:, 0].min()) - pad_px)
    v0 = max(0, math.floor(uv[:, 1].min()) - pad_px)
    u1 = min(W, math.ceil(uv[:, 0].max()) + 1 + pad_px)
    v1 = min(H, math.ceil(uv[:, 1].max()) + 1 + pad_px)
    if u1 <= u0 or v1 <= v0:
        return None
    return (int(u0), int(v0), int(u1 - u0), int(v1 - v0))


def pipeline_roi(
    calib: OverheadCalibration, prior_pose: Sequence[float], leds_layout: Any, config: LedPipelineConfig
) -> tuple[int, int, int, int] | None:
    """The region of interest :func:`locate_robot` needs around ``prior_pose`` under ``config`` (step 8):
    :func:`roi_for_prior` with ``config.roi_margin_m`` and a pad of ``config.filter_radius_px + 1`` pixels, so
    that the result on the region is the one on the whole frame."""
    return roi_for_prior(calib, prior_pose, leds_layout, config.roi_margin_m, pad_px=config.filter_radius_px + 1)


# ================================================================================================ step 9
@dataclass(frozen=True)
class LedResult:
    """The result of :func:`locate_robot`.

    ``ok``; ``pose`` [x, y, theta] (world, m and rad) and ``cov`` (3, 3) (order x, y, theta) or None:
    ``cov_frame + cov_sys`` for a calibration with the two-level error model (``cov_frame`` the per-frame part
    from the measured LEDs, ``cov_sys`` the systematic part, :mod:`uncertainty.overhead_errors`), else the
    paper's eq. 18-23 (``cov_frame``, ``cov_sys`` None); ``area95_cm2`` the 95 % position ellipse area (cm^2)
    of ``cov`` or None; ``leds_matched`` the LED indices found
    (layout order); ``reason`` None when ok, else one of :data:`REASONS`; ``diagnostics`` (JSON-ready):
    ``clusters_found``, ``clusters_kept``, ``threshold``, ``centres_raw`` / ``centres_corrected`` (of the kept
    clusters, whole-image pixels), ``centres_saturated_px`` (full-scale ON pixels in each one's centroid window,
    :func:`saturated_pixels`), ``triangles_found``, ``triangles_used`` ((A, B, C) indices into the
    centres), ``rectangles`` (how many disjoint ones: one per robot in view) and ``rectangle_centres`` (their
    world x, y), ``led_clusters`` (LED index -> centre index), ``diagonals`` (LED pairs used),
    ``diagonal_poses`` / ``diagonal_area95_cm2`` (each hypotenuse before the fusion of eq. 23),
    ``heading_hypotheses`` (the two headings of the symmetric pattern), ``roi``, ``timings_ms`` (per step) and,
    when relevant, ``note``. ``centres_px``: the raw whole-image pixel centre (u, v) of the cluster matched to each
    LED (to 1e-6 px, as ``centres_raw``), in layout order, None for an LED not matched; empty when the pipeline
    stopped before matching LEDs.
    """

    ok: bool
    pose: np.ndarray | None
    cov: np.ndarray | None
    area95_cm2: float | None
    leds_matched: tuple[int, ...]
    reason: str | None
    diagnostics: dict = field(default_factory=dict)
    cov_frame: np.ndarray | None = None
    cov_sys: np.ndarray | None = None
    centres_px: tuple[tuple[float, float] | None, ...] = ()

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready record with the stable keys ``ok``, ``pose``, ``cov``, ``cov_frame``, ``cov_sys``,
        ``area95_cm2``, ``leds_matched``, ``reason`` and ``diagnostics``, then ``centres_px``."""

        def matrix(m: np.ndarray | None) -> list | None:
            return None if m is None else np.asarray(m, dtype=float).tolist()

        return {
            "ok": self.ok,
            "pose": None if self.pose is None else [float(v) for v in self.pose],
            "cov": matrix(self.cov),
            "cov_frame": matrix(self.cov_frame),
            "cov_sys": matrix(self.cov_sys),
            "area95_cm2": self.area95_cm2,
            "leds_matched": [int(v) for v in self.leds_matched],
            "reason": self.reason,
            "diagnostics": jsonable(self.diagnostics),
            "centres_px": [None if c is None else [float(v) for v in c] for c in self.centres_px],
        }


def _frames(
    on: Any, off: Any, calib: OverheadCalibration, roi: Sequence[int] | None
) -> tuple[np.ndarray, np.ndarray, tuple[int, int, int, int]]:
    """Grey uint8 frames of the processed region and that region (u0, v0, w, h) in the whole image."""
    g_on, g_off = as_grey(on, "on"), as_grey(off, "off")
    if g_on.shape != g_off.shape:
        raise ValueError(
            f"the on frame has shape {np.shape(on)} but the off frame has {np.shape(off)}; they must match"
        )
    W, H = (int(v) for v in calib.image_size)
    h, w = g_on.shape
    if roi is None:
        if (w, h) != (W, H):
            raise ValueError(
                f"the frames are {w}x{h} but camera {calib.camera!r} is calibrated for {W}x{H}; "
                "pass roi=(u0, v0, w, h) for a region-of-interest frame"
            )
        return g_on, g_off, (0, 0, W, H)
    u0, v0, rw, rh = (int(v) for v in roi)
    if rw <= 0 or rh <= 0 or u0 < 0 or v0 < 0 or u0 + rw > W or v0 + rh > H:
        raise ValueError(f"roi ({u0}, {v0}, {rw}, {rh}) is not inside the {W}x{H} image")
    if (w, h) == (W, H):
        return g_on[v0 : v0 + rh, u0 : u0 + rw], g_off[v0 : v0 + rh, u0 : u0 + rw], (u0, v0, rw, rh)
    if (w, h) == (rw, rh):
        return g_on, g_off, (u0, v0, rw, rh)
    raise ValueError(f"the frames are {w}x{h}: neither the whole {W}x{H} image nor the {rw}x{rh} roi")


def _coding(
    g_on: np.ndarray, g_off: np.ndarray, region: tuple[int, int, int, int], kept: Clusters, cfg: LedPipelineConfig
) -> BlockCoding:
    """The block coding of the processed frames and the LED centroid offsets it may have brought
    (:func:`vision.overhead.coding.centroid_coding`), measured with the pipeline's own filter, difference and soft
    centroid on a window of the ``kept`` clusters; a coded pair under another centroid mode is not measured (no
    quality: refused as "compressed")."""
    u0, v0 = region[0], region[1]

    def centres(on: np.ndarray, off: np.ndarray, at: tuple[int, int]) -> np.ndarray:
        f_on, f_off = (
            homomorphic_filter(f, cfg.homomorphic_sigma_px, dark_offset=cfg.dark_offset, reference=cfg.reference_level)
            for f in (on, off)
        )
        shifted = replace(kept, bbox=kept.bbox - np.array([at[0], at[1], 0, 0]), origin=(u0 + at[0], v0 + at[1]))
        return cluster_centres(shifted, "soft", difference_image(f_on, f_off), cfg.centroid_floor, cfg.centroid_grow_px)

    margin = cfg.filter_radius_px + cfg.centroid_grow_px + BLOCK_PX
    return centroid_coding(g_on, g_off, region, kept.bbox, margin, centres, measure=cfg.centroid == "soft")


def _fail(
    reason: str, diagnostics: dict, leds: tuple[int, ...] = (), centres: tuple[tuple[float, float] | None, ...] = ()
) -> LedResult:
    return LedResult(False, None, None, None, leds, reason, diagnostics, centres_px=centres)


def locate_robot(
    on: np.ndarray,
    off: np.ndarray,
    calib: OverheadCalibration,
    leds_layout: Any,
    prior: Sequence[float] | None = None,
    roi: Sequence[int] | None = None,
    config: LedPipelineConfig | None = None,
    systematics: OverheadSystematics | None = None,
) -> LedResult:
    """Locate a robot from an LEDs-on / LEDs-off frame pair (the whole procedure of paper 2.1).

    ``on``, ``off``: uint8 grey (H, W) or BGR (H, W, 3) frames, of the same shape. Without ``roi`` they are
    whole images of the calibration's ``image_size``. With ``roi`` = (u0, v0, w, h) (whole-image pixels) they
    are EITHER whole images (then cropped to the roi) OR already roi-sized (w x h), e.g. a rendered region of
    interest; either way all pixel coordinates reported are whole-image pixels. For a roi result identical
    to the whole frame's, the roi must contain the LED clusters plus ``config.filter_radius_px``
    (:func:`roi_for_prior` with ``pad_px``).

    ``leds_layout``: the robot's LED layout (an object with ``positions()`` -> (4, 3) in the robot frame,
    layout order, and ``diameter``). ``prior``: the prior pose [x, y, theta] the request carries; it resolves
    the pi ambiguity of the pattern and picks one robot among several in view. Without it the result is
    ``ambiguous`` unless ``config.force_without_prior``.

    ``systematics``: the standard deviations of the systematic sources the calibration does not measure (mount
    tilt, camera height, LED placement, centroid offsets) for ``cov_sys`` (None: zero; the calibration's own
    fit error is always included when the calibration has the two-level model).

    Returns a :class:`LedResult`; an ordinary failure is a result with ``ok`` False and a ``reason``
    (``outside_fov``: the prior is outside the calibrated field of view; ``no_clusters``; ``too_few_leds``:
    fewer than 3 LED-sized clusters; ``no_pattern``: no LED rectangle (near the prior); ``ambiguous``;
    ``frames_swapped``: the robot's LEDs are darker in ``on`` than in ``off``; ``compressed``: the frames are
    block-coded, and the coding is not identified (:mod:`vision.overhead.coding`) or the centroid mode is not
    "soft"). Block-coded (JPEG) frames otherwise add the coding's centroid offsets to ``systematics``.
    Bad inputs (dtype, shape, on/off or image size mismatch, roi outside the image) raise ValueError.
    """
    cfg = config or LedPipelineConfig()
    t_start = time.perf_counter()
    timings: dict[str, float] = {}
    g_on, g_off, region = _frames(on, off, calib, roi)
    u0, v0 = region[0], region[1]
    leds = np.asarray(leds_layout.positions(), dtype=float)
    height = float(np.mean(leds[:, 2]))
    length = float(np.ptp(leds[:, 0]))
    width = float(np.ptp(leds[:, 1]))
    diag: dict[str, Any] = {"roi": None if roi is None else list(region), "timings_ms": timings}

    def tick(name: str, t0: float) -> float:
        t1 = time.perf_counter()
        timings[name] = round(1e3 * (t1 - t0), 4)
        return t1

    t = tick("frames", t_start)
    if prior is not None:
        prior = [float(v) for v in prior]
        if len(prior) != 3 or not all(math.isfinite(v) for v in prior):
            raise ValueError(f"prior must be three finite numbers [x, y, theta], got {prior}")
        with np.errstate(over="ignore", invalid="ignore"):  # a prior far off the room projects to inf / NaN
            uv_prior = np.asarray(calib.fast.project_world(np.array([[prior[0], prior[1], height]])), dtype=float)
        inside = bool(np.all(np.isfinite(uv_prior))) and bool(calib.fast.calibrated(uv_prior)[0])
        t = tick("prior_check", t)
        if not inside:
            diag["note"] = "the prior pose projects outside the calibrated field of view"
            timings["total"] = round(1e3 * (time.perf_counter() - t_start), 4)
            return _fail("outside_fov", diag)

    # 1. homomorphic filter, both frames
    shape = g_on.shape
    f_on = homomorphic_filter(
        g_on,
        cfg.homomorphic_sigma_px,
        dark_offset=cfg.dark_offset,
        reference=cfg.reference_level,
        out=_buffer("f_on", shape, np.float32),
    )
    f_off = homomorphic_filter(
        g_off,
        cfg.homomorphic_sigma_px,
        dark_offset=cfg.dark_offset,
        reference=cfg.reference_level,
        out=_buffer("f_off", shape, np.float32),
    )
    t = tick("homomorphic", t)
    # 2. difference and threshold (eq. 1)
    diff = difference_image(f_on, f_off, out=_buffer("diff", shape, np.float32))
    fov = None
    if cfg.mask_outside_fov:
        fov = calib.image_circle[v0 : v0 + shape[0], u0 : u0 + shape[1]]
    I_T = auto_threshold(diff, cfg.auto_k, cfg.auto_floor, fov) if cfg.threshold == "auto" else float(cfg.threshold)
    binary = threshold(diff, I_T)
    if fov is not None:
        binary = cv2.bitwise_and(binary, fov)
    diag["threshold"] = round(I_T, 4)
    changed = cv2.countNonZero(binary) / max(cv2.countNonZero(fov) if fov is not None else binary.size, 1)
    diag["changed_fraction"] = round(changed, 6)
    t = tick("difference_threshold", t)
    if changed > cfg.max_changed_fraction:
        diag["note"] = (
            f"{100 * changed:.1f} % of the pixels changed between the frames (at most "
            f"{100 * cfg.max_changed_fraction:g} %): noise, or the scene changed, not LEDs"
        )
        timings["total"] = round(1e3 * (time.perf_counter() - t_start), 4)
        return _fail("no_pattern", diag)
    # 3. labelling and pruning
    clusters = label_clusters(binary, diff, (u0, v0))
    diag["clusters_found"] = len(clusters)
    t = tick("label", t)
    if len(clusters) == 0:
        diag["clusters_kept"] = 0
        timings["total"] = round(1e3 * (time.perf_counter() - t_start), 4)
        return _fail("no_clusters", diag)
    if len(clusters) > cfg.max_clusters_found:
        diag["note"] = (
            f"{len(clusters)} clusters in the difference image (at most {cfg.max_clusters_found}): the "
            "frames differ everywhere (noise, or the scene changed), not at LEDs"
        )
        timings["total"] = round(1e3 * (time.perf_counter() - t_start), 4)
        return _fail("no_pattern", diag)
    diameter = float(leds_layout.diameter)
    kept, _ = prune_clusters(
        clusters,
        lambda uv: expected_led_area(calib, uv, diameter, height, cfg.area_halo_px),
        cfg.area_min_factor,
        cfg.area_max_factor,
        cfg.max_clusters,
    )
    diag["clusters_kept"] = len(kept)
    t = tick("prune", t)
    if len(kept) == 0:
        timings["total"] = round(1e3 * (time.perf_counter() - t_start), 4)
        return _fail("no_clusters", diag)
    # 4. centres (eq. 2)
    uv_raw = cluster_centres(kept, cfg.centroid, diff, cfg.centroid_floor, cfg.centroid_grow_px)
    diag["centres_saturated_px"] = saturated_pixels(kept, g_on, cfg.centroid_grow_px).tolist()
    t = tick("centres", t)
    coding = _coding(g_on, g_off, region, kept, cfg)
    diag["coding"] = {
        "blockiness": coding.blockiness,
        "jpeg_quality": coding.quality,
        "centroid_sigma_px": float(coding.sigma_px[0]) if coding.quality is not None else 0.0,
    }
    if not coding.covered:
        diag["note"] = "block-coded frames whose coding is not identified (or not measurable with this centroid)"
        timings["total"] = round(1e3 * (time.perf_counter() - t_start), 4)
        return _fail("compressed", diag)
    if coding.coded:
        base = systematics or OverheadSystematics()
        systematics = replace(base, centroid_px=math.hypot(base.centroid_px, float(coding.sigma_px[0])))
    t = tick("coding", t)
    # 5. fish-eye correction of the centres only
    uv_c = correct_points(calib, uv_raw)
    uv_raw6 = np.round(uv_raw, 6)  # the centres as reported (diagnostics, LedResult.centres_px)
    diag["centres_raw"] = uv_raw6.tolist()
    diag["centres_corrected"] = np.round(uv_c, 6).tolist()
    t = tick("correct", t)
    if len(kept) < 3:
        timings["total"] = round(1e3 * (time.perf_counter() - t_start), 4)
        return _fail("too_few_leds", diag)
    # 6. pattern search
    search = find_patterns(uv_c, calib, (length, width), height, cfg.pattern, uv_raw)
    diag["triangles_found"] = len(search.triangles)
    diag["rectangles"] = len(search.patterns)
    if search.patterns:
        centres = calib.camera_floor_to_world(np.array([p.centre_xy for p in search.patterns]))
        diag["rectangle_centres"] = np.round(centres, 6).tolist()
    t = tick("patterns", t)
    if not search.patterns:
        timings["total"] = round(1e3 * (time.perf_counter() - t_start), 4)
        return _fail("no_pattern", diag)
    # a rectangle whose corners the LED layout does not fit is not a robot (noise holds loose ones); the same
    # test for each pattern's rivals, so that the prior can only choose among rectangles that passed it
    fits = {
        id(q): _layout_fit(q, calib, leds[:, :2], height, cfg, systematics)
        for p in search.patterns
        for q in (p, *p.rivals)
    }
    fitted = {key: fit[0] for key, fit in fits.items()}

    def fits_layout(q: Pattern) -> bool:
        return fits[id(q)][1] <= fits[id(q)][2]

    fit_rms = np.array([fits[id(p)][1] for p in search.patterns])
    limit = np.array([fits[id(p)][2] for p in search.patterns])
    diag["rectangle_fit_rms_m"] = np.round(fit_rms, 6).tolist()
    robots = []
    for p in filter(fits_layout, search.patterns):
        robot = replace(p, rivals=tuple(filter(fits_layout, p.rivals)))
        fitted[id(robot)] = fitted[id(p)]
        robots.append(robot)
    if not robots:
        i = int(np.argmin(fit_rms / limit))
        diag["note"] = (
            f"the best rectangle's corners are {1e3 * fit_rms[i]:.1f} mm (RMS) off the LED layout "
            f"(at most {1e3 * limit[i]:.0f} mm there): no robot"
        )
        timings["total"] = round(1e3 * (time.perf_counter() - t_start), 4)
        return _fail("no_pattern", diag)
    # choose the robot: by the prior position, else the only (or, forced, the best) rectangle
    choice = _choose_pattern(robots, calib, prior, cfg)
    if choice[0] is None:
        timings["total"] = round(1e3 * (time.perf_counter() - t_start), 4)
        return _fail(choice[1], diag)
    chosen = choice[0]
    diag["triangles_used"] = [list(tr) for tr in chosen.triangles]
    # 7. pose (eq. 3-8, 20-23)
    result = pose_from_pattern(chosen, calib, leds_layout, prior, cfg, hypotheses=fitted[id(chosen)])
    diag["heading_hypotheses"] = result.details.get("heading_hypotheses", [])
    diag["pattern_fit_rms_m"] = result.details.get("fit_rms_m")
    for key in ("diagonal_poses", "diagonal_area95_cm2", "prior_heading_error_deg"):
        if key in result.details:
            diag[key] = result.details[key]
    if "diagonals_outside_calibration" in result.details:
        diag["diagonals_outside_calibration"] = result.details["diagonals_outside_calibration"]
    if result.details.get("heading_forced"):
        diag["note"] = "no prior: the heading hypothesis nearest 0 was forced (the pattern is symmetric)"
    matched = tuple(sorted(result.labels))
    at_led = {int(lab): int(chosen.points[i]) for i, lab in enumerate(result.labels)}
    diag["led_clusters"] = {str(lab): i for lab, i in at_led.items()}
    led_centres = tuple(
        (float(uv_raw6[at_led[k], 0]), float(uv_raw6[at_led[k], 1])) if k in at_led else None for k in range(len(leds))
    )
    diag["diagonals"] = [list(d) for d in result.diagonals]
    # the difference of eq. 1 has no sign: LEDs that are darker in the ON frame mean the frames were swapped
    at = np.rint(uv_raw[list(chosen.points)] - np.array([u0, v0])).astype(int)
    at = np.clip(at, 0, [shape[1] - 1, shape[0] - 1])
    signed = f_on[at[:, 1], at[:, 0]] - f_off[at[:, 1], at[:, 0]]
    diag["led_signed_difference"] = np.round(signed, 4).tolist()
    if np.median(signed) < 0.0:
        diag["note"] = "the LEDs are darker in the ON frame than in the OFF frame: the frames are swapped"
        timings["total"] = round(1e3 * (time.perf_counter() - t_start), 4)
        return _fail("frames_swapped", diag, (), led_centres)
    if not result.ok:
        tick("pose", t)
        timings["total"] = round(1e3 * (time.perf_counter() - t_start), 4)
        return _fail(result.reason or "ambiguous", diag, matched, led_centres)
    assert result.pose is not None and result.cov is not None  # result.ok: pose_from_pattern gives both
    cov_frame = cov_sys = None
    cov = result.cov
    if calib.frame_noise is not None:
        used = np.zeros((1, 4), dtype=bool)
        used[0, list(matched)] = True
        pred = predict_fix(
            calib.fast,
            calib.frame_noise,
            calib.errors,
            result.pose[None],
            leds_layout,
            systematics or OverheadSystematics(),
            used,
        )
        if not pred.valid[0]:
            diag["note"] = "the estimate lies where the calibrated model predicts no fix"
            tick("pose", t)
            timings["total"] = round(1e3 * (time.perf_counter() - t_start), 4)
            return _fail("outside_fov", diag, matched, led_centres)
        misfit_m = float(result.details["fit_rms_m"])
        assert result.centres_cov is not None  # result.ok
        factor = _misfit_factor(
            misfit_m, calib, result.centres_cov, chosen, result.labels, leds[:, :2], height, systematics
        )
        diag["pattern_misfit_factor"] = round(factor, 4)
        cov_frame, cov_sys = result.cov + pred.frame_shared[0], pred.cov_sys[0]
        cov_frame = cov_frame + (factor - 1.0) * (cov_frame + cov_sys)  # the misfit is this frame's
        cov = cov_frame + cov_sys
    area = float(area95(cov)) * 1e4
    tick("pose", t)
    timings["total"] = round(1e3 * (time.perf_counter() - t_start), 4)
    return LedResult(True, result.pose, cov, area, matched, None, diag, cov_frame, cov_sys, led_centres)


def _layout_fit(
    pattern: Pattern,
    calib: OverheadCalibration,
    leds_xy: np.ndarray,
    height: float,
    cfg: LedPipelineConfig,
    systematics: OverheadSystematics | None,
) -> tuple[Any, float, float]:
    """How well the robot's LED layout fits a rectangle: its label hypotheses, the best fit's RMS (m) and the
    largest RMS a robot's rectangle may have there (the plain limit, or beyond it what a mount tilt may leave)."""
    hypotheses = _label_hypotheses(pattern.xy, leds_xy)
    rms = float(hypotheses[2].min())
    limit = max(cfg.max_pattern_rms_m, cfg.max_pattern_rms_px * _floor_per_raw_px(calib, pattern.uv_raw, height))
    if rms > limit:
        limit = max(limit, TILT_MARGIN * _tilt_residual_m(calib, pattern, leds_xy, height, systematics))
    return hypotheses, rms, limit


def _choose_pattern(
    patterns: Sequence[Pattern], calib: OverheadCalibration, prior: Sequence[float] | None, cfg: LedPipelineConfig
) -> tuple[Pattern, None] | tuple[None, str]:
    """The pattern of the requested robot, or (None, reason)."""
    if prior is None:
        if len(patterns) > 1 and not cfg.force_without_prior:
            return None, "ambiguous"
        best = patterns[0]
        if best.ambiguous and not cfg.force_without_prior:
            return None, "ambiguous"
        return best, None
    target = np.asarray(prior[:2], dtype=float)
    options = []
    for p in patterns:
        for cand in (p, *p.rivals):
            centre = calib.camera_floor_to_world(cand.centre_xy)
            options.append((float(np.hypot(*(centre - target))), cand, p))
    options.sort(key=lambda o: o[0])
    dist, cand, group = options[0]
    if dist > cfg.prior_gate_m:
        return None, "no_pattern"
    # a rival for the same robot that the prior cannot tell apart
    for d2, _other, g2 in options[1:]:
        if g2 is group and d2 - dist < cfg.prior_separation_m and d2 <= cfg.prior_gate_m:
            return None, "ambiguous"
    return cand, None
