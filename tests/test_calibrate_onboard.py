"""``vispos calibrate onboard``: the fits that turn per-pose measurements into the edge detector's response
(:func:`vispos.studies.calibrate_onboard.fit_response`), on synthetic measurements with a known truth, and the
calibration file's round trip and input errors."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

import vision.landmark.noise as noise_module
from uncertainty.sheet_errors import EdgeNoise, EdgeResponse, ResenseCorrection
from vision.calibration_files import ENVIRONMENT
from vision.landmark.noise import OnboardNoise
from vision.overhead.calibration import CalibrationError
from vispos import cli
from vispos.studies.calibrate_onboard import KNOTS_PX, RESENSE_KNOTS_PX, fit_edge_noise, fit_resense, fit_response


def _truth(w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A bias and a phase standard deviation that fade as the band widens, as measured on rendered sheets."""
    return 0.25 * np.exp(-(w - 1.5) / 0.8), np.sqrt(0.003**2 + 0.04**2 * np.exp(-(w - 1.5) / 0.6))


def test_fit_response_recovers_a_known_response():
    """400 poses' edges over 1.5-10 px bands, 8 frames each: each pose's bias is the response plus a residual of
    0.01 px plus the mean of 8 phase draws (edges that travel) or one phase draw (edges that do not); its
    phase variance estimate scatters as a variance of 8 draws. The fit returns the response at the knots to
    0.01 px, the phase to 25 % and the residual to 30 %."""
    rng = np.random.default_rng(0)
    n, frames = 400, 8
    w = rng.uniform(1.5, 10.0, n)
    bias, phase = _truth(w)
    moved = rng.random(n) < 0.5
    draws = rng.normal(0.0, 1.0, (n, frames)) * phase[:, None]
    observed = np.where(moved[:, None], draws, draws[:, :1])  # a still edge keeps its phase
    measured = bias + rng.normal(0.0, 0.01, n) + observed.mean(axis=1)
    var = observed.var(axis=1, ddof=1)
    offsets, phase_fit, residual = fit_response(w, measured, var / frames, var, moved)
    want_bias, want_phase = _truth(np.asarray(KNOTS_PX))
    inside = np.asarray(KNOTS_PX) <= 10.0
    assert np.all(np.abs(offsets - want_bias)[inside] < 0.01), np.round(offsets - want_bias, 4)
    assert np.all(np.abs(phase_fit / want_phase - 1.0)[inside] < 0.25), np.round(phase_fit / want_phase, 3)
    assert 0.007 < residual < 0.013
    with pytest.raises(ValueError, match="moved"):
        fit_response(w, measured, var / frames, var, np.zeros(n, dtype=bool))


def test_fit_edge_noise_recovers_a_known_noise_model():
    """600 edges with 8 sensing pairs each, drawn from ``sigma = s_kind (s_ref / strength)^0.4 x 1.3 (wide) x
    exp(-0.3 Re z + 0.1 Im z)`` (z: each render's sub-pixel phase of the edge) with ``Var(o_1 - o_2) = 2 sigma^2 /
    n`` and two lines that jumped: the fit returns the reference noises to 5 %, the exponent to 0.1, the wide
    factor to 5 % and the phase terms to 0.08 (three standard errors), and drops the jumps."""
    rng = np.random.default_rng(1)
    m = 600
    outer = rng.random(m) < 0.5
    strength = np.where(outer, 75.0, 40.0) * np.exp(rng.normal(0.0, 0.3, m))
    wide = rng.random(m) < 0.3
    n = rng.integers(8, 48, m).astype(float)
    ref = {False: float(np.median(strength[~outer])), True: float(np.median(strength[outer]))}
    sigma = np.where(outer, 0.018, 0.033) * (np.where(outer, ref[True], ref[False]) / strength) ** 0.4
    sigma *= np.where(wide, 1.3, 1.0)
    z = rng.random((m, 8)) * np.exp(2j * np.pi * rng.random((m, 8)))  # upright edges |z| ~ 1, slanted ~ 0
    factor = np.exp(-0.3 * z.real + 0.1 * z.imag)
    diffs = rng.normal(0.0, 1.0, (m, 8)) * (np.sqrt(2.0 / n) * sigma)[:, None] * factor
    diffs[0, 0] = diffs[1, 3] = 0.5  # two lines that jumped
    edges = [
        {
            "edge": 4 if o else 0,
            "diffs_px": d.tolist(),
            "phases": np.column_stack([q.real, q.imag]).tolist(),
            "n": k,
            "strength": g,
            "wide": bool(w),
        }
        for o, d, q, k, g, w in zip(outer, diffs, z, n, strength, wide, strict=True)
    ]
    noise, fit = fit_edge_noise(edges, outer_min_margin_px=2.0, wide_clear_px=5.0)
    assert noise.inner_px == pytest.approx(0.033, rel=0.05) and noise.outer_px == pytest.approx(0.018, rel=0.05)
    assert noise.strength_exponent == pytest.approx(0.4, abs=0.1)
    assert noise.wide_factor == pytest.approx(1.3, rel=0.05)
    assert (noise.phase_cos, noise.phase_sin) == pytest.approx((-0.3, 0.1), abs=0.08)
    z = np.array([0.9 + 0.1j, 0.0, -0.5j])
    assert noise.sigma(np.full(3, ref[False]), np.zeros(3, bool), False, z) == pytest.approx(
        noise.inner_px * np.exp(noise.phase_cos * z.real + noise.phase_sin * z.imag)
    )
    assert (noise.inner_strength, noise.outer_strength) == pytest.approx((ref[False], ref[True]))
    assert fit["dropped"] >= 2 and fit["differences"] == 8 * m


def test_fit_resense_recovers_a_known_correction():
    """1 200 renders over 1.5-8 px bands, the two sensings' pose difference drawn with ``f(w) = 1 + 0.5 exp(-(w -
    1.5) / 0.7)`` times the sum of their re-sensed covariances (random, correlated), and two jumps: tabulated
    against the band, the fit returns ``f`` at the knots to 10 % (25 % at the first, which only the narrowest
    bands inform) and drops the jumps; with the default single knot, a constant factor of 1.3 to 5 %."""
    rng = np.random.default_rng(2)
    m = 1200
    w = rng.uniform(1.5, 8.0, m)

    def truth(b: np.ndarray) -> np.ndarray:
        return 1.0 + 0.5 * np.exp(-(np.asarray(b) - 1.5) / 0.7)

    A = rng.normal(0.0, 1.0, (m, 3, 3)) * np.array([1e-3, 3e-3, 2e-3])[:, None]
    C = A @ A.transpose(0, 2, 1) + 1e-8 * np.eye(3)
    d = np.einsum("nij,nj->ni", np.linalg.cholesky(C * truth(w)[:, None, None]), rng.normal(0.0, 1.0, (m, 3)))
    d[:2] *= 30.0  # two jumps
    pairs = [{"diff": x.tolist(), "cov_sum": c.tolist(), "band_px": b} for x, c, b in zip(d, C, w, strict=True)]
    knots = (1.5, 2.0, 2.5, 3.0, 4.0, 6.0)
    corr, fit = fit_resense(pairs, knots)
    got = np.asarray(corr.factor)
    want = truth(np.asarray(knots))
    assert np.all(np.abs(got / want - 1.0) < np.where(np.arange(got.size) == 0, 0.25, 0.1)), np.round(got / want, 3)
    assert fit["renders"] == m and fit["dropped"] >= 2
    assert corr.at([1.0, 20.0]) == pytest.approx([got[0], got[-1]])
    flat = [dict(p, diff=(np.asarray(p["diff"]) * np.sqrt(1.3 / truth(p["band_px"]))).tolist()) for p in pairs[2:]]
    constant, _ = fit_resense(flat)
    assert constant.knots_px == RESENSE_KNOTS_PX
    assert constant.factor == pytest.approx([1.3] * len(RESENSE_KNOTS_PX), rel=0.05)


def test_calibration_file_round_trip_and_errors(tmp_path: Path):
    response = EdgeResponse((2.0, 4.0), (0.1, 0.0), (0.05, 0.0), (0.02, 0.003), (0.01, 0.003), 0.01, 0.008)
    resense = ResenseCorrection((1.5, 3.0), (1.3, 1.0))
    cal = OnboardNoise("lab", "labmate", EdgeNoise(0.03, 0.02, 40.0, 70.0), {"poses": 3}, response, resense)
    path = cal.save(tmp_path / "lab" / "onboard_labmate.json")
    assert OnboardNoise.load(path) == cal
    v1 = json.loads(path.read_text())
    v1.update(version=1)
    del v1["response"]
    del v1["resense"]
    old = OnboardNoise.from_dict(v1, "v1.json")
    assert old.response is None and old.resense is None and old.edge_noise == cal.edge_noise
    with pytest.raises(ValueError, match="factor"):
        ResenseCorrection((1.5, 3.0), (1.3, -1.0))
    bad = json.loads(path.read_text())
    bad["response"]["inner_phase_px"] = [0.02]
    with pytest.raises(CalibrationError, match=r"bad\.json.*inner_phase_px"):
        OnboardNoise.from_dict(bad, "bad.json")


def test_an_unreadable_shipped_calibration_is_an_error_not_no_calibration(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
):
    """A scenario with no on-board calibration file has none (None: the estimator then takes each
    image's residuals); a file that cannot be read (corrupt, or written by a newer version) is a
    CalibrationError naming it, never the same silent None (a campaign ran two installations that way)."""
    folder = tmp_path / "calibration" / "lab"
    folder.mkdir(parents=True)
    (folder / "onboard_labmate.json").write_text('{"format": "vispos-onboard-noise", "version": 99}')
    monkeypatch.setenv(ENVIRONMENT, str(tmp_path / "calibration"))  # the file found before the package's
    assert noise_module.find_onboard_noise("lab", "labmate_b") is None
    with pytest.raises(CalibrationError, match=r"onboard_labmate\.json.*version 99"):
        noise_module.find_onboard_noise("lab", "labmate")


def test_cli_rejects_too_few_poses(tmp_path: Path, capsys: pytest.CaptureFixture[str]):
    assert cli.main(["calibrate", "onboard", "--poses", "2", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "--poses" in err and "Traceback" not in err
    assert not any(tmp_path.iterdir())


def test_the_shipped_calibration_is_read_once_per_version_of_its_file(tmp_path: Path, monkeypatch: pytest.MonkeyPatch):
    """The planner asks for the shipped on-board calibration with every landmark's fix model: the file is parsed
    once and the same object served while it is unchanged; a file rewritten (or replaced) is read again."""
    shipped = noise_module.find_onboard_noise("lab", "labmate")
    assert shipped is not None
    assert noise_module.find_onboard_noise("lab", "labmate") is shipped, "the shipped file is parsed once"
    folder = tmp_path / "calibration" / "lab"
    folder.mkdir(parents=True)
    path = folder / "onboard_labmate.json"
    record = {**shipped.to_dict(), "meta": {}}
    path.write_text(json.dumps(record))
    monkeypatch.setenv(ENVIRONMENT, str(tmp_path / "calibration"))  # the file found before the package's
    first = noise_module.find_onboard_noise("lab", "labmate")
    assert first is not None and first.edge_noise == shipped.edge_noise and first is not shipped
    assert noise_module.find_onboard_noise("lab", "labmate") is first
    path.write_text(json.dumps({**record, "robot": "labmate_renamed"}))  # another size: another version
    again = noise_module.find_onboard_noise("lab", "labmate")
    assert again is not None and again.robot == "labmate_renamed"
    tmp = folder / "new.json"
    tmp.write_text(json.dumps({**record, "robot": "labmate_v3!"}))  # same size, replaced: another inode
    tmp.replace(path)
    assert noise_module.find_onboard_noise("lab", "labmate").robot == "labmate_v3!"  # type: ignore[union-attr]


@pytest.mark.slow
def test_a_small_calibration_runs_end_to_end(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """`vispos calibrate onboard` on 3 poses x 3 frames writes a calibration file that reads back, with the frames'
    edge spread and the lab's wall contrast (its walls at 0.74-0.82 of the paper's white in RGB, before the
    camera's tone; the sheet fit's excess gate once stopped it: the model under calibration has no response yet)."""
    assert cli.main(["calibrate", "onboard", "--poses", "3", "--frames", "3", "--out", str(tmp_path)]) == 0
    cal = OnboardNoise.load(tmp_path / "lab" / "onboard_labmate.json")
    assert cal.response is not None and cal.spread is not None and cal.spread.frames >= 3
    assert cal.spread.wall_contrast is not None and 0.7 < cal.spread.wall_contrast < 0.95
    assert cal.spread.wall_contrast_range is not None
    assert "onboard_labmate.json" in capsys.readouterr().out
