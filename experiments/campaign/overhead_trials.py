"""Overhead-camera campaign trials: pose design and one trial of the LED pipeline (issue 5, paper 2.1, 3.2).

Pose design. The M poses are split over the scenario's cameras (the first cameras get one more when M is not
a multiple). For a camera with m poses, the angle of the robot centre (at LED height) off the camera's
vertical (:func:`experiments.placement.off_axis_angle`) is stratified: pose k lies in the k-th of m equal bands
of [0, edge], edge = the angle the calibrated field reaches (``calib.theta(calib.r_max)``, 72.2 deg for the
lab cameras), drawn with :func:`experiments.placement.sample_free_poses` (uniform position and random heading,
free, clear of the other robots at their start poses) until it falls in the band and the model predicts a fix
there (at least 3 LEDs in the calibrated field).

One trial (:func:`run_trial`), all randomness from the trial's generator: the true pose = nominal + uniform
jitter of +-2 mm (x, y) and +-0.2 deg (heading) (:data:`JITTER`; a floor pixel is ~15 mm at the image centre,
and 0.2 deg moves an LED by 1.5 mm); then :func:`experiments.overhead_eval.observe_pair`: the prior (truth +
N(0, 5 cm, 5 cm, 10 deg)), the region of interest it predicts, the sensed LEDs on/off pair (fresh noise and
illumination) and :func:`vision.overhead.leds.locate_robot` with the camera's shipped calibration
(``assets/calibration/<scenario>/<camera>.json``, as ``vispos reproduce`` loads it). ``pred_cov`` is
:func:`uncertainty.overhead.predict_covariance` at the TRUE pose with that calibration and the LEDs the ground
truth shows in the rendered region. Features: the 4 LED centres in layout order (raw whole-image pixels):
measured = the pipeline's matched cluster centres, true = the true-lens projections of the visible LEDs.
``flags.wrong_id`` = a wrong pattern: a matched cluster farther than :data:`WRONG_PATTERN_PX` from every true
LED projection of the robot (a cluster of another robot, or noise, was taken for an LED).

Random mount tilt: the scenario format declares a fixed tilt per camera (``tilt_deg``, ``tilt_azimuth_deg``)
and nothing random, so the trials use the declared mount.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from experiments.campaign.runner import WorkerState, jitter_pose, trial_rng
from experiments.campaign.store import make_record
from experiments.overhead_eval import observe_pair
from experiments.placement import footprint, off_axis_angle, sample_free_poses
from sim.scenario.model import OverheadCamera, Robot, Scenario
from uncertainty.overhead import predict_covariance
from vision.overhead.calibration import OverheadCalibration, default_calibration

__all__ = ["DEFAULT_CHUNK", "JITTER", "SENSOR", "WRONG_PATTERN_PX", "design_poses", "field_edge_deg",
           "parameters", "run_trial"]

SENSOR = "overhead"
DEFAULT_CHUNK = 40          # ~40 ms a trial here: tasks of ~1.5 s
JITTER = {"xy_m": 0.002, "theta_rad": math.radians(0.2)}
WRONG_PATTERN_PX = 5.0
MAX_DRAWS = 5000


def field_edge_deg(calib: OverheadCalibration) -> float:
    """Angle (deg) off the optical axis at the edge of the calibrated field (radius ``r_max``)."""
    return float(np.degrees(calib.theta(np.array(calib.r_max))))


def _others(scenario: Scenario, robot: Robot) -> list[np.ndarray]:
    return [footprint(r, np.asarray(r.start)) for r in scenario.robots if r.name != robot.name]


def _pose_in_band(scenario: Scenario, robot: Robot, cam: OverheadCamera, calib: OverheadCalibration,
                  band_deg: tuple[float, float], rng: np.random.Generator, others: list[np.ndarray]) -> np.ndarray:
    lo, hi = band_deg
    for _ in range(MAX_DRAWS):
        pose = sample_free_poses(scenario, robot, 1, rng, camera=cam, max_off_axis=math.radians(hi),
                                 others=others)[0]
        angle = float(np.degrees(off_axis_angle(cam, pose[:2], robot.leds.height)))
        if angle >= lo and bool(predict_covariance(calib, pose[None], robot.leds).valid[0]):
            return pose
    raise ValueError(f"scenario {scenario.name!r}, camera {cam.name!r}: no free pose {lo:.1f}-{hi:.1f} deg off "
                     f"the axis where the model predicts a fix, after {MAX_DRAWS} draws")


def design_poses(scenario: Scenario, n: int, rng: np.random.Generator) -> list[dict[str, Any]]:
    """The ``n`` nominal poses (module docstring): ``{"pose", "nominal", "aid" (camera), "off_axis_deg"}``."""
    robot = scenario.robot()
    others = _others(scenario, robot)
    cams = scenario.cameras
    counts = [n // len(cams) + (1 if i < n % len(cams) else 0) for i in range(len(cams))]
    entries: list[dict[str, Any]] = []
    for cam, m in zip(cams, counts, strict=True):
        calib = default_calibration(scenario.name, cam.name)
        edges = np.linspace(0.0, field_edge_deg(calib), m + 1)
        for k in range(m):
            pose = _pose_in_band(scenario, robot, cam, calib, (float(edges[k]), float(edges[k + 1])), rng, others)
            angle = float(np.degrees(off_axis_angle(cam, pose[:2], robot.leds.height)))
            entries.append({"pose": len(entries), "nominal": [float(v) for v in pose], "aid": cam.name,
                            "off_axis_deg": angle})
    return entries


def parameters(scenario: Scenario) -> dict[str, Any]:
    """Manifest entries of the model: the calibration file of each camera and the field edge."""
    out = {}
    for cam in scenario.cameras:
        calib = default_calibration(scenario.name, cam.name)
        out[cam.name] = {"calibration": f"assets/calibration/{scenario.name}/{cam.name}.json",
                         "field_edge_deg": field_edge_deg(calib)}
    return {"primary": {"model": "calibration primary maps (eq. 18-19), nominal scale 1", "cameras": out}}


def _measured_centres(result: Any) -> list[list[float] | None]:
    """The matched cluster centre of each LED (layout order), None where no cluster was matched."""
    centres = result.diagnostics.get("centres_raw") or []
    clusters = result.diagnostics.get("led_clusters") or {}
    return [centres[clusters[str(i)]] if str(i) in clusters else None for i in range(4)]


def _wrong_pattern(measured: list[list[float] | None], projections: np.ndarray) -> bool:
    finite = projections[np.all(np.isfinite(projections), axis=1)]
    for uv in measured:
        if uv is not None and (len(finite) == 0 or
                               np.min(np.linalg.norm(finite - np.asarray(uv), axis=1)) > WRONG_PATTERN_PX):
            return True
    return False


def run_trial(state: WorkerState, entry: dict[str, Any], trial: int, seed: int) -> dict[str, Any]:
    """The record of trial ``trial`` at the nominal pose ``entry`` (module docstring)."""
    scenario, testbed = state.scenario, state.testbed
    robot = scenario.robot()
    camera = str(entry["aid"])
    calib = state.cached(f"calibration/{camera}", lambda: default_calibration(scenario.name, camera))
    rng = trial_rng(seed, entry["pose"], trial)
    truth = jitter_pose(entry["nominal"], rng, JITTER["xy_m"], JITTER["theta_rad"])
    obs = observe_pair(testbed, testbed.fisheye(camera), calib, robot, truth, rng)
    leds = sorted((led for led in obs.pair.leds if led.robot == robot.name), key=lambda led: led.index)
    visible = np.array([led.visible for led in leds])
    pred = predict_covariance(calib, truth[None], robot.leds, visible[None])
    projections = np.array([[led.u, led.v] for led in leds], dtype=float)
    measured = _measured_centres(obs.result)
    return make_record(
        pose=entry["pose"], trial=trial, seed=seed, sensor=SENSOR, aid=camera, truth=truth,
        estimate=obs.result.pose if obs.result.ok else None, reason=obs.result.reason,
        cov=obs.result.cov if obs.result.ok else None, pred_cov=pred.cov[0] if pred.valid[0] else None,
        measured=measured, true=[uv if ok else None for uv, ok in zip(projections, visible, strict=True)],
        wrong_id=_wrong_pattern(measured, projections))
