"""The fix models of one layout, made once for all the missions of the mission objective
(:mod:`vispos.studies.design.mission`), as :func:`vispos.studies.planning_problem.planning_problem` would make them for
each mission.

* Each overhead camera's :class:`sim.fix_models.OverheadFixModel` (its calibration moved to where it hangs).
* Each landmark's :class:`sim.fix_models.LandmarkFixModel`, evaluated ONCE on the poses of every mission
  (:func:`planning.actions.facing_poses`; :class:`PosesAtOnce`): the sheet estimator's prediction at a pose does not
  depend on the other poses of the call, and most of its cost is per call (on the lab, 300 poses take about twice as
  long as 50), so the landmark tables of five missions cost about what two did.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from planning.actions import facing_poses
from planning.path import Path as PlanPath
from sim.fix_models import LandmarkFixModel, OverheadFixModel
from sim.scenario import Scenario
from uncertainty.onboard_camera import CameraMount
from vision.overhead.calibration import OverheadCalibration

__all__ = ["PosesAtOnce", "layout_fix_models"]


@dataclass(frozen=True, eq=False)
class PosesAtOnce:
    """A pointwise fix ``model`` evaluated once on several pose sets (:meth:`of`): called with one of them, it
    returns that set's rows of the ``prediction`` (a dataclass of per-pose arrays); with other poses, the model's
    own prediction."""

    model: Callable[[NDArray[np.float64]], Any]
    blocks: dict[bytes, slice]
    prediction: Any

    @classmethod
    def of(cls, model: Callable[[NDArray[np.float64]], Any], pose_sets: Sequence[ArrayLike]) -> PosesAtOnce:
        """``model`` evaluated on the concatenated ``pose_sets`` (each (n_i, 3), at least one)."""
        sets = [np.asarray(p, dtype=float) for p in pose_sets]
        ends = np.cumsum([len(p) for p in sets])
        blocks = {p.tobytes(): slice(int(e - len(p)), int(e)) for p, e in zip(sets, ends, strict=True)}
        return cls(model, blocks, model(np.concatenate(sets)))

    def __call__(self, poses: ArrayLike) -> Any:
        rows = self.blocks.get(np.asarray(poses, dtype=float).tobytes())
        if rows is None:
            return self.model(np.asarray(poses, dtype=float))
        pred = self.prediction
        return dataclasses.replace(pred, **{f.name: getattr(pred, f.name)[rows] for f in dataclasses.fields(pred)})


def layout_fix_models(
    scenario: Scenario, calibrations: dict[str, OverheadCalibration], paths: Sequence[PlanPath]
) -> dict[tuple[str, Any], Any]:
    """The fix models of ``scenario``'s aids by ``(type, aid)`` for its first robot (module docstring), the cameras'
    from their ``calibrations`` by name, the landmarks' evaluated on the poses of every path of ``paths`` (at least
    one)."""
    robot = scenario.robot()
    mount = CameraMount.of(robot.camera)
    models: dict[tuple[str, Any], Any] = {
        ("overhead", name): OverheadFixModel.of(scenario, name, c, robot.name) for name, c in calibrations.items()
    }
    for lm in scenario.landmarks:
        poses = [facing_poses(p, lm, mount)[0] for p in paths]
        models[("landmark", lm.id)] = PosesAtOnce.of(LandmarkFixModel.of(scenario, lm.id, robot.name), poses)
    return models
