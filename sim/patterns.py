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
from sim.occlusion import lines_clear
from sim.scenario.model import Scenario
from sim.scenario.walls import sheet_axes, wall_faces
from vision.overhead.calibrate import disc_axes

DOT_SEGMENTS = 32
SHEET_HEIGHT = 0.002  # the white sheet lies this far above the floor (no z-fighting with the floor)
DOT_LIFT = 0.002  # the discs lie this far above the sheet
SHEET_RGBA = [1.0, 1.0, 1.0, 1.0]
DOT_RGBA = [0.0, 0.0, 0.0, 1.0]
WALL_DOT_STANDOFF = 0.001  # discs painted on a wall lie this far in front of it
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
    "wall_ring_layout",
    "write_dots_obj",
]


def dot_outline(diameter: float, segments: int = DOT_SEGMENTS) -> np.ndarray:
    """Vertices (segments, 2) of a disc polygon of ``diameter`` around its centre (CCW, first on +x)."""
    ang = np.arange(segments) * 2 * np.pi / segments
    return np.column_stack([np.cos(ang), np.sin(ang)]) * diameter / 2


def write_dots_obj(
    centres: np.ndarray, diameters: np.ndarray | float, normals: np.ndarray, path: Path, segments: int = DOT_SEGMENTS
) -> Path:
    """Write flat, double-sided disc polygons (a fan of ``segments`` triangles each, both windings)
    at ``centres`` (n, 3) with ``diameters`` (n,) or one diameter, facing the unit ``normals`` (n, 3), as one
    OBJ file."""
    centres = np.asarray(centres, dtype=float)
    diam = np.broadcast_to(np.asarray(diameters, dtype=float), (len(centres),))
    normals = np.asarray(normals, dtype=float)
    e1, e2 = disc_axes(normals)
    unit = dot_outline(2.0, segments)
    lines, faces = [], []
    for k, (c, d, n) in enumerate(zip(centres, diam, normals, strict=True)):
        ring = c + (unit[:, :1] * e1[k] + unit[:, 1:] * e2[k]) * (d / 2)
        base = k * (segments + 1) + 1
        lines.append("v {:.6f} {:.6f} {:.6f}".format(*c))
        lines += ["v {:.6f} {:.6f} {:.6f}".format(*v) for v in ring]
        lines += ["vn {:.6f} {:.6f} {:.6f}".format(*n), "vn {:.6f} {:.6f} {:.6f}".format(*(-n))]
        up, down = 2 * k + 1, 2 * k + 2
        for s in range(segments):
            i, j = base + 1 + s, base + 1 + (s + 1) % segments
            faces += [f"f {base}/1/{up} {i}/1/{up} {j}/1/{up}", f"f {base}/1/{down} {j}/1/{down} {i}/1/{down}"]
    path.write_text("\n".join([*lines, "vt 0 0", *faces]) + "\n")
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


def wall_ring_layout(
    scenario: Scenario,
    nadir: Sequence[float],
    camera_height: float,
    focal_px: float,
    *,
    above: float,
    min_angle_deg: float = 55.0,
    max_angle_deg: float = 78.0,
    ring_step_px: float = 7.0,
    spacing_px: float = 11.0,
    fill: float = 0.42,
    max_diameter: float = 0.3,
    gap: float = 1.7,
    phase: float = 0.37,
    clearance: float = 0.3,
    max_height: float = np.inf,
) -> DotPattern:
    """Discs painted on the room's walls (:func:`sim.scenario.walls.wall_faces`) on the rings of
    :func:`ring_layout` from ``min_angle_deg`` to ``max_angle_deg`` off the NOMINAL axis of a downward camera
    ``camera_height`` m above the floor point ``nadir``: where a ring's ray meets the first wall, above the height
    ``above`` (a sheet's plane).

    Far off axis a wall is the better target: a ray 70 deg off the vertical meets the floor at 70 deg from
    its normal but a wall facing the camera at 20 deg, so a disc there is seen nearly face-on and ~2.5 times
    larger radially than on the floor; and the walls reach the angles a floor pattern cannot (a robot's
    LEDs beside a wall are seen farther off axis than the floor where the wall stands). A disc's diameter is
    ``fill`` x the wall height between rings k -+ 1/2 (capped at ``max_diameter``); along a ring the discs are
    spaced by ``spacing_px`` in the image and ``gap`` x their diameter on the wall, each ring starting at
    angle k * ``phase``. Around every disc ``clearance`` m of plain wall is kept -- from the face's ends, its
    top, the sheet's plane, the landmarks -- and that neighbourhood must be in view of the camera past every
    obstacle and interior wall (:func:`sim.occlusion.lines_clear`), since the dot detector takes each dot's
    background from a ring of pixels around it."""
    faces = wall_faces(scenario.room)
    cam = np.array([float(nadir[0]), float(nadir[1]), float(camera_height)])
    step = ring_step_px / focal_px
    start = np.array([f.start for f in faces])  # (F, 2)
    e = np.array([f.end for f in faces]) - start  # (F, 2) each face's run along the floor
    length = np.linalg.norm(e, axis=1)
    top = np.minimum([f.height for f in faces], camera_height)
    normals = np.array([[*sheet_axes(f.normal)[1], 0.0] for f in faces])  # (F, 3) into the room
    w = start - cam[:2]
    facing = np.einsum("fd,fd->f", -w, normals[:, :2]) > 0
    sel_pts, sel_d, sel_n = [], [], []
    for k in range(int(np.ceil(np.radians(min_angle_deg) / step)), int(np.floor(np.radians(max_angle_deg) / step)) + 1):
        theta = k * step
        phi = k * phase + np.arange(0.0, 2 * np.pi, 1.0 / (focal_px * theta))  # ~1 px apart in the image
        u = np.column_stack([np.cos(phi), np.sin(phi)])  # (M, 2)
        # c + D u = a + t (b - a): the first face the horizontal ray meets
        den = u[:, None, 0] * e[None, :, 1] - u[:, None, 1] * e[None, :, 0]  # (M, F)
        with np.errstate(divide="ignore", invalid="ignore"):
            D = (w[None, :, 0] * e[None, :, 1] - w[None, :, 1] * e[None, :, 0]) / den
            t = (w[None, :, 0] * u[:, None, 1] - w[None, :, 1] * u[:, None, 0]) / den
        D = np.where(facing[None] & (D > 0) & (t >= 0) & (t <= 1), D, np.inf)
        f = np.argmin(D, axis=1)
        D, t = D[np.arange(len(phi)), f], t[np.arange(len(phi)), f]
        z = camera_height - D / np.tan(theta)
        d = np.minimum(fill * D * (1 / np.tan(theta - step / 2) - 1 / np.tan(theta + step / 2)), max_diameter)
        keep = d / 2 + clearance
        ok = np.isfinite(D) & (z - keep >= above) & (z + keep <= top[f]) & (z <= max_height)
        ok &= (t * length[f] >= keep) & ((1 - t) * length[f] >= keep)
        pts = np.column_stack([cam[:2] + D[:, None] * u, z]) + WALL_DOT_STANDOFF * normals[f]
        ok &= ~_near_landmarks(scenario, pts, keep)
        ok &= _neighbourhood_in_view(scenario, cam, pts, normals[f], keep)
        idx = np.flatnonzero(ok)
        idx = idx[_spaced(pts[idx], d[idx], phi[idx], focal_px * theta, spacing_px, gap)]
        sel_pts.append(pts[idx])
        sel_d.append(d[idx])
        sel_n.append(normals[f[idx]])
    return DotPattern(
        np.concatenate(sel_pts).reshape(-1, 3), np.concatenate(sel_d), normals=np.concatenate(sel_n).reshape(-1, 3)
    )


def _near_landmarks(scenario: Scenario, pts: np.ndarray, keep: np.ndarray) -> np.ndarray:
    """(n,) bool: wall points within ``keep`` (n,) m of a landmark sheet's outline (on its wall)."""
    near = np.zeros(len(pts), dtype=bool)
    for lm in scenario.landmarks:
        right, n = sheet_axes(lm.normal)
        rel = pts - np.asarray(lm.position, dtype=float)
        across, off = rel[:, :2] @ right, rel[:, :2] @ n
        near |= (
            (np.abs(off) < 0.05)
            & (np.abs(across) < lm.size[0] / 2 + keep)
            & (np.abs(rel[:, 2]) < lm.size[1] / 2 + keep)
        )
    return near


def _neighbourhood_in_view(
    scenario: Scenario, cam: np.ndarray, pts: np.ndarray, normals: np.ndarray, keep: np.ndarray
) -> np.ndarray:
    """(n,) bool: the wall point and eight points ``keep`` (n,) m around it in its disc's plane (unit ``normals``
    (n, 3)) are all in view."""
    e1, e2 = disc_axes(normals)
    ang = np.arange(8) * np.pi / 4
    around = (np.cos(ang)[None, :, None] * e1[:, None] + np.sin(ang)[None, :, None] * e2[:, None]) * keep[:, None, None]
    probes = np.concatenate([pts[:, None], pts[:, None] + around], axis=1)  # (n, 9, 3)
    return lines_clear(scenario, cam, probes).all(axis=1)


def _spaced(
    pts: np.ndarray, d: np.ndarray, phi: np.ndarray, px_per_rad: float, spacing_px: float, gap: float
) -> np.ndarray:
    """(n,) bool: a greedy pick along one ring (``phi`` increasing) of discs at least ``spacing_px`` apart in
    the image (``px_per_rad`` the ring's pixels per radian of azimuth) and ``gap`` x the larger diameter apart
    on the wall, the last one also from the first."""
    picked = np.zeros(len(pts), dtype=bool)
    first = last = -1
    for i in range(len(pts)):
        if last >= 0:
            if px_per_rad * (phi[i] - phi[last]) < spacing_px:
                continue
            if np.linalg.norm(pts[i] - pts[last]) < gap * max(d[i], d[last]):
                continue
        if first >= 0 and i != first:
            wrap = px_per_rad * (phi[first] + 2 * np.pi - phi[i])
            if wrap < spacing_px or np.linalg.norm(pts[i] - pts[first]) < gap * max(d[i], d[first]):
                continue
        picked[i] = True
        first = i if first < 0 else first
        last = i
    return picked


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
    """Black discs (world centres (n, 3), diameters (n,) m, unit ``normals`` (n, 3), default up) on an
    optional white sheet ``sheet`` = (x0, y0, x1, y1) at ``sheet_height`` above the floor."""

    centres: np.ndarray
    diameters: np.ndarray
    sheet: tuple[float, float, float, float] | None = None
    sheet_height: float = SHEET_HEIGHT
    segments: int = DOT_SEGMENTS
    normals: np.ndarray | None = None

    def __post_init__(self) -> None:
        c = np.asarray(self.centres, dtype=float)
        if c.ndim != 2 or c.shape[1] != 3:
            raise ValueError(f"pattern centres must have shape (n, 3), got {c.shape}")
        d = np.broadcast_to(np.asarray(self.diameters, dtype=float), (len(c),)).copy()
        if np.any(d <= 0):
            raise ValueError("pattern disc diameters must be > 0")
        n = np.tile([0.0, 0.0, 1.0], (len(c), 1)) if self.normals is None else np.asarray(self.normals, dtype=float)
        if n.shape != c.shape or not np.allclose(np.linalg.norm(n, axis=1), 1.0):
            raise ValueError(f"pattern normals must be unit vectors of shape {c.shape}, got {n.shape}")
        object.__setattr__(self, "centres", c)
        object.__setattr__(self, "diameters", d)
        object.__setattr__(self, "normals", n)

    @property
    def on_walls(self) -> np.ndarray:
        """(n,) bool: the discs that hang on a wall (their normal is horizontal)."""
        return np.abs(np.asarray(self.normals)[:, 2]) < 0.5

    def joined(self, other: DotPattern) -> DotPattern:
        """This pattern with the discs of ``other`` added (this one's sheet)."""
        return DotPattern(
            np.concatenate([self.centres, other.centres]),
            np.concatenate([self.diameters, other.diameters]),
            self.sheet,
            self.sheet_height,
            self.segments,
            np.concatenate([np.asarray(self.normals), np.asarray(other.normals)]),
        )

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
            path = Path(folder) / f"{name}_dots_{next(_MESH_IDS)}.obj"
            obj = write_dots_obj(self.centres, self.diameters, np.asarray(self.normals), path, self.segments)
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
