"""The planning problem of a scenario's mission (paper section 5): path, action tables and action graph, and the
methods that search it. :mod:`vispos.cli.plan` (``vispos plan``) and the report's planning section use it.

1. The geometric path (:func:`planning.path.find_path`): the generalized Voronoi diagram of the room's
   walls and obstacles for a disc robot (radius = half the footprint's diagonal), from the mission's start
   to its goal, resampled every ``step`` m.
2. The action space (:func:`planning_problem`, the glue between the scenario and :mod:`planning.actions`):
   one action table per overhead camera (the two-level fix model of its SHIPPED calibration,
   ``assets/calibration/<scenario>/<cam>.json``, :class:`sim.fix_models.OverheadFixModel`; LEDs hidden by
   obstacles and walls from the camera are not usable, :func:`sim.occlusion.led_visibility`), per landmark (the sheet
   estimator's two-level fix model with the robot's on-board camera, :class:`sim.fix_models.LandmarkFixModel`;
   occlusion by :func:`sim.placement.lines_of_sight`) and per (camera, landmark) combination, all
   with the total covariance ``C_frame + C_sys`` (``docs/error-model.md``); costs from the
   scenario's ``[costs]`` bands and ``turn_s_per_rad``; the start covariance :data:`C0_SIGMA`.
   :meth:`PlanningProblem.inflated` multiplies each single aid's covariances by its sensor's factor and forms
   the combinations again (:func:`planning.actions.inflated`): the validated margins of a chance-constrained
   plan (:func:`chance_constrained`, :mod:`planning.risk`).
3. The action graph (:func:`planning.graph.build_action_graph`) and the search method (:func:`run_method`:
   :func:`planning.search.plan`; ``dp`` with ``cost_unit`` 1 s: costs rounded up to whole seconds in its
   table, as the paper's integer costs; ``fpas`` with eps 0.1), or the simple strategy of paper 5.4
   (:func:`planning.simple.simple_strategy`, threshold = C_max). :func:`plan_record` is ``plan.json``.
"""

from __future__ import annotations

import dataclasses
import json
import math
import time
from collections import Counter
from collections.abc import Collection, Mapping
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import Any

import numpy as np

from planning.actions import (
    ActionTable,
    inflated,
    landmark_table,
    overhead_table,
    providers,
    single_aids,
    with_combinations,
    with_success,
)
from planning.graph import ActionGraph, ActionNode, build_action_graph
from planning.path import FreeSpace, find_path
from planning.path import Path as PlanPath
from planning.reliability import SuccessRates
from planning.risk import FixMargins, per_fix_level
from planning.search import PlanResult, plan
from planning.simple import SimpleResult, simple_strategy
from sim.fix_models import LandmarkFixModel, OverheadFixModel
from sim.occlusion import led_visibility
from sim.placement import lines_of_sight
from sim.scenario import Scenario
from sim.scenario.model import Robot
from uncertainty.onboard_camera import CameraMount
from uncertainty.shared_bias import SharedBias
from vision.calibration_files import calibration_file
from vision.jsonable import read_json
from vision.overhead.calibration import OverheadCalibration, default_calibration

__all__ = [
    "C0_SIGMA",
    "DEFAULT_RISK",
    "METHODS",
    "Margin",
    "PlanningProblem",
    "SharedBiasBelief",
    "chance_constrained",
    "default_margins",
    "fix_count",
    "load_margins",
    "mission_path",
    "plan_mission",
    "plan_record",
    "planning_problem",
    "robot_radius",
    "run_method",
    "shared_bias_check",
]

METHODS = ("pareto", "dp", "fpas", "conservative", "simple")
#: standard deviations (m, m, rad) of the start pose: a robot that starts from a known docking pose
C0_SIGMA = (0.01, 0.01, math.radians(1.0))
FPAS_EPS = 0.1
DP_COST_UNIT_S = 1.0
DEFAULT_RISK = 0.05
"""The default bound on the probability that some executed fix of a plan comes out beyond its validated margin."""
MAX_MARGIN_ROUNDS = 8
"""Rounds of :func:`chance_constrained` (plan, count the fixes, re-inflate) before it gives up converging."""
MARGINS_FILE = "fix_margins.json"
"""The validated fix margins shipped for a scenario: ``assets/calibration/<scenario>/fix_margins.json``."""


@dataclass(frozen=True)
class Margin:
    """The margin a chance-constrained plan used (``plan.json`` ``margin``): the ``risk`` asked for, the
    per-event quantile ``level``, the ``fixes`` it was computed for and the plan's own count, the ``factors``
    per sensor, the ``motion_factor`` the bound was divided by (None: the margins have no motion margin), the
    bound ``cmax_planned_cm2`` the plan holds, the ``rounds`` it took, whether it ``converged`` (the plan has no
    more fixes than assumed: then the union bound holds) and the margins' ``source``."""

    risk: float
    level: float
    fixes_assumed: int
    fixes: int
    factors: dict[str, float]
    motion_factor: float | None
    cmax_planned_cm2: float
    rounds: int
    converged: bool
    source: dict[str, Any]

    @property
    def events(self) -> int:
        """The union bound's events: the plan's fixes, and the closed loop's motion where it has a margin."""
        return self.fixes + (self.motion_factor is not None)

    @property
    def risk_bound(self) -> float:
        """The bound on the probability that some fix of the plan exceeds its inflated prediction or the motion
        its margin."""
        return self.events * (1.0 - self.level)

    def describe(self) -> str:
        """One line for people: the factors, the quantile, the fixes assumed and taken, the bound."""
        factors = ", ".join(f"{k} x{v:.3f}" for k, v in self.factors.items())
        motion = (
            ""
            if self.motion_factor is None
            else f"; the closed loop's motion x{self.motion_factor:.4f}, C_max held {self.cmax_planned_cm2:.1f} cm^2"
        )
        return (
            f"fixes inflated {factors}{motion} (the {100 * self.level:.2f} % quantile of validation, for "
            f"{self.fixes_assumed} fixes; the plan takes {self.fixes}): P(any beyond it) <= "
            f"{self.risk_bound:.3g}{'' if self.converged else ' -- NOT converged, the bound is over the risk'}"
        )

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready, with :attr:`risk_bound`."""
        return {
            "risk": self.risk,
            "per_fix_level": self.level,
            "fixes_assumed": self.fixes_assumed,
            "fixes": self.fixes,
            "factors": self.factors,
            "motion_factor": self.motion_factor,
            "cmax_planned_cm2": self.cmax_planned_cm2,
            "risk_bound": self.risk_bound,
            "rounds": self.rounds,
            "converged": self.converged,
            "source": self.source,
        }


@dataclass
class PlanningProblem:
    """Everything a method needs: the scenario and robot, the path, the action tables (combinations
    included), the graph, ``c0``, ``cmax_cm2``, the overhead calibrations (for execution), timings, the success
    rates of the actions (:meth:`with_success`) and the heading at the path's first sample (None: the mission's
    start heading; a plan made again on the way starts with the robot's)."""

    scenario: Scenario
    robot: Robot
    path: PlanPath
    tables: list[ActionTable]
    graph: ActionGraph
    c0: np.ndarray
    cmax_cm2: float
    calibrations: dict[str, OverheadCalibration]
    timings_ms: dict[str, float] = field(default_factory=dict)
    success: SuccessRates = field(default_factory=SuccessRates)
    start_heading: float | None = None

    @property
    def single_tables(self) -> list[ActionTable]:
        """The tables of single aids (no combinations)."""
        return [t for t in self.tables if "+" not in t.type]

    def inflated(self, factors: dict[str, float], cmax_cm2: float | None = None) -> PlanningProblem:
        """The same problem with each single aid's covariances times its sensor's ``factors`` entry (module
        docstring, 2; the combinations formed again from the inflated ones), the bound ``cmax_cm2`` (default
        its own) and its graph built anew; the path and the fix models are not evaluated again."""
        singles = [inflated(t, factors[t.type]) if t.type in factors else t for t in self.single_tables]
        return self._with_singles(singles, cmax_cm2=cmax_cm2)

    def with_success(self, rates: SuccessRates) -> PlanningProblem:
        """The same problem with its actions able to fail (:mod:`planning.reliability`): each single aid's
        table carries the success ``rates`` give it and the expected time of its failed attempts, the
        combinations formed again, the graph built anew (its searches minimise the expected cost)."""
        return dataclasses.replace(
            self._with_singles([with_success(t, rates) for t in self.single_tables]), success=rates
        )

    def remaining(
        self, sample: int, cov: np.ndarray, heading: float, unavailable: Collection[tuple[int, str, Any]] = ()
    ) -> PlanningProblem:
        """The problem from path sample ``sample`` on, for a robot that stands there with covariance ``cov`` and
        ``heading``: the path and the tables cut there (path arc lengths kept, so nodes map to the same
        samples), without the single aids of ``unavailable`` ``(sample, type, aid)`` at those samples (and the
        combinations that use them). What the closed loop plans again from after a failed action."""
        singles = []
        for t in self.single_tables:
            valid = t.valid.copy()
            for i, kind, aid in unavailable:
                if kind == t.type and aid == t.aid:
                    valid[i] = False
            cut = {
                name: getattr(t, name)[sample:]
                for name in ("cov", "cost_s", "heading", "detail", "success", "retry_s", "cov_sys")
                if getattr(t, name) is not None
            }
            singles.append(dataclasses.replace(t, valid=valid[sample:], **cut))
        path = PlanPath(
            self.path.points[sample:], self.path.s[sample:], self.path.headings[sample:], self.path.clearance
        )
        return self._with_singles(singles, path=path, c0=np.asarray(cov, dtype=float), start_heading=float(heading))

    def fix_parts(self, node: ActionNode) -> list[tuple[tuple[str, Any], np.ndarray, np.ndarray]]:
        """The fixes of an action node, one per aid (two for a combination): ``((type, aid), C_frame, C_sys)``
        from the single aids' tables at the node's path sample (``C_sys`` zero where a table has no split)."""
        return self.fix_parts_at(int(np.argmin(np.abs(np.asarray(self.path.s) - node.s_m))), node.type, node.aid)

    def fix_parts_at(self, sample: int, kind: str, aid: Any) -> list[tuple[tuple[str, Any], np.ndarray, np.ndarray]]:
        """:meth:`fix_parts` of the action ``kind``/``aid`` at path sample ``sample``."""
        parts = []
        for key in single_aids(kind, aid):
            t = self._tables_by_aid[key]
            sys_ = np.zeros((3, 3)) if t.cov_sys is None else t.cov_sys[sample]
            parts.append((key, t.cov[sample] - sys_, sys_))
        return parts

    @cached_property
    def _tables_by_aid(self) -> dict[tuple[str, Any], ActionTable]:
        """The single aids' tables by ``(type, aid)``, for :meth:`fix_parts`."""
        return {(t.type, t.aid): t for t in self.single_tables}

    def _with_singles(
        self,
        singles: list[ActionTable],
        path: PlanPath | None = None,
        c0: np.ndarray | None = None,
        start_heading: float | None = None,
        cmax_cm2: float | None = None,
    ) -> PlanningProblem:
        """This problem with the single aids' tables ``singles`` (the combinations formed again where this one
        has them), the same success rates and its graph built anew (on ``path``, from ``c0`` and
        ``start_heading``, under ``cmax_cm2``: each default this problem's)."""
        tables = with_combinations(singles) if len(singles) < len(self.tables) else singles
        problem = _with_graph(
            self.scenario,
            self.robot,
            self.path if path is None else path,
            tables,
            self.cmax_cm2 if cmax_cm2 is None else float(cmax_cm2),
            self.calibrations,
            self.timings_ms,
            self.c0 if c0 is None else c0,
            self.start_heading if start_heading is None else start_heading,
        )
        return dataclasses.replace(problem, success=self.success)


@dataclass(frozen=True)
class SharedBiasBelief:
    """The belief :meth:`planning.graph.ActionGraph.check_sequence` carries when the fixes of one aid share its
    systematic error (:class:`uncertainty.shared_bias.SharedBias`), a node's fixes split into their per-frame and
    systematic parts by the problem's tables (:meth:`PlanningProblem.fix_parts`)."""

    bias: SharedBias
    problem: PlanningProblem

    @classmethod
    def start(cls, problem: PlanningProblem) -> SharedBiasBelief:
        return cls(SharedBias.start(problem.graph.c0), problem)

    @property
    def cov(self) -> np.ndarray:
        return self.bias.cov

    def moved(self, F: np.ndarray, Q: np.ndarray) -> SharedBiasBelief:
        return SharedBiasBelief(self.bias.moved(F, Q), self.problem)

    def fused(self, node: ActionNode) -> SharedBiasBelief:
        bias = self.bias
        for key, cov_frame, cov_sys in self.problem.fix_parts(node):
            bias = bias.fused(key, cov_frame, cov_sys)
        return SharedBiasBelief(bias, self.problem)


def shared_bias_check(problem: PlanningProblem, result: PlanResult) -> dict[str, Any]:
    """The plan re-checked with its fixes sharing their aids' systematic errors (``plan.json`` ``shared_bias``):
    ``ok`` (under C_max at every path sample), ``max_area95_cm2`` and the aids used more than once."""
    ok, profile = problem.graph.check_sequence(result.actions, SharedBiasBelief.start(problem))
    used = Counter(key for nid in result.actions for key, _, _ in problem.fix_parts(problem.graph.node(nid)))
    repeated = sorted(f"{kind} {aid}" for (kind, aid), n in used.items() if n > 1)
    return {"ok": ok, "max_area95_cm2": max(a for _, a in profile), "repeated_aids": repeated}


def robot_radius(robot: Robot) -> float:
    """Radius (m) of the disc the geometric planner plans for: half the footprint's diagonal."""
    return 0.5 * math.hypot(*robot.footprint)


MIN_STEP_M = 0.02
"""The finest path sampling step: the action graph's edges grow with the square of the samples (1.15 million
edges, 1.6 GB and about a minute at 2 cm on the lab's 13 m mission), and no fix is needed more often."""


def mission_path(scenario: Scenario, spec: Robot, step: float = 0.1) -> PlanPath:
    """The geometric path of the scenario's mission for the robot ``spec`` (module docstring, 1), resampled every
    ``step`` m; ``planning.path.PathError`` when the goal cannot be reached."""
    space = FreeSpace.from_room(scenario.room, scenario.obstacles)
    return find_path(space, scenario.mission.start, scenario.mission.goal, robot_radius(spec), step)


SIGHT_CLEARANCE_M = 0.15
"""How far to either side of the planned camera position the sight lines to a landmark must be clear for a
landmark action to be offered (:func:`sim.placement.line_of_sight`): about the 95 % position error of a robot
that asks for a fix at C_max = 500 cm². Without it the simple strategy turned to landmark 17 with the partition
in the way (the sheet 9-71 % visible from the true pose, 10 cm from the believed one) and failed 47 actions in a
row (1 of 20 runs)."""


def _line_of_sight(scenario: Scenario):
    def check(camera_xy: np.ndarray, landmark: Any) -> np.ndarray:
        return lines_of_sight(scenario, np.asarray(camera_xy, dtype=float).reshape(-1, 2), landmark, SIGHT_CLEARANCE_M)

    return check


def planning_problem(
    scenario: Scenario,
    robot: str | None = None,
    cmax_cm2: float = 500.0,
    step: float = 0.1,
    combinations: bool = True,
    calibrations: dict[str, OverheadCalibration] | None = None,
    path: PlanPath | None = None,
    fix_models: Mapping[tuple[str, Any], Any] | None = None,
) -> PlanningProblem:
    """Path, action tables and action graph of the scenario's mission for ``robot`` (module docstring, 1-3), with
    the overhead cameras' ``calibrations`` by name (default: the shipped ones). ``path``: the mission's geometric
    path when the caller has it (it depends on the room, the obstacles, the robot's radius and ``step`` alone: a
    design plans every layout on one path per mission); default: planned here. ``fix_models``: the aids' fix
    models by ``(type, aid)``, ``("overhead", camera name)`` or ``("landmark", id)``, where the caller has them
    (one installation planned on several missions); the others are made here (module docstring, 2).

    Raises ValueError for ``cmax_cm2 <= 0`` or ``step`` outside [:data:`MIN_STEP_M`, 1], KeyError for an unknown
    robot, and ``planning.path.PathError`` (a ValueError) when the goal cannot be reached."""
    cmax = float(cmax_cm2)
    if not (math.isfinite(cmax) and cmax > 0.0):
        raise ValueError(f"--cmax-cm2 must be a positive area in cm^2, got {cmax_cm2}")
    if not (math.isfinite(step) and MIN_STEP_M <= step <= 1.0):
        raise ValueError(f"--step must be in [{MIN_STEP_M:g}, 1] m, got {step}")
    spec = scenario.robot(robot)
    timings: dict[str, float] = {}
    t0 = time.perf_counter()
    if path is None:
        path = mission_path(scenario, spec, step)
    timings["path"] = 1e3 * (time.perf_counter() - t0)
    t0 = time.perf_counter()
    calibs = {
        cam.name: default_calibration(scenario, cam.name) if calibrations is None else calibrations[cam.name]
        for cam in scenario.cameras
    }
    poses = path.poses()
    given = fix_models or {}
    tables = [
        overhead_table(
            path,
            name,
            given.get(("overhead", name)) or OverheadFixModel.of(scenario, name, c, spec.name),
            spec.leds,
            scenario.costs.overhead,
            led_visibility(scenario, c.position, poses, spec.leds),
        )
        for name, c in calibs.items()
    ]
    los = _line_of_sight(scenario)
    mount = CameraMount.of(spec.camera)
    tables += [
        landmark_table(
            path,
            lm,
            mount,
            given.get(("landmark", lm.id)) or LandmarkFixModel.of(scenario, lm.id, spec.name),
            scenario.costs.landmark,
            los,
        )
        for lm in scenario.landmarks
    ]
    if combinations:
        tables = with_combinations(tables)
    timings["tables"] = 1e3 * (time.perf_counter() - t0)
    return _with_graph(scenario, spec, path, tables, cmax, calibs, timings, np.diag(np.square(C0_SIGMA)))


def _with_graph(
    scenario: Scenario,
    spec: Robot,
    path: PlanPath,
    tables: list[ActionTable],
    cmax: float,
    calibs: dict[str, OverheadCalibration],
    timings: dict[str, float],
    c0: np.ndarray,
    start_heading: float | None = None,
) -> PlanningProblem:
    """The problem of ``tables`` along ``path`` from ``c0`` (and ``start_heading``, default the mission's), its
    action graph built (module docstring, 3)."""
    t0 = time.perf_counter()
    graph = build_action_graph(
        path,
        spec.odometry,
        providers(tables),
        c0,
        cmax,
        start_heading=float(scenario.mission.start[2]) if start_heading is None else start_heading,
        goal_heading=float(scenario.mission.goal[2]),
        turn_cost_per_rad=scenario.costs.turn_per_rad,
    )
    return PlanningProblem(
        scenario,
        spec,
        path,
        tables,
        graph,
        c0,
        cmax,
        calibs,
        {**timings, "graph": 1e3 * (time.perf_counter() - t0)},
        start_heading=start_heading,
    )


def run_method(problem: PlanningProblem, method: str) -> PlanResult | SimpleResult:
    """Run ``method`` (:data:`METHODS`) on the problem; ``simple`` runs the simple strategy on the model."""
    if method not in METHODS:
        raise ValueError(f"unknown planning method {method!r}; known: {', '.join(METHODS)}")
    if method == "simple":
        sc = problem.scenario
        return simple_strategy(
            problem.path,
            problem.robot.odometry,
            problem.single_tables,
            problem.c0,
            problem.cmax_cm2,
            turn_cost_per_rad=sc.costs.turn_per_rad,
            start_heading=float(sc.mission.start[2]),
            goal_heading=float(sc.mission.goal[2]),
        )
    kwargs: dict[str, Any] = {"dp": {"cost_unit": DP_COST_UNIT_S}, "fpas": {"eps": FPAS_EPS}}.get(method, {})
    return plan(problem.graph, method, **kwargs)


def fix_count(problem: PlanningProblem, result: PlanResult | SimpleResult) -> int:
    """The fixes a plan takes: one per action node, two for an overhead + landmark one."""
    if not isinstance(result, PlanResult):
        return 0
    return sum(len(single_aids(nd.type, nd.aid)) for nd in map(problem.graph.node, result.actions))


def load_margins(path: str | Path) -> FixMargins:
    """A fix margins file (``vispos validate margins``); ValueError naming the file and what is wrong."""
    return FixMargins.from_dict(read_json(path, "fix margins"), str(path))


def default_margins(scenario: Scenario) -> FixMargins | None:
    """The fix margins of the scenario (:data:`MARGINS_FILE` beside its calibrations: the user's calibration
    folders, then the package's, :func:`vision.calibration_files.calibration_file`), None if none."""
    resource, where = calibration_file(scenario.name, MARGINS_FILE)
    if not resource.is_file():
        return None
    try:
        data = json.loads(resource.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ValueError(f"{where}: cannot read the fix margins ({exc})") from None
    return FixMargins.from_dict(data, where)


def chance_constrained(
    model: PlanningProblem, method: str, margins: FixMargins, risk: float
) -> tuple[PlanningProblem, PlanResult | SimpleResult, Margin]:
    """A plan of ``model``'s mission whose executed fixes all stay within their inflated predictions, and whose
    closed-loop motion within its margin where the margins have one, with probability >= 1 - ``risk``
    (:mod:`planning.risk`): plan with the fixes inflated to the per-event level of ``k`` fixes (and the motion)
    and under C_max divided by the motion margin (:meth:`PlanningProblem.inflated`), count the plan's fixes, and
    repeat with that count until the plan has no more fixes than assumed (``k`` starts at 1). Returns the
    inflated problem, its plan and the margin. Not for the simple strategy, which decides online on the executed
    covariance."""
    if method == "simple":
        raise ValueError("--risk: the simple strategy decides online on the executed covariance; use --no-margin")
    assumed = 1
    with_motion = margins.motion is not None
    for rounds in range(1, MAX_MARGIN_ROUNDS + 1):
        level = per_fix_level(risk, assumed + with_motion)
        factors = margins.factors(level)
        motion = margins.motion_factor(level) if with_motion else None
        cmax = model.cmax_cm2 / (motion or 1.0)
        problem = model.inflated(factors, cmax_cm2=cmax)
        result = run_method(problem, method)
        fixes = fix_count(problem, result)
        converged = fixes <= assumed
        if converged or not result.ok or rounds == MAX_MARGIN_ROUNDS:
            break
        assumed = fixes
    source = dict(margins.source)
    if margins.motion is not None:
        source["motion"] = margins.motion.get("source")
    margin = Margin(risk, level, assumed, fixes, factors, motion, cmax, rounds, converged, source)
    return problem, result, margin


def plan_mission(
    model: PlanningProblem, method: str, margins: FixMargins | None, risk: float = DEFAULT_RISK
) -> tuple[PlanningProblem, PlanResult | SimpleResult, Margin | None]:
    """``model``'s plan by ``method``: chance-constrained on ``margins`` (:func:`chance_constrained`), or, without
    them, on the models' predictions alone (the problem itself, margin None)."""
    if margins is None:
        return model, run_method(model, method), None
    return chance_constrained(model, method, margins, risk)


def plan_record(problem: PlanningProblem, result: PlanResult | SimpleResult, search_ms: float) -> dict[str, Any]:
    """``plan.json``: the stable keys first (``docs/planning.md``), then the extras (:mod:`vispos.cli.plan`)."""
    g = problem.graph
    record = result.to_dict() if isinstance(result, SimpleResult) else result.to_dict(g)
    record.update(
        {
            "scenario": problem.scenario.source,
            "robot": problem.robot.name,
            "path_length_m": problem.path.length,
            "path_samples": len(problem.path),
            "step_m": float(problem.path.s[1] - problem.path.s[0]) if len(problem.path) > 1 else 0.0,
            "nodes": len(g.nodes),
            "edges": len(g.edge_arrays),
            "c0": g.c0,
            "cmax_cm2": g.cmax_cm2,
            "timings_ms": {**problem.timings_ms, "search": search_ms},
            "detail": getattr(result, "detail", ""),
            "stats": result.stats,
        }
    )
    if isinstance(result, PlanResult) and result.ok:
        record["shared_bias"] = shared_bias_check(problem, result)
    if isinstance(result, SimpleResult):
        record["threshold_cm2"] = result.threshold_cm2
        record["exceeded"] = result.exceeded
    return record
