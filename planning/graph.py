"""The action graph of positioning-action planning (paper 5.2) as plain data, and its builder.

Nodes are the start, the goal and one node per possible positioning action at a path sample: the robot's
pose there (heading = the heading the action needs, e.g. facing a landmark), the action type and aid, the
covariance ``C_S`` the action yields (``cov``) and its cost ``cost_s`` (s). The graph is a DAG: nodes are
ordered along the path and edges only go forward.

Propagation rule (the same for every search, for :meth:`ActionGraph.check_sequence` and for anyone reading
the exported JSON):

* at the start the covariance is ``C = c0``;
* along an edge ``u -> v`` the robot follows the path: at each of the first ``via`` path samples of ``u``'s
  ``ahead`` list the covariance is ``F_k C F_k^T + Q_k`` and on arrival at ``v`` it is ``F C F^T + Q``,
  where ``C`` is the covariance after the action at ``u``;
* taking the action at ``v`` merges its ``cov`` in information form: ``C <- (C^-1 + C_S^-1)^-1``
  (evaluated in the equivalent Joseph form, which also accepts a singular ``C``);
* a sequence is feasible when the 95 % ellipse area of ``c0``, of every arriving covariance and of every
  covariance at the intermediate path samples is ``<= cmax_cm2``; its cost is the sum of ``cost_s`` of the
  nodes it acts at (every action succeeding at its first attempt) and its expected cost, which the searches
  minimise, adds each node's ``retry_s``: the expected time of the attempts that fail before one succeeds
  (``planning.reliability``; 0 for actions that never fail).

Checking every path sample, not only the action nodes, is what "keeps the area under C_max at every path
sample" needs: along a curved path the area between two nodes can exceed the area on arrival (a heading
error grows the cross-track error and a later turn can cancel part of it). Every edge leaving ``u``
follows the same path, so the intermediate samples are stored once per node (``ahead``: the transforms
from the covariance after ``u``'s action to the covariance at each following path sample, the robot
heading along the path) and an edge only says how many of them it passes (``via``). All three maps are
monotone in the Loewner order, so the check stays exact for the label search of docs/planning.md.

JSON export (:meth:`ActionGraph.to_json`), the stable format of docs/planning.md plus ``ahead``/``via`` and a
``rule`` text: ``c0``, ``cmax_cm2``, ``start``, ``goal``, ``nodes`` (``id``, ``s_m``, ``pose``, ``type``,
``aid``, ``cov``, ``cost_s``, ``p_success``, ``retry_s``, ``ahead`` = list of ``{s_m, F, Q}``; start and goal
have ``cov: null``) and
``edges`` (``from``, ``to``, ``F``, ``Q``, ``via``).

:func:`build_action_graph` builds the graph from a :class:`planning.path.Path`, the odometry parameters
and action providers (the sensor models); see its docstring for the motion model of the edges.
"""

from __future__ import annotations

import heapq
import itertools
import json
import math
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from functools import cached_property
from typing import Any, Protocol

import numpy as np
from numpy.typing import ArrayLike, NDArray

from uncertainty.ellipse import chi2_quantile_2dof
from uncertainty.gaussian import covariances_ok, validate_covariance
from uncertainty.odometry import OdometryModel, straight_segment_fq, turn_qs
from uncertainty.se2 import wrap_angle

__all__ = [
    "RULE",
    "ActionGraph",
    "ActionNode",
    "Ahead",
    "Belief",
    "Edge",
    "EdgeArrays",
    "IndependentFixes",
    "area95_cm2",
    "build_action_graph",
    "jsonable_aid",
    "merge_batch",
    "propagate_batch",
    "within_bound",
]

RULE = (
    "C = c0 at the start; along an edge u->v the covariance at the first `via` samples of u's `ahead` list is "
    "F_k C F_k^T + Q_k and on arrival at v it is F C F^T + Q, C being the covariance after the action at u; "
    "the action at v merges its `cov` in information form, C <- (C^-1 + cov^-1)^-1; a sequence is feasible "
    "when the 95% ellipse area (pi * 5.9915 * sqrt(det C_xy), in cm^2) of c0, of every arriving covariance and "
    "of every intermediate-sample covariance is <= cmax_cm2; its cost is the sum of cost_s of the acting nodes "
    "and its expected cost (what is minimised) the sum of their cost_s + retry_s."
)

_K95 = chi2_quantile_2dof(0.95)
_CM2 = 1e4
#: relative slack on the area bound, so that a search and a re-check agree on borderline rounding
AREA_RTOL = 1e-12


# ----------------------------------------------------------------------------------------- batch maths


def area95_cm2(C: ArrayLike) -> NDArray[np.float64]:
    """95 % ellipse areas (cm²) of a batch of covariances ``(..., 3, 3)`` (no validation; det clamped at 0)."""
    C = np.asarray(C, dtype=float)
    det = C[..., 0, 0] * C[..., 1, 1] - C[..., 0, 1] * C[..., 1, 0]
    return (math.pi * _K95 * _CM2) * np.sqrt(np.maximum(det, 0.0))


def propagate_batch(F: NDArray[np.float64], C: NDArray[np.float64], Q: NDArray[np.float64]) -> NDArray[np.float64]:
    """``F C F^T + Q`` over broadcast batches of 3x3 matrices."""
    return F @ C @ np.swapaxes(F, -1, -2) + Q


def merge_batch(C: NDArray[np.float64], R: NDArray[np.float64]) -> NDArray[np.float64]:
    """Information-form merge ``(C^-1 + R^-1)^-1`` of batches, evaluated as the Joseph form
    ``(I - K) C (I - K)^T + K R K^T`` with ``K = C (C + R)^-1`` (``R`` positive definite, ``C`` PSD)."""
    S = C + R
    K = np.swapaxes(np.linalg.solve(S, C), -1, -2)
    I_K = np.eye(3) - K
    out = I_K @ C @ np.swapaxes(I_K, -1, -2) + K @ R @ np.swapaxes(K, -1, -2)
    return 0.5 * (out + np.swapaxes(out, -1, -2))


def within_bound(area: ArrayLike, cmax: float) -> NDArray[np.bool_]:
    """Whether each 95 % area is within the bound ``cmax`` (cm^2), with the relative slack :data:`AREA_RTOL`."""
    return np.asarray(area) <= cmax * (1.0 + AREA_RTOL)


# ----------------------------------------------------------------------------------------- data


def _mat(a: ArrayLike, name: str) -> NDArray[np.float64]:
    m = np.array(a, dtype=float)
    if m.shape != (3, 3) or not np.all(np.isfinite(m)):
        raise ValueError(f"{name} must be a finite 3x3 matrix, got shape {m.shape}")
    m.setflags(write=False)
    return m


def jsonable_aid(aid: Any) -> Any:
    """An action's aid (camera name, landmark id, or a tuple of them for a combined action) as JSON data."""
    if aid is None or isinstance(aid, str | bool):
        return aid
    if isinstance(aid, int | np.integer):
        return int(aid)
    if isinstance(aid, float | np.floating):
        return float(aid)
    if isinstance(aid, Iterable):
        return [jsonable_aid(a) for a in aid]
    return str(aid)


def _aid_from_json(aid: Any) -> Any:
    return tuple(_aid_from_json(a) for a in aid) if isinstance(aid, list) else aid


@dataclass(frozen=True, eq=False)
class Ahead:
    """The path samples a robot passes after leaving a node, in order: arc lengths ``s`` (M,) and the
    transforms ``F``, ``Q`` (M, 3, 3) from the covariance after the node's action to the covariance at each
    sample (``F_k C F_k^T + Q_k``)."""

    s: NDArray[np.float64] = field(default_factory=lambda: np.zeros(0))
    F: NDArray[np.float64] = field(default_factory=lambda: np.zeros((0, 3, 3)))
    Q: NDArray[np.float64] = field(default_factory=lambda: np.zeros((0, 3, 3)))

    def __post_init__(self) -> None:
        s = np.array(self.s, dtype=float).reshape(-1)
        F = np.array(self.F, dtype=float).reshape(-1, 3, 3)
        Q = np.array(self.Q, dtype=float).reshape(-1, 3, 3)
        if not (len(s) == len(F) == len(Q)):
            raise ValueError("Ahead.s, Ahead.F and Ahead.Q must have the same length")
        if not (np.all(np.isfinite(s)) and np.all(np.isfinite(F)) and np.all(np.isfinite(Q))):
            raise ValueError("Ahead arrays must be finite")
        for name, arr in (("s", s), ("F", F), ("Q", Q)):
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)

    @classmethod
    def _unchecked(cls, s: NDArray[np.float64], F: NDArray[np.float64], Q: NDArray[np.float64]) -> Ahead:
        """The samples of :func:`build_action_graph`, which checked that they are finite, as given: (M,), (M, 3, 3)
        and (M, 3, 3) float arrays that nothing writes to (made read-only here)."""
        ahead = object.__new__(cls)
        for name, arr in (("s", s), ("F", F), ("Q", Q)):
            arr.setflags(write=False)
            object.__setattr__(ahead, name, arr)
        return ahead

    def __len__(self) -> int:
        return len(self.s)


@dataclass(frozen=True, eq=False)
class ActionNode:
    """A node of the action graph.

    ``id`` (int), ``s_m`` arc length along the path (m), ``pose`` ``[x, y, theta]`` at which the action is
    taken, ``type`` (``'start'``, ``'goal'``, ``'overhead'``, ``'landmark'``, ``'overhead+landmark'``, ...),
    ``aid`` (camera name, landmark id, a tuple for combinations, None for start/goal), ``cov`` the action's
    covariance ``C_S`` (None for start and goal: they have no action), ``cost_s`` (s) with one attempt,
    ``p_success`` the probability that an attempt succeeds and ``retry_s`` the expected time of the failed
    attempts before one does (module docstring), ``ahead`` the path samples passed after leaving this node
    (:class:`Ahead`; module docstring).
    """

    id: int
    s_m: float
    pose: NDArray[np.float64]
    type: str
    aid: Any = None
    cov: NDArray[np.float64] | None = None
    cost_s: float = 0.0
    ahead: Ahead = field(default_factory=Ahead, repr=False)
    p_success: float = 1.0
    retry_s: float = 0.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "id", int(self.id))
        object.__setattr__(self, "s_m", float(self.s_m))
        pose = np.array(self.pose, dtype=float)
        if pose.shape != (3,) or not np.all(np.isfinite(pose)):
            raise ValueError(f"node {self.id}: pose must be a finite [x, y, theta], got {self.pose!r}")
        pose.setflags(write=False)
        object.__setattr__(self, "pose", pose)
        if self.cov is not None:
            cov = validate_covariance(self.cov, 3, f"node {self.id} cov")
            if np.linalg.eigvalsh(cov)[0] <= 0.0:
                raise ValueError(f"node {self.id}: the action covariance must be positive definite")
            cov.setflags(write=False)
            object.__setattr__(self, "cov", cov)
        cost = float(self.cost_s)
        if not math.isfinite(cost) or cost < 0.0:
            raise ValueError(f"node {self.id}: cost_s must be finite and >= 0, got {self.cost_s}")
        if self.cov is None and cost != 0.0:
            raise ValueError(f"node {self.id} has no action (cov is None), so its cost_s must be 0, got {cost}")
        object.__setattr__(self, "cost_s", cost)
        p, retry = float(self.p_success), float(self.retry_s)
        if not (0.0 < p <= 1.0 and math.isfinite(retry) and retry >= 0.0):
            raise ValueError(f"node {self.id}: needs 0 < p_success <= 1 and a finite retry_s >= 0, got {p}, {retry}")
        if self.cov is None and (p != 1.0 or retry != 0.0):
            raise ValueError(f"node {self.id} has no action (cov is None): it cannot fail")
        object.__setattr__(self, "p_success", p)
        object.__setattr__(self, "retry_s", retry)
        if self.ahead is None:  # an explicit None (untyped callers) means no samples ahead, as the default
            object.__setattr__(self, "ahead", Ahead())
        elif not isinstance(self.ahead, Ahead):
            raise TypeError(f"node {self.id}: ahead must be an Ahead, got {type(self.ahead).__name__}")

    @classmethod
    def _unchecked(cls, **fields: Any) -> ActionNode:
        """A node whose fields :func:`build_action_graph` has checked, all its nodes at once, as
        :meth:`__post_init__` checks them (every field given: ``pose`` a finite float array, ``cov`` None or a
        read-only positive definite one, ``cost_s``, ``p_success`` and ``retry_s`` floats in range, ``ahead`` an
        :class:`Ahead`): set as given, the pose made read-only."""
        node = object.__new__(cls)
        for name, value in fields.items():
            object.__setattr__(node, name, value)
        node.pose.setflags(write=False)
        return node

    @property
    def has_action(self) -> bool:
        return self.cov is not None

    def to_dict(self) -> dict[str, Any]:
        return {
            "id": self.id,
            "s_m": self.s_m,
            "pose": [float(v) for v in self.pose],
            "type": self.type,
            "aid": jsonable_aid(self.aid),
            "cov": None if self.cov is None else self.cov.tolist(),
            "cost_s": self.cost_s,
            "p_success": self.p_success,
            "retry_s": self.retry_s,
            "ahead": [
                {"s_m": float(s), "F": F.tolist(), "Q": Q.tolist()}
                for s, F, Q in zip(self.ahead.s, self.ahead.F, self.ahead.Q, strict=True)
            ],
        }

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> ActionNode:
        ahead = d.get("ahead") or []
        return cls(
            id=d["id"],
            s_m=d["s_m"],
            pose=d["pose"],
            type=d["type"],
            aid=_aid_from_json(d.get("aid")),
            cov=d.get("cov"),
            cost_s=d.get("cost_s", 0.0),
            p_success=d.get("p_success", 1.0),
            retry_s=d.get("retry_s", 0.0),
            ahead=Ahead(
                np.asarray([a["s_m"] for a in ahead], dtype=float),
                np.asarray([a["F"] for a in ahead], dtype=float),
                np.asarray([a["Q"] for a in ahead], dtype=float),
            ),
        )


@dataclass(frozen=True, eq=False)
class Edge:
    """Edge ``src -> dst``: arriving covariance ``F C F^T + Q`` (C after the action at ``src``); the robot
    passes the first ``via`` entries of ``src``'s ``ahead`` list on the way."""

    src: int
    dst: int
    F: NDArray[np.float64]
    Q: NDArray[np.float64]
    via: int = 0

    def __post_init__(self) -> None:
        object.__setattr__(self, "src", int(self.src))
        object.__setattr__(self, "dst", int(self.dst))
        object.__setattr__(self, "F", _mat(self.F, f"edge {self.src}->{self.dst} F"))
        object.__setattr__(self, "Q", _mat(self.Q, f"edge {self.src}->{self.dst} Q"))
        if int(self.via) < 0:
            raise ValueError(f"edge {self.src}->{self.dst}: via must be >= 0")
        object.__setattr__(self, "via", int(self.via))

    def to_dict(self) -> dict[str, Any]:
        return {"from": self.src, "to": self.dst, "F": self.F.tolist(), "Q": self.Q.tolist(), "via": self.via}


@dataclass(frozen=True, eq=False)
class EdgeArrays:
    """All edges as arrays (what the builder produces; :attr:`ActionGraph.edges` gives :class:`Edge`
    objects on demand): ``src``, ``dst``, ``via`` (E,) and ``F``, ``Q`` (E, 3, 3)."""

    src: NDArray[np.int64]
    dst: NDArray[np.int64]
    F: NDArray[np.float64]
    Q: NDArray[np.float64]
    via: NDArray[np.int64]

    @classmethod
    def of(cls, edges: Iterable[Edge]) -> EdgeArrays:
        edges = list(edges)
        return cls(
            np.array([e.src for e in edges], dtype=np.int64),
            np.array([e.dst for e in edges], dtype=np.int64),
            np.array([e.F for e in edges]).reshape(-1, 3, 3),
            np.array([e.Q for e in edges]).reshape(-1, 3, 3),
            np.array([e.via for e in edges], dtype=np.int64),
        )

    def __len__(self) -> int:
        return len(self.src)


@dataclass(frozen=True, eq=False)
class Compiled:
    """Index-based arrays for the searches (internal): nodes in topological order ``0..N-1``."""

    ids: NDArray[np.int64]  # node id at each index
    cs: NDArray[np.float64]  # (N, 3, 3) action covariance (zeros without action)
    act: NDArray[np.bool_]  # (N,) has an action
    cost: NDArray[np.float64]  # (N,)
    s_m: NDArray[np.float64]  # (N,)
    start: int
    goal: int
    src: NDArray[np.int64]  # (E,) sorted by (src, dst)
    dst: NDArray[np.int64]
    F: NDArray[np.float64]
    Q: NDArray[np.float64]
    via: NDArray[np.int64]
    out_ptr: NDArray[np.int64]  # CSR by src over the sorted edges
    in_edges: tuple[NDArray[np.int64], ...]  # per node, indices of incoming edges (ascending src)
    ah_ptr: NDArray[np.int64]  # (N + 1,) offsets into the concatenated ahead arrays
    ah_s: NDArray[np.float64]
    ah_f: NDArray[np.float64]
    ah_q: NDArray[np.float64]
    c0: NDArray[np.float64]
    cmax: float

    @property
    def n(self) -> int:
        return len(self.ids)


def _topological_order(src: NDArray[np.int64], dst: NDArray[np.int64], n: int) -> list[int]:
    """Kahn's topological order of ``n`` nodes with edges ``src -> dst`` (positions), ties by position (the
    identity when every edge goes to a later position); ValueError for a cycle."""
    indeg = np.bincount(dst, minlength=n)
    succ: list[list[int]] = [[] for _ in range(n)]
    for s, d in zip(src.tolist(), dst.tolist(), strict=True):
        succ[s].append(d)
    heap = [i for i in range(n) if indeg[i] == 0]
    heapq.heapify(heap)
    order = []
    while heap:
        u = heapq.heappop(heap)
        order.append(u)
        for v in succ[u]:
            indeg[v] -= 1
            if indeg[v] == 0:
                heapq.heappush(heap, v)
    if len(order) != n:
        raise ValueError("the action graph has a cycle; it must be a DAG (nodes ordered along the path)")
    return order


class Belief(Protocol):
    """The pose belief :meth:`ActionGraph.check_sequence` carries: its pose covariance ``cov``, and the belief
    after a motion ``x <- F x + q`` (``q ~ N(0, Q)``) or after a node's fix."""

    @property
    def cov(self) -> NDArray[np.float64]: ...

    def moved(self, F: NDArray[np.float64], Q: NDArray[np.float64]) -> Belief: ...

    def fused(self, node: ActionNode) -> Belief: ...


@dataclass(frozen=True)
class IndependentFixes:
    """The rule's belief (module docstring): the covariance alone, every fix merged as independent (eq. 23)."""

    cov: NDArray[np.float64]

    def moved(self, F: NDArray[np.float64], Q: NDArray[np.float64]) -> IndependentFixes:
        return IndependentFixes(F @ self.cov @ F.T + Q)

    def fused(self, node: ActionNode) -> IndependentFixes:
        if node.cov is None:
            raise ValueError(f"node {node.id} has no action to fuse")
        return IndependentFixes(merge_batch(self.cov, node.cov))


class ActionGraph:
    """The action graph: ``nodes`` (:class:`ActionNode`), ``edges`` (:class:`Edge` list or
    :class:`EdgeArrays`), the start covariance ``c0``, the bound ``cmax_cm2`` (cm²) and the ``start`` and
    ``goal`` node ids. Validated on construction (unique ids, start/goal without action, edges between
    known nodes, at most one edge per pair, ``via`` within the source's ``ahead`` list, acyclic)."""

    def __init__(
        self,
        nodes: Sequence[ActionNode],
        edges: Sequence[Edge] | EdgeArrays,
        c0: ArrayLike,
        cmax_cm2: float,
        start: int,
        goal: int,
    ) -> None:
        self.nodes: tuple[ActionNode, ...] = tuple(nodes)
        self._edges = edges if isinstance(edges, EdgeArrays) else EdgeArrays.of(edges)
        self.c0 = validate_covariance(c0, 3, "c0")
        self.c0.setflags(write=False)
        self.cmax_cm2 = float(cmax_cm2)
        if not math.isfinite(self.cmax_cm2) or self.cmax_cm2 <= 0.0:
            raise ValueError(f"cmax_cm2 must be finite and > 0, got {cmax_cm2}")
        self.start, self.goal = int(start), int(goal)
        self._index = {nd.id: i for i, nd in enumerate(self.nodes)}
        if len(self._index) != len(self.nodes):
            raise ValueError("node ids must be unique")
        for which, nid in (("start", self.start), ("goal", self.goal)):
            if nid not in self._index:
                raise ValueError(f"{which} node {nid} is not in the graph")
            if self.nodes[self._index[nid]].has_action:
                raise ValueError(f"the {which} node {nid} must not have an action (cov must be None)")
        if self.start == self.goal:
            raise ValueError("start and goal must be different nodes")
        self._compiled = self._compile()

    # -- access ------------------------------------------------------------------------------------

    def node(self, nid: int) -> ActionNode:
        return self.nodes[self._index[int(nid)]]

    @property
    def edge_arrays(self) -> EdgeArrays:
        return self._edges

    @cached_property
    def edges(self) -> tuple[Edge, ...]:
        e = self._edges
        return tuple(
            Edge(int(s), int(d), F, Q, int(v)) for s, d, F, Q, v in zip(e.src, e.dst, e.F, e.Q, e.via, strict=True)
        )

    def edge(self, src: int, dst: int) -> Edge | None:
        c = self._compiled
        try:
            u, v = self._index[int(src)], self._index[int(dst)]
        except KeyError:
            return None
        lo, hi = c.out_ptr[u], c.out_ptr[u + 1]
        k = lo + int(np.searchsorted(c.dst[lo:hi], v))
        if k < hi and c.dst[k] == v:
            return Edge(src, dst, c.F[k], c.Q[k], int(c.via[k]))
        return None

    def compiled(self) -> Compiled:
        """Index-based arrays for the searches (nodes in topological order)."""
        return self._compiled

    def __repr__(self) -> str:
        return (
            f"ActionGraph({len(self.nodes)} nodes, {len(self._edges)} edges, cmax {self.cmax_cm2:g} cm², "
            f"start {self.start}, goal {self.goal})"
        )

    # -- compilation -------------------------------------------------------------------------------

    def _compile(self) -> Compiled:
        e = self._edges
        n = len(self.nodes)
        src, dst = self._positions(e.src), self._positions(e.dst)
        if np.any(src == dst):
            raise ValueError("self-loop edge")
        order = np.arange(n) if np.all(src < dst) else _topological_order(src, dst, n)
        rank = np.empty(n, dtype=np.int64)
        rank[order] = np.arange(n)
        src, dst = rank[src], rank[dst]
        d_src, d_dst = np.diff(src), np.diff(dst)
        if np.all((d_src > 0) | ((d_src == 0) & (d_dst > 0))):  # already by (src, dst), one edge a pair: as given
            F, Q, via = e.F, e.Q, e.via
        else:
            key = np.lexsort((dst, src))
            src, dst = src[key], dst[key]
            if len(src) > 1 and np.any((np.diff(src) == 0) & (np.diff(dst) == 0)):
                raise ValueError("at most one edge per (from, to) pair")
            F, Q, via = e.F[key], e.Q[key], e.via[key]
        nodes = [self.nodes[i] for i in order]
        ah_len = np.array([len(nd.ahead) for nd in nodes], dtype=np.int64)
        if len(via) and np.any(via > ah_len[src]):
            k = int(np.argmax(via > ah_len[src]))
            raise ValueError(
                f"edge {nodes[src[k]].id}->{nodes[dst[k]].id} has via {via[k]} but node "
                f"{nodes[src[k]].id} lists only {ah_len[src[k]]} samples ahead"
            )
        out_ptr = np.searchsorted(src, np.arange(n + 1)).astype(np.int64)
        by_dst = np.argsort(dst, kind="stable")
        in_ptr = np.searchsorted(dst[by_dst], np.arange(n + 1))
        in_edges = tuple(by_dst[in_ptr[i] : in_ptr[i + 1]] for i in range(n))
        ah_ptr = np.concatenate([[0], np.cumsum(ah_len)]).astype(np.int64)
        cs = np.zeros((n, 3, 3))
        act = np.zeros(n, dtype=bool)
        for i, nd in enumerate(nodes):
            if nd.cov is not None:
                cs[i], act[i] = nd.cov, True
        return Compiled(
            ids=np.array([nd.id for nd in nodes], dtype=np.int64),
            cs=cs,
            act=act,
            cost=np.array([nd.cost_s + nd.retry_s for nd in nodes]),
            s_m=np.array([nd.s_m for nd in nodes]),
            start=int(rank[self._index[self.start]]),
            goal=int(rank[self._index[self.goal]]),
            src=src,
            dst=dst,
            F=F,
            Q=Q,
            via=via,
            out_ptr=out_ptr,
            in_edges=in_edges,
            ah_ptr=ah_ptr,
            ah_s=np.concatenate([nd.ahead.s for nd in nodes]) if n else np.zeros(0),
            ah_f=np.concatenate([nd.ahead.F for nd in nodes]) if n else np.zeros((0, 3, 3)),
            ah_q=np.concatenate([nd.ahead.Q for nd in nodes]) if n else np.zeros((0, 3, 3)),
            c0=self.c0,
            cmax=self.cmax_cm2,
        )

    def _positions(self, ids: NDArray[np.int64]) -> NDArray[np.int64]:
        """The positions in :attr:`nodes` of the node ``ids`` (ValueError naming an unknown one)."""
        known = np.array(list(self._index), dtype=np.int64)
        order = np.argsort(known)
        k = np.minimum(np.searchsorted(known[order], ids), max(len(known) - 1, 0))
        bad = known[order][k] != ids if len(known) else np.ones(len(ids), dtype=bool)
        if np.any(bad):
            raise ValueError(f"edge refers to unknown node {int(ids[np.argmax(bad)])}")
        return np.array(list(self._index.values()), dtype=np.int64)[order][k]

    # -- the rule ----------------------------------------------------------------------------------

    def sequence_cost(self, actions: Sequence[int]) -> float:
        """Sum of ``cost_s`` over the nodes of ``actions`` that have an action: the cost when each succeeds at
        its first attempt."""
        return float(sum(self.node(a).cost_s for a in actions if self.node(a).has_action))

    def expected_cost(self, actions: Sequence[int]) -> float:
        """The expected cost of ``actions``, each tried until it succeeds: :meth:`sequence_cost` plus their
        ``retry_s`` (what the searches minimise)."""
        return self.sequence_cost(actions) + float(sum(self.node(a).retry_s for a in actions))

    def success_probability(self, actions: Sequence[int]) -> float:
        """The probability that every action of ``actions`` succeeds at its first attempt."""
        return float(np.prod([self.node(a).p_success for a in actions]))

    def check_sequence(
        self, actions: Sequence[int], belief: Belief | None = None
    ) -> tuple[bool, list[tuple[float, float]]]:
        """Re-check a plan by the stated rule alone (module docstring), one matrix at a time.

        ``actions`` are node ids in travel order; the start and goal are added when missing. Returns
        ``(feasible, profile)`` with ``profile`` the list of ``(s_m, area95_cm2)`` at the start, at every
        intermediate path sample, on arrival at every node and after every action. A missing edge or an
        unknown node makes the sequence infeasible (the profile stops there). ``belief``: how fixes are merged,
        starting from ``c0`` (default :class:`IndependentFixes`, the rule; e.g. fixes that share their aid's
        systematic error, ``vispos.studies.planning_problem.shared_bias_belief``).
        """
        seq = [int(a) for a in actions]
        if not seq or seq[0] != self.start:
            seq.insert(0, self.start)
        if seq[-1] != self.goal:
            seq.append(self.goal)
        cmax = self.cmax_cm2
        b: Belief = IndependentFixes(self.c0.copy()) if belief is None else belief
        first = self.node(self.start)
        profile = [(first.s_m, float(area95_cm2(b.cov)))]
        ok = bool(within_bound(profile[-1][1], cmax))
        for u, v in itertools.pairwise(seq):
            if u not in self._index or v not in self._index:
                return False, profile
            e = self.edge(u, v)
            if e is None:
                return False, profile
            nu, nv = self.node(u), self.node(v)
            ah = nu.ahead
            for k in range(e.via):
                Ck = ah.F[k] @ b.cov @ ah.F[k].T + ah.Q[k]
                profile.append((float(ah.s[k]), float(area95_cm2(Ck))))
                ok &= bool(within_bound(profile[-1][1], cmax))
            b = b.moved(e.F, e.Q)
            profile.append((nv.s_m, float(area95_cm2(b.cov))))
            ok &= bool(within_bound(profile[-1][1], cmax))
            if nv.cov is not None:
                b = b.fused(nv)
                profile.append((nv.s_m, float(area95_cm2(b.cov))))
        return ok, profile

    # -- JSON --------------------------------------------------------------------------------------

    def to_dict(self) -> dict[str, Any]:
        """The stable export format (module docstring)."""
        return {
            "rule": RULE,
            "c0": self.c0.tolist(),
            "cmax_cm2": self.cmax_cm2,
            "start": self.start,
            "goal": self.goal,
            "nodes": [nd.to_dict() for nd in self.nodes],
            "edges": [e.to_dict() for e in self.edges],
        }

    def to_json(self, indent: int | None = None) -> str:
        return json.dumps(self.to_dict(), indent=indent)

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> ActionGraph:
        missing = [k for k in ("c0", "cmax_cm2", "start", "goal", "nodes", "edges") if k not in d]
        if missing:
            raise ValueError(f"action graph JSON is missing key(s) {missing}")
        nodes = [ActionNode.from_dict(n) for n in d["nodes"]]
        edges = [Edge(e["from"], e["to"], e["F"], e["Q"], e.get("via", 0)) for e in d["edges"]]
        return cls(nodes, edges, d["c0"], d["cmax_cm2"], d["start"], d["goal"])

    @classmethod
    def from_json(cls, text: str) -> ActionGraph:
        return cls.from_dict(json.loads(text))


# ----------------------------------------------------------------------------------------- builder

#: what an action provider returns for one path sample: (type, aid, C_S (3x3), cost_s, heading or None), and
#: optionally the attempt's success probability and the expected time of the failed attempts (default 1, 0)
Action = tuple[str, Any, ArrayLike, float, float | None] | tuple[str, Any, ArrayLike, float, float | None, float, float]
ActionProvider = Callable[[int, NDArray[np.float64]], Sequence[Action]]


def _base_chains(
    leg_F: NDArray[np.float64],
    leg_Q: NDArray[np.float64],
    pass_Q: NDArray[np.float64],
    starts: Sequence[int],
    C_from: NDArray[np.float64],
    cmax: float,
) -> dict[int, tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]]:
    """The base chain of each path sample of ``starts`` (ascending, distinct) for :func:`build_action_graph`: to
    each following sample, the transform's ``F`` and its ``Q`` before and after the pass turn there (from the
    covariance at the start sample, heading along the path), until the sample whose area from ``C_from`` exceeds
    ``cmax`` (included). The chains are stepped together, one leg (``leg_F``, ``leg_Q``, then ``pass_Q``) at a
    time; read-only arrays."""
    first = np.asarray(starts, dtype=np.int64)
    F = np.broadcast_to(np.eye(3), (len(first), 3, 3)).copy()
    Q = np.zeros((len(first), 3, 3))
    alive = np.zeros(len(first), dtype=bool)
    rec: list[tuple[NDArray, ...]] = []
    for m in range(int(first[0]) if len(first) else 0, len(leg_F)):
        alive |= first == m
        a = np.flatnonzero(alive)
        if not len(a):
            continue
        F[a] = leg_F[m] @ F[a]
        Q[a] = leg_F[m] @ Q[a] @ leg_F[m].T + leg_Q[m]
        pre = Q[a]
        Q[a] = pre + pass_Q[m]
        rec.append((a, F[a], pre, Q[a]))
        Fa = F[a]
        alive[a[area95_cm2(Fa @ C_from @ np.swapaxes(Fa, 1, 2) + Q[a]) > cmax]] = False
    if not rec:
        empty = np.zeros((0, 3, 3))
        return {int(i): (empty, empty, empty) for i in first}
    which, Fs, Qpre, Qpass = (np.concatenate(x) for x in zip(*rec, strict=True))
    order = np.argsort(which, kind="stable")
    Fs, Qpre, Qpass = Fs[order], Qpre[order], Qpass[order]
    for x in (Fs, Qpre, Qpass):
        x.setflags(write=False)
    counts = np.bincount(which, minlength=len(first))
    ends = np.cumsum(counts)
    return {
        int(i): (Fs[e - n : e], Qpre[e - n : e], Qpass[e - n : e]) for i, e, n in zip(first, ends, counts, strict=True)
    }


def _action_covariances(raw: Sequence[tuple[str, Any, Any, float]]) -> tuple[list[NDArray[np.float64] | None], bool]:
    """Each node's action covariance ``C_S`` (``raw[j][2]``; None without action), symmetrised and read-only,
    checked all at once as :class:`ActionNode` checks one (:func:`uncertainty.gaussian.validate_covariance`, then
    positive definite), and whether all passed; if not, each is checked alone (which raises for the first bad one,
    or leaves it to the node when it is only not positive definite)."""
    at = [j for j, r in enumerate(raw) if r[2] is not None]
    try:
        C = np.stack([np.asarray(raw[j][2], dtype=float) for j in at]) if at else np.zeros((0, 3, 3))
    except (TypeError, ValueError):
        C = np.zeros((0, 0, 0))
    if C.shape == (len(at), 3, 3):
        ok, sym, w = covariances_ok(C)
        if np.all(ok & (w[:, 0] > 0.0)):
            sym.setflags(write=False)
            out: list[NDArray[np.float64] | None] = [None] * len(raw)
            for r, j in enumerate(at):
                out[j] = sym[r]
            return out, True
    each = [None if r[2] is None else validate_covariance(r[2], 3, f"C_S of node {j}") for j, r in enumerate(raw)]
    return each, False


def build_action_graph(
    path: Any,
    odometry: Any,
    action_providers: Sequence[ActionProvider],
    c0: ArrayLike,
    cmax_cm2: float,
    *,
    start_heading: float | None = None,
    goal_heading: float | None = None,
    turn_cost_per_rad: float = 0.0,
    prune_from: str = "zero",
) -> ActionGraph:
    """Build the action graph along ``path`` (paper 5.2).

    Args:
        path: a :class:`planning.path.Path` (``points``, ``s``, ``headings``).
        odometry: ``k_r``, ``k_l``, ``wheel_base`` (``uncertainty.odometry.OdometryModel``,
            ``sim.scenario.Odometry`` or a mapping).
        action_providers: callables ``provider(i, pose) -> [(type, aid, C_S, cost_s, heading), ...]`` giving
            the actions possible at path sample ``i`` with nominal pose ``pose = [x_i, y_i, headings[i]]``:
            ``C_S`` the covariance the action yields, ``cost_s`` its cost without any turning, ``heading`` the
            heading the robot must turn to on the spot for it (None: the path heading, e.g. overhead cameras);
            optionally followed by ``p_success`` and ``retry_s`` (:class:`ActionNode`).
        c0: covariance at the start; ``cmax_cm2``: the bound on the 95 % area (cm²).
        start_heading, goal_heading: the robot's heading at the start and the heading wanted at the goal
            (default: the path's first and last headings); the turns are part of the first/last edges.
        turn_cost_per_rad: added to an action's cost per radian of EXTRA turning it needs (to its heading
            and back to the path, minus the turn the path makes there anyway), e.g. the scenario's
            ``CostTable.turn_per_rad``.
        prune_from: which covariance after an action bounds the reach of its edges. ``"zero"`` (default):
            the zero matrix, so an edge is dropped only when odometry alone breaks the bound (Loewner
            monotonicity makes this exact: no feasible sequence is lost). ``"best_cs"``: the paper's G_D,
            the action covariance of smallest area in the graph (fewer edges; not a Loewner lower bound of
            merged covariances, so it may lose sequences). Edges from the start use ``c0`` either way.

    Motion model: the robot leaves sample ``i`` with the path heading ``headings[i]``, turns on the spot to
    the bearing of the next sample, drives straight to it, and at each following sample ``m`` turns to
    ``headings[m]`` (the ``ahead`` entries are taken after that turn) -- or, arriving at a node, to the
    node's heading. An action node at sample ``i`` with heading ``psi`` first turns from ``psi`` back to
    ``headings[i]``. Nodes at the same sample are linked in node order by a turn alone. Nodes are ordered
    start, then the actions of samples 0, 1, ..., then the goal; edges go from every node to every later
    node it can reach, and the search for the reach stops at the first path sample whose area, from the
    ``prune_from`` covariance, exceeds the bound.
    """
    od = OdometryModel.of(odometry)
    k, b = od.k, od.wheel_base
    pts = np.asarray(path.points, dtype=float)
    s_arr = np.asarray(path.s, dtype=float)
    hd = np.asarray(path.headings, dtype=float)
    n_s = len(pts)
    if n_s < 1:
        raise ValueError("the path has no samples")
    c0 = validate_covariance(c0, 3, "c0")
    cmax = float(cmax_cm2)
    if prune_from not in ("zero", "best_cs"):
        raise ValueError(f"prune_from must be 'zero' or 'best_cs', got {prune_from!r}")
    h_start = float(hd[0] if start_heading is None else start_heading)
    h_goal = float(hd[-1] if goal_heading is None else goal_heading)

    # chords between samples: length and bearing (the heading the robot drives them with)
    if n_s > 1:
        d = np.diff(pts, axis=0)
        dist = np.hypot(d[:, 0], d[:, 1])
        beta = np.arctan2(d[:, 1], d[:, 0])
    else:
        dist = beta = np.zeros(0)

    # ---- nodes: start, actions per sample, goal
    node_sample: list[int] = [0]
    offered: list[tuple[str, Any, Any, float, float]] = []
    reliability: list[tuple[float, float]] = [(1.0, 0.0)]
    for i in range(n_s):
        pose = np.array([pts[i, 0], pts[i, 1], hd[i]])
        for provider in action_providers:
            for act in provider(i, pose.copy()) or ():
                typ, aid, cs, cost, heading = act[:5]
                reliability.append((float(act[5]), float(act[6])) if len(act) > 5 else (1.0, 0.0))
                node_sample.append(i)
                offered.append((str(typ), aid, cs, float(cost), float(hd[i] if heading is None else heading)))
    node_sample.append(n_s - 1)
    reliability.append((1.0, 0.0))
    samp = np.array(node_sample)
    # the extra turn of each action: to its heading and back, minus the turn the path makes at its sample anyway
    at = samp[1:-1]
    psi_act = np.array([a[4] for a in offered])
    h_in = np.where(at == 0, h_start, beta[np.maximum(at - 1, 0)] if n_s > 1 else h_start)  # arriving heading
    there = hd[at]
    extra = np.abs(wrap_angle(psi_act - h_in)) + np.abs(wrap_angle(there - psi_act)) - np.abs(wrap_angle(there - h_in))
    cost_act = np.array([a[3] for a in offered]) + turn_cost_per_rad * np.maximum(extra, 0.0)
    raw: list[tuple[str, Any, Any, float]] = [("start", None, None, 0.0)]
    raw += [(typ, aid, cs, float(c)) for (typ, aid, cs, _, _), c in zip(offered, cost_act, strict=True)]
    raw.append(("goal", None, None, 0.0))
    N = len(raw)
    psi = np.concatenate([[h_start], wrap_angle(psi_act), [h_goal]])
    cs_list, checked = _action_covariances(raw)
    costs, rel = np.array([r[3] for r in raw]), np.array(reliability)
    checked &= bool(
        np.all(np.isfinite(costs) & (costs >= 0.0))
        and np.all((rel[:, 0] > 0.0) & (rel[:, 0] <= 1.0) & np.isfinite(rel[:, 1]) & (rel[:, 1] >= 0.0))
        and np.all(np.isfinite(pts))
        and np.all(np.isfinite(psi))
        and np.all(np.isfinite(s_arr))
    )
    make_node = ActionNode._unchecked if checked else ActionNode  # the checking constructor raises for a bad one
    if prune_from == "best_cs" and any(c is not None for c in cs_list):
        acts = [c for c in cs_list if c is not None]
        c_prune = acts[int(np.argmin([float(area95_cm2(c)) for c in acts]))]
    else:
        c_prune = np.zeros((3, 3))

    # ---- legs: drive from sample m to m + 1 (turn to the chord bearing first), then the pass turn at m + 1
    leg_F = np.empty((max(n_s - 1, 0), 3, 3))
    leg_Q = np.empty((max(n_s - 1, 0), 3, 3))
    leg_T = turn_qs(wrap_angle(beta - hd[:-1]), k, b, hd[:-1]) if n_s > 1 else np.zeros((0, 3, 3))
    for m in range(n_s - 1):
        Fd, Qd = straight_segment_fq(float(dist[m]), float(beta[m]), k, b)
        leg_F[m], leg_Q[m] = Fd, Fd @ leg_T[m] @ Fd.T + Qd
    pass_Q = turn_qs(wrap_angle(hd[1:] - beta), k, b, beta) if n_s > 1 else np.zeros((0, 3, 3))
    # arrival turn of every node (from the bearing it arrives with), used by edges from earlier samples
    arr_T = np.zeros((N, 3, 3))
    later = np.flatnonzero(samp > 0)
    if len(later):
        b_in = beta[samp[later] - 1]
        arr_T[later] = turn_qs(wrap_angle(psi[later] - b_in), k, b, b_in)
    # the turn of every node from its heading back to the path's, before it leaves
    leave_Q = turn_qs(wrap_angle(hd[samp] - psi), k, b, psi)
    nodes_at = [np.flatnonzero(samp == i) for i in range(n_s)]

    def from_start(F: NDArray[np.float64], C: NDArray[np.float64], Q: NDArray[np.float64]) -> NDArray[np.float64]:
        """``F C F^T + Q`` (``Q``'s shape); ``Q`` itself from the zero matrix (exactly: ``F`` is finite)."""
        return propagate_batch(F, C, Q) if C.any() else Q

    def leaving(G: NDArray[np.int64], i: int, C_from: NDArray[np.float64], chain: tuple[NDArray, ...]) -> tuple:
        """The edges leaving the nodes ``G`` (all at sample ``i``, in node order) from ``C_from`` along the base
        ``chain`` of sample ``i`` (:func:`_base_chains`), in the order of their sources and, for each, later nodes
        at sample ``i`` first, then nodes at samples i+1 .. (src, dst, F, Q, via), and each node's ahead list (its
        length per node, the chain's F and each node's Q)."""
        Fb, Qpre_b, Qpass_b = chain
        mb = len(Fb)
        FQ0 = Fb[None] @ leave_Q[G][:, None] @ np.swapaxes(Fb, 1, 2)[None]  # the leaving turn, carried along
        Qpre, Qpass = Qpre_b[None] + FQ0, Qpass_b[None] + FQ0
        # ahead: pass samples i+1.. while the area from C_from stays within the bound
        bad = area95_cm2(from_start(Fb, C_from, Qpass)) > cmax
        M = np.where(bad.any(axis=1), np.argmax(bad, axis=1), mb) if mb else np.zeros(len(G), dtype=np.int64)
        last = np.minimum(M + 1, mb)
        # candidate targets: later nodes at sample i, then nodes at samples i+1 .. i+M+1 (arrival may be
        # feasible at the first sample whose pass is not)
        S = nodes_at[i]
        dphi = wrap_angle(psi[S][None] - psi[G][:, None]).reshape(-1)
        Qt = turn_qs(dphi, k, b, np.repeat(psi[G], len(S))).reshape(len(G), len(S), 3, 3)
        r_s, c_s = np.nonzero((S[None] > G[:, None]) & (area95_cm2(C_from + Qt) <= cmax))
        reach = int(last.max(initial=0))
        T = np.concatenate([np.zeros(0, dtype=np.int64), *(nodes_at[j] for j in range(i + 1, i + 1 + reach))])
        mi = samp[T] - i - 1
        Qv = Qpre[:, mi] + arr_T[T][None]
        r_t, c_t = np.nonzero((mi[None] < last[:, None]) & (area95_cm2(from_start(Fb[mi], C_from, Qv)) <= cmax))
        # by source, the same sample's targets first (each part is in that order already)
        order = np.argsort(np.concatenate([r_s, r_t]), kind="stable")
        F = np.concatenate([np.broadcast_to(np.eye(3), (len(c_s), 3, 3)), Fb[mi[c_t]]])[order]
        Q = np.concatenate([Qt[r_s, c_s], Qv[r_t, c_t]])[order]
        via = np.concatenate([np.zeros(len(c_s), dtype=np.int64), mi[c_t]])[order]
        dst = np.concatenate([S[c_s], T[c_t]])[order]
        return G[np.concatenate([r_s, r_t])[order]], dst, F, Q, via, M, Fb, Qpass

    # the nodes by sample, the start apart (its own covariance); the base chain of each sample a node leaves from
    # (from headings[i], no initial turn), extended while the area from the pruning covariance could stay under
    # the bound for some node leaving it
    at_samples = [i for i, at in enumerate(nodes_at) if np.any(at > 0)]
    chains = _base_chains(leg_F, leg_Q, pass_Q, at_samples, c_prune, cmax)
    groups = [(np.zeros(1, dtype=np.int64), 0, c0, _base_chains(leg_F, leg_Q, pass_Q, [0], c0, cmax)[0])]
    groups += [(nodes_at[i][nodes_at[i] > 0], i, c_prune, chains[i]) for i in at_samples]
    nodes: list[ActionNode] = []
    e_src: list[NDArray] = []
    e_dst: list[NDArray] = []
    e_F: list[NDArray] = []
    e_Q: list[NDArray] = []
    e_via: list[NDArray] = []
    for G, i, C_from, chain in groups:
        src, dst, F, Q, via, M, Fb, Qpass = leaving(G, i, C_from, chain)
        finite = checked and bool(np.all(np.isfinite(Fb)) and np.all(np.isfinite(Qpass)))
        make_ahead = Ahead._unchecked if finite else Ahead
        e_src.append(src)
        e_dst.append(dst)
        e_F.append(F)
        e_Q.append(Q)
        e_via.append(via)
        for r, u in enumerate(G.tolist()):
            m = int(M[r])
            typ, aid, _, cost = raw[u]
            nodes.append(
                make_node(
                    id=u,
                    s_m=float(s_arr[i]),
                    pose=np.array([pts[i, 0], pts[i, 1], psi[u]]),
                    type=typ,
                    aid=aid,
                    cov=cs_list[u],
                    cost_s=cost,
                    ahead=make_ahead(s_arr[i + 1 : i + 1 + m].copy(), Fb[:m], Qpass[r, :m]),
                    p_success=reliability[u][0],
                    retry_s=reliability[u][1],
                )
            )

    def cat(xs: list[NDArray], shape: tuple[int, ...]) -> NDArray:
        return np.concatenate(xs) if xs else np.zeros(shape)

    edges = EdgeArrays(
        cat(e_src, (0,)).astype(np.int64),
        cat(e_dst, (0,)).astype(np.int64),
        cat(e_F, (0, 3, 3)),
        cat(e_Q, (0, 3, 3)),
        cat(e_via, (0,)).astype(np.int64),
    )
    return ActionGraph(nodes, edges, c0, cmax, start=0, goal=N - 1)
