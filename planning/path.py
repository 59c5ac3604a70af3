"""Geometric path by a generalized Voronoi diagram (paper 5.1; Takahashi and Schilling 1989).

The robot is a disc of radius ``radius`` that turns on the spot. Its free space is the room rectangle
``[0, sx] x [0, sy]`` minus the obstacle polygons and the interior walls (each wall a rectangle: its centre
segment widened by its thickness). The path is built in four steps:

1. Points are sampled densely (every ``spacing`` m, polygon vertices included) on every boundary. Each
   room side, each interior wall and each obstacle is its own "owner".
2. ``scipy.spatial.Voronoi`` of the samples; a finite ridge is kept when its two generating samples have
   different owners (this is the generalized Voronoi diagram: ridges between samples of the same boundary
   only trace that boundary's own shape) and when the whole ridge segment lies in free space with
   clearance >= ``radius``. Clearance is computed exactly, segment to segment, against the true boundary
   edges (not the samples), so every kept ridge, and every straight connection below, is collision-free.
3. The start and the goal are joined to their ``connect`` nearest GVD vertices that they can see along a
   straight segment with clearance >= ``radius``; Dijkstra (``heapq``) on the ridge lengths gives the
   shortest path along the diagram.
4. The polyline is resampled uniformly in arc length: ``n = ceil(L / step)`` intervals of ``L / n <= step``
   metres. The robot drives the chords between consecutive samples (turn on the spot, then straight);
   their clearance is checked exactly too and reported as :attr:`Path.clearance`.

Failures raise :class:`PathError` with the reason (start or goal not in free space, too close to an
obstacle, not connected). Inputs are plain data: :class:`FreeSpace` (room size, polygons, owner names),
built from any objects shaped like ``sim.scenario`` ``Room``/``Wall``/``Obstacle`` by
:meth:`FreeSpace.from_room` (duck-typed: ``room.size``, ``room.walls[i].start/.end/.thickness/.name``,
``obstacle.polygon/.name``), so this module does not import ``sim``.
"""

from __future__ import annotations

import heapq
import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial import Voronoi

__all__ = ["FreeSpace", "Path", "PathError", "find_path", "gvd_graph", "resample", "straight_path"]


class PathError(ValueError):
    """No collision-free geometric path: the message says why."""


@dataclass(frozen=True, eq=False)
class Path:
    """A nominal path sampled uniformly along its length.

    ``points`` (n, 2) m, ``s`` (n,) arc length from the start (m, uniform spacing), ``headings`` (n,) rad:
    the bearing of the chord from sample i to i+1 (the direction the robot leaves sample i in), the last one
    repeating the bearing it arrives with. ``clearance`` is the smallest distance (m) from the driven chords
    to any boundary (``inf`` when unknown); ``polyline`` is the path before resampling.
    """

    points: NDArray[np.float64]
    s: NDArray[np.float64]
    headings: NDArray[np.float64]
    clearance: float = math.inf
    polyline: NDArray[np.float64] | None = field(default=None, repr=False)

    def __post_init__(self) -> None:
        pts = np.array(self.points, dtype=float)
        s = np.array(self.s, dtype=float)
        h = np.array(self.headings, dtype=float)
        if pts.ndim != 2 or pts.shape[1] != 2 or len(pts) < 1:
            raise ValueError(f"points must have shape (n, 2) with n >= 1, got {pts.shape}")
        if s.shape != (len(pts),) or h.shape != (len(pts),):
            raise ValueError("s and headings must have shape (n,) like points")
        if not (np.all(np.isfinite(pts)) and np.all(np.isfinite(s)) and np.all(np.isfinite(h))):
            raise ValueError("path arrays must be finite")
        if np.any(np.diff(s) < 0.0):
            raise ValueError("s must be non-decreasing")
        for name, arr in (("points", pts), ("s", s), ("headings", h)):
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)

    def __len__(self) -> int:
        return len(self.points)

    def poses(self) -> NDArray[np.float64]:
        """Nominal poses ``[x, y, heading]`` at the samples, shape (n, 3)."""
        return np.column_stack([self.points, self.headings])

    @property
    def length(self) -> float:
        """Arc length (m)."""
        return float(self.s[-1] - self.s[0])


# ---------------------------------------------------------------------------------------------- geometry


@dataclass(frozen=True, eq=False)
class FreeSpace:
    """The room rectangle ``[0, size[0]] x [0, size[1]]`` minus ``polygons`` (each (m, 2), any orientation)
    called ``names``. The four room sides are owners ``room:south``, ``room:east``, ``room:north``,
    ``room:west``."""

    size: tuple[float, float]
    polygons: tuple[NDArray[np.float64], ...] = ()
    names: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        sx, sy = (float(v) for v in self.size)
        if not (sx > 0.0 and sy > 0.0 and math.isfinite(sx) and math.isfinite(sy)):
            raise ValueError(f"room size must be positive, got {self.size}")
        polys = []
        for i, poly in enumerate(self.polygons):
            p = np.array(poly, dtype=float)
            if p.ndim != 2 or p.shape[1] != 2 or len(p) < 3 or not np.all(np.isfinite(p)):
                raise ValueError(f"polygon {i} must be a finite (m >= 3, 2) array, got shape {p.shape}")
            p.setflags(write=False)
            polys.append(p)
        names = tuple(self.names) if self.names else tuple(f"obstacle{i}" for i in range(len(polys)))
        if len(names) != len(polys):
            raise ValueError(f"{len(names)} names for {len(polys)} polygons")
        object.__setattr__(self, "size", (sx, sy))
        object.__setattr__(self, "polygons", tuple(polys))
        object.__setattr__(self, "names", names)

    @classmethod
    def from_room(cls, room: Any, obstacles: Iterable[Any] = ()) -> FreeSpace:
        """Free space of a room with interior walls and obstacles (duck-typed ``sim.scenario`` objects:
        ``room.size``, ``room.walls`` with ``start``, ``end``, ``thickness``, ``name``; obstacles with
        ``polygon`` and ``name``). A wall becomes the rectangle around its centre segment, half its thickness
        on either side (no end caps)."""
        polys: list[NDArray[np.float64]] = []
        names: list[str] = []
        for i, wall in enumerate(getattr(room, "walls", ()) or ()):
            a, b = np.asarray(wall.start, dtype=float), np.asarray(wall.end, dtype=float)
            d = b - a
            n = np.linalg.norm(d)
            if n == 0.0:
                raise ValueError(f"wall {getattr(wall, 'name', i)!r} has zero length")
            off = np.array([-d[1], d[0]]) / n * (0.5 * float(wall.thickness))
            polys.append(np.array([a - off, b - off, b + off, a + off]))
            names.append(f"wall:{getattr(wall, 'name', i)}")
        for i, ob in enumerate(obstacles):
            polys.append(np.asarray(ob.polygon, dtype=float))
            names.append(f"obstacle:{getattr(ob, 'name', i)}")
        return cls(tuple(room.size), tuple(polys), tuple(names))

    def edges(self) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.int64]]:
        """All boundary edges ``(P0 (m, 2), P1 (m, 2), owner (m,))``; owners 0-3 are the room sides
        (south, east, north, west), owner ``4 + i`` is polygon ``i``."""
        sx, sy = self.size
        corners = np.array([[0.0, 0.0], [sx, 0.0], [sx, sy], [0.0, sy]])
        p0 = [corners]
        p1 = [np.roll(corners, -1, axis=0)]
        own = [np.arange(4)]
        for i, poly in enumerate(self.polygons):
            p0.append(poly)
            p1.append(np.roll(poly, -1, axis=0))
            own.append(np.full(len(poly), 4 + i))
        return np.concatenate(p0), np.concatenate(p1), np.concatenate(own)

    def owner_names(self) -> tuple[str, ...]:
        return ("room:south", "room:east", "room:north", "room:west", *self.names)

    def inside_free(self, pts: ArrayLike) -> NDArray[np.bool_]:
        """True for points strictly inside the room and outside every polygon, shape (k,)."""
        p = np.atleast_2d(np.asarray(pts, dtype=float))
        sx, sy = self.size
        ok = (p[:, 0] > 0.0) & (p[:, 0] < sx) & (p[:, 1] > 0.0) & (p[:, 1] < sy)
        for poly in self.polygons:
            ok &= ~_in_polygon(p, poly)
        return ok

    def clearance(self, pts: ArrayLike) -> NDArray[np.float64]:
        """Exact distance (m) from each point to the nearest boundary edge; 0 outside free space."""
        p = np.atleast_2d(np.asarray(pts, dtype=float))
        P0, P1, _ = self.edges()
        d = _point_segment_distance(p[:, None, :], P0[None], P1[None]).min(axis=1)
        return np.where(self.inside_free(p), d, 0.0)

    def segment_clearance(self, a: ArrayLike, b: ArrayLike) -> NDArray[np.float64]:
        """Exact smallest distance (m) from each segment ``a[i] -> b[i]`` to the boundary edges; 0 when it
        crosses an edge or an endpoint is outside free space."""
        A = np.atleast_2d(np.asarray(a, dtype=float))
        B = np.atleast_2d(np.asarray(b, dtype=float))
        P0, P1, _ = self.edges()
        out = np.empty(len(A))
        chunk = max(1, 200_000 // max(1, len(P0)))
        for i in range(0, len(A), chunk):
            d = _segment_segment_distance(A[i : i + chunk, None], B[i : i + chunk, None], P0[None], P1[None])
            out[i : i + chunk] = d.min(axis=1)
        free = self.inside_free(A) & self.inside_free(B)
        return np.where(free, out, 0.0)

    def samples(self, spacing: float) -> tuple[NDArray[np.float64], NDArray[np.int64]]:
        """Points every <= ``spacing`` m along every boundary edge (vertices included), deduplicated, with
        their owner index (see :meth:`edges`)."""
        P0, P1, own = self.edges()
        pts, owners = [], []
        for a, b, o in zip(P0, P1, own, strict=True):
            n = max(1, math.ceil(np.linalg.norm(b - a) / spacing))
            t = np.arange(n)[:, None] / n
            pts.append(a + t * (b - a))
            owners.append(np.full(n, o))
        p = np.concatenate(pts)
        o = np.concatenate(owners)
        _, keep = np.unique(np.round(p, 9), axis=0, return_index=True)
        keep = np.sort(keep)
        return p[keep], o[keep]


def _in_polygon(p: NDArray[np.float64], poly: NDArray[np.float64]) -> NDArray[np.bool_]:
    """Even-odd ray casting; points on the boundary may go either way (they have zero clearance anyway)."""
    x, y = p[:, 0:1], p[:, 1:2]
    x0, y0 = poly[None, :, 0], poly[None, :, 1]
    x1, y1 = np.roll(poly, -1, axis=0)[None, :, 0], np.roll(poly, -1, axis=0)[None, :, 1]
    crosses = (y0 > y) != (y1 > y)
    with np.errstate(divide="ignore", invalid="ignore"):
        xi = x0 + (y - y0) * (x1 - x0) / (y1 - y0)
    return (np.count_nonzero(crosses & (x < xi), axis=1) % 2) == 1


def _point_segment_distance(p, a, b):
    ab = b - a
    L2 = np.sum(ab * ab, axis=-1)
    t = np.where(L2 > 0.0, np.sum((p - a) * ab, axis=-1) / np.where(L2 > 0.0, L2, 1.0), 0.0)
    t = np.clip(t, 0.0, 1.0)
    q = a + t[..., None] * ab
    return np.linalg.norm(p - q, axis=-1)


def _cross(o, a, b):
    return (a[..., 0] - o[..., 0]) * (b[..., 1] - o[..., 1]) - (a[..., 1] - o[..., 1]) * (b[..., 0] - o[..., 0])


def _segment_segment_distance(a, b, c, d):
    """Exact distance between segments a-b and c-d (broadcast), 0 when they cross."""
    d1 = np.minimum(_point_segment_distance(a, c, d), _point_segment_distance(b, c, d))
    d2 = np.minimum(_point_segment_distance(c, a, b), _point_segment_distance(d, a, b))
    dist = np.minimum(d1, d2)
    o1, o2 = _cross(a, b, c), _cross(a, b, d)
    o3, o4 = _cross(c, d, a), _cross(c, d, b)
    crossing = (o1 * o2 < 0.0) & (o3 * o4 < 0.0)
    return np.where(crossing, 0.0, dist)


# ---------------------------------------------------------------------------------------------- GVD


@dataclass(frozen=True, eq=False)
class GvdGraph:
    """Kept GVD ridges: ``vertices`` (k, 2) and undirected ``edges`` (m, 2) of vertex indices."""

    vertices: NDArray[np.float64]
    edges: NDArray[np.int64]


def gvd_graph(space: FreeSpace, radius: float, spacing: float = 0.05) -> GvdGraph:
    """The generalized Voronoi diagram of ``space`` restricted to clearance >= ``radius`` (module steps 1-2)."""
    pts, owner = space.samples(spacing)
    vor = Voronoi(pts)
    rp = np.asarray(vor.ridge_points)
    rv = np.array([v if len(v) == 2 else (-1, -1) for v in vor.ridge_vertices], dtype=np.int64)
    keep = (rv[:, 0] >= 0) & (rv[:, 1] >= 0) & (owner[rp[:, 0]] != owner[rp[:, 1]])
    rv = rv[keep]
    V = np.asarray(vor.vertices)
    used = np.unique(rv)
    vclear = np.zeros(len(V))
    vclear[used] = space.clearance(V[used])
    rv = rv[(vclear[rv[:, 0]] >= radius) & (vclear[rv[:, 1]] >= radius)]
    if len(rv):
        rv = rv[space.segment_clearance(V[rv[:, 0]], V[rv[:, 1]]) >= radius]
    used, inv = np.unique(rv, return_inverse=True)
    return GvdGraph(V[used], inv.reshape(-1, 2).astype(np.int64))


def _dijkstra(n: int, adj: list[list[tuple[int, float]]], src: int, dst: int) -> list[int] | None:
    dist = [math.inf] * n
    prev = [-1] * n
    dist[src] = 0.0
    heap = [(0.0, src)]
    while heap:
        d, u = heapq.heappop(heap)
        if d > dist[u]:
            continue
        if u == dst:
            break
        for v, w in adj[u]:
            nd = d + w
            if nd < dist[v]:
                dist[v], prev[v] = nd, u
                heapq.heappush(heap, (nd, v))
    if not math.isfinite(dist[dst]):
        return None
    out = [dst]
    while out[-1] != src:
        out.append(prev[out[-1]])
    return out[::-1]


def _check_endpoint(space: FreeSpace, p: NDArray[np.float64], what: str, radius: float) -> None:
    c = float(space.clearance(p[None])[0])
    if not space.inside_free(p[None])[0]:
        raise PathError(
            f"{what} ({p[0]:.3f}, {p[1]:.3f}) is not in free space (outside the room or inside an obstacle)"
        )
    if c < radius:
        raise PathError(f"{what} ({p[0]:.3f}, {p[1]:.3f}) has clearance {c:.3f} m < robot radius {radius:.3f} m")


def resample(polyline: ArrayLike, step: float) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Points every ``L / ceil(L / step)`` m of arc length along ``polyline`` (both ends included), and
    their arc lengths."""
    P = np.asarray(polyline, dtype=float)
    seg = np.linalg.norm(np.diff(P, axis=0), axis=1)
    P = np.vstack([P[:1], P[1:][seg > 0.0]])
    seg = seg[seg > 0.0]
    cum = np.concatenate([[0.0], np.cumsum(seg)])
    L = float(cum[-1])
    if L == 0.0:
        return P[:1].copy(), np.zeros(1)
    n = max(1, math.ceil(L / step - 1e-9))
    s = np.linspace(0.0, L, n + 1)
    x = np.interp(s, cum, P[:, 0])
    y = np.interp(s, cum, P[:, 1])
    return np.column_stack([x, y]), s


def _headings(points: NDArray[np.float64], end_heading: float | None = None) -> NDArray[np.float64]:
    if len(points) == 1:
        return np.array([0.0 if end_heading is None else float(end_heading)])
    d = np.diff(points, axis=0)
    h = np.arctan2(d[:, 1], d[:, 0])
    return np.concatenate([h, h[-1:]])


def straight_path(start: ArrayLike, goal: ArrayLike, step: float) -> Path:
    """A straight path from ``start`` to ``goal`` (x, y), resampled every <= ``step`` m (no obstacles)."""
    pts, s = resample(np.array([np.asarray(start, float)[:2], np.asarray(goal, float)[:2]]), step)
    return Path(pts, s, _headings(pts), polyline=np.array([pts[0], pts[-1]]))


def find_path(
    space: FreeSpace,
    start: Sequence[float],
    goal: Sequence[float],
    radius: float,
    step: float = 0.1,
    spacing: float = 0.05,
    connect: int = 4,
) -> Path:
    """Shortest collision-free path from ``start`` to ``goal`` (x, y[, theta]; theta is ignored) along the
    generalized Voronoi diagram of ``space`` for a disc robot of ``radius`` m, resampled every <= ``step`` m
    (module docstring). ``spacing`` is the boundary sampling of the GVD, ``connect`` how many visible GVD
    vertices the start and the goal are joined to.

    Raises:
        PathError: when the start or goal is not in free space or too close to an obstacle, or when they are
            not connected through free space with clearance >= ``radius``.
    """
    radius, step, spacing = float(radius), float(step), float(spacing)
    if not (radius >= 0.0 and step > 0.0 and spacing > 0.0):
        raise ValueError(f"need radius >= 0, step > 0 and spacing > 0, got {radius}, {step}, {spacing}")
    S = np.asarray(start, dtype=float)[:2]
    G = np.asarray(goal, dtype=float)[:2]
    _check_endpoint(space, S, "start", radius)
    _check_endpoint(space, G, "goal", radius)
    gvd = gvd_graph(space, radius, spacing)
    V = gvd.vertices
    n = len(V)
    adj: list[list[tuple[int, float]]] = [[] for _ in range(n + 2)]
    if len(gvd.edges):
        w = np.linalg.norm(V[gvd.edges[:, 0]] - V[gvd.edges[:, 1]], axis=1)
        for (a, b), wi in zip(gvd.edges.tolist(), w.tolist(), strict=True):
            adj[a].append((b, wi))
            adj[b].append((a, wi))
    s_id, g_id = n, n + 1
    for pid, P, what in ((s_id, S, "start"), (g_id, G, "goal")):
        if n == 0:
            break
        d = np.linalg.norm(V - P, axis=1)
        order = np.argsort(d)
        found = 0
        for lo in range(0, n, 256):
            cand = order[lo : lo + 256]
            ok = space.segment_clearance(np.repeat(P[None], len(cand), 0), V[cand]) >= radius
            for c in cand[ok]:
                adj[pid].append((int(c), float(d[c])))
                adj[int(c)].append((pid, float(d[c])))
                found += 1
                if found >= connect:
                    break
            if found >= connect:
                break
        if found == 0:
            raise PathError(
                f"{what} ({P[0]:.3f}, {P[1]:.3f}) sees no point of the Voronoi diagram with clearance "
                f">= {radius:.3f} m: it is enclosed"
            )
    route = _dijkstra(n + 2, adj, s_id, g_id) if n else None
    if route is None:
        raise PathError(
            f"goal ({G[0]:.3f}, {G[1]:.3f}) is not reachable from start ({S[0]:.3f}, {S[1]:.3f}) "
            f"through free space with clearance >= robot radius {radius:.3f} m"
        )
    allv = np.vstack([V, S[None], G[None]])
    poly = allv[route]
    pts, s = resample(poly, step)
    clear = float(space.segment_clearance(pts[:-1], pts[1:]).min()) if len(pts) > 1 else float(space.clearance(pts)[0])
    if clear < radius:
        raise PathError(
            f"the resampled path (step {step} m) cuts a corner to clearance {clear:.4f} m < radius "
            f"{radius:.3f} m; use a smaller step"
        )
    return Path(pts, s, _headings(pts), clearance=clear, polyline=poly)
