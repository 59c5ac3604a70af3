"""vispos.studies.execute: closed-loop execution in the testbed with the real pipelines."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.stats import chi2

import vispos.studies.execute as execute_module
from planning.actions import single_aids
from planning.simple import SimplePolicy
from sim.scenario import load_scenario
from sim.testbed import Testbed as _Testbed
from uncertainty.odometry import OdometryModel, straight_segment, turn_q
from uncertainty.se2 import wrap_angle
from vispos.studies.execute import Fix, PlannedAction, _true_motion, execute, planned_actions, run_both
from vispos.studies.planning_problem import planning_problem, run_method

pytestmark = pytest.mark.slow  # renders, calibrations or processes: seconds to minutes

SAMPLES = 40  # the first 4 m of the mission: three planned overhead fixes under cam_west


@pytest.fixture(scope="module")
def problem():
    return planning_problem(load_scenario(None), cmax_cm2=500.0)


@pytest.fixture(scope="module")
def testbed(problem):
    with _Testbed(problem.scenario) as tb:
        yield tb


@pytest.fixture(scope="module")
def runs(problem, testbed):
    return run_both(problem, run_method(problem, "pareto"), seed=11, samples=SAMPLES, testbed=testbed)


def test_true_motion_draws_the_odometry_model_noise():
    od = OdometryModel(1e-3, 1e-3, 0.5)
    rng = np.random.default_rng(5)
    n = 1500
    ends = np.array([_true_motion(np.zeros(3), 1.0, 1.0, od, rng) for _ in range(n)])
    C = straight_segment(np.zeros((3, 3)), 1.0, 0.0, od.k, od.wheel_base)
    emp = np.cov((ends - [1.0, 0.0, 0.0]).T)
    # variance ratios within ~4 standard errors (sqrt(2 / n) = 3.7 %)
    np.testing.assert_allclose(np.diag(emp) / np.diag(C), 1.0, atol=0.15)
    assert emp[1, 2] / C[1, 2] == pytest.approx(1.0, abs=0.15)  # cross-track error follows the heading
    turns = np.array([_true_motion(np.zeros(3), 0.25 * math.pi, -0.25 * math.pi, od, rng)[2] for _ in range(n)])
    # a half turn on the spot: var(theta) = k |dphi| / b (docs/error-model.md, odometry)
    assert np.var(wrap_angle(turns - math.pi)) / (od.k_r * math.pi / od.wheel_base) == pytest.approx(1.0, abs=0.15)


def test_planned_execution_follows_the_model_profile(problem, runs):
    run = runs["planned"]
    result = run_method(problem, "pareto")
    acts = [a for a in planned_actions(problem, result) if a.sample < SAMPLES]
    assert len(acts) >= 3 and all(a.type == "overhead" for a in acts)
    rows = [r for r in run.rows if r["event"] == "action"]
    assert [r["sample"] for r in rows] == [a.sample for a in acts]
    assert all(r["ok"] for r in rows), [r["reason"] for r in rows]
    assert run.rows[-1]["cost_s"] == pytest.approx(sum(a.cost_s for a in acts))
    # the executed covariance on arrival equals the planner's profile up to the fixes the pipeline reports
    feasible, profile = problem.graph.check_sequence(result.actions)
    assert feasible
    model: dict[float, float] = {}
    for s, a in profile:
        model.setdefault(round(s, 9), a)
    first = acts[0].sample
    assert run.rows[0]["event"] == "start" and run.rows[0]["area95_cm2"] == pytest.approx(profile[0][1])
    for r in run.rows:
        if r["event"] != "arrive" or r["sample"] == 0:  # the model's sample 0 is c0, before the first turn
            continue
        want = model[round(r["s_m"], 9)]
        if r["sample"] <= first:  # before any fix: odometry alone, the model's turns and chords in sub-steps
            assert r["area95_cm2"] == pytest.approx(want, rel=1e-3)
        else:
            assert r["area95_cm2"] == pytest.approx(want, rel=0.15)
    # a fix merges in information form: never worse than either input
    prev = [run.rows[k - 1] for k, r in enumerate(run.rows) if r["event"] == "action"]
    for before, r in zip(prev, rows, strict=True):
        assert r["area95_cm2"] <= min(before["area95_cm2"], *r["fix_area95_cm2"]) * (1 + 1e-9)


def test_truth_inside_the_predicted_ellipse(runs):
    """The executed belief holds the truth at every sample. The 41 samples of a run are not independent (between
    two fixes they share one odometry drift and one fix error), so no per-sample coverage fraction is asserted:
    the largest NEES is held below the chi2(3) 1 - 1e-4 quantile (21.1), which a covariance 10x too small
    exceeds, and the mean NEES within a factor of 6 below / 3 above its expectation 3 (seeds 11-13 measured
    1.46-3.27, largest single NEES 15.5)."""
    bound = float(chi2.ppf(1.0 - 1e-4, 3))
    for run in runs.values():
        s = run.summary()
        assert s["samples"] == SAMPLES + 1
        nees = [r["nees"] for r in run.rows if r.get("nees") is not None]
        assert len(nees) >= SAMPLES + 1 and max(nees) < bound, (run.strategy, max(nees))
        assert 0.5 < s["mean_nees"] < 9.0, s
        assert s["rms_error_xy_cm"] < 20.0  # measured 3.0-6.1 cm over seeds 11-13


def test_simple_execution_decides_online(runs):
    run = runs["simple"]
    acts = [(k, r) for k, r in enumerate(run.rows) if r["event"] == "action"]
    assert len(acts) >= 2
    for k, r in acts:
        assert run.rows[k - 1]["event"] == "arrive" and run.rows[k - 1]["area95_cm2"] > 500.0
        assert r["type"] == "overhead" and r["aid"] == "cam_west"
    assert run.summary()["samples_above_cmax"] == len(acts)


def test_execution_is_seeded_and_a_failed_fix_keeps_the_estimate(problem, testbed):
    a = execute(problem, testbed, 3, planned=[], samples=8)
    b = execute(problem, testbed, 3, planned=[], samples=8)
    assert a.truth == b.truth and a.rows == b.rows
    # the robot turns to landmark 42, which faces away from it (it is on the far side of the partition): the
    # detection fails, the attempt costs its time and the estimate keeps its mean and covariance
    lm = problem.scenario.landmark(42)
    p5 = problem.path.points[5]
    psi = math.atan2(lm.position[1] - p5[1], lm.position[0] - p5[0])
    run = execute(problem, testbed, 3, planned=[PlannedAction(5, None, "landmark", 42, psi, 2.0)], samples=8)
    k = next(k for k, r in enumerate(run.rows) if r["event"] == "action")
    act, arrival = run.rows[k], run.rows[k - 1]
    assert not act["ok"] and act["reason"] and act["cost_s"] == 2.0 and act["fix_area95_cm2"] is None
    assert arrival["event"] == "arrive" and arrival["sample"] == 5
    np.testing.assert_allclose(run.estimate[k], run.estimate[k - 1], atol=1e-12)
    np.testing.assert_allclose(run.cov[k], run.cov[k - 1], atol=0.0)
    # it arrived facing the landmark: instead of the pass turn from the chord's bearing to the path's heading
    # (the run without the action, same seed), the turn from that bearing to psi
    j = next(j for j, r in enumerate(a.rows) if r["event"] == "arrive" and r["sample"] == 5)
    assert wrap_angle(run.estimate[k][2] - psi) == pytest.approx(0.0, abs=1e-12)
    chord = problem.path.points[5] - problem.path.points[4]
    beta = math.atan2(chord[1], chord[0])
    k_rl, base = (1e-3, 1e-3), 0.5
    np.testing.assert_allclose(
        np.asarray(run.cov[k - 1]) - turn_q(float(wrap_angle(psi - beta)), k_rl, base, beta),
        np.asarray(a.cov[j]) - turn_q(float(wrap_angle(problem.path.poses()[5, 2] - beta)), k_rl, base, beta),
        rtol=1e-9,
        atol=1e-15,
    )
    with pytest.raises(ValueError, match="exactly one"):
        execute(problem, testbed, 3, planned=[], policy=SimplePolicy([], 500.0), samples=2)


class _PlannedFixes:
    """An executor whose fixes report the planned nodes' covariances at the estimate (no correction)."""

    def __init__(self, problem, nodes):
        self.problem, self.nodes, self.last_reason = problem, list(nodes), None

    def fix(self, kind, aid, truth, prior, sample):
        return [Fix((kind, aid), prior, self.problem.graph.node(self.nodes.pop(0)).cov)]


def test_executed_motion_is_the_planners_model(problem):
    """With fixes that move no estimate and report the planned covariances, the estimate stays on the path and
    the executed covariance on arrival at every path sample is the planner's profile, landmark fixes (turns to
    their headings and back) included: the executor's turns, chords and sub-steps are the model's motion."""
    result = run_method(problem, "pareto")
    acts = planned_actions(problem, result)
    assert {a.type for a in acts} >= {"overhead", "landmark"}
    run = execute(problem, None, 0, planned=acts, source=_PlannedFixes(problem, result.actions))
    _, profile = problem.graph.check_sequence(result.actions)
    model: dict[float, float] = {}
    for s, area in profile:
        model.setdefault(round(s, 9), area)  # the first entry at a sample: the arriving covariance
    arrivals = [r for r in run.rows if r["event"] == "arrive" and r["sample"] > 0]
    assert len(arrivals) == len(problem.path) - 1
    for r in arrivals:
        assert r["area95_cm2"] == pytest.approx(model[round(r["s_m"], 9)], rel=1e-3), r["s_m"]
    assert run.summary()["max_area95_cm2"] == pytest.approx(result.max_area95_cm2, rel=1e-3)
    np.testing.assert_allclose(np.asarray(run.estimate)[:, :2][-1], problem.path.points[-1], atol=1e-9)


class _ModelFixes:
    """An executor whose fixes report the model's covariance of the aid at the action's path sample (no
    correction), and that fails the attempts ``fail(kind, aid, attempt)`` says, as an unanswered request."""

    def __init__(self, problem, fail):
        self.problem, self.fail = problem, fail
        self.tables = {(t.type, t.aid): t for t in problem.single_tables}
        self.last_reason, self.last_failed, self.attempts = None, None, []

    def fix(self, kind, aid, truth, prior, sample):
        i = sample
        out = []
        for k, a in single_aids(kind, aid):
            self.attempts.append((i, k, a))
            if self.fail(k, a, len(self.attempts)):
                self.last_reason, self.last_failed = "no_answer", (k, a)
                return None
            out.append(Fix((k, a), prior, self.tables[(k, a)].cov[i]))
        return out


def _run_with_failures(problem, fail):
    result = run_method(problem, "pareto")
    fixes = _ModelFixes(problem, fail)
    run = execute(
        problem,
        None,
        0,
        planned=planned_actions(problem, result),
        replanner=execute_module.Replanner(problem, "pareto"),
        source=fixes,
    )
    return result, fixes, run


def test_a_failed_action_is_planned_around_from_the_current_belief(problem):
    """The first attempt fails: it costs its time, leaves the covariance, and the robot plans again from where it
    stands; the new plan holds C_max on the model (the executed arrivals stay under it) and the run's cost is the
    failed attempt's plus the actions it then took."""
    result, _, run = _run_with_failures(problem, lambda kind, aid, attempt: attempt == 1)
    acts = [r for r in run.rows if r["event"] == "action"]
    assert not acts[0]["ok"] and acts[0]["reason"] == "no_answer" and all(r["ok"] for r in acts[1:])
    assert acts[0]["type"] == "overhead"  # no turn before it: the failure leaves the arriving covariance
    assert acts[0]["area95_cm2"] == pytest.approx(run.rows[run.rows.index(acts[0]) - 1]["area95_cm2"])
    assert len(run.replans) == 1 and run.replans[0]["ok"] and run.replans[0]["sample"] == acts[0]["sample"]
    summary = run.summary()
    assert summary["replans"] == 1 and summary["failed_actions"] == 1
    assert summary["max_area95_cm2"] <= problem.cmax_cm2 * (1 + 1e-3)
    assert summary["cost_s"] > result.cost_s  # the failed attempt was paid for


def test_an_aid_that_keeps_failing_is_given_up_at_that_place(problem):
    """An overhead camera that never answers: after MAX_FAILURES attempts at one sample the robot plans without it
    there, so no aid is tried more than MAX_FAILURES times at one sample and the run ends."""
    result = run_method(problem, "pareto")
    first = planned_actions(problem, result)[0]
    dead = first.aid if first.type == "overhead" else first.aid[0]
    _, fixes, run = _run_with_failures(problem, lambda kind, aid, attempt: aid == dead)
    tries: dict = {}
    for key in fixes.attempts:
        tries[key] = tries.get(key, 0) + 1
    assert max(n for (_, _, a), n in tries.items() if a == dead) <= execute_module.MAX_FAILURES
    assert len(run.replans) >= execute_module.MAX_FAILURES
    assert run.rows[-1]["sample"] == len(problem.path) - 1
