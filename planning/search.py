"""Searches for the cheapest feasible sequence of positioning actions (paper 5.3, docs/planning.md).

All four work on an :class:`planning.graph.ActionGraph` and use its propagation rule (every intermediate
path sample and every arrival within ``cmax_cm2``); each returns a :class:`PlanResult` whose profile is
re-computed by :meth:`ActionGraph.check_sequence`.

* :func:`conservative` -- the paper's G_C: an edge is kept only when it stays under the bound starting
  from the action's own covariance ``C_S`` at its source (``c0`` at the start; an edge from a node without
  an action other than the start is dropped), then Dijkstra on the cost. The merge never makes the
  covariance worse than ``C_S`` and propagation is monotone, so its plans are always feasible; it can fail
  where a feasible sequence exists (a better covariance than ``C_S`` would be needed).
* :func:`dp` -- the pseudo-polynomial dynamic program exactly as printed in section 5.3: ``C[v, t]`` holds
  the minimum-area covariance over paths to ``v`` of total cost ``<= t``; ``T_max`` defaults to the
  largest cost of any start-goal path (a search on the costs alone). Not exact (docs/planning.md).
* :func:`fpas` -- cost scaling (Lorenz and Raz 2001) on top of the same table; with ``keep="pareto"``
  (default) each ``C[v, t]`` cell keeps its Loewner-minimal covariances, which makes the scaled table
  exact and gives the ``(1 + eps)`` guarantee; ``keep="min-area"`` is the paper's cell.
* :func:`pareto` -- exact: every non-dominated ``(cost, covariance)`` label per node, nodes in topological
  order. Label ``a`` dominates ``b`` when ``t_a <= t_b`` and ``C_b - C_a`` is PSD (full 3x3).

How the exact searches stay fast. Labels are handled as arrays, one node at a time (all candidates of a
node in one batch). Dominance is tested in (t, trace) order, a label only against earlier ones: in blocks,
within the block and against the kept labels (first those that dominated in the previous block), the cost and
the diagonal screening the pairs before the principal minors. Labels that cannot lead to a plan cheaper than a
known feasible one, the witness, are dropped: ``t + hL >= W``, with ``hL`` the cost-to-go of a relaxation in
which the covariance after an action is replaced by a Loewner lower bound (:class:`_Relaxation`; monotone,
so never above the truth). The witness comes from a cheap seed (the min-area table under budgets just above
the relaxation's lower bound) and from the labels followed by their conservative plans. On the bench graphs
the bound is within 1 % of the optimum (96 / 299 / 1041 against 96 / 301 / 1049 on 1 000 / 3 000 / 10 000
nodes); its gap grows with the length of the path, and without more the labels that survive in it are many
(430 441 at 10 000 nodes). Where the bound is below the witness a cover is built first (:class:`_Cover`):
the same search with one label per node and cost bin, the common Loewner lower bound of its candidates,
which bounds from below the cost of every plan through a label; it proves the seed optimal on the 3 000 and
10 000-node bench graphs, and the exact pass then keeps no label. :func:`dp` fills its table in budgeted
passes that prune by the cost-only cost-to-go and give the printed answer; a candidate that can no longer
win its cell is dropped when it is made (:func:`dp`).

Failure reasons: :data:`NO_FEASIBLE` ("no feasible sequence under C_max") and :data:`TMAX_EXCEEDED`
("T_max exceeded", the printed DP's only failure); :attr:`PlanResult.detail` says more.

Integer costs. The paper's costs are integer seconds, and :func:`dp` indexes its table by the integer
total cost: it rejects non-integer costs unless ``cost_unit`` is given, in which case each cost is
rounded UP to a multiple of ``cost_unit`` for the table (the reported cost is always the true sum).

Implementation note on :func:`dp`: the printed loop relaxes every edge at every ``t``. A cell ``C[u, t']``
that was copied from ``C[u, t' - 1]`` offers its successors exactly the candidate it offered before, which
was then either taken or rejected, and areas in a column only decrease, so it can never pass the strict
test ``|C_temp| < |C[v, t]|`` again. The implementation therefore relaxes only the edges out of cells that
changed (``P[u, t'] != nil``), in the printed order (edges by topological order of their source; within a
node and ``t``, the first edge reaching the smallest area wins), which yields the same table, the same
pointers and the same answer at a fraction of the work; ``tests/test_planning.py`` checks it against a
line-by-line transcription of the printed procedure.
"""

from __future__ import annotations

import heapq
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from planning.graph import ActionGraph, Compiled, area95_cm2, merge_batch, propagate_batch, within_bound

__all__ = ["BOUNDS", "NO_FEASIBLE", "TMAX_EXCEEDED", "PlanResult", "conservative", "dp", "fpas", "pareto", "plan"]

NO_FEASIBLE = "no feasible sequence under C_max"
TMAX_EXCEEDED = "T_max exceeded"
_DOM_RTOL = 1e-12
#: relative slack on the area in the relaxation's tests (a lower bound may only err on the permissive side)
_RELAX_SLACK = 1e-9
#: relative margin of the area floor of :func:`_dp_printed` (far above the rounding of the areas it bounds)
_FLOOR_RTOL = 1e-6
#: budgets of the seed of :func:`pareto`, relative to the lower bound: ``LB (1 + f)``
_SEED_BUDGETS = (0.005, 0.01, 0.02, 0.04, 0.08)


@dataclass
class PlanResult:
    """Outcome of a search. ``actions``: node ids in travel order (start and goal excluded); ``profile``:
    ``(s_m, area95_cm2)`` at the start, every intermediate path sample, every arrival and after every action
    (by :meth:`ActionGraph.check_sequence`); ``cost_s`` the cost with every action succeeding at its first
    attempt, ``expected_cost_s`` with each tried until it succeeds (what the searches minimise) and ``p_success``
    the probability that none fails (:mod:`planning.reliability`); these and ``max_area95_cm2`` are None on
    failure."""

    method: str
    ok: bool
    reason: str
    cost_s: float | None
    actions: list[int]
    profile: list[tuple[float, float]]
    max_area95_cm2: float | None
    detail: str = ""
    stats: dict[str, Any] = field(default_factory=dict)
    expected_cost_s: float | None = None
    p_success: float | None = None

    def to_dict(self, graph: ActionGraph) -> dict[str, Any]:
        """The stable ``plan.json`` fields (docs/planning.md)."""
        return {
            "method": self.method,
            "ok": self.ok,
            "reason": self.reason,
            "cost_s": self.cost_s,
            "actions": [
                {
                    "node": a,
                    "s_m": graph.node(a).s_m,
                    "type": graph.node(a).type,
                    "aid": graph.node(a).to_dict()["aid"],
                    "p_success": graph.node(a).p_success,
                }
                for a in self.actions
            ],
            "max_area95_cm2": self.max_area95_cm2,
            "profile": [{"s_m": s, "area95_cm2": a} for s, a in self.profile],
            "expected_cost_s": self.expected_cost_s,
            "p_success": self.p_success,
        }


def _result(
    graph: ActionGraph,
    method: str,
    seq: list[int] | None,
    reason: str = "",
    detail: str = "",
    stats: dict[str, Any] | None = None,
) -> PlanResult:
    """Turn a sequence of compiled indices (start..goal) into a checked PlanResult."""
    stats = stats or {}
    if seq is None:
        return PlanResult(method, False, reason, None, [], [], None, detail, stats)
    cg = graph.compiled()
    ids = [int(cg.ids[i]) for i in seq]
    actions = [a for a in ids if a not in (graph.start, graph.goal)]
    ok, profile = graph.check_sequence(ids)
    # the searches apply the same rule to the same numbers in batches; allow for the last bits of rounding
    if not ok and (len(profile) < 2 or max(a for _, a in profile) > graph.cmax_cm2 * (1 + 1e-9)):
        raise RuntimeError(f"{method} returned a sequence that breaks the propagation rule: {ids}")
    return PlanResult(
        method,
        True,
        "",
        graph.sequence_cost(actions),
        actions,
        profile,
        max(a for _, a in profile),
        detail,
        stats,
        graph.expected_cost(actions),
        graph.success_probability(actions),
    )


# ----------------------------------------------------------------------------------------- helpers


def _start_covs(cg: Compiled) -> NDArray[np.float64]:
    """The conservative covariance after each node: its C_S (c0 at the start)."""
    C = cg.cs.copy()
    C[cg.start] = cg.c0
    return C


_UPPER = (np.array([0, 1, 2, 0, 0, 1]), np.array([0, 1, 2, 1, 2, 2]))


def _psd6(D: NDArray[np.float64], tol: NDArray[np.float64]) -> NDArray[np.bool_]:
    """PSD test of symmetric 3x3 matrices given by their upper triangles ``D`` (P, 6) =
    ``[d00, d11, d22, d01, d02, d12]``, shifted by ``tol * I``: all principal minors >= 0."""
    a, b, c = D[:, 0] + tol, D[:, 1] + tol, D[:, 2] + tol
    d, e, f = D[:, 3], D[:, 4], D[:, 5]
    m2c = b * c - f * f
    det = a * m2c - d * (d * c - f * e) + e * (d * f - b * e)
    return (a >= 0) & (b >= 0) & (c >= 0) & (a * b - d * d >= 0) & (a * c - e * e >= 0) & (m2c >= 0) & (det >= 0)


def _dominated_u(
    Ua: NDArray[np.float64],
    ta: NDArray[np.float64],
    Ub: NDArray[np.float64],
    tb: NDArray[np.float64],
    earlier_only: bool = False,
) -> NDArray[np.int64]:
    """For each label b (upper triangles ``Ub``): an a with ``t_a <= t_b`` and ``C_b - C_a`` PSD (shifted by
    the tolerance ``tol_ab = 1e-12 (tr C_a + tr C_b)``), its index, or -1. With ``earlier_only``
    (``Ua is Ub``) only ``a < b`` counts. The cost and the diagonal screen the pairs, necessary conditions
    with a tolerance at least ``tol_ab``; the principal minors (:func:`_psd6`, the diagonal again with the
    exact tolerance) are computed for the pairs that pass only."""
    tra, trb = Ua[:, :3].sum(1), Ub[:, :3].sum(1)
    m = ta[:, None] <= tb[None, :]
    if earlier_only:
        m &= np.arange(len(Ua))[:, None] < np.arange(len(Ub))[None, :]
    roof = Ub[:, :3] + _DOM_RTOL * (tra.max(initial=0.0) + trb)[:, None]
    for k in range(3):
        m &= Ua[:, None, k] <= roof[None, :, k]
    i, j = np.nonzero(m)
    out = np.full(len(Ub), -1, dtype=np.int64)
    if len(i):
        ok = _psd6(Ub[j] - Ua[i], _DOM_RTOL * (tra[i] + trb[j]))
        out[j[ok]] = i[ok]
    return out


def _pareto_keep(t: NDArray[np.float64], C: NDArray[np.float64], block: int = 64) -> NDArray[np.int64]:
    """Indices of the non-dominated labels among ``(t, C)``, in (t, trace) order.

    A label can only be dominated by one earlier in that order, so near-equal labels never remove each other.
    Candidates are screened in blocks, within the block and against the labels kept so far (dominance is
    transitive, so a label dominated by a dropped one is dominated by a kept one too): first against the
    kept labels that dominated some candidate of the previous block (few labels dominate most candidates),
    then the survivors against all kept ones. Which labels are kept does not depend on that order.
    """
    n = len(t)
    tr = np.trace(C, axis1=1, axis2=2)
    order = np.lexsort((tr, t))
    if n <= 1:
        return order
    t, tr = t[order], tr[order]
    U = C[order][:, _UPPER[0], _UPPER[1]]
    keep = np.zeros(n, dtype=bool)
    kept = np.zeros(0, dtype=np.int64)
    hot = np.zeros(0, dtype=np.int64)
    for lo in range(0, n, block):
        hi = min(n, lo + block)
        dom = _dominated_u(U[lo:hi], t[lo:hi], U[lo:hi], t[lo:hi], earlier_only=True) >= 0
        # a dominator's trace is at most the dominated one's plus 3 tol: the kept labels above the block's
        # largest trace (plus that) are left out
        top = tr[lo:hi].max()
        roof = top + 3.0 * _DOM_RTOL * (top + tr[kept].max(initial=0.0))
        hits = []
        for group in (hot, kept):
            pool = group[tr[group] <= roof]
            rest = np.flatnonzero(~dom)
            if not (len(pool) and len(rest)):
                continue
            by = _dominated_u(U[pool], t[pool], U[lo + rest], t[lo + rest])
            dom[rest] |= by >= 0
            hits.append(pool[by[by >= 0]])
        hot = np.unique(np.concatenate(hits)) if hits else hot
        new = lo + np.flatnonzero(~dom)
        keep[new] = True
        kept = np.concatenate([kept, new])
    return order[keep]


def _dag_cost_bounds(cg: Compiled, weights: NDArray[np.float64]) -> tuple[float, float, int]:
    """Smallest and largest total weight of a start-goal path, and the most positive-weight nodes on one
    (inf, -inf, 0 when the goal is unreachable). Nodes are in topological order."""
    n = cg.n
    lo = np.full(n, math.inf)
    hi = np.full(n, -math.inf)
    cnt = np.full(n, -1, dtype=np.int64)
    lo[cg.start] = hi[cg.start] = 0.0
    cnt[cg.start] = 0
    pos = (weights > 0).astype(np.int64)
    for u in range(n):
        if not math.isfinite(lo[u]):
            continue
        a, b = cg.out_ptr[u], cg.out_ptr[u + 1]
        if a == b:
            continue
        v = cg.dst[a:b]
        np.minimum.at(lo, v, lo[u] + weights[v])
        np.maximum.at(hi, v, hi[u] + weights[v])
        np.maximum.at(cnt, v, cnt[u] + pos[v])
    return float(lo[cg.goal]), float(hi[cg.goal]), int(max(cnt[cg.goal], 0))


# ----------------------------------------------------------------------------------------- G_C


def _gc_edges(cg: Compiled) -> NDArray[np.bool_]:
    """Mask of the edges of the conservative graph G_C: within the bound (every intermediate sample and
    the arrival) starting from the source's C_S (c0 at the start); none from other nodes without action."""
    Cst = _start_covs(cg)
    usable = cg.act.copy()
    usable[cg.start] = True
    arr = propagate_batch(cg.F, Cst[cg.src], cg.Q)
    keep = usable[cg.src] & within_bound(area95_cm2(arr), cg.cmax)
    # the intermediate samples: an edge passes its first `via` ones, within the bound while via <= the reach
    nodes = np.flatnonzero(usable)
    reach = np.zeros(cg.n, dtype=np.int64)
    reach[nodes] = _reach(cg, nodes, Cst[nodes])
    return keep & (cg.via <= reach[cg.src])


def conservative(graph: ActionGraph) -> PlanResult:
    """The conservative graph G_C and Dijkstra on the cost (paper 5.3; module docstring)."""
    t0 = time.perf_counter()
    cg = graph.compiled()
    if not within_bound(area95_cm2(cg.c0), cg.cmax):
        return _result(graph, "conservative", None, NO_FEASIBLE, "c0 itself exceeds C_max")
    keep = _gc_edges(cg)
    # Dijkstra with node costs on the kept edges
    dist = np.full(cg.n, math.inf)
    prev = np.full(cg.n, -1, dtype=np.int64)
    dist[cg.start] = 0.0
    heap = [(0.0, cg.start)]
    done = np.zeros(cg.n, dtype=bool)
    while heap:
        d, u = heapq.heappop(heap)
        if done[u]:
            continue
        done[u] = True
        if u == cg.goal:
            break
        a, b = cg.out_ptr[u], cg.out_ptr[u + 1]
        for k in range(a, b):
            if not keep[k]:
                continue
            v = int(cg.dst[k])
            nd = d + float(cg.cost[v])
            if nd < dist[v]:
                dist[v], prev[v] = nd, u
                heapq.heappush(heap, (nd, v))
    stats = {"edges": len(cg.src), "edges_gc": int(keep.sum()), "ms": 1e3 * (time.perf_counter() - t0)}
    if not math.isfinite(dist[cg.goal]):
        return _result(
            graph, "conservative", None, NO_FEASIBLE, "the goal is not reachable in the conservative graph G_C", stats
        )
    seq = [cg.goal]
    while seq[-1] != cg.start:
        seq.append(int(prev[seq[-1]]))
    res = _result(graph, "conservative", seq[::-1], stats=stats)
    res.stats["ms"] = 1e3 * (time.perf_counter() - t0)
    return res


# ----------------------------------------------------------------------------------------- bounds


def _cost_to_go(
    cg: Compiled, keep: NDArray[np.bool_] | None = None, cost: NDArray[np.float64] | None = None
) -> NDArray[np.float64]:
    """Cheapest cost from each node to the goal on costs alone, over all edges or the ``keep`` ones
    (inf when unreachable). Over the G_C edges it is the cost of a plan that is feasible from any
    covariance below the node's C_S: an upper bound on the cost still to pay from a label there."""
    cost = cg.cost if cost is None else cost
    h = np.full(cg.n, math.inf)
    h[cg.goal] = 0.0
    for u in range(cg.n - 1, -1, -1):
        a, b = cg.out_ptr[u], cg.out_ptr[u + 1]
        if a < b:
            v = cg.dst[a:b]
            w = cost[v] + h[v]
            if keep is not None:
                w = np.where(keep[a:b], w, math.inf)
            h[u] = min(h[u], float(np.min(w)))
    return h


def _gc_path(
    cg: Compiled, keep: NDArray[np.bool_], cost: NDArray[np.float64], h: NDArray[np.float64], v: int
) -> list[int]:
    """The path from ``v`` to the goal that attains ``h[v]`` of :func:`_cost_to_go` over the ``keep`` edges
    (``v`` excluded): at each node the first kept out-edge with ``cost[dst] + h[dst] == h[u]``."""
    out = []
    while v != cg.goal:
        a, b = cg.out_ptr[v], cg.out_ptr[v + 1]
        d = cg.dst[a:b]
        v = int(d[np.flatnonzero(keep[a:b] & (cost[d] + h[d] == h[v]))[0]])
        out.append(v)
    return out


def _below_scales(
    B: NDArray[np.float64], Li: NDArray[np.float64], M: NDArray[np.float64], base: NDArray[np.int64]
) -> NDArray[np.float64]:
    """For positive definite bases ``B`` (k, 3, 3), ``Li`` the inverses of their Cholesky factors, and members
    ``M`` (L, 3, 3) of base ``base`` (ascending, every base has one): ``lambda`` per base with ``lambda B``
    Loewner-below each of its members, ``min(1, min_i lambda_min(B^-1 M_i))`` lowered by a relative 1e-9 (far
    more than the rounding of the eigenvalues), or 0 when ``B`` is too ill-conditioned for that margin to be
    safe."""
    Lm = Li[base]
    W = Lm @ M @ np.swapaxes(Lm, 1, 2)
    w = np.linalg.eigvalsh(np.concatenate([B, 0.5 * (W + np.swapaxes(W, 1, 2))]))
    wB = w[: len(B)]
    heads = np.flatnonzero(np.concatenate([[True], base[1:] != base[:-1]]))
    lam = np.minimum(1.0, np.minimum.reduceat(w[len(B) :, 0], heads))
    return np.where(wB[:, 0] > 1e-7 * wB[:, -1], np.maximum(0.0, lam * (1.0 - 1e-9)), 0.0)


def _common_lower_bound(M: NDArray[np.float64]) -> NDArray[np.float64]:
    """A matrix Loewner-below every one of ``M`` (L, 3, 3), all positive definite: ``lambda B``, ``B`` the one
    of least trace (:func:`_below_scales`), or the zero matrix when ``B`` is not numerically positive
    definite; a single matrix is its own bound."""
    B = M[int(np.argmin(np.trace(M, axis1=1, axis2=2)))]
    if len(M) == 1:
        return B
    try:
        Li = np.linalg.inv(np.linalg.cholesky(B))
    except np.linalg.LinAlgError:
        return np.zeros((3, 3))
    return float(_below_scales(B[None], Li[None], M, np.zeros(len(M), dtype=np.int64))[0]) * B


def _common_lower_bounds(M: NDArray[np.float64], group: NDArray[np.int64], n: int) -> NDArray[np.float64]:
    """:func:`_common_lower_bound` of each group ``k < n`` of ``M`` (L, 3, 3), every group with a member
    (n, 3, 3); when the base of some group of several members is not numerically positive definite, all
    those groups get the zero matrix (a valid bound, covariances being PSD)."""
    order = np.lexsort((np.trace(M, axis1=1, axis2=2), group))
    M, group = M[order], group[order]
    head = np.flatnonzero(np.concatenate([[True], group[1:] != group[:-1]]))
    out = M[head].copy()
    multi = np.diff(np.append(head, len(M))) > 1
    if not multi.any():
        return out
    B = out[multi]
    try:
        Li = np.linalg.inv(np.linalg.cholesky(B))
    except np.linalg.LinAlgError:
        out[multi] = 0.0
        return out
    base = np.cumsum(multi) - 1  # index among the groups of several members
    m = multi[group]
    out[multi] = _below_scales(B, Li, M[m], base[group[m]])[:, None, None] * B
    return out


def _xy_forms(F: NDArray[np.float64], Q: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """The position block of ``F C F^T + Q`` as linear forms of ``C`` (row-major, 9): ``G`` (n, 3, 9) and
    ``q`` (n, 3) with ``[s00, s11, s01] = G @ vec(C) + q``."""
    G = np.stack([(F[:, i, :, None] * F[:, j, None, :]).reshape(-1, 9) for i, j in ((0, 0), (1, 1), (0, 1))], axis=1)
    return G, np.stack([Q[:, 0, 0], Q[:, 1, 1], Q[:, 0, 1]], axis=1)


def _relaxed_ok(
    m9: NDArray[np.float64], G: NDArray[np.float64], q: NDArray[np.float64], cmax: float
) -> NDArray[np.bool_]:
    """For covariances ``m9`` (L, 9) and transforms given by :func:`_xy_forms` (K, 3, 9), (K, 3): is the
    area of ``F C F^T + Q`` within the bound, with a relative slack of :data:`_RELAX_SLACK` on the area so
    that the rounding of this evaluation never makes a feasible step infeasible in the relaxation? (L, K)"""
    S = (m9 @ G.reshape(-1, 9).T).reshape(len(m9), len(G), 3) + q[None]
    xy = np.stack([S[..., 0], S[..., 2], S[..., 2], S[..., 1]], axis=-1).reshape(*S.shape[:2], 2, 2)
    return within_bound(area95_cm2(xy) * (1.0 - _RELAX_SLACK), cmax)


class _Relaxation:
    """Which edge may follow which in a relaxed problem whose covariances are Loewner-below the true ones.

    Forward, in topological order: ``L_u`` is a matrix below every covariance a label can have after the
    action at ``u`` (``c0`` at the start). Arriving at ``x`` by edge ``e`` from ``u`` the covariance is
    ``F C F^T + Q_e >= F L_u F^T + Q_e``, so after the action at ``x`` it is at least
    ``M_e = merge(F L_u F^T + Q_e, C_S,x)`` (no merge at nodes without action), and ``L_x`` is a common
    lower bound of the ``M_e`` of its in-edges (:func:`_common_lower_bound`). Every continuation feasible
    from the true covariance is feasible from ``M_e`` (monotonicity). ``follow[x]`` is the boolean matrix
    (in-edges of x) x (out-edges of x) of the pairs feasible from ``M_e``. The cost-to-go on this
    relaxation (:meth:`cost_to_go`) is a lower bound on the cost still to pay after arriving by ``e``, much
    tighter than the cost-only one, which assumes a perfect covariance after every action, and tighter than
    with ``L_u = 0`` (on the 3 000-node bench graph 299 instead of 298 of the optimum 301). ``forward=False``
    keeps ``L_u = 0`` (``M_e = merge(Q_e, C_S,x)``): :func:`fpas` uses it, since the pruning shapes its
    min-area cells and its bounds, and so its results.
    """

    def __init__(self, cg: Compiled, forward: bool = True) -> None:
        self.cg = cg
        L = np.zeros((cg.n, 3, 3))
        if forward:
            L[cg.start] = cg.c0
        G, q = _xy_forms(cg.F, cg.Q)
        Ga, qa = _xy_forms(cg.ah_f, cg.ah_q)
        self.follow: list[NDArray[np.bool_] | None] = [None] * cg.n
        for x in range(cg.n):
            inc = cg.in_edges[x]
            if not len(inc):
                continue
            arr = propagate_batch(cg.F[inc], L[cg.src[inc]], cg.Q[inc])
            M = merge_batch(arr, np.broadcast_to(cg.cs[x], arr.shape)) if cg.act[x] else arr
            if forward and x != cg.start:
                L[x] = _common_lower_bound(M)
            a, b = cg.out_ptr[x], cg.out_ptr[x + 1]
            if a == b:
                continue
            lo, hi = cg.ah_ptr[x], cg.ah_ptr[x + 1]
            ok = _relaxed_ok(
                M.reshape(len(inc), 9),
                np.concatenate([G[a:b], Ga[lo:hi]]),
                np.concatenate([q[a:b], qa[lo:hi]]),
                cg.cmax,
            )
            # how many leading ahead samples stay within the bound
            reach = np.argmin(np.concatenate([ok[:, b - a :], np.zeros((len(inc), 1), dtype=bool)], axis=1), axis=1)
            self.follow[x] = ok[:, : b - a] & (cg.via[None, a:b] <= reach[:, None])

    def cost_to_go(self, cost: NDArray[np.float64]) -> NDArray[np.float64]:
        """Lower bound per edge on the cost still to pay after arriving by it (its end's cost excluded)."""
        cg = self.cg
        hL = np.full(len(cg.src), math.inf)
        for x in range(cg.n - 1, -1, -1):
            inc = cg.in_edges[x]
            if not len(inc):
                continue
            if x == cg.goal:
                hL[inc] = 0.0
                continue
            f = self.follow[x]
            if f is None:
                continue
            a, b = cg.out_ptr[x], cg.out_ptr[x + 1]
            go = cost[cg.dst[a:b]] + hL[a:b]
            hL[inc] = np.where(f, go[None], math.inf).min(axis=1)
        return hL


def _ranges(lo: NDArray[np.int64], hi: NDArray[np.int64]) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """Concatenated ``arange(lo[i], hi[i])`` and, for each element, its ``i``."""
    n = hi - lo
    total = int(n.sum())
    which = np.repeat(np.arange(len(lo)), n)
    start = np.cumsum(n) - n
    return lo[which] + (np.arange(total) - start[which]), which


def _reach(
    cg: Compiled,
    nodes: NDArray[np.int64],
    M: NDArray[np.float64],
    slack: float = 0.0,
    upto: NDArray[np.int64] | None = None,
) -> NDArray[np.int64]:
    """For labels (node, covariance after its action): how many leading samples of the node's ahead list
    stay within the bound (an edge with ``via <= reach`` passes them all), the areas lowered by the relative
    ``slack`` (:data:`_RELAX_SLACK` for lower bounds, so that rounding never shortens their reach). With
    ``upto`` only that many samples are looked at (the reach is then ``min(reach, upto)``, which decides
    ``via <= reach`` alike for every ``via <= upto``)."""
    lo, hi = cg.ah_ptr[nodes], cg.ah_ptr[nodes + 1]
    if upto is not None:
        hi = np.minimum(hi, lo + upto)
    r = hi - lo
    idx, which = _ranges(lo, hi)
    if len(idx):
        area = area95_cm2(propagate_batch(cg.ah_f[idx], M[which], cg.ah_q[idx]))
        bad = ~within_bound(area * (1.0 - slack) if slack else area, cg.cmax)
        np.minimum.at(r, which[bad], (idx - lo[which])[bad])
    return r


# ----------------------------------------------------------------------------------------- label search


class _Pool:
    """Growing label pool; the labels of one node are contiguous, ``[lo[v], hi[v])``. ``slack``: the relative
    slack of the area tests (0 for true covariances, :data:`_RELAX_SLACK` for lower bounds); ``state``: each
    label's state in a :class:`_Cover` (0 without one)."""

    def __init__(self, cg: Compiled, cap: int = 1024, slack: float = 0.0) -> None:
        self.cg = cg
        self.slack = slack
        self.state = np.zeros(cap, dtype=np.int64)
        self.C = np.empty((cap, 3, 3))
        self.t = np.empty(cap)
        self.reach = np.zeros(cap, dtype=np.int64)
        self.back = np.empty(cap, dtype=np.int64)  # pool index of the predecessor label (-1 at the start)
        self.lo = np.zeros(cg.n, dtype=np.int64)
        self.hi = np.zeros(cg.n, dtype=np.int64)
        self.fed = np.zeros(cg.n, dtype=bool)  # nodes with an in-edge from a node that holds labels
        self.size = 0

    def store(
        self,
        v: int,
        C: NDArray[np.float64],
        t: NDArray[np.float64],
        back: NDArray[np.int64],
        state: NDArray[np.int64] | int = 0,
    ) -> None:
        L = len(t)
        while self.size + L > len(self.t):
            cap = 2 * len(self.t)
            self.C = np.resize(self.C, (cap, 3, 3))
            self.t, self.back = np.resize(self.t, cap), np.resize(self.back, cap)
            self.reach, self.state = np.resize(self.reach, cap), np.resize(self.state, cap)
        a, b = self.size, self.size + L
        self.C[a:b], self.t[a:b], self.back[a:b], self.state[a:b] = C, t, back, state
        self.reach[a:b] = _reach(self.cg, np.full(L, v), C, self.slack) if v != self.cg.goal else 0
        self.lo[v], self.hi[v] = a, b
        self.size = b
        self.fed[self.cg.dst[self.cg.out_ptr[v] : self.cg.out_ptr[v + 1]]] = True

    def sequence(self, k: int) -> list[int]:
        node_of = np.empty(self.size, dtype=np.int64)
        for v in range(self.cg.n):
            node_of[self.lo[v] : self.hi[v]] = v
        seq = []
        while k >= 0:
            seq.append(int(node_of[k]))
            k = int(self.back[k])
        return seq[::-1]


def _slack(x: float) -> float:
    return x + 1e-9 * max(1.0, abs(x)) if math.isfinite(x) else x


@dataclass
class _SearchOutcome:
    cost: float  # in the units of the costs searched (inf when no plan)
    seq: list[int] | None
    labels: int
    candidates: int
    peak: int
    ub: float
    kept: NDArray[np.int64]  # labels kept per node


@dataclass(frozen=True)
class _Completions:
    """Plans known to be feasible from any label: the cost-to-go ``h`` in the conservative graph G_C (its
    edges ``keep``, :func:`_gc_edges`), feasible from any covariance below the node's ``C_S``, which a label's
    covariance after the action always is (the merge never makes it worse than ``C_S``)."""

    h: NDArray[np.float64]
    keep: NDArray[np.bool_]
    cost: NDArray[np.float64]

    @classmethod
    def of(cls, cg: Compiled, keep: NDArray[np.bool_], cost: NDArray[np.float64]) -> _Completions:
        return cls(_cost_to_go(cg, keep, cost), keep, cost)

    def path(self, cg: Compiled, v: int) -> list[int]:
        return _gc_path(cg, self.keep, self.cost, self.h, v)


@dataclass
class _Arrivals:
    """Candidates at a node from the labels of its predecessors (:func:`_arrivals`): predecessor label
    ``idx``, edge ``e``, cost ``t``, arrival covariance ``C`` and its area, cover state (:class:`_Cover`; None
    without a cover)."""

    idx: NDArray[np.int64]
    e: NDArray[np.int64]
    t: NDArray[np.float64]
    C: NDArray[np.float64]
    area: NDArray[np.float64]
    state: NDArray[np.int64] | None

    def take(self, sel: NDArray[np.int64]) -> _Arrivals:
        state = None if self.state is None else self.state[sel]
        return _Arrivals(self.idx[sel], self.e[sel], self.t[sel], self.C[sel], self.area[sel], state)

    def after_action(self, cg: Compiled, v: int) -> NDArray[np.float64]:
        """The covariances after the action at ``v`` (merged with its ``C_S``; as they arrived without one)."""
        return merge_batch(self.C, np.broadcast_to(cg.cs[v], self.C.shape)) if cg.act[v] else self.C


def _arrivals(
    cg: Compiled,
    pool: _Pool,
    v: int,
    cost: NDArray[np.float64],
    hL: NDArray[np.float64],
    ub: float,
    wit: float,
    cover: _Cover | None = None,
) -> _Arrivals | None:
    """Every label of a predecessor ``u`` of ``v`` along the edge ``e = (u, v)`` when its reach covers the
    edge's intermediate samples, ``t + cost_v + hL[e] <= ub`` and ``< wit``, the cover's bound is below
    ``wit`` (with ``cover``) and the arrival is within the bound (areas lowered by the pool's slack); None
    when there is none."""
    if not pool.fed[v]:
        return None
    inc = cg.in_edges[v]
    srcs = cg.src[inc]
    idx, which = _ranges(pool.lo[srcs], pool.hi[srcs])
    e = inc[which]
    t = pool.t[idx] + cost[v]
    lb = t + hL[e]
    ok = (cg.via[e] <= pool.reach[idx]) & (lb <= _slack(ub)) & (lb < wit)
    if not ok.any():
        return None
    idx, e, t, state = idx[ok], e[ok], t[ok], None
    if cover is not None:
        state = cover.step(pool.state[idx], e)
        ok = cover.bound(state) < wit
        if not ok.any():
            return None
        idx, e, t, state = idx[ok], e[ok], t[ok], state[ok]
    C = propagate_batch(cg.F[e], pool.C[idx], cg.Q[e])
    area = area95_cm2(C)
    ok = within_bound(area * (1.0 - pool.slack) if pool.slack else area, cg.cmax)
    if not ok.any():
        return None
    return _Arrivals(idx[ok], e[ok], t[ok], C[ok], area[ok], None if state is None else state[ok])


@dataclass(frozen=True)
class _Cover:
    """A lower bound on the cost of every plan through a label, from a coarser search with one label per node
    and cost bin (:meth:`of`).

    The cover's labels, its states, are made like those of :func:`_label_search` (same tests, same ``hL``,
    ``ub`` and ``W``), but the candidates at a node whose costs fall in one bin (``floor(t / width)``) become
    ONE state: a common Loewner lower bound of their arrival covariances (:func:`_common_lower_bounds`)
    merged with the node's ``C_S`` (the merge is monotone, so this is below each candidate's covariance after
    the action; one merge per state instead of one per candidate) and the least of their costs; the area
    tests are lowered by :data:`_RELAX_SLACK`. The candidate of a state ``s`` along an edge ``e`` joins the
    state ``step(s, e)``. ``bound(s)`` is the least cost of a goal state reachable from ``s`` (inf when there
    is none).

    Exactness. Give each label of the label search the state of its predecessor's state along its edge
    (the start's label: the start state). Then the state's covariance is below the label's and its cost is
    at most the label's, by induction along the label's path: every test a label passes (reach, arrival,
    ``t + hL <= ub`` and ``< W``) its state passes too, propagation and the merge are monotone, the state
    is below each candidate of its bin, and rounding is monotone (a sum with a smaller term is not larger).
    So for a label on a plan of cost ``c < W`` (every later label of the plan then passes the tests), the
    states along the rest of the plan lead to a goal state of cost at most ``c``: ``bound(state) <= c``.
    Dropping a label with ``bound(state) >= W`` (a cost of at least the witness's) keeps every plan cheaper
    than the witness; when the goal has no state, no plan is cheaper than ``W``.
    """

    keys: NDArray[np.int64]  # transitions, sorted: state * edges + edge
    to: NDArray[np.int64]  # the state each transition leads to
    best: NDArray[np.float64]  # bound per state
    edges: int

    @classmethod
    def of(
        cls,
        cg: Compiled,
        cost: NDArray[np.float64],
        hL: NDArray[np.float64],
        ub: float,
        W: float,
        width: float,
        most: int | None = None,
    ) -> _Cover:
        """The states in topological order, then their bounds backwards from the goal; :class:`_TooManyError` when
        the candidates made exceed ``most``."""
        pool = _Pool(cg, slack=_RELAX_SLACK)
        pool.store(cg.start, cg.c0[None], np.zeros(1), np.array([-1]))
        src, to = [], []
        cands = 0
        for v in range(cg.n):
            got = None if v == cg.start else _arrivals(cg, pool, v, cost, hL, ub, W)
            if got is None:
                continue
            cands += len(got.t)
            if most is not None and cands > most:
                raise _TooManyError(cands)
            bins, group = np.unique(np.floor(got.t / width), return_inverse=True)
            t = np.full(len(bins), math.inf)
            np.minimum.at(t, group, got.t)
            first = pool.size
            low = _common_lower_bounds(got.C, group, len(bins))
            if cg.act[v]:
                low = merge_batch(low, np.broadcast_to(cg.cs[v], low.shape))
            pool.store(v, low, t, np.full(len(t), -1))
            src.append(got.idx * len(cg.src) + got.e)
            to.append(first + group)
        best = np.full(pool.size, math.inf)
        g = slice(pool.lo[cg.goal], pool.hi[cg.goal])
        best[g] = pool.t[g]
        for k, d in zip(reversed(src), reversed(to), strict=True):
            np.minimum.at(best, k // len(cg.src), best[d])
        keys = np.concatenate(src) if src else np.zeros(0, dtype=np.int64)
        order = np.argsort(keys)
        return cls(keys[order], (np.concatenate(to) if to else keys)[order], best, len(cg.src))

    def step(self, state: NDArray[np.int64], e: NDArray[np.int64]) -> NDArray[np.int64]:
        """The state each ``(state, edge)`` leads to, -1 where the cover made no candidate."""
        k = state * self.edges + e
        i = np.minimum(np.searchsorted(self.keys, k), max(len(self.keys) - 1, 0))
        return np.where(self.keys[i] == k, self.to[i], -1) if len(self.keys) else np.full(len(k), -1)

    def bound(self, state: NDArray[np.int64]) -> NDArray[np.float64]:
        """:attr:`best` of each state (inf for -1)."""
        return np.where(state >= 0, self.best[state], math.inf)


def _bin_width(cost: NDArray[np.float64]) -> float:
    """The cover's cost bins (:class:`_Cover`): the least positive cost (1 when there is none), so that with
    integer costs of gcd 1 each bin holds one cost."""
    pos = cost[cost > 0]
    return float(pos.min()) if len(pos) else 1.0


class _TooManyError(Exception):
    """A label search made more candidates than it was allowed (:func:`_label_search`'s ``most``)."""


def _floor(cg: Compiled, cost: NDArray[np.float64], hL: NDArray[np.float64]) -> NDArray[np.float64]:
    """Per node, a lower bound of the ``t + cost_v + hL[edge]`` of every candidate there (:func:`_arrivals`):
    over its in-edges, the cheapest cost-only arrival at the edge's source plus ``cost_v`` plus ``hL``. A label's
    ``t`` is a sum of costs along its path, added in path order as the cost-only recurrence adds them, and
    floating-point addition is monotone, so the bound holds in floating point too (inf where nothing arrives)."""
    g = np.full(cg.n, math.inf)
    g[cg.start] = 0.0
    for v in range(cg.n):
        inc = cg.in_edges[v]
        if len(inc) and v != cg.start:
            g[v] = float(np.min(g[cg.src[inc]])) + cost[v]
    out = np.full(cg.n, math.inf)
    np.minimum.at(out, cg.dst, g[cg.src] + cost[cg.dst] + hL)
    return out


def _label_search(
    cg: Compiled,
    cost: NDArray[np.float64],
    hL: NDArray[np.float64],
    ub: float,
    keep: str,
    done: _Completions | None = None,
    strict: bool = False,
    known: tuple[float, list[int]] | None = None,
    cover: _Cover | None = None,
    floor: NDArray[np.float64] | None = None,
    most: int | None = None,
) -> _SearchOutcome:
    """Labels in topological order (the section 5.3 table filled node by node instead of cost by cost).

    A label is (t, covariance after the node's action, predecessor label). Candidates at ``v``: every label
    of a predecessor ``u`` whose reach covers the edge's intermediate samples, whose arrival is within the
    bound and for which ``t + cost_v + hL[edge] <= ub`` (``hL`` a lower bound on the cost still to pay).
    ``keep="pareto"``: the non-dominated candidates (exact). ``keep="min-area"``: the paper's cell,
    per total cost the least-area covariance, kept only where it beats every cheaper one.

    With ``done`` (plans feasible from a label at each node, :class:`_Completions`) each node's cheapest
    label followed by its completion is a feasible plan, of cost ``W = t + h(v)``. Without ``strict`` the
    bound ``ub`` tightens to ``W``. With ``strict`` the cheapest such plan is kept as the witness and a
    candidate is dropped when ``t + cost_v + hL[edge] >= W``: it cannot lead to a plan cheaper than the
    witness (``hL`` is a lower bound), so the witness is optimal when no label reaches the goal below it.
    ``known`` (cost, sequence of compiled indices) is a feasible plan found before, the first witness.
    ``floor`` (:func:`_floor` of ``cost`` and ``hL``): a node whose floor fails the tests of ``ub`` or the witness
    is passed over (none of its candidates would pass them).
    Returns the cheapest label at the goal, or the witness when it is not more expensive; :class:`_TooManyError` when
    the candidates made exceed ``most``.
    """
    pool = _Pool(cg)
    pool.store(cg.start, cg.c0[None], np.zeros(1), np.array([-1]))
    wit, wit_at = math.inf, (-1, -1)  # the witness: its cost, (node, pool index of its label)
    if known is not None:
        wit = known[0]
    if done is not None:
        if not strict:
            ub = min(ub, done.h[cg.start])
        elif done.h[cg.start] < wit:
            wit, wit_at = float(done.h[cg.start]), (cg.start, 0)
    kept = np.zeros(cg.n, dtype=np.int64)
    kept[cg.start] = 1
    cands = 0
    for v in range(cg.n):
        if v == cg.start or (floor is not None and (floor[v] >= wit or floor[v] > _slack(ub))):
            continue
        got = _arrivals(cg, pool, v, cost, hL, ub, wit, cover)
        if got is None:
            continue
        cands += len(got.t)
        if most is not None and cands > most:
            raise _TooManyError(cands)
        if keep == "min-area":
            order = np.lexsort((got.e, got.area, got.t))
            run = np.minimum.accumulate(got.area[order])
            got = got.take(order[np.concatenate([[True], got.area[order][1:] < run[:-1]])])
        C, t, idx, state = got.after_action(cg, v), got.t, got.idx, got.state
        if keep == "pareto":
            sel = _pareto_keep(t, C)
            C, t, idx, state = C[sel], t[sel], idx[sel], None if state is None else state[sel]
        pool.store(v, C, t, idx, 0 if state is None else state)
        kept[v] = len(t)
        if done is not None:
            k = int(np.argmin(t))
            w = float(t[k]) + done.h[v]
            if not strict:
                ub = min(ub, w)
            elif w < wit:
                wit, wit_at = w, (v, int(pool.lo[v]) + k)
    g = cg.goal
    best = math.inf
    if pool.hi[g] > pool.lo[g]:
        k = int(pool.lo[g] + np.argmin(pool.t[pool.lo[g] : pool.hi[g]]))
        best = float(pool.t[k])
    stats = (pool.size, cands, int(kept.max()), min(ub, wit), kept)
    if best < wit:
        return _SearchOutcome(best, pool.sequence(k), *stats)
    if math.isfinite(wit) and wit <= _slack(ub):
        v, k = wit_at
        seq = known[1] if v < 0 and known is not None else pool.sequence(k) + done.path(cg, v)  # type: ignore[union-attr]
        return _SearchOutcome(wit, seq, *stats)
    return _SearchOutcome(math.inf, None, *stats)


BOUNDS = ("relaxed", "costs")
"""The lower bounds :func:`pareto` prunes by: the relaxation's cost-to-go (:class:`_Relaxation`) or the cost-only
one (:func:`_cost_to_go`)."""
COST_BOUND_CANDIDATES = 100_000
"""Candidates the cover and the exact pass of :func:`pareto` may each make with the cost-only bound before the search
starts again with the relaxation's (a graph whose plans the cost-only bound leaves far below their optimum: with it
the cover of one such layout grew past a gigabyte)."""


def pareto(graph: ActionGraph, upper_bound: float | None = None, bound: str = "relaxed") -> PlanResult:
    """Exact search: every non-dominated (cost, covariance) label per node, nodes in topological order.

    Labels at a node hold the covariance after its action; label ``a`` dominates ``b`` when ``t_a <= t_b``
    and ``C_b - C_a`` is PSD (docs/planning.md). Optimal: propagation, merging and the area are monotone in
    the Loewner order, so a dominated label can never lead to a cheaper feasible plan.

    Labels that cannot lead to a plan cheaper than a known one are dropped as well (A*-like): a label
    whose ``t + hL(edge)`` is not below the cost of the best plan known (the witness), where ``hL`` is the
    relaxed cost-to-go of :class:`_Relaxation`, a lower bound on what any continuation costs. The witness
    is the seed's plan or a label made so far followed by its path in the conservative graph G_C
    (:class:`_Completions`); when no label reaches the goal below it, it is optimal. The seed is the
    paper's min-area table filled with the same bounds, first under budgets just above the lower bound
    ``LB`` of the start (``LB (1 + f)``, ``f`` = 0.5, 1, 2, 4, 8 % until it finds a plan, then without a
    budget); it only provides the witness, so it does not affect the optimum.
    Before the exact pass, unless the relaxation's bound already meets the witness, the cover
    (:class:`_Cover`) is built for the witness's cost ``W``: its bound at a label is at most the cost of any
    plan through it, so labels with a bound of ``W`` or more are dropped too; when the cover has no goal
    state below ``W`` (on the bench graphs of 3 000 and 10 000 nodes) no plan is cheaper than the witness and
    the exact pass keeps no label.
    ``upper_bound`` (optional) drops labels with ``t + hL(edge) > upper_bound`` (no plan above it is
    returned). ``bound="costs"`` takes for ``hL`` the cost-only cost-to-go of the edge's end (a plan that
    ignores the bound C_max): weaker, but without the relaxation's pass over every (in-edge, out-edge) pair of
    every node, which dominates the search on graphs of a few hundred nodes whose seed is already optimal (the
    design's missions, :mod:`vispos.studies.design.mission`); where the exact pass makes more than
    :data:`COST_BOUND_CANDIDATES` candidates with it (or the cover does), the search starts again with the
    relaxation's bound.
    Pruning by a lower bound never removes a plan
    cheaper than the bound, so this stays exact with either; among plans of equal cost the one returned is the
    first found (the seed's when it is optimal). With non-integer costs "equal" is up to the rounding of the sums
    (``t + hL`` and the witness's cost are added in different orders, about 1e-13 relative); with integer costs
    the sums are exact.
    """
    t0 = time.perf_counter()
    cg = graph.compiled()
    if not within_bound(area95_cm2(cg.c0), cg.cmax):
        return _result(graph, "pareto", None, NO_FEASIBLE, "c0 itself exceeds C_max")
    if bound not in BOUNDS:
        raise ValueError(f"unknown bound {bound!r}; known: {', '.join(BOUNDS)}")
    hL = _Relaxation(cg).cost_to_go(cg.cost) if bound == "relaxed" else _cost_to_go(cg)[cg.dst]
    done = _Completions.of(cg, _gc_edges(cg), cg.cost)
    ub = math.inf if upper_bound is None else float(upper_bound)
    a, b = cg.out_ptr[cg.start], cg.out_ptr[cg.start + 1]
    lb = float(np.min(cg.cost[cg.dst[a:b]] + hL[a:b], initial=math.inf))
    floor = _floor(cg, cg.cost, hL)
    seed, budgets = None, 0
    for frac in _SEED_BUDGETS:
        budget = lb * (1.0 + frac)
        if not 0.0 < budget < min(ub, done.h[cg.start]):
            break
        budgets += 1
        seed = _label_search(cg, cg.cost, hL, budget, "min-area", strict=True, floor=floor)
        if seed.seq is not None:
            break
    if seed is None or seed.seq is None:
        seed = _label_search(cg, cg.cost, hL, ub, "min-area", done, strict=True, floor=floor)
    t_seed = time.perf_counter()
    known = None if seed.seq is None else (seed.cost, seed.seq)
    wit = min(seed.cost, float(done.h[cg.start]))
    most = COST_BOUND_CANDIDATES if bound == "costs" else None
    try:
        cover = _Cover.of(cg, cg.cost, hL, ub, wit, _bin_width(cg.cost), most) if lb < wit else None
        t_cover = time.perf_counter()
        out = _label_search(cg, cg.cost, hL, ub, "pareto", done, True, known, cover, floor, most)
    except _TooManyError:  # the cost-only bound leaves too many candidates: the relaxation's instead
        return pareto(graph, upper_bound, "relaxed")
    stats = {
        "labels": out.labels,
        "candidates": out.candidates,
        "max_labels_per_node": out.peak,
        "labels_kept": _kept_stats(out.kept),
        "seed_labels_kept": _kept_stats(seed.kept),
        "lower_bound": lb,
        "upper_bound": seed.cost,
        "seed_budgets": budgets,
        "seed_ms": 1e3 * (t_seed - t0),
        "cover_states": 0 if cover is None else len(cover.best),
        "cover_bound": wit if cover is None else min(wit, float(cover.best[0])),
        "cover_ms": 1e3 * (t_cover - t_seed),
    }
    if out.seq is None:
        stats["ms"] = 1e3 * (time.perf_counter() - t0)
        return _result(graph, "pareto", None, NO_FEASIBLE, "no label reached the goal", stats)
    res = _result(graph, "pareto", out.seq, stats=stats)
    res.stats["ms"] = 1e3 * (time.perf_counter() - t0)
    return res


def _kept_stats(kept: NDArray[np.int64]) -> dict[str, float]:
    """Labels kept per node: ``total``, ``max``, ``mean`` over the nodes that kept any, and ``nodes`` (how
    many did)."""
    got = kept[kept > 0]
    return {
        "total": int(got.sum()),
        "max": int(got.max(initial=0)),
        "mean": float(got.mean()) if len(got) else 0.0,
        "nodes": len(got),
    }


# ----------------------------------------------------------------------------------------- the printed DP


def _integer_costs(cg: Compiled, cost_unit: float | None) -> NDArray[np.int64]:
    if cost_unit is None:
        r = np.round(cg.cost)
        bad = np.abs(cg.cost - r) > 1e-9
        if np.any(bad):
            k = int(np.argmax(bad))
            raise ValueError(
                f"dp needs integer costs (paper 5.2: integer seconds); node {int(cg.ids[k])} costs "
                f"{cg.cost[k]}; pass cost_unit (e.g. 1.0) to round costs up to its multiples"
            )
        return r.astype(np.int64)
    unit = float(cost_unit)
    if not unit > 0.0:
        raise ValueError(f"cost_unit must be > 0, got {cost_unit}")
    return np.ceil(cg.cost / unit - 1e-9).astype(np.int64)


def _dp_printed(
    cg: Compiled,
    tc: NDArray[np.int64],
    t_max: int,
    lb: NDArray[np.float64] | None = None,
    budget: float = math.inf,
) -> tuple[int | None, list[int] | None, NDArray[np.int64], bool]:
    """The section 5.3 program, by increasing ``t`` (module docstring, implementation note).

    Table entries are kept only where they change (``P[v, t] != nil``): the pool holds, per change, the node,
    ``t``, the arrival covariance ``C[v, t]`` and its area, the covariance after the action
    ``C[v, t] (x) C_v`` and the predecessor entry. Candidates ``C[u, t - T_v] (x) C_u (+) C_uv`` are made
    when ``C[u, .]`` changes and wait for their ``t``. At one ``t`` the nodes with positive cost only see
    entries of earlier columns, so they are settled together; nodes of zero cost (the goal) see the same
    column and are settled after, one by one in topological order, as the printed loop over the edges in
    topological order does. With ``lb`` no candidate ``(v, t)`` with ``t + lb[v] > budget`` is made (a pass
    of :func:`dp`; ``lb`` must be consistent). Returns (t at which the goal was reached, sequence, entries
    per node, candidates left).
    """
    cmax = cg.cmax
    node_l: list[int] = []
    t_l: list[int] = []
    area_l: list[float] = []
    M_l: list[NDArray[np.float64]] = []
    back_l: list[int] = []
    cur = np.full(cg.n, math.inf)  # |C[v, t]| so far
    last = np.full(cg.n, -1, dtype=np.int64)  # latest entry of each node
    pending: dict[int, list[tuple[NDArray, ...]]] = {}
    beyond = False
    # |F C F^T + Q_e| >= |Q_e| (position blocks, PSD): below this no candidate along e has an area
    floor = area95_cm2(cg.Q) * (1.0 - _FLOOR_RTOL)

    def add(
        nodes: NDArray[np.int64], t: int, C: NDArray[np.float64], area: NDArray[np.float64], back: NDArray[np.int64]
    ) -> None:
        nonlocal beyond
        act = cg.act[nodes]
        M = C.copy()
        if act.any():
            M[act] = merge_batch(C[act], cg.cs[nodes[act]])
        first = len(node_l)
        node_l.extend(nodes.tolist())
        t_l.extend([t] * len(nodes))
        area_l.extend(area.tolist())
        M_l.extend(list(M))
        back_l.extend(back.tolist())
        cur[nodes] = area
        last[nodes] = first + np.arange(len(nodes))
        # candidates along every out-edge of the new entries
        e, which = _ranges(cg.out_ptr[nodes], cg.out_ptr[nodes + 1])
        tt = np.maximum(t + tc[cg.dst[e]], 1)
        # a candidate wins only below |C[v, t - 1]|, which never grows, and its area is at least the floor:
        # those that cannot win are dropped now (the ones beyond T_max are kept to be reported, below)
        late = tt > t_max
        ok = (floor[e] < cur[cg.dst[e]]) | late
        if lb is not None:  # a pruned pass: no candidate beyond the budget
            ok &= tt + lb[cg.dst[e]] <= budget
        e, which, tt = e[ok], which[ok], tt[ok]
        if not len(e):
            return
        upto = np.zeros(len(nodes), dtype=np.int64)
        np.maximum.at(upto, which, cg.via[e])
        used = np.flatnonzero(upto)
        reach = np.zeros(len(nodes), dtype=np.int64)
        reach[used] = _reach(cg, nodes[used], M[used], upto=upto[used])
        ok = cg.via[e] <= reach[which]
        e, which, tt = e[ok], which[ok], tt[ok]
        Ct = propagate_batch(cg.F[e], M[which], cg.Q[e])
        at = area95_cm2(Ct)
        late = tt > t_max
        ok = within_bound(at, cmax) & ((at < cur[cg.dst[e]]) | late)
        e, which, Ct, at, tt, late = e[ok], which[ok], Ct[ok], at[ok], tt[ok], late[ok]
        if late.any():
            beyond = True
            keep = ~late
            e, which, Ct, at, tt = e[keep], which[keep], Ct[keep], at[keep], tt[keep]
        for tv in np.unique(tt).tolist():
            m = tt == tv
            pending.setdefault(tv, []).append((cg.dst[e[m]], e[m], at[m], Ct[m], first + which[m]))

    def settle(t: int, dst, e, at, Ct, src) -> NDArray[np.int64]:
        """The printed rule for the candidates of one t: per node the first edge (in edge order) of least
        area wins if it is strictly below |C[v, t - 1]|."""
        order = np.lexsort((e, at, dst))
        d = dst[order]
        first = order[np.concatenate([[True], d[1:] != d[:-1]])]
        win = first[at[first] < cur[dst[first]]]
        if len(win):
            add(dst[win], t, Ct[win], at[win], src[win])
        return dst[win]

    a0 = float(area95_cm2(cg.c0))
    if not within_bound(a0, cmax):
        return None, None, np.zeros(cg.n, dtype=np.int64), False
    add(np.array([cg.start]), 0, cg.c0[None], np.array([a0]), np.array([-1]))
    zero = tc == 0
    while pending:
        t = min(pending)
        if t > t_max:
            break
        while t in pending:
            batches = pending.pop(t)
            dst = np.concatenate([b[0] for b in batches])
            e = np.concatenate([b[1] for b in batches])
            at = np.concatenate([b[2] for b in batches])
            Ct = np.concatenate([b[3] for b in batches])
            src = np.concatenate([b[4] for b in batches])
            pos = ~zero[dst]
            if pos.any():
                settle(t, dst[pos], e[pos], at[pos], Ct[pos], src[pos])
            zr = np.flatnonzero(~pos)
            if len(zr):
                # zero-cost nodes: the smallest one first; its change may feed later zero-cost nodes at this t
                v = int(dst[zr].min())
                now = zr[dst[zr] == v]
                rest = zr[dst[zr] != v]
                if len(rest):
                    pending.setdefault(t, []).append((dst[rest], e[rest], at[rest], Ct[rest], src[rest]))
                settle(t, dst[now], e[now], at[now], Ct[now], src[now])
        if last[cg.goal] >= 0:
            k = int(last[cg.goal])
            seq = []
            while k >= 0:
                seq.append(node_l[k])
                k = back_l[k]
            return t, seq[::-1], np.bincount(node_l, minlength=cg.n), bool(pending) or beyond
    return None, None, np.bincount(node_l, minlength=cg.n), bool(pending) or beyond


def dp(graph: ActionGraph, t_max: int | None = None, cost_unit: float | None = None) -> PlanResult:
    """The paper's dynamic program (section 5.3) with min-area cells, as printed (module docstring).

    ``t_max`` defaults to the largest total cost of a start-goal path (in table units), the printed
    ``T_max``. Non-integer costs raise ValueError unless ``cost_unit`` is given (costs rounded up to
    multiples of it for the table; the reported cost is the true sum). ``C[v_s, 0]`` is ``c0`` (the printed
    ``0`` would declare the start pose exact). The test ``|C_temp| <= C_max`` also covers the intermediate
    path samples of the edge (the graph's rule).

    Budgeted passes (same answer, a fraction of the table). With ``h0`` the cheapest cost from each node to
    the goal on the costs alone, a pass with budget ``B`` makes no candidate ``(v, t)`` with
    ``t + h0(v) > B``. The table then agrees with the printed one on every entry with ``t + h0(v) <= B``:
    such an entry depends only on earlier entries of the same node (the strict test against
    ``|C[v, t - 1]|``) and on the entries ``(u, t - T_v)`` its candidates come from, which lie in the same
    region because ``h0`` is consistent (``h0(u) <= T_v + h0(v)`` on every edge). The goal has ``h0 = 0``, so
    its column up to ``B`` and the pointers behind it are the printed ones: a goal reached at ``t <= B`` is
    the printed answer. Otherwise the printed answer costs more than ``B`` and the next pass doubles the
    gap ``B - h0(start)``; the first budget is the cost of the conservative plan (G_C), and once ``B``
    would reach ``T_max`` the program runs unpruned (so its failures and their detail are the printed ones).

    Candidates that cannot win (same table). A candidate for ``C[v, t]`` wins only if its area is strictly
    below ``|C[v, t - 1]|``, and the areas of a node's cells never grow with ``t``; so a candidate whose area,
    or the floor ``|Q_uv|`` below it (``det(A + B) >= det(B)`` for PSD 2x2 blocks; lowered by
    :data:`_FLOOR_RTOL`, far more than the rounding of either area), is not below the node's current area
    when it is made can never win, and dropping it leaves the table, its pointers and the answer unchanged
    (the least-area candidate of a cell that does win is never dropped). Candidates beyond ``T_max`` are
    kept to be reported in the failure detail, as before.
    """
    t0 = time.perf_counter()
    cg = graph.compiled()
    tc = _integer_costs(cg, cost_unit)
    h0 = _cost_to_go(cg, cost=tc.astype(float))
    lo, hi, _ = _dag_cost_bounds(cg, tc.astype(float))
    if not math.isfinite(lo):
        return _result(graph, "dp", None, NO_FEASIBLE, "the goal is not connected to the start in the graph")
    T = max(int(hi), 1) if t_max is None else int(t_max)
    # budgets: the conservative plan's cost (G_C, feasible), then the gap above the cheapest path doubled
    budget = float(_cost_to_go(cg, _gc_edges(cg), tc.astype(float))[cg.start])
    if not math.isfinite(budget):
        budget = lo + max(1.0, 0.1 * lo)
    passes, seq = 0, None
    while budget < T:
        passes += 1
        t_found, seq, kept, left = _dp_printed(cg, tc, T, h0, budget)
        if seq is not None:
            break
        budget += max(1.0, budget - lo)
    if seq is None:
        passes += 1
        t_found, seq, kept, left = _dp_printed(cg, tc, T)
    stats: dict[str, Any] = {
        "t_max": T,
        "entries": int(kept.sum()),
        "labels_kept": _kept_stats(kept),
        "passes": passes,
        "ms": 1e3 * (time.perf_counter() - t0),
    }
    if seq is None:
        detail = (
            "candidates remained beyond T_max"
            if left
            else "no candidate left: the min-area table holds no feasible sequence up to T_max"
        )
        return _result(graph, "dp", None, TMAX_EXCEEDED, detail, stats)
    stats["t_found"] = t_found
    res = _result(graph, "dp", seq, stats=stats)
    res.stats["ms"] = 1e3 * (time.perf_counter() - t0)
    return res


# ----------------------------------------------------------------------------------------- FPAS


def fpas(graph: ActionGraph, eps: float = 0.1, keep: str = "pareto") -> PlanResult:
    """Fully polynomial approximation by cost scaling (Lorenz and Raz 2001) on top of the section 5.3 table.

    1. Bounds ``LB <= OPT <= UB``: ``LB`` = the cheapest start-goal path on costs alone (at least the
       smallest positive cost once a zero-cost plan is ruled out), ``UB`` = the dearest (the printed
       ``T_max``), or the cost of the conservative plan or of the min-area table's plan if lower. With
       ``h`` the most positive-cost nodes on a start-goal path, a test at ``c`` scales the costs by
       ``delta = c / h`` (``floor``) and fills the table up to ``h``: a plan found costs
       ``<= 2 c`` (then ``UB <-`` its cost), none found means ``OPT > c`` (``LB <- c``). Tests at
       ``c = sqrt(LB UB / 2)`` until ``UB <= 3 LB`` (``O(log log(UB / LB))`` tests).
    2. ``delta = eps LB / h``; costs ``floor(cost / delta)``; table up to ``floor(UB / delta) + h``; its
       cheapest plan costs ``<= OPT + h delta <= (1 + eps) OPT``.

    When the costs are integers and ``delta`` would be at most their gcd ``g``, the costs in units of ``g``
    are used unscaled (exact, and no slower). The table is filled node by node in topological order with
    the bounds of :func:`pareto` (in scaled units); the guarantee needs an exact table on the scaled costs,
    hence ``keep="pareto"`` cells (Loewner-minimal covariances per cost); ``keep="min-area"`` is the
    paper's cell (no guarantee).
    """
    t0 = time.perf_counter()
    if not eps > 0.0:
        raise ValueError(f"eps must be > 0, got {eps}")
    if keep not in ("pareto", "min-area"):
        raise ValueError(f"keep must be 'pareto' or 'min-area', got {keep!r}")
    cg = graph.compiled()
    cost = cg.cost
    stats: dict[str, Any] = {"eps": eps, "keep": keep, "tests": 0}
    if not within_bound(area95_cm2(cg.c0), cg.cmax):
        return _result(graph, "fpas", None, NO_FEASIBLE, "c0 itself exceeds C_max", stats=stats)
    lo, hi, h = _dag_cost_bounds(cg, cost)
    if not math.isfinite(lo):
        return _result(
            graph, "fpas", None, NO_FEASIBLE, "the goal is not connected to the start in the graph", stats=stats
        )
    relax = _Relaxation(cg, forward=False)
    gc = _gc_edges(cg)

    def run(tc: NDArray[np.float64], budget: float) -> _SearchOutcome:
        return _label_search(cg, tc, relax.cost_to_go(tc), budget, keep, _Completions.of(cg, gc, tc))

    pos = cost > 0
    if lo == 0.0:
        out = run(np.where(pos, 1.0, 0.0), 0.0)
        if out.seq is not None:
            stats["ms"] = 1e3 * (time.perf_counter() - t0)
            return _result(graph, "fpas", out.seq, detail="a zero-cost plan exists", stats=stats)
        if not pos.any():
            return _result(graph, "fpas", None, NO_FEASIBLE, "every plan costs 0 and none is feasible", stats=stats)
    # any feasible plan bounds OPT from above: the dearest path, the conservative plan, the min-area table's
    LB = max(lo, float(cost[pos].min()))
    done = _Completions.of(cg, gc, cost)
    seed = _label_search(cg, cost, relax.cost_to_go(cost), hi, "min-area", done)
    UB = min(hi, float(done.h[cg.start]), seed.cost)
    ints = bool(np.all(np.abs(cost - np.round(cost)) <= 1e-9))
    gran = float(np.gcd.reduce(np.round(cost[pos]).astype(np.int64))) if ints else 0.0
    h = max(h, 1)
    while UB > 3.0 * LB:
        c = math.sqrt(LB * UB / 2.0)
        delta = c / h
        if gran and delta <= gran:
            break
        stats["tests"] += 1
        out = run(np.floor(cost / delta), float(h))
        if out.seq is not None:
            UB = min(UB, float(cost[out.seq].sum()))
        else:
            LB = c
    delta = eps * LB / h
    if gran and delta <= gran:
        delta = gran
        tc = np.round(cost / gran)
        budget = float(round(UB / gran))
    else:
        tc = np.floor(cost / delta)
        budget = float(math.floor(UB / delta) + h)
    stats.update({"LB": LB, "UB": UB, "h": h, "delta": delta, "t_max": budget})
    out = run(tc, budget)
    stats.update({"labels": out.labels, "ms": 1e3 * (time.perf_counter() - t0)})
    if out.seq is None:
        return _result(
            graph,
            "fpas",
            None,
            TMAX_EXCEEDED,
            "no feasible sequence within the scaled T_max" + ("" if keep == "pareto" else " (min-area cells)"),
            stats,
        )
    res = _result(graph, "fpas", out.seq, stats=stats)
    res.stats["ms"] = 1e3 * (time.perf_counter() - t0)
    return res


def plan(graph: ActionGraph, method: str = "pareto", **kwargs: Any) -> PlanResult:
    """Run the search called ``method`` (``pareto``, ``dp``, ``fpas``, ``conservative``)."""
    methods: dict[str, Callable[..., PlanResult]] = {
        "pareto": pareto,
        "dp": dp,
        "fpas": fpas,
        "conservative": conservative,
    }
    if method not in methods:
        raise ValueError(f"unknown planning method {method!r}; known: {', '.join(methods)}")
    return methods[method](graph, **kwargs)
