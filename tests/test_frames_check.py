"""``vispos frames check`` on the golden set of the default lab recorded in tests/golden/lab (19 frames: 8 overhead
LED pairs, 8 on-board views, 3 adversarial): the stored frames give the recorded outputs, frames rendered again
are identical, a changed pipeline parameter is named with the frames and quantities it moved, bad input exits 2."""

from __future__ import annotations

import dataclasses
import json
import shutil
from pathlib import Path

import pytest

import vispos.studies.golden.pipelines as pipelines
from vispos import cli
from vispos.studies.golden.check import check_set

GOLDEN = Path(__file__).resolve().parent / "golden" / "lab"


def _check(capsys: pytest.CaptureFixture[str], tmp_path: Path, *args: str) -> tuple[int, dict, str]:
    out = tmp_path / "report.json"
    code = cli.main(["frames", "check", *args, "--json", str(out)])
    text = capsys.readouterr().out
    return code, (json.loads(out.read_text()) if out.exists() else {}), text


def test_the_stored_frames_give_the_recorded_outputs(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    code, report, text = _check(capsys, tmp_path, str(GOLDEN), "--frames-only")
    assert code == 0, text
    assert report["ok"] and report["frames"] == 19 and report["mode"] == "frames_only"
    assert report["pipeline"]["beyond_tolerance"] == [] and report["renderer"]["checked"] is None
    kinds = [f["kind"] for f in report["per_frame"]]
    assert kinds.count("overhead") == 10 and kinds.count("onboard") == 9
    assert report["accuracy"]["recorded"] == report["accuracy"]["now"]
    assert report["accuracy"]["now"]["onboard"]["fixes"] == 8 and report["accuracy"]["now"]["overhead"]["fixes"] == 8
    assert "result: within tolerance" in text


@pytest.mark.slow
def test_frames_rendered_again_are_identical() -> None:
    """A subset rendered again from its recipes: pixel for pixel the stored frames (the swapped pair and the turned
    sheet are derived from their rendered sources, which are rendered with them)."""
    only = ["overhead-cam_east-55-70deg-0", "overhead-swapped", "onboard-4-5m-30-60deg-0", "onboard-turned_90"]
    report = check_set(GOLDEN, only=only)
    assert report["ok"] and report["frames"] == 4
    stats = [s for f in report["per_frame"] for s in f["renderer"]]
    assert len(stats) == 6 and all(s["identical"] and s["max_change"] == 0 for s in stats)


def test_a_changed_led_threshold_is_named(
    capsys: pytest.CaptureFixture[str], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The LED pipeline's threshold 60 -> 50 on the stored frames: exit 1; the moved quantities are all of
    overhead frames, and the table names each frame and quantity."""
    monkeypatch.setattr(pipelines, "LED_CONFIG", dataclasses.replace(pipelines.LED_CONFIG, threshold=50.0))
    code, report, text = _check(capsys, tmp_path, str(GOLDEN), "--frames-only")
    assert code == 1 and not report["ok"]
    moved = report["pipeline"]["beyond_tolerance"]
    assert moved and all(r["frame"].startswith("overhead-") for r in moved)
    for r in moved:
        assert any(r["frame"] in line and r["quantity"] in line for line in text.splitlines()), r
    assert "DRIFT" in text


def test_a_changed_corner_refinement_is_named(
    capsys: pytest.CaptureFixture[str], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The landmark pipeline's centroid window 1.5 -> 1.0 px: the corners, poses and covariances of on-board
    frames move, beyond the tolerances; a tolerance file loose enough lets the same change pass. (The detector is
    then unlike its calibration: at 3-4 m its edges' residuals show offsets of 0.1 px and the mirror mode fits within
    them, so that frame's covariance grows 2 700-fold.)"""
    config = dataclasses.replace(pipelines.LANDMARK_CONFIG, centroid_halfwidth_px=1.0)
    monkeypatch.setattr(pipelines, "LANDMARK_CONFIG", config)
    code, report, text = _check(capsys, tmp_path, str(GOLDEN), "--frames-only")
    assert code == 1
    moved = report["pipeline"]["beyond_tolerance"]
    assert {r["quantity"] for r in moved} >= {"position_m", "heading_rad", "points_px"}
    assert all(r["frame"].startswith("onboard-") for r in moved)
    loose = tmp_path / "loose.toml"
    loose.write_text("position_m = 0.5\nheading_rad = 0.5\npoints_px = 2.0\ncov_ratio = 10000.0\n")
    code, report, text = _check(capsys, tmp_path, str(GOLDEN), "--frames-only", "--tolerance-file", str(loose))
    assert code == 0 and report["tolerances"]["position_m"] == 0.5, text


def test_a_users_detector_runs_against_the_truth(
    capsys: pytest.CaptureFixture[str], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """``--detector module:function``: a detector that refuses every overhead frame and reports our on-board
    answers: its accuracy is reported beside ours (0 overhead fixes, every adversarial frame refused), its
    differences from our recorded outputs are reported but are not drift (exit 0)."""
    (tmp_path / "my_detector.py").write_text(
        "from vispos.studies.golden.pipelines import OurPipelines\n"
        "ours = OurPipelines()\n"
        "def detect(images, context):\n"
        "    if context['kind'] == 'overhead':\n"
        "        return {'ok': False, 'pose': None, 'reason': 'not_mine'}\n"
        "    return ours(images, context)\n"
    )
    monkeypatch.syspath_prepend(str(tmp_path))
    code, report, text = _check(capsys, tmp_path, str(GOLDEN), "--frames-only", "--detector", "my_detector:detect")
    assert code == 0, text
    now = report["accuracy"]["now"]
    assert now["overhead"]["fixes"] == 0 and now["overhead"]["refused"] == 2
    assert now["onboard"] == report["accuracy"]["recorded"]["onboard"]
    assert not report["pipeline"]["counts_as_drift"] and report["pipeline"]["beyond_tolerance"]
    assert "against the recorded outputs of our pipelines" in text


def test_a_detector_output_off_the_interface_is_an_error(
    capsys: pytest.CaptureFixture[str], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    (tmp_path / "bad_detector.py").write_text("def detect(images, context):\n    return {'ok': True, 'pose': [1, 2]}\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    code = cli.main(
        ["frames", "check", str(GOLDEN), "--frames-only", "--only", "overhead-*", "--detector", "bad_detector:detect"]
    )
    err = capsys.readouterr().err
    assert code == 2 and err.startswith("error: detector output for frame overhead-") and "pose" in err


@pytest.mark.parametrize(
    ("damage", "needle"),
    [
        ("no_manifest", "manifest.json: no manifest.json"),
        ("bad_json", "manifest.json: not a valid JSON manifest"),
        ("wrong_version", "format_version 0"),
        ("png_changed", "onboard-1-2m-00-30deg-0.png: sha256 does not match"),
        ("scenario_changed", "scenario.toml: sha256 does not match"),
    ],
)
def test_a_damaged_set_is_bad_input(
    damage: str, needle: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    folder = tmp_path / "set"
    shutil.copytree(GOLDEN, folder)
    manifest = folder / "manifest.json"
    if damage == "no_manifest":
        manifest.unlink()
    elif damage == "bad_json":
        manifest.write_text(manifest.read_text()[:-40])
    elif damage == "wrong_version":
        manifest.write_text(manifest.read_text().replace('"format_version": 1', '"format_version": 0'))
    elif damage == "png_changed":
        png = folder / "onboard-1-2m-00-30deg-0.png"
        png.write_bytes(png.read_bytes()[:-100])
    else:
        with open(folder / "scenario.toml", "a") as f:
            f.write("\n")
    assert cli.main(["frames", "check", str(folder), "--frames-only"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and needle in err and err.count("\n") == 1, err


@pytest.mark.parametrize(
    ("text", "needle"),
    [
        ("position_mm = 1.0\n", "unknown key 'position_mm'"),
        ("points_px = -1\n", "key 'points_px' must be a non-negative number"),
        ("cov_ratio = 0.5\n", "key 'cov_ratio' must be a number >= 1"),
        ("points_px = \n", "TOML syntax error"),
    ],
)
def test_a_bad_tolerance_file_is_bad_input(
    text: str, needle: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    tol = tmp_path / "tol.toml"
    tol.write_text(text)
    assert cli.main(["frames", "check", str(GOLDEN), "--frames-only", "--tolerance-file", str(tol)]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"error: tolerance file {tol}: ") and needle in err, err
