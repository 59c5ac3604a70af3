"""Plane geometry of a scenario's floor plan, in plain Python and NumPy: segments, simple polygons, points in
polygons, overlapping polygons and rectangular robot footprints. The scenario loader checks a room with it
(:mod:`sim.scenario.load`); :mod:`sim.placement` places robots with it."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

__all__ = [
    "counter_clockwise",
    "cross",
    "footprint_corners",
    "on_segment",
    "point_in_polygon",
    "polygon_problem",
    "polygons_overlap",
    "segments_intersect",
    "signed_area",
]


def cross(o: Sequence[float], a: Sequence[float], b: Sequence[float]) -> float:
    """The z component of (a - o) x (b - o): > 0 when o, a, b turn counter-clockwise."""
    return (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])


def on_segment(p: Sequence[float], a: Sequence[float], b: Sequence[float]) -> bool:
    """Whether p lies on the closed segment a-b."""
    return (
        cross(a, b, p) == 0.0
        and min(a[0], b[0]) <= p[0] <= max(a[0], b[0])
        and min(a[1], b[1]) <= p[1] <= max(a[1], b[1])
    )


def segments_intersect(a: Sequence[float], b: Sequence[float], c: Sequence[float], d: Sequence[float]) -> bool:
    """Whether closed segments a-b and c-d share a point (touching counts)."""
    d1, d2, d3, d4 = cross(c, d, a), cross(c, d, b), cross(a, b, c), cross(a, b, d)
    if ((d1 > 0) != (d2 > 0) and d1 != 0 and d2 != 0) and ((d3 > 0) != (d4 > 0) and d3 != 0 and d4 != 0):
        return True
    return on_segment(a, c, d) or on_segment(b, c, d) or on_segment(c, a, b) or on_segment(d, a, b)


def signed_area(pts: Sequence[Sequence[float]]) -> float:
    """Shoelace area of a polygon: > 0 for counter-clockwise vertices."""
    n = len(pts)
    return 0.5 * sum(pts[i][0] * pts[(i + 1) % n][1] - pts[(i + 1) % n][0] * pts[i][1] for i in range(n))


def polygon_problem(pts: Sequence[tuple[float, float]]) -> str | None:
    """Why ``pts`` is not a simple polygon of non-zero area, or None."""
    n = len(pts)
    for i in range(n):
        if pts[i] == pts[(i + 1) % n]:
            return f"vertices {i} and {(i + 1) % n} coincide"
    edges = [(i, (i + 1) % n) for i in range(n)]
    for e in range(n):
        for f in range(e + 1, n):
            (a, b), (c, d) = edges[e], edges[f]
            if b == c or d == a:  # adjacent edges share one vertex: they must not fold back on each other
                u, w = (a, d) if b == c else (b, c)  # the two non-shared vertices
                if on_segment(pts[w], pts[a], pts[b]) or on_segment(pts[u], pts[c], pts[d]):
                    return f"is not simple: edges {a}-{b} and {c}-{d} overlap"
            elif segments_intersect(pts[a], pts[b], pts[c], pts[d]):
                return f"is not simple: edges {a}-{b} and {c}-{d} intersect"
    if abs(signed_area(pts)) < 1e-12:
        return "has zero area"
    return None


def point_in_polygon(p: Sequence[float], poly: Sequence[Sequence[float]]) -> bool:
    """Whether ``p`` lies strictly inside the simple polygon ``poly`` (ray casting)."""
    inside = False
    n = len(poly)
    for i in range(n):
        (x0, y0), (x1, y1) = poly[i], poly[(i + 1) % n]
        if (y0 > p[1]) != (y1 > p[1]) and p[0] < x0 + (p[1] - y0) * (x1 - x0) / (y1 - y0):
            inside = not inside
    return inside


def polygons_overlap(a: Sequence[Sequence[float]], b: Sequence[Sequence[float]]) -> bool:
    """Whether two simple polygons share a point (an edge crossing, or one inside the other)."""
    n, m = len(a), len(b)
    if any(segments_intersect(a[i], a[(i + 1) % n], b[j], b[(j + 1) % m]) for i in range(n) for j in range(m)):
        return True
    return point_in_polygon(a[0], b) or point_in_polygon(b[0], a)


def footprint_corners(size: Sequence[float], pose: Sequence[float], grow: float = 0.0) -> np.ndarray:
    """Floor corners (4, 2) of a rectangular footprint ``size`` (length, width) at ``pose`` [x, y, theta], grown by
    ``grow`` (m) on every side: front-left, front-right, rear-right, rear-left of the robot frame (x forward)."""
    local = np.array([[1, 1], [1, -1], [-1, -1], [-1, 1]]) * (np.array([size[0], size[1]], dtype=float) / 2.0 + grow)
    c, s = math.cos(pose[2]), math.sin(pose[2])
    return local @ np.array([[c, s], [-s, c]]) + np.array([pose[0], pose[1]], dtype=float)


def counter_clockwise(pts: list[tuple[float, float]]) -> tuple[tuple[float, float], ...]:
    """The polygon in counter-clockwise order (clockwise input reversed, first vertex kept)."""
    if signed_area(pts) < 0.0:
        pts = [pts[0], *pts[:0:-1]]
    return tuple(pts)
