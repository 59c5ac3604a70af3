"""Describe a loaded scenario: a JSON-ready dict and a short human-readable summary.

Units in :func:`scenario_to_dict`: lengths in metres and **angles in radians everywhere** (yaw, tilt,
pose theta, FOV, cost-band angles); times in seconds. Keys carry a unit suffix where the unit is not
plain SI-obvious or where the TOML used another unit: ``focal_m``, ``fov_rad``, ``ccd_size_m``,
``upto_rad``, ``upto_m``, ``t_s``, ``turn_s_per_rad``, ``principal_offset_px``, ``blur_sigma_px``, ``offsets_m``;
the tolerances (one standard deviation each, ``docs/tolerances.md``) name theirs too: ``position_m``,
``yaw_rad``, ``focal_rel`` (relative), ``principal_px``.
Resolutions are pixels [width, height]; grey levels are on the 0-255 scale.
"""

from __future__ import annotations

import math
from dataclasses import asdict
from typing import Any

from sim.scenario.model import (
    CameraTolerance,
    LandmarkTolerance,
    Lens,
    OnboardCamera,
    OverheadCamera,
    Robot,
    RobotTolerance,
    Scenario,
    Tolerances,
)

__all__ = ["scenario_summary_text", "scenario_to_dict"]


def _floats(values: Any) -> list[float]:
    return [float(v) for v in values]


def _lens(lens: Lens) -> dict[str, Any]:
    return {"model": lens.model, "focal_m": float(lens.focal), "fov_rad": float(lens.fov), "k": _floats(lens.k)}


def _overhead(cam: OverheadCamera) -> dict[str, Any]:
    return {
        "name": cam.name,
        "position": _floats(cam.position),
        "yaw": float(cam.yaw),
        "tilt": float(cam.tilt),
        "tilt_azimuth": float(cam.tilt_azimuth),
        "lens": _lens(cam.lens),
        "resolution": [int(v) for v in cam.resolution],
        "ccd_size_m": _floats(cam.ccd_size),
        "principal_offset_px": _floats(cam.principal_offset_px),
        "supersample": int(cam.supersample),
        "led_supersample": int(cam.led_supersample),
    }


def _onboard(cam: OnboardCamera) -> dict[str, Any]:
    return {
        "resolution": [int(v) for v in cam.resolution],
        "ccd_size_m": _floats(cam.ccd_size),
        "focal_m": float(cam.focal),
        "position": _floats(cam.position),
        "yaw": float(cam.yaw),
        "pitch": float(cam.pitch),
        "supersample": int(cam.supersample),
        "landmark_supersample": int(cam.landmark_supersample),
    }


def _robot(robot: Robot) -> dict[str, Any]:
    leds = robot.leds
    return {
        "name": robot.name,
        "footprint": _floats(robot.footprint),
        "height": float(robot.height),
        "start": _floats(robot.start),
        "leds": {
            "rectangle": _floats(leds.rectangle),
            "height": float(leds.height),
            "diameter": float(leds.diameter),
            "radiance": float(leds.radiance),
            "offsets_m": [_floats(o) for o in leds.offsets],
        },
        "camera": _onboard(robot.camera),
        "odometry": {
            "k_r": float(robot.odometry.k_r),
            "k_l": float(robot.odometry.k_l),
            "wheel_base": float(robot.odometry.wheel_base),
        },
        "landmark_id": robot.landmark_id,
    }


_ANGLE_FIELDS = ("yaw", "tilt", "camera_pitch", "camera_yaw")


def _tolerance(t: CameraTolerance | LandmarkTolerance | RobotTolerance) -> dict[str, float]:
    """One item's tolerances, the angles' keys suffixed ``_rad``."""
    return {f"{k}_rad" if k in _ANGLE_FIELDS else k: float(v) for k, v in asdict(t).items()}


def _tolerances(t: Tolerances) -> dict[str, Any]:
    return {
        "truncation_sigma": float(t.truncation_sigma),
        "variance_factor": t.variance_factor,
        "cameras": {name: _tolerance(c) for name, c in t.cameras.items()},
        "landmarks": {str(lid): _tolerance(lm) for lid, lm in t.landmarks.items()},
        "robots": {name: _tolerance(r) for name, r in t.robots.items()},
    }


def scenario_to_dict(s: Scenario) -> dict[str, Any]:
    """A JSON-serialisable description of ``s`` (plain floats, ints, strings, lists; angles in rad)."""
    room = s.room
    return {
        "name": s.name,
        "source": s.source,
        "room": {
            "size": _floats(room.size),
            "height": float(room.height),
            "wall_thickness": float(room.wall_thickness),
            "walls": [
                {
                    "name": w.name,
                    "start": _floats(w.start),
                    "end": _floats(w.end),
                    "thickness": float(w.thickness),
                    "height": float(w.height),
                }
                for w in room.walls
            ],
        },
        "obstacles": [
            {"name": o.name, "polygon": [_floats(p) for p in o.polygon], "height": float(o.height)} for o in s.obstacles
        ],
        "cameras": [_overhead(c) for c in s.cameras],
        "landmarks": [
            {"id": int(lm.id), "pose": _floats(lm.pose), "height": float(lm.position[2]), "size": _floats(lm.size)}
            for lm in s.landmarks
        ],
        "robots": [_robot(r) for r in s.robots],
        "mission": {"start": _floats(s.mission.start), "goal": _floats(s.mission.goal)},
        "costs": {
            "overhead": [{"upto_rad": float(b.upto), "t_s": float(b.t)} for b in s.costs.overhead],
            "landmark": [{"upto_m": float(b.upto), "t_s": float(b.t)} for b in s.costs.landmark],
            "turn_s_per_rad": float(s.costs.turn_per_rad),
        },
        "sensor": {"overhead": asdict(s.overhead_sensor), "onboard": asdict(s.onboard_sensor)},
        "tolerances": _tolerances(s.tolerances),
    }


def _pose_text(pose: tuple[float, float, float]) -> str:
    return f"({pose[0]:.2f}, {pose[1]:.2f}, {math.degrees(pose[2]):.0f} deg)"


def _tolerance_text(t: CameraTolerance | LandmarkTolerance | RobotTolerance) -> str:
    """``"position 2 cm, yaw 1 deg"``: the non-zero tolerances of one item, in human units."""
    parts = {
        CameraTolerance: (
            ("position", "position_m", 100.0, "cm"),
            ("height", "height_m", 100.0, "cm"),
            ("yaw", "yaw", 180.0 / math.pi, "deg"),
            ("tilt", "tilt", 180.0 / math.pi, "deg"),
            ("focal", "focal_rel", 100.0, "%"),
            ("principal point", "principal_px", 1.0, "px"),
        ),
        LandmarkTolerance: (("position", "position_m", 100.0, "cm"), ("yaw", "yaw", 180.0 / math.pi, "deg")),
        RobotTolerance: (
            ("camera pitch", "camera_pitch", 180.0 / math.pi, "deg"),
            ("camera yaw", "camera_yaw", 180.0 / math.pi, "deg"),
            ("LEDs", "led_position_m", 100.0, "cm"),
        ),
    }[type(t)]
    text = ", ".join(
        f"{label} {getattr(t, key) * scale:.3g} {unit}" for label, key, scale, unit in parts if getattr(t, key)
    )
    return text or "exact"


def _tolerance_lines(t: Tolerances) -> list[str]:
    """Summary lines of the tolerances, items with the same tolerances on one line."""
    if t.exact:
        return ["tolerances: none (every installation is the design)"]
    lines = [f"tolerances (1 sigma, normal draws truncated at {t.truncation_sigma:g} sigma):"]
    for what, items in (("cameras", t.cameras), ("landmarks", t.landmarks), ("robots", t.robots)):
        groups: dict[str, list[str]] = {}
        for name, tol in items.items():
            groups.setdefault(_tolerance_text(tol), []).append(str(name))
        lines += [f"  {what} {', '.join(names)}: {text}" for text, names in groups.items()]
    return lines


def scenario_summary_text(s: Scenario) -> str:
    """A short human summary: room, cameras with lenses, landmark ids, robots, obstacles, mission.

    Human units: metres, millimetres for focal lengths, degrees for angles.
    """
    room = s.room
    walls = f", {len(room.walls)} interior wall{'s' if len(room.walls) != 1 else ''}" if room.walls else ""
    obstacle_names = ", ".join(o.name for o in s.obstacles)
    lines = [
        f"scenario {s.name!r} ({s.source})",
        f"room: {room.size[0]:g} x {room.size[1]:g} m, ceiling {room.height:g} m{walls}",
        f"obstacles: {len(s.obstacles)}" + (f" ({obstacle_names})" if s.obstacles else ""),
        f"cameras: {len(s.cameras)} overhead",
    ]
    for c in s.cameras:
        x, y, z = c.position
        lines.append(
            f"  {c.name}: at ({x:g}, {y:g}, {z:g}) m, {c.lens.model} lens "
            f"f = {c.lens.focal * 1e3:g} mm, "
            f"FOV {math.degrees(c.lens.fov):g} deg, {c.resolution[0]}x{c.resolution[1]} px"
        )
    ids = ", ".join(str(lm.id) for lm in s.landmarks)
    lines.append(f"landmarks: {len(s.landmarks)}" + (f" (ids {ids})" if s.landmarks else ""))
    lines.append(f"robots: {len(s.robots)}")
    for r in s.robots:
        tag = f", carries landmark {r.landmark_id}" if r.landmark_id is not None else ""
        size = f"{r.footprint[0]:g} x {r.footprint[1]:g} m"
        lines.append(f"  {r.name}: {size}, start {_pose_text(r.start)}{tag}")
    lines.append(f"mission: {_pose_text(s.mission.start)} -> {_pose_text(s.mission.goal)}")
    lines += _tolerance_lines(s.tolerances)
    return "\n".join(lines)
