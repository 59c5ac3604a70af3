"""Seeded camera sensor model, applied to a clean render as a separate step.

The renderer gives a :class:`CleanFrame`: two float layers of the same shape, ``(H, W)`` or
``(H, W, 3)`` (RGB):

- ``reflectance``: the scene as lit by uniform light, in [0, 1] (1 = white diffuse surface);
- ``emission``: light emitted by the LEDs, >= 0 and unbounded (LEDs are bright and saturate).

:func:`apply_sensor` turns it into the 8-bit frame a camera would deliver. The physical chain, in order:

1. **Irradiance** ``E = L(u, v) * reflectance + emission``. ``L`` is the natural illumination, a
   smooth, slowly varying, log-normal multiplicative field with mean 1 (:func:`illumination_field`).
   It multiplies only reflected light, never the LEDs' own emission. This is the "uneven natural
   lighting" that the overhead-camera pipeline must remove with a homomorphic filter (paper,
   section 2.1): illumination varies slowly, reflectance changes fast. For an LEDs-on / LEDs-off pair
   the second frame's field is perturbed slightly (:func:`perturb_illumination`), as flickering
   daylight or a passing cloud would do, so the difference image does not cancel the background
   exactly.
2. **Grey conversion** (when ``effects.grey`` and the input is RGB). A B/W camera has one sensor plane,
   so this is done on the irradiance, before any noise, with luminance weights 0.299, 0.587, 0.114
   (:func:`to_grey`). The illumination is white and the same on every channel, so converting the two
   layers first gives the same result at a third of the cost.
3. **Vignetting**: multiplication by the natural cos^4 fall-off of a pinhole camera,
   ``v(r) = cos^4(theta) = 1 / (1 + c (r / r_corner)^2)^2`` with ``c = 1 / sqrt(1 - vignetting) - 1``,
   so v = 1 at the image centre and exactly ``1 - vignetting`` at the corner pixels
   (:func:`vignetting_field`).
4. **Optical blur**: a Gaussian PSF with standard deviation ``blur_sigma_px`` (skipped when 0), applied
   to the linear, unclipped image, so saturated LEDs spill light into their neighbours as real optics do.
5. **Exposure**: irradiance 1.0 maps to ``exposure * 255`` grey levels (:func:`mean_signal` returns this
   noise-free, unclipped signal).
6. **Noise**: Gaussian with variance ``shot_noise_gain * signal + read_noise_sigma**2`` in grey levels
   (shot noise, the Gaussian limit of Poisson photon counting, plus read noise), independent per pixel
   and per channel (:func:`noise_variance`, :func:`digitise`).
7. **Quantisation**: clip to [0, 255], round to the nearest integer, ``uint8``. Rounding adds a further
   variance of about 1/12 grey level^2 when the noise is wider than a grey level.

Randomness. Every draw comes from the ``numpy.random.Generator`` passed in; the same seed gives
byte-identical frames. The number of variates drawn does not depend on the effect parameters (a zero
amplitude or zero noise still draws), so two settings run on the same seed use common random numbers.
Draw order in :func:`apply_sensor`: illumination field (if not given), then the noise.

Regions of interest. The illumination field is normalised over the frame it is drawn for. To sense a
crop of a larger frame consistently, draw the field for the full frame and pass the matching crop as
``illumination``. (Vignetting is always centred on the array passed in.)
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import cv2
import numpy as np

from sim.scenario.model import SensorEffects

LUMA_WEIGHTS = (0.299, 0.587, 0.114)
"""Luminance weights for R, G, B (ITU-R BT.601), used by :func:`to_grey`."""

ILLUMINATION_FLOOR = 0.2
"""The illumination field never drops below this (no part of the scene is black)."""

_N_COSINES = 6
"""Number of random low-frequency cosines in one illumination field."""

_GRADIENT_RISE = (0.5, 1.5)
"""Rise of the linear gradient across half the image diagonal, in nominal standard deviations of the
cosine part (drawn uniformly in this range)."""

_REFLECTANCE_TOL = 1e-6


def _check_layer(name: str, value: object) -> np.ndarray:
    if not isinstance(value, np.ndarray):
        raise ValueError(f"CleanFrame.{name} must be a numpy array, got {type(value).__name__}")
    if not np.issubdtype(value.dtype, np.floating):
        raise ValueError(
            f"CleanFrame.{name} must have a float dtype, got {value.dtype} "
            f"(an 8-bit image must be scaled to [0, 1] first)"
        )
    if not (value.ndim == 2 or (value.ndim == 3 and value.shape[2] == 3)):
        raise ValueError(f"CleanFrame.{name} must have shape (H, W) or (H, W, 3), got {value.shape}")
    if value.shape[0] < 1 or value.shape[1] < 1:
        raise ValueError(f"CleanFrame.{name} is empty, shape {value.shape}")
    if not np.isfinite(value).all():
        raise ValueError(f"CleanFrame.{name} contains NaN or infinite values")
    if value.min() < 0.0:
        raise ValueError(f"CleanFrame.{name} contains negative values (min {float(value.min()):g})")
    return value


@dataclass(frozen=True)
class Window:
    """Where a region-of-interest frame sits in the whole image: top-left pixel and full size."""

    u0: int
    v0: int
    full_width: int
    full_height: int

    @property
    def full_hw(self) -> tuple[int, int]:
        """(height, width) of the whole image."""
        return (self.full_height, self.full_width)

    def crop(self, full: np.ndarray, shape_hw: tuple[int, ...]) -> np.ndarray:
        """The (height, width) = ``shape_hw`` part of a whole-image array under this window."""
        h, w = shape_hw[:2]
        return full[self.v0 : self.v0 + h, self.u0 : self.u0 + w]


@dataclass(frozen=True)
class CleanFrame:
    """A noise-free render: reflectance under uniform light plus LED emission, same shape.

    ``reflectance`` is in [0, 1] (1 = white diffuse surface); ``emission`` is >= 0 in the same units
    and may exceed 1. Both are float arrays of shape (H, W) or (H, W, 3) (RGB). Invalid input raises a
    ValueError naming the field.
    """

    reflectance: np.ndarray
    emission: np.ndarray

    def __post_init__(self) -> None:
        refl = _check_layer("reflectance", self.reflectance)
        emis = _check_layer("emission", self.emission)
        if refl.shape != emis.shape:
            raise ValueError(
                f"CleanFrame.reflectance has shape {refl.shape} but CleanFrame.emission has "
                f"shape {emis.shape}; they must match"
            )
        if refl.max() > 1.0 + _REFLECTANCE_TOL:
            raise ValueError(
                f"CleanFrame.reflectance exceeds 1 (max {float(refl.max()):g}); it must be in "
                f"[0, 1] (divide an 8-bit image by 255; bright light belongs in emission)"
            )

    @property
    def shape(self) -> tuple[int, ...]:
        """Shape of both layers."""
        return self.reflectance.shape

    @classmethod
    def unlit(cls, reflectance: np.ndarray) -> CleanFrame:
        """A frame with no emission (e.g. the LEDs-off frame)."""
        return cls(reflectance, np.zeros_like(reflectance))


def check_effects(effects: SensorEffects) -> None:
    """Raise ValueError if a sensor parameter is out of its physical range."""
    checks = (
        ("illumination_amplitude", effects.illumination_amplitude >= 0.0, ">= 0"),
        ("illumination_scale", effects.illumination_scale > 0.0, "> 0"),
        ("illumination_pair_change", effects.illumination_pair_change >= 0.0, ">= 0"),
        ("vignetting", 0.0 <= effects.vignetting < 1.0, "in [0, 1)"),
        ("exposure", effects.exposure > 0.0, "> 0"),
        ("shot_noise_gain", effects.shot_noise_gain >= 0.0, ">= 0"),
        ("read_noise_sigma", effects.read_noise_sigma >= 0.0, ">= 0"),
        ("blur_sigma_px", effects.blur_sigma_px >= 0.0, ">= 0"),
    )
    for name, ok, rule in checks:
        if not ok:
            raise ValueError(f"SensorEffects.{name} must be {rule}, got {getattr(effects, name)!r}")


def to_grey(image: np.ndarray) -> np.ndarray:
    """Luminance of an RGB image (weights 0.299, 0.587, 0.114); a 2-D image is returned unchanged.

    Float input gives float32; uint8 input gives uint8 (rounded). The channel order is R, G, B
    (the renderer's), not OpenCV's B, G, R.
    """
    if image.ndim == 2:
        return image
    if image.ndim != 3 or image.shape[2] != 3:
        raise ValueError(f"to_grey expects shape (H, W) or (H, W, 3), got {image.shape}")
    wr, wg, wb = (np.float32(w) for w in LUMA_WEIGHTS)
    rgb = image.astype(np.float32, copy=False)
    grey = rgb[..., 0] * wr
    grey += rgb[..., 1] * wg
    grey += rgb[..., 2] * wb
    if image.dtype == np.uint8:
        return np.clip(np.rint(grey), 0, 255).astype(np.uint8)
    return grey


class _SmoothField:
    """A smooth random field g(y, x) over an H x W image, zero mean and unit std over its pixels.

    g is a sum of ``_N_COSINES`` random-phase cosines whose wave vectors are drawn from N(0, 1/L^2) per
    axis (random Fourier features: in expectation their covariance is exp(-d^2 / (2 L^2)), so L is the
    correlation length), L = ``scale`` * image diagonal, plus a linear gradient in a random direction
    (light from a window on one side). Each term is separable in (row, column), so g on any grid of
    rows y and columns x is one small matrix product ``Y @ X.T`` (:meth:`factors`), and its mean and
    variance over the pixel grid follow exactly from the factors. Column 0 of Y is all ones: adding c
    to X[:, 0] adds the constant c to the field. Always draws 3 * _N_COSINES + 2 variates.
    """

    def __init__(self, shape_hw: tuple[int, int], scale: float, rng: np.random.Generator) -> None:
        H, W = shape_hw
        diag = float(np.hypot(H, W))
        self._k = rng.standard_normal((2, _N_COSINES)) / (scale * diag)
        self._phase = rng.uniform(0.0, 2.0 * np.pi, _N_COSINES)
        alpha = rng.uniform(0.0, 2.0 * np.pi)
        rise = rng.uniform(*_GRADIENT_RISE)
        slope = rise / (diag / 2.0)
        self._grad = (slope * np.cos(alpha), slope * np.sin(alpha))
        self._centre = ((H - 1) / 2.0, (W - 1) / 2.0)
        self._offset, self._scale = 0.0, 1.0
        Y, X = self.factors(np.arange(H, dtype=np.float64), np.arange(W, dtype=np.float64))
        mean = float(Y.mean(axis=0) @ X.mean(axis=0))
        mean_sq = float(np.sum((Y.T @ Y) * (X.T @ X))) / (H * W)
        var = mean_sq - mean * mean
        self._offset = mean
        # a degenerate grid (e.g. 1 x 1) has no variation to speak of: g = 0
        self._scale = 1.0 / np.sqrt(var) if var > 1e-18 else 0.0

    def factors(self, rows: np.ndarray, cols: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(Y, X) with g at (rows[i], cols[j]) = (Y @ X.T)[i, j]; pixel coordinates, may be fractional."""
        y = rows - self._centre[0]
        x = cols - self._centre[1]
        amp = np.sqrt(2.0 / _N_COSINES)  # nominal variance of the cosine part: 1
        n = 2 + 2 * _N_COSINES
        Y = np.empty((y.size, n))
        X = np.empty((x.size, n))
        # gradient gx x + gy y = 1 * [gx x] + y * [gy]; the normalisation offset rides on column 0
        Y[:, 0] = 1.0
        X[:, 0] = self._grad[0] * x - self._offset
        Y[:, 1] = y
        X[:, 1] = self._grad[1]
        # amp cos(kx x + ky y + p) = cos(ky y) [amp cos(kx x + p)] + sin(ky y) [-amp sin(kx x + p)]
        ax = np.outer(x, self._k[0]) + self._phase
        ay = np.outer(y, self._k[1])
        Y[:, 2::2] = np.cos(ay)
        X[:, 2::2] = amp * np.cos(ax)
        Y[:, 3::2] = np.sin(ay)
        X[:, 3::2] = -amp * np.sin(ax)
        X *= self._scale
        return Y, X


def _check_shape_hw(shape_hw: tuple[int, int]) -> tuple[int, int]:
    if len(shape_hw) != 2 or min(shape_hw) < 1:
        raise ValueError(f"shape_hw must be (H, W) with H, W >= 1, got {tuple(shape_hw)}")
    return int(shape_hw[0]), int(shape_hw[1])


def _lognormal_exponent(g: _SmoothField, shape_hw: tuple[int, int], amplitude: float) -> float:
    """Exponent s such that exp(s g) has relative std ``amplitude`` over the pixel grid.

    Calibrated on a 64 x 64 midpoint sub-grid (the field is smooth, so its statistics there match the
    full grid's to ~1e-4 relative), by fixed-point iteration s -> s * amplitude / relstd(s) (relstd is
    nearly linear in s, so a few iterations converge).
    """
    if amplitude == 0.0:
        return 0.0
    H, W = shape_hw
    n = 64
    Y, X = g.factors((np.arange(n) + 0.5) * (H / n) - 0.5, (np.arange(n) + 0.5) * (W / n) - 0.5)
    sub = Y @ X.T
    s = amplitude
    for _ in range(20):
        e = np.exp(s * sub)
        rel = float(e.std() / e.mean())
        if rel <= 0.0:  # no spatial variation
            return s
        s_new = s * amplitude / rel
        converged = abs(s_new - s) <= 1e-7 * s
        s = s_new
        if converged:
            break
    return s


def illumination_field(shape_hw: tuple[int, int], effects: SensorEffects, rng: np.random.Generator) -> np.ndarray:
    """Natural illumination over the image: float32 (H, W), spatial mean 1, relative std
    ``effects.illumination_amplitude``, correlation length ``illumination_scale`` x image diagonal.

    The field is log-normal: ``exp(s g) / mean(exp(s g))`` with g a smooth zero-mean, unit-std random
    field (random low-frequency cosines plus a linear gradient, see :class:`_SmoothField`) and s chosen so
    that the relative std is the amplitude (to well under 1 %). A smooth log-illumination is exactly the
    low-frequency additive component that a homomorphic filter (log, high-pass, exp) removes, and it is
    positive everywhere without a kink. The mean is exactly 1; the field is also floored at
    ``ILLUMINATION_FLOOR`` (0.2), which never touched in 1000 draws at amplitude 0.25 (lowest value 0.26)
    but touches about 5 % of frames at 0.4 and a third at 0.6.
    """
    check_effects(effects)
    H, W = _check_shape_hw(shape_hw)
    g = _SmoothField((H, W), effects.illumination_scale, rng)
    s = _lognormal_exponent(g, (H, W), effects.illumination_amplitude)
    Y, X = g.factors(np.arange(H, dtype=np.float64), np.arange(W, dtype=np.float64))
    X *= s
    field = Y.astype(np.float32) @ X.T.astype(np.float32)
    np.exp(field, out=field)
    field *= np.float32(1.0 / field.mean(dtype=np.float64))
    return np.maximum(field, np.float32(ILLUMINATION_FLOOR), out=field)


def perturb_illumination(field: np.ndarray, effects: SensorEffects, rng: np.random.Generator) -> np.ndarray:
    """The illumination a moment later: ``field * (1 + illumination_pair_change * h)``, floored at 0.2.

    h is a global flicker term plus an independent smooth field (same correlation length as the
    base), scaled to unit RMS over the image, so the relative change ``(new - field) / field`` has
    RMS ``illumination_pair_change`` (exact unless the floor clips). Returns float32 (H, W).
    """
    check_effects(effects)
    field = np.asarray(field)
    if field.ndim != 2:
        raise ValueError(f"illumination field must have shape (H, W), got {field.shape}")
    H, W = _check_shape_hw(field.shape)
    g = _SmoothField((H, W), effects.illumination_scale, rng)
    Y, X = g.factors(np.arange(H, dtype=np.float64), np.arange(W, dtype=np.float64))
    flicker = float(rng.standard_normal())
    X[:, 0] += flicker  # h = (flicker + g) has mean square flicker^2 + 1
    X *= effects.illumination_pair_change / np.sqrt(1.0 + flicker * flicker)
    X[:, 0] += 1.0
    factor = Y.astype(np.float32) @ X.T.astype(np.float32)
    out = factor * field.astype(np.float32, copy=False)
    return np.maximum(out, np.float32(ILLUMINATION_FLOOR), out=out)


@lru_cache(maxsize=16)
def _vignetting_cached(H: int, W: int, vignetting: float) -> np.ndarray:
    y = np.arange(H, dtype=np.float64) - (H - 1) / 2.0
    x = np.arange(W, dtype=np.float64) - (W - 1) / 2.0
    r_corner_sq = ((H - 1) / 2.0) ** 2 + ((W - 1) / 2.0) ** 2
    c = 1.0 / np.sqrt(1.0 - vignetting) - 1.0
    if r_corner_sq == 0.0:
        v = np.ones((H, W))
    else:
        rho_sq = (y[:, None] ** 2 + x[None, :] ** 2) / r_corner_sq
        v = 1.0 / (1.0 + c * rho_sq) ** 2
    out = v.astype(np.float32)
    out.setflags(write=False)
    return out


def vignetting_field(shape_hw: tuple[int, int], vignetting: float) -> np.ndarray:
    """Radial cos^4 fall-off, float32 (H, W), read-only: 1 at the centre, ``1 - vignetting`` at the
    corner pixel centres, strictly decreasing with the distance from the image centre
    ((W-1)/2, (H-1)/2) when vignetting > 0."""
    H, W = _check_shape_hw(shape_hw)
    if not 0.0 <= vignetting < 1.0:
        raise ValueError(f"vignetting must be in [0, 1), got {vignetting!r}")
    return _vignetting_cached(H, W, float(vignetting))


def _check_illumination(illumination: np.ndarray, shape_hw: tuple[int, ...]) -> np.ndarray:
    illumination = np.asarray(illumination, dtype=np.float32)
    if illumination.shape != tuple(shape_hw):
        raise ValueError(f"illumination has shape {illumination.shape}, the frame needs {tuple(shape_hw)}")
    if not np.isfinite(illumination).all() or illumination.min() < 0.0:
        raise ValueError("illumination must be finite and >= 0")
    return illumination


def mean_signal(
    frame: CleanFrame, effects: SensorEffects, illumination: np.ndarray, window: Window | None = None
) -> np.ndarray:
    """Noise-free sensor response in grey levels (steps 1-5), float32, unclipped.

    Shape (H, W) if ``effects.grey`` or the frame is 2-D, else (H, W, 3). ``illumination`` is the
    (H, W) field (use ``np.ones`` for uniform light). A ``window`` says the frame is a region of
    interest of a larger image; the vignetting is then that of the larger image.
    """
    check_effects(effects)
    illumination = _check_illumination(illumination, frame.shape[:2])
    refl = frame.reflectance.astype(np.float32, copy=False)
    emis = frame.emission.astype(np.float32, copy=False)
    if effects.grey and refl.ndim == 3:
        # grey(L * R + E) = L * grey(R) + grey(E): the illumination is the same on every channel
        refl, emis = to_grey(refl), to_grey(emis)
    light = illumination if refl.ndim == 2 else illumination[..., None]
    signal = light * refl
    signal += emis
    if effects.vignetting > 0.0:
        vig = (
            vignetting_field(signal.shape[:2], effects.vignetting)
            if window is None
            else window.crop(vignetting_field(window.full_hw, effects.vignetting), signal.shape)
        )
        signal *= vig if signal.ndim == 2 else vig[..., None]
    if effects.blur_sigma_px > 0.0:
        sigma = float(effects.blur_sigma_px)
        signal = cv2.GaussianBlur(signal, (0, 0), sigmaX=sigma, sigmaY=sigma, borderType=cv2.BORDER_REFLECT)
    signal *= np.float32(effects.exposure * 255.0)
    return signal


def noise_variance(signal: np.ndarray, effects: SensorEffects) -> np.ndarray:
    """Per-pixel noise variance (grey levels^2) for a mean signal: gain * max(signal, 0) + read^2.

    This excludes the quantisation variance (about 1/12) added by rounding.
    """
    var = np.maximum(signal, 0.0, dtype=np.float32) * np.float32(effects.shot_noise_gain)
    var += np.float32(effects.read_noise_sigma) ** 2
    return var


def digitise(signal: np.ndarray, effects: SensorEffects, rng: np.random.Generator) -> np.ndarray:
    """Add shot + read noise to a mean signal (grey levels), clip to [0, 255], round, uint8 (steps 6-7).

    Always draws one standard normal per element of ``signal``.
    """
    z = rng.standard_normal(signal.shape, dtype=np.float32)
    out = np.sqrt(noise_variance(signal, effects))
    out *= z
    out += signal
    np.clip(out, 0.0, 255.0, out=out)
    np.rint(out, out=out)
    return out.astype(np.uint8)


def apply_sensor(
    frame: CleanFrame,
    effects: SensorEffects,
    rng: np.random.Generator,
    illumination: np.ndarray | None = None,
    window: Window | None = None,
) -> np.ndarray:
    """Sense a clean render: uint8, (H, W) if ``effects.grey`` or the frame is 2-D, else (H, W, 3).

    If ``illumination`` is None a field is drawn from ``rng`` first (:func:`illumination_field`, for
    the whole image when ``window`` says the frame is a region of interest of it); then the noise is
    drawn. See the module docstring for the physical chain.
    """
    if not isinstance(frame, CleanFrame):
        raise TypeError(f"apply_sensor expects a CleanFrame, got {type(frame).__name__}")
    if illumination is None:
        illumination = _field_for(frame, effects, rng, window)
    return digitise(mean_signal(frame, effects, illumination, window), effects, rng)


def _field_for(
    frame: CleanFrame, effects: SensorEffects, rng: np.random.Generator, window: Window | None
) -> np.ndarray:
    if window is None:
        return illumination_field(frame.shape[:2], effects, rng)
    return window.crop(illumination_field(window.full_hw, effects, rng), frame.shape)


def sense_pair(
    frame_on: CleanFrame,
    frame_off: CleanFrame,
    effects: SensorEffects,
    rng: np.random.Generator,
    window: Window | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Sense an LEDs-on / LEDs-off pair taken a moment apart.

    One base illumination field lights ``frame_on``; ``frame_off`` sees it perturbed by
    :func:`perturb_illumination`; each frame gets its own noise. Draw order: base field, perturbation,
    noise of ``frame_on``, noise of ``frame_off``.
    """
    if frame_on.shape != frame_off.shape:
        raise ValueError(f"frame_on has shape {frame_on.shape} but frame_off has {frame_off.shape}")
    base = _field_for(frame_on, effects, rng, window)
    later = perturb_illumination(base, effects, rng)
    return (apply_sensor(frame_on, effects, rng, base, window), apply_sensor(frame_off, effects, rng, later, window))
