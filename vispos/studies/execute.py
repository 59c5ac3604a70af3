"""Closed-loop execution of a positioning strategy in the testbed (paper 5.4, Fig. 15).

The robot drives the planned path sample by sample, kinematically (no physics):

* Motion: the planner's model (``planning.graph.build_action_graph``), step by step, in closed loop. At a
  path sample the robot turns on the spot from the chord bearing it arrived with to the path's heading there
  (the pass turn), or, where the plan acts, straight to the action's heading; it leaves a sample by turning
  from the path's heading to the next chord's bearing and drives the chord's length on an arc that steers
  its ESTIMATE back onto the chord's line (pure pursuit of the point :data:`LOOKAHEAD_M` ahead; on the
  line the arc is the planner's straight segment, and an arc adds no wheel travel beyond the chord's, so no
  odometry noise beyond it, unlike a turn on the spot back to the path). The turns are the planner's,
  open loop: the estimate's heading error is the arcs' to remove. All commands are wheel travels
  ``(ds_r, ds_l)``: the estimate is dead-reckoned from them and its covariance propagated by the model
  (``uncertainty.odometry.propagate_step`` in :data:`SUBSTEPS` sub-steps, ``turn_q`` for turns,
  docs/odometry.md); the TRUE pose performs the same travels with noise drawn from the same model, each
  wheel's travel ``ds`` getting ``N(0, k |ds|)`` (``k_r``, ``k_l``) per sub-step. The start: estimate = the
  nominal start with ``c0``, truth = estimate + ``N(0, c0)``.
* Actions. At a planned node (or when the simple strategy decides, online, from the executed covariance:
  :class:`planning.simple.SimplePolicy`) the robot turns to the action's heading (a landmark) and takes
  the fix with the REAL pipelines on rendered frames: overhead, the LED on/off pair of the region of
  interest predicted from the ESTIMATE (``vision.overhead.leds.pipeline_roi``), rendered by
  ``sim.testbed.Testbed.overhead_pair`` at the true pose (sensor effects on) and located by
  ``vision.overhead.leds.locate_robot`` with the camera's shipped calibration and the estimate as prior;
  landmark, ``Testbed.onboard_frame`` + ``vision.landmark.detect.detect_landmarks`` (the target id's
  detection). A fix is fused with the covariance the pipeline reports, its per-frame and systematic parts apart:
  the estimate keeps one bias state per aid, so that two fixes of one camera or landmark share its systematic
  error (:class:`uncertainty.shared_bias.SharedBias`; with ``shared_bias=False`` every fix is merged as
  independent, eq. 23); a failed action costs its time and leaves the estimate, and after a failed planned
  action the robot plans again from its belief (:class:`Replanner`). The turn to the action's
  heading is the estimate's (the camera must face the landmark); after the sample's actions the robot turns
  by the planner's amount from the last action's heading to the path's.
* Record (:class:`Execution`): per path sample on arrival and after every action: ``s_m``, the predicted
  95 % area of the estimate, the true position and heading errors, whether the true position is inside the
  predicted 95 % ellipse (``e_xy^T C_xy^-1 e_xy <= 5.99``), the NEES (3 dof) and the cumulative cost.

The scenario's other robots are parked outside the room during execution (the path planner does not
know them, and they would stand in the path and in the frames). Randomness: one generator for the odometry
noise and one for the frames, both from the seed passed in.
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
from collections.abc import Iterator, Sequence
from dataclasses import asdict, dataclass, field
from typing import Any, Protocol

import numpy as np

from planning.actions import single_aids
from planning.graph import jsonable_aid
from planning.search import PlanResult
from planning.simple import SimplePolicy, SimpleResult
from sim.systematics import overhead_systematics
from sim.testbed import Testbed
from uncertainty.ellipse import chi2_quantile_2dof
from uncertainty.gaussian import PoseEstimate
from uncertainty.odometry import OdometryModel, propagate_step, step_jacobians, step_noise, turn_q
from uncertainty.se2 import wrap_angle
from uncertainty.shared_bias import SharedBias, symmetric_sqrt
from vision.landmark.layout import DEFAULT_LAYOUT
from vision.overhead.leds import LedPipelineConfig, locate_robot, pipeline_roi
from vispos.progress import progress
from vispos.studies.landmark_eval import onboard_detector
from vispos.studies.planning_problem import PlanningProblem, run_method

__all__ = [
    "LOOKAHEAD_M",
    "SUBSTEPS",
    "Execution",
    "Executor",
    "Fix",
    "FixSource",
    "ModelFixes",
    "PlannedAction",
    "Replanner",
    "execute",
    "planned_actions",
    "run_both",
    "wilson_interval",
]

SUBSTEPS = 20
LOOKAHEAD_M = 1.0
PARK = np.array([100.0, 100.0, 0.0])
_K95 = chi2_quantile_2dof(0.95)


@dataclass(frozen=True)
class PlannedAction:
    """An action of a planned sequence: path sample index, node id, type, aid, heading (None: path
    heading) and cost (s, turning included)."""

    sample: int
    node: int | None
    type: str
    aid: Any
    heading: float | None
    cost_s: float


def planned_actions(problem: PlanningProblem, result: PlanResult) -> list[PlannedAction]:
    """The planned sequence as actions at path samples (a node's sample: the path sample at its ``s_m``)."""
    s = np.asarray(problem.path.s)
    out = []
    for nid in result.actions:
        nd = problem.graph.node(nid)
        i = int(np.argmin(np.abs(s - nd.s_m)))
        heading = None if nd.type == "overhead" else float(nd.pose[2])
        out.append(PlannedAction(i, nid, nd.type, nd.aid, heading, nd.cost_s))
    return out


@dataclass
class Execution:
    """The record of one closed-loop run: ``rows`` (dicts: ``event`` "start" / "arrive" / "action",
    ``sample``, ``s_m``, ``area95_cm2``, ``err_xy_m``, ``err_theta_rad``, ``inside95``, ``nees``,
    ``cost_s`` cumulative, and for actions ``type``, ``aid``, ``ok``, ``reason``, ``fix_area95_cm2``),
    ``replans`` (after each failed planned action: ``sample``, the failed ``type`` and ``aid``, ``ok`` whether a
    plan was found from there, its ``actions`` and ``expected_cost_s``), ``truth``/``estimate`` poses and ``cov``
    covariances at the rows."""

    strategy: str
    cmax_cm2: float
    rows: list[dict[str, Any]] = field(default_factory=list)
    replans: list[dict[str, Any]] = field(default_factory=list)
    truth: list[list[float]] = field(default_factory=list)
    estimate: list[list[float]] = field(default_factory=list)
    cov: list[list[list[float]]] = field(default_factory=list)

    def arrivals(self) -> list[dict[str, Any]]:
        """The rows on arrival at the path samples (and the start)."""
        return [r for r in self.rows if r["event"] in ("start", "arrive")]

    def summary(self) -> dict[str, Any]:
        """Totals: cost, actions and failed ones, max predicted area on arrival, samples above C_max, the
        fraction of truths inside the predicted 95 % ellipse (arrival rows) with its binomial 95 % interval
        (Wilson; the samples of one run are correlated, so it is optimistic),
        mean NEES, RMS position error."""
        arr = self.arrivals()
        acts = [r for r in self.rows if r["event"] == "action"]
        inside = np.array([r["inside95"] for r in arr], dtype=float)
        n = len(inside)
        frac = float(inside.mean()) if n else float("nan")
        areas = np.array([r["area95_cm2"] for r in arr])
        return {
            "strategy": self.strategy,
            "cost_s": self.rows[-1]["cost_s"] if self.rows else 0.0,
            "actions": len(acts),
            "failed_actions": sum(not r["ok"] for r in acts),
            "max_area95_cm2": float(areas.max()) if n else float("nan"),
            "samples_above_cmax": int(np.sum(areas > self.cmax_cm2)),
            "samples": n,
            "inside95_fraction": frac,
            "inside95_interval": wilson_interval(int(inside.sum()), n),
            "mean_nees": float(np.mean([r["nees"] for r in arr])) if n else float("nan"),
            "rms_error_xy_cm": 100.0 * float(np.sqrt(np.mean([r["err_xy_m"] ** 2 for r in arr])))
            if n
            else float("nan"),
            "failures": sorted({str(r["reason"]) for r in acts if not r["ok"]}),
            "replans": len(self.replans),
        }

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready record (rows, poses, covariances and the summary)."""
        return {**asdict(self), "summary": self.summary()}


def wilson_interval(k: int, n: int, z: float = 1.96) -> list[float]:
    """Wilson score interval of a binomial proportion ``k / n`` (docs/consistency.md); NaNs for ``n = 0``."""
    if n == 0:
        return [float("nan"), float("nan")]
    p = k / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return [0.0 if k == 0 else centre - half, 1.0 if k == n else centre + half]  # exact at the ends


@dataclass(frozen=True)
class Fix:
    """A fix a pipeline reported: the ``aid`` ``(type, name or id)``, the ``pose``, its covariance ``cov`` and the
    systematic part of it ``cov_sys`` (None: not split, taken as zero)."""

    aid: tuple[str, Any]
    pose: np.ndarray
    cov: np.ndarray
    cov_sys: np.ndarray | None = None

    def parts(self) -> tuple[np.ndarray, np.ndarray]:
        """``(cov_frame, cov_sys)``."""
        sys_ = np.zeros((3, 3)) if self.cov_sys is None else np.asarray(self.cov_sys, dtype=float)
        return np.asarray(self.cov, dtype=float) - sys_, sys_


class Executor:
    """The real pipelines of one robot in a testbed: :meth:`overhead_fix` and :meth:`landmark_fix` render at
    the true pose and return the pipeline's estimate (None on failure, with the reason in
    :attr:`last_reason`)."""

    def __init__(
        self,
        testbed: Testbed,
        problem: PlanningProblem,
        rng: np.random.Generator,
        answer_rng: np.random.Generator | None = None,
    ) -> None:
        self.testbed = testbed
        self.problem = problem
        self.rng = rng
        self.answer_rng = answer_rng or np.random.default_rng(0)
        self.spec = problem.robot
        self.config = LedPipelineConfig()
        self.detect = onboard_detector(testbed.scenario, self.spec.name, DEFAULT_LAYOUT)
        self.last_reason: str | None = None
        self.last_failed: tuple[str, Any] | None = None

    def answered(self) -> bool:
        """Whether the overhead service answers a request: always where its answer probability
        (``problem.success.answer``) is 1, else a draw of its own generator (the frames' draws are not moved)."""
        answer = self.problem.success.answer
        return answer >= 1.0 or bool(self.answer_rng.random() < answer)

    def overhead_fix(self, camera: str, truth: np.ndarray, prior: np.ndarray) -> Fix | None:
        """LED pair of the ROI predicted from ``prior`` at the true pose; ``locate_robot`` with the prior."""
        calib = self.problem.calibrations[camera]
        cfg = self.config
        roi = pipeline_roi(calib, prior, self.spec.leds, cfg)
        if roi is None:
            self.last_reason = "outside_fov"
            return None
        self.testbed.place(self.spec.name, truth)
        pair = self.testbed.overhead_pair(self.testbed.fisheye(camera), self.spec.name, self.rng, roi=roi)
        res = locate_robot(
            pair.on,
            pair.off,
            calib,
            self.spec.leds,
            prior=prior,
            roi=roi,
            config=cfg,
            systematics=overhead_systematics(self.testbed.scenario, camera, self.spec.name),
        )
        self.last_reason = res.reason
        return Fix(("overhead", camera), res.pose, res.cov, res.cov_sys) if res.ok else None

    def landmark_fix(self, landmark: int, truth: np.ndarray) -> Fix | None:
        """On-board frame at the true pose; the detection of ``landmark`` with a pose."""
        self.testbed.place(self.spec.name, truth)
        image, _ = self.testbed.onboard_frame(self.spec.name, self.rng)
        res = self.detect(image)
        det = next((d for d in res.detections if d.id == landmark and d.pose is not None), None)
        self.last_reason = None if det is not None else (res.reason or "not_found")
        return None if det is None else Fix(("landmark", landmark), det.pose, det.cov, det.cov_sys)

    def fix(self, kind: str, aid: Any, truth: np.ndarray, prior: np.ndarray, sample: int) -> list[Fix] | None:
        """The fixes of an action (two for a combination) at path sample ``sample`` (:class:`FixSource`); None when
        any of them fails (:attr:`last_failed` the part that did, :attr:`last_reason` why: ``no_answer`` when the
        overhead service did not answer)."""
        out = []
        for k, a in single_aids(kind, aid):
            if k == "overhead" and not self.answered():
                est, self.last_reason = None, "no_answer"
            else:
                est = self.overhead_fix(a, truth, prior) if k == "overhead" else self.landmark_fix(int(a), truth)
            if est is None:
                self.last_failed = (k, a)
                return None
            out.append(est)
        return out


class ModelFixes:
    """A :class:`FixSource` that draws the fixes from the fix models instead of rendering them: at the action's
    path sample each aid's predicted covariance from ``problem``'s tables (its per-frame and systematic parts,
    :meth:`PlanningProblem.fix_parts_at`), reported as it is, and the pose drawn about the truth from it, as
    :class:`uncertainty.shared_bias.SharedBias` models a fix: ``C_sys^(1/2) u_a`` with ``u_a ~ N(0, I_3)`` drawn
    once per aid and run, plus ``N(0, C_frame)`` per fix. Never fails. The executed covariance then differs
    from the plan's only by the closed loop's motion (:mod:`vispos.studies.motion_margin`)."""

    def __init__(self, problem: PlanningProblem, rng: np.random.Generator) -> None:
        self.problem = problem
        self.rng = rng
        self.shared: dict[tuple[str, Any], np.ndarray] = {}
        self.last_reason: str | None = None
        self.last_failed: tuple[str, Any] | None = None

    def fix(self, kind: str, aid: Any, truth: np.ndarray, prior: np.ndarray, sample: int) -> list[Fix]:
        """The fixes of the action ``kind``/``aid`` at path sample ``sample`` (class docstring; ``prior`` unused)."""
        out = []
        for key, cov_frame, cov_sys in self.problem.fix_parts_at(sample, kind, aid):
            u = self.shared.setdefault(key, self.rng.standard_normal(3))
            error = symmetric_sqrt(cov_sys) @ u + self.rng.multivariate_normal(np.zeros(3), cov_frame)
            pose = np.asarray(truth, dtype=float) + error
            pose[2] = float(wrap_angle(pose[2]))
            out.append(Fix(key, pose, cov_frame + cov_sys, cov_sys))
        return out


class FixSource(Protocol):
    """Where the closed loop's fixes come from: :class:`Executor` (rendered frames and the real pipelines) or
    :class:`ModelFixes` (the fix models). ``fix(kind, aid, truth, prior, sample)`` returns the fixes of an action
    at path sample ``sample`` for the robot at ``truth`` believed at ``prior``, or None when it failed (then
    ``last_failed`` names the part and ``last_reason`` why)."""

    last_reason: str | None
    last_failed: tuple[str, Any] | None

    def fix(self, kind: str, aid: Any, truth: np.ndarray, prior: np.ndarray, sample: int) -> list[Fix] | None: ...


MAX_FAILURES = 3
"""Failed attempts of one aid at one path sample after which the closed loop plans without it there."""


@dataclass
class Replanner:
    """Plans again after a failed action (paper 5.4's plan, made from the current belief): from the path sample
    the robot stands at, with its estimate's covariance and heading (:meth:`PlanningProblem.remaining`), by the
    plan's ``method`` on the ``problem`` it was made on (a chance-constrained plan's inflated one). The new plan
    may try the failed action again; after :data:`MAX_FAILURES` failures of one aid at one sample it plans
    without that aid there."""

    problem: PlanningProblem
    method: str
    failures: dict[tuple[int, str, Any], int] = field(default_factory=dict)

    def after_failure(
        self, sample: int, failed: tuple[str, Any], cov: np.ndarray, heading: float
    ) -> tuple[list[PlannedAction] | None, dict[str, Any]]:
        """The actions from ``sample`` on (None: no feasible plan from here) and the record of the replan."""
        key = (sample, failed[0], failed[1])
        self.failures[key] = self.failures.get(key, 0) + 1
        unavailable = [k for k, n in self.failures.items() if n >= MAX_FAILURES]
        rest = self.problem.remaining(sample, cov, heading, unavailable)
        result = run_method(rest, self.method)
        record = {"sample": sample, "type": failed[0], "aid": jsonable_aid(failed[1]), "ok": bool(result.ok)}
        if not (isinstance(result, PlanResult) and result.ok):
            return None, {**record, "actions": None, "expected_cost_s": None}
        actions = [dataclasses.replace(a, sample=a.sample + sample) for a in planned_actions(rest, result)]
        return actions, {**record, "actions": len(actions), "expected_cost_s": result.expected_cost_s}


def _true_motion(pose: np.ndarray, ds_r: float, ds_l: float, od: OdometryModel, rng: np.random.Generator) -> np.ndarray:
    """The true pose after commanded wheel travels, with wheel noise ``N(0, k |ds|)`` drawn per sub-step."""
    zero = np.zeros((3, 3))
    for _ in range(SUBSTEPS):
        r, lft = ds_r / SUBSTEPS, ds_l / SUBSTEPS
        r += math.sqrt(od.k_r * abs(r)) * rng.standard_normal()
        lft += math.sqrt(od.k_l * abs(lft)) * rng.standard_normal()
        pose, _ = propagate_step(pose, zero, r, lft, od.k_r, od.k_l, od.wheel_base)
    return pose


class _Run:
    """State of one execution: truth, estimate, cost and the record."""

    def __init__(
        self,
        problem: PlanningProblem,
        executor: FixSource,
        motion_rng: np.random.Generator,
        strategy: str,
        shared_bias: bool = True,
    ) -> None:
        self.problem = problem
        self.executor = executor
        self.rng = motion_rng
        self.odometry = OdometryModel.of(problem.robot.odometry)
        self.poses = problem.path.poses()
        chord = np.diff(self.poses[:, :2], axis=0)
        self.bearing = np.arctan2(chord[:, 1], chord[:, 0])  # of the chord from sample i to i + 1
        start = np.array([*self.poses[0, :2], float(problem.scenario.mission.start[2])])
        self.belief = SharedBias.start(problem.c0, start)
        self.shared = shared_bias
        self.fixes = 0
        self.truth = start + motion_rng.multivariate_normal(np.zeros(3), problem.c0)
        self.cost = 0.0
        self.execution = Execution(strategy, problem.cmax_cm2)

    @property
    def est(self) -> PoseEstimate:
        """The pose estimate: the belief's pose mean and covariance."""
        return PoseEstimate(self.belief.pose, self.belief.cov)

    def turn_by(self, dphi: float) -> None:
        """Turn on the spot by the commanded ``dphi``: the truth with wheel noise, the estimate by dead
        reckoning, its covariance by ``turn_q``."""
        half = 0.5 * self.odometry.wheel_base * dphi
        self.truth = _true_motion(self.truth, half, -half, self.odometry, self.rng)
        pose = self.belief.pose
        Q = turn_q(dphi, self.odometry.k, self.odometry.wheel_base, float(pose[2]))
        self.belief = self.belief.moved(np.eye(3), Q, pose + np.array([0.0, 0.0, dphi]))

    def drive(self, i: int) -> None:
        """Leave path sample ``i``: turn from the path's heading there to the bearing of the chord to ``i + 1``
        (the planner's turn), then drive the chord's length on an arc that steers the estimate back onto the
        chord's line (pure pursuit of the point :data:`LOOKAHEAD_M` ahead of sample ``i`` on that line);
        estimate and covariance by ``propagate_step`` per sub-step, the truth with the same commanded wheel
        travels plus noise."""
        p0, p1 = self.poses[i, :2], self.poses[i + 1, :2]
        d = float(np.hypot(*(p1 - p0)))
        if d <= 1e-12:
            return
        self.turn_by(float(wrap_angle(self.bearing[i] - self.poses[i, 2])))
        u = (p1 - p0) / d
        x, y, th = self.est.mean
        target = p0 + LOOKAHEAD_M * u
        D = float(np.hypot(target[0] - x, target[1] - y))
        alpha = float(wrap_angle(math.atan2(target[1] - y, target[0] - x) - th))
        dth = 2.0 * math.sin(alpha) / max(D, 1e-9) * d
        b = self.odometry.wheel_base
        ds_r, ds_l = d + 0.5 * b * dth, d - 0.5 * b * dth
        self.truth = _true_motion(self.truth, ds_r, ds_l, self.odometry, self.rng)
        r, lft = ds_r / SUBSTEPS, ds_l / SUBSTEPS
        for _ in range(SUBSTEPS):
            pose, Fp, Frl = step_jacobians(self.belief.pose, r, lft, b)
            self.belief = self.belief.moved(Fp, step_noise(Frl, r, lft, self.odometry.k_r, self.odometry.k_l), pose)

    def arrive(self, i: int, facing: float | None) -> None:
        """Arrive at path sample ``i`` and record: the pass turn from the chord's bearing (the start's heading
        at sample 0) to the path's heading (the mission's goal heading at the last sample), or, where the robot
        acts, the turn to the first action's heading ``facing`` (the arriving covariance of the planner's model
        includes that turn)."""
        if facing is None:
            previous = float(self.problem.scenario.mission.start[2]) if i == 0 else float(self.bearing[i - 1])
            self.turn_by(float(wrap_angle(self.leaving_heading(i) - previous)))
        else:
            self.turn_by(float(wrap_angle(facing - self.est.mean[2])))
        self.record("arrive", i)

    def facing(self, i: int, heading: float | None) -> float:
        """The heading of an action at sample ``i`` (``heading`` None: the path's)."""
        return float(self.poses[i, 2]) if heading is None else float(heading)

    def record(self, event: str, i: int, **extra: Any) -> None:
        C = self.est.cov
        e = self.est.mean - self.truth
        e[2] = float(wrap_angle(e[2]))
        exy = e[:2]
        m2 = float(exy @ np.linalg.solve(C[:2, :2], exy))
        self.execution.rows.append(
            {
                "event": event,
                "sample": i,
                "s_m": float(self.problem.path.s[i]),
                "area95_cm2": float(math.pi * _K95 * math.sqrt(max(np.linalg.det(C[:2, :2]), 0.0)) * 1e4),
                "err_xy_m": float(np.hypot(*exy)),
                "err_theta_rad": float(e[2]),
                "inside95": m2 <= _K95,
                "nees": float(e @ np.linalg.solve(C, e)),
                "cost_s": self.cost,
                **extra,
            }
        )
        self.execution.truth.append([float(v) for v in self.truth])
        self.execution.estimate.append([float(v) for v in self.est.mean])
        self.execution.cov.append(C.tolist())

    def act(self, i: int, kind: str, aid: Any, heading: float | None, cost: float) -> tuple[float, bool]:
        """Turn to the action's ``heading`` (None: the path's) as the estimate has it, take the fix(es) and
        merge them; returns the heading turned to (the caller turns back, :meth:`leave_actions`) and whether
        the action succeeded."""
        target = self.facing(i, heading)
        self.turn_by(float(wrap_angle(target - self.est.mean[2])))
        fixes = self.executor.fix(kind, aid, self.truth, self.est.mean.copy(), i)
        self.cost += cost
        ok = fixes is not None
        fix_area = None
        if fixes is not None:
            for f in fixes:
                self.fuse(f)
            fix_area = [float(math.pi * _K95 * math.sqrt(max(np.linalg.det(f.cov[:2, :2]), 0.0)) * 1e4) for f in fixes]
        self.record(
            "action",
            i,
            type=kind,
            aid=jsonable_aid(aid),
            ok=ok,
            reason=None if ok else self.executor.last_reason,
            fix_area95_cm2=fix_area,
        )
        return target, ok

    def fuse(self, fix: Fix) -> None:
        """Merge a reported fix: with its aid's bias state (``shared_bias``), else as an independent one (eq. 23:
        a bias state of its own, never seen again)."""
        self.fixes += 1
        key = fix.aid if self.shared else ("fix", self.fixes)
        self.belief = self.belief.fused(key, *fix.parts(), fix.pose)

    def leave_actions(self, i: int, heading: float) -> None:
        """After the actions at sample ``i``: turn by the planner's amount from the last action's ``heading``
        to the heading the robot leaves with (:meth:`leaving_heading`)."""
        self.turn_by(float(wrap_angle(self.leaving_heading(i) - heading)))

    def leaving_heading(self, i: int) -> float:
        """The path's heading at sample ``i``; at the last sample the mission's goal heading."""
        if i == len(self.poses) - 1:
            return float(self.problem.scenario.mission.goal[2])
        return float(self.poses[i, 2])


def execute(
    problem: PlanningProblem,
    testbed: Testbed | None,
    seed: int | np.random.SeedSequence,
    planned: Sequence[PlannedAction] | None = None,
    policy: SimplePolicy | None = None,
    samples: int | None = None,
    strategy: str | None = None,
    replanner: Replanner | None = None,
    shared_bias: bool = True,
    source: FixSource | None = None,
) -> Execution:
    """Drive the path in the testbed and act by the ``planned`` sequence or, online, by the simple
    ``policy`` (exactly one of them); ``samples`` limits the run to the first path samples; after a failed
    planned action the ``replanner`` (if any) replaces the rest of the plan. ``shared_bias``: the fixes of one aid
    share its systematic error in the estimate (:class:`uncertainty.shared_bias.SharedBias`), else every fix is
    merged as independent (eq. 23). ``source``: where the fixes come from (default: an :class:`Executor` on
    ``testbed``, which may then be None only if ``source`` renders nothing, e.g. :class:`ModelFixes`)."""
    if (planned is None) == (policy is None):
        raise ValueError("execute needs exactly one of planned and policy")
    seq = seed if isinstance(seed, np.random.SeedSequence) else np.random.SeedSequence(seed)
    motion_seed, frame_seed, answer_seed = seq.spawn(3)  # the first two as spawn(2) gives them
    spec = problem.robot
    if source is None:
        if testbed is None:
            raise ValueError("execute renders its fixes in a testbed: give one, or a fix source")
        source = Executor(testbed, problem, np.random.default_rng(frame_seed), np.random.default_rng(answer_seed))
    run = _Run(
        problem,
        source,
        np.random.default_rng(motion_seed),
        strategy or ("planned" if planned is not None else "simple"),
        shared_bias,
    )
    by_sample: dict[int, list[PlannedAction]] = {}
    for a in planned or ():
        by_sample.setdefault(a.sample, []).append(a)
    n = len(problem.path) if samples is None else min(int(samples), len(problem.path))
    with _others_parked(testbed, spec.name):
        run.record("start", 0)
        for i in progress(range(n), desc=f"execute {run.execution.strategy}", unit="sample"):
            if i > 0:
                run.drive(i - 1)
            here = by_sample.pop(i, []) if policy is None else []
            run.arrive(i, run.facing(i, here[0].heading) if here else None)
            if policy is None:
                by_sample = _act_on_plan(run, i, here, by_sample, replanner)
                continue
            d = policy.decide(i, run.est.cov, float(run.poses[i, 2]))
            if d is not None:
                if d.table is None:  # no camera can see the robot: the request times out
                    run.cost += d.cost_s
                    run.record("action", i, type=d.type, aid=None, ok=False, reason="no_camera", fix_area95_cm2=None)
                else:
                    run.leave_actions(i, run.act(i, d.type, d.aid, d.heading, d.cost_s)[0])
    return run.execution


@contextlib.contextmanager
def _others_parked(testbed: Testbed | None, robot: str) -> Iterator[None]:
    """The testbed's robots other than ``robot`` parked at :data:`PARK` for the run, then put back home (nothing to
    do without a testbed)."""
    if testbed is None:
        yield
        return
    homes = {name: r.pose.copy() for name, r in testbed.world.robots.items()}
    try:
        for name in homes:
            if name != robot:
                testbed.place(name, PARK)
        yield
    finally:
        for name, pose in homes.items():
            testbed.place(name, pose)


def _act_on_plan(
    run: _Run,
    i: int,
    here: list[PlannedAction],
    later: dict[int, list[PlannedAction]],
    replanner: Replanner | None,
) -> dict[int, list[PlannedAction]]:
    """Take the planned actions ``here`` at sample ``i``; after a failure let the ``replanner`` replace them and
    the ones ``later`` (by sample). Returns the actions of the samples after ``i``."""
    heading = None
    queue = list(here)
    while queue:
        a = queue.pop(0)
        heading, ok = run.act(i, a.type, a.aid, a.heading, a.cost_s)
        if ok or replanner is None or run.executor.last_failed is None:
            continue
        actions, record = replanner.after_failure(i, run.executor.last_failed, run.est.cov, heading)
        run.execution.replans.append(record)
        if actions is not None:
            later = {}
            for b in actions:
                later.setdefault(b.sample, []).append(b)
            queue = later.pop(i, [])
    if heading is not None:
        run.leave_actions(i, heading)
    return later


def run_both(
    problem: PlanningProblem,
    result: PlanResult | SimpleResult | None,
    seed: int,
    samples: int | None = None,
    testbed: Testbed | None = None,
    plan_problem: PlanningProblem | None = None,
    shared_bias: bool = True,
) -> dict[str, Execution]:
    """Execute the planned sequence (``"planned"``, when ``result`` is a feasible :class:`PlanResult` on the graph
    of ``plan_problem``, default ``problem``: e.g. a chance-constrained plan's inflated one) and the simple
    strategy (``"simple"``, on ``problem``'s predictions) in ``testbed`` (default: a new one of the problem's
    scenario), with independent seeds; ``shared_bias`` as in :func:`execute`."""
    sc = problem.scenario
    policy = SimplePolicy.of(problem.single_tables, problem.cmax_cm2, sc.costs.turn_per_rad)
    plan_seed, simple_seed = np.random.SeedSequence(seed).spawn(2)
    runs: dict[str, Execution] = {}
    with contextlib.nullcontext(testbed) if testbed is not None else Testbed(sc) as tb:
        if isinstance(result, PlanResult) and result.ok:
            runs["planned"] = execute(
                problem,
                tb,
                plan_seed,
                planned=planned_actions(plan_problem or problem, result),
                samples=samples,
                strategy=f"planned ({result.method})",
                replanner=Replanner(plan_problem or problem, result.method),
                shared_bias=shared_bias,
            )
        runs["simple"] = execute(problem, tb, simple_seed, policy=policy, samples=samples, shared_bias=shared_bias)
    return runs
