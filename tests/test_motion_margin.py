"""The closed loop's motion margin (``vispos.studies.motion_margin``, ``vispos validate motion``): fixes drawn from
the models have the predicted covariance and share their aid's systematic part, the closed loop's motion grows
the executed area a little beyond the plan's, and the command writes and refuses what it should. Fixed seeds."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from scipy.stats import chi2

from planning.risk import FixMargins, quantile_table
from sim.scenario import Scenario
from vispos import cli
from vispos.studies.execute import ModelFixes
from vispos.studies.motion_margin import motion_ratios
from vispos.studies.planning_problem import PlanningProblem, load_margins, planning_problem, run_method

pytestmark = pytest.mark.slow  # closed-loop runs and plans: seconds


@pytest.fixture(scope="module")
def problem(lab: Scenario) -> PlanningProblem:
    return planning_problem(lab, cmax_cm2=500.0)


def _band(n: int, dof: int = 3) -> tuple[float, float]:
    """The two-sided 99.9 % band of a mean of ``n`` chi-square(``dof``) values."""
    return chi2.ppf(0.0005, dof * n) / n, chi2.ppf(0.9995, dof * n) / n


def test_model_fixes_have_the_predicted_covariance_and_share_the_systematic_part(problem: PlanningProblem) -> None:
    """Over many runs a fix's error has its reported covariance (mean NEES in its band), and the difference of two
    fixes of one aid in one run only the per-frame parts (``2 C_frame``): the systematic part is drawn once."""
    table = next(t for t in problem.single_tables if t.type == "overhead" and np.any(t.valid))
    i = int(np.flatnonzero(table.valid)[0])
    ((key, cov_frame, cov_sys),) = problem.fix_parts_at(i, "overhead", table.aid)
    truth = np.array([*problem.path.points[i], problem.path.headings[i]])
    n = 2000
    nees, nees_diff = np.empty(n), np.empty(n)
    for k in range(n):
        source = ModelFixes(problem, np.random.default_rng(k))
        a = source.fix("overhead", table.aid, truth, truth, i)[0]
        b = source.fix("overhead", table.aid, truth, truth, i)[0]
        e, d = a.pose - truth, b.pose - a.pose
        nees[k] = e @ np.linalg.solve(a.cov, e)
        nees_diff[k] = d @ np.linalg.solve(2.0 * cov_frame, d)
    assert a.aid == key and np.allclose(a.cov, cov_frame + cov_sys) and np.allclose(a.cov_sys, cov_sys)
    lo, hi = _band(n)
    assert lo <= nees.mean() <= hi and lo <= nees_diff.mean() <= hi


def test_the_closed_loops_motion_grows_the_area_a_little_beyond_the_plan(
    lab: Scenario, problem: PlanningProblem
) -> None:
    """Fixes that report exactly their predictions still move the estimate; the arcs back onto the path grow the
    covariance along other directions than the plan's straight chords, which widens the thin ellipse: on the lab
    mission each run's largest ratio near the bound is above 1, by at most a few per cent."""
    result = run_method(problem, "pareto")
    r = motion_ratios(problem, result, 6, seed=3)
    assert r.shape == (6,) and np.all((r > 1.0) & (r < 1.05)), r
    assert np.array_equal(r, motion_ratios(problem, result, 6, seed=3))  # seeded
    easy = planning_problem(lab, cmax_cm2=1e6)
    with pytest.raises(ValueError, match="no sample where its motion can matter"):
        motion_ratios(easy, run_method(easy, "pareto"), 2, seed=0)


def test_validate_motion_adds_the_table_and_names_bad_input(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    table = quantile_table(np.full(4000, 1.01))
    margins = tmp_path / "m.json"
    margins.write_text(json.dumps(FixMargins({"overhead": table, "landmark": table}).to_dict()))
    out = tmp_path / "out.json"
    argv = ["validate", "motion", "--margins", str(margins), "--runs", "5", "--cmax-cm2", "500,800", "--seed", "1"]
    assert cli.main([*argv, "--out", str(out)]) == 0
    m = load_margins(out)
    assert m.motion is not None and m.motion["n"] == 10 and [p["cmax_cm2"] for p in m.motion["plans"]] == [500, 800]
    assert m.motion["source"]["command"] == "vispos validate motion --runs 5 --cmax-cm2 500,800 --seed 1"
    assert m.tables["overhead"]["quantiles"] == table["quantiles"]  # the fix margins kept as they were
    assert "motion margin over 10 runs" in capsys.readouterr().out
    written = out.read_bytes()
    for bad, message in (
        (["--cmax-cm2", "0"], "--cmax-cm2 must be positive areas"),
        (["--cmax-cm2", "a,b"], "--cmax-cm2 must be areas in cm^2 separated by commas"),
        (["--runs", "0"], "--runs must be at least 1"),
        (["--runs", "2"], "too few validated runs for margins"),
    ):
        assert cli.main([*argv, *bad, "--out", str(out)]) == 2, bad
        assert message in capsys.readouterr().err
    assert cli.main(["validate", "motion", "--margins", str(tmp_path / "no.json"), "--out", str(out)]) == 2
    assert "cannot read fix margins" in capsys.readouterr().err
    assert out.read_bytes() == written  # the failed runs left it as it was
