"""The per-frame LED centroid noise of an overhead camera, measured on calibration frames (the frame level of
the two-level error model, :class:`uncertainty.overhead_errors.FrameNoise`; ``docs/error-model.md``).

A camera's calibration renders its robot's LEDs at ``poses`` poses spread over the calibrated field (stratified
by the angle off the optical axis, from the axis to the field's edge), ``pairs`` sensed on/off pairs at each
(fresh sensor noise and illumination every pair), and runs the LED pipeline (:func:`vision.overhead.leds.
locate_robot`) with the fresh calibration. Each LED's centroid (raw pixels) scatters about its mean over the
pairs; the scatter is split into its radial and tangential components about the image centre, and their mean
squares (unbiased, ``N - 1``) are fitted as smooth functions of the radius
(:func:`vision.overhead.calibrate.fit_radial_variances`, the basis of the primary maps), and the LEDs' radial
errors' correlation within a pair is pooled over the poses (:func:`radial_correlation`). Each LED's mean over
the pairs is also off the calibrated projection of its centre (the robot stands at a known pose, as on a
bench) by an offset that stays while the robot stands (the blob's sub-pixel phase, its rendering): the radial
and tangential squares of those offsets, less the mean's own noise, are tabulated by radius
(:func:`offset_table`: they grow too steeply at the field's edge for the noise's polynomial), the systematic
centroid term of a fix. What the blobs look
like where they are -- smaller and dimmer off axis, squashed radially by the lens -- is in the data; nothing is
assumed about the noise.

Characterised once, shared by the installations. The frame noise belongs to the camera design -- sensor,
lens, exposure, the robot's LEDs -- not to how one camera of that design hangs: a built room's tolerances
(a few centimetres of height, a fraction of a degree of tilt, a percent of focal length) change the blobs by
about a percent. A lab characterises it once on many frames, as a camera's noise is characterised on a bench,
and calibrates each installation's geometry in place. The few frames a geometric calibration can afford do
not pin the noise down: fitted on 24 poses x 8 pairs the radial model was 15-25 % off by band of radius
(cam_west: 2.1e-4 px^2 predicted within 60 px of the centre where 1.6-1.8e-4 were measured, 1.9-2.1e-4 at
80-120 px where 2.3-2.5e-4 were), and a group of 50 fixes tolerates about +-20 % (``docs/error-model.md``).
:func:`frame_noise_fingerprint` keys a characterisation to the design it was made for, and
:func:`characterised_noise` gives the shipped one where it matches (the validation campaigns' installations
take it; ``vispos calibrate overhead --noise-frames POSES PAIRS`` makes one).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from typing import Any

import numpy as np

from sim.placement import footprint, off_axis_angle, sample_free_poses
from sim.scenario import Scenario
from sim.testbed import Testbed
from uncertainty.overhead import led_world
from uncertainty.overhead_errors import FrameNoise
from vision.overhead.calibrate import MAP_POWERS, fit_radial_variances
from vision.overhead.calibration import CalibrationError, OverheadCalibration, default_calibration
from vispos.studies.overhead_eval import observe_pair

__all__ = [
    "CHARACTERISATION_FRAMES",
    "FRAME_PAIRS",
    "FRAME_POSES",
    "characterised_noise",
    "digest",
    "frame_noise_fingerprint",
    "frame_poses",
    "measure_frame_noise",
    "offset_table",
    "radial_correlation",
    "sensor_key",
]

FRAME_POSES = 24
FRAME_PAIRS = 8
"""A geometric calibration's own noise frames: poses x pairs."""
CHARACTERISATION_FRAMES = (64, 40)
"""Poses x pairs of a camera design's noise characterisation (the shipped calibrations': ~13 times a geometric
calibration's frames)."""
OFFSET_SAMPLES_PER_NODE = 24
"""LED samples per node of the offsets' table (the mean of 24 squares has a relative error of ~30 %)."""
FRAME_NOISE_VERSION = 2
"""Bump when the measurement of the frame noise changes: older characterisations then no longer match.
2: the LEDs' fixed centroid offsets are measured with the noise."""


def sensor_key(scenario: Scenario) -> dict[str, Any]:
    """The overhead sensor as a calibration depends on it: every effect but the declared ``centroid_offset_px``,
    a LED centroid error of the error model at detection time."""
    return {k: v for k, v in dataclasses.asdict(scenario.overhead_sensor).items() if k != "centroid_offset_px"}


def digest(key: dict[str, Any]) -> str:
    """A one-way 16-hex-digit key of a JSON-ready ``key`` (sorted; other values as ``str``)."""
    return hashlib.sha256(json.dumps(key, sort_keys=True, default=str).encode()).hexdigest()[:16]


def frame_noise_fingerprint(scenario: Scenario, camera: str) -> str:
    """A key of what the frame noise of ``camera`` depends on: the camera's lens, image, rendering and height
    above the floor, the overhead sensor (not its declared ``centroid_offset_px``, a systematic term), the robot's
    LEDs and :data:`FRAME_NOISE_VERSION`. Not where over the floor the camera hangs, how it is turned or tilted,
    nor the room (module docstring): the noise is a function of the LED's raw radius in the image."""
    spec = scenario.camera(camera)
    geometry = {"position", "yaw", "tilt", "tilt_azimuth"}
    key = {
        "camera": {k: v for k, v in dataclasses.asdict(spec).items() if k not in geometry},
        "height_m": spec.position[2],
        "sensor": sensor_key(scenario),
        "leds": dataclasses.asdict(scenario.robot(None).leds),
        "version": FRAME_NOISE_VERSION,
    }
    return digest(key)


def characterised_noise(scenario: Scenario, camera: str) -> tuple[FrameNoise, dict[str, Any]] | None:
    """The shipped calibration's frame noise of ``camera`` and its record (``meta["frame_noise"]``) when it
    characterises this design (:func:`frame_noise_fingerprint`), else None."""
    try:
        shipped = default_calibration(scenario, camera)
    except CalibrationError:
        return None
    record = shipped.meta.get("frame_noise") or {}
    if shipped.frame_noise is None or record.get("fingerprint") != frame_noise_fingerprint(scenario, camera):
        return None
    return shipped.frame_noise, dict(record)


def frame_poses(
    testbed: Testbed, camera: str, calib: OverheadCalibration, n: int, rng: np.random.Generator
) -> np.ndarray:
    """``n`` free poses of the scenario's robot under ``camera`` whose centres' angles off the axis are spread
    evenly over [0, the calibrated field's edge] (the k-th of n equal quantiles of 20 n random candidates)."""
    sc = testbed.scenario
    robot = sc.robot()
    cam = sc.camera(camera)
    edge = float(calib.theta(np.array(calib.r_max)))
    others = [footprint(r, np.asarray(r.start)) for r in sc.robots if r.name != robot.name]
    cand = sample_free_poses(sc, robot, 20 * n, rng, camera=cam, max_off_axis=edge, others=others)
    angle = off_axis_angle(cam, cand[:, :2], robot.leds.height)
    order = np.argsort(angle)
    return cand[order[((np.arange(n) + 0.5) * len(cand) / n).astype(int)]]


def measure_frame_noise(
    testbed: Testbed,
    camera: str,
    calib: OverheadCalibration,
    rng: np.random.Generator,
    *,
    poses: int = FRAME_POSES,
    pairs: int = FRAME_PAIRS,
    nominal: Scenario | None = None,
) -> FrameNoise:
    """The :class:`FrameNoise` of ``camera`` with the calibration ``calib`` (module docstring). The pipeline is
    told the robot's LED layout of the ``nominal`` design (default: the testbed's scenario), as it would be in
    use; the robot's pose is restored afterwards; a pose where the pipeline misses an LED in any pair is
    skipped."""
    if poses < 3 or pairs < 3:
        raise ValueError(f"frame noise needs at least 3 poses and 3 pairs each, got {poses} x {pairs}")
    robot = (testbed.scenario if nominal is None else nominal).robot()
    saved = testbed.world.robots[robot.name].pose.copy()
    fisheye = testbed.fisheye(camera)
    radii, qr2, qt2, or2, ot2 = [], [], [], [], []
    radial: list[np.ndarray] = []  # per pose: (LEDs found in every pair, pairs) radial deviations
    layout = np.asarray(robot.leds.positions(), dtype=float)
    try:
        for pose in frame_poses(testbed, camera, calib, poses, rng):
            expected = calib.project_world(led_world(np.asarray(pose, dtype=float)[None], layout)[0])
            centres = []
            for _ in range(pairs):
                res = observe_pair(testbed, fisheye, calib, robot, pose, rng).result
                centres.append(list(res.centres_px) if res.ok else [None] * 4)
            pose_radial = []
            for i in range(4):
                c = [row[i] for row in centres]
                if any(v is None for v in c):
                    continue
                c = np.asarray(c, dtype=float)
                mean = c.mean(axis=0)
                d = c - mean
                rad = mean - np.asarray(calib.center)
                r = float(np.hypot(*rad))
                n_r = rad / r if r > 1e-9 else np.array([1.0, 0.0])
                e_r = d @ n_r
                e_t = d @ np.array([-n_r[1], n_r[0]])
                radii.append(r)
                qr2.append(float(e_r @ e_r) / (pairs - 1))
                qt2.append(float(e_t @ e_t) / (pairs - 1))
                pose_radial.append(e_r)
                # the mean's offset from the LED centre's calibrated projection, less its own noise (p / N)
                offset = mean - expected[i]
                or2.append(float(offset @ n_r) ** 2 - qr2[-1] / pairs)
                ot2.append(float(offset @ np.array([-n_r[1], n_r[0]])) ** 2 - qt2[-1] / pairs)
            radial.append(np.asarray(pose_radial))
    finally:
        testbed.place(robot.name, saved)
    if len(radii) < 8:
        raise ValueError(
            f"camera {camera!r}: only {len(radii)} LEDs were found in every frame pair; cannot measure the frame noise"
        )
    coef = fit_radial_variances(np.asarray(radii), np.asarray(qr2), np.asarray(qt2))
    offsets = offset_table(np.asarray(radii), np.asarray(or2), np.asarray(ot2))
    return FrameNoise(
        tuple(float(v) for v in coef),
        float(max(radii)),
        tuple(MAP_POWERS),
        samples=len(radii) * pairs,
        radial_correlation=radial_correlation(radial),
        offset_radii_px=offsets[0],
        offset_radial_px2=offsets[1],
        offset_tangential_px2=offsets[2],
    )


def offset_table(
    r: np.ndarray, or2: np.ndarray, ot2: np.ndarray, per_node: int | None = None
) -> tuple[tuple[float, ...], tuple[float, ...], tuple[float, ...]]:
    """The LEDs' fixed centroid offsets tabulated by radius (``FrameNoise.offset_radii_px`` ...): the samples
    (raw radius ``r``, radial and tangential squares less the mean's noise) sorted by radius and cut into runs of
    ``per_node`` (default :data:`OFFSET_SAMPLES_PER_NODE`; the last run takes the remainder); each run gives a
    node at its median radius with its mean squares (at least 0). The field's edge, where the offsets grow
    fastest, has as many nodes as its share of the samples."""
    n = OFFSET_SAMPLES_PER_NODE if per_node is None else per_node
    order = np.argsort(r)
    runs = [order[k : k + n] for k in range(0, len(order), n)]
    if len(runs) > 1 and len(runs[-1]) < n:
        last = runs.pop()
        runs[-1] = np.concatenate([runs[-1], last])
    nodes = [(float(np.median(r[i])), max(float(np.mean(or2[i])), 0.0), max(float(np.mean(ot2[i])), 0.0)) for i in runs]
    radii, radial, tangential = (tuple(v) for v in zip(*nodes, strict=True))
    return radii, radial, tangential


def radial_correlation(radial: list[np.ndarray]) -> float:
    """The correlation of two LEDs' radial centroid errors in one frame pair, pooled over poses: at each pose the
    deviations from the LEDs' means (``(LEDs, pairs)``), each LED scaled by its own standard deviation, give
    the pairs' products ``z_i z_j / (N - 1)``; their mean over every LED pair of every pose, clipped to the range
    an equicorrelation of four LEDs allows ([-1/3, 0.95]); 0 when no pose has two LEDs."""
    products = []
    for e in radial:
        if e.shape[0] < 2:
            continue
        sd = np.sqrt(np.sum(e * e, axis=1) / (e.shape[1] - 1))
        z = e / np.maximum(sd, 1e-12)[:, None]
        C = z @ z.T / (e.shape[1] - 1)
        products.extend(C[np.triu_indices(e.shape[0], 1)])
    return float(np.clip(np.mean(products), -1.0 / 3.0, 0.95)) if products else 0.0
