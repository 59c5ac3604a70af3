"""``vispos validate`` and ``vispos bench campaign`` end to end: the stable summary keys (the three levels), a
resume that takes its parameters from the manifest, the benchmark's JSON."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from vispos import cli

pytestmark = pytest.mark.slow

GROUP_KEYS = {
    "installation",
    "pose",
    "aid",
    "n",
    "n_gaussian",
    "frame_nees",
    "frame_verdict",
    "systematic_nees",
    "total_nees",
    "mean_error",
}


@pytest.fixture(scope="module")
def campaign(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("validate")
    rc = cli.main(
        [
            "validate",
            "overhead",
            "--installations",
            "0",
            "--poses",
            "2",
            "--trials",
            "6",
            "--seed",
            "5",
            "--executor",
            "serial",
            "--out",
            str(out),
        ]
    )
    assert rc == 0
    return out


def test_validate_writes_the_stable_summary_keys(campaign: Path, capsys: pytest.CaptureFixture[str]) -> None:
    summary = json.loads((campaign / "summary.json").read_text())
    assert summary["sensor"] == "overhead" and summary["executor"] == "serial" and summary["installations"] == 0
    assert [(g["installation"], g["pose"]) for g in summary["groups"]] == [(0, 0), (0, 1)]
    assert all(set(g) >= GROUP_KEYS for g in summary["groups"])
    assert set(summary["levels"]) == {"frame", "systematic", "total"}
    assert summary["installation_draws"] == {}  # the nominal world draws nothing
    # the frame verdicts are those of each group's NEES against its chi-square band
    from uncertainty.consistency import classify, mean_nees_band

    for g in summary["groups"]:
        if g["frame_nees"] is not None:
            assert g["frame_verdict"] == classify(g["frame_nees"], mean_nees_band(3, g["n_gaussian"] - 1))
    frac = summary["levels"]["frame"]["consistent_fraction"]
    judged = [g for g in summary["groups"] if g["frame_verdict"] != "insufficient"]
    assert len(judged) == 2 and frac == sum(g["frame_verdict"] == "consistent" for g in judged) / len(judged)
    # the systematic and total levels: the mean over the groups of their NEES, judged against the level's band
    for level in ("systematic", "total"):
        stats = summary["levels"][level]
        assert stats["n"] == 2
        assert stats["mean_nees"] == pytest.approx(np.mean([g[f"{level}_nees"] for g in summary["groups"]]))
        assert stats["verdict"] == classify(stats["mean_nees"], tuple(stats["band"]))
    # each pose's mean error is what its model expects (C_sys + C_frame / N: below chi2_3's 99.9 % point) and small;
    # measured (six trials per pose, the shipped calibrations, pose 0 at 67 deg off cam_west's axis, pose 1 at 51 deg
    # off cam_east's): 3.2 and 3.4 mm, 0.22 and 0.05 deg, systematic NEES 1.94 and 0.48
    for g in summary["groups"]:
        assert g["systematic_nees"] < 16.27, g
        assert np.hypot(*g["mean_error"][:2]) < 0.02 and abs(g["mean_error"][2]) < np.radians(0.5), g
    assert set(summary["paper_model"]) >= {"frame", "total"}
    assert summary["run"]["trials"] == 12 and summary["run"]["trials_run"] == 12
    assert summary["figures"] and all(Path(f).is_file() for f in summary["figures"])
    records = (campaign / "trials.jsonl").read_text().splitlines()
    assert [(json.loads(r)["pose"], json.loads(r)["trial"]) for r in records] == [
        (p, t) for p in (0, 1) for t in range(6)
    ]


def test_resume_takes_the_campaign_parameters_from_the_manifest(
    campaign: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    before = (campaign / "trials.jsonl").read_bytes()
    assert cli.main(["validate", "overhead", "--resume", "--executor", "serial", "--out", str(campaign)]) == 0
    assert "12 trials (0 run now" in capsys.readouterr().out
    assert (campaign / "trials.jsonl").read_bytes() == before
    assert (
        cli.main(["validate", "overhead", "--resume", "--trials", "7", "--executor", "serial", "--out", str(campaign)])
        == 2
    )
    assert "'n_trials'" in capsys.readouterr().err


def test_bench_campaign_writes_both_rates(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / "bench.json"
    assert cli.main(["bench", "campaign", "--trials", "8", "--repeats", "1", "--json", str(path)]) == 0
    result = json.loads(path.read_text())
    assert result["trials_per_s_1"] > 0 and result["trials_per_s_2"] > 0
    assert result["speedup_2"] == pytest.approx(result["trials_per_s_2"] / result["trials_per_s_1"], rel=1e-2)
    assert result["records_identical"] is True and result["trials"] == 8
    assert "speed-up" in capsys.readouterr().out
