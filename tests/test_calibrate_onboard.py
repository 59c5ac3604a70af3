"""``vispos calibrate onboard``: the fits that turn per-pose measurements into the edge detector's response
(:func:`experiments.calibrate_onboard.fit_response`), on synthetic measurements with a known truth, and the
calibration file's round trip and input errors."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from experiments import cli
from experiments.calibrate_onboard import KNOTS_PX, fit_response
from uncertainty.sheet_errors import EdgeNoise, EdgeResponse
from vision.landmark.noise import OnboardNoise
from vision.overhead.calibration import CalibrationError


def _truth(w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A bias and a phase standard deviation that fade as the band widens, as measured on rendered sheets."""
    return 0.25 * np.exp(-(w - 1.5) / 0.8), np.sqrt(0.003 ** 2 + 0.04 ** 2 * np.exp(-(w - 1.5) / 0.6))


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
    observed = np.where(moved[:, None], draws, draws[:, :1])           # a still edge keeps its phase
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


def test_calibration_file_round_trip_and_errors(tmp_path: Path):
    response = EdgeResponse((2.0, 4.0), (0.1, 0.0), (0.05, 0.0), (0.02, 0.003), (0.01, 0.003), 0.01, 0.008)
    cal = OnboardNoise("lab", "labmate", EdgeNoise(0.03, 0.02, 40.0, 70.0), {"poses": 3}, response)
    path = cal.save(tmp_path / "lab" / "onboard_labmate.json")
    assert OnboardNoise.load(path) == cal
    v1 = json.loads(path.read_text())
    v1.update(version=1)
    del v1["response"]
    old = OnboardNoise.from_dict(v1, "v1.json")
    assert old.response is None and old.edge_noise == cal.edge_noise
    bad = json.loads(path.read_text())
    bad["response"]["inner_phase_px"] = [0.02]
    with pytest.raises(CalibrationError, match=r"bad\.json.*inner_phase_px"):
        OnboardNoise.from_dict(bad, "bad.json")


def test_cli_rejects_too_few_poses(tmp_path: Path, capsys: pytest.CaptureFixture[str]):
    assert cli.main(["calibrate", "onboard", "--poses", "2", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "--poses" in err and "Traceback" not in err
    assert not any(tmp_path.iterdir())
