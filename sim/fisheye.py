"""Fish-eye overhead camera: a cube map rendered by TinyRenderer, resampled through a lens mapping.

PyBullet renders pinhole views only. As Gazebo's wide-angle camera and Habitat's fisheye sensor do,
the fish-eye image is resampled from cube-map faces (docs/pybullet-notes.md): every (supersampled) fish-eye pixel
is unprojected through the TRUE lens into a ray, the ray picks the cube face it leaves through, and
each face is rendered only over the tight sub-window (an asymmetric frustum) its rays reach. The tables
are built once per camera; a frame is a few face renders, one atlas and one ``cv2.remap``. A region
of interest is rendered as ONE pinhole view aimed at the region's mean ray, over the sub-window its
rays reach, or as 2 x 2 such tiles where one view would oversample much (a region spanning a wide
range of angles), falling back to the cube faces for a region wider than 120 deg. Each view's focal length
is the smallest that samples the scene at least as finely as the fish-eye pixels it serves.

The cube is turned by a small generic rotation against the camera so that no scene vertex lies
exactly on a face's camera plane (TinyRenderer may drop such triangles, docs/pybullet-notes.md).
"""

from __future__ import annotations

from collections import OrderedDict
from dataclasses import dataclass
from functools import cached_property

import cv2
import numpy as np

from sim.frames import axis_angle, overhead_rotation
from sim.render import Layers, downsample, raw_layers, render_raw
from sim.scenario.model import OverheadCamera
from vision.lens import FisheyeProjection, RadialLens
from vision.pinhole import PinholeIntrinsics

CUBE_TWIST = axis_angle(np.array([0.31, 0.53, 0.79]), 0.061)
ATLAS_GAP = 2
MAX_VIEW_COS = 0.5  # a region of interest fits one view when its rays are within 60 deg of its mean
TILE_WHEN_OVERSAMPLED = 1.6  # try 2 x 2 tiles when one view rasterises more pixels than this per ROI pixel
CALL_COST_PIXELS = 3500
ROI_PLAN_CACHE = 64


def _face_rotations() -> np.ndarray:
    """Rotations (6, 3, 3) of the cube faces in the cube frame: +z (the optical axis), +-x, +-y, -z."""
    faces = [np.eye(3)]
    up = np.array([0.0, 0.0, 1.0])
    for axis in ([1.0, 0, 0], [-1.0, 0, 0], [0, 1.0, 0], [0, -1.0, 0]):
        z = np.array(axis)
        faces.append(np.column_stack([np.cross(up, z), up, z]))
    faces.append(np.diag([1.0, -1.0, -1.0]))
    return np.stack(faces)


FACES = _face_rotations()


@dataclass(frozen=True)
class Window:
    """One face sub-window to render: its world rotation, intrinsics and place in the atlas."""

    R_wc: np.ndarray
    K: PinholeIntrinsics
    row: int


@dataclass(frozen=True)
class Plan:
    """What to render for a pixel region and how to resample it (atlas maps, nearest indices)."""

    windows: tuple[Window, ...]
    atlas_shape: tuple[int, int]
    map_x: np.ndarray
    map_y: np.ndarray
    nearest: np.ndarray

    @property
    def pixels(self) -> int:
        """Pixels TinyRenderer rasterises for this plan."""
        return sum(w.K.width * w.K.height for w in self.windows)

    @property
    def cost(self) -> float:
        """Relative render cost: pixels plus a fixed cost per call (measured: ~0.2 us per pixel and
        ~0.7 ms per call on the lab scene)."""
        return self.pixels + CALL_COST_PIXELS * len(self.windows)


def true_projection(cam: OverheadCamera) -> FisheyeProjection:
    """The camera's TRUE lens projection (what the simulator renders; the pipeline never reads it)."""
    lens = RadialLens(cam.lens.model, cam.lens.focal, cam.lens.fov, cam.lens.k)
    w, h = cam.resolution
    pp = ((w - 1) / 2.0 + cam.principal_offset_px[0], (h - 1) / 2.0 + cam.principal_offset_px[1])
    return FisheyeProjection(lens, cam.resolution, cam.pixel_pitch, pp)


class FisheyeCamera:
    """Renders the fish-eye view of an overhead camera, whole or over a region of interest.

    ``tilt``/``tilt_azimuth`` override the scenario's mount tilt (calibration and campaigns vary it);
    ``supersample`` overrides the scenario's supersampling factor.
    """

    def __init__(
        self,
        cam: OverheadCamera,
        *,
        tilt: float | None = None,
        tilt_azimuth: float | None = None,
        supersample: int | None = None,
    ) -> None:
        self.spec = cam
        self.supersample = int(cam.supersample if supersample is None else supersample)
        self.tilt, self.tilt_azimuth = tilt, tilt_azimuth
        self.R_wc = overhead_rotation(cam, tilt, tilt_azimuth)
        self.t_wc = np.asarray(cam.position, dtype=float)
        self.projection = true_projection(cam)
        self._cube = [CUBE_TWIST @ face for face in FACES]
        self._roi_plans: OrderedDict[tuple[int, int, int, int], Plan] = OrderedDict()
        self._finer: dict[int, FisheyeCamera] = {}

    def finer(self, supersample: int) -> FisheyeCamera:
        """The same camera and mount sampled ``supersample`` times finer (made once, kept)."""
        if supersample not in self._finer:
            self._finer[supersample] = FisheyeCamera(
                self.spec, tilt=self.tilt, tilt_azimuth=self.tilt_azimuth, supersample=supersample
            )
        return self._finer[supersample]

    def sphere_region(
        self, centre_w: np.ndarray, diameter: float, margin_px: int, bounds: tuple[int, int, int, int] | None = None
    ) -> tuple[int, int, int, int] | None:
        """Image region (u0, v0, w, h) of a sphere (world centre ``centre_w``, ``diameter`` m) through the TRUE
        lens: the bounding box of its six extreme points along the world axes plus ``margin_px``, clipped to
        ``bounds`` (u0, v0, w, h; default the whole image); None outside the lens or the bounds."""
        u0, v0, w, h = (0, 0, *self.spec.resolution) if bounds is None else bounds
        points = np.asarray(centre_w, dtype=float) + 0.5 * diameter * np.vstack([np.eye(3), -np.eye(3)])
        uv = self.projection.project((points - self.t_wc) @ self.R_wc)
        if not np.all(np.isfinite(uv)):
            return None
        lo = np.maximum(np.floor(uv.min(axis=0)).astype(int) - margin_px, [u0, v0])
        hi = np.minimum(np.ceil(uv.max(axis=0)).astype(int) + margin_px, [u0 + w - 1, v0 + h - 1])
        if np.any(hi < lo):
            return None
        return int(lo[0]), int(lo[1]), int(hi[0] - lo[0] + 1), int(hi[1] - lo[1] + 1)

    def _rays(self, rows: slice, cols: slice) -> np.ndarray:
        """Camera-frame rays (h, w, 3) of the supersampled pixels ``rows`` x ``cols``, NaN outside the lens."""
        ss = self.supersample
        j, i = np.meshgrid(np.arange(cols.start, cols.stop), np.arange(rows.start, rows.stop))
        return self.projection.unproject(np.stack([(j + 0.5) / ss - 0.5, (i + 0.5) / ss - 0.5], axis=-1))

    @cached_property
    def _full_plan(self) -> Plan:
        w, h = self.spec.resolution
        rays = self._rays(slice(0, h * self.supersample), slice(0, w * self.supersample))
        return self._plan(rays, self._cube, self._nearest_face(rays, self._cube))

    @staticmethod
    def _nearest_face(rays: np.ndarray, views: list[np.ndarray]) -> np.ndarray:
        """Index of the view each ray leaves through (largest component along its axis); -1 if invalid."""
        axes = np.stack([R[:, 2] for R in views])
        owner = np.argmax(np.nan_to_num(rays) @ axes.T, axis=-1)
        return np.where(np.all(np.isfinite(rays), axis=-1), owner, -1)

    @staticmethod
    def _aimed_view(rays: np.ndarray) -> np.ndarray | None:
        """A view aimed at the mean of ``rays`` with x tangential to the fish-eye image, or None if the
        rays spread wider than one view should cover."""
        good = rays[np.all(np.isfinite(rays), axis=-1)]
        if len(good) == 0:
            return None
        z = good.mean(axis=0)
        z /= np.linalg.norm(z)
        if (good @ z).min() < MAX_VIEW_COS:
            return None
        x = np.cross([0.0, 0.0, 1.0], z)
        if np.linalg.norm(x) < 0.05:
            x = np.array([1.0, 0.0, 0.0]) - z[0] * z
        x /= np.linalg.norm(x)
        return np.column_stack([x, np.cross(z, x), z])

    def _region_plan(self, rows: slice, cols: slice) -> Plan:
        """The cheapest plan for a region: one aimed view, 2 x 2 aimed tiles, or the cube faces."""
        rays = self._rays(rows, cols)
        h, w = rays.shape[:2]
        best: Plan | None = None
        for n in (1, 2):
            tile = (np.arange(h)[:, None] * n // h) * n + (np.arange(w)[None, :] * n // w)
            views = [self._aimed_view(rays[tile == t]) for t in range(n * n)]
            if any(v is None for v in views):
                continue
            owner = np.where(np.all(np.isfinite(rays), axis=-1), tile, -1)
            plan = self._plan(rays, views, owner)
            if best is None or plan.cost < best.cost:
                best = plan
            if best.pixels <= TILE_WHEN_OVERSAMPLED * h * w:
                break
        return best if best is not None else self._plan(rays, self._cube, self._nearest_face(rays, self._cube))

    def _roi_plan(self, roi: tuple[int, int, int, int]) -> Plan:
        """The plan of a region of interest, kept for the most recent ROIs (a campaign repeats them)."""
        if roi in self._roi_plans:
            self._roi_plans.move_to_end(roi)
        else:
            self._roi_plans[roi] = self._region_plan(*self.roi_slices(roi))
            if len(self._roi_plans) > ROI_PLAN_CACHE:
                self._roi_plans.popitem(last=False)
        return self._roi_plans[roi]

    def _plan(self, rays: np.ndarray, views: list[np.ndarray], owner: np.ndarray) -> Plan:
        """Windows and resampling maps for (supersampled) camera-frame ``rays`` (h, w, 3) rendered by
        ``views`` (rotations in the camera frame); ``owner`` (h, w) says which view serves each ray."""
        map_x = np.full(owner.shape, -10.0)
        map_y = np.full(owner.shape, -10.0)
        windows: list[Window] = []
        row, width = 0, 1
        for v, R in enumerate(views):
            mask = owner == v
            if not mask.any():
                continue
            d = np.where(mask[..., None], rays, np.nan) @ R
            with np.errstate(invalid="ignore", divide="ignore"):
                fu, fv = d[..., 0] / d[..., 2], d[..., 1] / d[..., 2]
            fx, fy = view_focal(fu, fv, mask)
            u, w_ = fu[mask] * fx, fv[mask] * fy
            j0, j1 = int(np.floor(u.min())) - 1, int(np.ceil(u.max())) + 2
            i0, i1 = int(np.floor(w_.min())) - 1, int(np.ceil(w_.max())) + 2
            K = PinholeIntrinsics(j1 - j0, i1 - i0, fx, fy, float(-j0), float(-i0))
            windows.append(Window(self.R_wc @ R, K, row))
            map_x[mask] = u - j0
            map_y[mask] = w_ - i0 + row
            row += K.height + ATLAS_GAP
            width = max(width, K.width)
        atlas_shape = (max(row, 1), width)
        ix = np.clip(np.rint(map_x), 0, width - 1).astype(np.int64)
        iy = np.clip(np.rint(map_y), 0, atlas_shape[0] - 1).astype(np.int64)
        nearest = np.where(owner >= 0, iy * width + ix, atlas_shape[0] * width)  # last cell: background
        return Plan(tuple(windows), atlas_shape, map_x.astype(np.float32), map_y.astype(np.float32), nearest)

    # ----------------------------------------------------------------- rendering
    def roi_slices(self, roi: tuple[int, int, int, int]) -> tuple[slice, slice]:
        """Supersampled row/column slices of a region of interest (u0, v0, width, height) in pixels."""
        u0, v0, rw, rh = (int(x) for x in roi)
        w, h = self.spec.resolution
        if rw <= 0 or rh <= 0 or u0 < 0 or v0 < 0 or u0 + rw > w or v0 + rh > h:
            raise ValueError(
                f"region of interest {roi} (u0, v0, width, height) is not inside the "
                f"{w}x{h} image of camera {self.spec.name!r}"
            )
        ss = self.supersample
        return slice(v0 * ss, (v0 + rh) * ss), slice(u0 * ss, (u0 + rw) * ss)

    def render(
        self,
        client: int,
        emitters: dict[int, float],
        *,
        roi: tuple[int, int, int, int] | None = None,
        grey: bool = True,
    ) -> Layers:
        """Clean layers of the whole image, or of the region of interest ``roi`` (u0, v0, w, h)."""
        plan = self._full_plan if roi is None else self._roi_plan(tuple(int(x) for x in roi))
        n_rows, width = plan.atlas_shape
        channels = () if grey else (3,)
        refl = np.zeros((n_rows, width, *channels), dtype=np.float32)
        emis = np.zeros((n_rows, width, *channels), dtype=np.float32)
        seg = np.full(n_rows * width + 1, -1, dtype=np.int32)
        seg_atlas = seg[:-1].reshape(n_rows, width)
        for win in plan.windows:
            raw = render_raw(client, win.K, win.R_wc, self.t_wc)
            r, e = raw_layers(raw, emitters, grey)
            block = slice(win.row, win.row + win.K.height), slice(0, win.K.width)
            refl[block], emis[block], seg_atlas[block] = r, e, raw.seg
        remap = {"interpolation": cv2.INTER_LINEAR, "borderMode": cv2.BORDER_CONSTANT, "borderValue": 0}
        reflectance = cv2.remap(refl, plan.map_x, plan.map_y, **remap)
        emission = cv2.remap(emis, plan.map_x, plan.map_y, **remap)
        ss = self.supersample
        return Layers(downsample(reflectance, ss), downsample(emission, ss), seg[plan.nearest], ss)


def view_focal(fu: np.ndarray, fv: np.ndarray, mask: np.ndarray) -> tuple[float, float]:
    """Focal lengths (fx, fy) with which a view samples at least as finely as the fish-eye pixels it
    serves. Over the interior of ``mask`` the Jacobian J of the unit-focal view coordinates (fu, fv)
    with respect to fish-eye pixel steps is scaled row-wise by (fx, fy) so that its smallest singular
    value is >= 1: no fish-eye pixel falls between two view pixels along any direction. Views whose x
    axis is tangential and y radial get fx != fy (the fish-eye compresses radially)."""
    interior = np.zeros_like(mask)
    interior[1:-1, 1:-1] = mask[1:-1, 1:-1] & mask[:-2, 1:-1] & mask[2:, 1:-1] & mask[1:-1, :-2] & mask[1:-1, 2:]
    if not interior.any():
        interior = mask
    d_row_u, d_col_u = np.gradient(fu)
    d_row_v, d_col_v = np.gradient(fv)
    a, b, c, d = (x[interior] for x in (d_col_u, d_row_u, d_col_v, d_row_v))
    fx = 1.0 / max(float(np.nanmin(np.hypot(a, b))), 1e-9)
    fy = 1.0 / max(float(np.nanmin(np.hypot(c, d))), 1e-9)
    a, b, c, d = a * fx, b * fx, c * fy, d * fy
    energy = a * a + b * b + c * c + d * d
    det = a * d - b * c
    sigma_min = np.sqrt(np.maximum((energy - np.sqrt(np.maximum(energy * energy - 4 * det * det, 0.0))) / 2, 1e-18))
    scale = 1.0 / min(float(np.nanmin(sigma_min)), 1.0)
    return fx * scale, fy * scale
