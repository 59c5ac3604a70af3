"""Timing of the four searches on synthetic action graphs of about 100, 1 000 and 10 000 nodes.

How the graphs are made (:func:`synthetic_graph`): a long corridor-like path meanders along +x (waypoints
every 8 m, alternately 1.5 m left and right of the axis), resampled every 0.1 m. The infrastructure
repeats along it: an overhead camera 2.95 m up every 7 m (alternately 1 m either side of the axis) and a
landmark every 6 m on alternate walls at y = +-3 m, facing the corridor. The action providers are
simple stand-ins for the sensor models, of the same form: an overhead camera sees the robot up to 55 deg
off its optical axis, with radial/tangential standard deviations 1 cm / cos^2(a) and 1 cm / cos(a) and a
heading deviation of 0.01 rad / cos(a); a landmark is usable from 0.5 to 4 m and within 50 deg of its
normal, after turning to face it, with 0.3 cm + 0.4 cm/m² d² along the line of sight, 0.2 cm + 1 cm/m d
across it and 0.005 + 0.003/m d rad in heading. Costs are the lab scenario's bands, integers (overhead 2 s up
to 30 deg off axis and 3 s beyond, to the 55 deg limit; landmark 1 / 2 s by 2 / 4 m), no turn cost, so
every method runs on the same integer costs. Odometry k_r = k_l = 1e-3 m, b = 0.5 m; c0 = 1e-4 I;
C_max = 500 cm². The path length is scaled so the graph has the requested number of nodes (to within
about 1 %); the actual counts are in :func:`bench_planning_details`.

Each method runs ``repeats`` times on the same graph (after one untimed warm-up run on the smallest) and
the median wall-clock time is reported (3 runs below 5 000 nodes, 1 above, by default). The graph is built
once per size and is not part of the timing; every search starts from the graph alone (nothing cached).
"""

from __future__ import annotations

import functools
import math
import statistics
import time
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray

from planning.graph import ActionGraph, build_action_graph
from planning.path import Path, resample
from planning.search import PlanResult, conservative, dp, fpas, pareto

__all__ = ["METHODS", "bench_planning", "bench_planning_details", "synthetic_graph", "synthetic_path"]

METHODS: dict[str, Callable[[ActionGraph], PlanResult]] = {
    "pareto": pareto,
    "dp": dp,
    "fpas": lambda g: fpas(g, 0.1),
    "conservative": conservative,
}
CEILING = 2.95
CAMERA_SPACING, LANDMARK_SPACING = 7.0, 6.0
MAX_OFF_AXIS_DEG = 55.0


def synthetic_path(length: float, step: float = 0.1) -> Path:
    """The meandering path of the module docstring, ``length`` m along x, resampled every <= ``step`` m."""
    n = max(1, math.ceil(length / 8.0))
    xs = np.linspace(0.0, n * 8.0, n + 1)
    ys = 1.5 * np.where(np.arange(n + 1) % 2 == 0, -1.0, 1.0)
    ys[0] = 0.0
    xs[-1] = length
    pts, s = resample(np.column_stack([xs, ys]), step)
    d = np.diff(pts, axis=0)
    h = np.arctan2(d[:, 1], d[:, 0])
    return Path(pts, s, np.concatenate([h, h[-1:]]))


def _rot_cov(sa: float, sb: float, st: float, angle: float) -> NDArray[np.float64]:
    c, s = math.cos(angle), math.sin(angle)
    R = np.array([[c, -s], [s, c]])
    C = np.zeros((3, 3))
    C[:2, :2] = R @ np.diag([sa * sa, sb * sb]) @ R.T
    C[2, 2] = st * st
    return C


def _providers(length: float):
    cams = [
        (f"cam{i}", np.array([x, 1.0 if i % 2 else -1.0]))
        for i, x in enumerate(np.arange(2.0, length + CAMERA_SPACING, CAMERA_SPACING))
    ]
    lms = [
        (i, np.array([x, 3.0 if i % 2 else -3.0]), -math.pi / 2 if i % 2 else math.pi / 2)
        for i, x in enumerate(np.arange(1.0, length + LANDMARK_SPACING, LANDMARK_SPACING))
    ]

    def overhead(i: int, pose: NDArray[np.float64]) -> list[tuple]:
        out = []
        for name, p in cams:
            d = float(np.hypot(*(pose[:2] - p)))
            a = math.atan2(d, CEILING)
            if a > math.radians(MAX_OFF_AXIS_DEG):
                continue
            ca = math.cos(a)
            cost = 2.0 if a <= math.radians(30) else 3.0
            az = math.atan2(pose[1] - p[1], pose[0] - p[0])
            out.append(("overhead", name, _rot_cov(0.01 / ca**2, 0.01 / ca, 0.01 / ca, az), cost, None))
        return out

    def landmark(i: int, pose: NDArray[np.float64]) -> list[tuple]:
        out = []
        for lid, p, normal in lms:
            v = pose[:2] - p
            d = float(np.hypot(*v))
            if not 0.5 <= d <= 4.0:
                continue
            off = math.atan2(v[1], v[0]) - normal
            if abs(math.atan2(math.sin(off), math.cos(off))) > math.radians(50.0):
                continue
            face = math.atan2(-v[1], -v[0])
            cov = _rot_cov(0.003 + 0.004 * d * d, 0.002 + 0.01 * d, 0.005 + 0.003 * d, face)
            out.append(("landmark", lid, cov, 1.0 if d <= 2.0 else 2.0, face))
        return out

    return [overhead, landmark]


def synthetic_graph(
    length: float, cmax_cm2: float = 500.0, prune_from: str = "zero", turn_cost_per_rad: float = 0.0
) -> ActionGraph:
    """The action graph of the module docstring along a path ``length`` m long."""
    path = synthetic_path(length)
    odo = {"k_r": 1e-3, "k_l": 1e-3, "wheel_base": 0.5}
    return build_action_graph(
        path,
        odo,
        _providers(length),
        1e-4 * np.eye(3),
        cmax_cm2,
        start_heading=0.0,
        goal_heading=0.0,
        prune_from=prune_from,
        turn_cost_per_rad=turn_cost_per_rad,
    )


def _graph_with_nodes(n: int, **kwargs: Any) -> ActionGraph:
    length = max(2.0, n / 17.5)
    g = synthetic_graph(length, **kwargs)
    for _ in range(4):
        got = len(g.nodes)
        if abs(got - n) <= max(2, 0.01 * n):
            break
        length *= n / got
        g = synthetic_graph(length, **kwargs)
    return g


def _time(fn: Callable[[], PlanResult], repeats: int) -> tuple[float, PlanResult]:
    times, res = [], None
    for _ in range(repeats):
        t0 = time.perf_counter()
        res = fn()
        times.append(1e3 * (time.perf_counter() - t0))
    if res is None:
        raise ValueError(f"repeats must be >= 1, got {repeats}")
    return statistics.median(times), res


def bench_planning_details(
    node_counts: Sequence[int] = (100, 1000, 10000),
    repeats: int | None = None,
    methods: Sequence[str] = tuple(METHODS),
    turn_costs_upto: int = 1000,
) -> dict[str, Any]:
    """Times (ms) per method and size, with the graphs' actual node and edge counts, path lengths, each
    method's outcome (ok, cost, reason), so that the results can be compared, and under ``labels_kept`` the
    labels (table entries for ``dp``) kept per node by the methods that report them (``total``, ``max``,
    ``mean`` over the nodes that kept any, ``nodes``; for ``pareto`` its exact pass, and its seed's last pass
    under ``pareto_seed``).

    ``repeats`` (median of that many runs) defaults to 3 below 5 000 nodes and 1 above. For sizes up to
    ``turn_costs_upto`` the same path is also planned with the scenario's turn cost (0.5 s/rad of extra
    turning for a landmark), which makes the costs non-integer: ``pareto`` and ``fpas`` (eps 0.1, the costs
    then really scaled) run on it, under ``turn_costs``.
    """
    out: dict[str, Any] = {
        "ms": {m: {} for m in methods},
        "graphs": {},
        "results": {m: {} for m in methods},
        "turn_costs": {},
        "labels_kept": {m: {} for m in methods},
    }
    warm = _graph_with_nodes(min(node_counts))
    for m in methods:
        METHODS[m](warm)
    for n in node_counts:
        reps = repeats if repeats is not None else (3 if n < 5000 else 1)
        g = _graph_with_nodes(n)
        key = str(n)
        out["graphs"][key] = {"nodes": len(g.nodes), "edges": len(g.edge_arrays), "path_m": float(g.node(g.goal).s_m)}
        for m in methods:
            ms, res = _time(functools.partial(METHODS[m], g), reps)
            out["ms"][m][key] = ms
            out["results"][m][key] = {"ok": res.ok, "cost_s": res.cost_s, "reason": res.reason}
            for stat, name in (("labels_kept", m), ("seed_labels_kept", f"{m}_seed")):
                if stat in res.stats:
                    out["labels_kept"].setdefault(name, {})[key] = res.stats[stat]
        if n <= turn_costs_upto:
            gt = _graph_with_nodes(n, turn_cost_per_rad=0.5)
            row = {}
            for name, fn in (("pareto", lambda gt=gt: pareto(gt)), ("fpas", lambda gt=gt: fpas(gt, 0.1))):
                ms, res = _time(fn, reps)
                row[name] = {"ms": ms, "ok": res.ok, "cost_s": res.cost_s}
            out["turn_costs"][key] = row
    return out


def bench_planning(
    node_counts: Sequence[int] = (100, 1000, 10000), repeats: int | None = None
) -> dict[str, dict[str, float]]:
    """``{method: {str(n): ms}}`` for ``pareto``, ``dp``, ``fpas`` and ``conservative`` (module docstring)."""
    return bench_planning_details(node_counts, repeats, turn_costs_upto=0)["ms"]
