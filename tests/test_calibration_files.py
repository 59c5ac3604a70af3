"""The user's calibration folders (``VISPOS_CALIBRATION_PATH``, vision.calibration_files): a room of one's own finds
its calibrations there, a folder shadows the package's file, and a missing file names every place looked in."""

from __future__ import annotations

import dataclasses
import json
import os
from pathlib import Path

import pytest

from vision.calibration_files import ENVIRONMENT, calibration_file
from vision.landmark.noise import default_onboard_noise, find_onboard_noise
from vision.overhead.calibration import NO_CALIBRATION, CalibrationError, OverheadCalibration, default_calibration
from vispos import cli


def _office_calibration(folder: Path) -> OverheadCalibration:
    """The lab's shipped cam_west calibration, saved as scenario 'office''s in ``folder``/office/cam_west.json."""
    calib = dataclasses.replace(default_calibration("lab", "cam_west"), scenario="office")
    calib.save(folder / "office" / "cam_west.json")
    return calib


def test_a_scenario_of_ones_own_finds_its_calibration_on_the_path(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    empty, mine = tmp_path / "empty", tmp_path / "mine"
    empty.mkdir()
    saved = _office_calibration(mine)
    monkeypatch.setenv(ENVIRONMENT, os.pathsep.join([str(empty), str(mine)]))
    found = default_calibration("office", "cam_west")
    assert found.scenario == "office" and found.to_dict() == saved.to_dict()
    assert calibration_file("office", "cam_west.json")[1] == str(mine / "office" / "cam_west.json")


def test_without_the_path_the_message_names_the_places_and_the_variable(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv(ENVIRONMENT, str(tmp_path))
    with pytest.raises(CalibrationError) as caught:
        default_calibration("office", "cam_west")
    message = str(caught.value)
    assert message.startswith(NO_CALIBRATION) and ENVIRONMENT in message
    assert (
        str(tmp_path / "office" / "cam_west.json") in message and "assets/calibration/office/cam_west.json" in message
    )
    with pytest.raises(CalibrationError, match=ENVIRONMENT):
        default_onboard_noise("office", "labmate")
    assert find_onboard_noise("office", "labmate") is None


def test_a_folder_on_the_path_shadows_the_packages_file(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    shipped = default_onboard_noise("lab", "labmate")
    data = shipped.to_dict()
    data["meta"] = {**data.get("meta", {}), "note": "recalibrated by a user"}
    path = tmp_path / "lab" / "onboard_labmate.json"
    path.parent.mkdir(parents=True)
    path.write_text(json.dumps(data))
    monkeypatch.setenv(ENVIRONMENT, str(tmp_path))
    assert default_onboard_noise("lab", "labmate").meta["note"] == "recalibrated by a user"
    monkeypatch.delenv(ENVIRONMENT)
    assert "note" not in default_onboard_noise("lab", "labmate").meta


def test_detect_leds_on_a_scenario_of_ones_own_reads_its_calibration_from_the_path(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    """Without the folder: exit 2, one line naming the variable; with it the pipeline runs (no LEDs in black
    frames: exit 1 with its reason)."""
    import cv2
    import numpy as np

    from sim.scenario import default_scenario_path

    scenario = tmp_path / "office.toml"
    scenario.write_text(default_scenario_path().read_text().replace('name = "lab"', 'name = "office"', 1))
    frames = [tmp_path / "on.png", tmp_path / "off.png"]
    for f in frames:
        cv2.imwrite(str(f), np.zeros((480, 640), np.uint8))
    argv = ["detect", "leds", *map(str, frames), "--camera", "cam_west", "--scenario", str(scenario)]
    monkeypatch.delenv(ENVIRONMENT, raising=False)
    assert cli.main(argv) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"error: {NO_CALIBRATION}") and ENVIRONMENT in err and err.count("\n") == 1
    _office_calibration(tmp_path / "mine")
    monkeypatch.setenv(ENVIRONMENT, str(tmp_path / "mine"))
    assert cli.main(argv) == 1
    assert json.loads(capsys.readouterr().out)["reason"] == "no_clusters"
