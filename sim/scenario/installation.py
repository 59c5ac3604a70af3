"""Installations: the true world a built lab is, drawn from its scenario's tolerances (``docs/tolerances.md``).

A scenario is the NOMINAL design: what a user knows, and all the pipelines are told (plus what they calibrate).
An :class:`Installation` pairs it with one TRUE scenario, the same design with one draw of every build error its
``[tolerances]`` allow applied; the testbed renders the truth. Every error is a zero-mean normal of the
tolerance's standard deviation truncated at +-3 sigma (:func:`uncertainty.truncated.truncated_normal`).

Seeds and draw order. Installation ``index`` of ``seed`` derives from ``SeedSequence(seed, spawn_key=(index,))``;
each item draws from its own child ``SeedSequence(seed, spawn_key=(index, crc32(key)))``, ``key`` being
``"camera/<name>"``, ``"landmark/<id>"`` or ``"robot/<name>"``, so adding, removing or reordering items never
changes another item's draws (index 0 is an installation like any other). Within an item one unit draw is taken
per component, in this order, and scaled by its tolerance (a zero tolerance still takes its draw):

- overhead camera: x, y, z of the optical centre; yaw; tilt towards world +x, towards +y; relative focal length;
  principal point u, v;
- landmark: along its face (the tangent of its wall's or obstacle's face, ``sim.scenario.faces``), vertical;
  yaw of its normal;
- robot: on-board camera pitch, yaw; then x, y (robot frame) of each LED in ``LedLayout.positions`` order.

Applying them. A camera's position and yaw add; its tilt vector ``tilt * (cos az, sin az)`` (the floor direction
the optical axis leans to, ``sim.frames.overhead_rotation``) adds the two drawn components and is turned back into
(tilt, tilt_azimuth); the focal length is scaled by ``1 + d``; the principal offset adds. The declared tilt and
principal offset (e.g. a scenario's "true" mount) are part of the design: the draws add to them. A landmark moves
along its face and vertically and its normal turns by the drawn yaw; since a sheet cannot sink into its face it
pivots about the vertical edge that would, which moves its centre ``width / 2 * |sin yaw|`` out along the normal.
A robot's camera pitch and yaw add, and its LEDs carry the drawn offsets (``LedLayout.offsets``).
"""

from __future__ import annotations

import dataclasses
import math
import zlib
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from sim.scenario.faces import face_of
from sim.scenario.model import Landmark, OverheadCamera, Robot, Scenario
from sim.scenario.walls import sheet_axes
from uncertainty.se2 import wrap_angle
from uncertainty.truncated import truncated_normal

__all__ = ["Installation", "draw_installation", "nominal_installation", "standardised_draws"]

# item key, number of components -> unit draws (truncated normals, or zeros for the nominal installation)
_Draws = Callable[[str, int], np.ndarray]

SEED_RULE = (
    "item k of installation i: np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(i, "
    "zlib.crc32(k)))), k = 'camera/<name>', 'landmark/<id>' or 'robot/<name>'; one unit normal truncated "
    "at +-3 sigma per component (inverse CDF), in the order of docs/tolerances.md"
)


@dataclass(frozen=True)
class Installation:
    """One built lab: the ``nominal`` scenario (the design), its ``truth`` (the design with the drawn build
    errors applied), and those errors, ``deviations`` (JSON-ready, SI units named in the keys; per camera,
    landmark id and robot). ``seed`` and ``index`` are None for :func:`nominal_installation`."""

    seed: int | None
    index: int | None
    nominal: Scenario
    truth: Scenario
    deviations: dict[str, Any]

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready description: the scenario, seed, index, seed rule, truncation and the deviations."""
        return {
            "scenario": self.nominal.name,
            "source": self.nominal.source,
            "seed": self.seed,
            "index": self.index,
            "seed_rule": SEED_RULE if self.seed is not None else None,
            "truncation_sigma": float(self.nominal.tolerances.truncation_sigma),
            "variance_factor": self.nominal.tolerances.variance_factor,
            "deviations": self.deviations,
        }


def _item_generator(seed: int, index: int, key: str) -> np.random.Generator:
    return np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(index, zlib.crc32(key.encode()))))


def draw_installation(scenario: Scenario, seed: int, index: int) -> Installation:
    """Installation ``index`` of ``seed`` of ``scenario``: one truncated-normal draw of every build error its
    tolerances allow, in the module docstring's order; the same (seed, index) always gives the same truth."""
    for name, value in (("seed", seed), ("index", index)):
        if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < 0:
            raise ValueError(f"installation {name} must be an integer >= 0, got {value!r}")
    truth, deviations = _apply(scenario, _unit_draws(scenario, int(seed), int(index)))
    return Installation(seed=int(seed), index=int(index), nominal=scenario, truth=truth, deviations=deviations)


def nominal_installation(scenario: Scenario) -> Installation:
    """The exact installation: the truth is the design itself, every deviation zero."""
    _, deviations = _apply(scenario, lambda key, n: np.zeros(n))
    return Installation(seed=None, index=None, nominal=scenario, truth=scenario, deviations=deviations)


def _item_tolerances(scenario: Scenario) -> list[tuple[str, tuple[str, ...], np.ndarray]]:
    """Every item's draw key, the tolerance each of its components is drawn with (``"<table>.<key>"`` of
    ``[tolerances]``) and those tolerances (SI units, rad), in the module docstring's order."""
    tol = scenario.tolerances
    items: list[tuple[str, tuple[str, ...], np.ndarray]] = []
    for cam in scenario.cameras:
        t = tol.camera(cam.name)
        items.append(
            (
                f"camera/{cam.name}",
                ("cameras.position_m",) * 2
                + ("cameras.height_m", "cameras.yaw_deg")
                + ("cameras.tilt_deg",) * 2
                + ("lens.focal_rel",)
                + ("lens.principal_px",) * 2,
                np.array(
                    [
                        *(t.position_m, t.position_m, t.height_m, t.yaw, t.tilt, t.tilt),
                        *(t.focal_rel, t.principal_px, t.principal_px),
                    ]
                ),
            )
        )
    for lm in scenario.landmarks:
        t = tol.landmark(lm.id)
        items.append(
            (
                f"landmark/{lm.id}",
                ("landmarks.position_m",) * 2 + ("landmarks.yaw_deg",),
                np.array([t.position_m, t.position_m, t.yaw]),
            )
        )
    for robot in scenario.robots:
        t = tol.robot(robot.name)
        items.append(
            (
                f"robot/{robot.name}",
                ("robot_camera.pitch_deg", "robot_camera.yaw_deg") + ("leds.position_m",) * 8,
                np.array([t.camera_pitch, t.camera_yaw] + [t.led_position_m] * 8),
            )
        )
    return items


def _unit_draws(scenario: Scenario, seed: int, index: int) -> _Draws:
    c = scenario.tolerances.truncation_sigma
    return lambda key, n: truncated_normal(_item_generator(seed, index, key), n, c)


def standardised_draws(installation: Installation) -> dict[str, np.ndarray]:
    """The installation's build errors over their tolerances, pooled by tolerance (``"cameras.tilt_deg"``...,
    as :func:`_item_tolerances` names them; tolerances of 0 left out): unit truncated normals if the draw is
    what the tolerances say. Empty for the nominal installation."""
    if installation.seed is None or installation.index is None:
        return {}
    draws = _unit_draws(installation.nominal, installation.seed, installation.index)
    pooled: dict[str, list[float]] = {}
    for key, names, sigma in _item_tolerances(installation.nominal):
        for name, z, sd in zip(names, draws(key, len(names)), sigma, strict=True):
            if sd > 0.0:
                pooled.setdefault(name, []).append(float(z))
    return {name: np.asarray(v) for name, v in pooled.items()}


def _apply(scenario: Scenario, draws: _Draws) -> tuple[Scenario, dict[str, Any]]:
    """The true scenario and the deviations, from unit ``draws`` per item."""
    scaled = {key: draws(key, len(names)) * sigma for key, names, sigma in _item_tolerances(scenario)}
    cameras, landmarks, robots = [], [], []
    deviations: dict[str, Any] = {"cameras": {}, "landmarks": {}, "robots": {}}
    for cam in scenario.cameras:
        d = scaled[f"camera/{cam.name}"]
        cameras.append(_true_camera(cam, d))
        deviations["cameras"][cam.name] = {
            "position_m": d[0:3].tolist(),
            "yaw_rad": float(d[3]),
            "tilt_rad": d[4:6].tolist(),
            "focal_rel": float(d[6]),
            "principal_px": d[7:9].tolist(),
        }
    for lm in scenario.landmarks:
        d = scaled[f"landmark/{lm.id}"]
        landmarks.append(_true_landmark(scenario, lm, d))
        deviations["landmarks"][str(lm.id)] = {
            "along_wall_m": float(d[0]),
            "vertical_m": float(d[1]),
            "yaw_rad": float(d[2]),
        }
    for robot in scenario.robots:
        d = scaled[f"robot/{robot.name}"]
        robots.append(_true_robot(robot, d))
        deviations["robots"][robot.name] = {
            "camera_pitch_rad": float(d[0]),
            "camera_yaw_rad": float(d[1]),
            "led_offsets_m": d[2:].reshape(4, 2).tolist(),
        }
    truth = dataclasses.replace(scenario, cameras=tuple(cameras), landmarks=tuple(landmarks), robots=tuple(robots))
    return truth, deviations


def _true_camera(cam: OverheadCamera, d: np.ndarray) -> OverheadCamera:
    """``cam`` with deviations d = (x, y, z, yaw, tilt_x, tilt_y, focal_rel, principal_u, principal_v)."""
    tilt, azimuth = cam.tilt, cam.tilt_azimuth
    if d[4] != 0.0 or d[5] != 0.0:  # no draw: the declared mount as it is (its azimuth means nothing at tilt 0)
        lean = tilt * np.array([math.cos(azimuth), math.sin(azimuth)]) + d[4:6]
        tilt, azimuth = float(np.hypot(*lean)), math.atan2(lean[1], lean[0])
    return dataclasses.replace(
        cam,
        position=tuple(float(v) for v in np.asarray(cam.position) + d[0:3]),
        yaw=float(wrap_angle(cam.yaw + d[3])),
        tilt=tilt,
        tilt_azimuth=azimuth,
        lens=dataclasses.replace(cam.lens, focal=cam.lens.focal * (1.0 + float(d[6]))),
        principal_offset_px=tuple(float(v) for v in np.asarray(cam.principal_offset_px) + d[7:9]),
    )


def _true_landmark(scenario: Scenario, lm: Landmark, d: np.ndarray) -> Landmark:
    """``lm`` moved by d = (along its face, vertical, yaw), pivoting about its rear vertical edge."""
    face = face_of(scenario.room, scenario.obstacles, lm.position, lm.normal)
    if face is None:
        raise ValueError(f"landmark {lm.id} of scenario {scenario.name!r} hangs on no wall or obstacle face")
    out = sheet_axes(lm.normal)[1] * (lm.size[0] / 2.0 * abs(math.sin(d[2])))
    xy = np.asarray(lm.position[:2]) + d[0] * face.tangent + out
    return dataclasses.replace(
        lm,
        position=(float(xy[0]), float(xy[1]), float(lm.position[2] + d[1])),
        normal=float(wrap_angle(lm.normal + d[2])),
    )


def _true_robot(robot: Robot, d: np.ndarray) -> Robot:
    """``robot`` with deviations d = (camera pitch, camera yaw, LED offsets x1, y1, ..., x4, y4)."""
    cam = dataclasses.replace(
        robot.camera, pitch=robot.camera.pitch + float(d[0]), yaw=float(wrap_angle(robot.camera.yaw + d[1]))
    )
    offsets = np.asarray(robot.leds.offsets, dtype=float) + d[2:].reshape(4, 2)
    leds = dataclasses.replace(robot.leds, offsets=tuple((float(x), float(y)) for x, y in offsets))
    return dataclasses.replace(robot, camera=cam, leds=leds)
