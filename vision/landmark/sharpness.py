"""How sharp a landmark's frame is in the image: the edge spread of the black frame band, measured on the frame
itself, and what the calibrated edge detector does at that spread.

The calibrated model of the sheet estimator's errors (:mod:`uncertainty.sheet_errors`) holds for frames as sharp
as the calibration's: where the band is a few pixels wide its two blurred steps overlap, and the edge detector's
sub-pixel position of each is pulled away from the other by an amount that depends on the band's width AND on the
blur (:class:`uncertainty.sheet_errors.EdgeResponse` tabulates it against the width at the calibration's blur).
A frame blurrier than that (defocus, motion, an image scaled or compressed on the way) has a larger pull, which
neither the response correction nor the covariance knows of.

Measuring the spread (:func:`measure_spread`): across each side of the inner frame, at ``PROFILE_LINES`` points
along its middle, the grey levels are sampled (:func:`vision.landmark.scan.bilinear`, as the edge detector samples
them) from inside the green gap, across the band and the white quiet zone, and averaged into one profile per side.
Its model is the sheet's ideal profile -- green, black for the band, white for the quiet zone, the wall beyond --
blurred by a Gaussian: ``p(s) = l_0 + sum_j (l_{j+1} - l_j) Phi((s - e_j) / sigma)``, steps ``e_0`` (inner edge),
``e_1 = e_0 + w`` (outer edge) and ``e_2 = e_1 + w margin / band`` (the sheet's edge), ``w`` the band's width in
the image from the inner frame's size (:func:`vision.landmark.detect.band_widths_px`); the levels enter linearly
and are solved for in closed form at each (``e_0``, ``sigma``) (variable projection), which a least-squares fit
finds. ``sigma`` is the edge spread of the sampled image: the lens, the renderer's or sensor's
pixel footprint and the bilinear sampling in one Gaussian; what the calibration measured on its own frames is the
reference (:class:`uncertainty.sheet_errors.EdgeSpread`).

What the detector then does (:func:`detector_offsets`): the same model profile, blurred by a given ``sigma`` and
sampled on the edge detector's own scan-line grid, run through its edge finder (:func:`vision.landmark.scan.
edge_positions`, the window, search range and sub-pixel centroid of the detection): the inner and outer edges'
offsets from the true ones. Their change from the calibration's spread to the measured one is the bias the
calibrated response leaves in a blurrier frame.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.optimize import least_squares
from scipy.special import ndtr

from vision.landmark.config import LandmarkPipelineConfig
from vision.landmark.layout import LandmarkLayout
from vision.landmark.scan import NEXT, FrameFit, ScanLines, bilinear, edge_positions

__all__ = [
    "CELL_CLEARANCE",
    "MIN_BAND_PX",
    "PROFILE_LINES",
    "BandProfile",
    "BlurCorrection",
    "FrameSpread",
    "band_profiles",
    "blur_correction",
    "detector_offsets",
    "measure_spread",
    "sides_without_band",
]

PROFILE_LINES = 24
"""Points along each side (over the scan lines' ``scan_t_range``) whose profiles are averaged into the side's."""

CELL_CLEARANCE = 3.0
"""The model profile leaves out the code cells beyond the green gap: it holds while their blurred edges stay this
many spreads (Gaussian sigmas) clear of the inner edge's centroid window, i.e. carry less than Phi(-3) = 0.13 % of
their contrast into it; a frame blurrier than that for its gap in the image is refused ("blurred")."""

_STEP_PX = 0.25
"""Sample step along a profile (pixels)."""


@dataclass(frozen=True)
class BandProfile:
    """The mean grey-level profile ``level`` (S,) across one side of the inner frame at outward offsets ``s``
    (S,) pixels from the fitted inner line, and the side's layout in the image: the band's width, the quiet
    zone's and the green gap's (pixels)."""

    s: np.ndarray
    level: np.ndarray
    band_px: float
    margin_px: float
    gap_px: float


@dataclass(frozen=True)
class FrameSpread:
    """The measured edge spread of a frame: per side of the inner frame the Gaussian ``sigma_px`` (NaN where the
    fit failed), the fitted ``levels`` (green, black, white, wall; grey levels) and the profile fit's RMS residual
    as a fraction of the green-black contrast (``misfit``) and the ``profiles`` fitted; ``sigma_px_median`` over
    the sides."""

    sigma_px: np.ndarray
    levels: np.ndarray
    misfit: np.ndarray
    profiles: tuple[BandProfile, ...] = ()

    @property
    def sigma_px_median(self) -> float:
        """The median spread over the sides that were fitted (NaN if none)."""
        ok = np.isfinite(self.sigma_px)
        return float(np.median(self.sigma_px[ok])) if ok.any() else math.nan


def _outward(corners: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per side of the clockwise-on-screen quadrilateral ``corners`` (4, 2): its direction and outward normal."""
    d = corners[NEXT] - corners
    t = d / np.linalg.norm(d, axis=1, keepdims=True)
    return t, np.stack([t[:, 1], -t[:, 0]], axis=1)


def band_profiles(
    grey: np.ndarray,
    roi: tuple[int, int, int, int],
    inner: FrameFit,
    band_px: np.ndarray,
    layout: LandmarkLayout,
    config: LandmarkPipelineConfig,
) -> list[BandProfile]:
    """The mean profile across each side of the found inner frame ``inner`` in the ROI's grey image ``grey``
    (module docstring), from ``0.8`` of the green gap inwards to the quiet zone's end and 3 px beyond outwards;
    ``band_px`` (4,) the band's width in the image across each side (:func:`vision.landmark.detect.
    band_widths_px`)."""
    assert inner.corners is not None
    corners = np.asarray(inner.corners, dtype=float)
    n_hat = _outward(corners)[1]
    t0, t1 = config.scan_t_range
    frac = t0 + (t1 - t0) * (np.arange(PROFILE_LINES) + 0.5) / PROFILE_LINES
    out = []
    for k in range(4):
        band = float(band_px[k])
        margin, gap = band * layout.margin / layout.frame_band, band * min(layout.gap) / layout.frame_band
        s = np.arange(-0.8 * gap, band + margin + 3.0 + 1e-9, _STEP_PX)
        base = corners[k] + frac[:, None] * (corners[NEXT[k]] - corners[k])
        pts = base[:, None, :] + s[None, :, None] * n_hat[k]
        level = bilinear(grey, pts[..., 0] - roi[0], pts[..., 1] - roi[1]).mean(axis=0)
        out.append(BandProfile(s, level, band, margin, gap))
    return out


def _steps(s: np.ndarray, edges: np.ndarray, sigma: float) -> np.ndarray:
    """(S, 4) the model's linear basis: a constant and the three blurred unit steps at ``edges`` (3,)."""
    return np.column_stack([np.ones_like(s), *(ndtr((s - e) / sigma) for e in edges)])


def _fit_profile(p: BandProfile) -> tuple[float, np.ndarray, float]:
    """(sigma, levels (4,), misfit) of the blurred-band model fitted to one profile (module docstring), the band's
    width held at the side's ``band_px``: left free, it trades against ``sigma`` where the two steps overlap and the
    fit then finds the band narrower and the spread smaller than they are."""
    steps = np.array([0.0, p.band_px, p.band_px + p.margin_px])

    def basis(x: np.ndarray) -> np.ndarray:
        return _steps(p.s, x[0] + steps, math.exp(x[1]))

    def resid(x: np.ndarray) -> np.ndarray:
        A = basis(x)
        coef = np.linalg.lstsq(A, p.level, rcond=None)[0]
        return A @ coef - p.level

    try:
        fit = least_squares(
            resid,
            np.array([0.0, math.log(0.7)]),
            bounds=(np.array([-1.5, math.log(0.2)]), np.array([1.5, math.log(6.0)])),
            x_scale=np.array([0.3, 0.2]),
            max_nfev=60,
        )
    except (ValueError, np.linalg.LinAlgError):
        return math.nan, np.full(4, np.nan), math.nan
    coef = np.linalg.lstsq(basis(fit.x), p.level, rcond=None)[0]
    levels = np.cumsum(coef)  # green, black, white, wall
    contrast = abs(levels[0] - levels[1])
    rms = float(np.sqrt(np.mean(fit.fun**2)))
    return math.exp(float(fit.x[1])), levels, (rms / contrast if contrast > 0 else math.inf)


def measure_spread(profiles: list[BandProfile]) -> FrameSpread:
    """The edge spread of a found inner frame (module docstring): the blurred-band model fitted to each side's
    mean profile ``profiles`` (:func:`band_profiles`)."""
    fits = [_fit_profile(p) for p in profiles]
    sigma, levels, misfit = (np.array([f[i] for f in fits]) for i in range(3))
    return FrameSpread(sigma, levels, misfit, tuple(profiles))


def _model_lines(s: np.ndarray, lo: float, hi: float, window: float, n: int) -> ScanLines:
    """``n`` scan lines of one side along the x axis at the sample offsets ``s``, searched over ``[lo, hi]``
    pixels with a centroid window of half-width ``window``, for :func:`detector_offsets`."""
    k = np.arange(s.size)
    return ScanLines(
        np.zeros((n, 2), dtype=np.float32),
        np.tile(np.array([[1.0, 0.0]], dtype=np.float32), (n, 1)),
        s.astype(np.float32),
        np.zeros(n, dtype=int),
        np.full(n, int(k[s >= lo][0]) + 1),
        np.full(n, int(k[s <= hi][-1]) - 1),
        np.full(n, window),
        1,
        (n,),
        np.zeros(2),
    )


def detector_offsets(
    sigma_px: float,
    band_px: float,
    margin_px: float,
    levels: np.ndarray,
    windows: tuple[float, float],
    search: tuple[tuple[float, float], tuple[float, float]],
    config: LandmarkPipelineConfig,
    phases: int = 8,
) -> tuple[float, float]:
    """Where the edge detector sees the inner and the outer edge of a band ``band_px`` wide (quiet zone
    ``margin_px``, grey ``levels`` green, black, white, wall) blurred by a Gaussian of ``sigma_px``: the mean over
    ``phases`` sample phases of its positions (:func:`vision.landmark.scan.edge_positions`, with the sides'
    centroid half-``windows`` (inner, outer) and ``search`` ranges ((in, out) of the inner edge, of the outer edge)
    pixels) less the true edges, positive outwards (away from the sheet's centre)."""
    h = config.sample_step_px
    edges = np.array([0.0, band_px, band_px + margin_px])
    out = []
    for polarity, at, window, (r_in, r_out) in (
        (-1.0, 0.0, windows[0], search[0]),
        (1.0, band_px, windows[1], search[1]),
    ):
        if not math.isfinite(window):
            out.append(math.nan)
            continue
        reach = max(r_in, r_out) + window + 2.0 * h
        s = np.arange(-math.ceil(reach / h), math.ceil(reach / h) + 1) * h
        shift = (np.arange(phases) / phases - 0.5) * h  # the true edge between samples
        x = at + s[None, :] + shift[:, None]
        prof = (_steps(x.ravel(), edges, sigma_px) @ np.concatenate([[levels[0]], np.diff(levels)])).reshape(x.shape)
        lines = _model_lines(s, -r_in, r_out, window, phases)
        pos, found, _ = edge_positions(prof.astype(np.float32), lines, polarity, config)
        seen = pos[:, 0] + shift
        out.append(float(np.mean(seen[found])) if found.any() else math.nan)
    return out[0], out[1]


@dataclass(frozen=True)
class BlurCorrection:
    """What a frame's measured edge spread changes in the sheet estimator's edge model: per sheet edge (inner
    0-3, outer 4-7) the extra ``offset_px`` of the edge detector beyond its calibrated response, along the
    estimator's edge normals (:func:`uncertainty.sheet.residuals`, towards the sheet's centre), and the standard
    deviation ``sigma_px`` of that offset, fixed at a pose (:func:`blur_correction`); ``reason`` "blurred" when the
    frame is beyond what the model covers."""

    offset_px: np.ndarray
    sigma_px: np.ndarray
    reason: str | None = None


def shows_band(levels: np.ndarray, k: int) -> bool:
    """Whether side ``k``'s fitted grey levels (green, black, white, wall) show the frame's band: black darker than
    green and than white by at least half the sides' median contrasts."""
    med = np.nanmedian(levels, axis=0)
    lv = levels[k]
    contrast = np.array([med[0] - med[1], med[2] - med[1]])
    own = np.array([lv[0] - lv[1], lv[2] - lv[1]])
    return bool(np.all(np.isfinite(lv)) and np.all(own >= 0.5 * contrast))


def side_levels(levels: np.ndarray, k: int) -> np.ndarray:
    """Side ``k``'s fitted grey levels (green, black, white, wall) where they show a band (:func:`shows_band`),
    else the sides' median levels (a side whose profile fit lost a step, e.g. the quiet zone against a white
    wall)."""
    return levels[k] if shows_band(levels, k) else np.nanmedian(levels, axis=0)


MIN_BAND_PX = 2.0
"""A side's band narrower than this in the image (pixels: an oblique view's far side) is not judged by
:func:`sides_without_band`: its two blurred steps merge and the profile fit cannot tell its levels apart."""


def sides_without_band(spread: FrameSpread) -> list[int]:
    """The sides (0-3: top, right, bottom, left) whose fitted profile shows no black band between the green and a
    white quiet zone (:func:`shows_band`) although the others do: the edge found there is not the sheet's frame
    but, say, an occluder's over the band (a bar over 15 % of the sheet: black and white both at the bar's 54
    grey levels against 2-13 and 113-149 on the other sides). Sides whose fit failed, or whose band is narrower
    than :data:`MIN_BAND_PX`, are not judged."""
    judged = [
        k for k, p in enumerate(spread.profiles) if p.band_px >= MIN_BAND_PX and np.all(np.isfinite(spread.levels[k]))
    ]
    if len(judged) < 3:
        return []
    return [k for k in judged if not shows_band(spread.levels[judged], judged.index(k))]


def side_offsets(
    sigma_px: float,
    profile: BandProfile,
    levels: np.ndarray,
    windows: tuple[float, float],
    config: LandmarkPipelineConfig,
) -> np.ndarray:
    """(2,) the detector's inner and outer offsets of one side at the spread ``sigma_px``, towards the sheet's
    centre (:func:`detector_offsets` with the last pass's search of ``config.refine_search_px`` each way)."""
    r = config.refine_search_px
    out = detector_offsets(sigma_px, profile.band_px, profile.margin_px, levels, windows, ((r, r), (r, r)), config)
    return -np.asarray(out)


def blur_correction(
    spread: FrameSpread,
    reference: tuple[float, float],
    windows: np.ndarray,
    config: LandmarkPipelineConfig,
) -> BlurCorrection:
    """The bias the calibrated edge detector has in a frame of measured ``spread`` beyond the calibration's
    ``reference`` (median, largest spread of its frames, :class:`uncertainty.sheet_errors.EdgeSpread`), per sheet
    edge: the detector's offsets on the model profile of each side (:func:`detector_offsets`, the side's own
    band, quiet zone and grey levels, centroid half-``windows`` (8,) of the inner and outer sides) at the
    measured spread less those at the calibration's median. Its standard deviation is half the offsets' change
    over the measured spread +- ``u``, ``u`` in quadrature the calibration frames' own range (largest less
    median: how sharp this frame was before it was blurred is not known) and the standard error of the sides'
    spreads. None of it for a frame no blurrier than the calibration's largest (zero correction), nor for the outer
    edges where their ``windows`` are NaN (the outer frame not found); "blurred" when the spread was measured on
    fewer than two sides, when on a side the code cells' blurred edges reach the inner edge's centroid window (the
    green gap less the window under :data:`CELL_CLEARANCE` times the measured spread, beyond the model) or
    the detector finds no edge on the model there."""
    zero = np.zeros(8)
    sig = spread.sigma_px
    ok = np.isfinite(sig)
    measured = spread.sigma_px_median
    median, upper = reference
    if not math.isfinite(measured) or measured <= upper:
        return BlurCorrection(zero, zero)
    if ok.sum() < 2:
        return BlurCorrection(zero, zero, "blurred")
    u = math.hypot(upper - median, float(np.std(sig[ok], ddof=1)) / math.sqrt(ok.sum()))
    lo, hi = max(measured - u, median), measured + u
    offset, sd = np.zeros(8), np.zeros(8)
    for k, p in enumerate(spread.profiles):
        win = (float(windows[k]), float(windows[4 + k]))
        if p.gap_px - win[0] < CELL_CLEARANCE * measured:
            return BlurCorrection(zero, zero, "blurred")
        at = {s: side_offsets(s, p, side_levels(spread.levels, k), win, config) for s in (median, lo, measured, hi)}
        keep = np.array([True, math.isfinite(win[1])])  # the outer edge only where the outer frame was found
        if not all(np.all(np.isfinite(v[keep])) for v in at.values()):
            return BlurCorrection(zero, zero, "blurred")
        offset[[k, 4 + k]] = np.where(keep, at[measured] - at[median], 0.0)
        sd[[k, 4 + k]] = np.where(keep, 0.5 * np.abs(at[hi] - at[lo]), 0.0)
    return BlurCorrection(offset, sd)
