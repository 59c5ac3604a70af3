"""Wall geometry of a room: interior walls' footprints and the vertical faces landmarks hang on.

A :class:`WallFace` is a free stretch of a vertical face facing into the room. :func:`wall_faces` lists the walls'
ones: the inner faces of the four outer walls (``south`` at y = 0, ``east`` at x = sx, ``north`` at y = sy,
``west`` at x = 0), both long sides of every interior wall and its free ends. Where an interior wall meets a face,
the face is cut there: the south wall of a room with a partition standing on it is two faces, one each side of the
partition. A face runs from ``start`` to ``end`` along the right axis of a sheet hanging on it (as seen from the
room, :func:`sheet_axes`). Obstacles do not cut wall faces (a sheet may hang above a desk); :mod:`sim.scenario.faces`
adds the free sides of the obstacles. Pure geometry over :class:`Room`, no PyBullet.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from sim.scenario.model import Room, Wall

__all__ = ["WallFace", "compass", "free_pieces", "sheet_axes", "wall_faces", "wall_polygon"]

_FRONT = 1e-6  # the face is kept where a point this far (m) in front of it is in the room and in no solid


@dataclass(frozen=True)
class WallFace:
    """A free vertical stretch of a wall or an obstacle facing the room: floor segment ``start`` -> ``end`` (m),
    ``normal`` the heading (rad) of its normal into the room, ``height`` (m) its top; ``obstacle`` names the
    obstacle it is a side of (None: a wall's face)."""

    name: str
    start: tuple[float, float]
    end: tuple[float, float]
    normal: float
    height: float
    obstacle: str | None = None

    @property
    def length(self) -> float:
        """Length (m) along the floor."""
        return math.dist(self.start, self.end)

    @property
    def tangent(self) -> np.ndarray:
        """Unit floor direction start -> end (the right axis of a sheet on the face)."""
        return sheet_axes(self.normal)[0]

    def along(self, xy: Sequence[float]) -> float:
        """Distance (m) of floor point ``xy`` from ``start``, along the face."""
        return float((np.asarray(xy[:2], dtype=float) - self.start) @ self.tangent)

    def offset(self, xy: Sequence[float]) -> float:
        """Signed distance (m) of floor point ``xy`` in front of the face's plane (into the room)."""
        return float((np.asarray(xy[:2], dtype=float) - self.start) @ sheet_axes(self.normal)[1])

    def describe(self) -> str:
        """``"south wall from (8.56, 0) to (12, 0)"``."""
        return f"{self.name} from ({self.start[0]:g}, {self.start[1]:g}) to ({self.end[0]:g}, {self.end[1]:g})"


def sheet_axes(normal: float) -> tuple[np.ndarray, np.ndarray]:
    """Floor unit vectors (right, normal) of a vertical sheet facing heading ``normal`` (rad): its right axis
    as seen by a viewer in front of it, and its normal (the floor part of ``sim.world.quad_frame``)."""
    n = np.array([math.cos(normal), math.sin(normal)])
    return np.array([-n[1], n[0]]), n


def wall_polygon(wall: Wall) -> np.ndarray:
    """Floor footprint (4, 2) of an interior wall, counter-clockwise."""
    a, b = np.asarray(wall.start, dtype=float), np.asarray(wall.end, dtype=float)
    d = (b - a) / max(float(np.hypot(*(b - a))), 1e-12)
    n = np.array([-d[1], d[0]]) * wall.thickness / 2.0
    return np.array([a - n, b - n, b + n, a + n])


def compass(normal: float) -> str:
    """The compass name (east, north, west, south) nearest to heading ``normal`` (rad)."""
    return ("east", "north", "west", "south")[round(math.degrees(normal) / 90.0) % 4]


def _inside_interval(a: np.ndarray, b: np.ndarray, poly: np.ndarray) -> tuple[float, float] | None:
    """Parameters [t0, t1] of segment a + t (b - a), t in [0, 1], inside the convex CCW polygon (Cyrus-Beck)."""
    t0, t1, d = 0.0, 1.0, b - a
    for i in range(len(poly)):
        p, q = poly[i], poly[(i + 1) % len(poly)]
        e = q - p
        num = e[0] * (a[1] - p[1]) - e[1] * (a[0] - p[0])  # >= 0: a is on the inner (left) side
        den = e[0] * d[1] - e[1] * d[0]
        if den == 0.0:
            if num < 0.0:
                return None
        elif den > 0.0:
            t0 = max(t0, -num / den)
        else:
            t1 = min(t1, -num / den)
        if t0 >= t1:
            return None
    return t0, t1


def free_pieces(
    start: np.ndarray, end: np.ndarray, normal: float, room: Room, solids: Sequence[np.ndarray]
) -> list[tuple[float, float]]:
    """Parameter intervals of the face start -> end whose front is inside the room and outside every one of the
    convex counter-clockwise floor outlines ``solids``."""
    front = _FRONT * sheet_axes(normal)[1]
    a, b = start + front, end + front
    sx, sy = room.size
    inside = _inside_interval(a, b, np.array([[0.0, 0.0], [sx, 0.0], [sx, sy], [0.0, sy]]))
    if inside is None:
        return []
    pieces = [inside]
    for solid in solids:
        cut = _inside_interval(a, b, solid)
        if cut is None:
            continue
        pieces = [
            piece
            for lo, hi in pieces
            for piece in ((lo, min(hi, cut[0])), (max(lo, cut[1]), hi))
            if piece[1] - piece[0] > 1e-12
        ]
    return pieces


@functools.lru_cache(maxsize=16)
def wall_faces(room: Room) -> tuple[WallFace, ...]:
    """Every free face of the room's walls (module docstring): outer walls first (south, east, north, west),
    then the interior walls in scenario order (the side left of start -> end, the right side, the end caps).
    Cached per room (rooms are frozen)."""
    sx, sy = room.size
    corners = [(0.0, 0.0), (sx, 0.0), (sx, sy), (0.0, sy)]
    candidates: list[tuple[str, np.ndarray, np.ndarray, float, float, tuple[Wall, ...]]] = []
    for i, name in enumerate(("south", "east", "north", "west")):
        # walking the room's outline counter-clockwise, the room is on the left: a sheet's right axis is clockwise
        a, b = np.array(corners[(i + 1) % 4]), np.array(corners[i])
        candidates.append((f"{name} wall", a, b, math.radians(90.0 * (i + 1)), room.height, room.walls))
    for wall in room.walls:
        s, e = np.asarray(wall.start, dtype=float), np.asarray(wall.end, dtype=float)
        d = (e - s) / math.dist(s, e)
        n = np.array([-d[1], d[0]]) * wall.thickness / 2.0
        heading = math.atan2(d[1], d[0])
        others = tuple(w for w in room.walls if w is not wall)
        left, right = heading + math.pi / 2.0, heading - math.pi / 2.0
        candidates += [
            (f"{wall.name} {compass(left)} side", e + n, s + n, left, wall.height, others),
            (f"{wall.name} {compass(right)} side", s - n, e - n, right, wall.height, others),
            (f"{wall.name} end", e - n, e + n, heading, wall.height, others),
            (f"{wall.name} start", s + n, s - n, heading + math.pi, wall.height, others),
        ]
    faces = []
    for name, a, b, normal, height, walls in candidates:
        normal = math.remainder(normal, 2.0 * math.pi)
        for lo, hi in free_pieces(a, b, normal, room, [wall_polygon(w) for w in walls]):
            p, q = a + lo * (b - a), a + hi * (b - a)
            faces.append(
                WallFace(
                    name=name,
                    start=(float(p[0]), float(p[1])),
                    end=(float(q[0]), float(q[1])),
                    normal=normal,
                    height=height,
                )
            )
    return tuple(faces)
