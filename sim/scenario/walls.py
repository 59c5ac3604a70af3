"""Wall geometry of a room: interior walls' footprints and the vertical faces landmarks hang on.

A :class:`WallFace` is a free stretch of wall surface facing into the room: the inner faces of the four outer
walls (``south`` at y = 0, ``east`` at x = sx, ``north`` at y = sy, ``west`` at x = 0), both long sides of every
interior wall and its free ends. Where an interior wall meets a face, the face is cut there: the south wall of a
room with a partition standing on it is two faces, one each side of the partition. A face runs from ``start``
to ``end`` along the right axis of a sheet hanging on it (as seen from the room, :func:`sheet_axes`). Obstacles
do not cut faces (a sheet may hang above a desk).

:func:`face_of` finds the face a landmark hangs on; the loader (``sim.scenario.load``) uses it to check that
every sheet, with its tolerances at 3 sigma, stays on its face, and an installation (``sim.scenario.installation``)
moves a sheet along its face's tangent (``docs/tolerances.md``). Pure geometry over :class:`Room`, no PyBullet.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from sim.scenario.model import Room, Wall

__all__ = [
    "ON_FACE_M",
    "ON_FACE_RAD",
    "WallFace",
    "face_of",
    "nearest_face",
    "sheet_axes",
    "wall_faces",
    "wall_polygon",
]

ON_FACE_M = 1e-3
"""Largest distance (m) of a landmark's centre from the plane of the face it hangs on."""
ON_FACE_RAD = math.radians(0.5)
"""Largest angle (rad) between a landmark's normal and the normal of the face it hangs on."""

_FRONT = 1e-6  # the face is kept where a point this far (m) in front of it is in the room and in no wall


@dataclass(frozen=True)
class WallFace:
    """A free vertical stretch of wall facing the room: floor segment ``start`` -> ``end`` (m), ``normal`` the
    heading (rad) of its normal into the room, ``height`` (m) the top of the wall."""

    name: str
    start: tuple[float, float]
    end: tuple[float, float]
    normal: float
    height: float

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


def _compass(normal: float) -> str:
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


def _free_pieces(
    start: np.ndarray, end: np.ndarray, normal: float, room: Room, walls: Sequence[Wall]
) -> list[tuple[float, float]]:
    """Parameter intervals of the face start -> end whose front is inside the room and outside every wall."""
    front = _FRONT * sheet_axes(normal)[1]
    a, b = start + front, end + front
    sx, sy = room.size
    inside = _inside_interval(a, b, np.array([[0.0, 0.0], [sx, 0.0], [sx, sy], [0.0, sy]]))
    if inside is None:
        return []
    pieces = [inside]
    for wall in walls:
        cut = _inside_interval(a, b, wall_polygon(wall))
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
            (f"{wall.name} {_compass(left)} side", e + n, s + n, left, wall.height, others),
            (f"{wall.name} {_compass(right)} side", s - n, e - n, right, wall.height, others),
            (f"{wall.name} end", e - n, e + n, heading, wall.height, others),
            (f"{wall.name} start", s + n, s - n, heading + math.pi, wall.height, others),
        ]
    faces = []
    for name, a, b, normal, height, walls in candidates:
        normal = math.remainder(normal, 2.0 * math.pi)
        for lo, hi in _free_pieces(a, b, normal, room, walls):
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


def _angle_off(a: float, b: float) -> float:
    return abs(math.remainder(a - b, 2.0 * math.pi))


def face_of(room: Room, xy: Sequence[float], normal: float) -> WallFace | None:
    """The face a sheet centred over floor point ``xy`` and facing ``normal`` (rad) hangs on: within
    :data:`ON_FACE_M` of its plane, :data:`ON_FACE_RAD` of its normal, its centre over the face; None if none."""
    best = None
    for face in wall_faces(room):
        off = abs(face.offset(xy))
        if (
            off <= ON_FACE_M
            and _angle_off(face.normal, normal) <= ON_FACE_RAD
            and -ON_FACE_M <= face.along(xy) <= face.length + ON_FACE_M
            and (best is None or off < best[0])
        ):
            best = (off, face)
    return None if best is None else best[1]


def nearest_face(room: Room, xy: Sequence[float], normal: float) -> tuple[WallFace, float] | None:
    """The face facing ``normal`` (within :data:`ON_FACE_RAD`) nearest to floor point ``xy``, with the distance
    (m) from the point to it; None when no face faces that way (for error messages)."""
    best = None
    p = np.asarray(xy[:2], dtype=float)
    for face in wall_faces(room):
        if _angle_off(face.normal, normal) > ON_FACE_RAD:
            continue
        t = min(max(face.along(p), 0.0), face.length)
        dist = float(np.hypot(*(p - face.start - t * face.tangent)))
        if best is None or dist < best[1]:
            best = (face, dist)
    return best
