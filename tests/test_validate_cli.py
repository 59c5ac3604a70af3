"""``vispos validate`` and ``vispos bench campaign`` end to end: the stable summary keys (with H2's analysis), a
resume that takes its parameters from the manifest, the benchmark's JSON."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from experiments import cli

POSE_KEYS = {"pose", "mean_nees", "nees_band", "consistent", "inside95_frac", "area_ratio", "detection_rate",
             "outliers"}


@pytest.fixture(scope="module")
def campaign(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("validate")
    rc = cli.main(["validate", "overhead", "--poses", "2", "--trials", "4", "--seed", "5", "--executor", "serial",
                   "--out", str(out)])
    assert rc == 0
    return out


def test_validate_writes_the_stable_summary_keys(campaign: Path, capsys: pytest.CaptureFixture[str]) -> None:
    summary = json.loads((campaign / "summary.json").read_text())
    assert summary["sensor"] == "overhead" and summary["executor"] == "serial"
    assert summary["consistent_fraction"] is None or 0.0 <= summary["consistent_fraction"] <= 1.0
    assert [p["pose"] for p in summary["poses"]] == [0, 1]
    assert all(set(p) >= POSE_KEYS for p in summary["poses"])
    assert summary["run"]["trials"] == 8 and summary["run"]["trials_run"] == 8
    assert summary["figures"] and all(Path(f).is_file() for f in summary["figures"])
    records = (campaign / "trials.jsonl").read_text().splitlines()
    assert [(json.loads(r)["pose"], json.loads(r)["trial"]) for r in records] == [(p, t) for p in (0, 1)
                                                                                 for t in range(4)]


def test_resume_takes_the_campaign_parameters_from_the_manifest(campaign: Path,
                                                               capsys: pytest.CaptureFixture[str]) -> None:
    before = (campaign / "trials.jsonl").read_bytes()
    assert cli.main(["validate", "overhead", "--resume", "--executor", "serial", "--out", str(campaign)]) == 0
    assert "8 trials (0 run now" in capsys.readouterr().out
    assert (campaign / "trials.jsonl").read_bytes() == before
    assert cli.main(["validate", "overhead", "--resume", "--trials", "5", "--executor", "serial",
                     "--out", str(campaign)]) == 2
    assert "'n_trials'" in capsys.readouterr().err


def test_bench_campaign_writes_both_rates(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / "bench.json"
    assert cli.main(["bench", "campaign", "--trials", "8", "--repeats", "1", "--json", str(path)]) == 0
    result = json.loads(path.read_text())
    assert result["trials_per_s_1"] > 0 and result["trials_per_s_2"] > 0
    assert result["speedup_2"] == pytest.approx(result["trials_per_s_2"] / result["trials_per_s_1"], rel=1e-2)
    assert result["records_identical"] is True and result["trials"] == 8
    assert "speed-up" in capsys.readouterr().out
