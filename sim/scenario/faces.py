"""The faces a landmark sheet hangs on: the free wall faces (:func:`sim.scenario.walls.wall_faces`) and the free
vertical sides of the obstacles.

An obstacle's face is one side of its outline, from vertex ``i`` to ``i + 1`` of the counter-clockwise polygon (the
right axis of a sheet on it, seen from outside), facing outwards, up to the obstacle's height, named
``"<obstacle> <compass> face"``. It is kept where a point just in front of it is in the room and outside every
interior wall and every other obstacle (its outline's convex hull, exact for convex outlines): a side against a wall
or another obstacle is not free, and a side partly against one is cut there, as wall faces are cut by interior walls.

:func:`face_of` finds the face a landmark hangs on; the loader (``sim.scenario.load``) uses it to check that every
sheet, with its tolerances at 3 sigma, stays on its face, and an installation (``sim.scenario.installation``) moves
a sheet along its face's tangent (``docs/tolerances.md``). Pure geometry, no PyBullet.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence

import numpy as np
from scipy.spatial import ConvexHull

from sim.scenario.model import Obstacle, Room
from sim.scenario.walls import WallFace, compass, free_pieces, wall_faces, wall_polygon

__all__ = ["ON_FACE_M", "ON_FACE_RAD", "face_of", "nearest_face", "obstacle_faces", "sheet_faces"]

ON_FACE_M = 1e-3
"""Largest distance (m) of a landmark's centre from the plane of the face it hangs on."""
ON_FACE_RAD = math.radians(0.5)
"""Largest angle (rad) between a landmark's normal and the normal of the face it hangs on."""


def _hull(obstacle: Obstacle) -> np.ndarray:
    """The counter-clockwise convex hull (K, 2) of an obstacle's outline."""
    pts = np.asarray(obstacle.polygon, dtype=float)
    return pts[ConvexHull(pts).vertices]


@functools.lru_cache(maxsize=16)
def obstacle_faces(room: Room, obstacles: tuple[Obstacle, ...]) -> tuple[WallFace, ...]:
    """Every free side of the ``obstacles`` (module docstring), in scenario order, each outline's sides in order.
    Cached per room and obstacles (both frozen)."""
    walls = [wall_polygon(w) for w in room.walls]
    hulls = [_hull(ob) for ob in obstacles]
    faces = []
    for k, ob in enumerate(obstacles):
        others = walls + [h for j, h in enumerate(hulls) if j != k]
        pts = np.asarray(ob.polygon, dtype=float)
        for a, b in zip(pts, np.roll(pts, -1, axis=0), strict=True):
            normal = math.atan2(a[0] - b[0], b[1] - a[1])  # the outward normal of a counter-clockwise side
            for lo, hi in free_pieces(a, b, normal, room, others):
                p, q = a + lo * (b - a), a + hi * (b - a)
                faces.append(
                    WallFace(
                        name=f"{ob.name} {compass(normal)} face",
                        start=(float(p[0]), float(p[1])),
                        end=(float(q[0]), float(q[1])),
                        normal=normal,
                        height=ob.height,
                        obstacle=ob.name,
                    )
                )
    return tuple(faces)


def sheet_faces(room: Room, obstacles: Sequence[Obstacle]) -> tuple[WallFace, ...]:
    """Every face a sheet may hang on: the walls' (:func:`sim.scenario.walls.wall_faces`), then the obstacles'."""
    return wall_faces(room) + obstacle_faces(room, tuple(obstacles))


def _angle_off(a: float, b: float) -> float:
    return abs(math.remainder(a - b, 2.0 * math.pi))


def face_of(room: Room, obstacles: Sequence[Obstacle], xy: Sequence[float], normal: float) -> WallFace | None:
    """The face (:func:`sheet_faces`) a sheet centred over floor point ``xy`` and facing ``normal`` (rad) hangs on:
    within :data:`ON_FACE_M` of its plane, :data:`ON_FACE_RAD` of its normal, its centre over the face; None if
    none."""
    best = None
    for face in sheet_faces(room, obstacles):
        off = abs(face.offset(xy))
        if (
            off <= ON_FACE_M
            and _angle_off(face.normal, normal) <= ON_FACE_RAD
            and -ON_FACE_M <= face.along(xy) <= face.length + ON_FACE_M
            and (best is None or off < best[0])
        ):
            best = (off, face)
    return None if best is None else best[1]


def nearest_face(
    room: Room, obstacles: Sequence[Obstacle], xy: Sequence[float], normal: float
) -> tuple[WallFace, float] | None:
    """The face facing ``normal`` (within :data:`ON_FACE_RAD`) nearest to floor point ``xy``, with the distance
    (m) from the point to it; None when no face faces that way (for error messages)."""
    best = None
    p = np.asarray(xy[:2], dtype=float)
    for face in sheet_faces(room, obstacles):
        if _angle_off(face.normal, normal) > ON_FACE_RAD:
            continue
        t = min(max(face.along(p), 0.0), face.length)
        dist = float(np.hypot(*(p - face.start - t * face.tangent)))
        if best is None or dist < best[1]:
            best = (face, dist)
    return best
