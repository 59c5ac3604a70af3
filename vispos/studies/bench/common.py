"""What every ``vispos bench`` command shares: the machine record beside each result, the robot placed at an
angle off a camera's axis, and the ``--json`` target checked before a long run and written atomically after it."""

from __future__ import annotations

import math
import os
import platform
from importlib import metadata
from pathlib import Path
from typing import Any

import numpy as np

from sim.groundtruth import to_camera
from sim.placement import footprint, pose_off_axis
from sim.scenario import Scenario
from vision.atomic import write_files_atomically
from vispos.files import ensure_parent, json_bytes

__all__ = ["check_json_target", "machine_info", "robot_off_axis", "write_result"]


def machine_info() -> dict[str, Any]:
    """CPU count, Python and PyBullet versions and the platform, recorded beside every benchmark result."""
    try:
        pybullet_version = metadata.version("pybullet")
    except metadata.PackageNotFoundError:
        pybullet_version = "unknown"
    return {
        "cpu_count": os.cpu_count(),
        "python": platform.python_version(),
        "pybullet": pybullet_version,
        "platform": platform.platform(),
    }


def robot_off_axis(scenario: Scenario, fisheye: Any, robot: str, angle_deg: float) -> tuple[np.ndarray, np.ndarray]:
    """A free robot pose whose centre (at LED height) is ``angle_deg`` off the camera's optical axis, clear of
    the other robots' start poses, and the true image position of that centre."""
    spec = scenario.robot(robot)
    others = [footprint(r, np.asarray(r.start)) for r in scenario.robots if r.name != robot]
    pose = pose_off_axis(scenario, spec, fisheye.R_wc, fisheye.t_wc, math.radians(angle_deg), others=others)
    point = np.array([pose[0], pose[1], spec.leds.height])
    return pose, fisheye.projection.project(to_camera(point, fisheye.R_wc, fisheye.t_wc))


def check_json_target(json_path: str | None) -> None:
    """Fail before a long benchmark if ``--json`` names a folder; create the parent folders."""
    if json_path is not None:
        if Path(json_path).is_dir():
            raise ValueError(f"--json {json_path!r} is a folder; give a file name")
        ensure_parent(Path(json_path))


def write_result(result: dict[str, Any], json_path: str | None) -> None:
    """Write a benchmark result atomically as JSON to ``json_path``, if given."""
    if json_path is not None:
        write_files_atomically([(Path(json_path), json_bytes(result))])
