"""Scenario loading and validation (sim.scenario) and the ``scenario check`` command."""

from __future__ import annotations

import argparse
import json
import math
import pickle

import pytest

from sim.scenario import (
    Scenario,
    ScenarioError,
    default_scenario_path,
    load_scenario,
    loads_scenario,
    scenario_summary_text,
    scenario_to_dict,
)
from sim.scenario.geometry import polygon_problem
from vispos.cli import scenario as scenario_cmd


def _edited(lab_text: str, old: str, new: str) -> str:
    assert old in lab_text, f"test edit does not apply: {old!r}"
    return lab_text.replace(old, new, 1)


def test_default_scenario_loads() -> None:
    s = load_scenario()
    assert isinstance(s, Scenario)
    assert s.name == "lab"
    assert len(s.cameras) == 2
    assert len(s.landmarks) == 3
    assert len(s.obstacles) >= 1
    assert len(s.robots) == 2
    assert s.room.height == pytest.approx(3.0)
    assert s.source.endswith("lab.toml")
    assert load_scenario(default_scenario_path()) == load_scenario(str(default_scenario_path()))


def test_units_are_converted() -> None:
    s = load_scenario()
    east = s.camera("cam_east")
    assert east.yaw == pytest.approx(math.pi / 2)
    assert east.tilt == pytest.approx(math.radians(0.3))
    assert east.tilt_azimuth == pytest.approx(math.radians(40.0))
    assert east.lens.focal == pytest.approx(1.25e-3)
    assert east.lens.fov == pytest.approx(math.radians(170.0))
    assert east.lens.k == pytest.approx((-0.035, -0.004, 0.0006, 0.0))
    assert east.ccd_size == pytest.approx((4.8e-3, 3.6e-3))
    assert east.principal_offset_px == (1.5, -1.0)
    assert s.camera("cam_west").lens.k == (0.0, 0.0, 0.0, 0.0)
    assert s.landmark(3).normal == pytest.approx(math.pi)
    assert s.landmark(3).position == pytest.approx((12.0, 2.0, 0.5))
    robot_b = s.robot("labmate_b")
    assert robot_b.start[2] == pytest.approx(-math.pi / 2)
    assert robot_b.landmark_id == 99
    assert s.robot().landmark_id is None
    assert robot_b.camera.focal == pytest.approx(4e-3)
    assert s.costs.overhead[0].upto == pytest.approx(math.radians(30.0))
    assert s.costs.landmark[0].upto == pytest.approx(2.0)
    assert s.costs.turn_per_rad == pytest.approx(0.5)
    assert s.onboard_sensor.grey is False and s.overhead_sensor.grey is True


def test_optional_keys_take_defaults(lab_text: str) -> None:
    text = _edited(lab_text, "supersample = 2\nprincipal_offset_px = [1.5, -1.0]\n", "")
    text = text[: text.index("[sensor.overhead]")]
    s = loads_scenario(text, "trimmed.toml")
    assert s.camera("cam_east").supersample == 2
    assert s.camera("cam_east").principal_offset_px == (0.0, 0.0)
    assert s.overhead_sensor.grey is True and s.onboard_sensor.grey is False
    assert s.source == "trimmed.toml"


# (old text, new text, substrings the one-line message must contain besides the file name)
BAD_CASES = {
    "syntax": (
        "height = 3.0\nwall_thickness",
        "height = = 3.0\nwall_thickness",
        ["line 12, column", "TOML syntax error"],
    ),
    "missing key": ("diameter = 0.045, ", "", ["robots[0].leds: missing key 'diameter'"]),
    "missing table": ("[mission]\nstart = [1.0, 1.5, 0.0]\ngoal = [11.0, 3.0, 0.0]\n", "", ["missing key 'mission'"]),
    "unknown key": (
        "yaw_deg = 0.0\ntilt_deg",
        "yaww_deg = 0.0\ntilt_deg",
        ["cameras[0]: unknown key 'yaww_deg' (did you mean 'yaw_deg'?)"],
    ),
    "unknown optional key": (
        "tilt_deg = 0.0\n",
        "tilt_degs = 0.0\n",
        ["cameras[0]: unknown key 'tilt_degs' (did you mean 'tilt_deg'?)"],
    ),
    "unknown table": ("[scenario]", "[scenari]", ["unknown key 'scenari' (did you mean 'scenario'?)"]),
    "unknown sensor key": (
        "vignetting = 0.25",
        "vigneting = 0.25",
        ["sensor.overhead: unknown key 'vigneting' (did you mean 'vignetting'?)"],
    ),
    "bool for number": ("height = 3.0\nwall", "height = true\nwall", ["room.height: must be a number, got a boolean"]),
    "string for number": ("focal_mm = 1.25", 'focal_mm = "1.25"', ["cameras[0].lens.focal_mm: must be a number"]),
    "float for integer": (
        "supersample = 2\nlens",
        "supersample = 2.0\nlens",
        ["cameras[0].supersample: must be an integer"],
    ),
    "number for bool": ("grey = true", "grey = 1", ["sensor.overhead.grey: must be a boolean"]),
    "short vector": ("size = [12.0, 6.0]", "size = [12.0]", ["room.size: must be an array of 2 numbers"]),
    "long position": (
        "position = [2.6, 3.0, 2.95]",
        "position = [2.6, 3.0, 2.95, 1.0]",
        ["cameras[0].position: must be an array of 3 numbers"],
    ),
    "not finite": (
        "read_noise_sigma = 1.5",
        "read_noise_sigma = nan",
        ["sensor.overhead.read_noise_sigma: must be finite"],
    ),
    "negative focal": ("focal_mm = 1.25", "focal_mm = -1.25", ["cameras[0].lens.focal_mm: must be > 0, got -1.25"]),
    "negative room size": ("size = [12.0, 6.0]", "size = [12.0, -6.0]", ["room.size[1]: must be in (0, 1000]"]),
    "zero resolution": (
        "resolution = [640, 480]",
        "resolution = [0, 480]",
        ["cameras[0].resolution[0]: must be in [16, 16384]"],
    ),
    "supersample range": (
        "supersample = 2\nlens",
        "supersample = 9\nlens",
        ["cameras[0].supersample: must be in [1, 8], got 9"],
    ),
    "camera outside room": (
        "position = [2.6, 3.0, 2.95]",
        "position = [12.6, 3.0, 2.95]",
        ["cameras[0].position: (12.6, 3) must be strictly inside the room"],
    ),
    "camera at ceiling": (
        "position = [2.6, 3.0, 2.95]",
        "position = [2.6, 3.0, 3.0]",
        ["cameras[0].position: z = 3 must be", "below the ceiling"],
    ),
    "camera above ceiling": (
        "position = [2.6, 3.0, 2.95]",
        "position = [2.6, 3.0, 3.5]",
        ["cameras[0].position: z = 3.5"],
    ),
    "tilt range": ("tilt_deg = 0.0\n", "tilt_deg = 95.0\n", ["cameras[0].tilt_deg: must be in [0, 90)"]),
    "duplicate camera names": (
        'name = "cam_east"',
        'name = "cam_west"',
        ["cameras[1].name: duplicate name 'cam_west' (also cameras[0].name)"],
    ),
    "duplicate obstacle names": (
        'name = "cabinet"',
        'name = "bench"',
        ["obstacles[1].name: duplicate name 'bench' (also obstacles[0].name)"],
    ),
    "duplicate landmark ids": ("id = 42", "id = 3", ["landmarks[2].id: duplicate id 3 (also landmarks[0].id)"]),
    "robot landmark id clash": (
        "landmark_id = 99",
        "landmark_id = 17",
        ["robots[1].landmark_id: duplicate id 17 (also landmarks[1].id)"],
    ),
    "landmark id range": ("id = 42", "id = 300", ["landmarks[2].id: must be in [0, 255], got 300"]),
    "landmark outside room": ("position = [9.5, 0.0]", "position = [9.5, -0.5]", ["landmarks[1].position"]),
    "landmark sheet above ceiling": (
        "height = 0.5\nnormal_deg = 180.0",
        "height = 2.9\nnormal_deg = 180.0",
        ["landmarks[0].height: the sheet spans"],
    ),
    "self-intersecting polygon": (
        "polygon = [[3.6, 0.0], [5.4, 0.0], [5.4, 0.8], [3.6, 0.8]]",
        "polygon = [[3.6, 0.0], [5.4, 0.8], [5.4, 0.0], [3.6, 0.8]]",
        ["obstacles[0].polygon: is not simple: edges 0-1 and 2-3 intersect"],
    ),
    "polygon too short": (
        "polygon = [[3.6, 0.0], [5.4, 0.0], [5.4, 0.8], [3.6, 0.8]]",
        "polygon = [[3.6, 0.0], [5.4, 0.0]]",
        ["obstacles[0].polygon: needs at least 3 points"],
    ),
    "polygon outside room": (
        "polygon = [[0.0, 4.6], [0.6, 4.6]",
        "polygon = [[-0.5, 4.6], [0.6, 4.6]",
        ["obstacles[1].polygon[0]: (-0.5, 4.6) must be inside the room"],
    ),
    "zero-length wall": ("end = [8.5, 2.2]", "end = [8.5, 0.0]", ["room.walls[0]: start and end coincide"]),
    "bad lens model": ('model = "equisolid"', 'model = "fisheye"', ["cameras[0].lens.model: must be one of"]),
    "lens model typo": ('model = "equisolid"', 'model = "equisolld"', ["(did you mean 'equisolid'?)"]),
    "gnomonic fov": (
        'model = "equisolid", focal_mm = 1.25, fov_deg = 170.0',
        'model = "gnomonic", focal_mm = 1.25, fov_deg = 180.0',
        ["cameras[0].lens.fov_deg: must be < 180"],
    ),
    "fish-eye fov": ("fov_deg = 170.0", "fov_deg = 220.0", ["cameras[0].lens.fov_deg: must be <= 200"]),
    "kb without k": (", k = [-0.035, -0.004, 0.0006, 0.0]", "", ["cameras[1].lens: missing key 'k'"]),
    "kb short k": (
        "k = [-0.035, -0.004, 0.0006, 0.0]",
        "k = [-0.035, -0.004]",
        ["cameras[1].lens.k: must be an array of 4 numbers"],
    ),
    "k on other model": (
        "fov_deg = 170.0 }",
        "fov_deg = 170.0, k = [0.0, 0.0, 0.0, 0.0] }",
        ["cameras[0].lens.k: allowed only with model 'kannala_brandt'"],
    ),
    "led rectangle larger than footprint": (
        "rectangle = [0.70, 0.50]",
        "rectangle = [0.90, 0.50]",
        ["robots[0].leds.rectangle[0]: LEDs at +/-0.45 m stick out"],
    ),
    "robot start outside room": ("start = [1.2, 1.6, 0.0]", "start = [13.0, 1.6, 0.0]", ["robots[0].start"]),
    "negative odometry": ("k_r = 0.001", "k_r = -0.001", ["robots[0].odometry.k_r: must be >= 0"]),
    "array name typo": (
        '[[robots]]\nname = "labmate"',
        '[[robot]]\nname = "labmate"',
        ["unknown key 'robot' (did you mean 'robots'?)"],
    ),
    "bands not increasing": (
        "upto_deg = 60.0",
        "upto_deg = 20.0",
        ["costs.overhead[1].upto_deg: must be strictly greater than the previous"],
    ),
    "negative band time": (
        "upto_m = 2.0, t_s = 1.0",
        "upto_m = 2.0, t_s = -1.0",
        ["costs.landmark[0].t_s: must be >= 0"],
    ),
    "array of tables expected": (
        "overhead = [{ upto_deg = 30.0, t_s = 2.0 }, { upto_deg = 60.0, t_s = 3.0 }, { upto_deg = 90.0, t_s = 5.0 }]",
        "overhead = { upto_deg = 30.0, t_s = 2.0 }",
        ["costs.overhead: must be an array of tables ([[costs.overhead]])"],
    ),
    "table expected": (
        "odometry = { k_r = 0.001, k_l = 0.001, wheel_base = 0.5 }",
        "odometry = 0.5",
        ["robots[0].odometry: must be a table, got a number (0.5)"],
    ),
    # scenarios that describe no buildable room (each reached `render` before, which failed or folded)
    "room beyond any world": ("size = [12.0, 6.0]", "size = [1e300, 6.0]", ["room.size[0]: must be in (0, 1000]"]),
    "image of 2e9 pixels": (
        "resolution = [640, 480]",
        "resolution = [2000000000, 2000000000]",
        ["cameras[0].resolution[0]: must be in [16, 16384]"],
    ),
    "image of one pixel": (
        "resolution = [640, 480]",
        "resolution = [1, 1]",
        ["cameras[0].resolution[0]: must be in [16, 16384]"],
    ),
    "robots overlap": (
        "start = [4.0, 4.5, -90.0]",
        "start = [1.3, 1.6, 0.0]",
        ["robots[1].start: robot 'labmate_b' at (1.3, 1.6) overlaps robot 'labmate'"],
    ),
    "robot on an obstacle": (
        "start = [1.2, 1.6, 0.0]",
        "start = [4.5, 0.4, 0.0]",
        ["robots[0].start: a 0.8 x 0.6 m robot at (4.5, 0.4) stands on obstacle 'bench'"],
    ),
    "robot on a wall": (
        "start = [1.2, 1.6, 0.0]",
        "start = [8.5, 1.0, 0.0]",
        ["robots[0].start:", "stands on wall 'partition'"],
    ),
    "robot through the outer wall": (
        "start = [1.2, 1.6, 0.0]",
        "start = [0.2, 1.6, 0.0]",
        ["robots[0].start:", "sticks out of the room"],
    ),
    "mission goal on an obstacle": (
        "goal = [11.0, 3.0, 0.0]",
        "goal = [6.4, 4.0, 0.0]",
        ["mission.goal:", "stands on obstacle 'pillar'"],
    ),
    "camera inside the pillar": (
        "position = [6.8, 3.1, 2.95]",
        "position = [6.4, 4.0, 2.95]",
        ["cameras[1].position: (6.4, 4, 2.95) is inside obstacle 'pillar'"],
    ),
    "on-board camera far off its robot": (
        "position = [0.38, 0.0, 0.5], yaw_deg",
        "position = [50.0, 0.0, 0.5], yaw_deg",
        ["robots[0].camera.position: (50, 0) m in the robot frame"],
    ),
    "orthographic lens beyond 180 deg": (
        'model = "equisolid", focal_mm = 1.25, fov_deg = 170.0',
        'model = "orthographic", focal_mm = 1.25, fov_deg = 190.0',
        ["cameras[0].lens.fov_deg:", "would fold over"],
    ),
    "Kannala-Brandt lens that folds": (
        "k = [-0.035, -0.004, 0.0006, 0.0]",
        "k = [-1.0, 0.0, 0.0, 0.0]",
        ["cameras[1].lens.k:", "would fold over"],
    ),
    "newline in a name": (
        'name = "cam_west"',
        'name = "cam\\nwest"',
        ["cameras[0].name: must not contain control characters", "U+000A"],
    ),
    "NUL in a name": (
        'name = "labmate"\nfootprint',
        'name = "lab\\u0000mate"\nfootprint',
        ["robots[0].name: must not contain control characters", "U+0000"],
    ),
}


@pytest.mark.parametrize("case", sorted(BAD_CASES))
def test_bad_scenario_is_rejected_with_one_clear_line(case: str, lab_text: str, tmp_path) -> None:
    old, new, expected = BAD_CASES[case]
    path = tmp_path / "lab.toml"
    path.write_text(_edited(lab_text, old, new), encoding="utf-8")
    with pytest.raises(ScenarioError) as info:
        load_scenario(path)
    message = str(info.value)
    assert "\n" not in message
    assert message.startswith(f"{path}: ")
    for part in expected:
        assert part in message, message


def test_error_parts_and_pickling(lab_text: str) -> None:
    with pytest.raises(ScenarioError) as info:
        loads_scenario(_edited(lab_text, "focal_mm = 1.25", "focal_mm = -1.25"), "lab.toml")
    err = info.value
    assert str(err) == "lab.toml: cameras[0].lens.focal_mm: must be > 0, got -1.25"
    assert (err.source, err.path) == ("lab.toml", "cameras[0].lens.focal_mm")
    assert isinstance(err, ValueError)
    assert str(pickle.loads(pickle.dumps(err))) == str(err)


def test_not_utf8_is_a_scenario_error(tmp_path) -> None:
    path = tmp_path / "bad.toml"
    path.write_bytes(b"\xff\xfe[scenario]\n")
    with pytest.raises(ScenarioError, match=r"bad\.toml: not a UTF-8"):
        load_scenario(path)


def test_clockwise_polygon_is_stored_ccw(lab_text: str) -> None:
    cw = "polygon = [[6.2, 3.8], [6.2, 4.2], [6.6, 4.2], [6.6, 3.8]]"
    text = _edited(lab_text, "polygon = [[6.2, 3.8], [6.6, 3.8], [6.6, 4.2], [6.2, 4.2]]", cw)
    pillar = next(o for o in loads_scenario(text).obstacles if o.name == "pillar")
    pts = pillar.polygon
    area = 0.5 * sum(
        pts[i][0] * pts[i - len(pts) + 1][1] - pts[i - len(pts) + 1][0] * pts[i][1] for i in range(len(pts))
    )
    assert area == pytest.approx(0.16)
    assert pts[0] == (6.2, 3.8)
    assert set(pts) == {(6.2, 3.8), (6.2, 4.2), (6.6, 4.2), (6.6, 3.8)}
    assert pts == ((6.2, 3.8), (6.6, 3.8), (6.6, 4.2), (6.2, 4.2))


@pytest.mark.parametrize(
    ("pts", "ok"),
    [
        ([(0, 0), (1, 0), (0, 1)], True),
        ([(0, 0), (2, 0), (2, 2), (1, 1), (0, 2)], True),  # concave
        ([(0, 0), (1, 1), (1, 0), (0, 1)], False),  # bow-tie
        ([(0, 0), (2, 0), (1, 0), (1, 1)], False),  # spike folding back along an edge
        ([(0, 0), (1, 0), (2, 0)], False),  # collinear
        ([(0, 0), (1, 0), (1, 0), (0, 1)], False),  # repeated vertex
        ([(0, 0), (2, 0), (2, 2), (1, 0), (0, 2)], False),  # vertex touching another edge
    ],
)
def test_polygon_checks(pts, ok: bool) -> None:
    assert (polygon_problem([tuple(map(float, p)) for p in pts]) is None) is ok


STABLE_KEYS = {
    "top": {"name", "source", "room", "obstacles", "cameras", "landmarks", "robots", "mission", "costs"},
    "room": {"size", "height", "walls"},
    "obstacle": {"name", "polygon", "height"},
    "camera": {"name", "position", "yaw", "tilt", "tilt_azimuth", "lens", "resolution", "ccd_size_m", "supersample"},
    "lens": {"model", "focal_m", "fov_rad", "k"},
    "landmark": {"id", "pose", "height", "size"},
    "robot": {"name", "footprint", "height", "start", "leds", "camera", "odometry", "landmark_id"},
}


def test_scenario_to_dict_is_json_ready_with_stable_keys() -> None:
    s = load_scenario()
    d = json.loads(json.dumps(scenario_to_dict(s)))
    assert STABLE_KEYS["top"] <= d.keys()
    assert STABLE_KEYS["room"] <= d["room"].keys()
    assert STABLE_KEYS["obstacle"] <= d["obstacles"][0].keys()
    assert STABLE_KEYS["camera"] <= d["cameras"][0].keys()
    assert STABLE_KEYS["lens"] <= d["cameras"][0]["lens"].keys()
    assert STABLE_KEYS["landmark"] <= d["landmarks"][0].keys()
    assert STABLE_KEYS["robot"] <= d["robots"][0].keys()
    assert d["room"]["size"] == [12.0, 6.0]
    assert d["cameras"][1]["yaw"] == pytest.approx(math.pi / 2)
    assert d["cameras"][0]["lens"]["focal_m"] == pytest.approx(1.25e-3)
    assert d["landmarks"][0]["pose"] == pytest.approx([12.0, 2.0, math.pi])
    assert d["robots"][1]["landmark_id"] == 99 and d["robots"][0]["landmark_id"] is None
    assert d["costs"]["overhead"][0]["upto_rad"] == pytest.approx(math.radians(30.0))


def test_summary_text_mentions_the_essentials() -> None:
    text = scenario_summary_text(load_scenario())
    for part in (
        "lab",
        "12 x 6 m",
        "ceiling 3 m",
        "cameras: 2",
        "equisolid",
        "kannala_brandt",
        "ids 3, 17, 42",
        "robots: 2",
        "obstacles: 4",
    ):
        assert part in text, part


def _run_cli(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="vispos")
    sub = parser.add_subparsers(dest="command", required=True)
    scenario_cmd.add_parser(sub)
    args = parser.parse_args(argv)
    return args.func(args)


def test_cli_check_good_file(capsys) -> None:
    assert _run_cli(["scenario", "check", str(default_scenario_path())]) == 0
    out, err = capsys.readouterr()
    assert "cameras: 2" in out and err == ""
    assert _run_cli(["scenario", "check", str(default_scenario_path()), "--json"]) == 0
    out, _ = capsys.readouterr()
    assert json.loads(out)["name"] == "lab"


def test_cli_check_bad_file(capsys, lab_text: str, tmp_path) -> None:
    path = tmp_path / "broken.toml"
    text = _edited(lab_text, "yaw_deg = 0.0\ntilt_deg", "yaww_deg = 0.0\ntilt_deg")
    path.write_text(text, encoding="utf-8")
    assert _run_cli(["scenario", "check", str(path)]) == 2
    out, err = capsys.readouterr()
    assert out == ""
    assert err.startswith("error: ") and "broken.toml: cameras[0]: unknown key 'yaww_deg'" in err
    assert "Traceback" not in err


def test_cli_check_missing_file(capsys, tmp_path) -> None:
    assert _run_cli(["scenario", "check", str(tmp_path / "nope.toml")]) == 2
    _, err = capsys.readouterr()
    assert err.startswith("error: ") and "nope.toml" in err
