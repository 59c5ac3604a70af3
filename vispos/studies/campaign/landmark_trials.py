"""Coded-landmark campaign trials: pose design and one trial of the landmark pipeline (paper 2.2, 3.3;
``docs/error-model.md``).

Pose design: :func:`vispos.studies.landmark_eval.sample_poses` over the scenario's wall landmarks (each pose's
landmark drawn at random among those that give a free pose with a clear line of sight), the camera distance
stratified over :data:`DISTANCE_STRATA` equal bands of 1-5 m and the angle off the landmark normal over
:data:`ANGLE_STRATA` bands of 0-60 deg (random sign), the robot facing the landmark turned by up to +-8 deg,
clear of the other robots at their start poses. No setup: the on-board camera's per-frame edge noise is the
shipped calibration's (:func:`sim.fix_models.onboard_noise`), a property of the camera, not of the
installation.

One trial (:func:`run_trial`), all randomness from the trial's generator: the robot stands at the nominal pose
in the installation's TRUE world (its landmarks where they were hung, its camera as mounted), and a frame is
sensed (fresh noise and illumination) from the pose's render, made once per pose and worker
(:func:`vispos.studies.landmark_eval.observe_onboard`): the trials of a pose differ by what changes from one frame
to the next and nothing else, the frame level; where the sheet's edges fall between pixels is fixed at a pose,
part of the systematic level (``docs/error-model.md``) and :func:`vision.landmark.detect.detect_landmarks`
runs with the NOMINAL design (intrinsics, mount, landmark map), the campaign's estimator ("sheet": all the
sheet's edges, with ``cov_frame`` and ``cov_sys``; "paper": eq. 9-13 with eq. 24-29) and the scenario's
systematic standard deviations. At the TRUE pose: ``pred_frame`` / ``pred_sys`` the sheet estimator's two-level
prediction (:class:`sim.fix_models.LandmarkFixModel`) and ``pred_cov`` the paper's (sigma :data:`SIGMA_PX` =
1 px). Features: the 4 inner-frame corners TL, TR, BR, BL (px): measured by the pipeline, true from
:func:`sim.landmarks.inner_frame_corners_px`. ``flags.wrong_id``: the pipeline read an id whose sheet covers no
pixel of the frame (a misread code); a frame where only another landmark in view was read is "not detected" with
reason ``wrong_id``.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from sim.fix_models import LandmarkFixModel, onboard_noise, onboard_response
from sim.placement import footprint
from sim.scenario.model import Scenario
from sim.systematics import sheet_systematics
from vision.landmark.layout import DEFAULT_LAYOUT
from vispos.studies.campaign.record import TrialRecord
from vispos.studies.campaign.runner import WorkerState, trial_rng
from vispos.studies.landmark_eval import (
    observe_onboard,
    onboard_detector,
    predicted_fix,
    render_onboard,
    sample_poses,
    target_result,
)

__all__ = [
    "ANGLE_STRATA",
    "DEFAULT_CHUNK",
    "DISTANCE_STRATA",
    "JITTER",
    "SENSOR",
    "SIGMA_PX",
    "TOLERANCE_TABLES",
    "design_poses",
    "parameters",
    "run_setup",
    "run_trial",
    "setup_context",
    "setup_tasks",
    "trial_context",
]

SENSOR = "landmark"
TOLERANCE_TABLES = ("landmarks", "robot_camera")
"""The ``[tolerances]`` tables whose build errors act on a landmark fix (``vispos.studies.campaign.draws``)."""
DEFAULT_CHUNK = 8  # ~0.2 s a trial here (sheet regions 6x over a 1x frame): tasks of ~1.6 s
JITTER = {"xy_m": 0.0, "theta_rad": 0.0}
"""No jitter: a landmark trial's robot stands at the nominal pose (module docstring)."""
SIGMA_PX = 1.0
DISTANCE_STRATA = 4
ANGLE_STRATA = 3


def design_poses(scenario: Scenario, n: int, rng: np.random.Generator) -> list[dict[str, Any]]:
    """The ``n`` nominal poses (module docstring): ``{"pose", "nominal", "aid" (landmark id), "distance_m",
    "angle_deg", "turn_deg"}`` (``turn_deg``: the heading turn off facing the landmark centre)."""
    robot = scenario.robot()
    others = [footprint(r, np.asarray(r.start)) for r in scenario.robots if r.name != robot.name]
    samples = sample_poses(scenario, robot, n, rng, others=others, strata=DISTANCE_STRATA, angle_strata=ANGLE_STRATA)
    return [
        {
            "pose": i,
            "nominal": list(s.pose),
            "aid": int(s.landmark),
            "distance_m": s.distance_m,
            "angle_deg": s.angle_deg,
            "turn_deg": s.jitter_deg,
        }
        for i, s in enumerate(samples)
    ]


def parameters(scenario: Scenario, spec: Any) -> dict[str, Any]:
    """Manifest entries of the models: the estimator, the paper's primary sigma, the edge noise, the landmarks'
    poses and the systematic standard deviations per landmark."""
    noise, response = onboard_noise(scenario), onboard_response(scenario)
    return {
        "primary": {
            "model": "paper: corner pixel noise (eq. 25-26)",
            "sigma_px": SIGMA_PX,
            "estimator": spec.estimator,
            "edge_noise": None if noise is None else noise.to_dict(),
            "edge_response": None if response is None else response.to_dict(),
        },
        "landmarks": {str(lm.id): [float(v) for v in lm.pose] for lm in scenario.landmarks},
        "systematics": {str(lm.id): sheet_systematics(scenario, lm.id).to_dict() for lm in scenario.landmarks},
    }


def setup_context(manifest: dict[str, Any]) -> dict[str, Any]:
    """Nothing: the landmark campaign has no setup."""
    return {}


def setup_tasks(manifest: dict[str, Any]) -> list[dict[str, Any]]:
    """None (module docstring)."""
    return []


def run_setup(state: WorkerState, setup: dict[str, Any], context: dict[str, Any]) -> dict[str, Any]:
    """Never called: :func:`setup_tasks` gives none."""
    raise ValueError(f"the landmark campaign has no setup task {setup.get('name')!r}")


def trial_context(manifest: dict[str, Any], entry: dict[str, Any], setup: dict[str, dict[str, Any]]) -> dict[str, Any]:
    """The estimator."""
    return {"estimator": manifest["estimator"]}


def run_trial(state: WorkerState, entry: dict[str, Any], trial: int, seed: int, context: dict[str, Any]) -> TrialRecord:
    """The record of trial ``trial`` at the nominal pose ``entry`` in the state's installation (module
    docstring)."""
    scenario, testbed = state.nominal, state.testbed
    robot = scenario.robot()
    lm = scenario.landmark(int(entry["aid"]))
    noise = state.cached("noise", lambda: onboard_noise(scenario, robot.name))
    detect = state.cached(
        f"detector/{context['estimator']}",
        lambda: onboard_detector(
            scenario, robot.name, DEFAULT_LAYOUT, SIGMA_PX, estimator=context["estimator"], noise=noise
        ),
    )
    rng = trial_rng(seed, state.index, entry["pose"], trial)
    truth = np.asarray(entry["nominal"], dtype=float)
    key = (lm.id, *truth.tolist())
    last = state.cache.get("pose")
    if last is None or last[0] != key:  # a pose's render and predictions, once per worker (the last kept)
        testbed.place(robot.name, truth)
        model = state.cached(
            f"model/{lm.id}", lambda: None if noise is None else LandmarkFixModel.of(scenario, lm.id, robot.name, noise)
        )
        last = state.cache["pose"] = (
            key,
            render_onboard(testbed, robot.name, lm.id, DEFAULT_LAYOUT),
            None if model is None else model(truth[None]),
            predicted_fix(scenario, robot, lm, truth, DEFAULT_LAYOUT, SIGMA_PX),
        )
    _, clean, pred, pred_paper = last
    obs = observe_onboard(testbed, robot.name, lm.id, rng, DEFAULT_LAYOUT, clean=clean)
    res = detect(obs.image)
    found = target_result(res, 0.0, lm.id, obs.truth_px, obs.in_view, truth)
    two_level = pred is not None and bool(pred.valid[0])
    return TrialRecord.of(
        installation=state.index,
        pose=entry["pose"],
        trial=trial,
        seed=seed,
        sensor=SENSOR,
        aid=lm.id,
        truth=truth,
        estimate=found.estimate if found.detected else None,
        reason=found.reason,
        cov=found.cov,
        cov_frame=found.cov_frame,
        cov_sys=found.cov_sys,
        pred_frame=pred.cov_frame[0] if two_level else None,
        pred_sys=pred.cov_sys[0] if two_level else None,
        pred_cov=pred_paper.cov[0] if pred_paper.valid[0] else None,
        measured=found.corners_px,
        true=obs.truth_px,
        wrong_id=found.id_errors > 0,
    )
