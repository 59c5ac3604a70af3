"""The robot agent (RA): manager of its own positioning, contractor for cooperative positioning (paper 4.2-4.3).

As a MANAGER (:meth:`RobotAgent.position`) the robot calls the agents able to localise it -- the PAs
(``ovr_loc_active``; the robot has LEDs: ``ovr_loc_passive``) and, when it carries a landmark
(``cam_loc_passive``), the robots with an on-board camera (``cam_loc_active``) -- with its current estimate,
awards by the Contract Net (:mod:`vispos.agents.contract_net`) and merges the result into its estimate (static
Kalman fusion, eq. 23, :meth:`uncertainty.gaussian.PoseEstimate.merge`). The award carries the robot's TRUE
pose in the ``sim`` field (:mod:`vispos.agents.world`).

As a CONTRACTOR for ``cam_loc_active`` (Fig. 10: robot B localises robot A by the landmark A carries):

* bid: B first calls the PAs for ITS OWN pose (a sub-negotiation; B is then a manager on the positioning
  topic and refuses other positioning calls) and keeps the best bid open; the predicted own estimate is the
  information-form merge of its estimate with that bid. The relative fix is predicted by the sheet
  estimator's fix model (:class:`sim.fix_models.LandmarkFixModel`) at B's pose in A's frame (from the two
  estimates), with the sheet's pose on A (:func:`vispos.agents.world.carried_landmark`). A's global pose is
  ``X_A = X_B (+) (-)Z`` (``Z`` = B's pose in A's frame), so the bid's covariance is the first-order
  compounding of the two steps (``docs/conventions.md``, compounding; :meth:`PoseEstimate.compound` and
  :meth:`PoseEstimate.inverse`).
* work: B awards its sub-contract (or releases it when not awarded), merges the PA's result into its own
  estimate, renders its on-board frame with both bodies at their true poses, runs the landmark pipeline
  (:func:`vision.landmark.detect.detect_landmarks`, with the sheet's pose in A's frame as the known landmark
  pose, so the pipeline returns ``Z``), and composes ``X_A`` with the uncertainty of both steps. The inform
  carries the steps (``steps``) for Fig. 10.
"""

from __future__ import annotations

import asyncio
import time
from collections.abc import Collection
from dataclasses import dataclass
from typing import Any

import numpy as np

from sim.fix_models import LandmarkFixModel, onboard_noise, onboard_response
from sim.scenario.model import Landmark, Scenario
from sim.testbed import onboard_intrinsics
from uncertainty.ellipse import area95
from uncertainty.gaussian import PoseEstimate
from uncertainty.onboard_camera import CameraMount
from uncertainty.se2 import relative
from uncertainty.sheet_errors import SheetModel, SheetSystematics
from vision.landmark.detect import detect_landmarks
from vision.landmark.layout import DEFAULT_LAYOUT
from vispos.agents import clock
from vispos.agents.contract_net import TOPIC_POSITIONING, CnpConfig, Contractor, Deal, Manager, Outcome
from vispos.agents.directory import AgentInfo, MemberAgent
from vispos.agents.world import SceneRenderer, carried_landmark, sim_field, sim_poses

__all__ = ["RobotAgent", "RobotConfig", "step_record"]

_CM2_PER_M2 = 1e4


@dataclass(frozen=True)
class RobotConfig:
    """``camera_service_s``: the robot's estimate of one on-board landmark fix (render/grab + pipeline), added
    to the PA's T_loc in a cooperative bid; ``sub_window_fraction``: the share of the caller's remaining bid
    window a sub-negotiation may use; ``sigma_px``: the paper's landmark model's primary uncertainty (pixels),
    reported beside the sheet estimator's in the detection's diagnostics."""

    camera_service_s: float = 1.0
    sub_window_fraction: float = 0.5
    sigma_px: float = 1.0


def step_record(step: str, estimate: PoseEstimate, **extra: Any) -> dict[str, Any]:
    """One step of a cooperative positioning (JSON-ready): its name, pose, covariance and 95 % area (cm²)."""
    return {
        "step": step,
        "pose": estimate.mean.tolist(),
        "cov": estimate.cov.tolist(),
        "area95_cm2": float(area95(estimate.cov)) * _CM2_PER_M2,
        **extra,
    }


def _predicted_merge(prior: PoseEstimate, cov: np.ndarray) -> PoseEstimate:
    """The estimate a measurement of covariance ``cov`` would leave (information form; the mean is kept)."""
    info = np.linalg.inv(prior.cov) + np.linalg.inv(cov)
    return PoseEstimate(prior.mean, np.linalg.inv(info))


class RobotAgent(MemberAgent):
    """An RA for scenario robot ``robot`` (module docstring). ``estimate``: its initial pose estimate; ``truth``:
    its true pose (the simulator's; the experiments move it); ``renderer``: the testbed it renders its on-board
    camera in (None: it offers no ``cam_loc_active``)."""

    kind = "ra"

    def __init__(
        self,
        scenario: Scenario,
        robot: str,
        estimate: PoseEstimate,
        truth: np.ndarray,
        *,
        renderer: SceneRenderer | None = None,
        rng: np.random.Generator | None = None,
        cnp: CnpConfig | None = None,
        config: RobotConfig | None = None,
        name: str | None = None,
    ) -> None:
        self.scenario = scenario
        self.spec = scenario.robot(robot)
        tasks = ["ovr_loc_passive"]
        if renderer is not None:
            tasks.append("cam_loc_active")
        if self.spec.landmark_id is not None:
            tasks.append("cam_loc_passive")
        super().__init__(name or self.spec.name, tasks)
        self.estimate = estimate
        self.truth = np.asarray(truth, dtype=float)
        self.renderer = renderer
        self.rng = rng or np.random.default_rng(0)
        self.cnp = cnp or CnpConfig()
        self.config = config or RobotConfig()
        self.manager: Manager | None = None
        self.contractor: Contractor | None = None

    def on_open(self) -> None:
        """Set up the manager and contractor roles before registering."""
        self.manager = Manager(self.endpoint, self.cnp)
        self.contractor = Contractor(
            self.endpoint, self._bid, self._work, self.cnp, busy=self._busy, on_close=self._release_sub
        )

    async def close(self) -> None:
        """Stop the contractor's work, deregister, close."""
        if self.contractor is not None:
            await self.contractor.close()
        await super().close()

    async def on_message(self, env: Any, addr: tuple[str, int]) -> Any:
        if env.type in ("inform", "failure"):
            return self.manager.handle(env)
        return await self.contractor.handle(env, addr)

    def _busy(self, topic: str) -> str | None:
        return "manager negotiating this topic" if self.manager.negotiating(topic) else None

    # ------------------------------------------------------------------ manager
    def candidates(self, excluded: set[str]) -> list[tuple[AgentInfo, str]]:
        """``(agent, task)`` pairs able to localise this robot, in directory order, without ``excluded``."""
        skip = excluded | {self.name}
        pairs = [(a, "ovr_loc_active") for a in self.view.able("ovr_loc_active", skip)]
        if "cam_loc_passive" in self.tasks:
            pairs += [(a, "cam_loc_active") for a in self.view.able("cam_loc_active", skip)]
        return pairs

    def cfp_body(self) -> dict[str, Any]:
        """The call for proposals: who is to be localised and its current estimate."""
        return {
            "robot": self.name,
            "model": self.spec.name,
            "pose": self.estimate.mean.tolist(),
            "cov": self.estimate.cov.tolist(),
        }

    async def position(self, strategy: str = "smallest_area", tasks: Collection[str] | None = None) -> Outcome:
        """Negotiate a positioning and merge the result into :attr:`estimate` (unchanged on the fallback); with
        ``tasks``, only the candidates offering one of them are called."""

        def candidates(excluded: set[str]) -> list[tuple[AgentInfo, str]]:
            return [(a, t) for a, t in self.candidates(excluded) if tasks is None or t in tasks]

        outcome = await self.manager.negotiate(
            TOPIC_POSITIONING,
            candidates,
            self.cfp_body(),
            strategy=strategy,
            award_body=sim_field({self.name: self.truth}),
        )
        if outcome.ok:
            self.estimate = self.estimate.merge(outcome.estimate)
        return outcome

    # ------------------------------------------------------------------ contractor (cam_loc_active)
    def _relative_prediction(
        self, target: PoseEstimate, own: PoseEstimate, X_L: np.ndarray, landmark_z: float, landmark_id: int
    ) -> Any:
        size = (DEFAULT_LAYOUT.sheet_width, DEFAULT_LAYOUT.sheet_height)
        sheet = Landmark(landmark_id, (float(X_L[0]), float(X_L[1]), float(landmark_z)), float(X_L[2]), size)
        Z = relative(target.mean, own.mean)
        return Z, LandmarkFixModel.of(self.scenario, sheet, self.spec.name)(Z[None])

    async def _bid(self, deal: Deal) -> tuple[str, dict[str, Any]]:
        body = deal.cfp.body
        task = body["task"]
        if task != "cam_loc_active" or self.renderer is None:
            return "refuse", {"task": task, "reason": f"{self.name} does not do {task}"}
        target_name = str(body.get("robot", deal.manager))
        try:
            target_spec = self.scenario.robot(target_name)
            X_L, landmark_z = carried_landmark(target_spec)
        except (KeyError, ValueError) as exc:
            return "refuse", {"task": task, "reason": str(exc)}
        target = PoseEstimate(body["pose"], body["cov"])
        remaining = deal.cfp.deadline - clock.wall() if deal.cfp.deadline else self.cnp.bid_window_s
        window = max(0.0, remaining) * self.config.sub_window_fraction
        sub = await self.manager.announce(
            TOPIC_POSITIONING,
            [(a, "ovr_loc_active") for a in self.view.able("ovr_loc_active", {self.name})],
            self.cfp_body(),
            window_s=window,
        )
        winner, _reason = sub.choose("smallest_area")
        own = self.estimate if winner is None else _predicted_merge(self.estimate, winner.cov)
        Z, pred = self._relative_prediction(target, own, X_L, landmark_z, int(target_spec.landmark_id))
        if not pred.valid[0]:
            await sub.cancel("not awarded")
            return "refuse", {"task": task, "reason": "the landmark on the robot is not in view of the camera"}
        z = PoseEstimate(Z, pred.cov[0])
        composed = own.compound(z.inverse())
        deal.context.update(
            sub=sub,
            winner=winner,
            target=target_name,
            X_L=X_L,
            landmark_z=landmark_z,
            landmark_id=target_spec.landmark_id,
        )
        steps = [
            step_record("own_estimate", self.estimate),
            step_record(
                "own_after_pa_bid",
                own,
                contractor=None if winner is None else winner.bidder,
                pa_bid_area95_cm2=None if winner is None else winner.area95_cm2,
            ),
            step_record("relative_predicted", z),
            step_record("composed_predicted", composed),
        ]
        t_loc = (0.0 if winner is None else winner.t_loc_s) + self.config.camera_service_s
        return "propose", {
            "task": task,
            "cov": composed.cov.tolist(),
            "t_loc_s": t_loc,
            "area95_cm2": float(area95(composed.cov)) * _CM2_PER_M2,
            "pose": composed.mean.tolist(),
            "steps": steps,
        }

    async def _release_sub(self, deal: Deal) -> None:
        sub = deal.context.get("sub")
        if sub is not None:
            await sub.cancel("not awarded")

    async def _work(self, deal: Deal, accept: Any) -> tuple[str, dict[str, Any]]:
        ctx = deal.context
        truth = {**sim_poses(accept.body), self.name: self.truth}
        steps = [step_record("own_estimate", self.estimate)]
        winner = ctx["winner"]
        if winner is not None:
            answer, outcome = await ctx["sub"].award(winner, sim_field(truth))
            if outcome == "inform" and answer is not None:
                measured = PoseEstimate.from_dict(answer)
                steps.append(step_record("own_pa_result", measured, contractor=winner.bidder))
                self.estimate = self.estimate.merge(measured)
            else:
                steps.append({"step": "own_pa_result", "contractor": winner.bidder, "failed": outcome})
        own = self.estimate
        steps.append(step_record("own_merged", own, true_pose=self.truth.tolist()))
        image, render_s = await self.renderer.onboard_frame(self.name, truth, self.rng)
        cam = self.spec.camera
        t0 = time.perf_counter()
        model = SheetModel(
            onboard_noise(self.scenario, self.spec.name),
            SheetSystematics(edge_offset_px=self.scenario.onboard_sensor.edge_offset_px),
            response=onboard_response(self.scenario, self.spec.name),
        )
        result = await asyncio.to_thread(
            detect_landmarks,
            image,
            onboard_intrinsics(self.scenario, self.name),
            cam.pixel_pitch,
            cam.focal,
            CameraMount.of(cam),
            {ctx["landmark_id"]: [*ctx["X_L"], ctx["landmark_z"]]},
            DEFAULT_LAYOUT,
            sigma_px=self.config.sigma_px,
            sheet_model=model,
        )
        found = [d for d in result.detections if d.id == ctx["landmark_id"] and d.pose is not None]
        detail = {"render_s": round(render_s, 4), "pipeline_s": round(time.perf_counter() - t0, 4)}
        if not found:
            return "failure", {"reason": f"landmark {ctx['landmark_id']} not found ({result.reason})", "detail": detail}
        z = PoseEstimate(found[0].pose, found[0].cov)
        steps.append(step_record("relative_measured", z))
        composed = own.compound(z.inverse())
        steps.append(step_record("composed", composed))
        return "inform", {
            "pose": composed.mean.tolist(),
            "cov": composed.cov.tolist(),
            "area95_cm2": float(area95(composed.cov)) * _CM2_PER_M2,
            "steps": steps,
            "detail": detail,
        }
