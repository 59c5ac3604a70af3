"""Overhead-camera campaign trials: pose design, the installations' calibrations and one trial of the LED
pipeline (paper 2.1, 3.2; ``docs/error-model.md``).

Pose design. The M poses are split over the scenario's cameras (the first cameras get one more when M is not
a multiple). For a camera with m poses, the angle of the robot centre (at LED height) off the camera's
vertical (:func:`sim.placement.off_axis_angle`) is stratified: pose k lies in the k-th of m equal bands
of [0, reach], drawn with :func:`sim.placement.sample_free_poses` (uniform position and random heading, free,
clear of the other robots at their start poses) until it falls in the band and the model predicts a fix there
(at least 3 LEDs in the calibrated field and in sight of the camera, :func:`sim.occlusion.led_visibility`).
The reach is the 99th percentile of the angles of :data:`REACH_DRAWS` such poses within the calibrated field
(``calib.theta(calib.r_max)`` of the shipped calibration, 77.0 / 74.6 deg for the lab cameras, beyond where
the room lets a robot stand: 73.4-73.6 / 67.9-68.0 deg over four seeds).

Setup. In each installation every camera is calibrated by :func:`vispos.studies.calibration.calibrate_overhead`
in the installation's true world, starting from the nominal design, with the campaign's workflow (in place or
on a stand); its per-frame noise is the camera design's characterisation when the shipped calibration has one
for this design (:func:`vispos.studies.calibrate_frames.characterised_noise`), else measured on the installation's
own frames (in the nominal world, the shipped calibration when it is this procedure's and workflow's); the
paper's mount maps are not made (the paper's model is taken from the shipped calibration,
:func:`vision.overhead.calibration.default_calibration`). The calibration's seed is
``SeedSequence(seed, spawn_key=(k, crc32(camera), 1))``.

One trial (:func:`run_trial`), all randomness from the trial's generator: the robot stands at the nominal pose
(no jitter, :data:`JITTER`: a LED blob's centroid has a sub-pixel phase error that stays put while the robot
stands still and is new when it moves by a millimetre, so it belongs to the systematic level, not to the
frame-to-frame scatter; moving the robot within +-2 mm between trials added ~0.75x the per-frame variance,
docs/error-model.md); then :func:`vispos.studies.overhead_eval.
observe_pair`: the prior (truth + N(0, 5 cm, 5 cm, 10 deg)), the region of interest it predicts, the sensed LEDs
on/off pair (fresh noise and illumination) and :func:`vision.overhead.leds.locate_robot` with the
installation's calibration, the NOMINAL LED layout and the scenario's systematic standard deviations
(:func:`sim.systematics.overhead_systematics`): ``cov``, ``cov_frame``, ``cov_sys`` as reported. At the TRUE
pose, with the LEDs the ground truth shows: ``pred_frame`` / ``pred_sys``, the two-level model
(:func:`uncertainty.overhead_errors.predict_fix`), and ``pred_cov``, the paper's (eq. 18-23 with the shipped
primary maps). Features: the 4 LED centres in layout order (raw whole-image pixels): measured = the pipeline's
matched cluster centres, true = the true-lens projections of the visible LEDs. ``flags.wrong_id`` = a wrong
pattern: a matched cluster farther than :data:`WRONG_PATTERN_PX` from every true LED projection of the robot.
"""

from __future__ import annotations

import math
import zlib
from typing import Any

import numpy as np

from sim.occlusion import led_visibility
from sim.placement import footprint, off_axis_angle, sample_free_poses
from sim.scenario.model import OverheadCamera, Robot, Scenario
from sim.systematics import overhead_systematics
from uncertainty.overhead import predict_covariance
from uncertainty.overhead_errors import predict_fix
from vision.overhead.calibration import CalibrationError, OverheadCalibration, default_calibration
from vispos.studies.campaign.record import TrialRecord
from vispos.studies.campaign.runner import WorkerState, jitter_pose, trial_rng
from vispos.studies.overhead_eval import observe_pair

__all__ = [
    "DEFAULT_CHUNK",
    "JITTER",
    "SENSOR",
    "TOLERANCE_TABLES",
    "WRONG_PATTERN_PX",
    "design_poses",
    "field_edge_deg",
    "parameters",
    "run_setup",
    "run_trial",
    "setup_context",
    "setup_tasks",
    "trial_context",
]

SENSOR = "overhead"
TOLERANCE_TABLES = ("cameras", "lens", "leds")
"""The ``[tolerances]`` tables whose build errors act on an overhead fix (``vispos.studies.campaign.draws``)."""
DEFAULT_CHUNK = 40  # ~40 ms a trial here: tasks of ~1.5 s
JITTER = {"xy_m": 0.0, "theta_rad": 0.0}
"""No jitter: an overhead trial's robot stands at the nominal pose (module docstring)."""
WRONG_PATTERN_PX = 5.0
MAX_DRAWS = 5000
REACH_DRAWS = 4000


def field_edge_deg(calib: OverheadCalibration) -> float:
    """Angle (deg) off the optical axis at the edge of the calibrated field (radius ``r_max``)."""
    return float(np.degrees(calib.theta(np.array(calib.r_max))))


def _others(scenario: Scenario, robot: Robot) -> list[np.ndarray]:
    return [footprint(r, np.asarray(r.start)) for r in scenario.robots if r.name != robot.name]


def _fixable(
    scenario: Scenario, robot: Robot, cam: OverheadCamera, calib: OverheadCalibration, poses: np.ndarray
) -> np.ndarray:
    """(n,) bool: the model predicts a fix at ``poses`` (at least 3 LEDs in the calibrated field and in sight)."""
    visible = led_visibility(scenario, cam.position, poses, robot.leds)
    return np.asarray(predict_covariance(calib, poses, robot.leds, visible).valid, dtype=bool)


def _reach_deg(
    scenario: Scenario,
    robot: Robot,
    cam: OverheadCamera,
    calib: OverheadCalibration,
    rng: np.random.Generator,
    others: list[np.ndarray],
) -> float:
    """The 99th percentile of the angles off the axis of :data:`REACH_DRAWS` free poses within the calibrated
    field where the model predicts a fix (module docstring)."""
    edge = math.radians(field_edge_deg(calib))
    poses = sample_free_poses(scenario, robot, REACH_DRAWS, rng, camera=cam, max_off_axis=edge, others=others)
    angle = np.degrees(off_axis_angle(cam, poses[:, :2], robot.leds.height))
    return float(np.percentile(angle[_fixable(scenario, robot, cam, calib, poses)], 99.0))


def _pose_in_band(
    scenario: Scenario,
    robot: Robot,
    cam: OverheadCamera,
    calib: OverheadCalibration,
    band_deg: tuple[float, float],
    rng: np.random.Generator,
    others: list[np.ndarray],
) -> np.ndarray:
    lo, hi = band_deg
    for _ in range(MAX_DRAWS):
        pose = sample_free_poses(scenario, robot, 1, rng, camera=cam, max_off_axis=math.radians(hi), others=others)[0]
        angle = float(np.degrees(off_axis_angle(cam, pose[:2], robot.leds.height)))
        if angle >= lo and bool(_fixable(scenario, robot, cam, calib, pose[None])[0]):
            return pose
    raise ValueError(
        f"scenario {scenario.name!r}, camera {cam.name!r}: no free pose {lo:.1f}-{hi:.1f} deg off "
        f"the axis where the model predicts a fix, after {MAX_DRAWS} draws"
    )


def design_poses(scenario: Scenario, n: int, rng: np.random.Generator) -> list[dict[str, Any]]:
    """The ``n`` nominal poses (module docstring): ``{"pose", "nominal", "aid" (camera), "off_axis_deg"}``."""
    robot = scenario.robot()
    others = _others(scenario, robot)
    cams = scenario.cameras
    counts = [n // len(cams) + (1 if i < n % len(cams) else 0) for i in range(len(cams))]
    entries: list[dict[str, Any]] = []
    for cam, m in zip(cams, counts, strict=True):
        calib = default_calibration(scenario.name, cam.name)
        edges = np.linspace(0.0, _reach_deg(scenario, robot, cam, calib, rng, others), m + 1)
        for k in range(m):
            pose = _pose_in_band(scenario, robot, cam, calib, (float(edges[k]), float(edges[k + 1])), rng, others)
            angle = float(np.degrees(off_axis_angle(cam, pose[:2], robot.leds.height)))
            entries.append(
                {"pose": len(entries), "nominal": [float(v) for v in pose], "aid": cam.name, "off_axis_deg": angle}
            )
    return entries


def parameters(scenario: Scenario, spec: Any) -> dict[str, Any]:
    """Manifest entries of the models: the paper's primary maps (shipped calibrations), the workflow and the
    systematic standard deviations per camera."""
    out = {}
    for cam in scenario.cameras:
        calib = default_calibration(scenario.name, cam.name)
        out[cam.name] = {
            "paper_calibration": f"assets/calibration/{scenario.name}/{cam.name}.json",
            "field_edge_deg": field_edge_deg(calib),
            "systematics": overhead_systematics(scenario, cam.name).to_dict(),
        }
    return {
        "primary": {
            "model": "paper: calibration primary maps (eq. 18-19), nominal scale 1",
            "two_level": "frame noise and systematics of each installation's calibration",
            "workflow": spec.calibration,
            "cameras": out,
        }
    }


def setup_context(manifest: dict[str, Any]) -> dict[str, Any]:
    """What every setup task needs: the workflow and the seed."""
    return {"workflow": manifest["calibration"], "seed": int(manifest["seed"])}


def setup_tasks(manifest: dict[str, Any]) -> list[dict[str, Any]]:
    """One calibration per camera that the poses use."""
    cams = sorted({str(p["aid"]) for p in manifest["poses"]})
    return [{"name": cam, "camera": cam} for cam in cams]


def run_setup(state: WorkerState, setup: dict[str, Any], context: dict[str, Any]) -> dict[str, Any]:
    """Calibrate camera ``setup["camera"]`` in the installation (module docstring); the calibration as JSON. In
    the nominal world the shipped calibration serves when it was made for this camera design by this procedure
    and workflow (it is what calibrating the nominal world gives)."""
    from vispos.studies.calibrate_frames import characterised_noise
    from vispos.studies.calibration import PROCEDURE_VERSION, calibrate_overhead, camera_fingerprint

    camera = setup["camera"]
    if state.index is None:
        try:
            shipped = default_calibration(state.nominal, camera)
        except CalibrationError:
            shipped = None
        meta = {} if shipped is None else shipped.meta
        if (
            shipped is not None
            and shipped.frame_noise is not None
            and shipped.errors is not None
            and shipped.errors.workflow == context["workflow"]
            and meta.get("procedure_version") == PROCEDURE_VERSION
            and meta.get("camera_fingerprint") == camera_fingerprint(state.nominal, camera)
        ):
            return shipped.to_dict()
    k = 0 if state.index is None else state.index
    seq = np.random.SeedSequence(int(context["seed"]), spawn_key=(k, zlib.crc32(camera.encode()), 1))
    calib, _ = calibrate_overhead(
        state.testbed,
        camera,
        nominal=state.nominal,
        workflow=context["workflow"],
        azimuths=0,
        degree_study=(),
        seed=seq,
        frame_noise=characterised_noise(state.nominal, camera),
    )
    return calib.to_dict()


def trial_context(manifest: dict[str, Any], entry: dict[str, Any], setup: dict[str, dict[str, Any]]) -> dict[str, Any]:
    """The calibration of the pose's camera in the task's installation."""
    return {"calibration": setup[str(entry["aid"])]}


def _measured_centres(result: Any) -> tuple[tuple[float, float] | None, ...]:
    """The matched cluster centre of each LED (layout order), None where no cluster was matched."""
    return result.centres_px or (None,) * 4


def _wrong_pattern(measured: tuple[tuple[float, float] | None, ...], projections: np.ndarray) -> bool:
    finite = projections[np.all(np.isfinite(projections), axis=1)]
    for uv in measured:
        if uv is not None and (
            len(finite) == 0 or np.min(np.linalg.norm(finite - np.asarray(uv), axis=1)) > WRONG_PATTERN_PX
        ):
            return True
    return False


def run_trial(state: WorkerState, entry: dict[str, Any], trial: int, seed: int, context: dict[str, Any]) -> TrialRecord:
    """The record of trial ``trial`` at the nominal pose ``entry`` in the state's installation (module
    docstring)."""
    scenario, testbed = state.nominal, state.testbed
    robot = scenario.robot()
    camera = str(entry["aid"])
    calib = state.cached(f"calibration/{camera}", lambda: OverheadCalibration.from_dict(context["calibration"]))
    fast = calib.fast
    paper = state.cached(f"paper/{camera}", lambda: default_calibration(scenario.name, camera))
    systematics = state.cached(f"systematics/{camera}", lambda: overhead_systematics(scenario, camera))
    rng = trial_rng(seed, state.index, entry["pose"], trial)
    truth = jitter_pose(entry["nominal"], rng, JITTER["xy_m"], JITTER["theta_rad"])
    obs = observe_pair(testbed, testbed.fisheye(camera), calib, robot, truth, rng, systematics=systematics)
    leds = sorted((led for led in obs.pair.leds if led.robot == robot.name), key=lambda led: led.index)
    visible = np.array([led.visible for led in leds])
    pred = predict_fix(fast, calib.frame_noise, calib.errors, truth[None], robot.leds, systematics, visible[None])
    pred_paper = predict_covariance(paper, truth[None], robot.leds, visible[None])
    projections = np.array([[led.u, led.v] for led in leds], dtype=float)
    measured = _measured_centres(obs.result)
    ok = obs.result.ok
    return TrialRecord.of(
        installation=state.index,
        pose=entry["pose"],
        trial=trial,
        seed=seed,
        sensor=SENSOR,
        aid=camera,
        truth=truth,
        estimate=obs.result.pose if ok else None,
        reason=obs.result.reason,
        cov=obs.result.cov if ok else None,
        cov_frame=obs.result.cov_frame if ok else None,
        cov_sys=obs.result.cov_sys if ok else None,
        pred_frame=pred.cov_frame[0] if pred.valid[0] else None,
        pred_sys=pred.cov_sys[0] if pred.valid[0] else None,
        pred_cov=pred_paper.cov[0] if pred_paper.valid[0] else None,
        measured=measured,
        true=[uv if ok else None for uv, ok in zip(projections, visible, strict=True)],
        wrong_id=_wrong_pattern(measured, projections),
    )
