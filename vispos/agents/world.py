"""How an agent sees the simulated robots' TRUE poses to render them.

Design: the truth travels with the award. In the testbed, a robot agent is also the simulator of its own body:
it alone knows where its body truly is (its simulated motion with the odometry noise drawn from the model).
When it awards a positioning contract it adds a clearly separated field to the ``accept`` body::

    "sim": {"poses": {"labmate": [x, y, theta], ...}}

(:func:`sim_field`), the true poses of the robots the sender knows (itself; a subcontractor adds its own and
forwards the others). The contractor places those bodies in ITS OWN testbed (:class:`SceneRenderer`) just
before it renders, and nothing else reads the field: not the bid (which uses the manager's pose estimate from
the cfp, as a real PA would), not the image pipelines (they get only the frames and the prior from the cfp).
In a real deployment the field is absent and the camera takes the picture.

Why not a truth service (a shared-memory or UDP "world" agent that every renderer polls): it would add an
agent, a protocol and a race (the pose polled might not be the pose at the moment of the award), and it would
make the simulator's knowledge look like part of the system under test. The award is exactly the moment the
contractor "takes the picture", so the truth is attached to that moment and is consistent by construction
(the robot stands still while it is positioned, :mod:`vispos.agents.experiments`). Robots not named keep the pose they
last had in that testbed (their start pose from the scenario at first): another robot's LEDs are off during
the pair, so it matters only as an occluder.

In one process several agents share one :class:`SceneRenderer` (one PyBullet client, one rendering thread, so
renders are serialised and never interleave their poses); each separate process has its own.
"""

from __future__ import annotations

import asyncio
import time
from collections.abc import Mapping
from concurrent.futures import ThreadPoolExecutor
from typing import Any

import numpy as np

from sim.scenario.model import Robot
from sim.testbed import OverheadPair, Testbed
from sim.world import ROBOT_LANDMARK_CENTRE_Z, ROBOT_LANDMARK_GAP

__all__ = ["SIM_KEY", "SceneRenderer", "carried_landmark", "sim_field", "sim_poses"]

SIM_KEY = "sim"
"""The body key of the simulation's ground truth (read only by :class:`SceneRenderer`)."""


def sim_field(poses: Mapping[str, Any]) -> dict[str, Any]:
    """``{"sim": {"poses": {name: [x, y, theta]}}}`` to merge into an accept body."""
    return {SIM_KEY: {"poses": {name: [float(v) for v in np.asarray(p, dtype=float)] for name, p in poses.items()}}}


def sim_poses(body: Mapping[str, Any]) -> dict[str, np.ndarray]:
    """The true poses carried by a body's ``sim`` field ({} without one); ValueError for a malformed one."""
    sim = body.get(SIM_KEY)
    if sim is None:
        return {}
    try:
        poses = {str(k): np.asarray(v, dtype=float) for k, v in dict(sim["poses"]).items()}
    except (KeyError, TypeError, ValueError) as exc:
        raise ValueError(f"malformed 'sim' field in the body: {exc}") from exc
    for name, pose in poses.items():
        if pose.shape != (3,) or not np.all(np.isfinite(pose)):
            raise ValueError(f"'sim' pose of {name!r} is not three finite numbers")
    return poses


def carried_landmark(robot: Robot) -> tuple[np.ndarray, float]:
    """The pose ``X_L = [x, y, theta]`` of the landmark sheet a robot carries, in the CARRIER's frame (centre on
    the rear panel, normal pointing backwards: theta = pi), and its centre height (m). The geometry is the
    scenario's (footprint) with the sheet's mounting of ``sim.world``."""
    if robot.landmark_id is None:
        raise ValueError(f"robot {robot.name!r} carries no landmark (no landmark_id in the scenario)")
    return np.array([-robot.footprint[0] / 2.0 - ROBOT_LANDMARK_GAP, 0.0, np.pi]), ROBOT_LANDMARK_CENTRE_Z


class SceneRenderer:
    """A testbed rendered in one worker thread (so an agent's event loop keeps serving messages), with the
    bodies placed from a ``sim`` field before each render (module docstring)."""

    def __init__(self, testbed: Testbed) -> None:
        self.testbed = testbed
        self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="vispos-render")

    def close(self) -> None:
        """Stop the rendering thread (the testbed belongs to the caller)."""
        self._pool.shutdown(wait=True)

    def _place(self, poses: Mapping[str, np.ndarray]) -> None:
        for name, pose in poses.items():
            if name in self.testbed.world.robots:
                self.testbed.place(name, pose)

    async def _run(self, fn: Any, *args: Any) -> Any:
        return await asyncio.get_running_loop().run_in_executor(self._pool, fn, *args)

    async def reset(self) -> None:
        """Put every robot back at its scenario start pose (before an experiment, on a shared testbed)."""
        await self._run(self._place, {r.name: np.asarray(r.start, dtype=float) for r in self.testbed.scenario.robots})

    async def prepare(self, cameras: tuple[str, ...] = (), onboard: tuple[str, ...] = ()) -> None:
        """Build the fish-eye tables of ``cameras`` and render one on-board frame of each robot in ``onboard``
        ahead of time (the first of each costs up to a second), so the first job keeps its promised T_loc."""

        def job() -> None:
            for camera in cameras:
                self.testbed.fisheye(camera)
            for robot in onboard:
                self.testbed.onboard_clean(robot)

        await self._run(job)

    async def overhead_pair(
        self,
        camera: str,
        robot: str,
        poses: Mapping[str, np.ndarray],
        rng: np.random.Generator,
        roi: tuple[int, int, int, int] | None,
    ) -> tuple[OverheadPair, float]:
        """The sensed LEDs on/off pair of ``robot`` seen by overhead ``camera`` with the bodies at ``poses``;
        and the seconds it took."""

        def job() -> tuple[OverheadPair, float]:
            t0 = time.perf_counter()
            self._place(poses)
            pair = self.testbed.overhead_pair(self.testbed.fisheye(camera), robot, rng, roi=roi)
            return pair, time.perf_counter() - t0

        return await self._run(job)

    async def onboard_frame(
        self, robot: str, poses: Mapping[str, np.ndarray], rng: np.random.Generator
    ) -> tuple[np.ndarray, float]:
        """A sensed on-board RGB frame of ``robot`` with the bodies at ``poses``; and the seconds it took."""

        def job() -> tuple[np.ndarray, float]:
            t0 = time.perf_counter()
            self._place(poses)
            image, _truth = self.testbed.onboard_frame(robot, rng)
            return image, time.perf_counter() - t0

        return await self._run(job)
