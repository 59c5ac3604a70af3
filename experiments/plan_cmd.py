"""``vispos plan``: plan the positioning actions along the scenario's mission path (paper section 5).

``vispos plan [--scenario F] [--robot R] [--method pareto|dp|fpas|conservative|simple] [--cmax-cm2 500]
[--step 0.1] [--execute] [--seed S] [--export-graph F.json] --out DIR``

1. The geometric path (:func:`planning.path.find_path`): the generalized Voronoi diagram of the room's
   walls and obstacles for a disc robot (radius = half the footprint's diagonal), from the mission's start
   to its goal, resampled every ``--step`` m.
2. The action space (:func:`planning_problem`, the glue between the scenario and :mod:`planning.actions`):
   one action table per overhead camera (the two-level fix model of its SHIPPED calibration,
   ``assets/calibration/<scenario>/<cam>.json``, :class:`sim.fix_models.OverheadFixModel`; LEDs hidden by
   obstacles and walls from the camera are not usable, :func:`sim.occlusion.led_visibility`), per landmark (the sheet
   estimator's two-level fix model with the robot's on-board camera, :class:`sim.fix_models.LandmarkFixModel`;
   occlusion by :func:`experiments.landmark_eval.line_of_sight`) and per (camera, landmark) combination, all
   with the total covariance ``C_frame + C_sys`` (``docs/error-model.md``); costs from the
   scenario's ``[costs]`` bands and ``turn_s_per_rad``; the start covariance :data:`C0_SIGMA`.
3. The action graph (:func:`planning.graph.build_action_graph`) and the search ``--method``
   (:func:`planning.search.plan`; ``dp`` with ``cost_unit`` 1 s: costs rounded up to whole seconds in its
   table, as the paper's integer costs; ``fpas`` with eps 0.1), or the simple strategy of paper 5.4
   (:func:`planning.simple.simple_strategy`, threshold = C_max).

Outputs in ``--out``: ``plan.json`` with the stable keys of docs/planning.md (``method``, ``ok``, ``reason``,
``cost_s``, ``actions`` = list of ``{node, s_m, type, aid}``, ``max_area95_cm2``, ``profile`` = list of
``{s_m, area95_cm2}``) plus extras (path length, node and edge counts, timings, the graph's ``c0`` and
``cmax_cm2``, the search's statistics). ``--export-graph F`` writes ``ActionGraph.to_json`` (re-check any plan
with ``ActionGraph.from_json`` + ``check_sequence``). ``--execute`` runs the closed loop in the testbed
(:mod:`experiments.execute`) for the planned sequence (or the simple strategy's online decisions with
``--method simple``) AND the simple strategy, and writes ``execution.json``, ``fig14_plan.png`` and
``fig15_execution.png``.

Exit codes: 0 a feasible plan (``ok`` true); 1 no feasible sequence under C_max (``plan.json`` says why,
``ok`` false; for ``simple``: C_max exceeded); 2 bad input (unknown method, C_max <= 0, bad step, unknown
robot, a goal the path planner cannot reach, unwritable output).
"""

from __future__ import annotations

import argparse
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from experiments.render_cmd import ensure_parent, json_bytes
from planning.actions import ActionTable, landmark_table, overhead_table, providers, with_combinations
from planning.graph import ActionGraph, build_action_graph
from planning.path import FreeSpace, find_path
from planning.path import Path as PlanPath
from planning.search import PlanResult, plan
from planning.simple import SimpleResult, simple_strategy
from sim.fix_models import LandmarkFixModel, OverheadFixModel
from sim.occlusion import led_visibility
from sim.scenario import Scenario, load_scenario
from sim.scenario.model import Robot
from uncertainty.landmark import CameraMount
from vision.atomic import write_files_atomically
from vision.overhead.calibration import OverheadCalibration, default_calibration

__all__ = ["C0_SIGMA", "METHODS", "PlanningProblem", "add_parser", "plan_command", "planning_problem",
           "run_method", "write_json"]

METHODS = ("pareto", "dp", "fpas", "conservative", "simple")
#: standard deviations (m, m, rad) of the start pose: a robot that starts from a known docking pose
C0_SIGMA = (0.01, 0.01, math.radians(1.0))
FPAS_EPS = 0.1
DP_COST_UNIT_S = 1.0


@dataclass
class PlanningProblem:
    """Everything a method needs: the scenario and robot, the path, the action tables (combinations
    included), the graph, ``c0``, ``cmax_cm2``, the overhead calibrations (for execution) and timings."""

    scenario: Scenario
    robot: Robot
    path: PlanPath
    tables: list[ActionTable]
    graph: ActionGraph
    c0: np.ndarray
    cmax_cm2: float
    calibrations: dict[str, OverheadCalibration]
    timings_ms: dict[str, float] = field(default_factory=dict)

    @property
    def single_tables(self) -> list[ActionTable]:
        """The tables of single aids (no combinations)."""
        return [t for t in self.tables if "+" not in t.type]


def robot_radius(robot: Robot) -> float:
    """Radius (m) of the disc the geometric planner plans for: half the footprint's diagonal."""
    return 0.5 * math.hypot(*robot.footprint)


def _line_of_sight(scenario: Scenario):
    from experiments.landmark_eval import line_of_sight

    def check(camera_xy: np.ndarray, landmark: Any) -> np.ndarray:
        return np.array([line_of_sight(scenario, p, landmark) for p in camera_xy], dtype=bool)
    return check


def planning_problem(scenario: Scenario, robot: str | None = None, cmax_cm2: float = 500.0, step: float = 0.1,
                     combinations: bool = True) -> PlanningProblem:
    """Path, action tables and action graph of the scenario's mission for ``robot`` (module docstring).

    Raises ValueError for ``cmax_cm2 <= 0`` or ``step <= 0``, KeyError for an unknown robot, and
    ``planning.path.PathError`` (a ValueError) when the goal cannot be reached."""
    cmax = float(cmax_cm2)
    if not (math.isfinite(cmax) and cmax > 0.0):
        raise ValueError(f"--cmax-cm2 must be a positive area in cm^2, got {cmax_cm2}")
    if not (math.isfinite(step) and 0.0 < step <= 1.0):
        raise ValueError(f"--step must be in (0, 1] m, got {step}")
    spec = scenario.robot(robot)
    timings: dict[str, float] = {}
    t0 = time.perf_counter()
    space = FreeSpace.from_room(scenario.room, scenario.obstacles)
    path = find_path(space, scenario.mission.start, scenario.mission.goal, robot_radius(spec), step)
    timings["path"] = 1e3 * (time.perf_counter() - t0)
    t0 = time.perf_counter()
    calibs = {cam.name: default_calibration(scenario, cam.name) for cam in scenario.cameras}
    poses = path.poses()
    tables = [overhead_table(path, name, OverheadFixModel.of(scenario, name, c, spec.name), spec.leds,
                             scenario.costs.overhead, led_visibility(scenario, c.position, poses, spec.leds))
              for name, c in calibs.items()]
    los = _line_of_sight(scenario)
    mount = CameraMount.of(spec.camera)
    tables += [landmark_table(path, lm, mount, LandmarkFixModel.of(scenario, lm.id, spec.name), scenario.costs.landmark,
                              los) for lm in scenario.landmarks]
    if combinations:
        tables = with_combinations(tables)
    timings["tables"] = 1e3 * (time.perf_counter() - t0)
    t0 = time.perf_counter()
    c0 = np.diag(np.square(C0_SIGMA))
    graph = build_action_graph(path, spec.odometry, providers(tables), c0, cmax,
                               start_heading=float(scenario.mission.start[2]),
                               goal_heading=float(scenario.mission.goal[2]),
                               turn_cost_per_rad=scenario.costs.turn_per_rad)
    timings["graph"] = 1e3 * (time.perf_counter() - t0)
    return PlanningProblem(scenario, spec, path, tables, graph, c0, cmax, calibs, timings)


def run_method(problem: PlanningProblem, method: str) -> PlanResult | SimpleResult:
    """Run ``method`` (:data:`METHODS`) on the problem; ``simple`` runs the simple strategy on the model."""
    if method not in METHODS:
        raise ValueError(f"unknown planning method {method!r}; known: {', '.join(METHODS)}")
    if method == "simple":
        sc = problem.scenario
        return simple_strategy(problem.path, problem.robot.odometry, problem.single_tables, problem.c0,
                               problem.cmax_cm2, turn_cost_per_rad=sc.costs.turn_per_rad,
                               start_heading=float(sc.mission.start[2]), goal_heading=float(sc.mission.goal[2]))
    kwargs: dict[str, Any] = {"dp": {"cost_unit": DP_COST_UNIT_S}, "fpas": {"eps": FPAS_EPS}}.get(method, {})
    return plan(problem.graph, method, **kwargs)


def plan_record(problem: PlanningProblem, result: PlanResult | SimpleResult, search_ms: float) -> dict[str, Any]:
    """``plan.json``: the stable keys first, then the extras (module docstring)."""
    g = problem.graph
    record = result.to_dict() if isinstance(result, SimpleResult) else result.to_dict(g)
    record.update({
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
    })
    if isinstance(result, SimpleResult):
        record["threshold_cm2"] = result.threshold_cm2
        record["exceeded"] = result.exceeded
    return record


def write_json(path: Path, record: dict[str, Any]) -> None:
    """Write ``record`` as strict JSON, atomically (folders created)."""
    ensure_parent(path)
    write_files_atomically([(path, json_bytes(record))])


def add_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Register ``plan`` (``func`` = :func:`plan_command`)."""
    p = subparsers.add_parser(
        "plan", help="plan the positioning actions along the mission path (paper 5)",
        description="Build the mission's geometric path and action graph, run a planning method (or the "
                    "simple strategy), write plan.json; optionally execute it in the testbed. Exit 0 feasible, "
                    "1 no feasible sequence under C_max, 2 bad input.")
    p.add_argument("--scenario", metavar="FILE", default=None,
                   help="scenario TOML file (default: the embedded assets/scenarios/lab.toml)")
    p.add_argument("--robot", metavar="NAME", default=None, help="robot (default: the scenario's first)")
    p.add_argument("--method", default="pareto", metavar="M",
                   help=f"one of {', '.join(METHODS)} (default: pareto, the exact search)")
    p.add_argument("--cmax-cm2", type=float, default=500.0, metavar="A",
                   help="bound on the 95 %% ellipse area along the path, cm^2 (default: 500)")
    p.add_argument("--step", type=float, default=0.1, metavar="M", help="path sampling step, m (default: 0.1)")
    p.add_argument("--execute", action="store_true",
                   help="also run the closed loop in the testbed (planned and simple), write execution.json "
                        "and Figs. 14 and 15")
    p.add_argument("--seed", type=int, default=0, help="seed of the execution's noise and frames (default: 0)")
    p.add_argument("--export-graph", metavar="F", default=None, help="write the action graph as JSON to F")
    p.add_argument("--out", metavar="DIR", required=True, help="output folder")
    p.set_defaults(func=plan_command)
    return p


def plan_command(args: argparse.Namespace) -> int:
    """Handler of ``plan`` (module docstring)."""
    if args.method not in METHODS:
        raise ValueError(f"--method: unknown planning method {args.method!r}; known: {', '.join(METHODS)}")
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise ValueError(f"--out {args.out!r} is a file; give a folder")
    scenario = load_scenario(args.scenario)
    problem = planning_problem(scenario, args.robot, args.cmax_cm2, args.step)
    t0 = time.perf_counter()
    result = run_method(problem, args.method)
    search_ms = 1e3 * (time.perf_counter() - t0)
    out.mkdir(parents=True, exist_ok=True)
    if args.export_graph:
        target = Path(args.export_graph)
        ensure_parent(target)
        write_files_atomically([(target, problem.graph.to_json().encode("utf-8"))])
    write_json(out / "plan.json", plan_record(problem, result, search_ms))
    cost = "-" if result.cost_s is None else f"{result.cost_s:.2f} s"
    area = "-" if result.max_area95_cm2 is None else f"{result.max_area95_cm2:.1f} cm^2"
    print(f"plan {args.method}: ok={result.ok} cost={cost} max area95={area} "
          f"({len(problem.graph.nodes)} nodes, {len(problem.graph.edge_arrays)} edges, path "
          f"{problem.path.length:.2f} m){'' if result.ok else ': ' + result.reason}")
    if args.execute:
        from experiments.execute import execute_and_report

        summary = execute_and_report(problem, result, out, args.seed)
        print(summary)
    return 0 if result.ok else 1
