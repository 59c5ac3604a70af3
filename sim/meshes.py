"""Mesh files for the PyBullet world: the textured unit quad and extruded obstacle prisms.

TinyRenderer maps textures per triangle only on meshes with UVs (a box primitive shows about one texel
per face, docs/pybullet-notes.md), so landmarks, calibration patterns and the floor are quads, and a
polygonal obstacle is written as an OBJ prism.
"""

from __future__ import annotations

from importlib.resources import files
from pathlib import Path

import numpy as np


def quad_obj_path() -> Path:
    """The unit quad (local x-y plane, normal +z, UV (0, 0) at local (-0.5, -0.5)).

    A texture image maps upright and unmirrored when the quad is seen from +z with local y up.
    """
    return Path(str(files("vispos.assets") / "meshes" / "quad.obj"))


def _cross(a: np.ndarray, b: np.ndarray) -> float:
    """z component of the cross product of two 2-D vectors."""
    return float(a[0] * b[1] - a[1] * b[0])


def _is_ear(poly: np.ndarray, i: int, j: int, k: int, alive: list[int]) -> bool:
    a, b, c = poly[i], poly[j], poly[k]
    if _cross(b - a, c - b) <= 1e-12:
        return False
    for m in alive:
        if m in (i, j, k):
            continue
        p = poly[m]
        if _cross(b - a, p - a) >= 0 and _cross(c - b, p - b) >= 0 and _cross(a - c, p - c) >= 0:
            return False
    return True


def triangulate(polygon: np.ndarray) -> list[tuple[int, int, int]]:
    """Ear-clipping triangulation of a simple counter-clockwise polygon (vertex indices)."""
    poly = np.asarray(polygon, dtype=float)
    alive = list(range(len(poly)))
    triangles: list[tuple[int, int, int]] = []
    while len(alive) > 3:
        for n in range(len(alive)):
            i, j, k = alive[n - 1], alive[n], alive[(n + 1) % len(alive)]
            if _is_ear(poly, i, j, k, alive):
                triangles.append((i, j, k))
                alive.pop(n)
                break
        else:
            raise ValueError("polygon is not simple or not counter-clockwise: no ear found")
    triangles.append((alive[0], alive[1], alive[2]))
    return triangles


def write_prism_obj(polygon: np.ndarray, height: float, path: Path) -> Path:
    """Write an OBJ prism over a CCW ``polygon`` (n, 2) from z = 0 to ``height``, in world coordinates."""
    poly = np.asarray(polygon, dtype=float)
    n = len(poly)
    lines = [f"v {x:.6f} {y:.6f} 0.0" for x, y in poly] + [f"v {x:.6f} {y:.6f} {height:.6f}" for x, y in poly]
    lines.append("vt 0.5 0.5")
    normals = ["vn 0 0 1", "vn 0 0 -1"]
    faces = []
    for a, b, c in triangulate(poly):
        faces.append(f"f {a + n + 1}/1/1 {b + n + 1}/1/1 {c + n + 1}/1/1")
        faces.append(f"f {a + 1}/1/2 {c + 1}/1/2 {b + 1}/1/2")
    for i in range(n):
        j = (i + 1) % n
        dx, dy = poly[j] - poly[i]
        length = float(np.hypot(dx, dy))
        normals.append(f"vn {dy / length:.6f} {-dx / length:.6f} 0")
        k = len(normals)
        faces.append(f"f {i + 1}/1/{k} {j + 1}/1/{k} {j + n + 1}/1/{k}")
        faces.append(f"f {i + 1}/1/{k} {j + n + 1}/1/{k} {i + n + 1}/1/{k}")
    path.write_text("\n".join(lines + normals + faces) + "\n")
    return path
