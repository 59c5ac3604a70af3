"""The scenario's ``[tolerances]`` table (sim.scenario.load), the wall faces landmarks hang on (sim.scenario.walls)
and ``vispos scenario check`` with tolerances."""

from __future__ import annotations

import json
import math

import pytest
from scipy.stats import truncnorm

from sim.scenario import (
    CameraTolerance,
    LandmarkTolerance,
    RobotTolerance,
    ScenarioError,
    default_scenario_path,
    load_scenario,
    loads_scenario,
    scenario_summary_text,
    scenario_to_dict,
)
from sim.scenario.faces import face_of
from sim.scenario.walls import wall_faces
from uncertainty.truncated import TRUNCATED_NORMAL_VARIANCE, truncated_normal_variance
from vispos import cli


def test_truncated_variance_is_computed_not_typed() -> None:
    assert abs(TRUNCATED_NORMAL_VARIANCE - truncnorm(-3.0, 3.0).var()) < 1e-12
    assert abs(TRUNCATED_NORMAL_VARIANCE - 0.973336924662) < 1e-12
    assert truncated_normal_variance(1e6) == pytest.approx(1.0)
    assert truncated_normal_variance(1e-3) == pytest.approx(1e-6 / 3.0, rel=1e-4)  # uniform on +-c: c^2 / 3


def test_default_lab_declares_the_documented_tolerances() -> None:
    tol = load_scenario().tolerances
    cam = CameraTolerance(
        position_m=0.02, height_m=0.01, yaw=math.radians(1.0), tilt=math.radians(0.5), focal_rel=0.02, principal_px=4.0
    )
    assert tol.cameras == {"cam_west": cam, "cam_east": cam}
    sheet = LandmarkTolerance(position_m=0.005, yaw=math.radians(0.5))
    assert tol.landmarks == {3: sheet, 17: sheet, 42: sheet}
    robot = RobotTolerance(camera_pitch=math.radians(0.3), camera_yaw=math.radians(0.3), led_position_m=0.002)
    assert tol.robots == {"labmate": robot, "labmate_b": robot}
    assert tol.truncation_sigma == 3.0 and tol.variance_factor == TRUNCATED_NORMAL_VARIANCE
    assert not tol.exact


def test_no_tolerances_means_exact(design_text: str) -> None:
    s = loads_scenario(design_text)
    assert s.tolerances.exact
    assert set(s.tolerances.cameras) == {"cam_west", "cam_east"} and set(s.tolerances.landmarks) == {3, 17, 42}
    assert s.tolerances.camera("cam_west") == CameraTolerance()
    assert "tolerances: none" in scenario_summary_text(s)


def test_item_tables_override_the_defaults(design_text: str) -> None:
    block = """
[tolerances.cameras]
position_m = 0.02
tilt_deg = 0.5
[tolerances.cameras.cam_east]
tilt_deg = 0.2
[tolerances.lens.cam_west]
focal_rel = 0.03
[tolerances.landmarks]
position_m = 0.005
[tolerances.landmarks."17"]
yaw_deg = 1.0
[tolerances.landmarks.42]
position_m = 0.001
[tolerances.leds.labmate_b]
position_m = 0.004
[tolerances.robot_camera]
pitch_deg = 0.3
"""
    tol = loads_scenario(design_text + block).tolerances
    assert tol.cameras["cam_west"] == CameraTolerance(position_m=0.02, tilt=math.radians(0.5), focal_rel=0.03)
    assert tol.cameras["cam_east"] == CameraTolerance(position_m=0.02, tilt=math.radians(0.2))
    assert tol.landmarks[3] == LandmarkTolerance(position_m=0.005)
    assert tol.landmarks[17] == LandmarkTolerance(position_m=0.005, yaw=math.radians(1.0))
    assert tol.landmarks[42] == LandmarkTolerance(position_m=0.001)
    assert tol.robots["labmate"] == RobotTolerance(camera_pitch=math.radians(0.3))
    assert tol.robots["labmate_b"] == RobotTolerance(camera_pitch=math.radians(0.3), led_position_m=0.004)


def test_tolerances_in_summary_and_json() -> None:
    s = load_scenario()
    text = scenario_summary_text(s)
    assert "tolerances (1 sigma, normal draws truncated at 3 sigma):" in text
    assert (
        "cameras cam_west, cam_east: position 2 cm, height 1 cm, yaw 1 deg, tilt 0.5 deg, focal 2 %, "
        "principal point 4 px"
    ) in text
    assert "landmarks 3, 17, 42: position 0.5 cm, yaw 0.5 deg" in text
    d = json.loads(json.dumps(scenario_to_dict(s)))["tolerances"]
    assert d["truncation_sigma"] == 3.0
    assert d["cameras"]["cam_east"] == {
        "position_m": 0.02,
        "height_m": 0.01,
        "yaw_rad": math.radians(1.0),
        "tilt_rad": math.radians(0.5),
        "focal_rel": 0.02,
        "principal_px": 4.0,
    }
    assert d["landmarks"]["42"] == {"position_m": 0.005, "yaw_rad": math.radians(0.5)}
    assert d["robots"]["labmate"]["led_position_m"] == 0.002


# block appended to the design, (old, new) edit of the design or None, expected parts of the one-line error
BAD = {
    "negative": (
        "[tolerances.cameras]\nposition_m = -0.01\n",
        None,
        ["tolerances.cameras.position_m: must be >= 0, got -0.01"],
    ),
    "nan": ("[tolerances.lens]\nfocal_rel = nan\n", None, ["tolerances.lens.focal_rel: must be finite, got nan"]),
    "inf": (
        "[tolerances.landmarks.3]\nposition_m = inf\n",
        None,
        ["tolerances.landmarks.3.position_m: must be finite, got inf"],
    ),
    "minus inf": ("[tolerances.leds]\nposition_m = -inf\n", None, ["tolerances.leds.position_m: must be finite"]),
    "string": (
        '[tolerances.robot_camera]\npitch_deg = "0.3"\n',
        None,
        ["tolerances.robot_camera.pitch_deg: must be a number, got a string ('0.3')"],
    ),
    "boolean": ("[tolerances.cameras]\nyaw_deg = true\n", None, ["tolerances.cameras.yaw_deg: must be a number"]),
    "unknown key": (
        "[tolerances.cameras]\npositon_m = 0.01\n",
        None,
        ["tolerances.cameras: unknown key 'positon_m' (did you mean 'position_m'?)"],
    ),
    "unknown key in an item": (
        "[tolerances.lens.cam_east]\nprincipal = 1.0\n",
        None,
        ["tolerances.lens.cam_east: unknown key 'principal' (did you mean 'principal_px'?)"],
    ),
    "unknown table": (
        "[tolerances.lenses]\nfocal_rel = 0.01\n",
        None,
        ["tolerances: unknown key 'lenses' (did you mean 'lens'?)"],
    ),
    "not a table": (
        "",
        ("[scenario]", "tolerances = 0.01\n[scenario]"),
        ["tolerances: must be a table, got a number (0.01)"],
    ),
    "kind not a table": (
        "[tolerances]\ncameras = 0.01\n",
        None,
        ["tolerances.cameras: must be a table, got a number (0.01)"],
    ),
    "item not a table": (
        "[tolerances.cameras]\ncam_west = 0.01\n",
        None,
        ["tolerances.cameras: unknown key 'cam_west'"],
    ),
    "unknown camera": (
        "[tolerances.cameras.cam_wset]\ntilt_deg = 0.1\n",
        None,
        ["tolerances.cameras: unknown camera 'cam_wset' (did you mean 'cam_west'? known: cam_west, cam_east)"],
    ),
    "unknown lens": (
        "[tolerances.lens.cam_north]\nfocal_rel = 0.01\n",
        None,
        ["tolerances.lens: unknown camera 'cam_north' (", "known: cam_west, cam_east)"],
    ),
    "unknown landmark": (
        "[tolerances.landmarks.99]\nposition_m = 0.01\n",
        None,  # 99 is carried by a robot
        ["tolerances.landmarks: unknown landmark '99' (", "known: 3, 17, 42)"],
    ),
    "unknown robot": (
        "[tolerances.leds.labmate_c]\nposition_m = 0.001\n",
        None,
        ["tolerances.leds: unknown robot 'labmate_c' (did you mean 'labmate_b'? known: labmate, labmate_b)"],
    ),
    "camera out of the room": (
        "[tolerances.cameras.cam_west]\nposition_m = 0.9\n",
        None,
        [
            "tolerances.cameras.cam_west.position_m: at 3 sigma (2.7 m) camera 'cam_west' at "
            "(2.6, 3) could leave the room [0, 12] x [0, 6]"
        ],
    ),
    "camera into the ceiling": (
        "[tolerances.cameras]\nheight_m = 0.02\n",
        None,
        [
            "tolerances.cameras.height_m: at 3 sigma (0.06 m) camera 'cam_west' at z = 2.95 "
            "could reach z = 3.01 m, at or above the ceiling (room.height = 3)"
        ],
    ),
    "camera through the floor": (
        "[tolerances.cameras]\nheight_m = 0.2\n",
        ("position = [2.6, 3.0, 2.95]", "position = [2.6, 3.0, 0.5]"),
        [
            "tolerances.cameras.height_m: at 3 sigma (0.6 m) camera 'cam_west' at z = 0.5 "
            "could reach z = -0.1 m, at or below the floor"
        ],
    ),
    "focal length to zero": (
        "[tolerances.lens]\nfocal_rel = 0.4\n",
        None,
        ["tolerances.lens.focal_rel: at 3 sigma the focal length of camera 'cam_west' could reach 0"],
    ),
    "principal point off the image": (
        "[tolerances.lens.cam_east]\nprincipal_px = 80.0\n",
        None,
        [
            "tolerances.lens.cam_east.principal_px: at 3 sigma the principal point of "
            "camera 'cam_east' could leave its 640x480 image"
        ],
    ),
    "landmark off the end of its wall": (
        "[tolerances.landmarks.17]\nposition_m = 0.3\n",
        None,
        [
            "tolerances.landmarks.17.position_m: at 3 sigma (0.9 m) landmark 17 "
            "could leave its face: the sheet spans 1.495..3.505 m along the south "
            "wall from (12, 0) to (8.56, 0) (0..3.44 m)"
        ],
    ),
    "landmark below the floor": (
        "[tolerances.landmarks]\nposition_m = 0.15\n",
        None,
        [
            "tolerances.landmarks.position_m: at 3 sigma (0.45 m) landmark 3 could leave "
            "its face: the sheet spans z = -0.0985..1.0985 m, outside [0, top of the east "
            "wall = 3]"
        ],
    ),
    "landmark over the top of a partition": (
        "[tolerances.landmarks.42]\nposition_m = 0.02\n",
        ("id = 42\nposition = [8.56, 1.2]\nheight = 0.5", "id = 42\nposition = [8.56, 1.2]\nheight = 1.8"),
        [
            "tolerances.landmarks.42.position_m: at 3 sigma (0.06 m) landmark 42 could leave its face: the sheet "
            "spans z = 1.5915..2.0085 m, outside [0, top of the partition east side = 2]"
        ],
    ),
    "LEDs off the robot": (
        "[tolerances.leds]\nposition_m = 0.05\n",
        None,
        [
            "tolerances.leds.position_m: at 3 sigma (0.15 m) the LEDs of robot 'labmate' could "
            "leave it: LEDs at +/-0.5 m stick out of the footprint"
        ],
    ),
    "implausible tilt": (
        "[tolerances.cameras.cam_east]\ntilt_deg = 10.0\n",
        None,
        ["tolerances.cameras.cam_east.tilt_deg: 10 is implausible for a tolerance", "must be < 10"],
    ),
    "implausible yaw": (
        "[tolerances.landmarks]\nyaw_deg = 50.0\n",
        None,
        ["tolerances.landmarks.yaw_deg: 50 is implausible for a tolerance", "must be < 45"],
    ),
    "implausible focal": (
        "[tolerances.lens]\nfocal_rel = 0.5\n",
        None,
        ["tolerances.lens.focal_rel: 0.5 is implausible", "must be < 0.5"],
    ),
    "implausible pitch": (
        "[tolerances.robot_camera.labmate]\npitch_deg = 12.0\n",
        None,
        ["tolerances.robot_camera.labmate.pitch_deg: 12 is implausible"],
    ),
    "landmark on no wall": (
        "",
        ("position = [9.5, 0.0]", "position = [9.5, 0.5]"),
        [
            "landmarks[1].position: a sheet at (9.5, 0.5) facing 90 deg hangs on no wall or obstacle face "
            "(nearest face facing that way: the south wall from (12, 0) to (8.56, 0), 0.5 m away)"
        ],
    ),
    "landmark facing the wall": (
        "",
        ("normal_deg = 90.0", "normal_deg = -90.0"),
        [
            "landmarks[1].position: a sheet at (9.5, 0) facing -90 deg faces into the south wall from (12, 0) to "
            "(8.56, 0) (a sheet faces out of its face: 90 deg)"
        ],
    ),
    "landmark over the end of its wall": (
        "",
        ("position = [9.5, 0.0]", "position = [8.6, 0.0]"),
        [
            "landmarks[1].position: the sheet spans 3.295..3.505 m along the south "
            "wall from (12, 0) to (8.56, 0) (0..3.44 m)"
        ],
    ),
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_bad_tolerances_are_rejected_with_one_clear_line(case: str, design_text: str, edit, rejection) -> None:
    block, change, expected = BAD[case]
    message = rejection((edit(design_text, *change) if change else design_text) + block)
    for part in expected:
        assert part in message, message


def test_default_lab_passes_the_3_sigma_checks_with_little_room(design_text: str) -> None:
    """cam_west hangs 5 cm under the ceiling: 1 cm at 3 sigma fits, 1.7 cm does not."""
    loads_scenario(design_text + "[tolerances.cameras]\nheight_m = 0.016\n")
    with pytest.raises(ScenarioError, match=r"tolerances\.cameras\.height_m"):
        loads_scenario(design_text + "[tolerances.cameras]\nheight_m = 0.017\n")


def test_lab_wall_faces_are_cut_by_the_partition() -> None:
    room = load_scenario().room
    faces = {(f.name, f.start, f.end) for f in wall_faces(room)}
    assert ("south wall", (12.0, 0.0), (8.56, 0.0)) in faces
    assert ("south wall", (8.44, 0.0), (0.0, 0.0)) in faces
    assert {f.name for f in wall_faces(room)} == {
        "south wall",
        "east wall",
        "north wall",
        "west wall",
        "partition west side",
        "partition east side",
        "partition end",
    }
    assert all(f.height == 2.0 for f in wall_faces(room) if f.name.startswith("partition"))


def test_each_lab_landmark_hangs_on_its_wall() -> None:
    s = load_scenario()
    names = {lm.id: face_of(s.room, s.obstacles, lm.position, lm.normal).name for lm in s.landmarks}
    assert names == {3: "east wall", 17: "south wall", 42: "partition east side"}
    for lm in s.landmarks:
        face = face_of(s.room, s.obstacles, lm.position, lm.normal)
        assert face.offset(lm.position) == pytest.approx(0.0, abs=1e-12)
        assert math.cos(face.normal - lm.normal) == pytest.approx(1.0)


def test_cli_check_reports_a_bad_tolerance(capsys, design_text: str, tmp_path) -> None:
    path = tmp_path / "lab.toml"
    path.write_text(design_text + "[tolerances.cameras]\ntilt_deg = nan\n", encoding="utf-8")
    assert cli.main(["scenario", "check", str(path)]) == 2
    out, err = capsys.readouterr()
    assert out == "" and err == f"error: {path}: tolerances.cameras.tilt_deg: must be finite, got nan\n"


def test_cli_check_prints_the_tolerances(capsys) -> None:
    assert cli.main(["scenario", "check", str(default_scenario_path())]) == 0
    assert "landmarks 3, 17, 42: position 0.5 cm, yaw 0.5 deg" in capsys.readouterr().out
    assert cli.main(["scenario", "check", str(default_scenario_path()), "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    assert d["tolerances"]["robots"]["labmate_b"]["camera_yaw_rad"] == pytest.approx(math.radians(0.3))
