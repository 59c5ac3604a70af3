"""One design run, end to end (``vispos design``): the space, the objective, the baselines, the search, the curve of
cameras -> coverage, the designed scenario, the maps and table, the validation (rendered fixes and the designed
mission executed closed-loop) and ``design.json``.

The time budget covers the searches (the curve's runs and the main one, each given a share of the time left in
proportion to its number of free parameters); the models' tables, the baselines, the mission plans of the table and
the validation and the execution come on top, each timed in ``timings_s``.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from sim.scenario import Scenario, load_scenario
from vispos.studies.design.built import built_errors
from vispos.studies.design.coverage import CoverageModel, LayoutFixes
from vispos.studies.design.execution import execute_design
from vispos.studies.design.mission import MissionModel, mission_objective
from vispos.studies.design.missions import design_missions
from vispos.studies.design.output import designed_toml, layout_records, note_lines, table_lines
from vispos.studies.design.search import SearchResult, evolve, grid_layout, random_best
from vispos.studies.design.space import DesignSpace, Layout, designed_scenario, own_layout
from vispos.studies.design.validate import validate_design

__all__ = ["OBJECTIVES", "DesignRequest", "run_design"]

OBJECTIVES = ("coverage", "mission")
CALIBRATION_ERRORS = ("built", "shipped")
"""Where the designed cameras' calibration errors come from: calibrations in built labs, or the shipped ones."""
POPSIZE = {"coverage": 8, "mission": 3}
"""Differential evolution's population per free parameter: a mission layout's 1 + ``--missions`` plans take about a
second (0.4-1.3 s for 5 in the lab, by the machine's load), a coverage ~20 ms."""
DESIGNED_FILE = "designed.toml"
DesignFigures = Callable[
    [Sequence[tuple[str, Scenario, LayoutFixes]], np.ndarray, float, Sequence[dict[str, Any]], Path], list[str]
]
"""Draws a design run's figures from (map panels: title, scenario, fixes; the poses; the fix area bound; the cameras
-> coverage curve; the folder) and returns the files' names (:func:`vispos.report.design.design_figures`)."""


@dataclass(frozen=True)
class DesignRequest:
    """What ``vispos design`` was asked (its options, SI units but areas in cm^2)."""

    scenario: str | None
    cameras: int
    landmarks: int
    objective: str = "coverage"
    fix_area_cm2: float = 100.0
    cmax_cm2: float = 500.0
    budget_s: float = 120.0
    seed: int = 0
    poses: int = 1500
    random_layouts: int = 100
    heights_m: tuple[float, float] = (0.4, 1.0)
    validate_poses: int = 200
    validate_installations: int = 4
    validate: bool = True
    mission: bool = True
    missions: int = 4
    execute_runs: int = 5
    calibration_errors: str = "built"
    built_installations: int = 3


def _check(req: DesignRequest) -> None:
    if req.objective not in OBJECTIVES:
        raise ValueError(f"--objective: unknown objective {req.objective!r}; known: {', '.join(OBJECTIVES)}")
    if not (math.isfinite(req.budget_s) and req.budget_s > 0):
        raise ValueError(f"--budget-s must be a positive time, got {req.budget_s}")
    if req.poses < 10:
        raise ValueError(f"--poses must be >= 10, got {req.poses}")
    if req.missions < 0:
        raise ValueError(f"--missions must be >= 0, got {req.missions}")
    if req.execute_runs < 0:
        raise ValueError(f"--execute-runs must be >= 0, got {req.execute_runs}")
    if req.random_layouts < 1:
        raise ValueError(f"--random-layouts must be >= 1, got {req.random_layouts}")
    if req.calibration_errors not in CALIBRATION_ERRORS:
        raise ValueError(f"--calibration-errors must be one of {', '.join(CALIBRATION_ERRORS)}")
    if req.calibration_errors == "built" and req.built_installations < 1:
        raise ValueError(f"--built-installations must be >= 1, got {req.built_installations}")
    if req.objective == "mission" and not req.mission:
        raise ValueError("--objective mission needs the mission plans: drop --no-mission")


def _search_record(result: SearchResult, budget_s: float) -> dict[str, Any]:
    return {
        "budget_s": budget_s,
        "wall_s": result.wall_s,
        "evaluations": result.evaluations,
        "generations": result.generations,
        "layouts_per_min": result.layouts_per_min,
        "stopped": result.stopped,
        "best_objective": result.value,
    }


def run_design(req: DesignRequest, out: Path, say: Any = print, figures: DesignFigures | None = None) -> dict[str, Any]:
    """Run the design of ``req`` into folder ``out`` (module docstring); returns ``design.json``'s record (also
    written). ``say`` prints the table and one-line notes; ``figures`` draws the maps and the curve (none without
    it)."""
    from vispos.files import write_json
    from vispos.studies.campaign.runner import read_scenario_text

    _check(req)
    timings: dict[str, float] = {}
    t = time.monotonic()
    scenario = load_scenario(req.scenario)
    source, text = read_scenario_text(req.scenario)
    space = DesignSpace(scenario, req.cameras, req.landmarks, req.heights_m)
    errors = None
    if req.calibration_errors == "built" and req.cameras:
        names = [c.name for c in space.catalogue]
        errors = built_errors(scenario, source, text, names, req.built_installations, req.seed)
        timings["built_calibrations"] = time.monotonic() - t
    t = time.monotonic()
    cov_model = CoverageModel(space, req.fix_area_cm2, np.random.default_rng(req.seed), req.poses, errors)
    missions = design_missions(scenario, req.missions, req.seed) if req.mission else []
    mission = MissionModel(space, req.cmax_cm2, missions, errors) if req.mission else None
    timings["models"] = time.monotonic() - t
    objective = cov_model.objective if req.objective == "coverage" else mission.objective  # type: ignore[union-attr]

    # the baselines
    t = time.monotonic()
    own = own_layout(space)
    try:
        x_own: np.ndarray | None = space.encode(own)
    except ValueError:
        x_own = None  # the scenario's own layout has other counts, or sheets outside the space: not a start point
    x_grid = grid_layout(space, scenario.robot().camera.position[2])
    x_rand, rand_value, rand_s = random_best(space, objective, req.random_layouts, np.random.default_rng(req.seed + 1))
    # the search starts from the better of the two (the scenario's own on a tie): never worse than either
    x_start = x_rand if x_own is None or rand_value < float(objective(x_own)) else x_own
    timings["baselines"] = time.monotonic() - t

    # the searches: the curve's smaller camera counts, then the asked one
    counts = list(range(1, req.cameras)) if req.objective == "coverage" else []
    spaces = {k: DesignSpace(scenario, k, req.landmarks, req.heights_m, space.catalogue) for k in counts}
    dims = {**{k: s.dim for k, s in spaces.items()}, req.cameras: space.dim}
    share: dict[int, float] = {}
    curve = []
    t_search = time.monotonic()

    def budget(k: int) -> float:  # the time left, shared by the runs left in proportion to their dimensions
        left = req.budget_s - (time.monotonic() - t_search)
        share[k] = max(left, 0.0) * dims[k] / sum(d for j, d in dims.items() if j >= k)
        return max(share[k], 1e-3)

    for k in counts:
        sub = cov_model.with_space(spaces[k])
        r = evolve(spaces[k], sub.objective, budget(k), req.seed, desc=f"design {k} camera(s)")
        curve.append({"cameras": k, "coverage": sub.coverage(spaces[k].decode(r.x)), **_search_record(r, share[k])})
    main = evolve(
        space,
        objective,
        budget(req.cameras),
        req.seed,
        x0=x_start,
        popsize=POPSIZE[req.objective],
        desc=f"design {req.cameras} camera(s)",
    )
    timings["search"] = time.monotonic() - t_search
    best = space.decode(main.x)
    bad = space.violations(best)

    # the designed scenario, read back
    out.mkdir(parents=True, exist_ok=True)
    note = (
        f"designed by `vispos design --cameras {req.cameras} --landmarks {req.landmarks} --objective {req.objective} "
        f"--seed {req.seed}` from {source}"
    )
    toml, loaded = designed_toml(text, source, best, note)
    (out / DESIGNED_FILE).write_text(toml, encoding="utf-8")
    designed = Layout(loaded.cameras, loaded.landmarks, best.lenses)
    layouts = {"scenario": own, "grid": space.decode(x_grid), "random_best": space.decode(x_rand), "designed": designed}
    if req.cameras:
        curve.append(
            {
                "cameras": req.cameras,
                "coverage": cov_model.coverage(designed),
                **_search_record(main, share[req.cameras]),
            }
        )
    coverage = {k: cov_model.coverage(v) for k, v in layouts.items()}
    t = time.monotonic()
    mission_costs: dict[str, list[float | None]] = {k: [] for k in layouts}
    if mission is not None:
        mission_costs = {k: mission.costs_s(v) for k, v in layouts.items()}
    mission_cost = {k: v[0] if v else None for k, v in mission_costs.items()}  # the scenario's own mission
    mission_mean = {k: mission_objective(v) if v else None for k, v in mission_costs.items()}
    timings["mission_plans"] = time.monotonic() - t

    figure_files: list[str] = []
    if figures is not None:
        t = time.monotonic()
        fixes = {k: cov_model.fixes(layouts[k]) for k in ("scenario", "designed")}
        panels = [
            ("the scenario's own layout", scenario, fixes["scenario"]),
            ("the designed layout", designed_scenario(space, designed), fixes["designed"]),
        ]
        figure_files = figures(panels, cov_model.poses, req.fix_area_cm2, curve, out)
        timings["figures"] = time.monotonic() - t

    validation: dict[str, Any] = {"inside95": None, "area_ratio": None, "skipped": True}
    if req.validate:
        t = time.monotonic()
        validation = validate_design(
            cov_model,
            designed,
            toml,
            str(out / DESIGNED_FILE),
            req.validate_poses,
            req.seed,
            req.validate_installations,
        )
        timings["validation"] = time.monotonic() - t
        if req.execute_runs:
            t = time.monotonic()
            validation["execution"] = execute_design(
                space, designed, toml, str(out / DESIGNED_FILE), req.cmax_cm2, req.seed, req.execute_runs
            )
            timings["execution"] = time.monotonic() - t

    ok = bad == 0
    reason = "" if ok else f"the best layout found breaks {bad} constraint(s): no layout without violations was found"
    record = {
        "ok": ok,
        "reason": reason,
        "objective": req.objective,
        "scenario": source,
        "scenario_file": str(out / DESIGNED_FILE),
        "cameras": req.cameras,
        "landmarks": req.landmarks,
        "fix_area_cm2": req.fix_area_cm2,
        "cmax_cm2": req.cmax_cm2,
        "seed": req.seed,
        "poses": len(cov_model.poses),
        "random_layouts": req.random_layouts,
        "catalogue": [c.name for c in space.catalogue],
        "calibration_errors": _errors_record(req, cov_model, errors),
        "landmark_heights_m": list(space.heights),
        "coverage": coverage,
        "mission_cost_s": mission_cost,
        "missions": [m.to_dict() for m in missions],
        "mission_costs_s": mission_costs,
        "mission_mean_cost_s": mission_mean,
        "margin": {
            "coverage_vs_scenario": coverage["designed"] - coverage["scenario"],
            "coverage_vs_random_best": coverage["designed"] - coverage["random_best"],
            "coverage_vs_grid": coverage["designed"] - coverage["grid"],
        },
        "search": {
            **_search_record(main, share[req.cameras]),
            "total_budget_s": req.budget_s,
            "total_wall_s": timings["search"],
        },
        "random_best_wall_s": rand_s,
        "curve": curve,
        "layouts": {k: layout_records(v, scenario) for k, v in layouts.items()},
        "validation": validation,
        "timings_s": timings,
        "figures": figure_files,
    }
    write_json(out / "design.json", record)
    for line in table_lines(coverage, mission_cost, mission_mean):
        say(line)
    for line in note_lines(record):
        say(line)
    return record


def _errors_record(req: DesignRequest, model: CoverageModel, errors: dict[str, Any] | None) -> dict[str, Any]:
    """Where the calibration errors came from, and per catalogue camera the ratio of the standard deviations of its
    calibration parameters as built to the shipped calibration's (the median over the parameters)."""
    from vision.overhead.calibration import default_calibration

    ratios = {}
    for m in model.models:
        shipped = default_calibration(model.space.scenario, m.camera).errors
        if errors and m.camera in errors and shipped is not None:
            a = np.sqrt(np.diag(np.asarray(errors[m.camera].parameter_cov)))
            b = np.sqrt(np.diag(np.asarray(shipped.parameter_cov)))
            ratios[m.camera] = float(np.median(a[b > 0] / b[b > 0]))
    return {
        "source": req.calibration_errors,
        "installations": req.built_installations if req.calibration_errors == "built" else 0,
        "sd_ratio_built_to_shipped": ratios,
    }
