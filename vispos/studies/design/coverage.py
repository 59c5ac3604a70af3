"""The coverage of a layout: the share of free robot poses where one positioning action gives a small enough fix.

The poses are drawn once, seeded, over the free floor (:func:`sim.placement.sample_free_poses`: uniform position
and heading, the footprint clear of walls and obstacles). At each pose the best single action is the smallest
95 % ellipse area of

* an overhead fix by any camera (:class:`sim.fix_models.OverheadFixModel`, the two-level model), with the LEDs
  that camera sees past the obstacles and walls (:func:`sim.occlusion.led_visibility`); and
* a landmark fix on any sheet (:class:`sim.fix_models.LandmarkFixModel`) after turning on the spot to face it
  (the on-board camera's axis through the sheet's centre), where the sight lines to the sheet are clear
  (:func:`sim.placement.lines_of_sight`).

The pose is covered when that area is at most ``area_cm2``; :meth:`CoverageModel.coverage` is the covered share.

A designed camera copies a catalogue camera (:mod:`vispos.studies.design.space`): its model is that camera's shipped
calibration moved to the new place and yaw (the lens, its per-frame noise and the fit's errors kept; the camera is
assumed to be calibrated where it hangs). Since the two-level overhead model depends on the robot's pose relative
to the camera only (the calibration's position and yaw enter as a rigid motion), each catalogue camera's fix with
all four LEDs seen is tabulated once on a polar grid of the robot's position and heading relative to the camera
(:class:`OverheadTable`) and interpolated (log area, trilinear; a cell next to a pose without a fix has none);
poses where the camera sees only some of the LEDs are computed by the model itself.
"""

from __future__ import annotations

import copy
import dataclasses
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from sim.fix_models import LandmarkFixModel, OverheadFixModel
from sim.occlusion import led_visibility
from sim.placement import lines_of_sight, sample_free_poses
from sim.scenario.model import Landmark, OverheadCamera
from uncertainty.onboard_camera import CameraMount
from uncertainty.overhead_errors import CalibrationErrors
from vision.overhead.calibration import OverheadCalibration
from vispos.studies.design.space import DesignSpace, Layout

__all__ = [
    "PENALTY",
    "CoverageModel",
    "LayoutFixes",
    "OverheadTable",
    "SheetTable",
    "moved_calibration",
    "moved_model",
    "moved_pose",
    "turned_errors",
]

PENALTY = 1.0
"""Objective penalty per broken constraint (coverage is a share in [0, 1])."""
_RHO_STEP_M = 0.1
_AZIMUTHS = 36
_HEADINGS = 8  # over [0, pi): the LED rectangle looks the same turned by pi
_SHEET_DIST_M = (0.2, 10.0, 0.05)  # first, last, step
_SHEET_BEARING_DEG = (75.0, 2.5)  # +- range, step
_SHEET_HEIGHTS = 5
_EXACT_FACTOR = 1.3
_MAX_OBLIQUITY = math.radians(60.0)  # the sheet estimator's model gives no fix beyond (uncertainty.sheet_errors)
_OBLIQUITY_MARGIN = math.radians(10.0)
_REACH_MARGIN_M = 0.5


def moved_pose(calib: Any, source: OverheadCamera, camera: OverheadCamera) -> dict[str, Any]:
    """The ``position``, ``yaw`` and ``tilt`` of calibration ``calib`` of catalogue camera ``source`` once the camera
    hangs as ``camera``: moved by the change of the camera's place and turned by the change of its yaw, its tilt
    (a rotation vector about the world's x and y) turned with it (the calibrated height kept)."""
    dx, dy = camera.position[0] - source.position[0], camera.position[1] - source.position[1]
    turn = math.remainder(camera.yaw - source.yaw, 2.0 * math.pi)
    c, s = math.cos(turn), math.sin(turn)
    tx, ty = calib.tilt
    return {
        "position": (calib.position[0] + dx, calib.position[1] + dy, calib.position[2]),
        "yaw": calib.yaw + turn,
        "tilt": (c * tx - s * ty, s * tx + c * ty),
    }


def turned_errors(
    errors: CalibrationErrors | None, source: OverheadCamera, camera: OverheadCamera
) -> CalibrationErrors | None:
    """A calibration's own errors (:class:`uncertainty.overhead_errors.CalibrationErrors`) once its camera hangs as
    ``camera`` instead of ``source``, turned with it: the world x, y and the tilt of the parameter vector ``[c_u,
    c_v, b_1..b_n, x, y, yaw, tilt_x, tilt_y]`` in its covariance and its modes, and the refits of the tilts about
    the world x and y axes (a tilt about the new world x is one about a turned axis of the camera as
    calibrated)."""
    if errors is None:
        return None
    turn = math.remainder(camera.yaw - source.yaw, 2.0 * math.pi)
    c, s = math.cos(turn), math.sin(turn)
    S = np.asarray(errors.parameter_cov, dtype=float)
    n = S.shape[0]
    R = np.eye(n)
    R[n - 5 : n - 3, n - 5 : n - 3] = [[c, -s], [s, c]]  # x, y
    R[n - 2 :, n - 2 :] = [[c, -s], [s, c]]  # tilt_x, tilt_y
    modes = {k: tuple(R @ np.asarray(v, dtype=float)) for k, v in errors.modes.items()}
    if "tilt_x" in modes and "tilt_y" in modes:
        mx, my = np.asarray(modes["tilt_x"]), np.asarray(modes["tilt_y"])
        modes["tilt_x"], modes["tilt_y"] = tuple(c * mx - s * my), tuple(s * mx + c * my)
    return dataclasses.replace(errors, parameter_cov=R @ S @ R.T, modes=modes)


def moved_calibration(
    calib: OverheadCalibration, source: OverheadCamera, camera: OverheadCamera
) -> OverheadCalibration:
    """Catalogue camera ``source``'s calibration ``calib`` for the same camera hung as ``camera`` (:func:`moved_pose`,
    :func:`turned_errors`; the per-frame noise and the lens kept)."""
    return dataclasses.replace(
        calib,
        camera=camera.name,
        errors=turned_errors(calib.errors, source, camera),
        **moved_pose(calib, source, camera),
    )


def moved_model(model: OverheadFixModel, source: OverheadCamera, camera: OverheadCamera) -> OverheadFixModel:
    """``model`` of catalogue camera ``source`` hung as ``camera`` (as :func:`moved_calibration`)."""
    calib = dataclasses.replace(model.calib, **moved_pose(model.calib, source, camera))
    return dataclasses.replace(
        model, camera=camera.name, calib=calib, errors=turned_errors(model.errors, source, camera)
    )


class OverheadTable:
    """The log 95 % area (cm^2; +inf: no fix) of ``model``'s fix with all LEDs seen, on a polar grid of the robot's
    position (distance ``rho`` from the calibrated centre's vertical, azimuth ``phi`` in the camera's floor frame)
    and heading relative to the camera's yaw (module docstring)."""

    def __init__(self, model: OverheadFixModel) -> None:
        c = model.calib
        drop = c.position[2] - model.leds.height
        reach = drop * math.tan(min(float(c.theta_rmax), math.radians(89.0))) + float(np.hypot(*model.leds.rectangle))
        self.rho = np.arange(0.0, reach + _RHO_STEP_M, _RHO_STEP_M)
        self.phi = np.arange(_AZIMUTHS) * (2.0 * math.pi / _AZIMUTHS)
        self.psi = np.arange(_HEADINGS) * (math.pi / _HEADINGS)
        R, F, S = np.meshgrid(self.rho, self.phi, self.psi, indexing="ij")
        local = np.stack([R * np.cos(F), R * np.sin(F), S], axis=-1).reshape(-1, 3)
        pred = model(self.to_world(model, local))
        area = np.where(pred.valid, pred.area95_cm2, np.inf)
        with np.errstate(divide="ignore"):
            self.log_area = np.log(np.maximum(area, 1e-12)).reshape(R.shape)

    @staticmethod
    def to_world(model: OverheadFixModel, local: np.ndarray) -> np.ndarray:
        """World poses (N, 3) of poses ``local`` (N, 3) in ``model``'s camera floor frame."""
        c = model.calib
        cy, sy = math.cos(c.yaw), math.sin(c.yaw)
        return np.stack(
            [
                c.position[0] + cy * local[:, 0] - sy * local[:, 1],
                c.position[1] + sy * local[:, 0] + cy * local[:, 1],
                local[:, 2] + c.yaw,
            ],
            axis=1,
        )

    def area95_cm2(self, model: OverheadFixModel, poses: np.ndarray) -> np.ndarray:
        """(N,) interpolated 95 % area (cm^2; inf: no fix) of ``model``'s fix at world ``poses`` (N, 3)."""
        c = model.calib
        dx, dy = poses[:, 0] - c.position[0], poses[:, 1] - c.position[1]
        cy, sy = math.cos(c.yaw), math.sin(c.yaw)
        u, v = cy * dx + sy * dy, -sy * dx + cy * dy
        fr = np.hypot(u, v) / _RHO_STEP_M
        fp = np.mod(np.arctan2(v, u), 2.0 * math.pi) / (2.0 * math.pi / _AZIMUTHS)
        fs = np.mod(poses[:, 2] - c.yaw, math.pi) / (math.pi / _HEADINGS)
        return _trilinear(self.log_area, fr, fp, fs, wrap=(False, True, True))[0]


def _trilinear(
    table: np.ndarray, f0: np.ndarray, f1: np.ndarray, f2: np.ndarray, wrap: tuple[bool, ...]
) -> tuple[np.ndarray, np.ndarray]:
    """exp of the trilinear interpolation of ``table`` (log areas; inf: no fix) at fractional indices ``f0, f1, f2``:
    an axis that ``wrap``s is periodic, another is clamped and a point beyond its ends has no fix; so has a point
    next to a node without one. Also (N,) bool: the points with some, not all, of their nodes without a fix."""
    dead = np.zeros(f0.shape, dtype=bool)
    base, frac = [], []
    for f, n, w in zip((f0, f1, f2), table.shape, wrap, strict=True):
        if w:
            f = np.mod(f, n)
        else:
            dead |= (f < 0) | (f > n - 1)
            f = np.clip(f, 0.0, n - 1 - 1e-9)
        i = np.floor(f).astype(int)
        base.append(i)
        frac.append(f - i)
    acc = np.zeros(f0.shape)
    alive = np.zeros(f0.shape, dtype=bool)
    for corner in range(8):
        idx, weight = [], np.ones(f0.shape)
        for axis in range(3):
            up = (corner >> axis) & 1
            n = table.shape[axis]
            idx.append((base[axis] + up) % n if wrap[axis] else np.minimum(base[axis] + up, n - 1))
            weight = weight * (frac[axis] if up else 1.0 - frac[axis])
        val = table[idx[0], idx[1], idx[2]]
        dead |= ~np.isfinite(val)
        alive |= np.isfinite(val)
        acc += np.where(np.isfinite(val), val, 0.0) * weight
    return np.where(dead, np.inf, np.exp(acc)), dead & alive


class SheetTable:
    """The log 95 % area (cm^2; +inf: no fix) of a landmark fix after turning to face the sheet, on a grid of the
    robot centre's distance from the sheet's centre, its bearing off the sheet's normal and the sheet's height (the
    fix depends on the robot's place relative to the sheet only); the heights are :data:`_SHEET_HEIGHTS` over the
    range of ``heights`` and each of ``heights`` itself."""

    def __init__(
        self, model: LandmarkFixModel, mount: CameraMount, heights: tuple[float, ...], size: tuple[float, float]
    ) -> None:
        self.dist = np.arange(_SHEET_DIST_M[0], _SHEET_DIST_M[1] + 1e-9, _SHEET_DIST_M[2])
        self.bearing = np.radians(
            np.arange(-_SHEET_BEARING_DEG[0], _SHEET_BEARING_DEG[0] + 1e-9, _SHEET_BEARING_DEG[1])
        )
        lo, hi = min(heights), max(heights)
        self.z = np.unique(np.round(np.concatenate([np.linspace(lo, hi, _SHEET_HEIGHTS), heights]), 6))
        if len(self.z) == 1:
            self.z = np.array([lo, lo + 1e-6])
        D, B = np.meshgrid(self.dist, self.bearing, indexing="ij")
        centre = np.column_stack([(D * np.cos(B)).ravel(), (D * np.sin(B)).ravel()])
        heading = np.arctan2(-centre[:, 1], -centre[:, 0]) - mount.yaw
        poses = np.column_stack([centre, heading])
        logs = []
        for z in self.z:
            pred = dataclasses.replace(model, landmark=Landmark(0, (0.0, 0.0, float(z)), 0.0, size))(poses)
            area = np.where(pred.valid, pred.area95_cm2, np.inf)
            with np.errstate(divide="ignore"):
                logs.append(np.log(np.maximum(area, 1e-12)).reshape(D.shape))
        self.log_area = np.stack(logs, axis=-1)
        self.model, self.mount, self.size = model, mount, size

    def reach(self, area_cm2: float) -> float:
        """The farthest distance (m) of the grid at which some fix has an area of at most ``area_cm2`` (0: none)."""
        good = np.any(self.log_area <= math.log(area_cm2), axis=(1, 2))
        return float(self.dist[good].max()) if good.any() else 0.0

    def area95_cm2(self, lm: Landmark, centres: np.ndarray, area_cm2: float | None) -> np.ndarray:
        """(N,) 95 % area (cm^2; inf: no fix) of a fix on ``lm`` from robot centres ``centres`` (N, 2) after turning
        to face it: interpolated, and (given a bound ``area_cm2``) computed by the model itself where the
        interpolation is within a factor :data:`_EXACT_FACTOR` of it or next to the edge of the fixes (the model's
        area jumps where an edge leaves the image or the quiet zone gets too narrow)."""
        d = centres - np.asarray(lm.position[:2])
        n = np.array([math.cos(lm.normal), math.sin(lm.normal)])
        along, across = d @ n, d @ np.array([-n[1], n[0]])
        f0 = (np.hypot(along, across) - self.dist[0]) / _SHEET_DIST_M[2]
        f1 = (np.arctan2(across, along) - self.bearing[0]) / math.radians(_SHEET_BEARING_DEG[1])
        z = float(lm.position[2])
        f2 = np.full(
            len(centres), np.interp(z, self.z, np.arange(len(self.z))) if self.z[0] <= z <= self.z[-1] else -1.0
        )
        area, edge = _trilinear(self.log_area, f0, f1, f2, wrap=(False, False, False))
        if area_cm2 is None:
            return area
        with np.errstate(divide="ignore", invalid="ignore"):
            near = np.abs(np.log(area / area_cm2)) < math.log(_EXACT_FACTOR)
        exact = np.flatnonzero(edge | near)
        if exact.size:
            c = centres[exact]
            heading = np.arctan2(lm.position[1] - c[:, 1], lm.position[0] - c[:, 0]) - self.mount.yaw
            pred = dataclasses.replace(self.model, landmark=lm)(np.column_stack([c, heading]))
            area[exact] = np.where(pred.valid, pred.area95_cm2, np.inf)
        return area


@dataclass(frozen=True)
class LayoutFixes:
    """The best action at each pose of one layout: its 95 % area (cm^2; inf: none) and which aid gives it
    (``aid`` indexes the layout's cameras, then its landmarks; -1: none)."""

    area95_cm2: np.ndarray
    aid: np.ndarray


class CoverageModel:
    """The coverage objective of a :class:`DesignSpace` (module docstring): ``poses`` free robot poses drawn with
    ``rng`` (or given), the bound ``area_cm2``; ``errors`` the calibration errors of catalogue cameras by name
    (default: their shipped calibrations')."""

    def __init__(
        self,
        space: DesignSpace,
        area_cm2: float,
        rng: np.random.Generator | None = None,
        poses: int | np.ndarray = 1500,
        errors: dict[str, CalibrationErrors] | None = None,
    ) -> None:
        if not (math.isfinite(area_cm2) and area_cm2 > 0.0):
            raise ValueError(f"--fix-area-cm2 must be a positive area, got {area_cm2}")
        self.space = space
        sc = space.scenario
        self.robot = sc.robot()
        self.area_cm2 = float(area_cm2)
        if isinstance(poses, np.ndarray):
            self.poses = np.asarray(poses, dtype=float).reshape(-1, 3)
        else:
            self.poses = sample_free_poses(sc, self.robot, int(poses), rng or np.random.default_rng(0))
        self.models = [OverheadFixModel.of(sc, cam.name, robot=self.robot.name) for cam in space.catalogue]
        if errors:  # the catalogue cameras' calibration errors as built (vispos.studies.design.built)
            self.models = [dataclasses.replace(m, errors=errors.get(m.camera, m.errors)) for m in self.models]
        self.tables = [OverheadTable(m) for m in self.models]
        first = sc.landmarks[0] if sc.landmarks else Landmark(0, (0.0, 0.0, 0.5), 0.0, space.sheet)
        self.sheet_model = LandmarkFixModel.of(sc, first.id if sc.landmarks else first, self.robot.name)
        self.mount = CameraMount.of(self.robot.camera)
        # the band's ends and nodes, the scenario's own sheets' heights and the on-board camera's height
        zs = [lm.position[2] for lm in sc.landmarks] + (list(space.heights) if space.n_landmarks else [])
        cam_z = self.robot.camera.position[2]
        zs += [cam_z] if min(zs, default=cam_z) <= cam_z <= max(zs, default=cam_z) else []
        self.sheet_table = SheetTable(self.sheet_model, self.mount, tuple(zs) or (cam_z,), space.sheet)
        self.sheet_reach = self.sheet_table.reach(self.area_cm2) + _REACH_MARGIN_M
        """How far (m) from a sheet a pose can be covered by it (:meth:`SheetTable.reach`, plus a margin)."""

    def with_poses(self, poses: np.ndarray) -> CoverageModel:
        """The same model (tables and fix models shared) at other ``poses`` (N, 3)."""
        other = copy.copy(self)
        other.poses = np.asarray(poses, dtype=float).reshape(-1, 3)
        return other

    def with_space(self, space: DesignSpace) -> CoverageModel:
        """The same model (poses, tables and fix models shared) for layouts of another ``space`` of the same
        scenario and catalogue (e.g. fewer cameras)."""
        other = copy.copy(self)
        other.space = space
        return other

    def predicted(self, layout: Layout, aid: int, poses: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The two-level model's fix by aid ``aid`` of ``layout`` (cameras first, then landmarks) at ``poses``
        (N, 3), exactly (no table): the poses the action is taken at (a landmark's turned to face it), the total
        covariances (N, 3, 3) and ``valid`` (N,)."""
        poses = np.asarray(poses, dtype=float).reshape(-1, 3)
        k = len(layout.cameras)
        if aid < k:
            lens = layout.lenses[aid]
            model = moved_model(self.models[lens], self.space.catalogue[lens], layout.cameras[aid])
            visible = led_visibility(self.space.scenario, model.calib.position, poses, self.robot.leds)
            pred = model(poses, visible)
            return poses, pred.cov, pred.valid & (visible.sum(axis=1) >= 3)
        lm = layout.landmarks[aid - k]
        turned = self.with_poses(poses).facing(lm)
        pred = dataclasses.replace(self.sheet_model, landmark=lm)(turned)
        return turned, pred.cov, pred.valid

    # ----------------------------------------------------------------- one aid at every pose
    def _overhead(self, camera: OverheadCamera, lens: int) -> tuple[OverheadFixModel, np.ndarray, np.ndarray]:
        """The moved model, the LEDs seen (P, 4) and the tabulated area (P,; inf where not all four are seen)."""
        model = moved_model(self.models[lens], self.space.catalogue[lens], camera)
        visible = led_visibility(self.space.scenario, model.calib.position, self.poses, self.robot.leds)
        area = self.tables[lens].area95_cm2(model, self.poses)
        area[visible.sum(axis=1) < 4] = np.inf
        return model, visible, area

    def _partial(self, model: OverheadFixModel, visible: np.ndarray, where: np.ndarray, area: np.ndarray) -> None:
        """Fill ``area`` at the poses ``where`` is true and only three LEDs are seen, by the model itself."""
        some = np.flatnonzero(where & (visible.sum(axis=1) == 3))
        if some.size:
            pred = model(self.poses[some], visible[some])
            area[some] = np.where(pred.valid, pred.area95_cm2, np.inf)

    def overhead_area(self, camera: OverheadCamera, lens: int) -> np.ndarray:
        """(P,) 95 % area (cm^2; inf: no fix) of ``camera`` (a copy of catalogue entry ``lens``) at every pose."""
        model, visible, area = self._overhead(camera, lens)
        self._partial(model, visible, np.ones(len(self.poses), dtype=bool), area)
        return area

    def facing(self, lm: Landmark) -> np.ndarray:
        """(P, 3) the poses turned on the spot so that the on-board camera's axis meets the sheet's centre."""
        d = np.asarray(lm.position[:2]) - self.poses[:, :2]
        heading = np.arctan2(d[:, 1], d[:, 0]) - self.mount.yaw
        return np.column_stack([self.poses[:, :2], heading])

    def landmark_area(self, lm: Landmark, where: np.ndarray | None = None, exact: bool = True) -> np.ndarray:
        """(P,) 95 % area (cm^2; inf: no fix) of a fix on ``lm`` after turning to face it, at every pose (only at
        the poses ``where`` (bool mask) is true, when given: inf elsewhere); interpolated alone unless ``exact``
        (:meth:`SheetTable.area95_cm2`)."""
        idx = np.arange(len(self.poses)) if where is None else np.flatnonzero(where)
        out = np.full(len(self.poses), np.inf)
        if idx.size == 0:
            return out
        turned = self.facing(lm)[idx]
        c, s = np.cos(turned[:, 2]), np.sin(turned[:, 2])
        cam = turned[:, :2] + np.column_stack(
            [c * self.mount.x - s * self.mount.y, s * self.mount.x + c * self.mount.y]
        )
        sight = lines_of_sight(self.space.scenario, cam, lm)
        if sight.any():
            bound = self.area_cm2 if exact else None
            out[idx[sight]] = self.sheet_table.area95_cm2(lm, self.poses[idx[sight], :2], bound)
        return out

    # ----------------------------------------------------------------- layouts
    def fixes(self, layout: Layout) -> LayoutFixes:
        """The best action at every pose of ``layout``."""
        areas = [self.overhead_area(c, k) for c, k in zip(layout.cameras, layout.lenses, strict=True)]
        areas += [self.landmark_area(lm) for lm in layout.landmarks]
        if not areas:
            return LayoutFixes(np.full(len(self.poses), np.inf), np.full(len(self.poses), -1))
        stack = np.stack(areas)
        aid = np.argmin(stack, axis=0)
        best = stack[aid, np.arange(len(self.poses))]
        return LayoutFixes(best, np.where(np.isfinite(best), aid, -1))

    def covered(self, layout: Layout, exact: bool = True) -> np.ndarray:
        """(P,) bool: whether some action of ``layout`` gives a fix of at most ``area_cm2`` at each pose (as
        :meth:`fixes`, but the model asked only where no aid evaluated before covers the pose, and a landmark only
        within :attr:`sheet_reach` of it); without ``exact`` the landmark fixes are the table's alone (the search's
        objective: near the bound the sheet model's own calls cost most of a layout's time at tight bounds)."""
        ok = np.zeros(len(self.poses), dtype=bool)
        partial = []
        for cam, k in zip(layout.cameras, layout.lenses, strict=True):
            model, visible, area = self._overhead(cam, k)
            ok |= area <= self.area_cm2
            partial.append((model, visible, area))
        for model, visible, area in partial:
            self._partial(model, visible, ~ok, area)
            ok |= area <= self.area_cm2
        for lm in layout.landmarks:
            ok |= self.landmark_area(lm, ~ok & self.near(lm, self.sheet_reach), exact) <= self.area_cm2
        return ok

    def near(self, lm: Landmark, reach: float) -> np.ndarray:
        """(P,) bool: the poses whose centre is within ``reach`` (m) of ``lm``'s centre and in front of it, within
        the sheet estimator's largest obliquity (plus a margin for the camera's offset from the centre)."""
        d = self.poses[:, :2] - np.asarray(lm.position[:2])
        dist = np.hypot(d[:, 0], d[:, 1])
        n = np.array([math.cos(lm.normal), math.sin(lm.normal)])
        cos_off = (d @ n) / np.maximum(dist, 1e-9)
        return (dist <= reach) & (cos_off >= math.cos(_MAX_OBLIQUITY + _OBLIQUITY_MARGIN))

    def coverage(self, layout: Layout, exact: bool = True) -> float:
        """The covered share of the poses (module docstring; ``exact`` as :meth:`covered`)."""
        return float(np.mean(self.covered(layout, exact)))

    def objective(self, x: np.ndarray) -> np.ndarray:
        """To minimise: minus the coverage of each layout vector (the columns of ``x`` (D, S), or one (D,)), plus
        :data:`PENALTY` per broken constraint (:meth:`DesignSpace.violations`); the landmark fixes interpolated
        alone (:meth:`covered` without ``exact``: the figures a run reports are the exact ones)."""
        X = np.asarray(x, dtype=float)
        cols = X[:, None] if X.ndim == 1 else X
        out = np.empty(cols.shape[1])
        for i in range(cols.shape[1]):
            layout = self.space.decode(cols[:, i])
            out[i] = -self.coverage(layout, exact=False) + PENALTY * self.space.violations(layout)
        return out[0] if X.ndim == 1 else out
