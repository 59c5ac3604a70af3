"""Tests for planning.graph and planning.search: the action graph, its rule, and the four searches."""

import itertools
import json
import math

import numpy as np
import pytest

import planning.search as search_module
from planning.bench import _graph_with_nodes, bench_planning, synthetic_graph
from planning.graph import RULE, ActionGraph, ActionNode, Ahead, Edge, build_action_graph
from planning.path import FreeSpace, find_path, straight_path
from planning.search import (
    BOUNDS,
    NO_FEASIBLE,
    TMAX_EXCEEDED,
    _bin_width,
    _Completions,
    _Cover,
    _dp_printed,
    _gc_edges,
    _label_search,
    _Relaxation,
    conservative,
    dp,
    fpas,
    pareto,
    plan,
)
from uncertainty.odometry import max_distance, motion_between, propagate_step, straight_segment_fq
from uncertainty.se2 import wrap_angle

K95 = -2.0 * math.log(0.05)
ODO = {"k_r": 1e-3, "k_l": 1e-3, "wheel_base": 0.5}


def area_cm2(C):
    return math.pi * K95 * math.sqrt(max(C[0, 0] * C[1, 1] - C[0, 1] * C[1, 0], 0.0)) * 1e4


# ------------------------------------------------------------------------------------------ random graphs


def random_cov(rng):
    """Position sd 1-3 cm along random axes, heading sd 0.05-3 deg, random position-heading correlation."""
    sx, sy = rng.uniform(0.01, 0.03, 2)
    st = math.radians(rng.uniform(0.05, 3.0))
    a = rng.uniform(-math.pi, math.pi)
    R = np.array([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]])
    C = np.zeros((3, 3))
    C[:2, :2] = R @ np.diag([sx * sx, sy * sy]) @ R.T
    C[2, 2] = st * st
    w = rng.uniform(-1, 1, 2)
    w *= rng.uniform(0.0, 0.8) / max(np.linalg.norm(w), 1e-12)
    C[:2, 2] = C[2, :2] = st * (R @ np.diag([sx, sy]) @ R.T) @ w  # keeps C positive definite
    return C


def random_graph(
    rng, n=None, costs=(1, 9), integer=True, p_edge=0.85, cmax=500.0, k=1e-3, b=0.5, cluster=0.0, failing=False
):
    """Nodes along a random curve 0.25-0.8 m apart (with probability ``cluster`` at the previous node's
    position instead: several actions at one place), every ordered pair an edge with probability p_edge,
    real odometry transforms; every node lists the later nodes' positions as its path samples ahead.
    ``failing``: actions succeed with probability 0.3-1, their retries priced as ``t (1/p - 1)``."""
    n = int(rng.integers(8, 13)) if n is None else n
    steps = rng.uniform(0.25, 0.8, n) * (rng.random(n) >= cluster)
    steps[0] = 0.0
    head = np.cumsum(rng.normal(0.0, 0.25, n))
    pos = np.cumsum(np.column_stack([steps * np.cos(head), steps * np.sin(head)]), axis=0)
    poses = np.column_stack([pos, head + rng.normal(0.0, 0.3, n)])
    nodes = []
    for i in range(n):
        end = i in (0, n - 1)
        cost = 0.0 if end else float(rng.integers(costs[0], costs[1] + 1)) if integer else float(rng.uniform(*costs))
        FQ = [motion_between(poses[i], poses[j], k, b) for j in range(i + 1, n)]
        ahead = Ahead(
            [float(j) for j in range(i + 1, n)],
            np.reshape([f for f, _ in FQ], (-1, 3, 3)),
            np.reshape([q for _, q in FQ], (-1, 3, 3)),
        )
        p = 1.0 if end or not failing else float(rng.uniform(0.3, 1.0))
        nodes.append(
            ActionNode(
                i,
                float(i),
                poses[i],
                "start" if i == 0 else "goal" if end else "overhead",
                None if end else f"aid{i}",
                None if end else random_cov(rng),
                cost,
                ahead,
                p_success=p,
                retry_s=cost * (1.0 / p - 1.0),
            )
        )
    edges = [
        Edge(i, j, *motion_between(poses[i], poses[j], k, b), via=j - i - 1)
        for i in range(n)
        for j in range(i + 1, n)
        if rng.random() < p_edge
    ]
    return ActionGraph(nodes, edges, 1e-4 * np.eye(3), cmax, 0, n - 1)


def brute_force(g, expected=False):
    """Cheapest feasible subsequence by enumerating them all, with the rule written out independently
    (merging as (C^-1 + C_S^-1)^-1 by explicit inverses); ``expected``: by the expected cost (``retry_s`` added)."""
    nodes = {nd.id: nd for nd in g.nodes}
    E = {(e.src, e.dst): e for e in g.edges}
    acts = sorted(nd.id for nd in g.nodes if nd.cov is not None)
    best = [math.inf, None]

    def rec(seq, C, cost):
        u = seq[-1]
        for v in [*(a for a in acts if a > u), g.goal]:
            e = E.get((u, v))
            if e is None:
                continue
            ah = nodes[u].ahead
            if any(area_cm2(ah.F[i] @ C @ ah.F[i].T + ah.Q[i]) > g.cmax_cm2 for i in range(e.via)):
                continue
            Ca = e.F @ C @ e.F.T + e.Q
            if area_cm2(Ca) > g.cmax_cm2:
                continue
            if v == g.goal:
                if cost < best[0]:
                    best[:] = [cost, seq[1:]]
                continue
            step = nodes[v].cost_s + (nodes[v].retry_s if expected else 0.0)
            rec([*seq, v], np.linalg.inv(np.linalg.inv(Ca) + np.linalg.inv(nodes[v].cov)), cost + step)

    if area_cm2(g.c0) <= g.cmax_cm2:
        rec([g.start], g.c0, 0.0)
    return best[0], best[1]


def unbounded_pareto(g):
    """The label search with dominance alone (no cost bound, no witness): (cost, node ids, most labels
    kept at a node)."""
    cg = g.compiled()
    out = _label_search(cg, cg.cost, np.zeros(len(cg.src)), math.inf, "pareto")
    ids = None if out.seq is None else [int(cg.ids[i]) for i in out.seq[1:-1]]
    return out.cost, ids, out.peak


def check_pareto_against_brute_force(g, opt):
    """The public search, with either lower bound, and the dominance-only search all reach the brute-force
    optimum with a feasible sequence of that cost."""
    u_cost, u_ids, u_peak = unbounded_pareto(g)
    for bound in BOUNDS:
        r = pareto(g, bound=bound)
        if not math.isfinite(opt):
            assert not r.ok and r.reason == NO_FEASIBLE
            continue
        assert r.ok, r.detail
        assert r.cost_s == pytest.approx(opt, abs=1e-9)
        assert r.max_area95_cm2 <= g.cmax_cm2 * (1 + 1e-12)
        ok, _ = g.check_sequence(r.actions)
        assert ok and g.sequence_cost(r.actions) == pytest.approx(opt, abs=1e-9)
    if not math.isfinite(opt):
        assert u_ids is None
        return u_peak
    assert u_cost == pytest.approx(opt, abs=1e-9) and g.check_sequence(u_ids)[0]
    return u_peak


def test_pareto_matches_brute_force_on_random_graphs_fixed_seeds():
    """Fast: 40 random graphs, the same two generators as the 200-graph test below, other seeds."""
    feasible = most_labels = 0
    for it in range(40):
        rng = np.random.default_rng(1000 + it)
        g = random_graph(rng) if it % 2 else random_graph(rng, costs=(1, 3), cluster=0.4, n=12)
        opt, _ = brute_force(g)
        peak = check_pareto_against_brute_force(g, opt)
        feasible += math.isfinite(opt)
        most_labels = max(most_labels, peak)
    assert 10 <= feasible <= 38 and most_labels >= 5


def test_searches_minimise_the_expected_cost_of_actions_that_can_fail():
    """With actions that fail (retries priced in ``retry_s``) the exact search reaches the brute-force minimum of
    the EXPECTED cost, reports the first-attempt cost and the probability that no action fails, and its plan can
    differ from the one that ignores failures."""
    differs = 0
    for it in range(30):
        g = random_graph(np.random.default_rng(3000 + it), costs=(1, 3), cluster=0.4, n=11, failing=True)
        opt, seq = brute_force(g, expected=True)
        r = pareto(g)
        if not math.isfinite(opt):
            assert not r.ok
            continue
        assert r.ok and r.expected_cost_s == pytest.approx(opt, abs=1e-9)
        assert r.cost_s == pytest.approx(g.sequence_cost(r.actions), abs=1e-12)
        assert r.p_success == pytest.approx(math.prod(g.node(a).p_success for a in r.actions))
        assert dp(g, cost_unit=0.25).expected_cost_s >= opt - 1e-9
        differs += brute_force(g)[1] != seq
    assert differs >= 1


@pytest.mark.slow
def test_pareto_matches_brute_force_on_200_random_graphs():
    rng = np.random.default_rng(20240601)
    feasible = dp_suboptimal = conservative_failed = 0
    most_labels = 0
    for it in range(200):
        # half of them with cheap actions clustered at the same places: many incomparable labels per node
        g = random_graph(rng) if it % 2 else random_graph(rng, costs=(1, 3), cluster=0.4, n=12)
        opt, _ = brute_force(g)
        peak = check_pareto_against_brute_force(g, opt)
        most_labels = max(most_labels, peak)
        if math.isfinite(opt):
            feasible += 1
            d, c = dp(g), conservative(g)
            dp_suboptimal += (not d.ok) or d.cost_s > opt + 1e-9
            conservative_failed += not c.ok
            if c.ok:
                assert c.cost_s >= opt - 1e-9
    # the generator makes a mix of easy, hard and infeasible problems
    assert 60 <= feasible <= 190
    assert conservative_failed > 0
    assert dp_suboptimal > 0  # the min-area table misses the optimum on some of them (docs/planning.md)
    assert most_labels >= 5


def covered_search(g, W):
    """The exact pass of ``pareto`` with witness cost ``W`` (no plan) and a cover built for it: (the cover's bound
    at the start, the search's outcome)."""
    cg = g.compiled()
    hL = _Relaxation(cg).cost_to_go(cg.cost)
    cover = _Cover.of(cg, cg.cost, hL, math.inf, W, _bin_width(cg.cost))
    done = _Completions.of(cg, _gc_edges(cg), cg.cost)
    return float(cover.best[0]), _label_search(cg, cg.cost, hL, math.inf, "pareto", done, True, (W, []), cover)


@pytest.mark.parametrize("integer", [True, False])
def test_cover_bound_is_a_lower_bound_and_keeps_the_optimum(integer):
    """Against brute force on random graphs (integer costs: one cost per bin; non-integer: bins of the least
    cost): with the witness above the optimum the cover's bound at the start is at most the optimum and the
    covered exact pass reaches the optimum; with the witness AT the optimum the cover has no goal state below
    it (the proof that the witness is optimal)."""
    checked = 0
    for it in range(40):
        rng = np.random.default_rng(5000 + it)
        g = (
            random_graph(rng, integer=integer)
            if it % 2
            else random_graph(rng, costs=(1, 3), cluster=0.4, n=12, integer=integer)
        )
        opt, _ = brute_force(g)
        if not math.isfinite(opt):
            continue
        checked += 1
        for W in (opt + 2.5, math.inf):
            bound, out = covered_search(g, W)
            assert bound <= opt + 1e-9
            assert (
                out.cost == pytest.approx(opt, abs=1e-9)
                and g.check_sequence([int(g.compiled().ids[i]) for i in out.seq[1:-1]])[0]
            )
        bound, out = covered_search(g, opt)
        assert bound >= opt - 1e-9 and out.cost == pytest.approx(opt, abs=1e-9)
    assert checked >= 15


def test_cover_keeps_the_optimum_on_the_bench_graph():
    """On the bench's 1 000-node graph, with a witness 2 s above the optimum, the exact pass finds the same
    optimum with the cover as without it, and the cover proves the optimum once it is the witness."""
    g = _graph_with_nodes(1000)
    cg = g.compiled()
    hL = _Relaxation(cg).cost_to_go(cg.cost)
    plain = _label_search(cg, cg.cost, hL, math.inf, "pareto", strict=True, known=(98.0, []))
    bound, covered = covered_search(g, 98.0)
    assert plain.cost == covered.cost == pareto(g).cost_s == 96.0 and bound == 96.0
    assert covered_search(g, 96.0)[0] == math.inf


# ------------------------------------------------------------------------------------------ the printed DP


def literal_printed_dp(g, t_max, changes=None):
    """Section 5.3's procedure transcribed line by line (all edges relaxed at every t, in topological
    order of their source; C[v_s, 0] = c0). Returns the sequence of node ids or None; ``changes`` (a list),
    if given, gets the number of cells that changed (``P[v, t] != nil``, the start's included)."""
    cg = g.compiled()
    ids = [int(i) for i in cg.ids]
    node = {nd.id: nd for nd in g.nodes}
    edges = [(ids[s], ids[d], e) for s, d, e in zip(cg.src, cg.dst, range(len(cg.src)), strict=True)]
    inf = None
    C = {(v, 0): inf for v in ids}
    P = {}
    C[(g.start, 0)] = g.c0

    def area(X):
        return math.inf if X is None else area_cm2(X)

    for t in range(1, t_max + 1):
        for v in ids:
            C[(v, t)] = C[(v, t - 1)]
            P[(v, t)] = None
        for u, v, k in edges:
            T_uv = node[v].cost_s
            if t - T_uv < 0 or C[(u, int(t - T_uv))] is None:
                continue
            Cu = C[(u, int(t - T_uv))]
            if node[u].cov is not None:
                Cu = np.linalg.inv(np.linalg.inv(Cu) + np.linalg.inv(node[u].cov))
            ah = node[u].ahead
            via_ok = all(area_cm2(ah.F[i] @ Cu @ ah.F[i].T + ah.Q[i]) <= g.cmax_cm2 for i in range(cg.via[k]))
            Ct = cg.F[k] @ Cu @ cg.F[k].T + cg.Q[k]
            if area(Ct) < area(C[(v, t)]) and area(Ct) <= g.cmax_cm2 and via_ok:
                C[(v, t)] = Ct
                P[(v, t)] = u
        if C[(g.goal, t)] is not None:
            seq, v, tt = [], g.goal, t
            while v != g.start:
                while P[(v, tt)] is None:
                    tt -= 1
                seq.append(v)
                v, tt = P[(v, tt)], int(tt - node[v].cost_s)
            if changes is not None:
                changes.append(1 + sum(p is not None for p in P.values()))
            return seq[::-1][:-1]
    return None


def test_dp_is_the_printed_program():
    rng = np.random.default_rng(77)
    compared = 0
    for _ in range(60):
        g = random_graph(rng, n=int(rng.integers(6, 10)), costs=(1, 4))
        r = dp(g)
        changes = []
        ref = literal_printed_dp(g, r.stats.get("t_max", 0) or 1, changes)
        if ref is None:
            assert not r.ok and r.reason == TMAX_EXCEEDED
        else:
            compared += 1
            assert r.ok and r.actions == ref
            # the whole table up to the answer, not only the answer: the same cells change
            cg = g.compiled()
            kept = _dp_printed(cg, np.round(cg.cost).astype(np.int64), r.stats["t_max"])[2]
            assert int(kept.sum()) == changes[0]
    assert compared >= 20


def test_dp_budgeted_passes_give_the_unpruned_table_answer():
    """dp prunes its table by the cost-to-go under budgets; on a few hundred nodes it returns what the
    unpruned program does, at the same t, and fails the same way under a small T_max."""
    g = synthetic_graph(20.0)
    cg = g.compiled()
    tc = np.round(cg.cost).astype(np.int64)
    r = dp(g)
    t_full, seq_full, kept_full, _ = _dp_printed(cg, tc, r.stats["t_max"])
    assert r.ok and r.stats["t_found"] == t_full
    assert r.actions == [int(cg.ids[i]) for i in seq_full[1:-1]]
    assert r.stats["entries"] < int(kept_full.sum())
    small = dp(g, t_max=t_full - 1)
    assert not small.ok and small.reason == TMAX_EXCEEDED and small.detail == "candidates remained beyond T_max"


def test_dp_costs_must_be_integers():
    rng = np.random.default_rng(5)
    g = random_graph(rng, costs=(1.0, 3.0), integer=False)
    with pytest.raises(ValueError, match="integer costs"):
        dp(g)
    r = dp(g, cost_unit=0.5)
    opt, _ = brute_force(g)
    if r.ok:
        assert r.cost_s >= opt - 1e-9 and r.cost_s == pytest.approx(g.sequence_cost(r.actions))


# ------------------------------------------------------------------------------------------ docs/planning.md


def straight_line_graph(xs, covs, costs, c0, cmax=500.0, k=1e-3, b=0.5, pairs=None):
    nodes = [
        ActionNode(
            i,
            x,
            [x, 0.0, 0.0],
            "start" if i == 0 else "goal" if i == len(xs) - 1 else "overhead",
            None if covs[i] is None else f"a{i}",
            covs[i],
            costs[i],
        )
        for i, x in enumerate(xs)
    ]
    edges = [
        Edge(i, j, *straight_segment_fq(xs[j] - xs[i], 0.0, k, b))
        for i in range(len(xs))
        for j in range(i + 1, len(xs))
        if pairs is None or (i, j) in pairs
    ]
    return ActionGraph(nodes, edges, c0, cmax, 0, len(xs) - 1)


def test_design_counterexample_min_area_dp_misses_pareto_finds():
    A = np.diag([1e-4, 4e-4, 1e-6])
    B = np.diag([3e-4, 1e-4, 4e-4])
    assert area_cm2(A) == pytest.approx(37.6, abs=0.05) and area_cm2(B) == pytest.approx(32.6, abs=0.05)
    c0 = 1e-3 * np.eye(3)
    # actions whose merge with c0 gives exactly A and B; then a node of negligible information, then 1.40 m
    cs = [
        None,
        np.linalg.inv(np.linalg.inv(A) - np.linalg.inv(c0)),
        np.linalg.inv(np.linalg.inv(B) - np.linalg.inv(c0)),
        1e6 * np.eye(3),
        None,
    ]
    g = straight_line_graph(
        [0.0, 0.0, 0.0, 0.0, 1.40], cs, [0, 1, 1, 1, 0], c0, pairs={(0, 1), (0, 2), (1, 3), (2, 3), (3, 4)}
    )
    a_start = g.edge(1, 3)
    assert np.allclose(a_start.F, np.eye(3))
    assert max_distance(A, 500.0, 1e-3, 0.5) > 1.40 > max_distance(B, 500.0, 1e-3, 0.5)
    d = dp(g)
    assert not d.ok and d.reason == TMAX_EXCEEDED
    p = pareto(g)
    assert p.ok and p.actions == [1, 3] and p.cost_s == 2.0
    assert brute_force(g)[0] == 2.0
    # the FPAS keeps Loewner-minimal cells and finds it; with the paper's min-area cells it does not
    assert fpas(g, 0.1).ok and fpas(g, 0.1).actions == [1, 3]
    assert not fpas(g, 0.1, keep="min-area").ok


# ------------------------------------------------------------------------------------------ FPAS


@pytest.mark.parametrize("eps", [0.05, 0.3, 1.0])
def test_fpas_within_one_plus_eps(eps):
    rng = np.random.default_rng(int(eps * 1000))
    scaled = 0
    for _ in range(40):
        g = random_graph(rng, costs=(50.0, 5000.0), integer=False)
        opt, _ = brute_force(g)
        r = fpas(g, eps)
        if not math.isfinite(opt):
            assert not r.ok
            continue
        assert r.ok
        assert opt - 1e-9 <= r.cost_s <= (1 + eps) * opt + 1e-9
        scaled += r.stats["delta"] > 0
    assert scaled > 10


def test_fpas_integer_costs_is_exact():
    rng = np.random.default_rng(9)
    for _ in range(30):
        g = random_graph(rng)
        opt, _ = brute_force(g)
        r = fpas(g, 0.5)
        assert (r.ok and r.cost_s == pytest.approx(opt)) or (not r.ok and not math.isfinite(opt))


# ------------------------------------------------------------------------------------------ G_C


def test_conservative_is_always_feasible_and_can_fail_where_pareto_succeeds():
    rng = np.random.default_rng(4)
    for _ in range(50):
        g = random_graph(rng)
        c = conservative(g)
        if c.ok:
            ok, profile = g.check_sequence(c.actions)
            assert ok and max(a for _, a in profile) <= g.cmax_cm2 * (1 + 1e-12)
    # good start, an action good in position but poor in heading, then 1.3 m: the merged covariance makes
    # it, the action's own C_S would not
    g = straight_line_graph([0.0, 0.5, 1.8], [None, np.diag([5e-5, 5e-5, 4e-3]), None], [0, 1, 0], 1e-5 * np.eye(3))
    c, p = conservative(g), pareto(g)
    assert not c.ok and c.reason == NO_FEASIBLE
    assert p.ok and p.actions == [1]


# ------------------------------------------------------------------------------------------ rule, JSON


def providers():
    def overhead(i, pose):
        if i % 3:
            return []
        d = float(np.hypot(pose[0] - 5.0, pose[1] - 1.0))
        return [("overhead", "cam", np.diag([1e-4, 1e-4, 1e-4]) * (1 + d * d), 2.0 + (d > 2.5), None)]

    def landmark(i, pose):
        if i % 4 != 1:
            return []
        face = math.atan2(2.0 - pose[1], 6.0 - pose[0])
        return [("landmark", 7, np.diag([4e-5, 2e-4, 3e-5]), 1.0, face)]

    return [overhead, landmark]


def corridor_path():
    space = FreeSpace((10.0, 2.0), (np.array(((4.5, 0.7), (5.5, 0.7), (5.5, 1.3), (4.5, 1.3))),))
    return find_path(space, (0.6, 1.0), (9.4, 1.0), 0.3, 0.1)


def recheck_from_json(d, actions):
    """The rule of the exported JSON, applied to plain lists: a reader needs nothing of this project."""
    nodes = {n["id"]: n for n in d["nodes"]}
    edges = {(e["from"], e["to"]): e for e in d["edges"]}
    seq = [d["start"], *actions, d["goal"]]
    C = np.array(d["c0"])
    worst = area_cm2(C)
    cost = 0.0
    for u, v in itertools.pairwise(seq):
        e = edges[(u, v)]
        for a in nodes[u]["ahead"][: e["via"]]:
            worst = max(worst, area_cm2(np.array(a["F"]) @ C @ np.array(a["F"]).T + np.array(a["Q"])))
        F, Q = np.array(e["F"]), np.array(e["Q"])
        C = F @ C @ F.T + Q
        worst = max(worst, area_cm2(C))
        if nodes[v]["cov"] is not None:
            C = np.linalg.inv(np.linalg.inv(C) + np.linalg.inv(np.array(nodes[v]["cov"])))
            cost += nodes[v]["cost_s"]
    return worst <= d["cmax_cm2"] * (1 + 1e-9), worst, cost


def test_json_round_trip_and_independent_recheck():
    g = build_action_graph(
        corridor_path(),
        ODO,
        providers(),
        1e-4 * np.eye(3),
        300.0,
        start_heading=0.0,
        goal_heading=0.5,
        turn_cost_per_rad=0.5,
    )
    text = g.to_json()
    d = json.loads(text)
    assert set(d) == {"rule", "c0", "cmax_cm2", "start", "goal", "nodes", "edges"} and d["rule"] == RULE
    assert set(d["nodes"][0]) == {"id", "s_m", "pose", "type", "aid", "cov", "cost_s", "p_success", "retry_s", "ahead"}
    assert set(d["edges"][0]) == {"from", "to", "F", "Q", "via"}
    assert d["nodes"][0]["type"] == "start" and d["nodes"][0]["cov"] is None
    assert d["nodes"][-1]["type"] == "goal" and d["nodes"][-1]["cov"] is None
    g2 = ActionGraph.from_json(text)
    assert len(g2.nodes) == len(g.nodes) and len(g2.edges) == len(g.edges)
    for a, b in zip(g.nodes, g2.nodes, strict=True):
        assert (a.id, a.type, a.aid, a.cost_s) == (b.id, b.type, b.aid, b.cost_s)
        np.testing.assert_array_equal(a.pose, b.pose)
        np.testing.assert_array_equal(a.ahead.Q, b.ahead.Q)
    for a, b in zip(g.edges, g2.edges, strict=True):
        assert (a.src, a.dst, a.via) == (b.src, b.dst, b.via)
        np.testing.assert_array_equal(a.Q, b.Q)
    r, r2 = pareto(g), pareto(g2)
    assert r.ok and r.actions == r2.actions and r.cost_s == r2.cost_s
    ok, profile = g2.check_sequence(r.actions)
    assert ok and profile == r.profile
    ok, worst, cost = recheck_from_json(d, r.actions)
    assert ok and worst == pytest.approx(r.max_area95_cm2, rel=1e-9) and cost == pytest.approx(r.cost_s)
    # the plan JSON fields
    pj = r.to_dict(g)
    assert set(pj) == {
        "method",
        "ok",
        "reason",
        "cost_s",
        "expected_cost_s",
        "p_success",
        "actions",
        "max_area95_cm2",
        "profile",
    }
    assert set(pj["actions"][0]) == {"node", "s_m", "type", "aid", "p_success"} and set(pj["profile"][0]) == {
        "s_m",
        "area95_cm2",
    }
    json.dumps(pj)
    # the profile covers every path sample between the first and the last node
    s_prof = {round(s, 9) for s, _ in r.profile}
    assert all(round(float(s), 9) in s_prof for s in corridor_path().s)


def test_check_sequence_rejects_bad_plans():
    g = straight_line_graph(
        [0.0, 0.7, 1.4, 2.1],
        [None, np.diag([1e-4, 1e-4, 1e-5]), np.diag([1e-4, 1e-4, 1e-5]), None],
        [0, 1, 1, 0],
        1e-4 * np.eye(3),
        pairs={(0, 1), (1, 2), (2, 3), (0, 3)},
    )
    assert g.check_sequence([1, 2])[0]
    assert not g.check_sequence([])[0]  # 2.1 m from c0 is too far
    assert not g.check_sequence([2])[0]  # no edge 0 -> 2
    assert g.sequence_cost([1, 2]) == 2.0
    with pytest.raises(ValueError, match="cycle"):
        ActionGraph(g.nodes, [*g.edges, Edge(2, 1, np.eye(3), np.zeros((3, 3)))], g.c0, 500, 0, 3)
    with pytest.raises(ValueError, match="must not have an action"):
        ActionGraph(g.nodes, g.edges, g.c0, 500, 1, 3)


def test_the_cost_only_bound_falls_back_to_the_relaxation(monkeypatch):
    """Where the cost-only bound leaves the cover or the exact pass too many candidates, the search is the
    relaxation's (its plan, and its lower bound in the stats)."""
    g = synthetic_graph(8.0)
    want, cheap = pareto(g), pareto(g, bound="costs")
    assert cheap.cost_s == want.cost_s and cheap.stats["lower_bound"] < want.stats["lower_bound"]
    monkeypatch.setattr(search_module, "COST_BOUND_CANDIDATES", 0)
    got = pareto(g, bound="costs")
    assert got.cost_s == want.cost_s and got.actions == want.actions
    assert got.stats["lower_bound"] == want.stats["lower_bound"]


def test_plan_dispatch_and_failure_reason():
    g = straight_line_graph([0.0, 3.0], [None, None], [0, 0], 1e-4 * np.eye(3))
    for method in ("pareto", "dp", "fpas", "conservative"):
        r = plan(g, method)
        assert not r.ok and r.reason in (NO_FEASIBLE, TMAX_EXCEEDED) and r.cost_s is None
    with pytest.raises(ValueError, match="unknown planning method"):
        plan(g, "astar")
    with pytest.raises(ValueError, match="unknown bound"):
        plan(g, "pareto", bound="none")


# ------------------------------------------------------------------------------------------ builder


def test_builder_edges_match_fine_stepping_along_the_path():
    path = corridor_path()
    g = build_action_graph(path, ODO, providers(), 1e-4 * np.eye(3), 2000.0, start_heading=0.3)
    # an edge from a landmark node (its own heading) to a later landmark node, through several samples
    lm = [nd for nd in g.nodes if nd.type == "landmark"]
    u = lm[3]
    e = next(e for e in g.edges if e.src == u.id and g.node(e.dst).type == "landmark" and e.via >= 3)
    v = g.node(e.dst)
    i = int(np.argmin(np.abs(path.s - u.s_m)))
    j = int(np.argmin(np.abs(path.s - v.s_m)))
    assert e.via == j - i - 1
    rng = np.random.default_rng(1)
    A = rng.normal(size=(3, 3)) * 0.01
    C0 = A @ A.T + 1e-6 * np.eye(3)
    n = 400
    b = 0.5

    def turn(pose, C, dphi):
        d = 0.5 * b * dphi / n
        for _ in range(n):
            pose, C = propagate_step(pose, C, d, -d, 1e-3, 1e-3, b)
        return pose, C

    pose, C = turn(u.pose, C0, float(wrap_angle(path.headings[i] - u.pose[2])))
    got = []
    for m in range(i, j):
        step = np.linalg.norm(path.points[m + 1] - path.points[m]) / n
        for _ in range(n):
            pose, C = propagate_step(pose, C, step, step, 1e-3, 1e-3, b)
        nxt = path.headings[m + 1] if m + 1 < j else v.pose[2]
        pose, C = turn(pose, C, float(wrap_angle(nxt - pose[2])))
        got.append(C)
    np.testing.assert_allclose(pose[:2], v.pose[:2], atol=1e-9)
    for k in range(e.via):
        want = u.ahead.F[k] @ C0 @ u.ahead.F[k].T + u.ahead.Q[k]
        np.testing.assert_allclose(got[k], want, rtol=1e-4, atol=1e-9)
    np.testing.assert_allclose(got[-1], e.F @ C0 @ e.F.T + e.Q, rtol=1e-4, atol=1e-9)


def test_builder_reach_on_a_straight_path_is_max_distance():
    path = straight_path((0.0, 0.0), (4.0, 0.0), 0.05)
    c0 = 1e-4 * np.eye(3)
    g = build_action_graph(path, ODO, [], c0, 500.0)
    start = g.node(g.start)
    s_star = max_distance(c0, 500.0, 1e-3, 0.5)
    assert start.ahead.s[-1] <= s_star < start.ahead.s[-1] + 0.05 + 1e-12
    # paper's pruning (from the best C_S) keeps no more edges than the exact one (from zero)
    g_zero = build_action_graph(path, ODO, providers(), c0, 500.0)
    g_best = build_action_graph(path, ODO, providers(), c0, 500.0, prune_from="best_cs")
    assert len(g_best.edge_arrays) < len(g_zero.edge_arrays)
    assert pareto(g_zero).cost_s <= pareto(g_best).cost_s


@pytest.mark.parametrize(
    ("cov", "cost", "needle"),
    [
        (np.diag([1e-4, 1e-4, 0.0]), 2.0, "positive definite"),
        (np.array([[1e-4, 1e-5, 0.0], [0.0, 1e-4, 0.0], [0.0, 0.0, 1e-4]]), 2.0, "not symmetric"),
        (np.diag([1e-4, np.nan, 1e-4]), 2.0, "finite"),
        (np.ones((2, 2)), 2.0, "shape"),
        (1e-4 * np.eye(3), -1.0, "cost_s"),
    ],
)
def test_builder_checks_what_the_providers_give(cov, cost, needle):
    """The builder checks the actions' covariances and costs all at once; a bad one raises as the node would."""
    path = corridor_path()

    def bad(i, pose):
        return [("overhead", "cam", cov, cost, None)] if i == 3 else []

    with pytest.raises(ValueError, match=needle):
        build_action_graph(path, ODO, [*providers(), bad], 1e-4 * np.eye(3), 500.0)


def test_builder_turn_cost_and_node_layout():
    path = corridor_path()
    g0 = build_action_graph(path, ODO, providers(), 1e-4 * np.eye(3), 500.0)
    g1 = build_action_graph(path, ODO, providers(), 1e-4 * np.eye(3), 500.0, turn_cost_per_rad=0.5)
    assert g0.nodes[0].type == "start" and g0.nodes[-1].type == "goal" and g0.start == 0
    assert [n.s_m for n in g0.nodes] == sorted(n.s_m for n in g0.nodes)
    for a, b in zip(g0.nodes, g1.nodes, strict=True):
        if a.type == "landmark":
            assert b.cost_s >= a.cost_s
        else:
            assert b.cost_s == a.cost_s
    assert any(b.cost_s > a.cost_s for a, b in zip(g0.nodes, g1.nodes, strict=True))
    assert all(e.src < e.dst for e in g0.edges)


# ------------------------------------------------------------------------------------------ all methods, bench


def test_methods_agree_on_a_synthetic_path():
    g = synthetic_graph(8.0)
    r = {m: plan(g, m) for m in ("pareto", "dp", "fpas", "conservative")}
    assert all(x.ok for x in r.values())
    assert r["pareto"].cost_s <= min(x.cost_s for x in r.values())
    assert r["fpas"].cost_s == r["pareto"].cost_s  # integer costs: the FPAS is exact
    for x in r.values():
        assert x.max_area95_cm2 <= 500.0 * (1 + 1e-12)


def test_bench_planning_smoke():
    out = bench_planning((60,), repeats=1)
    assert set(out) == {"pareto", "dp", "fpas", "conservative"}
    assert all(set(v) == {"60"} and v["60"] > 0 for v in out.values())
