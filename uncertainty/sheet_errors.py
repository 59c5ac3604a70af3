"""The two-level error model of a landmark fix by the sheet estimator (:mod:`uncertainty.sheet`).

A fix's error is the sum of two parts with different statistics (``docs/error-model.md``):

* **per frame** (``C_frame``): the edge points' noise, new in every frame (sensor noise, illumination). With
  edge-point noise ``sigma_k`` on edge ``k`` it is the inverse Fisher information of the fit,
  :func:`uncertainty.sheet.information`: ``C_frame = I^-1``.
* **systematic** (``C_sys``): what is fixed for an installation but unknown to the estimator, which takes the
  nominal design as true: where the landmark hangs (along its wall, in height, its yaw), how the camera is
  mounted (pitch, yaw), and a constant perpendicular offset of each edge (the print, the renderer's sampling,
  the edge detector's dependence on where the edge falls between pixels and what remains of its bias after
  the calibrated correction, :class:`EdgeResponse`). Each source ``s`` with covariance ``S`` moves the
  estimate by ``A_s = dp/ds`` (:func:`uncertainty.sheet.sensitivity`), so ``C_sys = sum_s A_s S A_s^T``. It is
  the same in every frame of one installation at one pose, and differs between installations (and, for the
  edge offsets, between poses: a robot a millimetre or a tenth of a degree elsewhere sees its edges at other
  sub-pixel phases).

A single fix's error has the covariance ``C_frame + C_sys``; the mean of N fixes at one pose has
``C_frame / N + C_sys``. :func:`predict_fix` evaluates all three before any image is taken.

Pure NumPy.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from uncertainty.ellipse import area95
from uncertainty.sheet import SheetCamera, SheetEdges, edge_motion, information, project_sheet, sensitivities

__all__ = [
    "PITCH_PRIOR",
    "REASONS",
    "EdgeNoise",
    "EdgeResponse",
    "EdgeSpread",
    "FixPrediction",
    "PixelNoise",
    "ResenseCorrection",
    "SheetModel",
    "SheetSystematics",
    "WallContrastRange",
    "frame_covariance",
    "predict_fix",
    "systematic_covariance",
]

_F = NDArray[np.float64]
_CM2_PER_M2 = 1e4

REASONS = {
    0: "ok",
    1: "behind the camera or seen from behind",
    2: "a corner of the sheet is outside the image",
    3: "too oblique",
    4: "too small in the image",
}


@dataclass(frozen=True)
class SheetSystematics:
    """Standard deviations of the systematic error sources of a landmark fix (SI units, angles in rad):
    the landmark's placement along its wall, in height and its yaw; the camera mount's pitch and yaw; a
    constant perpendicular offset of each edge in the image (pixels). All zero: an exactly built installation
    seen by an exact camera."""

    landmark_along_m: float = 0.0
    landmark_up_m: float = 0.0
    landmark_yaw: float = 0.0
    camera_pitch: float = 0.0
    camera_yaw: float = 0.0
    edge_offset_px: float = 0.0

    def __post_init__(self) -> None:
        for k, v in asdict(self).items():
            if not (math.isfinite(v) and v >= 0.0):
                raise ValueError(f"SheetSystematics.{k} must be a finite standard deviation >= 0, got {v!r}")

    def to_dict(self) -> dict[str, float]:
        """JSON-ready values (angles in rad, keys name their units where they have one)."""
        return {
            "landmark_along_m": self.landmark_along_m,
            "landmark_up_m": self.landmark_up_m,
            "landmark_yaw_rad": self.landmark_yaw,
            "camera_pitch_rad": self.camera_pitch,
            "camera_yaw_rad": self.camera_yaw,
            "edge_offset_px": self.edge_offset_px,
        }


@dataclass(frozen=True)
class EdgeNoise:
    """Per-frame noise of the edge points (pixels, perpendicular to the edge), measured on calibration frames
    (``vispos calibrate onboard``), for the inner and the outer edges of the black frame band.

    The noise is an *effective* point noise: the value that, with the points of an edge taken as independent,
    gives the frame-to-frame scatter of the fitted line that the calibration measured (neighbouring scan lines
    share pixels, so their points are not independent, and a line-fit residual would understate it).
    ``inner_px`` and ``outer_px`` hold at the gradient strengths ``inner_strength`` and ``outer_strength``
    (grey levels per pixel) with the edge detector's narrow centroid window; :meth:`sigma` scales them to the
    strength an image shows as ``(reference / strength) ** strength_exponent`` (within 1/3-3x; 0 strengths: no
    scaling) and by ``wide_factor`` where the detector uses its wide window, which it does where the nearest
    other edge across a side is at least ``wide_clear_px`` away in the image (more pixels in the window, more
    noise). The edge detector samples the grey levels across an edge by bilinear interpolation, so its noise
    depends on where the edge falls between pixel centres: an edge that keeps one sub-pixel phase ``phi`` along
    its length (an upright sheet edge seen without roll) has its noise scaled by ``exp(phase_cos cos 2 pi phi +
    phase_sin sin 2 pi phi)``, and one that crosses the pixel grid the average (the phase's mean ``z`` of
    ``exp(2 pi i phi)`` over the edge's points, :func:`vision.landmark.detect.edge_phases`, weights the terms).
    Predictions before an image take the reference strengths and no phase. ``outer_min_margin_px``: the quiet zone
    (white margin outside the band) the outer edge needs in the image to be found. The defaults of
    ``strength_exponent``, ``wide_factor``, ``wide_clear_px`` (1, 1, infinity) and of the phase terms (0) are the
    model of calibrations that did not measure them.
    """

    inner_px: float
    outer_px: float
    inner_strength: float = 0.0
    outer_strength: float = 0.0
    outer_min_margin_px: float = 2.0
    strength_exponent: float = 1.0
    wide_factor: float = 1.0
    wide_clear_px: float = math.inf
    phase_cos: float = 0.0
    phase_sin: float = 0.0

    def __post_init__(self) -> None:
        for k, v in asdict(self).items():
            if k in ("phase_cos", "phase_sin"):
                if not math.isfinite(v):
                    raise ValueError(f"EdgeNoise.{k} must be finite, got {v!r}")
                continue
            if (
                math.isnan(v)
                or v < 0.0
                or (math.isinf(v) and k != "wide_clear_px")
                or (k in ("inner_px", "outer_px", "wide_factor", "wide_clear_px") and v <= 0.0)
            ):
                raise ValueError(f"EdgeNoise.{k} must be finite and positive, got {v!r}")

    def wide(self, clear_px: ArrayLike) -> NDArray[np.bool_]:
        """Whether the detector's wide centroid window applies to edges whose nearest other edge across the
        side is ``clear_px`` away in the image."""
        return np.asarray(clear_px, dtype=float) >= self.wide_clear_px

    def sigma(self, strength: ArrayLike, outer: ArrayLike, wide: ArrayLike = False, phase: ArrayLike = 0.0) -> _F:
        """Effective edge-point noise (pixels) of edges with mean gradient ``strength`` (grey levels per pixel),
        outer edges where ``outer``, seen with the wide centroid window where ``wide``, with the sub-pixel phase
        ``phase`` (complex, the mean of ``exp(2 pi i phi)`` over the edge; 0: none) (class docstring)."""
        g = np.asarray(strength, dtype=float)
        o = np.asarray(outer, dtype=bool)
        base = np.where(o, self.outer_px, self.inner_px)
        ref = np.where(o, self.outer_strength, self.inner_strength)
        with np.errstate(invalid="ignore", divide="ignore"):
            scale = np.where((ref > 0) & (g > 0), ref / np.where(g > 0, g, 1.0), 1.0)
        factor = np.where(np.asarray(wide, dtype=bool), self.wide_factor, 1.0)
        z = np.asarray(phase, dtype=complex)
        factor = factor * np.exp(self.phase_cos * z.real + self.phase_sin * z.imag)
        return base * np.clip(scale, 1.0 / 3.0, 3.0) ** self.strength_exponent * factor

    def to_dict(self) -> dict[str, float | None]:
        """JSON-ready values (an infinite ``wide_clear_px`` as null)."""
        d: dict[str, float | None] = dict(asdict(self))
        if math.isinf(self.wide_clear_px):
            d["wide_clear_px"] = None
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> EdgeNoise:
        """Inverse of :meth:`to_dict`."""
        return cls(**{k: math.inf if (k == "wide_clear_px" and v is None) else float(v) for k, v in d.items()})


@dataclass(frozen=True)
class EdgeResponse:
    """Where the edge detector sees the edges of the black frame band, relative to the true edges, and how much
    a whole edge moves from one frame to the next, as functions of the band's width in the image (pixels):
    measured on calibration frames with ground truth (``vispos calibrate onboard``).

    When the band is only a few pixels wide, the blurred steps on either side of it overlap, and the sub-pixel
    position of each is pulled away from the other (the inner edge by ~0.24 px at a 1.5 px band, measured; the
    outer edge also feels the quiet zone's end). The offsets, along the estimator's edge normals
    (:func:`uncertainty.sheet.residuals`), are tabulated at the band widths ``knots_px`` (increasing) for the
    inner (``inner_px``) and the outer (``outer_px``) edges, linear in between and constant beyond the ends.
    The same overlap makes an edge's position depend on where it falls between pixels: ``inner_phase_px`` /
    ``outer_phase_px`` are the standard deviations of that offset of a whole edge over sub-pixel phases, at the
    knots; fixed while the robot stands still, new when it stands a pixel's worth elsewhere, so a systematic
    error of the fix at a pose. ``inner_residual_px`` / ``outer_residual_px``: the RMS of what the offset
    table leaves out at one pose besides the phase, also systematic (:func:`systematic_covariance`).
    """

    knots_px: tuple[float, ...]
    inner_px: tuple[float, ...]
    outer_px: tuple[float, ...]
    inner_phase_px: tuple[float, ...]
    outer_phase_px: tuple[float, ...]
    inner_residual_px: float = 0.0
    outer_residual_px: float = 0.0

    def __post_init__(self) -> None:
        k = np.asarray(self.knots_px, dtype=float)
        if k.ndim != 1 or k.size < 1 or not np.all(np.isfinite(k)) or np.any(np.diff(k) <= 0) or k[0] <= 0:
            raise ValueError(f"EdgeResponse.knots_px must be positive increasing band widths, got {self.knots_px!r}")
        for name in ("inner_px", "outer_px", "inner_phase_px", "outer_phase_px"):
            v = np.asarray(getattr(self, name), dtype=float)
            if v.shape != k.shape or not np.all(np.isfinite(v)) or (name.endswith("phase_px") and np.any(v < 0)):
                raise ValueError(f"EdgeResponse.{name} must be {k.size} finite values (pixels), one per knot")
        for name in ("inner_residual_px", "outer_residual_px"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0.0):
                raise ValueError(f"EdgeResponse.{name} must be a finite standard deviation >= 0, got {v!r}")

    def _at(self, inner: tuple[float, ...], outer: tuple[float, ...], band_px: ArrayLike, is_outer: ArrayLike) -> _F:
        w = np.asarray(band_px, dtype=float)
        o = np.broadcast_to(np.asarray(is_outer, dtype=bool), w.shape)
        return np.where(o, np.interp(w, self.knots_px, outer), np.interp(w, self.knots_px, inner))

    def offsets(self, band_px: ArrayLike, outer: ArrayLike) -> _F:
        """The detector's offset (pixels) of edges across a band ``band_px`` wide in the image, outer edges
        where ``outer`` (broadcast to ``band_px``'s shape)."""
        return self._at(self.inner_px, self.outer_px, band_px, outer)

    def systematic(self, band_px: ArrayLike, outer: ArrayLike) -> _F:
        """Standard deviation (pixels) of the offset of whole edges across a band ``band_px`` wide that is fixed
        at a pose: the sampling phase's and the table's residual, in quadrature."""
        o = np.broadcast_to(np.asarray(outer, dtype=bool), np.shape(band_px))
        phase = self._at(self.inner_phase_px, self.outer_phase_px, band_px, o)
        res = np.where(o, self.outer_residual_px, self.inner_residual_px)
        return np.sqrt(phase * phase + res * res)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready values."""
        d = asdict(self)
        return {k: list(v) if isinstance(v, tuple) else v for k, v in d.items()}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> EdgeResponse:
        """Inverse of :meth:`to_dict`."""

        def table(key: str) -> tuple[float, ...]:
            return tuple(float(v) for v in d[key])

        return cls(
            table("knots_px"),
            table("inner_px"),
            table("outer_px"),
            table("inner_phase_px"),
            table("outer_phase_px"),
            float(d["inner_residual_px"]),
            float(d["outer_residual_px"]),
        )


PITCH_PRIOR = math.radians(1.0)
"""Default standard deviation (rad) of the prior on the camera's pitch, which the sheet estimator estimates with
the pose: wide enough for a mount a few tenths of a degree off (and a landmark hung a few mm high or low, which
the pitch absorbs), narrow enough to keep a far sheet's fit well conditioned."""


@dataclass(frozen=True)
class PixelNoise:
    """The camera's own pixel noise, as a photon-transfer measurement or a datasheet gives it: per channel a
    variance of ``shot_gain * signal + read_sigma ** 2`` grey levels squared at a signal of ``signal`` grey
    levels, then rounding to 8 bits; ``channel_weights`` the weights of the grey image the edges are found on
    (an RGB camera's luminance, ITU-R BT.601, itself rounded to 8 bits) or None for a grey sensor."""

    shot_gain: float
    read_sigma: float
    channel_weights: tuple[float, ...] | None = (0.299, 0.587, 0.114)

    def __post_init__(self) -> None:
        for k in ("shot_gain", "read_sigma"):
            v = getattr(self, k)
            if not (math.isfinite(v) and v >= 0.0):
                raise ValueError(f"PixelNoise.{k} must be finite and >= 0, got {v!r}")

    def grey_variance(self, image: ArrayLike) -> _F:
        """(h, w) variance (grey levels squared) of the grey image made from ``image``: (h, w, C) uint8 channels
        weighted by ``channel_weights``, or (h, w) of a grey sensor. A channel at 255 is clipped and has no noise
        left; rounding adds 1/12 per rounding."""
        img = np.asarray(image, dtype=float)
        quantum = 1.0 / 12.0
        if self.channel_weights is None:
            if img.ndim != 2:
                raise ValueError(f"a grey sensor's image must be (h, w), got shape {img.shape}")
            return np.where(img < 255.0, self.shot_gain * img + self.read_sigma**2, 0.0) + quantum
        w = np.asarray(self.channel_weights, dtype=float)
        if img.ndim != 3 or img.shape[2] != w.size:
            raise ValueError(f"the image must be (h, w, {w.size}) for {w.size} channel weights, got shape {img.shape}")
        per_channel = np.where(img < 255.0, self.shot_gain * img + self.read_sigma**2, 0.0) + quantum
        return per_channel @ (w * w) + quantum


@dataclass(frozen=True)
class ResenseCorrection:
    """How much more a landmark fix moves from one frame to the next than the frame covariance re-sensing one
    image gives (:mod:`vision.landmark.resense`), against the frame band's width in the image (the median over
    its four sides): ``factor`` (variance ratio) at the band widths ``knots_px`` (increasing), linear in between
    and constant beyond. Re-sensing lays the last pass's scan lines where they were, while in a new frame they
    follow the earlier pass's lines and, where the band is narrow, the edge detector's sampling-phase error moves
    with them; and it takes the edges as independent, while the band's two edges share pixels. Measured by
    ``vispos calibrate onboard`` on pairs of sensings of one render."""

    knots_px: tuple[float, ...]
    factor: tuple[float, ...]

    def __post_init__(self) -> None:
        k, f = np.asarray(self.knots_px, dtype=float), np.asarray(self.factor, dtype=float)
        if k.ndim != 1 or k.size < 1 or f.shape != k.shape or np.any(np.diff(k) <= 0) or not np.all(k > 0):
            raise ValueError(
                f"ResenseCorrection.knots_px must be positive increasing band widths, got {self.knots_px!r}"
            )
        if not np.all(np.isfinite(f) & (f > 0)):
            raise ValueError(f"ResenseCorrection.factor must be positive variance ratios, got {self.factor!r}")

    def at(self, band_px: ArrayLike) -> _F:
        """The variance factor at band widths ``band_px`` (pixels)."""
        return np.interp(np.asarray(band_px, dtype=float), self.knots_px, self.factor)

    def to_dict(self) -> dict[str, list[float]]:
        """JSON-ready values."""
        return {"knots_px": list(self.knots_px), "factor": list(self.factor)}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> ResenseCorrection:
        """Inverse of :meth:`to_dict`."""
        return cls(tuple(float(v) for v in d["knots_px"]), tuple(float(v) for v in d["factor"]))


@dataclass(frozen=True)
class WallContrastRange:
    """The range of wall contrasts the calibration's frames showed (:class:`EdgeSpread`), against the frame band's
    width in the image (the median over its four sides): the 2.5 and 97.5 percentiles ``low`` and ``high`` of the
    frames whose band is about ``knots_px`` wide (increasing; linear in between and constant beyond). The contrast
    a frame's band profiles give scatters more where the band is narrow: a quiet zone of a pixel or two, blurred,
    shows the paper's white level only in part, and the profile fit trades that level against the spread (on the
    lab's own wall, frames 4.3-5 m away gave 0.78-1.05 where the calibration's range over all widths was
    0.81-0.88)."""

    knots_px: tuple[float, ...]
    low: tuple[float, ...]
    high: tuple[float, ...]

    def __post_init__(self) -> None:
        k = np.asarray(self.knots_px, dtype=float)
        lo, hi = np.asarray(self.low, dtype=float), np.asarray(self.high, dtype=float)
        if k.ndim != 1 or k.size < 1 or np.any(np.diff(k) <= 0) or not np.all(np.isfinite(k) & (k > 0)):
            raise ValueError(
                f"WallContrastRange.knots_px must be positive increasing band widths, got {self.knots_px!r}"
            )
        if lo.shape != k.shape or hi.shape != k.shape or not np.all(np.isfinite(lo) & np.isfinite(hi) & (lo <= hi)):
            raise ValueError(
                f"WallContrastRange.low and .high must be finite, low <= high, one per knot, got {self.low!r}, "
                f"{self.high!r}"
            )

    def at(self, band_px: float) -> tuple[float, float]:
        """``(low, high)`` at a band ``band_px`` wide (pixels)."""
        return (
            float(np.interp(band_px, self.knots_px, self.low)),
            float(np.interp(band_px, self.knots_px, self.high)),
        )

    def to_dict(self) -> dict[str, list[float]]:
        """JSON-ready values."""
        return {"knots_px": list(self.knots_px), "low": list(self.low), "high": list(self.high)}

    @classmethod
    def from_dict(cls, d: dict[str, Any] | list[float]) -> WallContrastRange:
        """Inverse of :meth:`to_dict`; a pair ``[low, high]`` (calibration files of version 6) is that range at every
        band width."""
        if isinstance(d, list):
            if len(d) != 2:
                raise ValueError(f"wall_contrast_range: a pair [low, high] or a table, got {d!r}")
            return cls((1.0,), (float(d[0]),), (float(d[1]),))
        if not isinstance(d, dict):
            raise ValueError(f"wall_contrast_range: a pair [low, high] or a table of knots_px, low, high, got {d!r}")
        missing = [k for k in ("knots_px", "low", "high") if k not in d]
        if missing:
            raise ValueError(f"wall_contrast_range: missing {', '.join(missing)}")
        return cls(
            tuple(float(v) for v in d["knots_px"]),
            tuple(float(v) for v in d["low"]),
            tuple(float(v) for v in d["high"]),
        )


@dataclass(frozen=True)
class EdgeSpread:
    """How sharp the calibration's frames were: the edge spread of the frame band (the Gaussian ``sigma`` of its
    blurred steps in the sampled image, :func:`vision.landmark.sharpness.measure_spread`, the median over a
    frame's four inner sides), its median ``sigma_px`` over the calibration's sensed frames and ``upper_px``, the
    largest of them (what a frame as sharp as the calibration's may show), from ``frames`` frames. A frame whose
    spread exceeds ``upper_px`` is outside the calibration: its edge detector's offsets differ from the
    calibrated response (:class:`EdgeResponse`), by what :func:`vision.landmark.sharpness.detector_offsets`
    derives. ``wall_contrast``: the median over the same frames of the wall's grey level beside the sheet, from the
    band's black (0) to the paper's white (1) (:func:`vision.landmark.backdrop.wall_contrast`), whose pull on the
    outer edges the response holds, and ``wall_contrast_range`` their range by the band's width
    (:class:`WallContrastRange`: a frame within it is as the calibration's); None: not measured (no backdrop
    correction)."""

    sigma_px: float
    upper_px: float
    frames: int = 0
    wall_contrast: float | None = None
    wall_contrast_range: WallContrastRange | None = None

    def __post_init__(self) -> None:
        if not (math.isfinite(self.sigma_px) and 0.0 < self.sigma_px <= self.upper_px < math.inf):
            raise ValueError(
                f"EdgeSpread needs 0 < sigma_px <= upper_px < inf, got {self.sigma_px!r}, {self.upper_px!r}"
            )
        if self.wall_contrast is not None and not math.isfinite(self.wall_contrast):
            raise ValueError(f"EdgeSpread.wall_contrast must be finite or None, got {self.wall_contrast!r}")
        if self.wall_contrast_range is not None and self.wall_contrast is None:
            raise ValueError("EdgeSpread.wall_contrast_range needs the wall_contrast it is the range of")

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready values."""
        return {
            "sigma_px": self.sigma_px,
            "upper_px": self.upper_px,
            "frames": self.frames,
            "wall_contrast": self.wall_contrast,
            "wall_contrast_range": None if self.wall_contrast_range is None else self.wall_contrast_range.to_dict(),
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> EdgeSpread:
        """Inverse of :meth:`to_dict` (and of a version 6 calibration file's, whose range is one pair)."""
        contrast, spread = d.get("wall_contrast"), d.get("wall_contrast_range")
        return cls(
            float(d["sigma_px"]),
            float(d["upper_px"]),
            int(d.get("frames", 0)),
            None if contrast is None else float(contrast),
            None if spread is None else WallContrastRange.from_dict(spread),
        )


@dataclass(frozen=True)
class SheetModel:
    """What the sheet estimator knows of its own errors: the per-frame edge ``noise`` (None: taken from each
    image's line-fit residuals), the ``systematics`` (standard deviations of what it takes as known),
    ``pitch_sigma``, the prior of the camera pitch it estimates with the pose (None: the pitch is taken as
    known), the edge detector's calibrated ``response`` (None: the edges are taken where they are seen) and the
    camera's ``pixel_noise`` (None: unknown), with which each detection measures its own edges' noise by
    re-sensing the image (:mod:`vision.landmark.resense`), scaled by the calibrated ``resense`` correction (None:
    as measured), and the calibration frames' edge ``spread`` (None: the frames' sharpness is not checked)."""

    noise: EdgeNoise | None = None
    systematics: SheetSystematics = SheetSystematics()
    pitch_sigma: float | None = PITCH_PRIOR
    response: EdgeResponse | None = None
    pixel_noise: PixelNoise | None = None
    resense: ResenseCorrection | None = None
    spread: EdgeSpread | None = None


def systematic_covariance(
    poses: ArrayLike,
    X_L: ArrayLike,
    z_l: float,
    edges: SheetEdges,
    cam: SheetCamera,
    sigma_px: ArrayLike,
    systematics: SheetSystematics,
    *,
    use: ArrayLike | None = None,
    variance_factor: float = 1.0,
    pitch_sigma: float | None = None,
    edge_px: ArrayLike | None = None,
) -> _F:
    """``C_sys`` (N, 3, 3) of fixes at ``poses`` (module docstring) with the edge weights ``sigma_px`` (K,) or
    (N, K) of the fit (the sensitivities depend on them), the edges ``use``d and the fit's pitch prior
    ``pitch_sigma`` (None: pitch known). ``variance_factor`` scales the variances of the placement and mount
    draws (e.g. the variance of a normal truncated at 3 sigma, 0.973). ``edge_px`` (K,) or (N, K): the edge
    detector's own fixed offsets per edge (:meth:`EdgeResponse.systematic`), independent of
    ``systematics.edge_offset_px``."""
    s = systematics
    P = np.asarray(poses, dtype=float).reshape(-1, 3)
    N, K = P.shape[0], len(edges)
    own = np.zeros(K) if edge_px is None else np.asarray(edge_px, dtype=float)
    offset = np.broadcast_to(np.sqrt(s.edge_offset_px**2 + own * own), (N, K))
    if use is not None:  # an edge not measured has no offset to carry
        offset = np.where(np.broadcast_to(np.asarray(use, dtype=bool), (N, K)), offset, 0.0)
    variances = {
        "landmark": np.array([s.landmark_along_m, s.landmark_up_m, s.landmark_yaw]) ** 2 * variance_factor,
        "camera": np.array([s.camera_pitch, s.camera_yaw]) ** 2 * variance_factor,
        "edges": offset * offset,
    }
    wanted = tuple(k for k, v in variances.items() if np.any(v > 0))
    A = sensitivities(P, X_L, z_l, edges, cam, sigma_px, wanted, use=use, pitch_sigma=pitch_sigma) if wanted else {}
    C = np.zeros((N, 3, 3))
    for k in wanted:
        C += np.einsum("nia,na,nja->nij", A[k], np.broadcast_to(variances[k], (N, A[k].shape[-1])), A[k])
    return 0.5 * (C + np.swapaxes(C, -1, -2))


def frame_covariance(
    poses: ArrayLike,
    X_L: ArrayLike,
    z_l: float,
    edges: SheetEdges,
    cam: SheetCamera,
    sigma_px: ArrayLike,
    *,
    use: ArrayLike | None = None,
    pitch_sigma: float | None = None,
) -> _F:
    """``C_frame = I^-1`` (N, 3, 3) (module docstring; :func:`uncertainty.sheet.information`, the pitch
    marginalised when estimated with the prior ``pitch_sigma``)."""
    info = information(poses, X_L, z_l, edges, cam, sigma_px, use=use, pitch_sigma=pitch_sigma)
    C = np.linalg.inv(info)
    return 0.5 * (C + np.swapaxes(C, -1, -2))


@dataclass(frozen=True)
class FixPrediction:
    """Predicted landmark fixes at N robot poses (:func:`predict_fix`): ``cov`` = ``cov_frame`` + ``cov_sys``
    (N, 3, 3, NaN where not valid), ``valid`` (N,), ``reason`` (N,) codes of :data:`REASONS`, ``outer`` (N,)
    whether the outer edges are expected to be found, ``area95_cm2`` and ``sigma_theta`` (rad) of ``cov``."""

    cov: _F
    cov_frame: _F
    cov_sys: _F
    valid: NDArray[np.bool_]
    reason: NDArray[np.int8]
    outer: NDArray[np.bool_]
    area95_cm2: _F
    sigma_theta: _F

    def reason_text(self, i: int) -> str:
        """The reason of pose ``i`` in words."""
        return REASONS[int(self.reason[i])]

    def to_dict(self, i: int) -> dict[str, Any]:
        """JSON-ready prediction of pose ``i``."""

        def m(a: _F) -> list | None:
            return None if not self.valid[i] else np.asarray(a[i]).tolist()

        return {
            "valid": bool(self.valid[i]),
            "reason": REASONS[int(self.reason[i])],
            "cov": m(self.cov),
            "cov_frame": m(self.cov_frame),
            "cov_sys": m(self.cov_sys),
            "area95_cm2": float(self.area95_cm2[i]) if self.valid[i] else None,
        }


def predict_fix(
    poses: ArrayLike,
    X_L: ArrayLike,
    z_l: float,
    edges: SheetEdges,
    cam: SheetCamera,
    resolution: tuple[int, int],
    noise: EdgeNoise,
    systematics: SheetSystematics,
    *,
    margin_m: float,
    band_m: float,
    gap_m: float | None = None,
    pitch_sigma: float | None = PITCH_PRIOR,
    max_obliquity: float = math.radians(60.0),
    min_edge_px: float = 10.0,
    image_margin_px: float = 1.0,
    variance_factor: float = 1.0,
    response: EdgeResponse | None = None,
) -> FixPrediction:
    """The sheet estimator's fix at N robot ``poses`` before any image: which poses give a fix, and its
    ``C_frame``, ``C_sys`` and total covariance (module docstring).

    ``edges`` must be the inner edges (K = 4) followed by the outer ones (4 more, optional); the outer edges
    count only where the quiet zone (``margin_m`` of white paper outside the band, ``band_m`` wide) is at least
    ``noise.outer_min_margin_px`` wide in the image. The edge noise is the wide centroid window's where the
    nearest other edge across a side is far enough (:meth:`EdgeNoise.wide`): the band's far edge or, for the
    inner edges, the code area ``gap_m`` inside them (None: as wide as the band), for the outer edges the end of
    the quiet zone. ``pitch_sigma``: the estimator's pitch prior and
    ``response`` the edge detector's calibrated response, whose fixed offsets count as systematic (as in
    :class:`SheetModel`). A pose is valid when the whole sheet outline is in front
    of the camera and inside the image (``image_margin_px``), the camera is in front of the sheet within
    ``max_obliquity`` of its normal, and the shortest inner edge is at least ``min_edge_px`` long.
    """
    P = np.asarray(poses, dtype=float).reshape(-1, 3)
    if not np.all(np.isfinite(P)):
        raise ValueError("robot poses must be finite")
    n = P.shape[0]
    K = len(edges)
    if K not in (4, 8):
        raise ValueError(f"edges must be the 4 inner edges, optionally followed by the 4 outer ones; got {K}")
    X = np.asarray(X_L, dtype=float)
    _, ends, length = edge_motion(P, X, z_l, edges, cam, wrt="edges")
    W, H = (int(v) for v in resolution)
    # validity: in front and facing, in the image, not too oblique, large enough
    c, s = np.cos(P[:, 2]), np.sin(P[:, 2])
    cam_xy = np.stack([P[:, 0] + c * cam.x - s * cam.y, P[:, 1] + s * cam.x + c * cam.y], axis=-1)
    rel = cam_xy - X[:2]
    dist = np.hypot(rel[:, 0], rel[:, 1])
    front = rel[:, 0] * math.cos(X[2]) + rel[:, 1] * math.sin(X[2])
    pts = ends.reshape(n, -1, 2)
    behind = ~np.all(np.isfinite(pts), axis=(1, 2)) | (front <= 0.0)
    with np.errstate(invalid="ignore"):
        outside = ~np.all(
            (pts[..., 0] >= image_margin_px - 0.5)
            & (pts[..., 0] <= W - 0.5 - image_margin_px)
            & (pts[..., 1] >= image_margin_px - 0.5)
            & (pts[..., 1] <= H - 0.5 - image_margin_px),
            axis=1,
        )
        oblique = front < math.cos(max_obliquity) * dist
        small = np.fmin.reduce(length[:, :4], axis=1) < min_edge_px
    reason = np.zeros(n, dtype=np.int8)
    for code, bad in ((4, small), (3, oblique), (2, outside), (1, behind)):
        reason[bad] = code
    valid = reason == 0
    # the quiet zone's width in the image, across each outer edge: the band's image scale at that edge
    use = np.ones((n, K), dtype=bool)
    px_per_m = _edge_scales(P, X, z_l, edges, cam)  # (n, K) across each edge
    if K == 8:
        use[:, 4:] = (margin_m * np.fmin.reduce(px_per_m[:, 4:], axis=1) >= noise.outer_min_margin_px)[:, None]
    outer = np.arange(K) >= 4
    clear_m = np.where(outer, min(band_m, margin_m), min(band_m, band_m if gap_m is None else gap_m))
    sigma = noise.sigma(np.zeros(K), outer, noise.wide(clear_m * px_per_m))  # (n, K)
    nan = np.full((n, 3, 3), np.nan)
    C_frame, C_sys = nan.copy(), nan.copy()
    if np.any(valid):
        Pv, uv = P[valid], use[valid]
        band_px = band_m * px_per_m[valid][:, np.arange(K) % 4]  # the band's width across edge k's side
        sv = sigma[valid]
        C_frame[valid] = frame_covariance(Pv, X, z_l, edges, cam, sv, use=uv, pitch_sigma=pitch_sigma)
        C_sys[valid] = systematic_covariance(
            Pv,
            X,
            z_l,
            edges,
            cam,
            sv,
            systematics,
            use=uv,
            variance_factor=variance_factor,
            pitch_sigma=pitch_sigma,
            edge_px=None if response is None else response.systematic(band_px, outer),
        )
    cov = C_frame + C_sys
    area = np.full(n, np.nan)
    st = np.full(n, np.nan)
    if np.any(valid):
        area[valid] = area95(cov[valid]) * _CM2_PER_M2
        st[valid] = np.sqrt(cov[valid][:, 2, 2])
    return FixPrediction(cov, C_frame, C_sys, valid, reason, use[:, -1] & (K == 8), area, st)


def _edge_scales(P: _F, X: _F, z_l: float, edges: SheetEdges, cam: SheetCamera) -> _F:
    """Image scale (N, K) (pixels per metre on the sheet, perpendicular to each edge, at its midpoint): the
    projected distance between the midpoint and a point 1 cm further out."""
    e = np.asarray(edges.endpoints)
    mid = e.mean(axis=1)  # (K, 2)
    normal = np.sign(mid) * (np.abs(mid) == np.abs(mid).max(axis=1, keepdims=True))
    probe = np.concatenate([mid, mid + 0.01 * normal])
    uv = project_sheet(P, X, z_l, probe, cam)
    K = len(mid)
    return np.linalg.norm(uv[:, K:] - uv[:, :K], axis=-1) / 0.01
