"""The perception agent (PA): one per overhead camera (paper 4.1-4.2).

"Each PA knows how positioning uncertainty depends on position of the robot with respect to the overhead
camera of this agent." On a cfp it predicts the covariance ``C_RA(PA)`` with the camera's two-level fix model
(:class:`sim.fix_models.OverheadFixModel`: the chain of eq. 3-8 and 20-23 with the per-frame LED noise of its
calibration plus the installation's systematic part, ``docs/error-model.md``) at the manager's pose estimate,
and ``T_loc``
from its queue; it refuses when the model says it cannot localise that robot (fewer than three LEDs in its
calibrated field of view) or its queue is full. On an award the job joins a FIFO queue served by one worker:
the LED on/off pair is rendered in the agent's testbed (the robot's true pose from the award's ``sim``
field, :mod:`vispos.agents.world`), the paper's pipeline (:func:`vision.overhead.leds.locate_robot`) runs on it with
the camera's CALIBRATION, the prior from the cfp and the scenario's systematic standard deviations, and the
pose with its total covariance goes back to the robot.

``T_loc = (jobs waiting + job running + 1) * service_s + 2 * frame_interval_s``: ``service_s`` is a running
mean (exponential, weight :attr:`PerceptionConfig.ewma`) of the measured render + pipeline time, and the
pair takes two camera frames. So queueing shows up in the bids (the load experiment checks it).

:class:`ModelLocator` is the MODEL-ONLY stand-in for fault and load tests (no rendering): it draws the
measurement from the predicted Gaussian at the true pose and takes ``service_s`` of simulated time.
"""

from __future__ import annotations

import asyncio
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from sim.fix_models import OverheadFixModel
from sim.scenario.model import Scenario
from sim.systematics import overhead_systematics
from uncertainty.ellipse import area95
from vision.overhead.calibration import OverheadCalibration
from vision.overhead.leds import LedPipelineConfig, locate_robot, pipeline_roi
from vispos.agents import clock
from vispos.agents.contract_net import CnpConfig, Contractor, Deal
from vispos.agents.directory import MemberAgent
from vispos.agents.world import SceneRenderer, sim_poses

__all__ = ["Localisation", "Locator", "ModelLocator", "PerceptionAgent", "PerceptionConfig", "RenderedLocator"]

_CM2_PER_M2 = 1e4


@dataclass(frozen=True)
class PerceptionConfig:
    """``service_s``: initial estimate of one localisation (s); ``frame_interval_s``: camera frame period (the
    on/off pair needs two frames); ``ewma``: weight of a new measurement in the running service time;
    ``max_queue``: awarded jobs beyond this are refused at the bid."""

    service_s: float = 0.15
    frame_interval_s: float = 0.04
    ewma: float = 0.3
    max_queue: int = 32


@dataclass(frozen=True)
class Localisation:
    """What a locator made of one job: ``pose``/``cov`` or a failure ``reason``, and ``detail`` (JSON-ready)."""

    pose: np.ndarray | None
    cov: np.ndarray | None
    reason: str | None
    detail: dict[str, Any]


class Locator(Protocol):
    """Localises ``robot`` (of scenario robot ``model``: its LED layout) seen by the PA's camera; ``prior`` is
    the cfp's estimate, ``truth`` the award's ``sim`` poses (only to place bodies in a simulation)."""

    async def __call__(
        self, robot: str, model: str, prior: np.ndarray, truth: Mapping[str, np.ndarray]
    ) -> Localisation: ...


class RenderedLocator:
    """Render the LED pair in a :class:`vispos.agents.world.SceneRenderer` and run the real pipeline."""

    def __init__(
        self,
        scenario: Scenario,
        camera: str,
        calib: OverheadCalibration,
        renderer: SceneRenderer,
        rng: np.random.Generator,
        config: LedPipelineConfig | None = None,
    ) -> None:
        self.scenario = scenario
        self.camera = camera
        self.calib = calib
        self.renderer = renderer
        self.rng = rng
        self.config = config or LedPipelineConfig()

    async def __call__(
        self, robot: str, model: str, prior: np.ndarray, truth: Mapping[str, np.ndarray]
    ) -> Localisation:
        if robot not in truth or robot not in self.renderer.testbed.world.robots:
            return Localisation(None, None, "no_scene", {"note": f"no pose of {robot} to render"})
        leds = self.scenario.robot(model).leds
        cfg = self.config
        roi = pipeline_roi(self.calib, prior, leds, cfg)
        pair, render_s = await self.renderer.overhead_pair(self.camera, robot, truth, self.rng, roi)
        t0 = time.perf_counter()
        result = locate_robot(
            pair.on,
            pair.off,
            self.calib,
            leds,
            prior=prior,
            roi=roi,
            config=cfg,
            systematics=overhead_systematics(self.scenario, self.camera, model),
        )
        detail = {
            "render_s": round(render_s, 4),
            "pipeline_s": round(time.perf_counter() - t0, 4),
            "roi": None if roi is None else list(roi),
        }
        if not result.ok:
            return Localisation(None, None, result.reason, detail)
        return Localisation(np.asarray(result.pose), np.asarray(result.cov), None, detail)


class ModelLocator:
    """MODEL-ONLY localisation (no rendering; for fault and load tests): after ``service_s`` of simulated work
    the measurement is drawn from ``N(truth, C)`` with ``C`` the closed-form prediction at the true pose;
    it fails where the model says the camera cannot see the robot."""

    def __init__(self, scenario: Scenario, calib: Any, rng: np.random.Generator, service_s: float = 0.02) -> None:
        self.scenario = scenario
        self.calib = calib
        self.rng = rng
        self.service_s = float(service_s)
        self._models: dict[str, OverheadFixModel] = {}

    async def __call__(
        self, robot: str, model: str, prior: np.ndarray, truth: Mapping[str, np.ndarray]
    ) -> Localisation:
        await asyncio.sleep(self.service_s)
        if robot not in truth:
            return Localisation(None, None, "no_scene", {})
        if model not in self._models:
            self._models[model] = OverheadFixModel.of(self.scenario, self.calib.camera, self.calib, model)
        pred = self._models[model](truth[robot][None])
        if not pred.valid[0]:
            return Localisation(None, None, pred.reason_text(0), {})
        cov = pred.cov[0]
        pose = self.rng.multivariate_normal(truth[robot], cov)
        return Localisation(pose, cov, None, {"model_only": True})


def _model(cfp: dict[str, Any], sender: str) -> str:
    """The scenario robot (its LED layout) a cfp is about: ``model``, else the robot's name, else the sender."""
    return str(cfp.get("model", cfp.get("robot", sender)))


@dataclass
class _Job:
    robot: str
    model: str
    prior: np.ndarray
    truth: dict[str, np.ndarray]
    done: asyncio.Future
    queued: float


class PerceptionAgent(MemberAgent):
    """A PA of overhead camera ``camera`` (module docstring). ``calib`` is the camera's calibration (for the
    bids' model), ``locator`` does the work (:class:`RenderedLocator` or :class:`ModelLocator`)."""

    kind = "pa"

    def __init__(
        self,
        name: str,
        scenario: Scenario,
        camera: str,
        calib: Any,
        locator: Locator,
        *,
        cnp: CnpConfig | None = None,
        config: PerceptionConfig | None = None,
    ) -> None:
        super().__init__(name, ("ovr_loc_active",))
        self.scenario = scenario
        self.camera = camera
        self.calib = calib
        self.locator = locator
        self.cnp = cnp or CnpConfig()
        self.config = config or PerceptionConfig()
        self.service_s = self.config.service_s
        self.contractor: Contractor | None = None
        self._queue: asyncio.Queue[_Job] = asyncio.Queue()
        self._running = 0
        self._worker: asyncio.Task | None = None
        self.served: list[dict[str, Any]] = []
        self.notify: Callable[[dict[str, Any]], None] | None = None
        self._models: dict[str, OverheadFixModel] = {}

    def on_open(self) -> None:
        """Start the worker and the contractor before registering."""
        self._worker = asyncio.get_running_loop().create_task(self._serve())
        self.contractor = Contractor(self.endpoint, self._bid, self._work, self.cnp)

    async def close(self) -> None:
        """Stop the worker and the contractor, deregister, close."""
        await self._stop_work()
        await super().close()

    async def crash(self) -> None:
        """Stop the worker and the contractor, then stop as a killed process would (no deregister)."""
        await self._stop_work()
        await super().crash()

    async def _stop_work(self) -> None:
        if self.contractor is not None:
            await self.contractor.close()
        if self._worker is not None:
            self._worker.cancel()
            await asyncio.gather(self._worker, return_exceptions=True)

    def t_loc(self) -> float:
        """The time (s) a job awarded now would take, queue included."""
        return (self._queue.qsize() + self._running + 1) * self.service_s + 2.0 * self.config.frame_interval_s

    async def on_message(self, env: Any, addr: tuple[str, int]) -> Any:
        if self.contractor is None:
            return None
        return await self.contractor.handle(env, addr)

    async def _bid(self, deal: Deal) -> tuple[str, dict[str, Any]]:
        body = deal.cfp.body
        task = body["task"]
        model = _model(body, deal.manager)
        try:
            if model not in self._models:
                self._models[model] = OverheadFixModel.of(self.scenario, self.camera, self.calib, model)
        except KeyError:
            return "refuse", {"task": task, "reason": f"unknown robot model {model}"}
        if task != "ovr_loc_active":
            return "refuse", {"task": task, "reason": f"{self.name} does not do {task}"}
        if self._queue.qsize() + self._running >= self.config.max_queue:
            return "refuse", {"task": task, "reason": "queue full"}
        pred = self._models[model](np.asarray(body["pose"], dtype=float)[None])
        if not pred.valid[0]:
            return "refuse", {"task": task, "reason": pred.reason_text(0)}
        cov = pred.cov[0]
        return "propose", {
            "task": task,
            "cov": cov.tolist(),
            "t_loc_s": self.t_loc(),
            "area95_cm2": float(area95(cov)) * _CM2_PER_M2,
            "pose": pred.mean[0].tolist(),
        }

    async def _work(self, deal: Deal, accept: Any) -> tuple[str, dict[str, Any]]:
        body = deal.cfp.body
        done = asyncio.get_running_loop().create_future()
        job = _Job(
            str(body.get("robot", deal.manager)),
            _model(body, deal.manager),
            np.asarray(body["pose"], dtype=float),
            sim_poses(accept.body),
            done,
            clock.now(),
        )
        promised = float(deal.answer[1]["t_loc_s"]) if deal.answer else float("nan")
        if self.notify is not None:
            self.notify({"event": "awarded", "conv": deal.conv, "robot": job.robot, "t_loc_s": promised})
        self._queue.put_nowait(job)
        result: Localisation = await done
        took = clock.now() - job.queued
        record = {
            "conv": deal.conv,
            "robot": job.robot,
            "t_loc_s": promised,
            "took_s": took,
            "ok": result.reason is None,
        }
        self.served.append(record)
        if self.notify is not None:
            self.notify({"event": "served", **record})
        detail = {**result.detail, "camera": self.camera, "took_s": round(took, 4)}
        if result.reason is not None:
            return "failure", {"reason": result.reason, "detail": detail}
        cov = np.asarray(result.cov)
        return "inform", {
            "pose": np.asarray(result.pose).tolist(),
            "cov": cov.tolist(),
            "area95_cm2": float(area95(cov)) * _CM2_PER_M2,
            "t_s": round(took, 4),
            "detail": detail,
        }

    async def _serve(self) -> None:
        while True:
            job = await self._queue.get()
            self._running = 1
            try:
                await asyncio.sleep(2.0 * self.config.frame_interval_s)
                t0 = clock.now()
                try:
                    result = await self.locator(job.robot, job.model, job.prior, job.truth)
                except Exception as exc:  # the failure path, not a dead worker
                    result = Localisation(None, None, f"{type(exc).__name__}: {exc}", {})
                a = self.config.ewma
                self.service_s = (1.0 - a) * self.service_s + a * (clock.now() - t0)
                if not job.done.done():
                    job.done.set_result(result)
            finally:
                self._running = 0
