"""Validation of a design with the real pipelines: does the designed room keep the coverage model's promise on
rendered frames?

``n`` poses are drawn over the free floor of the designed room (seeded, :func:`sim.placement.sample_free_poses`);
at each, the coverage model's best action (:meth:`vispos.studies.design.coverage.CoverageModel.fixes`) is taken for
real, in one of ``installations`` built labs drawn from the scenario's tolerances (pose i in installation
i mod K; :func:`vispos.studies.campaign.runner.worker_state`, as a validation campaign): an overhead camera's LED pair
rendered and located by the LED pipeline (:func:`vispos.studies.campaign.overhead_trials.run_trial`) with the camera
calibrated in place in that installation by the real calibration pipeline
(:func:`vispos.studies.design.built.calibrate_in_place`, the camera design's characterised per-frame noise of the
catalogue camera it copies), or the robot turned to face a landmark, its on-board frame rendered and read by the
sheet estimator (:func:`vispos.studies.campaign.landmark_trials.run_trial`). Poses where the model promises no fix
are counted, not taken.

Predicted vs measured, over the fixes the pipelines gave: the share of truths inside the model's predicted 95 %
ellipse (position) with its Clopper-Pearson interval (:func:`uncertainty.consistency.inside_fraction`), and the
measured over the predicted ellipse area (:func:`uncertainty.consistency.area_ratio`).
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from sim.placement import sample_free_poses
from sim.scenario import loads_scenario
from uncertainty.consistency import area_ratio, inside_fraction
from vision.overhead.calibration import default_calibration
from vispos.progress import progress
from vispos.studies.design.built import calibrate_in_place
from vispos.studies.design.coverage import CoverageModel, moved_calibration
from vispos.studies.design.space import Layout

__all__ = ["validate_design"]


def validate_design(
    model: CoverageModel,
    layout: Layout,
    text: str,
    source: str,
    n: int,
    seed: int,
    installations: int = 4,
) -> dict[str, Any]:
    """Render and detect at ``n`` poses of the designed room (scenario ``text`` from file ``source``, the layout
    ``layout``) in ``installations`` drawn labs (module docstring); the JSON-ready result (``inside95`` with its
    interval, ``area_ratio``, counts, the undetected per sensor, the same by sensor and by aid, wall time)."""
    from vispos.studies.campaign import landmark_trials, overhead_trials
    from vispos.studies.campaign.draws import installation_draws
    from vispos.studies.campaign.runner import worker_state

    if n < 3:
        raise ValueError(f"--validate-poses must be >= 3, got {n}")
    if installations < 1:
        raise ValueError(f"the validation needs at least one installation, got {installations}")
    t0 = time.monotonic()
    room = model.space.scenario  # the input scenario: the designed room's floor, walls and obstacles
    rng = np.random.default_rng(np.random.SeedSequence(int(seed), spawn_key=(0xD5,)))
    poses = sample_free_poses(room, model.robot, n, rng)
    fixes = model.with_poses(poses).fixes(layout)
    k_cams = len(layout.cameras)
    errors, covs, sensors, aids, failed = [], [], [], [], {"overhead": 0, "landmark": 0}
    reported: list[Any] = []
    taken = {"overhead": 0, "landmark": 0}
    order = sorted(range(n), key=lambda i: (i % installations, i))
    calibrations: dict[tuple[int, str], dict[str, Any]] = {}
    for i in progress(order, total=n, desc="design validation", unit="pose"):
        aid = int(fixes.aid[i])
        if aid < 0:
            continue
        inst = i % installations
        state = worker_state(source, text, seed, inst)
        at, cov, valid = model.with_poses(poses[i : i + 1]).predicted(layout, aid, poses[i : i + 1])
        if not valid[0]:
            continue
        entry = {"pose": i, "nominal": at[0].tolist()}
        if aid < k_cams:
            cam = layout.cameras[aid]
            key = (inst, cam.name)
            if key not in calibrations:
                src = model.space.catalogue[layout.lenses[aid]]
                calibrations[key] = calibrate_in_place(state, cam.name, src.name, model.space.scenario, seed)
                # the paper's one-level model a trial also reports needs the lens's primary maps: the catalogue
                # camera's shipped calibration, moved (the designed camera has no shipped calibration of its own)
                shipped = default_calibration(model.space.scenario, src.name)
                state.cache[f"paper/{cam.name}"] = moved_calibration(shipped, src, cam)
            rec = overhead_trials.run_trial(
                state, {**entry, "aid": cam.name}, 0, seed, {"calibration": calibrations[key]}
            )
            sensor = "overhead"
        else:
            lm = layout.landmarks[aid - k_cams]
            rec = landmark_trials.run_trial(state, {**entry, "aid": lm.id}, 0, seed, {"estimator": "sheet"})
            sensor = "landmark"
        taken[sensor] += 1
        if rec.error is None:
            failed[sensor] += 1
            continue
        errors.append(rec.error)
        covs.append(cov[0])
        sensors.append(sensor)
        aids.append(str(rec.aid))
        reported.append(rec.cov)
    result: dict[str, Any] = {
        "poses": n,
        "installations": installations,
        "no_fix_promised": int(np.count_nonzero(fixes.aid < 0)),
        "taken": taken,
        "not_detected": failed,
        "fixes": len(errors),
        "wall_s": time.monotonic() - t0,
        # how typical the installations' draws were (a tilt drawn large makes every fix of that camera worse)
        "installation_draws": installation_draws(
            loads_scenario(text, source),
            seed,
            range(installations),
            (*overhead_trials.TOLERANCE_TABLES, *landmark_trials.TOLERANCE_TABLES),
        ),
    }
    if len(errors) >= 3:
        e, C = np.asarray(errors), np.asarray(covs)
        inside = inside_fraction(e, C)
        result["inside95"] = {"fraction": inside.fraction, "k": inside.k, "n": inside.N, "cp95": [inside.lo, inside.hi]}
        result["inside95"]["contains_0.95"] = bool(inside.lo <= 0.95 <= inside.hi)
        result["area_ratio"] = area_ratio(e, C)
        # the same fixes against the covariances the pipelines reported (their own two-level models, with the
        # installation's in-place calibration): tells the design's model from the installations' draw
        have = np.array([r is not None for r in reported])
        if have.sum() >= 3:
            mine = inside_fraction(e[have], np.asarray([r for r in reported if r is not None]))
            result["inside95_reported"] = {"fraction": mine.fraction, "n": mine.N, "cp95": [mine.lo, mine.hi]}
        result["by_sensor"], result["by_aid"] = {}, {}
        for key, labels in (("by_sensor", sensors), ("by_aid", aids)):
            for name in sorted(set(labels)):
                sel = np.array([x == name for x in labels])
                if sel.sum() >= 3:
                    part = inside_fraction(e[sel], C[sel])
                    result[key][name] = {
                        "inside95": part.fraction,
                        "n": part.N,
                        "cp95": [part.lo, part.hi],
                        "area_ratio": area_ratio(e[sel], C[sel]),
                    }
    else:
        result["inside95"], result["area_ratio"] = None, None
    return result
