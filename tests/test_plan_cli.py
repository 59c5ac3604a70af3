"""``vispos plan`` and ``vispos bench planning``: stable plan.json keys, the exported graph re-checks the plan,
bad input exits 2 with a clear message."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from planning.graph import ActionGraph
from sim.scenario import default_scenario_path
from vispos import cli

pytestmark = pytest.mark.slow

STABLE_KEYS = ["method", "ok", "reason", "cost_s", "actions", "max_area95_cm2", "profile"]


def _strict(path: Path) -> dict:
    def no_constant(name: str) -> None:
        raise AssertionError(f"{path.name} holds {name}: not strict JSON")

    return json.loads(path.read_text(encoding="utf-8"), parse_constant=no_constant)


@pytest.fixture(scope="module")
def planned(tmp_path_factory):
    out = tmp_path_factory.mktemp("plan")
    graph = out / "graph.json"
    code = cli.main(
        ["plan", "--method", "pareto", "--cmax-cm2", "500", "--out", str(out), "--export-graph", str(graph)]
    )
    return code, out, graph


def test_plan_writes_the_stable_keys(planned):
    code, out, _ = planned
    assert code == 0
    plan = _strict(out / "plan.json")
    assert list(plan)[: len(STABLE_KEYS)] == STABLE_KEYS
    assert plan["method"] == "pareto" and plan["ok"] is True and plan["reason"] == ""
    assert plan["actions"] and all(set(a) == {"node", "s_m", "type", "aid", "p_success"} for a in plan["actions"])
    # actions that can fail: the expected cost is the one minimised, at least the first-attempt cost
    assert plan["expected_cost_s"] >= plan["cost_s"] and 0.0 < plan["p_success"] <= 1.0
    assert plan["p_success"] == pytest.approx(math.prod(a["p_success"] for a in plan["actions"]))
    assert plan["success"]["answer"] == 1.0 and set(plan["success"]["bands"]) <= {"overhead", "landmark"}
    assert all(set(p) == {"s_m", "area95_cm2"} for p in plan["profile"])
    assert plan["max_area95_cm2"] == max(p["area95_cm2"] for p in plan["profile"]) <= 500.0
    s = [a["s_m"] for a in plan["actions"]]
    assert s == sorted(s) and 12.0 < plan["path_length_m"] < 14.0
    assert plan["cmax_cm2"] == 500.0 and len(plan["c0"]) == 3 and plan["nodes"] > 100 and plan["edges"] > plan["nodes"]
    assert set(plan["timings_ms"]) == {"path", "tables", "graph", "search"}


def test_exported_graph_rechecks_the_plan(planned):
    _, out, graph_path = planned
    plan = _strict(out / "plan.json")
    g = ActionGraph.from_json(graph_path.read_text(encoding="utf-8"))
    nodes = [a["node"] for a in plan["actions"]]
    for a in plan["actions"]:
        nd = g.node(a["node"])
        assert (nd.type, nd.s_m) == (a["type"], a["s_m"])
        assert nd.aid == (tuple(a["aid"]) if isinstance(a["aid"], list) else a["aid"])
    ok, profile = g.check_sequence(nodes)
    assert ok
    np.testing.assert_allclose([(p["s_m"], p["area95_cm2"]) for p in plan["profile"]], profile, rtol=1e-12)
    assert g.sequence_cost(nodes) == pytest.approx(plan["cost_s"])
    # dropping the last action breaks the bound: the plan is tight, not padded
    assert not g.check_sequence(nodes[:-1])[0]


def test_other_methods_and_the_simple_strategy(tmp_path):
    assert cli.main(["plan", "--method", "conservative", "--out", str(tmp_path / "c")]) == 0
    cons = _strict(tmp_path / "c" / "plan.json")
    assert cons["ok"] and cons["max_area95_cm2"] <= 500.0
    # the simple strategy exceeds C_max on the default mission: plan.json says so and the exit code is 1
    assert cli.main(["plan", "--method", "simple", "--out", str(tmp_path / "s")]) == 1
    simple = _strict(tmp_path / "s" / "plan.json")
    assert list(simple)[: len(STABLE_KEYS)] == STABLE_KEYS
    assert simple["ok"] is False and simple["exceeded"] is True and "C_max exceeded" in simple["reason"]
    assert simple["max_area95_cm2"] > 500.0 and all(a["node"] is None for a in simple["actions"])
    assert simple["cost_s"] > cons["cost_s"] * 0.5


def _lab_with(tmp_path: Path, old: str, new: str) -> Path:
    text = default_scenario_path().read_text(encoding="utf-8")
    assert old in text
    path = tmp_path / "changed.toml"
    path.write_text(text.replace(old, new), encoding="utf-8")
    return path


@pytest.mark.parametrize(
    "argv, message",
    [
        (["--method", "astar"], "unknown planning method 'astar'"),
        (["--cmax-cm2", "-5"], "--cmax-cm2 must be a positive area"),
        (["--step", "0"], "--step must be in [0.02, 1]"),
        (["--step", "1e-9"], "--step must be in [0.02, 1]"),
        (["--robot", "nobody"], "no robot 'nobody'"),
        (["--pa-answer", "0"], "--pa-answer must be a probability in (0, 1]"),
        (["--pa-answer", "1.5"], "--pa-answer must be a probability in (0, 1]"),
    ],
)
def test_bad_input_exits_2(tmp_path, capsys, argv, message):
    assert cli.main(["plan", *argv, "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and message in err and "Traceback" not in err
    assert not (tmp_path / "o" / "plan.json").exists()


def test_unreachable_goal_exits_2(tmp_path, capsys):
    # the goal 5 cm from the desk: the robot fits there (the scenario loads), but the planner, which turns it on
    # the spot (a disc of the footprint's half diagonal), cannot reach it
    scenario = _lab_with(tmp_path, "goal = [11.0, 3.0, 0.0]", "goal = [11.0, 3.85, 0.0]")
    assert cli.main(["plan", "--scenario", str(scenario), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: goal (11.000, 3.850) has clearance 0.350 m < robot radius 0.500 m")
    # inside the desk it is not a scenario at all: refused when the scenario is read, naming the key
    scenario = _lab_with(tmp_path, "goal = [11.0, 3.0, 0.0]", "goal = [11.0, 5.5, 0.0]")
    assert cli.main(["plan", "--scenario", str(scenario), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert "mission.goal" in err and "stands on obstacle 'desk'" in err


def test_an_unreliable_overhead_service_raises_the_expected_cost(planned, tmp_path):
    """With the overhead service answering 4 requests in 5 the plan's expected cost exceeds the reliable plan's,
    and no plan is cheaper in expectation than its own first-attempt cost."""
    assert cli.main(["plan", "--pa-answer", "0.8", "--out", str(tmp_path)]) == 0
    unreliable, reliable = _strict(tmp_path / "plan.json"), _strict(planned[1] / "plan.json")
    assert unreliable["success"]["answer"] == 0.8
    assert unreliable["expected_cost_s"] > reliable["expected_cost_s"]
    assert unreliable["expected_cost_s"] > unreliable["cost_s"] and unreliable["p_success"] < reliable["p_success"]
    assert unreliable["max_area95_cm2"] <= 500.0


def test_infeasible_bound_writes_ok_false_and_exits_1(tmp_path):
    # 20 cm^2 is about the start covariance's own ellipse: nothing keeps the robot under it
    assert cli.main(["plan", "--cmax-cm2", "20", "--out", str(tmp_path)]) == 1
    plan = _strict(tmp_path / "plan.json")
    assert plan["ok"] is False and plan["reason"] == "no feasible sequence under C_max"
    assert plan["cost_s"] is None and plan["actions"] == []


def test_bench_planning_json(tmp_path):
    target = tmp_path / "bench.json"
    assert cli.main(["bench", "planning", "--sizes", "100", "--repeats", "1", "--json", str(target)]) == 0
    res = _strict(target)
    for m in ("pareto", "dp", "fpas", "conservative"):
        assert set(res[m]) == {"100"} and res[m]["100"] > 0.0
        assert res["results"][m]["100"]["ok"]
    assert abs(res["graphs"]["100"]["nodes"] - 100) <= 2 and res["machine"]["cpu_count"] >= 1
    for m in ("pareto", "dp"):
        kept = res["labels_kept"][m]["100"]
        assert set(kept) == {"total", "max", "mean", "nodes"} and 1 <= kept["max"] <= kept["total"]
    assert cli.main(["bench", "planning", "--sizes", "ten"]) == 2


def test_execute_writes_the_execution_and_both_figures(tmp_path):
    import cv2

    assert cli.main(["plan", "--step", "0.2", "--execute", "--seed", "3", "--out", str(tmp_path)]) == 0
    ex = _strict(tmp_path / "execution.json")
    assert ex["seed"] == 3 and ex["cmax_cm2"] == 500.0 and set(ex["executions"]) == {"planned", "simple"}
    plan = _strict(tmp_path / "plan.json")
    planned = ex["executions"]["planned"]
    acts = [r for r in planned["rows"] if r["event"] == "action"]
    assert [round(r["s_m"], 9) for r in acts] == [round(a["s_m"], 9) for a in plan["actions"]]
    assert planned["summary"]["cost_s"] == pytest.approx(plan["cost_s"])
    assert planned["summary"]["samples"] == plan["path_samples"] + 1
    lo, hi = planned["summary"]["inside95_interval"]
    assert lo <= planned["summary"]["inside95_fraction"] <= hi
    for name in ("fig14_plan.png", "fig15_execution.png"):
        image = cv2.imread(str(tmp_path / name))
        assert image is not None and image.shape[0] > 400 and image.std() > 5
