"""Sensor model (sim.sensor): determinism, noise statistics, illumination, vignetting, emission, blur,
saturation, grey conversion and input validation."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from sim.scenario.model import SensorEffects
from sim.sensor import (
    ILLUMINATION_FLOOR,
    CleanFrame,
    apply_sensor,
    digitise,
    illumination_field,
    mean_signal,
    noise_variance,
    perturb_illumination,
    sense_pair,
    to_grey,
    vignetting_field,
)

QUANT_VAR = 1.0 / 12.0  # variance added by rounding to integers (noise much wider than 1 grey level)

# every effect off: the sensed frame is exposure * 255 * (reflectance + emission), rounded
CLEAN = SensorEffects(
    grey=True,
    illumination_amplitude=0.0,
    illumination_pair_change=0.0,
    vignetting=0.0,
    exposure=1.0,
    shot_noise_gain=0.0,
    read_noise_sigma=0.0,
    blur_sigma_px=0.0,
)


def rng(seed: int) -> np.random.Generator:
    return np.random.default_rng(seed)


def scene(shape=(120, 160), seed=0) -> CleanFrame:
    """A textured scene with one bright LED block."""
    g = rng(seed)
    refl = g.uniform(0.1, 0.9, shape).astype(np.float32)
    emis = np.zeros(shape, np.float32)
    emis[40:44, 60:64] = 4.0
    return CleanFrame(refl, emis)


def flat(value: float, shape=(1000, 1000)) -> CleanFrame:
    return CleanFrame.unlit(np.full(shape, value, np.float32))


def point_source(amount: float, shape=(101, 121)) -> tuple[CleanFrame, tuple[int, int]]:
    emis = np.zeros(shape, np.float32)
    centre = (shape[0] // 2, shape[1] // 2)
    emis[centre] = amount
    return CleanFrame(np.zeros(shape, np.float32), emis), centre


# --- determinism ---------------------------------------------------------------------------------


def test_same_seed_gives_byte_identical_frames():
    frame, effects = scene(), SensorEffects()
    a = apply_sensor(frame, effects, rng(7))
    b = apply_sensor(frame, effects, rng(7))
    assert a.tobytes() == b.tobytes()
    on, off = sense_pair(frame, CleanFrame.unlit(frame.reflectance), effects, rng(3))
    on2, off2 = sense_pair(frame, CleanFrame.unlit(frame.reflectance), effects, rng(3))
    assert on.tobytes() == on2.tobytes() and off.tobytes() == off2.tobytes()


def test_different_seed_gives_different_frames():
    frame, effects = scene(), SensorEffects()
    a = apply_sensor(frame, effects, rng(7))
    b = apply_sensor(frame, effects, rng(8))
    assert np.mean(a != b) > 0.5
    # the field alone differs too
    fa = illumination_field((120, 160), effects, rng(7))
    fb = illumination_field((120, 160), effects, rng(8))
    assert np.abs(fa - fb).max() > 0.05


def test_draw_order_is_field_then_noise():
    frame, effects = scene(), SensorEffects()
    implicit = apply_sensor(frame, effects, rng(11))
    g = rng(11)
    field = illumination_field(frame.shape, effects, g)
    explicit = apply_sensor(frame, effects, g, field)
    assert implicit.tobytes() == explicit.tobytes()


def test_sense_pair_draw_order_and_independent_noise():
    frame, effects = scene(), SensorEffects()
    on, off = sense_pair(frame, frame, effects, rng(5))
    g = rng(5)
    base = illumination_field(frame.shape, effects, g)
    later = perturb_illumination(base, effects, g)
    assert on.tobytes() == apply_sensor(frame, effects, g, base).tobytes()
    assert off.tobytes() == apply_sensor(frame, effects, g, later).tobytes()
    # same scene, no field change: the frames still differ by two independent noise draws
    steady = dataclasses.replace(effects, illumination_pair_change=0.0, blur_sigma_px=0.0, vignetting=0.0)
    big = flat(0.5, (400, 400))
    on, off = sense_pair(big, big, steady, rng(6))
    s = steady.exposure * 255 * 0.5
    per_frame = steady.shot_noise_gain * s + steady.read_noise_sigma**2 + QUANT_VAR
    diff = on.astype(float) - off.astype(float)
    assert diff.var() == pytest.approx(2 * per_frame, rel=0.03)


def test_parameters_do_not_shift_the_random_stream():
    """Zero amplitude / zero noise still draw the same variates (common random numbers)."""
    frame = scene()
    quiet = dataclasses.replace(SensorEffects(), illumination_amplitude=0.0)
    g1, g2 = rng(4), rng(4)
    apply_sensor(frame, quiet, g1)
    apply_sensor(frame, SensorEffects(), g2)
    assert g1.random() == g2.random()


# --- noise ---------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("value", "gain", "read"), [(0.5, 0.08, 1.5), (0.2, 0.5, 0.5), (0.8, 0.0, 3.0), (0.3, 0.3, 0.0)]
)
def test_noise_mean_and_variance_match_the_model(value, gain, read):
    effects = SensorEffects(
        illumination_amplitude=0.0,
        vignetting=0.0,
        blur_sigma_px=0.0,
        exposure=0.85,
        shot_noise_gain=gain,
        read_noise_sigma=read,
    )
    out = apply_sensor(flat(value), effects, rng(1)).astype(np.float64)
    s = 0.85 * 255 * value
    assert out.mean() == pytest.approx(s, abs=0.05)
    assert out.var() == pytest.approx(gain * s + read**2 + QUANT_VAR, rel=0.02)
    # independent per pixel: neighbours uncorrelated
    d = out - out.mean()
    assert abs(np.mean(d[:, 1:] * d[:, :-1]) / d.var()) < 0.01
    assert abs(np.mean(d[1:, :] * d[:-1, :]) / d.var()) < 0.01


def test_noise_variance_helper():
    effects = SensorEffects(shot_noise_gain=0.1, read_noise_sigma=2.0)
    v = noise_variance(np.array([-5.0, 0.0, 100.0], np.float32), effects)
    np.testing.assert_allclose(v, [4.0, 4.0, 14.0], rtol=1e-6)


# --- illumination --------------------------------------------------------------------------------

SEEDS = range(8)


@pytest.mark.parametrize("amplitude", [0.1, 0.25, 0.4])
def test_illumination_mean_floor_and_amplitude(amplitude):
    effects = dataclasses.replace(SensorEffects(), illumination_amplitude=amplitude)
    for seed in SEEDS:
        f = illumination_field((480, 640), effects, rng(seed))
        assert f.shape == (480, 640) and f.dtype == np.float32
        assert f.mean() == pytest.approx(1.0, abs=0.005)
        assert f.min() >= ILLUMINATION_FLOOR
        assert f.std() / f.mean() == pytest.approx(amplitude, rel=0.02)
        assert f.max() - f.min() > 2 * amplitude  # really uneven, not a constant


def test_illumination_floor_holds_at_extreme_amplitude():
    effects = dataclasses.replace(SensorEffects(), illumination_amplitude=3.0)
    f = illumination_field((120, 160), effects, rng(0))
    assert f.min() >= ILLUMINATION_FLOOR - 1e-7
    assert np.all(np.isfinite(f))


def test_zero_amplitude_gives_uniform_light():
    f = illumination_field((60, 80), dataclasses.replace(SensorEffects(), illumination_amplitude=0.0), rng(0))
    assert np.all(f == 1.0)


def _roughness(f: np.ndarray) -> float:
    """Mean absolute difference between neighbouring pixels over the field's std."""
    d = 0.5 * (np.abs(np.diff(f, axis=0)).mean() + np.abs(np.diff(f, axis=1)).mean())
    return float(d / f.std())


def test_illumination_is_smooth_and_scale_sets_the_correlation_length():
    rough = {}
    for scale in (0.1, 0.6):
        effects = dataclasses.replace(SensorEffects(), illumination_scale=scale)
        r = [_roughness(illumination_field((480, 640), effects, rng(seed))) for seed in SEEDS]
        assert max(r) < 0.03  # white noise would give ~1.1
        rough[scale] = np.mean(r)
    assert rough[0.1] > 2.0 * rough[0.6]


@pytest.mark.parametrize("change", [0.02, 0.05, 0.15])
def test_pair_change_relative_rms(change):
    effects = dataclasses.replace(SensorEffects(), illumination_pair_change=change)
    for seed in SEEDS:
        g = rng(seed)
        base = illumination_field((240, 320), effects, g)
        later = perturb_illumination(base, effects, g)
        rel = (later - base) / base
        assert np.sqrt(np.mean(rel**2)) == pytest.approx(change, rel=0.02)
        assert _roughness(later / base) < 0.05  # a smooth perturbation, not noise
        assert later.min() >= ILLUMINATION_FLOOR


def test_zero_pair_change_keeps_the_field():
    effects = dataclasses.replace(SensorEffects(), illumination_pair_change=0.0)
    base = illumination_field((60, 80), effects, rng(0))
    assert np.array_equal(perturb_illumination(base, effects, rng(1)), base)


def test_illumination_multiplies_reflectance_in_the_frame():
    effects = dataclasses.replace(CLEAN, exposure=0.4)
    frame = flat(0.9, (120, 160))
    field = illumination_field((120, 160), SensorEffects(), rng(2))
    out = apply_sensor(frame, effects, rng(0), field).astype(np.float64)
    np.testing.assert_allclose(out, 0.4 * 255 * 0.9 * field, atol=0.5 + 1e-4)


# --- vignetting ----------------------------------------------------------------------------------


@pytest.mark.parametrize("vig", [0.1, 0.25, 0.6])
def test_vignetting_field_corner_ratio_and_monotone(vig):
    H, W = 481, 641
    v = vignetting_field((H, W), vig)
    assert v[H // 2, W // 2] == pytest.approx(1.0)
    for corner in (v[0, 0], v[0, -1], v[-1, 0], v[-1, -1]):
        assert corner == pytest.approx(1.0 - vig, rel=1e-6)
    yy, xx = np.mgrid[0:H, 0:W]
    r = np.hypot(yy - (H - 1) / 2, xx - (W - 1) / 2).ravel()
    order = np.argsort(r, kind="stable")
    assert np.all(np.diff(v.ravel()[order].astype(np.float64)) <= 1e-6)


def test_vignetting_in_the_sensed_frame():
    H, W = 241, 321
    effects = dataclasses.replace(CLEAN, vignetting=0.25)
    out = apply_sensor(flat(0.8, (H, W)), effects, rng(0)).astype(np.float64)
    centre = out[H // 2, W // 2]
    assert centre == 204.0
    assert out[0, 0] / centre == pytest.approx(0.75, abs=0.005)
    diagonal = out[np.arange(H // 2, H), np.round(np.linspace(W // 2, W - 1, H - H // 2)).astype(int)]
    assert np.all(np.diff(diagonal) <= 0)
    assert np.all(vignetting_field((H, W), 0.0) == 1.0)


# --- emission ------------------------------------------------------------------------------------


def test_saturated_led_independent_of_illumination():
    frame = scene()
    effects = SensorEffects()  # full noise, blur and vignetting
    dim = np.full(frame.shape, 0.4, np.float32)
    bright = illumination_field(frame.shape, dataclasses.replace(effects, illumination_amplitude=0.4), rng(1))
    a = apply_sensor(frame, effects, rng(2), dim)
    b = apply_sensor(frame, effects, rng(2), bright * 1.5)
    assert np.all(a[41:43, 61:63] == 255) and np.all(b[41:43, 61:63] == 255)
    assert np.abs(a.astype(int) - b.astype(int))[:30].mean() > 20  # the background did change


def test_emission_adds_and_is_not_multiplied_by_illumination():
    shape = (80, 100)
    g = rng(3)
    refl = g.uniform(0, 1, shape).astype(np.float32)
    emis = np.zeros(shape, np.float32)
    emis[30:34, 40:44] = 0.3
    effects = SensorEffects()  # blur and vignetting on: both linear
    field_a = illumination_field(shape, effects, rng(4))
    field_b = illumination_field(shape, effects, rng(5)) * 0.5
    both = mean_signal(CleanFrame(refl, emis), effects, field_a)
    scene_only = mean_signal(CleanFrame.unlit(refl), effects, field_a)
    led_under_a = mean_signal(CleanFrame(np.zeros(shape, np.float32), emis), effects, field_a)
    led_under_b = mean_signal(CleanFrame(np.zeros(shape, np.float32), emis), effects, field_b)
    np.testing.assert_allclose(led_under_a, led_under_b, rtol=0, atol=1e-5)
    np.testing.assert_allclose(both, scene_only + led_under_a, rtol=1e-5, atol=1e-4)
    # in 8-bit frames, no noise: LEDs-on minus LEDs-off is the LED's own signal under either field
    for field in (field_a, field_b):
        on = apply_sensor(CleanFrame(refl * 0.5, emis), CLEAN, rng(0), field).astype(int)
        off = apply_sensor(CleanFrame.unlit(refl * 0.5), CLEAN, rng(0), field).astype(int)
        assert np.all(np.abs((on - off)[30:34, 40:44] - 0.3 * 255) <= 1)
        assert np.all((on - off)[:25] == 0)


# --- blur ----------------------------------------------------------------------------------------


@pytest.mark.parametrize("sigma", [1.0, 1.5, 2.5])
def test_blur_conserves_energy_and_has_the_stated_sigma(sigma):
    effects = dataclasses.replace(CLEAN, blur_sigma_px=sigma)
    amount = 0.9 * 2 * np.pi * sigma**2  # peak ~0.9 * 255: bright but unsaturated
    frame, (i0, j0) = point_source(amount)
    linear = mean_signal(frame, effects, np.ones(frame.shape, np.float32)).astype(np.float64)
    out = apply_sensor(frame, effects, rng(0)).astype(np.float64)
    assert 200 < out.max() < 255
    ii, jj = np.mgrid[0 : out.shape[0], 0 : out.shape[1]]
    # the 8-bit frame loses the faint tails (< 0.5 grey level) to rounding: looser tolerances there
    for img, tol_energy, tol_sigma in ((linear, 1e-4, 0.002), (out, 0.01, 0.02)):
        total = img.sum()
        assert total == pytest.approx(amount * 255, rel=tol_energy)
        ci, cj = (img * ii).sum() / total, (img * jj).sum() / total
        assert ci == pytest.approx(i0, abs=0.01) and cj == pytest.approx(j0, abs=0.01)
        var_i = (img * (ii - i0) ** 2).sum() / total
        var_j = (img * (jj - j0) ** 2).sum() / total
        assert np.sqrt(var_i) == pytest.approx(sigma, rel=tol_sigma)
        assert np.sqrt(var_j) == pytest.approx(sigma, rel=tol_sigma)


def test_blur_default_sigma_and_zero_sigma():
    frame, (i0, j0) = point_source(0.8)
    sharp = apply_sensor(frame, CLEAN, rng(0))
    assert sharp[i0, j0] == 204 and np.count_nonzero(sharp) == 1
    soft = dataclasses.replace(CLEAN, blur_sigma_px=0.6)
    linear = mean_signal(frame, soft, np.ones(frame.shape, np.float32))
    row = linear[i0].astype(np.float64)
    jj = np.arange(row.size)
    assert np.sqrt((row * (jj - j0) ** 2).sum() / row.sum()) == pytest.approx(0.6, rel=0.03)


def test_blur_acts_before_clipping_so_bright_leds_spill():
    effects = dataclasses.replace(CLEAN, blur_sigma_px=1.0)
    frame, (i0, j0) = point_source(100.0)
    out = apply_sensor(frame, effects, rng(0))
    # clipping first would leave the 4-neighbours at 255 * 0.0965 ~ 25
    assert out[i0, j0 + 1] == 255 and out[i0 + 1, j0] == 255
    assert out[i0, j0 + 2] > 100


# --- saturation, dtype, grey ---------------------------------------------------------------------


def test_saturation_dtype_and_no_wraparound():
    frame = scene()
    out = apply_sensor(frame, SensorEffects(exposure=1.5), rng(0))
    assert out.dtype == np.uint8 and out.shape == frame.shape
    assert np.all(out[41:43, 61:63] == 255)
    dark = apply_sensor(flat(0.0, (200, 200)), dataclasses.replace(CLEAN, read_noise_sigma=3.0), rng(0))
    assert dark.dtype == np.uint8
    assert np.mean(dark == 0) > 0.4  # negative excursions clip to 0 ...
    assert dark.max() < 20  # ... and never wrap around to 255
    over = apply_sensor(flat(1.0, (50, 50)), dataclasses.replace(CLEAN, exposure=2.0, read_noise_sigma=3.0), rng(0))
    assert np.all(over == 255)


def test_to_grey_weights_and_dtypes():
    rgb = np.zeros((2, 3, 3), np.float32)
    rgb[0, 0] = (1, 0, 0)
    rgb[0, 1] = (0, 1, 0)
    rgb[0, 2] = (0, 0, 1)
    rgb[1] = 1.0
    grey = to_grey(rgb)
    assert grey.shape == (2, 3) and grey.dtype == np.float32
    np.testing.assert_allclose(grey, [[0.299, 0.587, 0.114], [1, 1, 1]], rtol=1e-6)
    g8 = to_grey((rgb * 255).astype(np.uint8))
    assert g8.dtype == np.uint8 and g8.tolist() == [[76, 150, 29], [255, 255, 255]]
    plane = np.ones((4, 5), np.float32)
    assert to_grey(plane) is plane
    with pytest.raises(ValueError, match="shape"):
        to_grey(np.ones((4, 5, 4), np.float32))


def test_output_shapes_for_grey_and_colour():
    g = rng(0)
    rgb = CleanFrame(g.uniform(0, 1, (30, 40, 3)).astype(np.float32), np.zeros((30, 40, 3), np.float32))
    plane = CleanFrame.unlit(g.uniform(0, 1, (30, 40)).astype(np.float32))
    assert apply_sensor(rgb, SensorEffects(grey=True), rng(1)).shape == (30, 40)
    assert apply_sensor(rgb, SensorEffects(grey=False), rng(1)).shape == (30, 40, 3)
    assert apply_sensor(plane, SensorEffects(grey=False), rng(1)).shape == (30, 40)
    colour = apply_sensor(rgb, dataclasses.replace(CLEAN, grey=False), rng(1))
    np.testing.assert_array_equal(colour, np.rint(rgb.reflectance * 255).astype(np.uint8))


def test_grey_conversion_happens_before_the_noise():
    """One sensor plane: the grey frame has the full noise of one pixel, not the averaged noise of
    three colour channels converted afterwards (which would have ~0.45x the variance)."""
    colour = np.empty((600, 600, 3), np.float32)
    colour[..., 0], colour[..., 1], colour[..., 2] = 0.8, 0.3, 0.5
    frame = CleanFrame.unlit(colour)
    effects = SensorEffects(
        grey=True,
        illumination_amplitude=0.0,
        vignetting=0.0,
        blur_sigma_px=0.0,
        exposure=1.0,
        shot_noise_gain=0.2,
        read_noise_sigma=2.0,
    )
    out = apply_sensor(frame, effects, rng(0)).astype(np.float64)
    s = 255 * (0.299 * 0.8 + 0.587 * 0.3 + 0.114 * 0.5)
    assert out.mean() == pytest.approx(s, abs=0.05)
    assert out.var() == pytest.approx(0.2 * s + 4.0 + QUANT_VAR, rel=0.03)


# --- validation ----------------------------------------------------------------------------------


def test_clean_frame_validation_names_the_field():
    ok = np.zeros((4, 5), np.float32)
    with pytest.raises(ValueError, match=r"emission.*\(4, 6\)") as err:
        CleanFrame(ok, np.zeros((4, 6), np.float32))
    assert "(4, 5)" in str(err.value) and "reflectance" in str(err.value)
    with pytest.raises(ValueError, match=r"reflectance.*\(4, 5, 4\)"):
        CleanFrame(np.zeros((4, 5, 4), np.float32), np.zeros((4, 5, 4), np.float32))
    with pytest.raises(ValueError, match=r"reflectance.*\(4,\)"):
        CleanFrame(np.zeros(4, np.float32), np.zeros(4, np.float32))
    with pytest.raises(ValueError, match=r"reflectance.*float"):
        CleanFrame(np.zeros((4, 5), np.uint8), ok)
    with pytest.raises(ValueError, match=r"emission.*numpy array"):
        CleanFrame(ok, [[0.0] * 5] * 4)
    bad = ok.copy()
    bad[1, 1] = np.nan
    with pytest.raises(ValueError, match=r"emission.*NaN"):
        CleanFrame(ok, bad)
    with pytest.raises(ValueError, match=r"reflectance.*infinite"):
        CleanFrame(ok + np.inf, ok)
    with pytest.raises(ValueError, match=r"emission.*negative"):
        CleanFrame(ok, ok - 1.0)
    with pytest.raises(ValueError, match="reflectance exceeds 1"):
        CleanFrame(ok + 255.0, ok)
    CleanFrame(ok + 1.0, ok + 50.0)  # white surface, bright LEDs: fine


def test_bad_illumination_and_effects_are_rejected():
    frame = scene()
    with pytest.raises(ValueError, match="illumination has shape"):
        apply_sensor(frame, SensorEffects(), rng(0), np.ones((10, 10), np.float32))
    with pytest.raises(ValueError, match="vignetting"):
        apply_sensor(frame, SensorEffects(vignetting=1.0), rng(0))
    with pytest.raises(ValueError, match="read_noise_sigma"):
        apply_sensor(frame, SensorEffects(read_noise_sigma=-1.0), rng(0))
    with pytest.raises(ValueError, match="frame_off"):
        sense_pair(frame, scene((10, 10)), SensorEffects(), rng(0))


def test_digitise_rounds_and_clips():
    effects = dataclasses.replace(CLEAN)
    out = digitise(np.array([-3.0, 0.4, 0.6, 254.6, 300.0], np.float32), effects, rng(0))
    assert out.dtype == np.uint8 and out.tolist() == [0, 0, 1, 255, 255]
