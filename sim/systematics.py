"""The standard deviations of the systematic errors an installation of a scenario may have, for the two-level
error models (``docs/error-model.md``): what the pipelines take as known -- the nominal design -- but a built
room gets wrong within its ``[tolerances]`` (``docs/tolerances.md``), plus what the simulated cameras declare of
their own rendering (``[sensor.*]`` ``centroid_offset_px`` and ``edge_offset_px``, ``docs/renderer.md``).

The tolerances are the standard deviations of normal draws truncated at 3 sigma: the variances here are scaled
by the truncation's variance factor (0.973), so they are the variances of the draws. A tilt that the scenario
declares for a camera (``tilt_deg``) is not part of the nominal design the pipeline starts from: it counts as a
tilt of that size in an unknown direction (its square split evenly over the two components). What a tilt leaves
of its error depends on the calibration workflow (``uncertainty.overhead_errors``): calibrated in place, the tilt
is fitted and nothing is left; calibrated on a stand, all of it.
"""

from __future__ import annotations

import math

from sim.scenario.model import Scenario
from uncertainty.overhead_errors import OverheadSystematics
from uncertainty.sheet_errors import SheetSystematics

__all__ = ["overhead_systematics", "sheet_systematics"]


def overhead_systematics(scenario: Scenario, camera: str, robot: str | None = None) -> OverheadSystematics:
    """The systematic standard deviations of ``robot``'s fixes by overhead ``camera`` (module docstring)."""
    tol = scenario.tolerances
    vf = tol.variance_factor
    cam = scenario.camera(camera)
    t = tol.camera(camera)
    r = tol.robot(scenario.robot(robot).name)
    return OverheadSystematics(
        tilt=math.sqrt(t.tilt**2 * vf + cam.tilt**2 / 2.0),
        height_m=t.height_m * math.sqrt(vf),
        led_position_m=r.led_position_m * math.sqrt(vf),
        centroid_px=scenario.overhead_sensor.centroid_offset_px,
    )


def sheet_systematics(scenario: Scenario, landmark_id: int, robot: str | None = None) -> SheetSystematics:
    """The systematic standard deviations of ``robot``'s fixes on landmark ``landmark_id`` (module docstring)."""
    tol = scenario.tolerances
    s = math.sqrt(tol.variance_factor)
    lm = tol.landmark(landmark_id)
    r = tol.robot(scenario.robot(robot).name)
    return SheetSystematics(
        landmark_along_m=lm.position_m * s,
        landmark_up_m=lm.position_m * s,
        landmark_yaw=lm.yaw * s,
        camera_pitch=r.camera_pitch * s,
        camera_yaw=r.camera_yaw * s,
        edge_offset_px=scenario.onboard_sensor.edge_offset_px,
    )
