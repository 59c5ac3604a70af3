"""Where a robot can stand: free poses of a scenario, poses at a given angle off a camera's axis or with the
on-board camera at a given point, and whether a landmark is in sight from a point.

Used by the testbed's evaluations, figures and agent runs to place robots (it reads the scenario's geometry, never
an image). A pose is free when the robot's footprint, grown by a margin, stays inside the room and
clear of obstacles and interior walls.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from matplotlib.path import Path as MplPath

from sim.occlusion import lines_clear
from sim.scenario.geometry import footprint_corners
from sim.scenario.model import Landmark, OverheadCamera, Robot, Scenario
from sim.scenario.walls import sheet_axes, wall_polygon
from uncertainty.onboard_camera import CameraMount
from uncertainty.se2 import wrap_angle

_FLOOR_LINE_M = 1e-6
"""Height (m) of the sight lines of :func:`lines_of_sight` above the floor: below the top of every solid."""


def footprint(robot: Robot, pose: np.ndarray, grow: float = 0.0) -> np.ndarray:
    """Floor corners (4, 2) of a robot's rectangular footprint at ``pose`` [x, y, theta], grown by
    ``grow`` (m) on every side."""
    return footprint_corners(robot.footprint, pose, grow)


def is_free(
    scenario: Scenario, robot: Robot, pose: np.ndarray, margin: float = 0.05, others: Sequence[np.ndarray] = ()
) -> bool:
    """Whether the footprint (grown by ``margin``) at ``pose`` lies in the room, clear of obstacles,
    interior walls and the outlines ``others`` (e.g. of other robots)."""
    grown = footprint(robot, np.asarray(pose, dtype=float), margin)
    a, b = np.meshgrid(np.linspace(0, 1, 9), np.linspace(0, 1, 7))
    pts = grown[0] + np.outer(a.ravel(), grown[1] - grown[0]) + np.outer(b.ravel(), grown[3] - grown[0])
    sx, sy = scenario.room.size
    if np.any(pts < 0) or np.any(pts[:, 0] > sx) or np.any(pts[:, 1] > sy):
        return False
    polys = [np.asarray(ob.polygon) for ob in scenario.obstacles] + list(others)
    if any(MplPath(poly).contains_points(pts).any() or MplPath(grown).contains_points(poly).any() for poly in polys):
        return False
    for wall in scenario.room.walls:
        w0, w1 = np.asarray(wall.start), np.asarray(wall.end)
        t = np.clip((pts - w0) @ (w1 - w0) / max(float((w1 - w0) @ (w1 - w0)), 1e-12), 0, 1)
        if np.min(np.linalg.norm(pts - (w0 + t[:, None] * (w1 - w0)), axis=1)) < wall.thickness / 2:
            return False
    return True


def off_axis_angle(camera: OverheadCamera, xy: np.ndarray, height: float) -> np.ndarray:
    """Angle (rad) between the vertical through a camera and the ray to floor points ``xy`` at ``height``."""
    d = np.hypot(np.asarray(xy)[..., 0] - camera.position[0], np.asarray(xy)[..., 1] - camera.position[1])
    return np.arctan2(d, camera.position[2] - height)


def sample_free_poses(
    scenario: Scenario,
    robot: Robot,
    n: int,
    rng: np.random.Generator,
    *,
    camera: OverheadCamera | None = None,
    max_off_axis: float = np.radians(70.0),
    others: Sequence[np.ndarray] = (),
    max_tries: int = 200_000,
) -> np.ndarray:
    """``n`` random free poses (uniform position and heading), clear of the outlines ``others``; with
    ``camera``, only poses whose centre is within ``max_off_axis`` of the camera's vertical at LED height."""
    sx, sy = scenario.room.size
    poses = []
    for _ in range(max_tries):
        pose = np.array([rng.uniform(0, sx), rng.uniform(0, sy), rng.uniform(-np.pi, np.pi)])
        if camera is not None and off_axis_angle(camera, pose[:2], robot.leds.height) > max_off_axis:
            continue
        if is_free(scenario, robot, pose, others=others):
            poses.append(pose)
            if len(poses) == n:
                return np.array(poses)
    raise ValueError(
        f"found only {len(poses)} of {n} free poses for robot {robot.name!r} in scenario "
        f"{scenario.name!r} after {max_tries} tries"
    )


def pose_off_axis(
    scenario: Scenario,
    robot: Robot,
    R_wc: np.ndarray,
    t_wc: np.ndarray,
    angle: float,
    *,
    heading: float = 0.0,
    others: Sequence[np.ndarray] = (),
    azimuth_step_deg: float = 15.0,
) -> np.ndarray:
    """A free pose whose centre, at LED height, lies ``angle`` (rad) off a camera's optical axis (camera
    rotation ``R_wc``, centre ``t_wc``); azimuths are tried from the image u axis on. ValueError if none."""
    for az in np.radians(np.arange(0.0, 360.0, azimuth_step_deg)):
        ray = R_wc @ np.array([np.sin(angle) * np.cos(az), np.sin(angle) * np.sin(az), np.cos(angle)])
        if ray[2] >= -1e-9:
            continue
        point = t_wc + (robot.leds.height - t_wc[2]) / ray[2] * ray
        pose = np.array([point[0], point[1], heading])
        if is_free(scenario, robot, pose, others=others):
            return pose
    raise ValueError(
        f"cannot place robot {robot.name!r} {np.degrees(angle):g} deg off the camera axis in a free "
        f"spot of scenario {scenario.name!r}"
    )


def robot_behind_camera(camera_xy: np.ndarray, heading: float, mount: CameraMount) -> np.ndarray:
    """The robot pose [x, y, theta] whose on-board camera (mounted at ``mount``'s x, y) is at ``camera_xy`` with
    the robot heading ``heading`` (wrapped)."""
    heading = float(wrap_angle(heading))
    c, s = np.cos(heading), np.sin(heading)
    xy = np.asarray(camera_xy, dtype=float) - np.array([[c, -s], [s, c]]) @ np.array([mount.x, mount.y])
    return np.array([xy[0], xy[1], heading])


def _sight_targets(lm: Landmark) -> list[np.ndarray]:
    """The floor points a sight line to a sheet ends at: its centre and both vertical edges, 1 cm in front."""
    right, normal = sheet_axes(lm.normal)
    centre = np.asarray(lm.position[:2], dtype=float) + 0.01 * normal
    half = lm.size[0] / 2.0
    return [centre, centre + half * right, centre - half * right]


def _sight_cameras(cameras_xy: np.ndarray, lm: Landmark, clearance: float) -> np.ndarray:
    """(C, N, 2): the camera points ``cameras_xy`` (N, 2), and with a ``clearance`` (m) also those points moved that
    far to either side across the line to the sheet's centre (C = 1 or 3)."""
    if not clearance >= 0.0:
        raise ValueError(f"clearance must be >= 0 m, got {clearance!r}")
    if clearance == 0.0:
        return cameras_xy[None]
    d = np.asarray(lm.position[:2], dtype=float) - cameras_xy
    side = clearance * np.stack([-d[:, 1], d[:, 0]], axis=1) / np.maximum(np.hypot(d[:, 0], d[:, 1]), 1e-12)[:, None]
    return np.stack([cameras_xy, cameras_xy + side, cameras_xy - side])


def lines_of_sight(scenario: Scenario, cameras_xy: np.ndarray, lm: Landmark, clearance: float = 0.0) -> np.ndarray:
    """(N,) bool: :func:`line_of_sight` (without ``others``) from each of the camera points ``cameras_xy`` (N, 2) at
    once: the same floor-plane lines, tested by :func:`sim.occlusion.lines_clear` against the obstacles and
    interior walls taken as prisms as tall as anything (the lines run at floor level), on their outlines' convex
    hulls (exact for convex outlines, as the default scenario's)."""
    cams = _sight_cameras(np.atleast_2d(np.asarray(cameras_xy, dtype=float)), lm, clearance)
    low = np.concatenate([cams, np.zeros((*cams.shape[:-1], 1))], axis=-1)
    clear = np.ones(cams.shape[1], dtype=bool)
    for target in _sight_targets(lm):
        clear &= lines_clear(scenario, (target[0], target[1], _FLOOR_LINE_M), low).all(axis=0)
    return clear


def line_of_sight(
    scenario: Scenario,
    camera_xy: np.ndarray,
    lm: Landmark,
    others: Sequence[np.ndarray] = (),
    clearance: float = 0.0,
) -> bool:
    """Whether the floor-plane lines from the camera to the sheet's centre and both vertical edges (ending
    1 cm in front of the sheet) miss every obstacle, interior wall and outline in ``others``; with a
    ``clearance`` (m), also from the camera moved that far to either side across the line to the sheet's centre
    (a robot that is not exactly where it is believed to be still sees the whole sheet)."""
    targets = _sight_targets(lm)
    cameras = list(_sight_cameras(np.asarray(camera_xy, dtype=float)[None], lm, clearance)[:, 0])
    polys = [np.asarray(ob.polygon, dtype=float) for ob in scenario.obstacles]
    polys += [wall_polygon(w) for w in scenario.room.walls]
    polys += [np.asarray(o, dtype=float) for o in others]
    shapes = [MplPath(np.vstack([poly, poly[:1]]), closed=True) for poly in polys]
    return not any(
        shape.intersects_path(MplPath(np.array([c, target], dtype=float)), filled=True)
        for c in cameras
        for target in targets
        for shape in shapes
    )
