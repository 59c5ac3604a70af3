"""Floor calibration patterns for the overhead cameras: black discs on a white sheet, as meshes.

A pattern is a set of flat black discs (``DotPattern.centres`` (n, 3) world, ``diameters`` (n,) m) lying
on a white sheet a few millimetres above the floor. The discs are polygons in ONE mesh rather than a
dotted texture: TinyRenderer samples textures nearest-texel without mipmaps, so a texture fine enough
for metres of floor would not load, while a mesh edge is exact (tests/test_fisheye_render.py). The
sheet hides the tiled floor texture (its grout lines would bias centroids of nearby dots).

Two layouts:

* :func:`grid_layout`: a square grid (pitch, diameter), the classic floor pattern;
* :func:`ring_layout`: rings of discs around a camera's NOMINAL nadir, designed for a fish-eye view
  of the floor. A floor disc's image shrinks radially as cos^2(theta) (oblique view) times the lens's
  compression, so a uniform grid fades out at ~60 deg off axis; the rings are equally spaced in the
  angle off the (nominal) axis, the disc diameter is a fixed fraction (``fill``) of the local ring
  spacing on the floor, and the discs along a ring are spaced so that their images do not touch. Then
  every disc's image is >= ~2 px across radially out to 72 deg, and the pattern covers the image
  out to the room's walls. The layout uses only what a real engineer knows: where the camera hangs
  (nominal position, height) and the datasheet focal length (for the target spacing in pixels).

:meth:`DotPattern.placed` adds the pattern to a PyBullet client (a context manager that removes it
again); :func:`write_dots_obj` writes the disc mesh. The ground truth is the disc centres (the
pattern's own data): what a surveyed pattern gives.
"""

from __future__ import annotations

import contextlib
import itertools
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from sim.bullet import pybullet as p
from sim.meshes import quad_obj_path

DOT_SEGMENTS = 32
SHEET_HEIGHT = 0.002  # the white sheet lies this far above the floor (no z-fighting with the floor)
DOT_LIFT = 0.002  # the discs lie this far above the sheet
SHEET_RGBA = [1.0, 1.0, 1.0, 1.0]
DOT_RGBA = [0.0, 0.0, 0.0, 1.0]
_MESH_IDS = itertools.count()

__all__ = [
    "DOT_SEGMENTS",
    "DotPattern",
    "PlacedPattern",
    "camera_ring_pattern",
    "dot_outline",
    "grid_layout",
    "keep_clear",
    "ring_layout",
    "write_dots_obj",
]


def dot_outline(diameter: float, segments: int = DOT_SEGMENTS) -> np.ndarray:
    """Vertices (segments, 2) of a disc polygon of ``diameter`` around its centre (CCW, first on +x)."""
    ang = np.arange(segments) * 2 * np.pi / segments
    return np.column_stack([np.cos(ang), np.sin(ang)]) * diameter / 2


def write_dots_obj(
    centres: np.ndarray, diameters: np.ndarray | float, path: Path, segments: int = DOT_SEGMENTS
) -> Path:
    """Write flat, double-sided disc polygons (a fan of ``segments`` triangles each, both windings)
    at ``centres`` (n, 3) with ``diameters`` (n,) or one diameter, as one OBJ file."""
    centres = np.asarray(centres, dtype=float)
    diam = np.broadcast_to(np.asarray(diameters, dtype=float), (len(centres),))
    unit = dot_outline(2.0, segments)
    lines, faces = [], []
    for k, ((x, y, z), d) in enumerate(zip(centres, diam, strict=True)):
        ring = unit * (d / 2)
        base = k * (segments + 1) + 1
        lines.append(f"v {x:.6f} {y:.6f} {z:.6f}")
        lines += [f"v {x + a:.6f} {y + b:.6f} {z:.6f}" for a, b in ring]
        for s in range(segments):
            i, j = base + 1 + s, base + 1 + (s + 1) % segments
            faces += [f"f {base}/1/1 {i}/1/1 {j}/1/1", f"f {base}/1/2 {j}/1/2 {i}/1/2"]
    path.write_text("\n".join([*lines, "vt 0 0", "vn 0 0 1", "vn 0 0 -1", *faces]) + "\n")
    return path


# ------------------------------------------------------------------------------------------ layouts
def grid_layout(
    center: Sequence[float], pitch: float, half_extent: float, offset: Sequence[float] = (0.0, 0.0)
) -> np.ndarray:
    """Floor points (n, 2) of a square grid of ``pitch`` m around ``center`` (x, y), from
    -``half_extent`` to +``half_extent`` in both axes, shifted by ``offset`` (the grid phase)."""
    g = np.arange(-half_extent, half_extent + 1e-9, pitch)
    X, Y = np.meshgrid(g + offset[0], g + offset[1])
    return np.column_stack([X.ravel(), Y.ravel()]) + np.asarray(center, dtype=float)[:2]


def ring_layout(
    nadir: Sequence[float],
    depth: float,
    focal_px: float,
    *,
    max_angle_deg: float = 74.0,
    ring_step_px: float = 7.0,
    spacing_px: float = 11.0,
    fill: float = 0.42,
    max_diameter: float = 0.6,
    gap: float = 1.7,
    phase: float = 0.37,
) -> tuple[np.ndarray, np.ndarray]:
    """Disc centres (n, 2) and diameters (n,) on rings around the floor point ``nadir`` (x, y) below
    a downward camera ``depth`` m above the pattern, for a lens of about ``focal_px`` px per rad
    (datasheet focal length / pixel pitch; an equidistant guess r = f theta is enough here).

    Ring k lies at the angle theta_k = k * ring_step_px / focal_px off the axis (floor radius
    depth tan theta_k); its discs have the diameter ``fill`` x the floor distance between rings
    k -+ 1/2 (capped at ``max_diameter``); along a ring they are spaced by at least ``spacing_px``
    in the image and by ``gap`` x their own diameter on the floor (their images are wider
    tangentially than radially off axis). Each ring starts at angle k * ``phase`` rad, so no radial
    line of discs lines up with the image axes. One disc sits on the nadir.
    """
    step = ring_step_px / focal_px
    n_rings = int(np.floor(np.radians(max_angle_deg) / step))
    pts, diam = [np.zeros((1, 2))], [fill * depth * 2 * np.tan(step / 2)]
    for k in range(1, n_rings + 1):
        theta = k * step
        rho = depth * np.tan(theta)
        d = min(fill * depth * (np.tan(theta + step / 2) - np.tan(theta - step / 2)), max_diameter)
        dphi = max(spacing_px / (focal_px * theta), gap * d / rho)
        n = int(np.floor(2 * np.pi / dphi))
        if n < 1:
            continue
        phi = k * phase + np.arange(n) * 2 * np.pi / n
        pts.append(rho * np.column_stack([np.cos(phi), np.sin(phi)]))
        diam.append(np.full(n, d))
    xy = np.concatenate(pts) + np.asarray(nadir, dtype=float)[:2]
    return xy, np.concatenate([np.atleast_1d(d) for d in diam])


def keep_clear(
    xy: np.ndarray,
    diameters: np.ndarray,
    bounds: tuple[float, float, float, float],
    polygons: Sequence[np.ndarray] = (),
    margin: float = 0.05,
) -> np.ndarray:
    """Mask (n,) of discs that lie wholly inside ``bounds`` (x0, y0, x1, y1) and at least ``margin``
    m away from every polygon (e.g. obstacle footprints: nobody lays a sheet under a cabinet)."""
    xy = np.asarray(xy, dtype=float)
    r = np.asarray(diameters, dtype=float) / 2 + margin
    x0, y0, x1, y1 = bounds
    ok = (xy[:, 0] - r > x0) & (xy[:, 0] + r < x1) & (xy[:, 1] - r > y0) & (xy[:, 1] + r < y1)
    for poly in polygons:
        ok &= _polygon_distance(xy, np.asarray(poly, dtype=float)) > r
    return ok


def _polygon_distance(xy: np.ndarray, poly: np.ndarray) -> np.ndarray:
    """Signed-free distance of points to a simple polygon: 0 inside, else the distance to its boundary."""
    a, b = poly, np.roll(poly, -1, axis=0)
    ab = b - a
    t = np.clip(np.einsum("nkd,kd->nk", xy[:, None, :] - a[None], ab) / np.einsum("kd,kd->k", ab, ab), 0, 1)
    closest = a[None] + t[..., None] * ab[None]
    dist = np.linalg.norm(xy[:, None, :] - closest, axis=2).min(axis=1)
    # even-odd rule for inside
    yi, yj = a[:, 1][None], b[:, 1][None]
    xi, xj = a[:, 0][None], b[:, 0][None]
    px, py = xy[:, 0:1], xy[:, 1:2]
    with np.errstate(divide="ignore", invalid="ignore"):
        cross = ((yi > py) != (yj > py)) & (px < (xj - xi) * (py - yi) / (yj - yi) + xi)
    inside = np.count_nonzero(cross, axis=1) % 2 == 1
    return np.where(inside, 0.0, dist)


# ------------------------------------------------------------------------------------------ pattern
@dataclass(frozen=True)
class DotPattern:
    """Black discs (world centres (n, 3), diameters (n,) m) on an optional white sheet
    ``sheet`` = (x0, y0, x1, y1) at ``sheet_height`` above the floor."""

    centres: np.ndarray
    diameters: np.ndarray
    sheet: tuple[float, float, float, float] | None = None
    sheet_height: float = SHEET_HEIGHT
    segments: int = DOT_SEGMENTS

    def __post_init__(self) -> None:
        c = np.asarray(self.centres, dtype=float)
        if c.ndim != 2 or c.shape[1] != 3:
            raise ValueError(f"pattern centres must have shape (n, 3), got {c.shape}")
        d = np.broadcast_to(np.asarray(self.diameters, dtype=float), (len(c),)).copy()
        if np.any(d <= 0):
            raise ValueError("pattern disc diameters must be > 0")
        object.__setattr__(self, "centres", c)
        object.__setattr__(self, "diameters", d)

    @property
    def height(self) -> float:
        """Height of the disc plane above the floor (m), if all discs lie in one plane."""
        return float(self.centres[0, 2]) if len(self.centres) else 0.0

    def outlines(self, samples_per_edge: int = 1) -> np.ndarray:
        """World outlines (n, segments * samples_per_edge, 3) of the discs (the mesh polygons)."""
        ring = dot_outline(2.0, self.segments)
        s = np.linspace(0.0, 1.0, samples_per_edge, endpoint=False)[None, :, None]
        boundary = (ring[:, None, :] * (1 - s) + np.roll(ring, -1, axis=0)[:, None, :] * s).reshape(-1, 2)
        xy = self.centres[:, None, :2] + boundary[None] * (self.diameters[:, None, None] / 2)
        z = np.broadcast_to(self.centres[:, None, 2:3], (*xy.shape[:2], 1))
        return np.concatenate([xy, z], axis=2)

    def add(self, client: int, folder: Path, name: str = "pattern") -> PlacedPattern:
        """Add the sheet and the discs to a PyBullet ``client`` (mesh written into ``folder``)."""
        bodies = []
        if self.sheet is not None:
            x0, y0, x1, y1 = self.sheet
            vis = p.createVisualShape(
                p.GEOM_MESH,
                fileName=str(quad_obj_path()),
                meshScale=[x1 - x0, y1 - y0, 1.0],
                rgbaColor=SHEET_RGBA,
                physicsClientId=client,
            )
            bodies.append(
                p.createMultiBody(
                    baseVisualShapeIndex=vis,
                    basePosition=[(x0 + x1) / 2, (y0 + y1) / 2, self.sheet_height],
                    physicsClientId=client,
                )
            )
        if len(self.centres):
            # PyBullet caches meshes by file name for the life of the process: every mesh needs its own name
            obj = write_dots_obj(
                self.centres, self.diameters, Path(folder) / f"{name}_dots_{next(_MESH_IDS)}.obj", self.segments
            )
            vis = p.createVisualShape(p.GEOM_MESH, fileName=str(obj), rgbaColor=DOT_RGBA, physicsClientId=client)
            bodies.append(p.createMultiBody(baseVisualShapeIndex=vis, physicsClientId=client))
        return PlacedPattern(client, tuple(bodies))

    @contextlib.contextmanager
    def placed(self, client: int, folder: Path, name: str = "pattern") -> Iterator[PlacedPattern]:
        """Context manager: the pattern is in the world inside the ``with`` block, removed after."""
        placed = self.add(client, folder, name)
        try:
            yield placed
        finally:
            placed.remove()


@dataclass
class PlacedPattern:
    """The PyBullet bodies of a pattern in a client; :meth:`remove` takes them out again."""

    client: int
    bodies: tuple[int, ...]

    def remove(self) -> None:
        """Remove the pattern's bodies (idempotent)."""
        for body in self.bodies:
            p.removeBody(body, physicsClientId=self.client)
        self.bodies = ()


def camera_ring_pattern(
    room_size: tuple[float, float],
    obstacles: Sequence[np.ndarray],
    nadir: Sequence[float],
    camera_height: float,
    focal_px: float,
    *,
    plane_height: float = 0.0,
    wall_margin: float = 0.03,
    obstacle_margin: float = 0.05,
    **ring_options: float,
) -> DotPattern:
    """The ring pattern of :func:`ring_layout` for a camera at ``camera_height`` above the floor with
    its NOMINAL nadir at ``nadir``, on a white sheet over the room, keeping ``wall_margin`` from the walls
    and ``obstacle_margin`` from the obstacle footprints ``obstacles``.

    ``plane_height`` (m, default 0: on the floor) raises the sheet, e.g. to the robots' LED plane (a
    board on trestles): the walls bound how far off axis a pattern can reach, and a raised plane is seen
    at larger angles at the same floor distance -- by exactly the angles the LEDs reach there, since they
    move in that plane. Obstacles taller than the plane stick through the sheet (their footprints are
    kept clear as on the floor)."""
    if not 0.0 <= plane_height < camera_height:
        raise ValueError(f"plane_height must be in [0, camera_height), got {plane_height!r}")
    z = plane_height + SHEET_HEIGHT + DOT_LIFT
    xy, diam = ring_layout(nadir, camera_height - z, focal_px, **ring_options)
    sx, sy = room_size
    keep = keep_clear(xy, diam, (0.0, 0.0, sx, sy), obstacles, obstacle_margin)
    keep &= keep_clear(xy, diam, (wall_margin, wall_margin, sx - wall_margin, sy - wall_margin))
    xy, diam = xy[keep], diam[keep]
    inset = 0.005
    return DotPattern(
        np.column_stack([xy, np.full(len(xy), z)]),
        diam,
        (inset, inset, sx - inset, sy - inset),
        plane_height + SHEET_HEIGHT,
    )
