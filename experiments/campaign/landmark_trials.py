"""Coded-landmark campaign trials: pose design and one trial of the landmark pipeline (issue 5, paper 2.2, 3.3).

Pose design: :func:`experiments.landmark_eval.sample_poses` over the scenario's wall landmarks (each pose's
landmark drawn at random among those that give a free pose with a clear line of sight), the camera distance
stratified over :data:`DISTANCE_STRATA` equal bands of 1-5 m and the angle off the landmark normal over
:data:`ANGLE_STRATA` bands of 0-60 deg (random sign), the robot facing the landmark turned by up to +-8 deg,
clear of the other robots at their start poses.

One trial (:func:`run_trial`), all randomness from the trial's generator: the true pose = nominal + uniform
jitter of +-2 mm (x, y) and +-0.1 deg (heading) (:data:`JITTER`: 0.1 deg turns the view by 0.93 px with the lab's
533 px focal length, 2 mm moves the landmark by at most ~1 px at 1 m); the on-board frame is rendered and
sensed (fresh noise and illumination; :func:`experiments.landmark_eval.observe_onboard`) and
:func:`vision.landmark.detect.detect_landmarks` runs with the scenario's intrinsics and landmark poses and the
paper's primary sigma of :data:`SIGMA_PX` = 1 px. ``pred_cov``: :func:`uncertainty.landmark.predict_covariance`
at the TRUE pose with sigma 1 px (:func:`experiments.landmark_eval.predicted_fix`). Features: the 4 inner-frame
corners TL, TR, BR, BL (px): measured by the pipeline (the target's detection), true from
:func:`sim.landmarks.inner_frame_corners_px`. ``flags.wrong_id``: the pipeline read an id whose sheet covers no
pixel of the frame (a misread code); a frame where only another landmark in view was read is "not detected" with
reason ``wrong_id``.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from experiments.campaign.runner import WorkerState, jitter_pose, trial_rng
from experiments.campaign.store import make_record
from experiments.landmark_eval import observe_onboard, onboard_detector, predicted_fix, sample_poses, target_result
from experiments.placement import footprint
from sim.scenario.model import Scenario
from vision.landmark.layout import DEFAULT_LAYOUT

__all__ = ["ANGLE_STRATA", "DEFAULT_CHUNK", "DISTANCE_STRATA", "JITTER", "SENSOR", "SIGMA_PX", "design_poses",
           "parameters", "run_trial"]

SENSOR = "landmark"
DEFAULT_CHUNK = 8           # ~0.2 s a trial here (sheet regions 6x over a 1x frame): tasks of ~1.6 s
JITTER = {"xy_m": 0.002, "theta_rad": math.radians(0.1)}
SIGMA_PX = 1.0
DISTANCE_STRATA = 4
ANGLE_STRATA = 3


def design_poses(scenario: Scenario, n: int, rng: np.random.Generator) -> list[dict[str, Any]]:
    """The ``n`` nominal poses (module docstring): ``{"pose", "nominal", "aid" (landmark id), "distance_m",
    "angle_deg", "turn_deg"}`` (``turn_deg``: the heading turn off facing the landmark centre)."""
    robot = scenario.robot()
    others = [footprint(r, np.asarray(r.start)) for r in scenario.robots if r.name != robot.name]
    samples = sample_poses(scenario, robot, n, rng, others=others, strata=DISTANCE_STRATA, angle_strata=ANGLE_STRATA)
    return [{"pose": i, "nominal": list(s.pose), "aid": int(s.landmark), "distance_m": s.distance_m,
             "angle_deg": s.angle_deg, "turn_deg": s.jitter_deg} for i, s in enumerate(samples)]


def parameters(scenario: Scenario) -> dict[str, Any]:
    """Manifest entries of the model: the primary sigma (px) and the landmarks' poses."""
    return {"primary": {"model": "corner pixel noise (eq. 25-26)", "sigma_px": SIGMA_PX},
            "landmarks": {str(lm.id): [float(v) for v in lm.pose] for lm in scenario.landmarks}}


def run_trial(state: WorkerState, entry: dict[str, Any], trial: int, seed: int) -> dict[str, Any]:
    """The record of trial ``trial`` at the nominal pose ``entry`` (module docstring)."""
    scenario, testbed = state.scenario, state.testbed
    robot = scenario.robot()
    lm = scenario.landmark(int(entry["aid"]))
    detect = state.cached("onboard_detector", lambda: onboard_detector(scenario, robot.name, DEFAULT_LAYOUT, SIGMA_PX))
    rng = trial_rng(seed, entry["pose"], trial)
    truth = jitter_pose(entry["nominal"], rng, JITTER["xy_m"], JITTER["theta_rad"])
    testbed.place(robot.name, truth)
    pred = predicted_fix(scenario, robot, lm, truth, DEFAULT_LAYOUT, SIGMA_PX)
    obs = observe_onboard(testbed, robot.name, lm.id, rng, DEFAULT_LAYOUT)
    res = detect(obs.image)
    found = target_result(res, 0.0, lm.id, obs.truth_px, obs.in_view, truth)
    return make_record(
        pose=entry["pose"], trial=trial, seed=seed, sensor=SENSOR, aid=lm.id, truth=truth,
        estimate=found.estimate if found.detected else None, reason=found.reason, cov=found.cov,
        pred_cov=pred.cov[0] if pred.valid[0] else None, measured=found.corners_px, true=obs.truth_px,
        wrong_id=found.id_errors > 0)
