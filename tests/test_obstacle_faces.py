"""Landmark sheets on obstacle faces: the free faces of the lab's obstacles, the loader's checks of a sheet on one
(each bad sheet rejected naming its key path), a rendered frame of a sheet on the pillar read by the landmark
pipeline at the true pose, the sight lines and the coverage (the pillar hides its own sheet from behind), a layout
with a sheet on a face through the design's TOML and ``vispos scenario check``, and a design run in a room whose only
free faces are a column's."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from sim.frames import onboard_pose
from sim.landmarks import inner_frame_corners_px, sheet_visible_fraction
from sim.placement import line_of_sight, lines_of_sight
from sim.scenario import loads_scenario
from sim.scenario.faces import face_of, obstacle_faces
from sim.sensor import CleanFrame, apply_sensor
from sim.testbed import Testbed as _Testbed
from vispos import cli
from vispos.report.design import design_figures
from vispos.studies.design.coverage import CoverageModel
from vispos.studies.design.output import designed_toml, layout_records
from vispos.studies.design.run import DesignRequest, run_design
from vispos.studies.design.space import DesignSpace, Layout, own_layout
from vispos.studies.landmark_eval import onboard_detector

ROBOT = "labmate"
# a sheet on the east face of the lab's pillar (6.2..6.6 x 3.8..4.2, 3 m tall), facing east
FACE_SHEET = "\n[[landmarks]]\nid = 5\nposition = [6.6, 4.0]\nheight = 0.5\nnormal_deg = 0.0\nsize = [0.210, 0.297]\n"


def _with(design_text: str, *blocks: str) -> str:
    """The exact lab with ``blocks`` (TOML) appended."""
    return design_text + "".join(blocks)


def test_the_lab_obstacles_free_faces(lab) -> None:
    faces = {f.name: f for f in obstacle_faces(lab.room, lab.obstacles)}
    # the bench stands on the south wall, the cabinet in the north-west corner, the desk in the north-east one:
    # their sides against the walls are not free
    assert set(faces) == {
        "bench east face",
        "bench north face",
        "bench west face",
        "cabinet south face",
        "cabinet east face",
        "pillar south face",
        "pillar east face",
        "pillar north face",
        "pillar west face",
        "desk south face",
        "desk west face",
    }
    east = faces["pillar east face"]
    assert (east.start, east.end, east.normal, east.height, east.obstacle) == (
        (6.6, 3.8),
        (6.6, 4.2),
        0.0,
        3.0,
        "pillar",
    )
    assert faces["desk south face"].height == 0.75 and faces["desk south face"].length == pytest.approx(1.8)


def test_a_sheet_on_an_obstacle_face_loads(design_text: str) -> None:
    s = loads_scenario(_with(design_text, FACE_SHEET), "lab.toml")
    lm = s.landmark(5)
    face = face_of(s.room, s.obstacles, lm.position, lm.normal)
    assert face is not None and face.name == "pillar east face" and face.obstacle == "pillar"
    assert lm.pose == pytest.approx([6.6, 4.0, 0.0])


# case -> (TOML appended to the exact lab, expected parts of the one-line error)
BAD = {
    "past the end of the face": (
        FACE_SHEET.replace("[6.6, 4.0]", "[6.6, 4.15]"),
        [
            "landmarks[3].position: the sheet spans 0.245..0.455 m along the pillar east face from (6.6, 3.8) to "
            "(6.6, 4.2) (0..0.4 m)"
        ],
    ),
    "over the top of the obstacle": (
        FACE_SHEET.replace("[6.6, 4.0]", "[4.5, 0.8]")
        .replace("normal_deg = 0.0", "normal_deg = 90.0")
        .replace("height = 0.5", "height = 0.8"),
        ["landmarks[3].height: the sheet spans z = 0.6515..0.9485 m, outside [0, top of the bench north face = 0.9]"],
    ),
    "facing into the obstacle": (
        FACE_SHEET.replace("normal_deg = 0.0", "normal_deg = 180.0"),
        [
            "landmarks[3].position: a sheet at (6.6, 4) facing 180 deg faces into the pillar east face from "
            "(6.6, 3.8) to (6.6, 4.2) (a sheet faces out of its face: 0 deg)"
        ],
    ),
    "in mid-air in front of the face": (
        FACE_SHEET.replace("[6.6, 4.0]", "[7.0, 4.0]"),
        [
            "landmarks[3].position: a sheet at (7, 4) facing 0 deg hangs on no wall or obstacle face (nearest face "
            "facing that way: the pillar east face from (6.6, 3.8) to (6.6, 4.2), 0.4 m away)"
        ],
    ),
    "on a face against another obstacle": (
        '\n[[obstacles]]\nname = "crate"\npolygon = [[6.6, 3.7], [7.0, 3.7], [7.0, 4.3], [6.6, 4.3]]\nheight = 1.0\n'
        + FACE_SHEET.replace("height = 0.5", "height = 1.5"),
        ["landmarks[3].position: a sheet at (6.6, 4) facing 0 deg hangs on no wall or obstacle face"],
    ),
    "overlapping another sheet": (
        FACE_SHEET + FACE_SHEET.replace("id = 5", "id = 6").replace("height = 0.5", "height = 0.7"),
        [
            "landmarks[4].position: the sheet (0.095..0.305 m along the pillar east face from (6.6, 3.8) to "
            "(6.6, 4.2), z = 0.5515..0.8485 m) overlaps landmark 5's (0.095..0.305 m, z = 0.3515..0.6485 m)"
        ],
    ),
    "on a wall behind an obstacle": (
        FACE_SHEET.replace("[6.6, 4.0]", "[4.5, 0.0]").replace("normal_deg = 0.0", "normal_deg = 90.0"),
        [
            "landmarks[3].position: the sheet is behind obstacle 'bench': it stands against the sheet up to 0.9 m, "
            "over the sheet's lower edge at 0.3515 m"
        ],
    ),
    "off its face at 3 sigma": (
        FACE_SHEET + "\n[tolerances.landmarks.5]\nposition_m = 0.04\n",
        [
            "tolerances.landmarks.5.position_m: at 3 sigma (0.12 m) landmark 5 could leave its face: the sheet spans "
            "-0.025..0.425 m along the pillar east face"
        ],
    ),
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_a_bad_sheet_on_an_obstacle_face_is_rejected_with_its_key_path(case: str, design_text: str, rejection) -> None:
    block, expected = BAD[case]
    if "[[obstacles]]" in block:  # an obstacle goes with the others, before the cameras
        obstacle, sheet = block.split("\n[[landmarks]]", 1)
        text = design_text.replace("\n[[cameras]]", obstacle + "\n[[cameras]]", 1) + "\n[[landmarks]]" + sheet
    else:
        text = _with(design_text, block)
    message = rejection(text)
    for part in expected:
        assert part in message, message


def test_scenario_check_exits_2_on_a_sheet_facing_into_its_obstacle(design_text: str, tmp_path, capsys) -> None:
    path = tmp_path / "lab.toml"
    path.write_text(_with(design_text, BAD["facing into the obstacle"][0]), encoding="utf-8")
    assert cli.main(["scenario", "check", str(path)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith(f"error: {path}: landmarks[3].position: ") and "faces into the pillar east face" in err


def test_sight_lines_see_the_face_sheet_from_the_front_only(design_text: str) -> None:
    s = loads_scenario(_with(design_text, FACE_SHEET), "lab.toml")
    lm = s.landmark(5)
    front, oblique, behind, beside_behind = (7.8, 4.0), (7.6, 5.0), (5.0, 4.0), (5.6, 3.5)
    assert line_of_sight(s, np.array(front), lm) and line_of_sight(s, np.array(oblique), lm)
    assert not line_of_sight(s, np.array(behind), lm), "the pillar hides its own sheet from behind"
    assert not line_of_sight(s, np.array(beside_behind), lm)
    clear = lines_of_sight(s, np.array([front, oblique, behind, beside_behind]), lm)
    assert clear.tolist() == [True, True, False, False]


@pytest.mark.slow
def test_the_coverage_counts_a_face_sheet_in_front_of_its_obstacle_only(design_text: str) -> None:
    s = loads_scenario(_with(design_text, FACE_SHEET), "lab.toml")
    sub = dataclasses.replace(s, cameras=s.cameras[:1])
    space = DesignSpace(sub, 1, 1)
    poses = np.array([[7.6, 4.0, 0.0], [7.3, 4.6, 0.0], [5.4, 4.0, 0.0], [5.7, 3.3, 0.0]])
    model = CoverageModel(space, 100.0, poses=poses)
    area = model.landmark_area(s.landmark(5))
    assert np.all(np.isfinite(area[:2])) and np.all(area[:2] < 100.0), area
    assert np.all(np.isinf(area[2:])), "a pose behind the pillar has a fix on its east face's sheet"


@pytest.fixture(scope="module")
def face_testbed(design_text: str):
    with _Testbed(loads_scenario(_with(design_text, FACE_SHEET), "lab.toml")) as tb:
        yield tb


def _camera_at(tb: _Testbed, xy: tuple[float, float], at: np.ndarray) -> np.ndarray:
    """The robot pose whose on-board camera is at floor point ``xy``, facing ``at``."""
    cam = tb.scenario.robot(ROBOT).camera
    pos = np.asarray(xy, dtype=float)
    for _ in range(20):
        heading = tb.facing(ROBOT, pos, at)
        _, t_wc = onboard_pose(cam, np.array([pos[0], pos[1], heading]))
        pos = pos + (np.asarray(xy) - t_wc[:2])
    return np.array([pos[0], pos[1], tb.facing(ROBOT, pos, at)])


@pytest.mark.slow
@pytest.mark.parametrize(("dist", "angle_deg"), [(1.5, 0.0), (2.0, 30.0)])
def test_a_rendered_face_sheet_is_read_at_the_true_pose(face_testbed: _Testbed, dist: float, angle_deg: float) -> None:
    """Measured (sensor seed 5): corner errors 0.031 and 0.020 px, position errors 0.07 and 0.48 cm, heading errors
    0.02 and 0.11 deg; the bounds are those of the wall sheets' rendered tests (tests/test_landmark_pipeline.py)."""
    tb = face_testbed
    lm = tb.scenario.landmark(5)
    centre = np.asarray(lm.position[:2])
    n = lm.normal + math.radians(angle_deg)
    pose = _camera_at(tb, tuple(centre + dist * np.array([math.cos(n), math.sin(n)])), centre)
    tb.place(ROBOT, pose)
    layers = tb.onboard_clean(ROBOT)
    assert sheet_visible_fraction(tb, ROBOT, 5, layers) > 0.97
    image = apply_sensor(
        CleanFrame(layers.reflectance, layers.emission), tb.scenario.onboard_sensor, np.random.default_rng(5)
    )
    found = onboard_detector(tb.scenario, ROBOT)(image)
    assert [d.id for d in found.detections] == [5]
    det = found.detections[0]
    err = np.linalg.norm(det.corners_px - inner_frame_corners_px(tb, ROBOT, 5), axis=1)
    assert err.max() < 0.4, f"corner errors {np.round(err, 3)} px"
    e = det.pose - pose
    e[2] = math.remainder(e[2], 2 * math.pi)
    assert np.hypot(*e[:2]) < 0.035 and abs(e[2]) < math.radians(0.9), f"pose error {np.round(e, 4)}"


@pytest.mark.slow
def test_a_face_sheet_is_not_seen_from_behind_its_obstacle(face_testbed: _Testbed) -> None:
    tb = face_testbed
    lm = tb.scenario.landmark(5)
    tb.place(ROBOT, _camera_at(tb, (5.2, 4.0), np.asarray(lm.position[:2])))  # west of the pillar, looking east
    layers = tb.onboard_clean(ROBOT)
    assert sheet_visible_fraction(tb, ROBOT, 5, layers) == 0.0
    assert not any(q.visible for q in tb.landmark_truth(ROBOT, layers) if q.id == 5)


def test_a_layout_with_a_face_sheet_round_trips_through_the_toml_and_the_check(lab, lab_text, tmp_path) -> None:
    space = DesignSpace(lab, 2, 3)
    pillar = next(s for s in space.slots if s.face.name == "pillar east face")
    bench = next(s for s in space.slots if s.face.name == "bench north face")
    own = own_layout(space)
    x = space.encode(own)
    x[-6:-4] = [pillar.offset + pillar.length / 2, 0.6]  # the first sheet on the pillar
    x[-4:-2] = [bench.offset + 0.5, 0.95]  # the second on the bench, too high for it: lowered to fit
    layout = space.decode(x)
    assert space.violations(layout) == 0
    assert layout.landmarks[0].position == pytest.approx((6.6, 4.0, 0.6), abs=0.01)
    assert layout.landmarks[1].position[2] == pytest.approx(bench.top) and bench.top + 0.1485 < 0.9
    assert np.allclose(space.encode(space.decode(space.encode(layout))), space.encode(layout))
    text, loaded = designed_toml(lab_text, "designed.toml", layout, "a layout with sheets on obstacle faces")
    assert np.allclose([lm.position for lm in loaded.landmarks], [lm.position for lm in layout.landmarks], atol=1e-6)
    faces = [r["face"] for r in layout_records(layout, loaded)["landmarks"]]
    assert faces == ["pillar east face", "bench north face", "partition east side"]
    assert [r["on_obstacle"] for r in layout_records(layout, loaded)["landmarks"]] == [True, True, False]
    path = tmp_path / "designed.toml"
    path.write_text(text, encoding="utf-8")
    assert cli.main(["scenario", "check", str(path)]) == 0
    # two sheets on one face closer than a sheet's width plus the gap break a constraint
    twin = dataclasses.replace(layout.landmarks[2], position=(6.6, 4.1, 0.6), normal=0.0)
    assert (
        space.violations(Layout(layout.cameras, (layout.landmarks[0], layout.landmarks[1], twin), layout.lenses)) == 1
    )


@pytest.mark.slow
def test_a_design_run_hangs_sheets_on_obstacle_faces_the_check_accepts(rimmed_text, tmp_path) -> None:
    """With low rims along every wall, the sides of one tall free-standing column are the only place for a sheet."""
    column = (
        '\n[[obstacles]]\nname = "column"\npolygon = [[6.0, 3.6], [6.6, 3.6], [6.6, 4.2], [6.0, 4.2]]\nheight = 3.0\n'
    )
    text = rimmed_text.replace("\n[[cameras]]", column + "\n[[cameras]]", 1)
    path = tmp_path / "column.toml"
    path.write_text(text, encoding="utf-8")
    req = DesignRequest(
        str(path),
        1,
        2,
        fix_area_cm2=20.0,
        budget_s=6.0,
        poses=200,
        random_layouts=5,
        validate=False,
        mission=False,
        calibration_errors="shipped",
    )
    record = run_design(req, tmp_path / "out", say=lambda *_: None, figures=design_figures)
    assert record["ok"]
    sheets = record["layouts"]["designed"]["landmarks"]
    assert len(sheets) == 2 and all(s["on_obstacle"] and s["face"].startswith("column ") for s in sheets)
    assert record["coverage"]["designed"] >= record["coverage"]["grid"] - 1e-12
    assert cli.main(["scenario", "check", record["scenario_file"]]) == 0
