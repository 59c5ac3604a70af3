"""The agents' experiments (paper 4.3): Fig. 9, Fig. 10, the load run and the fault run.

Every agent here is a real asyncio UDP endpoint on 127.0.0.1 and every message crosses a real socket; the
agents share one process (and one :class:`vispos.agents.world.SceneRenderer` when they render).

* :func:`run_fig9`: the robot follows the scenario's mission path (:func:`planning.path.find_path`, the other
  robots' footprints as obstacles) at :attr:`Fig9Config.speed_mps`, steering by its estimate (closed loop:
  each chord is turned and driven from the ESTIMATED pose), its true motion drawn from the odometry model
  (wheel noise ``N(0, k |ds|)``, :class:`uncertainty.odometry.OdometryModel`) and its covariance propagated by
  :func:`uncertainty.odometry.propagate_step`. It asks for positioning when its 95 % area exceeds
  :attr:`Fig9Config.request_area95_cm2` (a threshold, not periodic) and at least :attr:`Fig9Config.retry_m`
  after an unsuccessful request. It stands still while positioned (simulated motion time; messages, rendering
  and the pipeline are real). Run twice on the same true trajectory noise: ``negotiation`` (smallest ellipse;
  bids over :attr:`Fig9Config.acceptable_bid_cm2` are declined and asked again later) and ``first_available``
  (the first PA in directory order that proposes).
* :func:`run_fig10`: robot A (carrying landmark 99) in a corner of the cameras' view asks for positioning
  twice from its prior: an open call (the PAs and robot B bid; the smallest wins) and a call to the robots
  only, where robot B (on-board camera) subcontracts a PA for its own pose, bids the composition and on the
  award renders, reads A's landmark and composes; the steps with their covariances and the true errors. In the
  lab a camera PA wins the open call (the cameras see every free pose well, ``docs/agents.md``).
* :func:`run_load`: N robots negotiating at once with the MODEL-ONLY PAs
  (:class:`vispos.agents.perception.ModelLocator`)
  for a duration: contracts, lost contracts, p50/p99 latency, T_loc against the measured queue time.
* :func:`run_faults`: negotiations with seeded faults (:class:`vispos.agents.faults.FaultConfig`) on every endpoint,
  MODEL-ONLY PAs: the completion rate and the Contract Net invariants (at most one award per conversation,
  every bidder exactly one accept or reject).
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import time
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from planning.path import FreeSpace, find_path
from sim.placement import footprint, is_free, sample_free_poses
from sim.scenario.model import Scenario
from uncertainty.ellipse import area95
from uncertainty.gaussian import PoseEstimate
from uncertainty.odometry import OdometryModel, propagate_step
from uncertainty.se2 import relative, wrap_angle
from vision.overhead.calibration import OverheadCalibration, default_calibration
from vispos.agents import clock
from vispos.agents.contract_net import CnpConfig, Outcome
from vispos.agents.directory import MembershipConfig
from vispos.agents.faults import FaultConfig
from vispos.agents.operator import OperatorAgent, OperatorConfig
from vispos.agents.perception import ModelLocator, PerceptionAgent, PerceptionConfig, RenderedLocator
from vispos.agents.robot import RobotAgent, RobotConfig, step_record
from vispos.agents.transport import RetryPolicy
from vispos.agents.wire import DEV_KEY
from vispos.agents.world import SceneRenderer

__all__ = [
    "FaultRun",
    "Fig9Config",
    "Fig10Config",
    "System",
    "calibrations",
    "percentile_ms",
    "run_faults",
    "run_fig9",
    "run_fig10",
    "run_load",
]

_CM2_PER_M2 = 1e4

RELIABLE_RETRY = RetryPolicy(ack_timeout_s=0.04, random_factor=1.5, backoff=1.5, max_retransmit=10)
"""The retransmission schedule of the experiments: CoAP's, with a gentler backoff and more retransmissions, so
an exchange survives 20 % loss each way (each try gets through with 0.8 * 0.8; 8 tries fail 3e-4 of the time)."""


def calibrations(
    scenario: Scenario, given: Mapping[str, OverheadCalibration] | None = None
) -> dict[str, OverheadCalibration]:
    """A calibration per overhead camera: ``given`` ones, else the shipped ones."""
    given = dict(given or {})
    return {c.name: given.get(c.name) or default_calibration(scenario.name, c.name) for c in scenario.cameras}


def area_cm2(cov: Any) -> float:
    """The 95 % ellipse area of a pose covariance (cm², eq. 15-17)."""
    return float(area95(np.asarray(cov))) * _CM2_PER_M2


def percentile_ms(values: Sequence[float], q: float) -> float | None:
    """The ``q`` percentile of seconds ``values`` in ms (None when empty)."""
    return None if not values else round(1e3 * float(np.percentile(np.asarray(values), q)), 3)


class System:
    """An OA with PAs and RAs on loopback, closed together (``async with System(...) as s``)."""

    def __init__(
        self,
        key: bytes = DEV_KEY,
        *,
        cnp: CnpConfig | None = None,
        faults: FaultConfig | None = None,
        retry: RetryPolicy | None = None,
        membership: MembershipConfig | None = None,
        operator: OperatorConfig | None = None,
    ) -> None:
        self.key = key
        self.cnp = cnp or CnpConfig()
        self.faults = faults
        self.retry = retry
        self.membership = membership
        self.oa = OperatorAgent(config=operator)
        self.pas: list[PerceptionAgent] = []
        self.ras: list[RobotAgent] = []
        self._seed = 0

    def _faults(self) -> FaultConfig | None:
        if self.faults is None:
            return None
        self._seed += 1  # each endpoint its own seeded stream
        return FaultConfig(**{**asdict(self.faults), "seed": self.faults.seed * 1000 + self._seed})

    async def __aenter__(self) -> System:
        await self.oa.start(self.key, faults=self._faults(), retry=self.retry)
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.close()

    async def close(self) -> None:
        """Close every agent, robots first."""
        for agent in [*self.ras, *self.pas]:
            with contextlib.suppress(Exception):
                await agent.close()
        await self.oa.close()

    async def add(self, agent: PerceptionAgent | RobotAgent) -> Any:
        """Start ``agent`` and register it with the OA."""
        await agent.start(
            self.key, self.oa.address, faults=self._faults(), retry=self.retry, membership=self.membership
        )
        (self.pas if isinstance(agent, PerceptionAgent) else self.ras).append(agent)
        return agent

    async def add_pas(
        self,
        scenario: Scenario,
        calibs: Mapping[str, Any],
        *,
        renderer: SceneRenderer | None = None,
        model_service_s: float = 0.01,
        seed: int = 0,
        config: PerceptionConfig | None = None,
    ) -> list[PerceptionAgent]:
        """One PA per camera: rendering ones with ``renderer``, else MODEL-ONLY ones."""
        out = []
        if renderer is not None:
            await renderer.prepare(tuple(c.name for c in scenario.cameras))
        for i, cam in enumerate(scenario.cameras):
            rng = np.random.default_rng([seed, i])
            calib = calibs[cam.name]
            locator = (
                RenderedLocator(scenario, cam.name, calib, renderer, rng)
                if renderer is not None
                else ModelLocator(scenario, calib, rng, model_service_s)
            )
            out.append(
                await self.add(
                    PerceptionAgent(f"pa_{cam.name}", scenario, cam.name, calib, locator, cnp=self.cnp, config=config)
                )
            )
        return out


# ============================================================================================== Fig. 9
@dataclass(frozen=True)
class Fig9Config:
    """Fig. 9 parameters: speed (m/s, simulated time), odometry step (m), the request threshold and the
    acceptable bid (cm², 95 % area), the distance before asking again after an unsuccessful request (m), the
    initial standard deviations (m, m, rad), the path step (m) and the Contract Net timing."""

    speed_mps: float = 0.6
    step_m: float = 0.05
    request_area95_cm2: float = 300.0
    acceptable_bid_cm2: float = 200.0
    retry_m: float = 0.3
    initial_sigma: tuple[float, float, float] = (0.01, 0.01, 0.01)
    path_step_m: float = 0.25
    bid_window_s: float = 0.3
    seed: int = 9


def mission_path(scenario: Scenario, robot: str, step: float) -> np.ndarray:
    """The mission path's samples (n, 2) for ``robot`` (a disc of its half diagonal), the other robots' footprints
    at their start poses as obstacles."""
    spec = scenario.robot(robot)
    others = [footprint(r, np.asarray(r.start)) for r in scenario.robots if r.name != spec.name]
    space = FreeSpace.from_room(scenario.room, scenario.obstacles)
    space = FreeSpace(
        space.size, (*space.polygons, *others), (*space.names, *[f"robot{i}" for i in range(len(others))])
    )
    radius = 0.5 * math.hypot(*spec.footprint)
    return find_path(space, scenario.mission.start, scenario.mission.goal, radius, step).points


@dataclass
class _Drive:
    """The simulated robot: true pose, estimate, covariance, travelled distance; wheel noise from ``rng``."""

    truth: np.ndarray
    est: np.ndarray
    P: np.ndarray
    odo: OdometryModel
    rng: np.random.Generator
    d_m: float = 0.0

    def wheels(self, ds_r: float, ds_l: float) -> None:
        """One odometry step: the truth moves by noisy wheel travels, the estimate by the nominal ones."""
        kr, kl, b = self.odo.k_r, self.odo.k_l, self.odo.wheel_base
        noisy_r = ds_r + self.rng.normal(0.0, math.sqrt(kr * abs(ds_r)))
        noisy_l = ds_l + self.rng.normal(0.0, math.sqrt(kl * abs(ds_l)))
        self.truth, _ = propagate_step(self.truth, np.zeros((3, 3)), noisy_r, noisy_l, kr, kl, b)
        self.est, self.P = propagate_step(self.est, self.P, ds_r, ds_l, kr, kl, b)
        self.d_m += 0.5 * abs(ds_r + ds_l)

    def turn(self, dphi: float) -> None:
        """Turn on the spot by ``dphi`` (rad) in steps of at most 0.1 rad."""
        n = max(1, math.ceil(abs(dphi) / 0.1))
        half = 0.5 * self.odo.wheel_base * dphi / n
        for _ in range(n):
            self.wheels(half, -half)

    def toward(self, target: np.ndarray, step: float) -> bool:
        """Turn toward ``target`` [x, y] and drive one step (at most ``step``) as the ESTIMATE says; True when
        the estimate has reached it."""
        dx, dy = target - self.est[:2]
        dist = math.hypot(dx, dy)
        if dist < 1e-6:
            return True
        self.turn(float(wrap_angle(math.atan2(dy, dx) - self.est[2])))
        ds = min(step, dist)
        self.wheels(ds, ds)
        return ds >= dist


async def _fig9_run(
    robot: RobotAgent, path: np.ndarray, config: Fig9Config, strategy: str, odo: OdometryModel
) -> dict[str, Any]:
    rng = np.random.default_rng([config.seed, 9])  # the same wheel noise for both strategies
    start = np.array([*path[0], math.atan2(*(path[1] - path[0])[::-1])])
    drive = _Drive(start.copy(), start.copy(), np.diag(np.square(config.initial_sigma)), odo, rng)
    profile: list[dict[str, float]] = []
    requests: list[dict[str, Any]] = []
    last_fail = -math.inf
    wall = 0.0

    def sample() -> None:
        err = 100.0 * float(np.hypot(*(drive.est[:2] - drive.truth[:2])))
        profile.append(
            {"d_m": round(drive.d_m, 4), "area95_cm2": round(area_cm2(drive.P), 3), "error_cm": round(err, 3)}
        )

    sample()
    for target in path[1:]:
        reached = False
        while not reached:
            reached = drive.toward(target, config.step_m)
            sample()
            if area_cm2(drive.P) <= config.request_area95_cm2 or drive.d_m - last_fail < config.retry_m:
                continue
            robot.truth = drive.truth.copy()
            robot.estimate = PoseEstimate(drive.est, drive.P)
            before = area_cm2(drive.P)
            t0 = time.perf_counter()
            outcome = await robot.position(strategy)
            wall += time.perf_counter() - t0
            requests.append(_request_record(drive, outcome, before, robot))
            if outcome.ok:
                drive.est, drive.P = robot.estimate.mean.copy(), robot.estimate.cov.copy()
                sample()
            else:
                last_fail = drive.d_m
    failed = [r for r in requests if not r["ok"] and r["reason_kind"] != "declined"]
    areas = [p["area95_cm2"] for p in profile]
    return {
        "strategy": strategy,
        "requests": len(requests),
        "failed": len(failed),
        "declined": sum(r["reason_kind"] == "declined" for r in requests),
        "successful": sum(r["ok"] for r in requests),
        "peak_area95_cm2": max(areas),
        "mean_area95_cm2": float(np.mean(areas)),
        "distance_m": round(drive.d_m, 3),
        "simulated_time_s": round(drive.d_m / config.speed_mps + wall, 3),
        "positioning_wall_s": round(wall, 3),
        "final_error_cm": profile[-1]["error_cm"],
        "profile": profile,
        "request_log": requests,
    }


def _request_record(drive: _Drive, outcome: Outcome, before: float, robot: RobotAgent) -> dict[str, Any]:
    last = outcome.attempts[-1] if outcome.attempts else None
    kind = "ok" if outcome.ok else (last.outcome if last is not None and last.outcome else "no_bids")
    return {
        "d_m": round(drive.d_m, 4),
        "xy": [round(float(v), 4) for v in drive.truth[:2]],
        "ok": outcome.ok,
        "contractor": outcome.contractor or (last.awarded if last else None),
        "reason": outcome.reason,
        "reason_kind": kind,
        "area_before_cm2": round(before, 3),
        "area_after_cm2": round(area_cm2(robot.estimate.cov), 3) if outcome.ok else None,
        "bids": {} if last is None else {k: v["area95_cm2"] for k, v in last.proposals.items()},
        "candidates": [] if last is None else list(last.candidates),
        "too_busy": [] if last is None else list(last.too_busy),
        "latency_s": outcome.latency_s,
    }


async def run_fig9(
    scenario: Scenario,
    renderer: SceneRenderer,
    calibs: Mapping[str, Any] | None = None,
    config: Fig9Config | None = None,
    robot: str | None = None,
) -> dict[str, Any]:
    """Fig. 9: the path followed twice, ``negotiation`` and ``first_available`` (module docstring)."""
    cfg = config or Fig9Config()
    spec = scenario.robot(robot)
    path = mission_path(scenario, spec.name, cfg.path_step_m)
    odo = OdometryModel.of(spec.odometry)
    await renderer.reset()
    out: dict[str, Any] = {
        "config": asdict(cfg),
        "robot": spec.name,
        "path": path.round(4).tolist(),
        "trigger": f"area95 > {cfg.request_area95_cm2} cm2 (threshold, not periodic)",
    }
    for strategy, key in (("smallest_area", "negotiation"), ("first_available", "first_available")):
        cnp = CnpConfig(
            bid_window_s=cfg.bid_window_s,
            max_bid_area95_cm2=cfg.acceptable_bid_cm2 if strategy == "smallest_area" else math.inf,
            reruns=1 if strategy == "smallest_area" else 0,
        )
        async with System(cnp=cnp, retry=RELIABLE_RETRY) as system:
            await system.add_pas(scenario, calibrations(scenario, calibs), renderer=renderer, seed=cfg.seed)
            ra = await system.add(
                RobotAgent(scenario, spec.name, PoseEstimate(np.zeros(3), np.eye(3)), np.zeros(3), cnp=cnp)
            )
            await ra.wait_for("ovr_loc_active", len(scenario.cameras))
            out[key] = await _fig9_run(ra, path, cfg, strategy, odo)
    return out


# ============================================================================================== Fig. 10
@dataclass(frozen=True)
class Fig10Config:
    """Fig. 10 set-up: robot A (the landmark carrier) in a corner of the cameras' view, robot B (on-board
    camera) at ``b_distance_m`` from A (centre to centre) on the bearing ``b_bearing_deg`` from A, facing A's
    landmark; the prior standard deviations (m, m, deg) of A and B; the bid window (s); the grace (s) B's result
    has beyond ``T_loc x result_slack`` (B contracts a PA that renders a pair, then renders its own frame and runs
    the landmark pipeline: at 1 s its result came too late on the 2-core machine beside the test suite)."""

    a_xy: tuple[float, float] = (9.5, 5.2)
    b_distance_m: float = 1.4
    b_bearing_deg: float = -137.5
    a_sigma: tuple[float, float, float] = (0.05, 0.05, 3.0)
    b_sigma: tuple[float, float, float] = (0.03, 0.03, 2.0)
    bid_window_s: float = 1.0
    result_grace_s: float = 4.0
    seed: int = 10


def fig10_poses(scenario: Scenario, config: Fig10Config, a: str, b: str) -> tuple[np.ndarray, np.ndarray]:
    """True poses of A (its rear landmark facing B) and B (its camera axis through A's landmark centre)."""
    bearing = math.radians(config.b_bearing_deg)
    b_xy = np.asarray(config.a_xy) + config.b_distance_m * np.array([math.cos(bearing), math.sin(bearing)])
    a_pose = np.array([*config.a_xy, float(wrap_angle(bearing - math.pi))])
    a_spec = scenario.robot(a)
    rear = a_pose[:2] + (-a_spec.footprint[0] / 2.0) * np.array([math.cos(a_pose[2]), math.sin(a_pose[2])])
    b_pose = np.array([*b_xy, math.atan2(rear[1] - b_xy[1], rear[0] - b_xy[0])])
    for name, pose in ((a, a_pose), (b, b_pose)):
        if not is_free(scenario, scenario.robot(name), pose):
            raise ValueError(
                f"fig10: robot {name} at {pose.round(3).tolist()} is not in free space; change Fig10Config"
            )
    return a_pose, b_pose


def _prior(truth: np.ndarray, sigma_m_m_deg: tuple[float, float, float], rng: np.random.Generator) -> PoseEstimate:
    sd = np.array([sigma_m_m_deg[0], sigma_m_m_deg[1], math.radians(sigma_m_m_deg[2])])
    return PoseEstimate(truth + rng.normal(0.0, sd), np.diag(sd**2))


def _true_error(step: dict[str, Any], truth: np.ndarray) -> dict[str, Any]:
    if "pose" not in step:
        return step
    e = np.asarray(step["pose"]) - truth
    e[2] = wrap_angle(e[2])
    return {
        **step,
        "true_error_cm": round(100.0 * float(np.hypot(e[0], e[1])), 3),
        "true_error_deg": round(math.degrees(float(e[2])), 4),
    }


async def run_fig10(
    scenario: Scenario,
    renderer: SceneRenderer,
    calibs: Mapping[str, Any] | None = None,
    config: Fig10Config | None = None,
) -> dict[str, Any]:
    """Fig. 10: cooperative positioning of robot A by robot B (module docstring)."""
    cfg = config or Fig10Config()
    carriers = [r.name for r in scenario.robots if r.landmark_id is not None]
    if not carriers:
        raise ValueError("fig10 needs a robot with a landmark_id in the scenario")
    a = carriers[0]
    b = next(r.name for r in scenario.robots if r.name != a)
    a_pose, b_pose = fig10_poses(scenario, cfg, a, b)
    rng = np.random.default_rng(cfg.seed)
    cnp = CnpConfig(bid_window_s=cfg.bid_window_s, reruns=1, result_grace_s=cfg.result_grace_s)
    async with System(cnp=cnp, retry=RELIABLE_RETRY) as system:
        await system.add_pas(scenario, calibrations(scenario, calibs), renderer=renderer, seed=cfg.seed)
        await renderer.prepare(onboard=(b,))
        await system.add(
            RobotAgent(
                scenario,
                b,
                _prior(b_pose, cfg.b_sigma, rng),
                b_pose,
                renderer=renderer,
                rng=np.random.default_rng([cfg.seed, 2]),
                cnp=cnp,
                config=RobotConfig(),
            )
        )
        ra_a = await system.add(RobotAgent(scenario, a, _prior(a_pose, cfg.a_sigma, rng), a_pose, cnp=cnp))
        await ra_a.wait_for("ovr_loc_active", len(scenario.cameras))
        await ra_a.wait_for("cam_loc_active", 1)
        prior_a = ra_a.estimate
        open_call = await ra_a.position("smallest_area")
        after_open = ra_a.estimate
        ra_a.estimate = prior_a
        outcome = await ra_a.position("smallest_area", tasks=("cam_loc_active",))
    first_open = open_call.attempts[0]
    truths = {"own": b_pose, "relative": relative(a_pose, b_pose)}

    def checked(step: dict[str, Any]) -> dict[str, Any]:
        return _true_error(step, truths.get(step["step"].split("_")[0], a_pose))

    bids = {name: {**v, "steps": [checked(s) for s in v.get("steps", [])]} for name, v in first_open.proposals.items()}
    steps = [checked(s) for s in (outcome.result or {}).get("steps", [])]
    final = _true_error(step_record("a_merged", ra_a.estimate), a_pose)
    return {
        "config": asdict(cfg),
        "robot_a": a,
        "robot_b": b,
        "true_pose_a": a_pose.tolist(),
        "true_pose_b": b_pose.tolist(),
        "a_prior": _true_error(step_record("a_prior", prior_a), a_pose),
        "bids": bids,
        "awarded": outcome.contractor,
        "ok": outcome.ok,
        "reason": outcome.reason,
        "steps": steps,
        "a_after_merge": final,
        "attempts": [x.to_dict() for x in outcome.attempts],
        "latency_s": outcome.latency_s,
        "open_call": {
            "awarded": open_call.contractor,
            "ok": open_call.ok,
            "a_after_merge": _true_error(step_record("a_merged", after_open), a_pose),
            "attempts": [x.to_dict() for x in open_call.attempts],
        },
    }


# ============================================================================================== load, faults
def _free_in_view(scenario: Scenario, n: int, rng: np.random.Generator) -> np.ndarray:
    """``n`` free poses of the first robot spread over the cameras' fields of view (50 deg off axis)."""
    spec = scenario.robot()
    per = [
        sample_free_poses(
            scenario, spec, math.ceil(n / len(scenario.cameras)), rng, camera=cam, max_off_axis=math.radians(50.0)
        )
        for cam in scenario.cameras
    ]
    return np.concatenate(per)[:n]


async def _clones(
    system: System, scenario: Scenario, n: int, rng: np.random.Generator, cnp: CnpConfig
) -> list[RobotAgent]:
    """``n`` robots (copies of the scenario's first robot, named ``robot_i``) at free poses in view."""
    spec = scenario.robot()
    out = []
    for i, pose in enumerate(_free_in_view(scenario, n, rng)):
        prior = PoseEstimate(pose + rng.normal(0.0, [0.03, 0.03, 0.03]), np.diag([9e-4, 9e-4, 9e-4]))
        out.append(await system.add(RobotAgent(scenario, spec.name, prior, pose, cnp=cnp, name=f"robot_{i}")))
    for robot in out:
        await robot.wait_for("ovr_loc_active", len(scenario.cameras))
    return out


def _invariants(system: System, outcomes: Sequence[Outcome]) -> dict[str, Any]:
    """The Contract Net invariants over every conversation, from the contractors' records: at most one accept
    per conversation; every proposal got exactly one accept or reject."""
    accepts: dict[str, int] = {}
    undecided, doubled = [], []
    for pa in system.pas:
        for conv, deal in pa.contractor.deals.items():
            accepts[conv] = accepts.get(conv, 0) + deal.decisions.count("accept")
            if deal.answer is not None and deal.answer[0] == "propose":
                if not deal.decisions:
                    undecided.append(conv)
                elif len(deal.decisions) > 1:
                    doubled.append(conv)
    multi = sorted(c for c, k in accepts.items() if k > 1)
    return {
        "conversations": len(accepts),
        "multiple_awards": len(multi),
        "proposals_undecided": len(undecided),
        "proposals_decided_twice": len(doubled),
        "bad_conversations": sorted({*multi, *undecided, *doubled}),
        "negotiations": len(outcomes),
    }


async def run_load(
    scenario: Scenario,
    calibs: Mapping[str, Any] | None = None,
    *,
    robots: int = 8,
    duration_s: float = 60.0,
    seed: int = 11,
    service_s: float = 0.05,
    bid_window_s: float = 0.3,
    record: list[dict[str, Any]] | None = None,
) -> dict[str, Any]:
    """``robots`` robots negotiating at once with MODEL-ONLY PAs (``service_s`` per job) for ``duration_s``;
    ``record``, if given, receives every job's record as its PA served it (``t_loc_s`` promised, ``took_s``)."""
    cnp = CnpConfig(bid_window_s=bid_window_s, max_t_loc_s=10.0, reruns=1)
    rng = np.random.default_rng(seed)
    outcomes: list[Outcome] = []
    async with System(cnp=cnp, retry=RELIABLE_RETRY) as system:
        await system.add_pas(
            scenario,
            calibrations(scenario, calibs),
            model_service_s=service_s,
            seed=seed,
            config=PerceptionConfig(service_s=service_s, frame_interval_s=0.0),
        )
        fleet = await _clones(system, scenario, robots, rng, cnp)
        end = clock.now() + duration_s

        async def loop(robot: RobotAgent) -> None:
            while clock.now() < end:
                outcomes.append(await robot.position("smallest_area"))

        t0 = clock.now()
        await asyncio.gather(*(loop(r) for r in fleet))
        wall = clock.now() - t0
        served = [s for pa in system.pas for s in pa.served]
        if record is not None:
            record.extend(served)
        invariants = _invariants(system, outcomes)
    awarded = [a for o in outcomes for a in o.attempts if a.awarded is not None]
    lost = [a for a in awarded if a.outcome not in ("inform", "failure")]
    t_loc = np.array([s["t_loc_s"] for s in served])
    took = np.array([s["took_s"] for s in served])
    latencies = [o.latency_s for o in outcomes if o.ok]
    return {
        "robots": robots,
        "pas": len(scenario.cameras),
        "duration_s": round(wall, 3),
        "service_s": service_s,
        "negotiations": len(outcomes),
        "completed": sum(o.ok for o in outcomes),
        "contracts_awarded": len(awarded),
        "lost_contracts": len(lost),
        "lost_detail": [a.to_dict() for a in lost[:5]],
        "latency_p50_ms": percentile_ms(latencies, 50),
        "latency_p99_ms": percentile_ms(latencies, 99),
        "t_loc_mean_s": round(float(t_loc.mean()), 4) if t_loc.size else None,
        "took_mean_s": round(float(took.mean()), 4) if took.size else None,
        "t_loc_vs_took_corr": round(float(np.corrcoef(t_loc, took)[0, 1]), 4) if t_loc.size > 2 else None,
        "t_loc_idle_s": round(service_s, 4),
        "invariants": invariants,
    }


@dataclass(frozen=True)
class FaultRun:
    """A fault run: ``negotiations`` in total by ``robots`` concurrent robots, with ``faults`` on every endpoint."""

    negotiations: int = 1000
    robots: int = 20
    faults: FaultConfig = field(default_factory=lambda: FaultConfig(loss=0.2, seed=7))
    bid_window_s: float = 0.5
    service_s: float = 0.005


async def run_faults(
    scenario: Scenario,
    calibs: Mapping[str, Any] | None = None,
    run: FaultRun | None = None,
    record: list[Outcome] | None = None,
) -> dict[str, Any]:
    """Negotiations under injected faults with MODEL-ONLY PAs. A negotiation completed correctly when it ended
    as the protocol says it must -- a result merged, or a reported fallback (under loss a result that does not
    come by its deadline is a correct outcome) -- and the invariants hold in each of its conversations;
    ``results`` counts those that merged a result. ``record``, if given, receives every :class:`Outcome`."""
    run = run or FaultRun()
    cnp = CnpConfig(bid_window_s=run.bid_window_s, reruns=1, message_timeout_s=2.0)
    rng = np.random.default_rng(run.faults.seed)
    outcomes: list[Outcome] = []
    system = System(
        cnp=cnp,
        faults=run.faults,
        retry=RELIABLE_RETRY,
        membership=MembershipConfig(heartbeat_s=0.5, request_timeout_s=1.0),
        operator=OperatorConfig(ttl_s=5.0),
    )
    async with system:
        await system.add_pas(
            scenario,
            calibrations(scenario, calibs),
            model_service_s=run.service_s,
            seed=run.faults.seed,
            config=PerceptionConfig(service_s=run.service_s, frame_interval_s=0.0),
        )
        fleet = await _clones(system, scenario, run.robots, rng, cnp)
        per = [run.negotiations // run.robots + (i < run.negotiations % run.robots) for i in range(run.robots)]
        t0 = clock.now()

        async def loop(robot: RobotAgent, n: int) -> None:
            for _ in range(n):
                outcomes.append(await robot.position("smallest_area"))

        await asyncio.gather(*(loop(r, n) for r, n in zip(fleet, per, strict=True)))
        wall = clock.now() - t0
        await asyncio.sleep(cnp.message_timeout_s)  # let the last rejects settle
        invariants = _invariants(system, outcomes)
        counters = {
            "sent": sum(a.endpoint.counters["sent"] for a in [*system.pas, *system.ras]),
            "retransmitted": sum(a.endpoint.counters["retransmitted"] for a in [*system.pas, *system.ras]),
        }
    bad = set(invariants["bad_conversations"])
    ended = [o for o in outcomes if o.ok or (o.reason or "").startswith("fallback after ")]
    correct = [o for o in ended if not any(a.conv in bad for a in o.attempts)]
    if record is not None:
        record.extend(outcomes)
    return {
        "negotiations": len(outcomes),
        "completed_correctly": len(correct),
        "completion_rate": round(len(correct) / max(len(outcomes), 1), 5),
        "results": sum(o.ok for o in outcomes),
        "result_rate": round(sum(o.ok for o in outcomes) / max(len(outcomes), 1), 5),
        "fallbacks": sum(not o.ok for o in outcomes),
        "reruns": sum(len(o.attempts) - 1 for o in outcomes),
        "faults": asdict(run.faults),
        "wall_s": round(wall, 3),
        "latency_p50_ms": percentile_ms([o.latency_s for o in outcomes if o.ok], 50),
        "latency_p99_ms": percentile_ms([o.latency_s for o in outcomes if o.ok], 99),
        "invariants": {k: v for k, v in invariants.items() if k != "bad_conversations"},
        "failure_reasons": sorted({o.reason for o in outcomes if not o.ok}),
        "datagrams": counters,
    }
