"""``vispos calibrate overhead --camera NAME``: calibrate an overhead fish-eye camera from rendered images
of a floor dot pattern, as the paper's cameras were calibrated (sections 2.1 and 3.2).

The procedure (:func:`calibrate_overhead`), on one :class:`sim.testbed.Testbed`:

1. The robots are parked outside the room (a clear floor), and a calibration pattern is laid out for
   the camera (:func:`calibration_pattern`: black discs on a white sheet in the LED plane, rings around the
   camera's NOMINAL nadir, clear of walls and obstacles).
2. The pattern is rendered through the camera's TRUE lens and mount (the scenario's, with its tilt and
   principal-point offset) and sensed with the scenario's overhead sensor effects (uneven illumination,
   vignetting, blur, noise; seeded).
3. :mod:`vision.overhead.calibrate` detects the dots, matches them to the pattern starting from the
   NOMINAL camera (scenario position and yaw, datasheet focal length, equidistant guess, centred
   principal point), fits the spherical-transformation model (odd polynomial theta(r), 4 terms; image
   centre; camera x, y, yaw; height fixed) and derives the C_fisheye maps from the residuals
   against the known disc centres (Fig. 5).
4. The mount is tilted by ``mount_tilt_deg`` (default 1 deg) towards ``azimuths`` equally spaced
   directions; each view is rendered, sensed, detected and corrected with the vertical calibration
   (not refitted) and compared with the truth projected by it: C_mount (Fig. 6).
5. The robots are put back. Nothing of the simulator's true lens is read by steps 3-4; the TRUE lens
   is used afterwards only to report how well the calibration agrees with it (``validation``).

Output: ``<out>/<scenario>/<camera>.json`` (the versioned :class:`OverheadCalibration`), and beside it
``<camera>_fig5_fisheye.png`` and ``<camera>_fig6_mount.png`` (sigma_u and sigma_v heat maps over the
CCD, corrected pixels). Files are written atomically. Exit codes: 0 written; 2 a bad argument, camera
or scenario (``error: ...`` on stderr).

Random streams: the untilted frame uses child 0 of ``SeedSequence(seed)``, the tilted frame k child
k + 1, so the fisheye fit does not depend on the number of azimuths.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from sim.scenario import OverheadCamera, Scenario
from uncertainty.overhead_errors import WORKFLOWS, FrameNoise
from vision.overhead import calibrate as cal
from vision.overhead.calibration import OverheadCalibration
from vispos.files import check_seed
from vispos.studies.calibrate_frames import (
    FRAME_PAIRS,
    FRAME_POSES,
    digest,
    frame_noise_fingerprint,
    measure_frame_noise,
    sensor_key,
)

if TYPE_CHECKING:  # PyBullet only once a frame is rendered
    from sim.testbed import Testbed

__all__ = [
    "DEFAULT_AZIMUTHS",
    "DEFAULT_OUT",
    "DEFAULT_TILT_DEG",
    "DEGREE_STUDY",
    "PATTERN_MAX_ANGLE_DEG",
    "PROCEDURE_VERSION",
    "WALL_MAX_HEIGHT_M",
    "WALL_MIN_ANGLE_DEG",
    "CalibrationRun",
    "calibrate_overhead",
    "calibration_path",
    "calibration_pattern",
    "camera_fingerprint",
    "figure_paths",
    "map_summary",
    "pattern_plane_height",
    "tilt_vector",
    "validate",
]


DEFAULT_OUT = "out/calibration"
DEFAULT_TILT_DEG = 1.0
DEFAULT_AZIMUTHS = 8
DEGREE_STUDY = (2, 3, 4, 5, 6)
PROCEDURE_VERSION = 6
"""Bump when the calibration procedure changes: older files then no longer match (load_or_calibrate).
2: the pattern lies in the LED plane and its rings reach :data:`PATTERN_MAX_ANGLE_DEG`.
3: the two-level error model: the fit's parameter covariance and modes, the workflow, the frame noise.
4: the frame noise's correlation of the LEDs' radial errors.
5: discs on the walls beyond :data:`WALL_MIN_ANGLE_DEG`.
6: the tilt of a camera calibrated as mounted is fitted."""
PATTERN_MAX_ANGLE_DEG = 78.0
"""The calibration pattern's rings reach this far off the nominal axis (the room's walls cut them earlier)."""
WALL_MIN_ANGLE_DEG = 65.0
"""Beyond this angle off the nominal axis the pattern's rings continue on the walls (:func:`calibration_pattern`),
where the sheet's last rings stop short of them."""
WALL_MAX_HEIGHT_M = 1.0
"""The discs on the walls stay below this height. The vertical model absorbs a tilt of the camera at the depth of
the sheet (by a fictitious shift of the camera), not at every depth: discs high on the walls pull the fit away from
the LED plane. Measured on cam_east of the default scenario (0.3 deg tilt), the calibrated projection's RMS error
at the LED plane within 30 deg of the axis: 0.057 px with the sheet alone, 0.128 px with discs up to 2.3 m from 55
deg off axis, 0.057 px with discs from 65 deg up to 1 m, which reach 74.6 deg (the sheet alone 67.4 deg)."""
PARK = np.array([-50.0, -50.0, 0.0])
"""Where the robots wait during a calibration: outside the room, beyond the cameras' far plane."""


# ------------------------------------------------------------------------------------------ paths
def calibration_path(out_dir: str | Path, scenario: Scenario | str, camera: str) -> Path:
    """``<out_dir>/<scenario name>/<camera>.json``."""
    name = scenario if isinstance(scenario, str) else scenario.name
    return Path(out_dir) / name / f"{camera}.json"


def figure_paths(json_path: Path) -> tuple[Path, Path]:
    """The Fig. 5 and Fig. 6 PNGs beside a calibration file."""
    stem = json_path.stem
    return json_path.with_name(f"{stem}_fig5_fisheye.png"), json_path.with_name(f"{stem}_fig6_mount.png")


def camera_fingerprint(scenario: Scenario, camera: str) -> str:
    """A cache key of what a calibration of ``camera`` depends on: the camera as the scenario defines
    it (a stand-in for a real camera's serial number and mount), the overhead sensor, the room, its obstacles and
    landmarks (where the pattern can lie), the pattern plane and :data:`PROCEDURE_VERSION`. A one-way hash: nothing
    of the simulated lens can be read from it. The camera's ``led_supersample`` takes no part: the robots are
    parked off the floor while the pattern is rendered; nor does the sensor's ``centroid_offset_px``, a LED
    centroid error declared for the error model at detection time."""
    cam = {k: v for k, v in dataclasses.asdict(scenario.camera(camera)).items() if k != "led_supersample"}
    key = {
        "camera": cam,
        "sensor": sensor_key(scenario),
        "room": dataclasses.asdict(scenario.room),
        "obstacles": [dataclasses.asdict(o) for o in scenario.obstacles],
        "landmarks": [dataclasses.asdict(lm) for lm in scenario.landmarks],
        "pattern_plane_m": pattern_plane_height(scenario),
        "procedure": PROCEDURE_VERSION,
    }
    return digest(key)


# ------------------------------------------------------------------------------------------ procedure
def pattern_plane_height(scenario: Scenario) -> float:
    """Height (m) of the calibration sheet: the LED plane of the scenario's (default) robot. The room's
    walls bound how far off axis a floor pattern reaches (cam_east: 68 deg at the farthest corner), while
    the LEDs, 0.37 m up, are seen at larger angles at the same floor distance (out to ~72 deg); a sheet in
    their plane is calibrated where they move, and the discs on the walls (:func:`calibration_pattern`) reach
    the angles of the LEDs beside a wall, where the sheet's discs must stop short."""
    return float(scenario.robot(None).leds.height)


def calibration_pattern(scenario: Scenario, camera: str) -> Any:
    """The calibration pattern of ``camera``: rings around the camera's NOMINAL nadir out to
    :data:`PATTERN_MAX_ANGLE_DEG`, on a sheet at :func:`pattern_plane_height`, clear of walls and obstacles
    (:func:`sim.patterns.camera_ring_pattern`), and beyond :data:`WALL_MIN_ANGLE_DEG` on the walls above the
    sheet (:func:`sim.patterns.wall_ring_layout`), which reach the angles of the LEDs beside a wall."""
    from sim.patterns import camera_ring_pattern, wall_ring_layout

    cam = scenario.camera(camera)
    focal_px = cam.lens.focal / cam.pixel_pitch[0]
    plane = pattern_plane_height(scenario)
    sheet = camera_ring_pattern(
        scenario.room.size,
        [np.asarray(o.polygon) for o in scenario.obstacles],
        cam.position[:2],
        cam.position[2],
        focal_px,
        plane_height=plane,
        max_angle_deg=PATTERN_MAX_ANGLE_DEG,
    )
    walls = wall_ring_layout(
        scenario,
        cam.position[:2],
        cam.position[2],
        focal_px,
        above=sheet.sheet_height,
        min_angle_deg=WALL_MIN_ANGLE_DEG,
        max_angle_deg=PATTERN_MAX_ANGLE_DEG,
        max_height=WALL_MAX_HEIGHT_M,
    )
    return sheet.joined(walls)


@dataclass
class CalibrationRun:
    """What a calibration produced besides the calibration itself (for figures, reports, tests)."""

    camera: str
    image: np.ndarray  # the sensed, untilted pattern frame (uint8)
    detections: np.ndarray  # all detected dot centroids (n, 2)
    matched_uv: np.ndarray  # matched detections (m, 2)
    matched_world: np.ndarray  # their pattern dots (m, 3)
    inliers: np.ndarray  # (m,) used by the fit
    centroid_offset: np.ndarray  # (m, 2) disc-centroid offsets subtracted from the detections
    pattern_dots: int
    tilted_detections: list[np.ndarray] = field(default_factory=list)
    validation: dict[str, Any] = field(default_factory=dict)
    timings_s: dict[str, float] = field(default_factory=dict)


def _sense(testbed: Testbed, fisheye: Any, seed: np.random.SeedSequence) -> np.ndarray:
    from sim.sensor import CleanFrame, apply_sensor

    layers = testbed.overhead_clean(fisheye)
    return apply_sensor(
        CleanFrame(layers.reflectance, layers.emission), testbed.scenario.overhead_sensor, np.random.default_rng(seed)
    )


def calibrate_overhead(
    testbed: Testbed,
    camera: str,
    *,
    nominal: Scenario | None = None,
    workflow: str = "in_place",
    mount_tilt_deg: float = DEFAULT_TILT_DEG,
    azimuths: int = DEFAULT_AZIMUTHS,
    seed: int | np.random.SeedSequence = 0,
    supersample: int | None = None,
    n_terms: int = cal.DEFAULT_TERMS,
    folds: int = 5,
    degree_study: Sequence[int] = DEGREE_STUDY,
    frame_poses: int = FRAME_POSES,
    frame_pairs: int = FRAME_PAIRS,
    frame_noise: tuple[FrameNoise, dict[str, Any]] | None = None,
) -> tuple[OverheadCalibration, CalibrationRun]:
    """Calibrate overhead camera ``camera`` of the testbed's world (see the module docstring).

    The testbed renders the world as built; ``nominal`` is the design the calibration starts from (where the
    camera should hang, its yaw and datasheet focal length, where the pattern is laid), by default the
    testbed's own scenario. ``workflow`` (:data:`uncertainty.overhead_errors.WORKFLOWS`): "in_place" fits the
    mounted camera; "on_stand" fits the lens with the camera vertical at a known distance (its true height)
    and, once mounted, refits x, y, yaw only, with the nominal height. Then the per-frame LED centroid noise is
    measured on ``frame_poses`` x ``frame_pairs`` LED frames (:mod:`vispos.studies.calibrate_frames`; 0 poses: none),
    or, given ``frame_noise`` (a :class:`FrameNoise` and its record, :func:`vispos.studies.calibrate_frames.
    characterised_noise`), the camera design's characterisation is taken instead; ``meta["frame_noise"]`` says
    which, with how many frames and for which design (:func:`vispos.studies.calibrate_frames.frame_noise_fingerprint`).
    ``azimuths`` = 0 skips the (paper's) mount maps; ``supersample`` overrides the camera's render
    supersampling. The testbed's robots are parked during the pattern renders and restored after.
    """
    from sim.fisheye import FisheyeCamera

    sc = testbed.scenario
    nom = sc if nominal is None else nominal
    cam = sc.camera(camera)
    ncam = nom.camera(camera)
    if workflow not in WORKFLOWS:
        raise ValueError(f"--workflow must be one of {', '.join(WORKFLOWS)}, got {workflow!r}")
    if not np.isfinite(mount_tilt_deg) or not 0.0 < mount_tilt_deg <= 10.0:
        raise ValueError(f"--mount-tilt-deg must be in (0, 10] deg, got {mount_tilt_deg}")
    if azimuths < 0 or azimuths in (1, 2):
        raise ValueError(f"--azimuths must be 0 (no mount maps) or >= 3, got {azimuths}")
    if n_terms < 1:
        raise ValueError(f"n_terms must be >= 1, got {n_terms}")
    ss = cam.supersample if supersample is None else int(supersample)
    if ss < 1:
        raise ValueError(f"supersample must be >= 1, got {ss}")
    seq = seed if isinstance(seed, np.random.SeedSequence) else np.random.SeedSequence(check_seed(int(seed)))
    streams = seq.spawn(3 + max(azimuths, 0))
    focal_px = ncam.lens.focal / ncam.pixel_pitch[0]  # the datasheet focal length, in pixels
    pattern = calibration_pattern(nom, camera)
    timings: dict[str, float] = {}
    world = testbed.world
    saved = {name: (rb.pose.copy(), rb.leds_on.copy()) for name, rb in world.robots.items()}
    t0 = time.perf_counter()
    stand_image = None
    try:
        for name in world.robots:
            world.set_robot_pose(name, PARK)
            world.set_leds(name, False)
        with pattern.placed(world.client, world.folder, f"calibration_{camera}"):
            image = _sense(testbed, testbed.fisheye(camera, supersample=ss), streams[0])
            if workflow == "on_stand":
                stand_image = _sense(
                    testbed, FisheyeCamera(cam, tilt=0.0, tilt_azimuth=0.0, supersample=ss), streams[1]
                )
            timings["render_s"] = time.perf_counter() - t0
            tilted_images = []
            az_deg = [360.0 * k / azimuths for k in range(azimuths)] if azimuths else []
            t1 = time.perf_counter()
            for k, az in enumerate(az_deg):
                fe = FisheyeCamera(cam, tilt=np.radians(mount_tilt_deg), tilt_azimuth=np.radians(az), supersample=ss)
                tilted_images.append(_sense(testbed, fe, streams[k + 3]))
                del fe  # ~50 MB of ray tables each: do not keep them
            timings["render_tilted_s"] = time.perf_counter() - t1
    finally:
        for name, (pose, leds) in saved.items():
            world.set_robot_pose(name, pose)
            world.set_leds(name, list(leds))

    t2 = time.perf_counter()
    dots = cal.detect_dots(image)
    nominal_calib = cal.nominal_calibration(
        ncam.resolution, ncam.position, ncam.yaw, focal_px, fov=ncam.lens.fov, scenario=nom.name, camera=camera
    )
    pairs = cal.match_dots(dots, pattern.centres, nominal_calib, n_terms=n_terms)
    if workflow == "in_place":  # on a stand, the mounted image is paired again below
        cal.check_pairing(len(dots), len(pairs), f"{camera} (as mounted)")
    uv, pts, diam = dots[pairs[:, 0]], pattern.centres[pairs[:, 1]], pattern.diameters[pairs[:, 1]]
    normals = pattern.normals[pairs[:, 1]]
    meta = {
        "camera_fingerprint": camera_fingerprint(nom, camera),
        "procedure_version": PROCEDURE_VERSION,
        "scenario_source": _source(nom),
        "seed": _seed_info(seq),
        "supersample": ss,
        "workflow": workflow,
        "pattern": {
            "layout": "rings around the nominal nadir, on a sheet and on the walls (sim.patterns)",
            "plane_height_m": pattern_plane_height(nom),
            "max_angle_deg": PATTERN_MAX_ANGLE_DEG,
            "dots": len(pattern.centres),
            "wall_dots": int(pattern.on_walls.sum()),
            "wall_min_angle_deg": WALL_MIN_ANGLE_DEG,
            "diameter_m": [float(pattern.diameters.min()), float(pattern.diameters.max())],
        },
        "detected": len(dots),
        "matched": len(pairs),
        "sensor_effects": "scenario overhead sensor (illumination, vignetting, blur, noise)",
    }
    fit_uv, fit_pts, fit_diam, fit_normals, fit_pos = uv, pts, diam, normals, ncam.position
    if stand_image is not None:
        # on the stand: the lens is fitted with the camera vertical at a known distance (its true height)
        stand_dots = cal.detect_dots(stand_image)
        stand_pairs = cal.match_dots(stand_dots, pattern.centres, nominal_calib, n_terms=n_terms)
        cal.check_pairing(len(stand_dots), len(stand_pairs), f"{camera} (on the stand)")
        fit_uv, fit_pts = stand_dots[stand_pairs[:, 0]], pattern.centres[stand_pairs[:, 1]]
        fit_diam, fit_normals = pattern.diameters[stand_pairs[:, 1]], pattern.normals[stand_pairs[:, 1]]
        fit_pos = (ncam.position[0], ncam.position[1], cam.position[2])
    calib, fit = cal.fit_calibration(
        fit_uv,
        fit_pts,
        ncam.resolution,
        fit_pos,
        ncam.yaw,
        nominal_focal_px=focal_px,
        initial=nominal_calib,
        n_terms=n_terms,
        dot_diameters=fit_diam,
        dot_normals=fit_normals,
        scenario=nom.name,
        camera=camera,
        folds=folds,
        degree_study=degree_study,
        meta=meta,
        return_fit=True,
        fit_tilt=stand_image is None,
    )
    if stand_image is not None:
        mounted = cal.match_dots(
            dots,
            pattern.centres,
            dataclasses.replace(calib, position=tuple(ncam.position), yaw=ncam.yaw),
            n_terms=n_terms,
        )
        cal.check_pairing(len(dots), len(mounted), f"{camera} (mounted after the stand)")
        i = mounted[:, 1]
        offset = cal.disc_centroid_offset(calib, pattern.centres[i], pattern.diameters[i], pattern.normals[i])
        calib = cal.mounted_calibration(
            calib, dots[mounted[:, 0]] - offset, pattern.centres[i], ncam.position, ncam.yaw
        )
    timings["fit_s"] = time.perf_counter() - t2
    tilted: list[np.ndarray] = []
    if azimuths:
        t3 = time.perf_counter()
        tilted = [cal.detect_dots(img) for img in tilted_images]
        calib = cal.add_mount_maps(
            calib,
            tilted,
            pattern.centres,
            mount_tilt_deg,
            az_deg,
            dot_diameters=pattern.diameters,
            dot_normals=pattern.normals,
        )
        timings["mount_s"] = time.perf_counter() - t3
    if frame_noise is not None:
        record = {**frame_noise[1], "source": "the camera design's characterisation"}
        calib = dataclasses.replace(calib, frame_noise=frame_noise[0], meta={**calib.meta, "frame_noise": record})
    elif frame_poses:
        t4 = time.perf_counter()
        noise = measure_frame_noise(
            testbed, camera, calib, np.random.default_rng(streams[2]), poses=frame_poses, pairs=frame_pairs, nominal=nom
        )
        record = {
            "source": "measured",
            "poses": frame_poses,
            "pairs": frame_pairs,
            "fingerprint": frame_noise_fingerprint(nom, camera),
        }
        calib = dataclasses.replace(calib, frame_noise=noise, meta={**calib.meta, "frame_noise": record})
        timings["frame_noise_s"] = time.perf_counter() - t4
    timings["total_s"] = time.perf_counter() - t0
    run = CalibrationRun(
        camera,
        image,
        dots,
        uv,
        pts,
        fit.inliers,
        fit.offset,
        len(pattern.centres),
        tilted,
        validate(calib, cam),
        timings,
    )
    return calib, run


def _source(sc: Scenario) -> str:
    """The scenario file, as ``embedded:assets/scenarios/lab.toml`` for the package's default."""
    from sim.scenario import default_scenario_path

    try:
        if Path(sc.source).resolve() == Path(str(default_scenario_path())).resolve():
            return "embedded:assets/scenarios/lab.toml"
    except (OSError, TypeError, ValueError):
        pass
    return sc.source


def _seed_info(seq: np.random.SeedSequence) -> Any:
    return {"entropy": str(seq.entropy), "spawn_key": list(seq.spawn_key)}


def validate(calib: OverheadCalibration, cam: OverheadCamera) -> dict[str, Any]:
    """How the calibration agrees with the simulator's TRUE lens and mount (ground truth, for reports and
    tests only): |calibrated - true| projection of random points at the LED plane height (0.37 m)
    per band of angle off the axis (within the calibrated radius), and the recovered centre, position,
    yaw and tilt against the true principal point, the image of the nadir, the position, yaw and tilt."""
    from sim.fisheye import true_projection
    from sim.frames import overhead_rotation
    from sim.groundtruth import to_camera

    proj = true_projection(cam)
    R, t = overhead_rotation(cam), np.asarray(cam.position, dtype=float)
    rng = np.random.default_rng(12345)
    n = 6000
    theta = np.radians(rng.uniform(0.0, 80.0, n))
    phi = rng.uniform(0.0, 2 * np.pi, n)
    z = 0.37
    rho = (t[2] - z) * np.tan(theta)
    P = np.column_stack([t[0] + rho * np.cos(phi), t[1] + rho * np.sin(phi), np.full(n, z)])
    truth = proj.project(to_camera(P, R, t))
    est = calib.project_world(P)
    err = np.hypot(*(est - truth).T)
    deg = np.degrees(theta)
    bands = []
    for lo, hi in ((0, 30), (30, 50), (50, 60), (60, 70), (70, 80)):
        b = (deg >= lo) & (deg < hi) & np.isfinite(err)
        if b.sum() >= 10:
            bands.append(
                {
                    "deg": [lo, hi],
                    "points": int(b.sum()),
                    "max_px": float(err[b].max()),
                    "rms_px": float(np.sqrt(np.mean(err[b] ** 2))),
                }
            )
    nadir = proj.project(to_camera(np.array([[t[0], t[1], 0.0]]), R, t))[0]
    return {
        "note": "against the simulator's true lens (not used by the calibration)",
        "bands": bands,
        "true_principal_point_px": [float(v) for v in proj.principal_point],
        "centre_minus_principal_point_px": [
            float(c - q) for c, q in zip(calib.center, proj.principal_point, strict=True)
        ],
        "nadir_image_px": [float(v) for v in nadir],
        "centre_minus_nadir_image_px": [float(c - q) for c, q in zip(calib.center, nadir, strict=True)],
        "position_error_mm": [1e3 * (c - q) for c, q in zip(calib.position[:2], cam.position[:2], strict=True)],
        "yaw_error_deg": float(np.degrees(np.angle(np.exp(1j * (calib.yaw - cam.yaw))))),
        "true_tilt_deg": float(np.degrees(cam.tilt)),
        "tilt_error_deg": [float(np.degrees(e)) for e in np.subtract(calib.tilt, tilt_vector(cam))],
    }


def tilt_vector(cam: OverheadCamera) -> tuple[float, float]:
    """The rotation vector (rad, about world x and y; :func:`uncertainty.overhead.tilt_rotation`) of a camera
    whose optical axis leans by ``cam.tilt`` towards the floor direction ``cam.tilt_azimuth``: leaning towards
    +x is a rotation about -y, towards +y one about +x."""
    return (cam.tilt * math.sin(cam.tilt_azimuth), -cam.tilt * math.cos(cam.tilt_azimuth))


# ------------------------------------------------------------------------------------------ summaries
def map_summary(calib: OverheadCalibration) -> dict[str, Any]:
    """Ranges of the four maps over the valid grid nodes, and their values at the image centre and at
    the edge of the calibrated area (mean over 8 directions at 0.97 x the calibrated radius)."""
    m = calib.maps
    out: dict[str, Any] = {}
    ang = np.arange(8) * np.pi / 4
    r_edge = 0.97 * calib.r_max
    edge = np.asarray(calib.center) + r_edge * np.column_stack([np.cos(ang), np.sin(ang)])
    centre = m.sample(np.asarray(calib.center))
    at_edge = m.sample(edge)
    for name in ("sigma_u_fisheye", "sigma_v_fisheye", "sigma_u_mount", "sigma_v_mount"):
        v = np.asarray(getattr(m, name))[m.valid]
        out[name] = {
            "min": float(v.min()),
            "max": float(v.max()),
            "centre": float(centre[name]),
            "edge": float(np.mean(at_edge[name])),
        }
    out["edge_radius_px"] = float(r_edge)
    out["edge_angle_deg"] = float(np.degrees(calib.theta(r_edge)))
    return out
