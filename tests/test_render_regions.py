"""Finer regions of rendered frames: the landmark sheets' turned lattices (sim.regions, Testbed.onboard_clean),
the LEDs' regions (Testbed.overhead_clean), their scenario keys, and the renderer error they leave
(docs/renderer.md; the study behind the numbers: ``vispos study renderer``).

Poses: the robot's camera at a distance d from a wall landmark, an angle a off its normal, facing it turned
by j (vispos.studies.landmark_eval.camera_placed_pose), fixed, so the frames are the same on every run.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest

from sim.frames import onboard_pose
from sim.landmarks import inner_frame_corners_px
from sim.regions import LATTICE_TURN, SampleLattice, quad_region, render_region
from sim.render import GREY_WEIGHTS, NEAR, render_pinhole
from sim.scenario import ScenarioError, load_scenario, loads_scenario
from sim.testbed import LED_MARGIN_PX, onboard_intrinsics
from sim.testbed import Testbed as OnboardTestbed
from sim.world import LANDMARK_PX_PER_M
from uncertainty.onboard_camera import CameraMount
from vision.landmark.generator import image_size
from vision.landmark.layout import DEFAULT_LAYOUT
from vispos import cli
from vispos.studies.landmark_eval import camera_placed_pose, onboard_detector
from vispos.studies.render_fidelity import (
    clean_effects,
    clean_signal,
    dither_codes,
    edge_offsets,
    emission_centroid,
    fitted_corners,
    pipeline_corners,
    quantised,
    sheet_outline,
)

SCENARIO = load_scenario(None)
ROBOT = "labmate"
K = onboard_intrinsics(SCENARIO, ROBOT)
CAM = SCENARIO.robot(ROBOT).camera
NEAR_POSE = (3, 1.3, -30.0, 4.0)  # landmark, camera distance (m), angle off the normal (deg), turn (deg)
FAR_POSE = (3, 3.6, 18.0, -2.0)
GREY_LEVEL = 1.0 / 255.0

# Measured at the lab setting (frame supersample 1, sheet regions 6 x 6 turned by LATTICE_TURN) on the clean
# layer, max over the 4 sides / corners of the inner and outer frame: NEAR_POSE edge offsets 0.0006 px, corners
# of the lines fitted to them 0.0035 px; FAR_POSE 0.0104 / 0.0314 px (its outer sides from only 11-13 pixel
# rows clear of the 1.5 px quiet zone's end). The former setting (the whole frame 2 x 2): 0.127 / 0.127 px and
# 0.187 / 0.193 px. Bounds ~3x the lab setting's.
EDGE_OFFSET_BOUND_PX = {NEAR_POSE: 0.003, FAR_POSE: 0.03}
IDEAL_CORNER_BOUND_PX = {NEAR_POSE: 0.01, FAR_POSE: 0.1}
# The pipeline on the clean frame (16 dithers) against the analytic corners, max inner / outer: measured
# 0.009 / 0.022 px (NEAR_POSE), 0.100 / 0.061 px (FAR_POSE): the pipeline's own bias, where the blurred edges of
# a 3 px band overlap (docs/error-model.md, the edge detector's response).
PIPELINE_BOUND_PX = {NEAR_POSE: (0.05, 0.075), FAR_POSE: (0.3, 0.2)}


def _pose(case: tuple[int, float, float, float]) -> np.ndarray:
    lm = SCENARIO.landmark(case[0])
    a = lm.normal + np.radians(case[2])
    camera_xy = np.asarray(lm.position[:2]) + case[1] * np.array([np.cos(a), np.sin(a)])
    return camera_placed_pose(camera_xy, lm, CameraMount.of(CAM), np.radians(case[3]))


@pytest.fixture(scope="module")
def testbed(lab_testbed):
    return lab_testbed


def _view(tb: OnboardTestbed, case: tuple) -> tuple[np.ndarray, np.ndarray, tuple[int, int, int, int]]:
    tb.place(ROBOT, _pose(case))
    R_wc, t_wc = onboard_pose(CAM, tb.world.robots[ROBOT].pose)
    corners = (tb.world.landmark_quads[case[0]].corners - t_wc) @ R_wc
    return R_wc, t_wc, quad_region(corners, K, NEAR)


# ------------------------------------------------------------------------------------ the regions equal frames
@pytest.mark.slow
@pytest.mark.parametrize("factor", [3, 4])
def test_regular_region_equals_the_whole_frame_rendered_at_its_factor(testbed: OnboardTestbed, factor: int) -> None:
    R_wc, t_wc, region = _view(testbed, NEAR_POSE)
    u0, v0, w, h = region
    full = render_pinhole(testbed.world.client, K, R_wc, t_wc, {}, supersample=factor)
    part = render_region(testbed.world.client, K, R_wc, t_wc, {}, region, SampleLattice(K, factor), seg_factor=factor)
    diff = np.abs(part.reflectance - full.reflectance[v0 : v0 + h, u0 : u0 + w])
    assert diff.max() <= GREY_LEVEL  # measured: 0 (TinyRenderer's sub-window frusta are exact)
    assert np.array_equal(part.seg, full.seg[v0 * factor : (v0 + h) * factor, u0 * factor : (u0 + w) * factor])


@pytest.mark.slow
def test_turned_region_equals_the_whole_frame_on_the_same_lattice(testbed: OnboardTestbed) -> None:
    R_wc, t_wc, region = _view(testbed, NEAR_POSE)
    u0, v0, w, h = region
    lattice = SampleLattice(K, 4, LATTICE_TURN)
    full = render_region(testbed.world.client, K, R_wc, t_wc, {}, (0, 0, K.width, K.height), lattice, seg_factor=1)
    part = render_region(testbed.world.client, K, R_wc, t_wc, {}, region, lattice, seg_factor=1)
    assert np.abs(part.reflectance - full.reflectance[v0 : v0 + h, u0 : u0 + w]).max() <= GREY_LEVEL  # measured: 0
    assert np.array_equal(part.seg, full.seg[v0 : v0 + h, u0 : u0 + w])


@pytest.mark.slow
def test_onboard_frame_pastes_the_sheet_region_into_every_layer(testbed: OnboardTestbed) -> None:
    assert (CAM.supersample, CAM.landmark_supersample) == (1, 6)  # the lab setting (docs/renderer.md)
    R_wc, t_wc, region = _view(testbed, NEAR_POSE)
    u0, v0, w, h = region
    assert region in testbed.sheet_regions(ROBOT)
    layers = testbed.onboard_clean(ROBOT)
    plain = render_pinhole(testbed.world.client, K, R_wc, t_wc, {}, supersample=1)
    fine = render_region(
        testbed.world.client, K, R_wc, t_wc, {}, region, SampleLattice(K, 6, LATTICE_TURN), seg_factor=1
    )
    outside = np.ones((K.height, K.width), dtype=bool)
    for u, v, rw, rh in testbed.sheet_regions(ROBOT):
        outside[v : v + rh, u : u + rw] = False
    assert np.array_equal(layers.reflectance[outside], plain.reflectance[outside])
    assert np.array_equal(layers.reflectance[v0 : v0 + h, u0 : u0 + w], fine.reflectance)
    assert np.array_equal(layers.seg[v0 : v0 + h, u0 : u0 + w], fine.seg)
    truth = next(q for q in testbed.landmark_truth(ROBOT, layers) if q.id == NEAR_POSE[0])
    x, y = truth.corners_px.T
    area = 0.5 * abs(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1)))
    assert truth.pixels == pytest.approx(area, rel=0.01)


def test_quad_region_cuts_at_the_near_plane_and_clips_to_the_image() -> None:
    square = np.array([[-0.1, -0.1, 1.0], [0.1, -0.1, 1.0], [0.1, 0.1, 1.0], [-0.1, 0.1, 1.0]])
    u0, v0, w, h = quad_region(square, K, NEAR, margin_px=2)
    uv = K.project(square)
    assert (u0, v0) == (int(np.floor(uv[:, 0].min())) - 2, int(np.floor(uv[:, 1].min())) - 2)
    assert (u0 + w - 1, v0 + h - 1) == (int(np.ceil(uv[:, 0].max())) + 2, int(np.ceil(uv[:, 1].max())) + 2)
    half_behind = square + np.array([[0, 0, -1.5], [0, 0, -1.5], [0, 0, 0], [0, 0, 0]])
    u0, v0, w, h = quad_region(half_behind, K, NEAR, margin_px=2)  # the near side runs off the top of the image
    assert (u0, v0, w) == (0, 0, K.width) and h - 1 == int(np.ceil(uv[:, 1].max())) + 2
    assert quad_region(square * np.array([1, 1, -1]), K, NEAR) is None
    assert quad_region(square + np.array([5.0, 0, 0]), K, NEAR) is None


# ------------------------------------------------------------------------------------ the renderer's error left
@pytest.mark.slow
@pytest.mark.parametrize("case", [NEAR_POSE, FAR_POSE], ids=["1.3m", "3.6m"])
def test_clean_frame_edges_and_corners_at_the_lab_setting(testbed: OnboardTestbed, case: tuple) -> None:
    _view(testbed, case)
    outline = sheet_outline(testbed, ROBOT, case[0])
    detect = onboard_detector(SCENARIO, ROBOT)
    layers = testbed.onboard_clean(ROBOT)
    grey = layers.reflectance @ GREY_WEIGHTS
    truth = np.stack([inner_frame_corners_px(testbed, ROBOT, case[0]), outline.outer])
    for k, edge in enumerate(("inner", "outer")):
        points, offsets = edge_offsets(grey, outline, edge)
        assert min(len(o) for o in offsets) >= 10
        assert max(abs(float(np.mean(o))) for o in offsets) <= EDGE_OFFSET_BOUND_PX[case]
        assert np.abs(fitted_corners(points) - truth[k]).max() <= IDEAL_CORNER_BOUND_PX[case]
    signal = clean_signal(layers, clean_effects(SCENARIO.onboard_sensor))
    runs = [
        pipeline_corners(detect, quantised(signal, d), case[0])
        for d in dither_codes(np.random.default_rng(11), 16, signal.shape)
    ]
    bias = np.abs(np.mean(runs, axis=0) - truth).max(axis=(1, 2))
    assert bias[0] <= PIPELINE_BOUND_PX[case][0] and bias[1] <= PIPELINE_BOUND_PX[case][1]


@pytest.mark.slow
def test_the_former_setting_is_the_bias_the_regions_remove(testbed: OnboardTestbed) -> None:
    """The whole frame at 2 x 2 (the lab setting before the regions) puts the vertical edges on a half-pixel
    grid: offsets far beyond the bound the regions meet (measured 0.127 px against 0.0009 px)."""
    R_wc, t_wc, _ = _view(testbed, NEAR_POSE)
    outline = sheet_outline(testbed, ROBOT, NEAR_POSE[0])
    grey = render_pinhole(testbed.world.client, K, R_wc, t_wc, {}, supersample=2).reflectance @ GREY_WEIGHTS
    worst = max(abs(float(np.mean(o))) for edge in ("inner", "outer") for o in edge_offsets(grey, outline, edge)[1])
    assert worst > 10 * EDGE_OFFSET_BOUND_PX[NEAR_POSE]


@pytest.mark.slow
def test_led_regions_bring_the_rendered_centroid_to_the_fine_render(testbed: OnboardTestbed) -> None:
    """cam_west at 2 x 2 with each LED's region 8 x 8 (the lab setting) against a 16 x 16 render of the LED,
    max per LED: measured 0.0045-0.011 px (regions) and 0.022-0.054 px (the plain 2 x 2 frame) at this pose."""
    cam = SCENARIO.camera("cam_west")
    assert (cam.supersample, cam.led_supersample) == (2, 8)
    testbed.place(ROBOT, np.array([3.4, 3.5, 0.3]))  # ~20 deg off the axis
    testbed.leds(ROBOT, True)
    fe = testbed.fisheye("cam_west")
    body = testbed.world.robots[ROBOT]
    with_regions = testbed.overhead_clean(fe)
    plain = fe.render(testbed.world.client, testbed.world.emitters())
    errors: dict[str, list[float]] = {"regions": [], "plain": []}
    for centre, seg_id in zip(body.led_positions(), body.led_seg_ids, strict=True):
        region = fe.sphere_region(centre, body.spec.leds.diameter, LED_MARGIN_PX)
        ref = fe.finer(16).render(testbed.world.client, testbed.world.emitters(), roi=region)
        target = emission_centroid(ref.emission, ref.seg, seg_id, 16, region[:2])
        for key, layers in (("regions", with_regions), ("plain", plain)):
            errors[key].append(float(np.abs(emission_centroid(layers.emission, layers.seg, seg_id, 2) - target).max()))
    assert all(t.visible for t in testbed.led_truth(fe, with_regions) if t.robot == ROBOT)
    testbed.leds(ROBOT, False)
    assert max(errors["regions"]) <= 0.03
    assert max(errors["plain"]) > 2 * max(errors["regions"])


# ------------------------------------------------------------------------------------ scenario keys and texture
@pytest.mark.parametrize(
    ("old", "new", "message"),
    [
        (
            "supersample = 1, landmark_supersample = 6",
            "supersample = 1, landmark_supersample = 6.5",
            "robots[0].camera.landmark_supersample: must be an integer",
        ),
        (
            "supersample = 1, landmark_supersample = 6",
            "supersample = 3, landmark_supersample = 2",
            "robots[0].camera.landmark_supersample: must be >= supersample (3)",
        ),
        (
            "supersample = 1, landmark_supersample = 6",
            "supersample = 1, landmark_supersample = 17",
            "robots[0].camera.landmark_supersample: must be in [1, 16], got 17",
        ),
        ("led_supersample = 8", "led_supersample = true", "cameras[0].led_supersample: must be an integer"),
        ("led_supersample = 8", "led_supersample = 1", "cameras[0].led_supersample: must be >= supersample (2)"),
    ],
)
def test_region_supersample_keys_are_validated(lab_text: str, old: str, new: str, message: str) -> None:
    assert old in lab_text
    with pytest.raises(ScenarioError, match=message.replace("[", r"\[").replace("(", r"\(").replace(")", r"\)")):
        loads_scenario(lab_text.replace(old, new, 1), "lab.toml")


def test_region_supersample_defaults_to_the_frame_s(lab_text: str) -> None:
    text = lab_text.replace(", landmark_supersample = 6", "", 1).replace("led_supersample = 8\n", "", 1)
    s = loads_scenario(text, "lab.toml")
    assert s.robots[0].camera.landmark_supersample == s.robots[0].camera.supersample == 1
    assert s.cameras[0].led_supersample == s.cameras[0].supersample == 2
    assert s.robots[1].camera.landmark_supersample == 6 and s.cameras[1].led_supersample == 8
    assert dataclasses.asdict(s.robots[0].camera)["landmark_supersample"] == 1


def test_sheet_frame_edges_lie_on_texel_boundaries() -> None:
    """Nearest-texel lookups reproduce an edge exactly when it lies on a texel boundary: every frame edge and
    code cell edge of the sheet texture is a whole number of texels from the sheet's corner."""
    w, h = image_size(LANDMARK_PX_PER_M)
    assert (w, h) == (
        round(DEFAULT_LAYOUT.sheet_width * LANDMARK_PX_PER_M),
        round(DEFAULT_LAYOUT.sheet_height * LANDMARK_PX_PER_M),
    )
    inner = DEFAULT_LAYOUT.inner_to_sheet(
        np.concatenate(
            [DEFAULT_LAYOUT.inner_corners(), DEFAULT_LAYOUT.outer_corners(), DEFAULT_LAYOUT.cell_boxes().reshape(-1, 2)]
        )
    )
    texels = inner * np.array([w / DEFAULT_LAYOUT.sheet_width, h / DEFAULT_LAYOUT.sheet_height])
    assert np.allclose(texels, np.rint(texels), atol=1e-6)


@pytest.mark.slow
def test_study_renderer_command_slower(tmp_path: Path) -> None:
    """One on-board and two overhead poses of ``vispos study renderer --quick``: strict JSON and the figure."""
    assert (
        cli.main(["study", "renderer", "--out", str(tmp_path), "--quick", "--landmark-poses", "1", "--led-poses", "2"])
        == 0
    )

    def not_strict(name: str) -> None:
        raise AssertionError(f"renderer_errors.json holds {name}: not strict JSON")

    result = json.loads((tmp_path / "renderer_errors.json").read_text(), parse_constant=not_strict)
    assert (tmp_path / "renderer_errors.png").stat().st_size > 10_000
    inner = result["landmarks"]["bands"]["all"]["inner"]
    assert inner["settings"]["roi16"]["renderer_bias"]["rms_px"] == 0.0  # the reference itself
    assert inner["settings"]["ss2"]["edge_offset"]["rms_px"] > 10 * inner["settings"]["roi6"]["edge_offset"]["rms_px"]
    assert result["landmarks"]["camera"] == {"supersample": 1, "landmark_supersample": 6}
    assert set(result["leds"]["bands"]) <= {"cam_west", "cam_east"} and result["leds"]["bands"]
    assert cli.main(["study", "renderer", "--out", str(tmp_path / "renderer_errors.json")]) == 2
