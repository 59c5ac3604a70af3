"""``vispos frames record``: a set recorded on this machine checks within tolerance with every frame identical; its
manifest holds the format, the scenario's sha256, the package versions, the seed and a sha256 per PNG; bad
arguments and a folder in use exit 2 before anything is rendered."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np
import pytest

from sim.scenario import default_scenario_path
from vispos import cli
from vispos.studies.golden.manifest import FORMAT, FORMAT_VERSION


@pytest.mark.slow
def test_record_then_check_is_identical(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "set"
    assert cli.main(["frames", "record", "--set", "mine", "--seed", "5", "--out", str(out)]) == 0
    assert "frames record: 19 frames (27 PNG files" in capsys.readouterr().out
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["format"] == FORMAT and manifest["format_version"] == FORMAT_VERSION
    assert manifest["set"] == "mine" and manifest["seed"] == 5 and manifest["poses_per_band"] == 1
    assert set(manifest["packages"]) >= {"vispos", "pybullet", "opencv", "numpy"}
    raw = default_scenario_path().read_bytes()
    assert (out / "scenario.toml").read_bytes() == raw
    assert manifest["scenario"]["sha256"] == hashlib.sha256(raw).hexdigest()
    pngs = sorted(p.name for p in out.glob("*.png"))
    assert pngs == sorted(manifest["checksums"]) and len(pngs) == 27
    for name, digest in manifest["checksums"].items():
        assert hashlib.sha256((out / name).read_bytes()).hexdigest() == digest
    cases = [f["case"] for f in manifest["frames"]]
    assert cases.count("nominal") == 16 and {"swapped", "noise", "turned_90"} <= set(cases)
    assert all(f["truth"]["refuse"] == (f["case"] != "nominal") for f in manifest["frames"])

    report_file = tmp_path / "check.json"
    assert cli.main(["frames", "check", str(out), "--json", str(report_file)]) == 0
    report = json.loads(report_file.read_text())
    assert report["ok"] and report["renderer"]["identical"] == report["renderer"]["checked"] == 29
    assert report["pipeline"]["beyond_tolerance"] == []


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["--poses", "0"], "--poses must be a positive integer"),
        (["--seed", "-1"], "--seed must be a non-negative integer"),
        (["--scenario", "/nonexistent/lab.toml"], "/nonexistent/lab.toml"),
    ],
)
def test_bad_arguments_exit_2(args: list[str], needle: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert cli.main(["frames", "record", *args, "--out", str(tmp_path / "set")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and needle in err


def test_a_folder_in_use_is_refused(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    other = tmp_path / "other"
    other.mkdir()
    (other / "notes.txt").write_text("mine")
    assert cli.main(["frames", "record", "--out", str(other)]) == 2
    assert "is not empty and holds no golden set" in capsys.readouterr().err
    golden = tmp_path / "golden"
    golden.mkdir()
    (golden / "manifest.json").write_text("{}")
    assert cli.main(["frames", "record", "--out", str(golden)]) == 2
    assert "give --force to record it again" in capsys.readouterr().err
    assert (other / "notes.txt").read_text() == "mine"


@pytest.mark.slow
def test_vispos_render_writes_the_golden_pixels(tmp_path: Path) -> None:
    """A golden overhead pair's recipe given to ``vispos render overhead --leds pair --roi``: the stored pixels."""
    import cv2

    golden = Path(__file__).resolve().parent / "golden" / "lab"
    manifest = json.loads((golden / "manifest.json").read_text())
    frame = next(f for f in manifest["frames"] if f["id"] == "overhead-cam_east-20-40deg-0")
    r = frame["recipe"]["render"]
    out = tmp_path / "f.png"
    argv = ["render", "overhead", "--camera", r["camera"], "--robot-pose", *map(str, r["pose"])]
    argv += ["--seed", str(r["seed"]), "--leds", "pair", "--roi", *map(str, r["roi"]), "--out", str(out)]
    assert cli.main(argv) == 0
    for key in ("on", "off"):
        rendered = cv2.imread(str(tmp_path / f"f_{key}.png"), cv2.IMREAD_UNCHANGED)
        stored = cv2.imread(str(golden / frame["files"][key]), cv2.IMREAD_UNCHANGED)
        assert rendered is not None and np.array_equal(rendered, stored)
