"""The calibration errors of an overhead camera as built: what a camera of a catalogue design knows of its own fit
once it is calibrated in place in a built lab, rather than in the exact nominal world its shipped calibration was
made in.

The two-level overhead model counts the calibration's own fit errors (:class:`uncertainty.overhead_errors.
CalibrationErrors`, its parameter covariance and its refits of a tilt or a height error). A shipped calibration was
fitted in the nominal world, where the pattern lies exactly where the pipeline is told; in a lab built within the
scenario's tolerances the same fit, by the same pipeline, has larger residuals and a parameter covariance several
times larger (cam_west's in the default lab: standard deviations 3-4x). The pipelines report that larger
covariance; a design that promised the nominal one would promise too much. :func:`built_errors` calibrates each
catalogue camera in place where it hangs (:func:`calibrate_in_place`, the real calibration pipeline with the camera
design's characterised per-frame noise) in ``n`` installations drawn from the scenario's tolerances and returns the
mean of their parameter covariances and modes.
"""

from __future__ import annotations

import dataclasses
import zlib
from typing import Any

import numpy as np

from sim.scenario import Scenario
from uncertainty.overhead_errors import CalibrationErrors

__all__ = ["built_errors", "calibrate_in_place"]


def calibrate_in_place(state: Any, camera: str, source: str, base: Scenario, seed: int) -> dict[str, Any]:
    """``camera`` of the campaign worker ``state``'s installation calibrated in place by the real pipeline
    (:func:`vispos.studies.calibration.calibrate_overhead`, no mount maps), with the per-frame noise characterised for
    catalogue camera ``source`` of ``base``; seeded by (seed, installation, camera). The calibration as JSON."""
    from vispos.studies.calibrate_frames import characterised_noise
    from vispos.studies.calibration import calibrate_overhead

    k = 0 if state.index is None else state.index
    seq = np.random.SeedSequence(int(seed), spawn_key=(k, zlib.crc32(camera.encode()), 1))
    calib, _ = calibrate_overhead(
        state.testbed,
        camera,
        nominal=state.nominal,
        workflow="in_place",
        azimuths=0,
        degree_study=(),
        seed=seq,
        frame_noise=characterised_noise(base, source),
    )
    return calib.to_dict()


def built_errors(
    scenario: Scenario, source: str, text: str, cameras: list[str], n: int, seed: int
) -> dict[str, CalibrationErrors]:
    """Per camera of ``cameras`` (the scenario's own, at their places): the mean calibration errors over ``n``
    installations of ``seed`` (module docstring); scenario ``text`` from file ``source``."""
    from vision.overhead.calibration import OverheadCalibration
    from vispos.studies.campaign.runner import worker_state

    found: dict[str, list[CalibrationErrors]] = {c: [] for c in cameras}
    for k in range(n):
        state = worker_state(source, text, seed, k)
        for cam in cameras:
            calib = OverheadCalibration.from_dict(calibrate_in_place(state, cam, cam, scenario, seed))
            if calib.errors is not None:
                found[cam].append(calib.errors)
    out = {}
    for cam, errs in found.items():
        if not errs:
            continue
        modes = {m: tuple(np.mean([e.modes[m] for e in errs if m in e.modes], axis=0)) for m in errs[0].modes}
        cov = np.mean([np.asarray(e.parameter_cov, dtype=float) for e in errs], axis=0)
        out[cam] = dataclasses.replace(errs[0], parameter_cov=cov, modes=modes)
    return out
