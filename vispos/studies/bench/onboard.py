"""The on-board camera in ``vispos bench render``: what a frame and a landmark campaign trial cost.

At the nominal poses of a landmark campaign (:func:`vispos.studies.campaign.landmark_trials.design_poses`, 1-5 m
from a wall landmark), interleaved pose by pose in one process, wall-clock medians:

- ``frame_ms``: the clean on-board frame (:meth:`sim.testbed.Testbed.onboard_clean`) with the scenario's
  camera settings (``regions``: the landmark sheets' regions at ``landmark_supersample``), the same frame
  without the regions (``plain``), and the whole frame at supersample 2 (``former``: the lab scenario's
  setting before the landmark regions);
- ``trial_ms``: one trial of the landmark campaign (:func:`vispos.studies.campaign.landmark_trials.run_trial`:
  render, sensor model, detection, prediction) with the scenario's settings and with the former ones.
"""

from __future__ import annotations

import dataclasses
import statistics
import time
from typing import Any

import numpy as np

from sim.scenario import Scenario
from vispos.progress import progress
from vispos.studies.campaign import landmark_trials
from vispos.studies.campaign.runner import CampaignSpec, WorkerState, installation_of

__all__ = ["FORMER_SUPERSAMPLE", "POSES", "bench_onboard"]

POSES = 30
FORMER_SUPERSAMPLE = 2


def _with_camera(scenario: Scenario, supersample: int, landmark_supersample: int) -> Scenario:
    """``scenario`` with every robot's on-board camera rendered at these factors."""
    robots = tuple(
        dataclasses.replace(
            r, camera=dataclasses.replace(r.camera, supersample=supersample, landmark_supersample=landmark_supersample)
        )
        for r in scenario.robots
    )
    return dataclasses.replace(scenario, robots=robots)


def bench_onboard(scenario: Scenario, poses: int = POSES, seed: int = 0) -> dict[str, Any]:
    """Time the on-board cases of the module docstring at ``poses`` campaign poses; JSON-ready results."""
    from sim.testbed import Testbed

    if poses < 1:
        raise ValueError(f"on-board poses must be >= 1, got {poses}")
    cam = scenario.robot().camera
    variants = {
        "regions": scenario,
        "plain": _with_camera(scenario, cam.supersample, cam.supersample),
        "former": _with_camera(scenario, FORMER_SUPERSAMPLE, FORMER_SUPERSAMPLE),
    }
    entries = landmark_trials.design_poses(scenario, poses, np.random.default_rng(seed))
    frames: dict[str, list[float]] = {key: [] for key in variants}
    trials: dict[str, list[float]] = {"scenario": [], "former": []}
    installations = {key: installation_of(sc, seed, None) for key, sc in variants.items()}
    beds = {key: Testbed(inst.truth) for key, inst in installations.items()}
    try:
        states = {key: WorkerState(sc, installations[key], beds[key]) for key, sc in variants.items()}
        robot = scenario.robot().name
        context = {"estimator": CampaignSpec("landmark").estimator}  # the landmark campaign's default
        for state in states.values():  # warm-up, untimed
            landmark_trials.run_trial(state, entries[0], 0, seed, context)
        for entry in progress(entries, desc="bench on-board", unit="pose"):
            for key, tb in beds.items():
                tb.place(robot, np.asarray(entry["nominal"], dtype=float))
                t0 = time.perf_counter()
                tb.onboard_clean(robot)
                frames[key].append(time.perf_counter() - t0)
            for key, state in (("scenario", states["regions"]), ("former", states["former"])):
                t0 = time.perf_counter()
                landmark_trials.run_trial(state, entry, 1, seed, context)
                trials[key].append(time.perf_counter() - t0)
    finally:
        for tb in beds.values():
            tb.close()

    def ms(samples: list[float]) -> float:
        return round(1e3 * statistics.median(samples), 2)

    return {
        "poses": poses,
        "camera": {
            "supersample": cam.supersample,
            "landmark_supersample": cam.landmark_supersample,
            "former_supersample": FORMER_SUPERSAMPLE,
        },
        "frame_ms": {key: ms(v) for key, v in frames.items()},
        "trial_ms": {key: ms(v) for key, v in trials.items()},
        "method": "landmark campaign poses, interleaved per pose in one process, medians, wall-clock ms",
    }
