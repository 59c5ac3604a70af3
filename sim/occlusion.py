"""Lines of sight in a scenario's room: which LEDs of a robot an overhead camera can see past the obstacles and
interior walls (the occlusion the sensor models need, for the planner and for designing campaign poses)."""

from __future__ import annotations

import functools
from typing import Any

import numpy as np
from scipy.spatial import ConvexHull

from sim.scenario.model import Obstacle, Scenario, Wall
from sim.scenario.walls import wall_polygon

__all__ = ["led_visibility", "lines_clear"]


def led_visibility(scenario: Scenario, camera_xyz: Any, poses: np.ndarray, leds: Any) -> np.ndarray:
    """(N, 4) bool: whether the straight ray from the camera centre to each LED of a robot at ``poses``
    misses every obstacle and interior wall (:func:`lines_clear`)."""
    P = np.asarray(leds.positions(), dtype=float)
    c, s = np.cos(poses[:, 2]), np.sin(poses[:, 2])
    led = np.stack(
        [
            poses[:, None, 0] + c[:, None] * P[:, 0] - s[:, None] * P[:, 1],
            poses[:, None, 1] + s[:, None] * P[:, 0] + c[:, None] * P[:, 1],
            np.broadcast_to(P[:, 2], (len(poses), 4)),
        ],
        axis=-1,
    )  # (N, 4, 3)
    return lines_clear(scenario, camera_xyz, led)


def lines_clear(scenario: Scenario, camera_xyz: Any, points: np.ndarray) -> np.ndarray:
    """(...) bool: whether the straight segment from the camera centre down to each world point (..., 3) misses
    every obstacle and interior wall (vertical prisms over their floor outlines up to their heights; each
    outline's convex hull, exact for the convex outlines of the default scenario; Cyrus-Beck clipping). The
    points must lie below the camera."""
    pts = np.asarray(points, dtype=float)
    cam = np.asarray(camera_xyz, dtype=float)
    d = pts - cam
    shape = pts.shape[:-1]
    visible = np.ones(shape, dtype=bool)
    for hull, height in _prisms(scenario.obstacles, scenario.room.walls):
        t0, t1 = np.zeros(shape), np.ones(shape)
        for a, b in zip(hull, np.roll(hull, -1, axis=0), strict=True):
            n = np.array([b[1] - a[1], a[0] - b[0]])  # outward normal
            num = (a - cam[:2]) @ n  # inside: n.(p - a) <= 0
            den = d[..., :2] @ n
            with np.errstate(divide="ignore", invalid="ignore"):
                t = num / den
            t0 = np.where(den < 0, np.maximum(t0, t), t0)
            t1 = np.where(den > 0, np.minimum(t1, t), t1)
            t1 = np.where((den == 0) & (num < 0), -1.0, t1)
        z_exit = cam[2] + t1 * d[..., 2]  # z falls towards the point
        visible &= ~((t0 < t1) & (z_exit < float(height)))
    return visible


@functools.lru_cache(maxsize=16)
def _prisms(obstacles: tuple[Obstacle, ...], walls: tuple[Wall, ...]) -> tuple[tuple[np.ndarray, float], ...]:
    """The obstacles' and interior walls' outline hulls (counter-clockwise, read-only) and heights, computed once
    per room: the planner tests the sight lines of every aid along every path against them."""
    polys = [(np.asarray(o.polygon, dtype=float), o.height) for o in obstacles]
    polys += [(wall_polygon(w), w.height) for w in walls]
    out = []
    for poly, height in polys:
        hull = poly[ConvexHull(poly).vertices]
        hull.setflags(write=False)
        out.append((hull, float(height)))
    return tuple(out)
