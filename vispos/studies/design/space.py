"""The search space of an infrastructure design: a layout vector <-> overhead cameras and landmarks.

A layout of K cameras and L landmarks is a vector of ``3 K (+ K) + 2 L`` numbers (:class:`DesignSpace`):

* per camera ``x, y`` (m, on the ceiling over the room, kept :data:`CAMERA_EDGE_M` plus the scenario's position
  tolerance at 3 sigma inside the outer walls), ``yaw`` (rad, in [-pi, pi)) and, when the catalogue has more than
  one entry, a lens number in [0, n) (its floor picks the entry). The catalogue is the scenario's own overhead
  cameras: a designed camera is a copy of a catalogue camera (lens, sensor, declared tilt and principal offset,
  supersampling) hung at the new ``x, y`` and ``yaw``, at that camera's height (the ceiling mount's);
* per landmark ``s`` (m), its place along the concatenation of the free stretches of the walls' and the obstacles'
  faces (:func:`sim.scenario.faces.sheet_faces`: a side of an obstacle against a wall or another obstacle is not
  free) where a sheet fits whole -- its tolerance at 3 sigma included, so that the loader accepts it -- and the
  strip :data:`LANDMARK_FRONT_M` deep in front of it is in the room and clear of every obstacle and interior wall
  (a sheet behind a desk or a cabinet is hidden), and ``z`` (m), the sheet centre's height in the band, lowered on a
  face too low for it to the highest the sheet fits (a face is offered when the sheet fits at the band's bottom). A
  sheet faces out of its face, into the room.

Constraints the vector cannot express are counted by :meth:`DesignSpace.violations`: a camera over a solid
that reaches the ceiling or within :data:`CAMERA_CLEARANCE_M` of a wall's or an obstacle's outline (not above
an edge), and two sheets on one face closer than their width plus :data:`LANDMARK_GAP_M`.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np
from matplotlib.path import Path as MplPath

from sim.scenario.faces import sheet_faces
from sim.scenario.geometry import polygons_overlap
from sim.scenario.model import Landmark, OverheadCamera, Scenario
from sim.scenario.walls import WallFace, sheet_axes, wall_polygon
from uncertainty.truncated import TRUNCATION_SIGMA

__all__ = [
    "CAMERA_CLEARANCE_M",
    "CAMERA_EDGE_M",
    "LANDMARK_FRONT_M",
    "LANDMARK_GAP_M",
    "DesignSpace",
    "FaceSlot",
    "Layout",
]

CAMERA_EDGE_M = 0.1
"""Least distance (m) of a camera's centre from the outer walls, on top of its position tolerance at 3 sigma."""
CAMERA_CLEARANCE_M = 0.1
"""Least floor distance (m) of a camera's centre from the outline of an interior wall or an obstacle."""
LANDMARK_FRONT_M = 0.3
"""Depth (m) of the strip in front of a sheet that must be in the room and clear of obstacles and interior walls."""
LANDMARK_GAP_M = 0.05
"""Least gap (m) between two sheets on one face."""
_ALONG_STEP_M = 0.01
_STRIP_INSET_M = 1e-4
"""The strip in front of a sheet starts this far (m) in front of its face and inside the sheet's edges: a solid that
only touches it (the face's own, a wall the face ends at) is not in it."""


@dataclass(frozen=True)
class FaceSlot:
    """A stretch of a wall's or an obstacle's face where a sheet's centre may go: ``lo``..``hi`` m along ``face``
    from its start, at heights up to ``top`` (m); ``offset`` (m) is where the stretch begins in the concatenation of
    all slots."""

    face: WallFace
    lo: float
    hi: float
    offset: float
    top: float

    @property
    def length(self) -> float:
        """Length (m) of the stretch."""
        return self.hi - self.lo


@dataclass(frozen=True)
class Layout:
    """The cameras and landmarks of one layout, and the catalogue entry (index) each camera copies."""

    cameras: tuple[OverheadCamera, ...]
    landmarks: tuple[Landmark, ...]
    lenses: tuple[int, ...]


class DesignSpace:
    """Layouts of ``cameras`` overhead cameras and ``landmarks`` landmarks in ``scenario`` (module docstring).

    ``heights`` is the band (m) of the sheet centres' heights (clipped where a sheet would leave its face);
    ``catalogue`` the cameras a designed camera copies (default: the scenario's cameras). ValueError for a
    negative count, no camera (a scenario needs one), more cameras than the ceiling has room for, more sheets than the
    free faces hold, no free face for a landmark, or a band no sheet fits.
    """

    def __init__(
        self,
        scenario: Scenario,
        cameras: int,
        landmarks: int,
        heights: tuple[float, float] = (0.4, 1.0),
        catalogue: tuple[OverheadCamera, ...] | None = None,
    ) -> None:
        if cameras < 0 or landmarks < 0:
            raise ValueError(f"--cameras and --landmarks must be >= 0, got {cameras} and {landmarks}")
        if cameras == 0:
            raise ValueError("--cameras must be >= 1: a scenario has at least one overhead camera")
        self.scenario = scenario
        self.n_cameras, self.n_landmarks = int(cameras), int(landmarks)
        self.catalogue = tuple(scenario.cameras if catalogue is None else catalogue)
        self.sheet = scenario.landmarks[0].size if scenario.landmarks else (0.210, 0.297)
        tol = scenario.tolerances
        cam_tol = max((tol.camera(c.name).position_m for c in self.catalogue), default=0.0)
        lm_tol = max((tol.landmark(lm.id).position_m for lm in scenario.landmarks), default=0.0)
        self.camera_margin = CAMERA_EDGE_M + TRUNCATION_SIGMA * cam_tol
        self.sheet_margin = TRUNCATION_SIGMA * lm_tol + 1e-3
        self.heights = self._heights(heights) if landmarks else (0.0, 0.0)
        self.slots = self._slots() if landmarks else ()
        self.free_length = sum(s.length for s in self.slots)
        if landmarks:
            if not self.slots:
                raise ValueError(
                    f"scenario {scenario.name!r} has no free wall or obstacle face where a landmark sheet fits "
                    f"with its centre at {self.heights[0]:g} m or higher"
                )
            self.heights = (self.heights[0], min(self.heights[1], max(s.top for s in self.slots)))
            fits = sum(
                int((s.length + self.sheet[0] + LANDMARK_GAP_M) // (self.sheet[0] + LANDMARK_GAP_M)) for s in self.slots
            )
            if landmarks > fits:
                raise ValueError(
                    f"--landmarks {landmarks}: the free faces of scenario {scenario.name!r} hold at most {fits} "
                    f"sheets of {self.sheet[0]:g} m without overlapping"
                )
        if cameras:
            sx, sy = scenario.room.size
            if min(sx, sy) <= 2 * self.camera_margin:
                raise ValueError(f"--cameras {cameras}: the room is too small to hang a camera")
            lattice = self.allowed_lattice()
            if cameras > len(lattice):
                raise ValueError(f"--cameras {cameras}: the ceiling has room for at most {len(lattice)} cameras")
        self.ids = self._ids()

    # ----------------------------------------------------------------- geometry of the faces
    def _clear_in_front(self, strip: np.ndarray, solids: list) -> bool:
        """Whether the floor quadrilateral ``strip`` (4, 2) is in the room and clear of every outline of ``solids``
        (the obstacles' and the interior walls')."""
        sx, sy = self.scenario.room.size
        if np.any(strip < 0.0) or np.any(strip[:, 0] > sx) or np.any(strip[:, 1] > sy):
            return False
        quad = [tuple(v) for v in strip]
        return not any(polygons_overlap(quad, solid) for solid in solids)

    def _slots(self) -> tuple[FaceSlot, ...]:
        half = self.sheet[0] / 2.0 + self.sheet_margin
        half_h = self.sheet[1] / 2.0 + self.sheet_margin
        solids = [ob.polygon for ob in self.scenario.obstacles]
        solids += [[tuple(v) for v in wall_polygon(w)] for w in self.scenario.room.walls]
        slots: list[FaceSlot] = []
        offset = 0.0
        for face in sheet_faces(self.scenario.room, self.scenario.obstacles):
            top = face.height - half_h
            if face.length < 2 * half or top < self.heights[0]:
                continue
            right, normal = sheet_axes(face.normal)
            near, far, side = _STRIP_INSET_M * normal, LANDMARK_FRONT_M * normal, (half - _STRIP_INSET_M) * right
            along = np.arange(half, face.length - half + 1e-9, _ALONG_STEP_M)
            ok = []
            for s in along:
                c = np.asarray(face.start) + s * face.tangent
                a, b = c - side, c + side
                ok.append(self._clear_in_front(np.array([a + near, b + near, b + far, a + far]), solids))
            start = None
            for i, good in enumerate([*ok, False]):
                if good and start is None:
                    start = i
                elif not good and start is not None:
                    lo, hi = float(along[start]), float(along[i - 1])
                    slots.append(FaceSlot(face, lo, hi, offset, top))
                    offset += hi - lo
                    start = None
        return tuple(slots)

    def _heights(self, band: tuple[float, float]) -> tuple[float, float]:
        """The band of sheet centre heights: above the floor by half a sheet (the faces' tops clip it later)."""
        lo, hi = float(band[0]), float(band[1])
        if not (math.isfinite(lo) and math.isfinite(hi) and 0.0 < lo <= hi):
            raise ValueError(f"--landmark-heights must be 0 < LO <= HI (m), got {lo:g} {hi:g}")
        lo = max(lo, self.sheet[1] / 2.0 + self.sheet_margin)
        if lo > hi:
            raise ValueError(f"--landmark-heights {band[0]:g} {band[1]:g}: no sheet fits above the floor")
        return lo, hi

    def _ids(self) -> tuple[int, ...]:
        own = [lm.id for lm in self.scenario.landmarks]
        taken = set(own) | {r.landmark_id for r in self.scenario.robots if r.landmark_id is not None}
        ids = own[: self.n_landmarks]
        free = (i for i in range(256) if i not in taken)
        while len(ids) < self.n_landmarks:
            ids.append(next(free))
        return tuple(ids)

    def allowed(self, xy: np.ndarray) -> np.ndarray:
        """(N,) bool: whether cameras at ceiling points ``xy`` (N, 2) keep clear of the outer walls (by the margin)
        and of every interior wall's and obstacle's outline, and are not over a solid reaching their height."""
        p = np.atleast_2d(np.asarray(xy, dtype=float))
        sx, sy = self.scenario.room.size
        m = self.camera_margin
        ok = (p[:, 0] >= m) & (p[:, 0] <= sx - m) & (p[:, 1] >= m) & (p[:, 1] <= sy - m)
        z = max((c.position[2] for c in self.catalogue), default=self.scenario.room.height)
        solids = [(np.asarray(ob.polygon, dtype=float), ob.height) for ob in self.scenario.obstacles]
        solids += [(wall_polygon(w), w.height) for w in self.scenario.room.walls]
        for poly, top in solids:
            if top >= z - CAMERA_CLEARANCE_M:
                ok &= ~MplPath(poly).contains_points(p)
            a, b = poly, np.roll(poly, -1, axis=0)  # each outline edge a -> b
            d = b - a
            t = np.clip(np.einsum("nkj,kj->nk", p[:, None, :] - a, d) / np.einsum("kj,kj->k", d, d), 0.0, 1.0)
            near = np.linalg.norm(p[:, None, :] - (a + t[..., None] * d), axis=-1).min(axis=1)
            ok &= near >= CAMERA_CLEARANCE_M
        return ok

    def allowed_lattice(self, step: float = 0.5) -> np.ndarray:
        """The allowed camera points (M, 2) of a lattice of ``step`` m (for the counts' bound and the baselines)."""
        sx, sy = self.scenario.room.size
        m = self.camera_margin
        xs, ys = np.arange(m, sx - m + 1e-9, step), np.arange(m, sy - m + 1e-9, step)
        g = np.stack(np.meshgrid(xs, ys), axis=-1).reshape(-1, 2)
        return g[self.allowed(g)]

    # ----------------------------------------------------------------- the vector
    @property
    def lens_genes(self) -> bool:
        """Whether each camera has a lens number in the vector (a catalogue of more than one camera)."""
        return len(self.catalogue) > 1

    @property
    def camera_width(self) -> int:
        """Numbers per camera in the vector."""
        return 4 if self.lens_genes else 3

    @property
    def dim(self) -> int:
        """Length of a layout vector."""
        return self.camera_width * self.n_cameras + 2 * self.n_landmarks

    def bounds(self) -> list[tuple[float, float]]:
        """Lower and upper bound of every number of the vector (module docstring)."""
        sx, sy = self.scenario.room.size
        m = self.camera_margin
        cam = [(m, sx - m), (m, sy - m), (-math.pi, math.pi)]
        if self.lens_genes:
            cam.append((0.0, len(self.catalogue) - 1e-9))
        lm = [(0.0, max(self.free_length, 1e-9)), self.heights]
        return cam * self.n_cameras + lm * self.n_landmarks

    def split(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The camera rows (K, 3 or 4) and landmark rows (L, 2) of vector ``x``."""
        v = np.asarray(x, dtype=float).ravel()
        w = self.camera_width * self.n_cameras
        return v[:w].reshape(self.n_cameras, self.camera_width), v[w:].reshape(self.n_landmarks, 2)

    def place(self, s: float) -> tuple[FaceSlot, float]:
        """The slot and the distance along its face (m) of place ``s`` along the concatenated slots."""
        s = float(np.clip(s, 0.0, self.free_length))
        for slot in self.slots:
            if s <= slot.offset + slot.length or slot is self.slots[-1]:
                return slot, slot.lo + min(s - slot.offset, slot.length)
        raise ValueError("no face slot")  # pragma: no cover - self.slots is not empty when landmarks are asked

    def decode(self, x: np.ndarray) -> Layout:
        """The cameras, landmarks and lens choices of layout vector ``x``."""
        cams, lms = self.split(x)
        cameras, lenses = [], []
        for i, row in enumerate(cams):
            k = int(np.clip(math.floor(row[3]), 0, len(self.catalogue) - 1)) if self.lens_genes else 0
            src = self.catalogue[k]
            yaw = math.remainder(float(row[2]), 2.0 * math.pi)
            cameras.append(
                dataclasses.replace(
                    src, name=f"design_cam_{i + 1}", position=(float(row[0]), float(row[1]), src.position[2]), yaw=yaw
                )
            )
            lenses.append(k)
        landmarks = []
        for lid, (s, z) in zip(self.ids, lms, strict=True):
            slot, along = self.place(s)
            xy = np.asarray(slot.face.start) + along * slot.face.tangent
            height = min(float(z), slot.top)
            landmarks.append(
                Landmark(
                    id=lid, position=(float(xy[0]), float(xy[1]), height), normal=slot.face.normal, size=self.sheet
                )
            )
        return Layout(tuple(cameras), tuple(landmarks), tuple(lenses))

    def encode(self, layout: Layout) -> np.ndarray:
        """The vector of ``layout`` (inverse of :meth:`decode` for a layout in the space); ValueError for a sheet on
        no slot or a camera count other than K."""
        if len(layout.cameras) != self.n_cameras or len(layout.landmarks) != self.n_landmarks:
            raise ValueError(
                f"a layout of {len(layout.cameras)} cameras and {len(layout.landmarks)} landmarks is not in a space "
                f"of {self.n_cameras} and {self.n_landmarks}"
            )
        out: list[float] = []
        for cam, k in zip(layout.cameras, layout.lenses, strict=True):
            out += [cam.position[0], cam.position[1], math.remainder(cam.yaw, 2.0 * math.pi)]
            if self.lens_genes:
                out.append(k + 0.5)
        for lm in layout.landmarks:
            out += [self.along(lm), lm.position[2]]
        return np.asarray(out, dtype=float)

    def along(self, lm: Landmark) -> float:
        """Place ``s`` (m) of a sheet along the concatenated slots; ValueError when it is on none."""
        for slot in self.slots:
            face = slot.face
            if (
                abs(face.offset(lm.position)) <= 1e-3
                and abs(math.remainder(face.normal - lm.normal, 2 * math.pi)) < 1e-3
            ):
                a = face.along(lm.position)
                if slot.lo - 1e-6 <= a <= slot.hi + 1e-6:
                    return slot.offset + min(max(a - slot.lo, 0.0), slot.length)
        raise ValueError(f"landmark {lm.id} at {lm.position[:2]} is on no free face stretch of the design space")

    def violations(self, layout: Layout) -> int:
        """The count of broken constraints (module docstring): cameras not allowed, pairs of overlapping sheets."""
        bad = 0
        if layout.cameras:
            bad += int(np.count_nonzero(~self.allowed(np.array([c.position[:2] for c in layout.cameras]))))
        spacing = self.sheet[0] + LANDMARK_GAP_M
        lms = layout.landmarks
        for i in range(len(lms)):
            for j in range(i + 1, len(lms)):
                a, b = lms[i], lms[j]
                same_face = abs(math.remainder(a.normal - b.normal, 2 * math.pi)) < 1e-6 and math.isclose(
                    float(np.asarray(a.position[:2]) @ sheet_axes(a.normal)[1]),
                    float(np.asarray(b.position[:2]) @ sheet_axes(b.normal)[1]),
                    abs_tol=1e-6,
                )
                if same_face and math.dist(a.position[:2], b.position[:2]) < spacing - 1e-9:
                    bad += 1
        return bad

    def random(self, rng: np.random.Generator, tries: int = 1000) -> np.ndarray:
        """A random layout vector without violations (uniform in the bounds, drawn again until it has none)."""
        lo, hi = np.array(self.bounds()).T
        for _ in range(tries):
            x = rng.uniform(lo, hi)
            if self.violations(self.decode(x)) == 0:
                return x
        raise ValueError(f"no layout without violations in {tries} random draws")


def designed_scenario(space: DesignSpace, layout: Layout) -> Scenario:
    """``space``'s scenario with ``layout``'s cameras and landmarks instead of its own; a designed camera carries the
    tolerances of the catalogue camera it copies, a designed sheet those of the scenario's first landmark (the
    ``[tolerances]`` tables' defaults when nothing is given per item)."""
    sc = space.scenario
    tol = sc.tolerances
    sheet_tol = tol.landmark(sc.landmarks[0].id) if sc.landmarks else None
    cameras = {c.name: tol.camera(space.catalogue[k].name) for c, k in zip(layout.cameras, layout.lenses, strict=True)}
    landmarks = {lm.id: sheet_tol for lm in layout.landmarks if sheet_tol is not None}
    tolerances = dataclasses.replace(tol, cameras=cameras, landmarks=landmarks)
    return dataclasses.replace(sc, cameras=layout.cameras, landmarks=layout.landmarks, tolerances=tolerances)


def own_layout(space: DesignSpace) -> Layout:
    """The scenario's own cameras and landmarks as a layout (each camera its own catalogue entry when the catalogue is
    the scenario's cameras, else the first)."""
    sc = space.scenario
    names = [c.name for c in space.catalogue]
    lenses = tuple(names.index(c.name) if c.name in names else 0 for c in sc.cameras)
    return Layout(sc.cameras, sc.landmarks, lenses)
