"""Chance-constrained planning (``planning.risk``, ``vispos.studies.planning_problem.chance_constrained``, ``vispos
plan --risk``, ``vispos validate margins``): the area ratio, the propagation's monotonicity that carries a
bounded fix through a plan, quantile tables and their interpolation, the planner's rounds, and the command
lines' errors. Fixed seeds."""

from __future__ import annotations

import dataclasses
import itertools
import json
from pathlib import Path

import numpy as np
import pytest

from planning.graph import area95_cm2, merge_batch
from planning.risk import MIN_TAIL, FixMargins, area_ratio, per_fix_level, quantile_table
from sim.scenario import Scenario
from vispos import cli
from vispos.studies.planning_problem import chance_constrained, fix_count, load_margins, planning_problem, run_method


def _spd(rng: np.random.Generator, n: int, size: int) -> np.ndarray:
    A = rng.normal(0.0, 1.0, (size, n, n))
    return A @ A.transpose(0, 2, 1) + 0.1 * np.eye(n)


def _margins(overhead: float, landmark: float, n: int = 4000) -> FixMargins:
    """Flat tables: every quantile the given factor."""
    table = quantile_table(np.ones(n))
    return FixMargins(
        {
            "overhead": {**table, "quantiles": [overhead] * len(table["levels"])},
            "landmark": {**table, "quantiles": [landmark] * len(table["levels"])},
        }
    )


def test_area_ratio_is_the_ratio_of_the_95_percent_ellipse_areas() -> None:
    """The ratio of the position ellipses' areas (``planning.graph.area95_cm2``), whatever the heading; a
    multiple of the prediction gives its factor."""
    rng = np.random.default_rng(0)
    P, R = _spd(rng, 3, 200), _spd(rng, 3, 200)
    assert area_ratio(P, R) == pytest.approx(area95_cm2(R) / area95_cm2(P), rel=1e-12)
    assert area_ratio(P, 1.7 * P) == pytest.approx(np.full(200, 1.7))
    R2 = R.copy()
    R2[:, 2, 2] *= 9.0
    assert area_ratio(P, R2) == pytest.approx(area_ratio(P, R))


def test_the_merge_and_propagation_are_monotone_in_the_loewner_order() -> None:
    """What carries a fix within its inflated prediction through the plan: a smaller prior and a smaller fix
    never give a larger merged covariance, nor after a propagation ``F C F^T + Q``."""
    rng = np.random.default_rng(1)
    C, S = _spd(rng, 3, 300), _spd(rng, 3, 300)
    C2, S2 = C + _spd(rng, 3, 300) * 0.3, S + _spd(rng, 3, 300) * 0.3
    diff = merge_batch(C2, S2) - merge_batch(C, S)
    assert np.all(np.linalg.eigvalsh(diff)[:, 0] > -1e-10)
    F = rng.normal(0.0, 1.0, (300, 3, 3))
    moved = F @ merge_batch(C2, S2) @ F.transpose(0, 2, 1) - F @ merge_batch(C, S) @ F.transpose(0, 2, 1)
    assert np.all(np.linalg.eigvalsh(moved)[:, 0] > -1e-9)


def test_quantile_table_tabulates_only_where_the_fixes_reach() -> None:
    rng = np.random.default_rng(2)
    r = 1.0 + rng.exponential(0.1, 3000)
    t = quantile_table(r)
    lv = np.asarray(t["levels"])
    assert t["n"] == 3000 and np.all((1.0 - lv) * 3000 >= MIN_TAIL - 1e-6)
    assert lv[-1] == pytest.approx(1.0 - MIN_TAIL / 3000)
    assert t["quantiles"] == pytest.approx(np.quantile(r, lv).tolist())
    assert t["median"] == pytest.approx(np.median(r)) and t["max"] == pytest.approx(r.max())
    with pytest.raises(ValueError, match="too few"):
        quantile_table(np.ones(2 * MIN_TAIL - 1))


def test_margin_factors_interpolate_clamp_and_refuse_beyond_the_table() -> None:
    rng = np.random.default_rng(3)
    m = FixMargins({"landmark": quantile_table(0.8 + rng.exponential(0.2, 5000))})
    levels = [0.6, 0.9, 0.99, 0.995, 0.999]
    f = [m.factor("landmark", lv) for lv in levels]
    assert all(a <= b for a, b in itertools.pairwise(f)) and f[0] == 1.0  # the median 0.94 is clamped
    t = m.tables["landmark"]
    k = len(t["levels"]) // 2
    assert m.factor("landmark", t["levels"][k]) == pytest.approx(max(1.0, t["quantiles"][k]))
    with pytest.raises(ValueError, match="beyond what its validation tabulates"):
        m.factor("landmark", 0.99999)
    with pytest.raises(ValueError, match="no validated fix margins for 'overhead'"):
        m.factor("overhead", 0.9)
    with pytest.raises(ValueError, match=r"risk must be in \(0, 0.5\)"):
        per_fix_level(0.5, 3)
    assert per_fix_level(0.05, 10) == pytest.approx(0.995)


def test_margin_files_round_trip_and_name_what_is_wrong(tmp_path: Path) -> None:
    m = _margins(1.05, 1.4)
    path = tmp_path / "m.json"
    path.write_text(json.dumps(m.to_dict()))
    assert load_margins(path).to_dict() == m.to_dict()
    bad = m.to_dict()
    bad["tables"]["landmark"]["quantiles"] = bad["tables"]["landmark"]["quantiles"][::-1][:-1]
    path.write_text(json.dumps(bad))
    with pytest.raises(ValueError, match="equal-length"):
        load_margins(path)
    path.write_text(json.dumps({**m.to_dict(), "format": "other"}))
    with pytest.raises(ValueError, match="key 'format'"):
        load_margins(path)
    path.write_text("{")
    with pytest.raises(ValueError, match="not JSON"):
        load_margins(path)


def _with_motion(m: FixMargins, factor: float, n: int = 4000) -> FixMargins:
    """``m`` with a flat motion margin: every quantile ``factor``."""
    table = quantile_table(np.ones(n), what="runs")
    return dataclasses.replace(
        m, motion={**table, "quantiles": [factor] * len(table["levels"]), "source": {"command": "test"}}
    )


def test_motion_margins_round_trip_and_a_version_1_file_has_none(tmp_path: Path) -> None:
    m = _with_motion(_margins(1.05, 1.4), 1.01)
    path = tmp_path / "m.json"
    path.write_text(json.dumps(m.to_dict()))
    loaded = load_margins(path)
    assert loaded.to_dict() == m.to_dict() and loaded.motion_factor(0.99) == pytest.approx(1.01)
    path.write_text(json.dumps({**_margins(1.05, 1.4).to_dict(), "version": 1}))
    old = load_margins(path)
    assert old.motion is None and old.factor("landmark", 0.99) == pytest.approx(1.4)
    with pytest.raises(ValueError, match="no motion margin"):
        old.motion_factor(0.99)
    bad = m.to_dict()
    bad["motion"] = {"levels": [0.5]}
    path.write_text(json.dumps(bad))
    with pytest.raises(ValueError, match="motion needs 'levels' and 'quantiles'"):
        load_margins(path)
    bad["motion"] = {**m.motion, "quantiles": [*m.motion["quantiles"][:-1], 0.5]}  # type: ignore[index]
    path.write_text(json.dumps(bad))
    with pytest.raises(ValueError, match="the motion margin: quantiles must be positive and non-decreasing"):
        load_margins(path)
    path.write_text(json.dumps({**m.to_dict(), "version": 3}))
    with pytest.raises(ValueError, match="unsupported version 3"):
        load_margins(path)


def test_the_motion_margin_is_one_more_event_and_tightens_the_bound(lab: Scenario) -> None:
    """With a motion margin the union bound has the plan's fixes and the motion as events, and the plan holds
    C_max divided by the motion's factor on the inflated fixes."""
    margins = _with_motion(_margins(1.05, 1.5), 1.02)
    problem, result, margin = chance_constrained(planning_problem(lab), "pareto", margins, 0.05)
    assert result.ok and margin.converged and margin.motion_factor == pytest.approx(1.02)
    assert margin.events == margin.fixes + 1 and margin.risk_bound <= 0.05 + 1e-12
    assert margin.level == pytest.approx(per_fix_level(0.05, margin.fixes_assumed + 1))
    assert problem.cmax_cm2 == margin.cmax_planned_cm2 == pytest.approx(500.0 / 1.02)
    ok, profile = problem.graph.check_sequence(result.actions)
    assert ok and max(a for _, a in profile) <= 500.0 / 1.02 * (1 + 1e-9)
    assert margin.source["motion"] == {"command": "test"} and "the closed loop's motion x1.0200" in margin.describe()


def test_a_unit_margin_plans_as_the_model_does(lab: Scenario) -> None:
    """With every factor 1 the chance-constrained plan is the model's own plan, found in one round."""
    base = run_method(planning_problem(lab), "pareto")
    problem, result, margin = chance_constrained(planning_problem(lab), "pareto", _margins(1.0, 1.0), 0.05)
    assert result.ok and result.actions == base.actions and result.cost_s == pytest.approx(base.cost_s)
    assert margin.converged and margin.rounds == 2 and margin.fixes == fix_count(problem, result)


def test_chance_constrained_plans_hold_the_bound_with_the_inflated_fixes(lab: Scenario) -> None:
    """Inflated fixes: the plan is feasible on the inflated graph, costs no less than the model's plan, has no
    more fixes than its margin assumed (so the union bound holds: risk_bound <= risk), and the factors are the
    margins' at the per-fix level."""
    base = run_method(planning_problem(lab), "pareto")
    margins = _margins(1.05, 1.5)
    problem, result, margin = chance_constrained(planning_problem(lab), "pareto", margins, 0.05)
    assert result.ok and margin.converged
    assert margin.fixes <= margin.fixes_assumed and margin.risk_bound <= 0.05 + 1e-12
    assert margin.level == pytest.approx(per_fix_level(0.05, margin.fixes_assumed))
    assert margin.factors == {"overhead": 1.05, "landmark": 1.5}
    ok, profile = problem.graph.check_sequence(result.actions)
    assert ok and max(a for _, a in profile) <= 500.0 * (1 + 1e-9)
    assert result.cost_s >= base.cost_s - 1e-9
    landmark = next(t for t in problem.tables if t.type == "landmark")
    plain = next(t for t in planning_problem(lab).tables if t.aid == landmark.aid and t.type == "landmark")
    assert np.allclose(landmark.cov[landmark.valid], 1.5 * plain.cov[plain.valid])
    with pytest.raises(ValueError, match="simple strategy"):
        chance_constrained(planning_problem(lab), "simple", margins, 0.05)


def _summary(folder: Path, sensor: str, n: int = 1000) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    table = quantile_table(1.0 + np.random.default_rng(4).exponential(0.05, n))
    path = folder / "summary.json"
    path.write_text(json.dumps({"sensor": sensor, "installations": 10, "fix_margins": table, "run": {"trials": n}}))
    manifest = {"seed": 9, "n_poses": 30, "n_trials": 50, "n_installations": 10, "scenario_name": "lab"}
    (folder / "manifest.json").write_text(json.dumps({**manifest, "estimator": "sheet", "calibration": "in_place"}))
    return path


def test_validate_margins_combines_one_summary_per_sensor(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    a, b = _summary(tmp_path / "o", "overhead"), _summary(tmp_path / "l", "landmark")
    out = tmp_path / "m.json"
    assert cli.main(["validate", "margins", str(a), str(b), "--out", str(out)]) == 0
    m = load_margins(out)
    assert set(m.tables) == {"overhead", "landmark"} and m.source["landmark"]["seed"] == 9
    assert m.source["landmark"]["command"] == (
        "vispos validate landmark --installations 10 --poses 30 --trials 50 --seed 9 --estimator sheet"
    )
    assert "fix margins: overhead x" in capsys.readouterr().out
    assert cli.main(["validate", "margins", str(a), str(a), "--out", str(out)]) == 2
    assert "a second overhead campaign" in capsys.readouterr().err
    bare = tmp_path / "bare.json"
    bare.write_text(json.dumps({"sensor": "landmark"}))
    assert cli.main(["validate", "margins", str(bare), "--out", str(out)]) == 2
    assert "no 'fix_margins'" in capsys.readouterr().err
    assert load_margins(out).tables.keys() == {"overhead", "landmark"}  # the failed runs left it as it was


def test_plan_cli_states_its_margin_and_refuses_bad_risks(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    margins = tmp_path / "m.json"
    margins.write_text(json.dumps(_margins(1.02, 1.2).to_dict()))
    assert cli.main(["plan", "--margins", str(margins), "--risk", "0.1", "--out", str(tmp_path / "p")]) == 0
    record = json.loads((tmp_path / "p" / "plan.json").read_text())
    assert record["risk"] == 0.1 and record["margin"]["factors"] == {"overhead": 1.02, "landmark": 1.2}
    assert record["margin"]["risk_bound"] <= 0.1 + 1e-12 and record["max_area95_cm2"] <= 500.0
    assert "margin: fixes inflated overhead x1.020, landmark x1.200" in capsys.readouterr().out
    assert cli.main(["plan", "--no-margin", "--out", str(tmp_path / "n")]) == 0
    assert json.loads((tmp_path / "n" / "plan.json").read_text())["margin"] is None
    for risk in ("0", "0.5", "nan"):
        assert cli.main(["plan", "--risk", risk, "--margins", str(margins), "--out", str(tmp_path / "x")]) == 2
        assert "--risk must be a probability in (0, 0.5)" in capsys.readouterr().err
    assert cli.main(["plan", "--margins", str(tmp_path / "none.json"), "--out", str(tmp_path / "x")]) == 2
    assert "cannot read fix margins" in capsys.readouterr().err
