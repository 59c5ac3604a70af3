"""Overhead-camera calibration (paper 2.1 and 3.2): pattern, detection, matching, fit, primary maps, files, CLI.

The calibration is run on rendered pattern frames of the default scenario (supersample 2, the scenario's
sensor effects, 3 tilt azimuths to keep the module under a minute) and compared with the simulator's
TRUE lens and mount, which the calibration never reads. Measured on these machines (seed 0):

  camera     fit RMS raw / held-out   |calib - true| projection, max px       centre - true pp (px)
  cam_west   0.075 / 0.075 px         0.006 (< 30 deg), 0.015 (30-70 deg)     (-0.02, -0.00)
  cam_east   0.070 / 0.071 px         0.006 (< 30 deg), 0.031 (30-70 deg)     (+0.01, +0.04)

cam_east's mount is tilted by 0.3 deg. Calibrated as mounted, the tilt is a parameter of the fit (recovered to
0.02 deg); the vertical model without it absorbed the tilt into the image centre (a small rotation moves the
whole image like a principal-point shift: its fitted centre was the image of the nadir, (-0.36, -0.60) px off
the principal point) and its misfit grew to 0.36 px at 65 deg.
"""

from __future__ import annotations

import contextlib
import dataclasses
import io
import json

import cv2
import numpy as np
import pytest

from sim.fisheye import true_projection
from sim.frames import overhead_rotation
from sim.groundtruth import to_camera
from sim.patterns import DotPattern, camera_ring_pattern, keep_clear, wall_ring_layout
from sim.testbed import Testbed as SimTestbed
from vision.overhead import calibrate as cal
from vision.overhead.calibration import CalibrationError, OverheadCalibration, default_calibration
from vispos import cli
from vispos.cli.calibrate import load_or_calibrate
from vispos.studies.calibrate_frames import (
    CHARACTERISATION_FRAMES,
    FRAME_PAIRS,
    FRAME_POSES,
    characterised_noise,
    frame_noise_fingerprint,
)
from vispos.studies.calibration import (
    calibrate_overhead,
    calibration_path,
    calibration_pattern,
    camera_fingerprint,
    figure_paths,
    map_summary,
)

AZIMUTHS = 3
LED_HEIGHT = 0.37


@pytest.fixture(scope="module")
def east(lab_testbed):
    """cam_east (Kannala-Brandt lens, principal offset (1.5, -1.0) px, 0.3 deg tilt) calibrated."""
    return calibrate_overhead(lab_testbed, "cam_east", azimuths=AZIMUTHS, degree_study=(), seed=0)


@pytest.fixture(scope="module")
def east_vertical(lab):
    """cam_east with its mount tilt set to 0 (the model's assumption), fisheye part only; the frame noise is the
    design's characterisation (the shipped one: a tilt is how a camera hangs, not what its LED blobs look like)."""
    cams = tuple(dataclasses.replace(c, tilt=0.0) if c.name == "cam_east" else c for c in lab.cameras)
    sc = dataclasses.replace(lab, cameras=cams)
    with SimTestbed(sc) as tb:
        calib, _ = calibrate_overhead(
            tb, "cam_east", azimuths=0, degree_study=(), seed=0, frame_noise=characterised_noise(sc, "cam_east")
        )
    return sc.camera("cam_east"), calib


@pytest.fixture(scope="module")
def west_cli(tmp_path_factory):
    """``vispos calibrate overhead --camera cam_west --azimuths 3`` into a fresh folder."""
    out = tmp_path_factory.mktemp("calibration")
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        rc = cli.main(["calibrate", "overhead", "--camera", "cam_west", "--out", str(out), "--azimuths", str(AZIMUTHS)])
    return rc, out, buf.getvalue()


@pytest.fixture(scope="module")
def west(west_cli):
    _, out, _ = west_cli
    return OverheadCalibration.load(calibration_path(out, "lab", "cam_west"))


def _truth_errors(calib: OverheadCalibration, cam, n: int = 4000) -> tuple[np.ndarray, np.ndarray]:
    """|calibrated - true| projection (px) of random points at the LED plane height, and their angle
    off the vertical (deg); points beyond the calibrated radius are NaN."""
    rng = np.random.default_rng(7)
    theta = np.radians(rng.uniform(0.0, 75.0, n))
    phi = rng.uniform(0.0, 2 * np.pi, n)
    x, y, h = cam.position
    rho = (h - LED_HEIGHT) * np.tan(theta)
    pts = np.column_stack([x + rho * np.cos(phi), y + rho * np.sin(phi), np.full(n, LED_HEIGHT)])
    truth = true_projection(cam).project(to_camera(pts, overhead_rotation(cam), np.asarray(cam.position)))
    return np.hypot(*(calib.project_world(pts) - truth).T), np.degrees(theta)


# ------------------------------------------------------------------------------------------ pattern
def test_ring_pattern_discs_are_apart_and_clear_of_obstacles(lab):
    cam = lab.camera("cam_west")
    obstacles = [np.asarray(o.polygon) for o in lab.obstacles]
    pat = camera_ring_pattern(
        lab.room.size, obstacles, cam.position[:2], cam.position[2], cam.lens.focal / cam.pixel_pitch[0]
    )
    assert len(pat.centres) > 500
    assert np.all(keep_clear(pat.centres[:, :2], pat.diameters, (0, 0, *lab.room.size), obstacles, 0.049))
    from scipy.spatial import cKDTree

    d, j = cKDTree(pat.centres[:, :2]).query(pat.centres[:, :2], k=2)
    gap = d[:, 1] - (pat.diameters + pat.diameters[j[:, 1]]) / 2
    assert gap.min() > 0.02  # discs never touch (>= 2 cm of white between them)
    assert np.allclose(pat.centres[:, 2], pat.centres[0, 2]) and pat.centres[0, 2] > 0.0
    assert not pat.on_walls.any()


def test_wall_discs_hang_on_free_walls_in_view_and_apart(lab):
    """The discs of the walls' rings lie on a wall face, facing into the room, off its ends and top, away from the
    landmarks, in view of the nominal camera, at the ring angles, and apart in the image."""
    from scipy.spatial import cKDTree

    from sim.occlusion import lines_clear
    from sim.scenario.walls import sheet_axes, wall_faces

    faces = wall_faces(lab.room)
    for name in ("cam_west", "cam_east"):
        cam = lab.camera(name)
        focal = cam.lens.focal / cam.pixel_pitch[0]
        pat = wall_ring_layout(lab, cam.position[:2], cam.position[2], focal, above=0.4, min_angle_deg=60.0)
        c, n, d = pat.centres, pat.normals, pat.diameters
        assert len(c) > 30 and pat.on_walls.all()
        for k in range(len(c)):
            on = [
                f
                for f in faces
                if abs(f.offset(c[k]) - 0.001) < 1e-6
                and np.allclose(n[k, :2], sheet_axes(f.normal)[1])
                and d[k] / 2 + 0.3 <= f.along(c[k]) <= f.length - d[k] / 2 - 0.3
                and 0.4 + d[k] / 2 + 0.3 <= c[k, 2] <= f.height - d[k] / 2 - 0.3
            ]
            assert len(on) == 1, (name, c[k])
        for lm in lab.landmarks:
            right, normal = sheet_axes(lm.normal)
            rel = c - np.asarray(lm.position)
            apart = (np.abs(rel[:, :2] @ right) >= lm.size[0] / 2 + d / 2 + 0.3) | (
                np.abs(rel[:, 2]) >= lm.size[1] / 2 + d / 2 + 0.3
            )
            assert np.all(apart | (np.abs(rel[:, :2] @ normal) > 0.05)), lm.id
        assert lines_clear(lab, cam.position, c).all()
        theta = np.arctan2(np.hypot(*(c[:, :2] - cam.position[:2]).T), cam.position[2] - c[:, 2])
        k = theta * focal / 7.0  # ring index: rings 7 px apart (equidistant guess)
        assert np.abs(k - np.rint(k)).max() < 0.01 and np.degrees(theta).min() >= 60.0 - 1e-9
        phi = np.arctan2(c[:, 1] - cam.position[1], c[:, 0] - cam.position[0])
        uv = focal * theta[:, None] * np.column_stack([np.cos(phi), np.sin(phi)])
        dist, _ = cKDTree(uv).query(uv, k=2)
        assert dist[:, 1].min() > 6.0  # apart in the image (rings 7 px, along a ring >= 11 px)


def test_disc_centroid_offset_is_the_area_centroid_of_the_disc_image(east):
    """For floor and wall discs far off axis, the offset equals the centroid of the disc's image drawn at 1/512 px."""
    calib, _ = east
    c = np.array([[6.8 - 5.8, 1.0, 0.37], [0.001, 2.5, 0.8], [6.8, 0.001, 1.2]])
    normals = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    d = np.array([0.3, 0.2, 0.2])
    off = cal.disc_centroid_offset(calib, c, d, normals)
    e1, e2 = cal.disc_axes(normals)
    a = np.linspace(0, 2 * np.pi, 720, endpoint=False)
    for k in range(3):
        rim = c[k] + (np.cos(a)[:, None] * e1[k] + np.sin(a)[:, None] * e2[k]) * d[k] / 2
        q = calib.project_world(rim)
        lo = np.floor(q.min(axis=0)) - 1
        scale = 512
        mask = np.zeros((int((q[:, 1].max() - lo[1] + 2) * scale), int((q[:, 0].max() - lo[0] + 2) * scale)), np.uint8)
        cv2.fillPoly(mask, [np.rint((q - lo) * scale).astype(np.int32)], 1)
        v, u = np.nonzero(mask)
        centroid = lo + (np.column_stack([u, v]).mean(axis=0)) / scale
        want = centroid - calib.project_world(c[k : k + 1])[0]
        assert np.hypot(*(off[k] - want)) < 0.001, (k, off[k], want)
    assert np.hypot(*off.T).max() > 0.01  # the offsets are not negligible here


def test_pattern_is_added_and_removed(lab_testbed):
    import pybullet as p

    client = lab_testbed.world.client
    before = p.getNumBodies(physicsClientId=client)
    pat = DotPattern(np.array([[1.0, 1.0, 0.004], [2.0, 1.0, 0.004]]), 0.1, sheet=(0.5, 0.5, 2.5, 1.5))
    with pat.placed(client, lab_testbed.world.folder) as placed:
        assert p.getNumBodies(physicsClientId=client) == before + 2 and len(placed.bodies) == 2
    assert p.getNumBodies(physicsClientId=client) == before
    with pytest.raises(ValueError, match="shape"):
        DotPattern(np.zeros((3, 2)), 0.1)


# ------------------------------------------------------------------------------------------ detection
def test_detect_dots_under_uneven_light_on_a_synthetic_image():
    """Dots drawn 8x supersampled and area-averaged, under a strong illumination gradient, with a dark
    region (no lens light) and a large dark blob and a thin line that are not dots."""
    rng = np.random.default_rng(1)
    ss, H, W = 8, 240, 320
    truth = np.column_stack([rng.uniform(30, W - 30, 40), rng.uniform(30, H - 30, 40)])
    truth = truth[np.all(np.hypot(*(truth[:, None] - truth[None]).transpose(2, 0, 1)) + 100 * np.eye(40) > 14, axis=1)]
    big = np.full((H * ss, W * ss), 255.0, np.float32)
    Y, X = np.mgrid[0 : H * ss, 0 : W * ss]
    for u, v in truth:
        # small-image pixel k covers big pixels [k ss, (k + 1) ss): u <-> (u + 0.5) ss - 0.5
        cx, cy = (u + 0.5) * ss - 0.5, (v + 0.5) * ss - 0.5
        big[(X - cx) ** 2 + (Y - cy) ** 2 <= (2.2 * ss) ** 2] = 0.0
    img = cv2.resize(big, (W, H), interpolation=cv2.INTER_AREA)
    yy, xx = np.mgrid[0:H, 0:W]
    light = 0.35 + 0.6 * xx / W + 0.1 * np.sin(yy / 40)
    img = img * light
    img[:, :8] = 2.0  # outside the lens circle
    cv2.rectangle(img, (5, 5), (25, 40), 10.0, -1)  # a big dark object (touches the dark border too)
    img = img + rng.normal(0, 1.5, img.shape)
    img = np.clip(np.rint(img), 0, 255).astype(np.uint8)
    found = cal.detect_dots_full(img)
    d = np.hypot(*(found.uv[:, None] - truth[None]).transpose(2, 0, 1))
    assert len(found.uv) == len(truth)
    # measured: max 0.014 px without noise, 0.031 px with 1.5 grey levels of noise
    assert d.min(axis=0).max() < 0.05, d.min(axis=0).max()
    with pytest.raises(ValueError, match="image"):
        cal.detect_dots(np.zeros((4, 4, 2)))


@pytest.mark.slow
def test_matching_from_the_nominal_camera_is_right(east, lab):
    """Every matched pair is the dot whose TRUE projection is nearest, and a perturbed nominal camera
    (3 cm, 0.5 deg, focal 3 % off) gives the same pairs."""
    _, run = east
    cam = lab.camera("cam_east")
    truth = true_projection(cam).project(to_camera(run.matched_world, overhead_rotation(cam), np.asarray(cam.position)))
    assert np.hypot(*(truth - run.matched_uv).T)[run.inliers].max() < 0.8
    assert len(run.matched_uv) >= 0.97 * len(run.detections)
    focal = cam.lens.focal / cam.pixel_pitch[0]
    pattern = calibration_pattern(lab, "cam_east")
    nominal = cal.nominal_calibration(
        cam.resolution, np.add(cam.position, [0.03, -0.02, 0.0]), cam.yaw + 0.009, 1.03 * focal
    )
    pairs = cal.match_dots(run.detections, pattern.centres, nominal)
    got = {(tuple(run.detections[i]), j) for i, j in pairs}
    want = {(tuple(u), tuple(w)) for u, w in zip(run.matched_uv, run.matched_world, strict=True)}
    assert {(u, tuple(pattern.centres[j])) for u, j in got} == want


@pytest.mark.slow
def test_the_stand_pairing_lines_up_a_principal_offset_a_ring_away():
    """Installation 6 of seed 2031: cam_east's principal point is 8.7 / 5.2 px off its design. On the stand
    (the camera vertical) the shift histogram's highest peak was a ring away (11.8 / -8.7 px) and paired 261
    of 935 dots, refusing the calibration; the peak that lines the dots up pairs them, and the fitted centre
    is the true principal point."""
    from vispos.studies.campaign import overhead_trials
    from vispos.studies.campaign.runner import read_scenario_text, worker_state

    source, text = read_scenario_text(None)
    state = worker_state(source, text, 2031, 6)
    calib = OverheadCalibration.from_dict(
        overhead_trials.run_setup(state, {"camera": "cam_east"}, {"workflow": "on_stand", "seed": 2031})
    )
    truth = true_projection(state.installation.truth.camera("cam_east")).principal_point
    assert np.hypot(*np.subtract(calib.center, truth)) < 1.0


@pytest.mark.slow
def test_the_pairing_follows_a_focal_length_drawn_far_from_its_design():
    """Installation 9 of seed 7919: cam_west's focal length is 5.4 % short (the tolerance is 2 %), its principal
    point 6.1 px off and its mount tilted 1.15 deg. Aligned at its design's focal length the dots 35 px from the
    centre were 1.9 px off, a shift by a ring lined up more of them, and 360 of 914 dots were paired (the
    calibration refused); the alignment now tries focal lengths too, and every dot is paired as the simulator
    sees it, the tilt fitted as it is."""
    from vispos.studies.calibration import tilt_vector
    from vispos.studies.campaign import overhead_trials
    from vispos.studies.campaign.runner import read_scenario_text, worker_state

    source, text = read_scenario_text(None)
    state = worker_state(source, text, 7919, 9)
    calib = OverheadCalibration.from_dict(
        overhead_trials.run_setup(state, {"camera": "cam_west"}, {"workflow": "in_place", "seed": 7919})
    )
    assert calib.meta["matched"] == calib.meta["detected"]
    cam = state.installation.truth.camera("cam_west")
    assert np.hypot(*np.subtract(calib.center, true_projection(cam).principal_point)) < 0.3
    assert np.degrees(np.hypot(*np.subtract(calib.tilt, tilt_vector(cam)))) < 0.05


# ------------------------------------------------------------------------------------------ the fit
@pytest.mark.slow
def test_fitted_model_agrees_with_the_true_lens_on_unseen_points(east, west, lab):
    for calib, name, edge_tol in ((west, "cam_west", 0.08), (east[0], "cam_east", 0.5)):
        err, deg = _truth_errors(calib, lab.camera(name))
        inside = np.isfinite(err)
        # the pattern lies in the LED plane and continues low on the walls: it reaches beyond the angles of the LEDs
        # beside a wall (73.5 / 68 deg; with the sheet alone 72.2 / 67.4 deg, and cam_east's LEDs beyond it were
        # masked out); measured 77.0 / 74.6 deg
        assert inside.sum() > 2500 and np.degrees(calib.theta(calib.r_max)) > (76.5 if name == "cam_west" else 74.0)
        centre = inside & (deg < 30)
        # measured: centre max 0.014 (west) / 0.065 (east) px; edge max 0.021 / 0.36 px (east: unmodelled tilt)
        assert err[centre].max() < 0.1, (name, err[centre].max())
        assert err[inside].max() < edge_tol, (name, err[inside].max())


@pytest.mark.slow
def test_vertical_camera_principal_point_and_pose_are_recovered(east_vertical):
    cam, calib = east_vertical
    pp = true_projection(cam).principal_point
    assert np.allclose(pp, (321.0, 238.5))
    assert np.hypot(*np.subtract(calib.center, pp)) < 0.2, calib.center
    assert np.hypot(*np.subtract(calib.position[:2], cam.position[:2])) < 0.003
    assert abs(np.degrees(calib.yaw - cam.yaw)) < 0.05
    assert calib.position[2] == cam.position[2]  # the height is not fitted
    assert abs(calib.focal_c - 1.0 / calib.theta_coeffs[0]) < 1e-9


@pytest.mark.slow
def test_tilted_camera_tilt_principal_point_and_pose_are_recovered(east, lab):
    """Calibrated as mounted, cam_east's 0.3 deg tilt is a parameter of the fit: recovered to a few hundredths of
    a degree, and with it the principal point (not the image of the nadir, which a vertical model would take
    for the centre), the position and the yaw."""
    calib, run = east
    cam = lab.camera("cam_east")
    v = run.validation
    assert np.hypot(*v["tilt_error_deg"]) < 0.03, v["tilt_error_deg"]
    assert np.hypot(*v["centre_minus_principal_point_px"]) < 0.2, v["centre_minus_principal_point_px"]
    # the nadir's image is focal_c tan(0.3 deg) = 0.87 px off the principal point
    assert np.hypot(*v["centre_minus_nadir_image_px"]) > 0.7
    assert np.hypot(*np.subtract(calib.position[:2], cam.position[:2])) < 0.005
    assert abs(np.degrees(calib.yaw - cam.yaw)) < 0.05
    assert calib.meta["tilt_fitted"] is True


@pytest.mark.slow
def test_correct_distort_round_trip(east):
    calib, _ = east
    rng = np.random.default_rng(3)
    r = calib.r_max * np.sqrt(rng.uniform(0, 1, 500))
    a = rng.uniform(0, 2 * np.pi, 500)
    uv = np.asarray(calib.center) + np.column_stack([r * np.cos(a), r * np.sin(a)])
    assert np.abs(calib.distort(calib.correct(uv)) - uv).max() < 1e-6
    vertical = dataclasses.replace(calib, tilt=(0.0, 0.0))  # the radial part alone
    assert np.allclose(vertical.correct(np.asarray(calib.center)), calib.center)
    near = np.add(calib.center, [[0.5, -0.3]])
    assert np.allclose(vertical.correct(near), near, atol=1e-4)  # focal_c = 1 / a1: same pixels at the centre
    # the tilted camera's corrected pixels are the vertical camera's, rotated about the optical centre
    tilt = np.asarray(calib.tilt)
    assert np.hypot(*(calib.correct(np.asarray(calib.center)) - calib.center)) > 0.5 * calib.focal_c * np.hypot(*tilt)
    # project_world is the corrected pinhole image, distorted
    pts = np.array([[6.5, 3.4, LED_HEIGHT], [7.9, 2.2, 0.0], [5.0, 2.0, 0.2]])
    uv_c = calib.correct(calib.project_world(pts))
    xy = calib.world_to_camera_floor(pts[:, :2])
    for k in range(3):
        assert np.allclose(uv_c[k], calib.from_camera_floor(xy[k], pts[k, 2]), atol=1e-6)
        assert np.allclose(calib.camera_floor_to_world(calib.to_camera_floor(uv_c[k], pts[k, 2])), pts[k, :2])


@pytest.mark.slow
def test_more_terms_do_not_help_beyond_four(east):
    """Degree study on the matched points: 2 terms are clearly worse held-out than 4; 4 and 5 agree."""
    _, run = east
    calib = cal.fit_calibration(
        run.matched_uv,
        run.matched_world,
        (640, 480),
        (6.8, 3.1, 2.95),
        np.pi / 2,
        nominal_focal_px=166.67,
        folds=3,
        degree_study=(2, 4, 5),
    )
    h = {e["terms"]: e["heldout_rms_px"] for e in calib.meta["degree_study"]}
    assert h[2] > 1.15 * h[4]
    assert abs(h[5] - h[4]) < 0.02 * h[4]


# ------------------------------------------------------------------------------------------ maps
@pytest.mark.slow
def test_primary_maps_are_finite_positive_smooth_and_valid_where_calibrated(east, west):
    for calib in (east[0], west):
        m = calib.maps
        assert m.sigma_u_fisheye.shape == (25, 33) and m.valid.shape == (25, 33)
        U, V = np.meshgrid(m.grid_u, m.grid_v)
        r = np.hypot(U - calib.center[0], V - calib.center[1])
        assert np.all(m.valid[r <= calib.r_max - 1e-6]) and not np.any(m.valid[r > calib.r_max + 1e-6])
        assert m.valid.sum() >= 200
        theta = np.degrees(calib.theta(np.minimum(r, calib.r_max)))
        g_r, _ = cal._Geometry.from_calibration(calib).gains(np.minimum(r, calib.r_max))
        for name in ("sigma_u_fisheye", "sigma_v_fisheye", "sigma_u_mount", "sigma_v_mount"):
            s = np.asarray(getattr(m, name))
            assert np.all(np.isfinite(s)) and s.min() >= cal.SIGMA_FLOOR_PX - 1e-12, name
            # largest ratio of neighbouring grid nodes (20 px apart) within 45 deg, and in the whole valid area
            # (to 74.6 / 77 deg): there the correction's radial gain dr_c/dr ~ sec^2(theta) alone grows by up to
            # 3x from one node to the next, so the fisheye maps are compared as raw-equivalent errors (divided by
            # it). Measured 1.14-1.47 within 45 deg; whole area 1.39 / 1.64 (fisheye / gain), 2.37 / 2.2 (mount)
            fisheye = "fisheye" in name
            for inside, bound, scaled in (
                (m.valid & (theta <= 45.0), 1.6, s),
                (m.valid, 2.0 if fisheye else 2.6, s / g_r if fisheye else s),
            ):
                both = inside[:, 1:] & inside[:, :-1]
                ratio_u = np.maximum(scaled[:, 1:] / scaled[:, :-1], scaled[:, :-1] / scaled[:, 1:])[both]
                both = inside[1:] & inside[:-1]
                ratio_v = np.maximum(scaled[1:] / scaled[:-1], scaled[:-1] / scaled[1:])[both]
                assert max(ratio_u.max(), ratio_v.max()) < bound, (calib.camera, name, bound)
        s = map_summary(calib)
        assert s["sigma_u_fisheye"]["edge"] > 3 * s["sigma_u_fisheye"]["centre"]  # errors grow off axis
        assert 0.03 < s["sigma_u_fisheye"]["centre"] < 0.15
        cov = calib.primary_cov(np.array([calib.center, [300.0, 200.0]]))
        assert cov.shape == (2, 2, 2) and np.all(cov[:, 0, 1] == 0) and np.all(cov[:, [0, 1], [0, 1]] > 0)


@pytest.mark.slow
def test_mount_sigma_at_the_centre_is_the_floor_displacement_of_the_tilt(east, west):
    """A tilt tau moves the nadir's floor point by h tan(tau), i.e. h tan(tau) / s corrected pixels with
    s = h / focal_c the floor scale; over tilt azimuths spread evenly the per-axis RMS is that / sqrt(2).
    cam_east's calibration has its own 0.3 deg tilt, which the tilted views replace: it sees
    sqrt(tan^2 1 + tan^2 0.3)."""
    for calib, own_tilt in ((west, 0.0), (east[0], 0.3)):
        h = calib.position[2]
        s = calib.scale(0.0)
        expected = np.hypot(h * np.tan(np.radians(1.0)), h * np.tan(np.radians(own_tilt))) / s
        m = calib.maps.sample(np.asarray(calib.center))
        total = np.hypot(m["sigma_u_mount"], m["sigma_v_mount"])
        assert abs(total / expected - 1) < 0.02, (calib.camera, total, expected)
        assert abs(m["sigma_u_mount"] / m["sigma_v_mount"] - 1) < 0.02
        assert calib.meta["mount_tilt_deg"] == 1.0 and len(calib.meta["mount_azimuths_deg"]) == AZIMUTHS


# ------------------------------------------------------------------------------------------ files
@pytest.mark.slow
def test_save_load_round_trip_and_errors(east, tmp_path):
    calib, _ = east
    path = calib.save(tmp_path / "sub" / "cam.json")
    back = OverheadCalibration.load(path)
    assert json.loads(json.dumps(back.to_dict())) == json.loads(path.read_text())
    assert back.center == calib.center and back.theta_coeffs == calib.theta_coeffs
    uv = np.array([[320.0, 240.0], [420.0, 300.0]])
    assert np.allclose(back.primary_cov(uv), calib.primary_cov(uv))
    assert np.allclose(back.correct(uv), calib.correct(uv))
    data = json.loads(path.read_text())
    data["version"] = 99
    (tmp_path / "v99.json").write_text(json.dumps(data))
    with pytest.raises(CalibrationError, match="version 99"):
        OverheadCalibration.load(tmp_path / "v99.json")
    with pytest.raises(CalibrationError, match=r"missing\.json.*vispos calibrate overhead"):
        OverheadCalibration.load(tmp_path / "missing.json")
    with pytest.raises(
        CalibrationError,
        match=r"assets/calibration/nowhere/cam_x\.json.*vispos calibrate overhead --scenario FILE "
        r"--camera cam_x --out DIR` and put DIR on VISPOS_CALIBRATION_PATH",
    ):
        default_calibration("nowhere", "cam_x")


# ------------------------------------------------------------------------------------------ CLI
@pytest.mark.slow
def test_cli_writes_the_calibration_and_both_figures(west_cli):
    rc, out, text = west_cli
    assert rc == 0
    path = calibration_path(out, "lab", "cam_west")
    assert path.is_file()
    data = json.loads(path.read_text(), parse_constant=lambda c: pytest.fail(f"non-strict JSON {c}"))
    assert data["format"] == "vispos-overhead-calibration" and data["camera"] == "cam_west"
    for key in (
        "lens_model",
        "mount_tilt_deg",
        "points",
        "fit_rms_px",
        "fit_rms_corrected_px",
        "heldout_rms_px",
        "date",
        "vispos_version",
        "scenario",
    ):
        assert key in data["meta"], key
    for fig in figure_paths(path):
        image = cv2.imread(str(fig))
        assert image is not None and image.shape[0] > 300 and image.shape[1] > 600, fig
    assert "fit RMS" in text and "held-out" in text and "r_max" in text and "C_mount" in text


def test_cli_bad_camera_is_an_error(tmp_path, capsys):
    rc = cli.main(["calibrate", "overhead", "--camera", "cam_nowhere", "--out", str(tmp_path)])
    err = capsys.readouterr().err
    assert rc == 2 and err.startswith("error:") and "cam_nowhere" in err
    rc = cli.main(["calibrate", "overhead", "--camera", "cam_west", "--azimuths", "2", "--out", str(tmp_path)])
    assert rc == 2 and "error:" in capsys.readouterr().err


# ------------------------------------------------------------------------------------------ shipped assets
@pytest.mark.slow
def test_shipped_default_calibrations_agree_with_a_fresh_fit(east, west, lab):
    """The regression test that keeps assets/calibration honest: the shipped files (8 azimuths, seed 0)
    must agree with a fresh run of today's code. Seed-to-seed scatter measured: centre 0.005 px,
    position 0.2 mm, yaw 0.0007 deg, theta(r) 0.08 px at the edge; tolerances are a few times that.
    Regenerate them with `vispos calibrate overhead --camera NAME --out assets/calibration --noise-frames 64 40`."""
    for fresh in (east[0], west):
        shipped = default_calibration(lab, fresh.camera)
        assert shipped.meta["camera_fingerprint"] == camera_fingerprint(lab, fresh.camera)
        assert shipped.image_size == fresh.image_size and len(shipped.theta_coeffs) == len(fresh.theta_coeffs)
        assert np.hypot(*np.subtract(shipped.center, fresh.center)) < 0.03
        assert np.hypot(*np.subtract(shipped.position[:2], fresh.position[:2])) < 0.0005
        assert abs(np.degrees(shipped.yaw - fresh.yaw)) < 0.005
        assert np.degrees(np.hypot(*np.subtract(shipped.tilt, fresh.tilt))) < 0.005
        assert abs(shipped.r_max - fresh.r_max) < 1.0
        r = np.linspace(0.0, min(shipped.r_max, fresh.r_max), 60)
        assert np.abs(shipped.radius(fresh.theta(r)) - r).max() < 0.15
        for name in ("sigma_u_fisheye", "sigma_v_fisheye"):
            a, b = getattr(shipped.maps, name), getattr(fresh.maps, name)
            assert np.abs(a / b - 1)[shipped.maps.valid & fresh.maps.valid].max() < 0.1, name
        m_s, m_f = shipped.maps.sample(np.asarray(shipped.center)), fresh.maps.sample(np.asarray(fresh.center))
        total = [np.hypot(m["sigma_u_mount"], m["sigma_v_mount"]) for m in (m_s, m_f)]
        assert abs(total[0] / total[1] - 1) < 0.03
        assert len(shipped.meta["mount_azimuths_deg"]) == 8 and shipped.meta["mount_tilt_deg"] == 1.0


def test_frame_noise_record_says_how_it_was_measured_or_whose_it_is(west, east_vertical, lab):
    """A calibration's own noise frames are recorded with the design they characterise; a calibration given the
    design's characterisation takes it unchanged and says so."""
    assert west.meta["frame_noise"] == {
        "source": "measured",
        "poses": FRAME_POSES,
        "pairs": FRAME_PAIRS,
        "fingerprint": frame_noise_fingerprint(lab, "cam_west"),
    }
    _, calib = east_vertical
    shipped = default_calibration(lab, "cam_east")
    assert calib.frame_noise == shipped.frame_noise
    assert calib.meta["frame_noise"]["source"] == "the camera design's characterisation"
    assert calib.meta["frame_noise"]["fingerprint"] == shipped.meta["frame_noise"]["fingerprint"]


def test_frame_noise_fingerprint_keys_the_design_not_where_the_camera_hangs(lab):
    key = frame_noise_fingerprint(lab, "cam_east")

    def with_camera(**changes):
        cams = tuple(dataclasses.replace(c, **changes) if c.name == "cam_east" else c for c in lab.cameras)
        return dataclasses.replace(lab, cameras=cams)

    east = lab.camera("cam_east")
    moved = with_camera(position=(6.5, 3.4, east.position[2]), yaw=0.3, tilt=0.01, tilt_azimuth=1.0)
    assert frame_noise_fingerprint(moved, "cam_east") == key
    sensor = dataclasses.replace(lab.overhead_sensor, centroid_offset_px=0.2)
    assert frame_noise_fingerprint(dataclasses.replace(lab, overhead_sensor=sensor, landmarks=()), "cam_east") == key
    higher = with_camera(position=(*east.position[:2], east.position[2] + 0.1))
    brighter = dataclasses.replace(lab, overhead_sensor=dataclasses.replace(lab.overhead_sensor, exposure=0.5))
    robots = (dataclasses.replace(lab.robots[0], leds=dataclasses.replace(lab.robots[0].leds, radiance=2.0)),)
    dimmer_leds = dataclasses.replace(lab, robots=robots + lab.robots[1:])
    for other in (higher, brighter, dimmer_leds, with_camera(led_supersample=4)):
        assert frame_noise_fingerprint(other, "cam_east") != key
        assert characterised_noise(other, "cam_east") is None


def test_shipped_calibrations_carry_the_designs_noise_characterisation(lab):
    for camera in ("cam_west", "cam_east"):
        found = characterised_noise(lab, camera)
        assert found is not None, camera
        noise, record = found
        assert (record["poses"], record["pairs"]) == CHARACTERISATION_FRAMES
        assert noise == default_calibration(lab, camera).frame_noise
        # poses where an LED is missed in any pair are skipped (the field's edge): most are kept
        assert noise.samples >= 0.75 * 4 * CHARACTERISATION_FRAMES[0] * CHARACTERISATION_FRAMES[1]


def test_load_or_calibrate_takes_a_matching_file_or_the_shipped_default(lab_testbed, lab, tmp_path):
    shipped = default_calibration(lab, "cam_east")
    got = load_or_calibrate(lab_testbed, "cam_east", tmp_path)  # nothing in tmp_path: the shipped one
    assert got.to_dict() == shipped.to_dict()
    mine = dataclasses.replace(shipped, meta={**shipped.meta, "note": "mine"})
    mine.save(calibration_path(tmp_path, lab, "cam_east"))
    assert load_or_calibrate(lab_testbed, "cam_east", tmp_path).meta["note"] == "mine"
    stale = dataclasses.replace(shipped, meta={**shipped.meta, "camera_fingerprint": "0" * 16, "note": "stale"})
    stale.save(calibration_path(tmp_path, lab, "cam_east"))
    assert "note" not in load_or_calibrate(lab_testbed, "cam_east", tmp_path).meta  # stale: the shipped one again
    # the stale file is where the command line writes it, and it is left as it was (not overwritten)
    assert calibration_path(tmp_path, lab, "cam_east") == tmp_path / "lab" / "cam_east.json"
    assert OverheadCalibration.load(tmp_path / "lab" / "cam_east.json").meta["note"] == "stale"
    with pytest.raises(KeyError):
        load_or_calibrate(lab_testbed, "cam_nowhere", tmp_path)


def test_radial_correlation_recovers_a_known_correlation():
    """radial_correlation on synthetic poses: four LEDs' radial errors equicorrelated at 0.2 with unequal
    scales, 8 pairs per pose, deviations from each pose's means; poses with fewer than two LEDs are skipped."""
    from vispos.studies.calibrate_frames import radial_correlation

    rng = np.random.default_rng(3)
    R = np.linalg.cholesky(0.8 * np.eye(4) + 0.2 * np.ones((4, 4)))
    poses = []
    for _ in range(300):
        e = np.array([0.01, 0.02, 0.03, 0.05])[:, None] * (R @ rng.standard_normal((4, 8)))
        poses.append(e - e.mean(axis=1, keepdims=True))
    poses.append(np.zeros((1, 8)))
    assert abs(radial_correlation(poses) - 0.2) < 0.03
    assert radial_correlation([np.zeros((1, 8))]) == 0.0


def test_offset_table_recovers_offsets_that_grow_at_the_edge():
    """offset_table on synthetic LEDs: radial offsets of 0.02 px within 150 px rising to 0.12 px at 200 px,
    tangential 0.02 px throughout; nodes of 24 samples at increasing radii with their mean squares."""
    from vispos.studies.calibrate_frames import offset_table

    rng = np.random.default_rng(4)
    r = rng.uniform(0.0, 200.0, 2400)
    sd_r = 0.02 + 0.1 * np.clip((r - 150.0) / 50.0, 0.0, 1.0)
    radii, radial, tangential = offset_table(
        r, (sd_r * rng.standard_normal(r.size)) ** 2, (0.02 * rng.standard_normal(r.size)) ** 2
    )
    assert len(radii) == 100 and np.all(np.diff(radii) > 0)
    expected = np.interp(radii, r[np.argsort(r)], sd_r[np.argsort(r)] ** 2)
    assert np.all(np.abs(np.asarray(radial) / expected - 1.0) < 1.0)  # 24 squares: ~30 % each
    assert abs(np.mean(np.asarray(radial) / expected) - 1.0) < 0.08
    assert abs(np.sqrt(np.mean(tangential)) - 0.02) < 0.002
    short = offset_table(np.array([1.0, 2.0, 3.0]), np.ones(3), -np.ones(3))  # one node; no negative mean squares
    assert short == ((2.0,), (1.0,), (0.0,))
