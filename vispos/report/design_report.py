"""The report of a design run (``vispos design``): ``report.html`` + ``report.json`` beside ``design.json``, in the
report model of :mod:`vispos.report.html` (each section's conclusion computed from its claims).

Two sections, built from ``design.json``'s record alone:

* **design** -- the objective table (the scenario's own layout, the grid, the best random layout, the designed
  one: coverage, the scenario's mission cost, the mean over the missions and each mission's cost), the missions,
  the coverage maps and the cameras -> coverage curve, the designed scenario's path; claims: the designed coverage
  beats the scenario's own layout and the best random one, and the designed layout's mission cost (the scenario's
  mission, and the mean over the missions) is no higher than the scenario's own layout's;
* **validation** -- the rendered fixes (truth inside the predicted 95 % ellipse, its interval containing 0.95;
  the measured over the predicted area) and the designed mission executed closed-loop (every run under C_max).

"Beats" is strict, except that two layouts at 100 % coverage are a tie no layout can break: the goal is met there.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

from vispos.report.design import CURVE_FILE, MAPS_FILE
from vispos.report.html import Claim, Figure, Report, Section, Table

__all__ = ["LAYOUTS", "design_section", "validation_section", "write_design_report"]

LAYOUTS = {
    "scenario": "the scenario's own",
    "grid": "grid",
    "random_best": "best random",
    "designed": "designed",
}
"""The compared layouts of ``design.json`` and their names in the report."""
_CAPTIONS = {
    MAPS_FILE: "The scenario's own layout (top) and the designed one: every sampled free pose coloured by its best "
    "95 % fix area (grey crosses: no fix; black rings: above the bound).",
    CURVE_FILE: "Coverage against the number of overhead cameras (each count searched with the same landmarks).",
}


def _pct(v: float | None) -> str:
    return "-" if v is None else f"{100 * v:.1f} %"


def _s(v: float | None) -> str:
    return "not planned" if v is None else f"{v:.2f} s"


def _beats(claim: str, designed: float, other: float, name: str) -> Claim:
    """The claim that the designed coverage beats ``other``'s (module docstring: a tie at 100 % is met)."""
    met = designed > other or designed == other == 1.0
    return Claim(claim, f"{_pct(designed)} against {_pct(other)}", f"higher than {name} (or both 100 %)", bool(met))


def _no_higher(claim: str, designed: float | None, own: float | None) -> Claim:
    """The claim that the designed layout's cost is no higher than the scenario's own layout's (None: not planned)."""
    met = None if designed is None or own is None else bool(designed <= own + 1e-9)
    return Claim(claim, f"{_s(designed)} against {_s(own)}", "no higher than the scenario's own layout's", met)


def _mission_cell(costs: Sequence[float | None]) -> str:
    return ", ".join("-" if c is None else f"{c:.2f}" for c in costs)


def design_section(record: dict[str, Any]) -> Section:
    """The design section of a run's ``design.json`` ``record`` (module docstring)."""
    cov, cost, mean = record["coverage"], record["mission_cost_s"], record["mission_mean_cost_s"]
    per = record["mission_costs_s"]
    search = record["search"]
    section = Section(
        "design",
        f"Infrastructure design: {record['cameras']} camera(s) and {record['landmarks']} landmark(s) by "
        f"{record['objective']}",
    )
    section.paragraphs.append(
        f"Scenario `{record['scenario']}`; a pose is covered by a fix of at most {record['fix_area_cm2']:g} cm² "
        f"(the best single action among {record['poses']} free poses); the missions are planned under C_max = "
        f"{record['cmax_cm2']:g} cm². Search: {search['evaluations']} layouts in {search['wall_s']:.1f} s "
        f"({search['layouts_per_min']:.0f} per minute, stopped: {search['stopped']}); the best of "
        f"{record['random_layouts']} random layouts is the random baseline. The designed scenario: "
        f"`{record['scenario_file']}`."
    )
    section.tables.append(
        Table(
            "The objectives of the compared layouts: coverage, the scenario's mission cost, the mean cost over all "
            "the missions (an infeasible mission counts 1000 s) and each mission's cost (s, '-': no plan).",
            ["layout", "coverage (%)", "mission cost (s)", "mean of missions (s)", "per mission (s)"],
            [
                [
                    name,
                    100 * cov[k],
                    "-" if cost[k] is None else cost[k],
                    "-" if mean[k] is None else mean[k],
                    _mission_cell(per[k]),
                ]
                for k, name in LAYOUTS.items()
            ],
        )
    )
    if record["missions"]:
        section.tables.append(
            Table(
                "The missions (the scenario's own first; start and goal x, y in m).",
                ["mission", "kind", "start", "goal", "path (m)"],
                [
                    [i, m["kind"], _xy(m["start"]), _xy(m["goal"]), m["path_length_m"]]
                    for i, m in enumerate(record["missions"])
                ],
            )
        )
    section.figures += [Figure(f, _CAPTIONS.get(f, f)) for f in record["figures"]]
    section.claims += [
        _beats(
            "designed coverage beats the scenario's own layout",
            cov["designed"],
            cov["scenario"],
            "the scenario's own layout's",
        ),
        _beats(
            "designed coverage beats the best random layout",
            cov["designed"],
            cov["random_best"],
            "the best random layout's",
        ),
    ]
    if record["missions"]:  # planned unless --no-mission
        section.claims += [
            _no_higher("designed layout's cost of the scenario's mission", cost["designed"], cost["scenario"]),
            _no_higher(
                f"designed layout's mean cost over the {len(record['missions'])} missions",
                mean["designed"],
                mean["scenario"],
            ),
        ]
    section.wall_s = sum(v for k, v in record["timings_s"].items() if k not in ("validation", "execution"))
    return section


def _xy(pose: Sequence[float]) -> str:
    return f"({pose[0]:.2f}, {pose[1]:.2f})"


def validation_section(record: dict[str, Any]) -> Section:
    """The validation section of a run's ``design.json`` ``record`` (module docstring)."""
    v = record["validation"]
    section = Section("validation", "Validation of the design on rendered frames")
    if v.get("skipped"):
        section.paragraphs.append("Skipped (`--no-validate`).")
        return section
    inside = v.get("inside95")
    section.paragraphs.append(
        f"{v['poses']} poses of the designed room in {v['installations']} built labs, the coverage model's best "
        f"action taken with the real pipelines: {v['fixes']} fixes ({v['no_fix_promised']} poses without a promised "
        "fix). The interval is Clopper-Pearson's over the fixes as independent (those of one lab share its build "
        "errors)."
    )
    if inside is not None:
        section.claims += [
            Claim(
                "truth inside the predicted 95 % ellipse (rendered fixes)",
                f"{_pct(inside['fraction'])} of {inside['n']} fixes [{inside['cp95'][0]:.3f}, {inside['cp95'][1]:.3f}]",
                "the 95 % interval contains 0.95",
                bool(inside["contains_0.95"]),
            ),
            Claim("measured over predicted 95 % area (rendered fixes)", f"{v['area_ratio']:.2f}", "-", None),
        ]
        section.tables.append(
            Table(
                "The rendered fixes by sensor.",
                ["sensor", "fixes", "inside 95 % (%)", "interval", "area ratio"],
                [
                    [k, p["n"], 100 * p["inside95"], f"[{p['cp95'][0]:.3f}, {p['cp95'][1]:.3f}]", p["area_ratio"]]
                    for k, p in v.get("by_sensor", {}).items()
                ],
            )
        )
    ex = v.get("execution")
    if ex is not None:
        section.paragraphs.append(_execution_text(ex))
        if ex["runs"]:
            section.claims += [
                Claim(
                    "the designed mission executed closed-loop under C_max",
                    f"{ex['runs_under_cmax']} of {ex['runs']} runs, largest executed area "
                    f"{ex['max_area95_cm2']:.1f} cm²",
                    f"every run under C_max = {ex['cmax_cm2']:g} cm²",
                    ex["runs_under_cmax"] == ex["runs"],
                ),
                Claim(
                    "truth inside the predicted 95 % ellipse along the executed runs",
                    f"{_pct(ex['inside95']['fraction'])} of {ex['inside95']['n']} path samples",
                    "-",
                    None,
                ),
            ]
        else:
            section.claims.append(
                Claim(
                    "the designed mission executed closed-loop under C_max",
                    f"no plan: {ex['plan']['reason']}",
                    f"every run under C_max = {ex['cmax_cm2']:g} cm²",
                    False,
                )
            )
    section.wall_s = sum(record["timings_s"].get(k, 0.0) for k in ("validation", "execution"))
    return section


def _execution_text(ex: dict[str, Any]) -> str:
    plan = ex["plan"]
    how = "chance-constrained (the scenario's validated fix margins)" if plan["chance_constrained"] else "on the models"
    if not ex["runs"]:
        return f"The designed mission ({how}) has no plan: {plan['reason']}."
    return (
        f"The scenario's mission in the nominal designed room, its cameras calibrated in place by the real pipeline, "
        f"planned by the exact search {how}: {_s(plan['cost_s'])}; executed closed-loop on rendered frames "
        f"{ex['runs']} times (seeds {ex['seeds'][0]}-{ex['seeds'][-1]}), {ex['failed_actions']} failed action(s)."
    )


def write_design_report(record: dict[str, Any], out: Path) -> Path:
    """Write ``report.html`` and ``report.json`` of the design run ``record`` into ``out``; the HTML path."""
    report = Report(
        "vispos design",
        record["scenario"],
        {"objective": record["objective"], "seed": record["seed"], "designed scenario": record["scenario_file"]},
    )
    report.add_section(design_section(record))
    report.add_section(validation_section(record))
    return report.write(out)
