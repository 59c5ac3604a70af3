"""The PyBullet world of a scenario: room, walls, obstacles, landmarks, robots with LEDs.

Poses are set kinematically (positioning needs no physics stepping). Each :class:`World` owns its own
PyBullet client (DIRECT, off-screen) and a temporary folder for generated meshes and textures; close
it (or use it as a context manager) to release both. A world is never pickled: worker processes build
their own.
"""

from __future__ import annotations

import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from sim.bullet import pybullet as p
from sim.frames import quaternion, rot_z
from sim.meshes import quad_obj_path, write_prism_obj
from sim.scenario.model import Landmark, Robot, Scenario
from sim.scenario.walls import sheet_axes

WALL_RGBA = [0.82, 0.80, 0.74, 1.0]
OBSTACLE_RGBA = [0.55, 0.45, 0.35, 1.0]
BODY_RGBA = [0.22, 0.25, 0.32, 1.0]
DECK_RGBA = [0.38, 0.38, 0.40, 1.0]
LED_OFF_RGBA = [0.62, 0.62, 0.58, 1.0]
LED_ON_RGBA = [1.0, 1.0, 0.96, 1.0]
MOUNT_RGBA = [0.10, 0.10, 0.10, 1.0]
GROUND_CLEARANCE = 0.04
LANDMARK_STANDOFF = 0.0001  # a printed sheet's face is this far in front of its wall (0.05 mm renders unmixed)
LANDMARK_PX_PER_M = 4000.0
ROBOT_LANDMARK_SIZE = (0.210, 0.297)  # an A4 sheet on a panel at the robot's rear, facing backwards
ROBOT_LANDMARK_CENTRE_Z = 0.5
ROBOT_LANDMARK_GAP = 0.005  # between the body's rear face and the sheet


@dataclass(frozen=True)
class Quad:
    """A textured quad in the world: its body and its corners (TL, TR, BR, BL as seen from the front)."""

    body: int
    corners: np.ndarray


@dataclass
class RobotBody:
    """A robot in the world: body id, the segmentation ids of its LED links, and its state."""

    spec: Robot
    body: int
    led_links: tuple[int, ...]
    pose: np.ndarray
    leds_on: np.ndarray = field(default_factory=lambda: np.zeros(4, dtype=bool))
    landmark_link: int | None = None

    @property
    def landmark_seg_id(self) -> int | None:
        """Segmentation value of the robot's landmark sheet (None without one)."""
        return None if self.landmark_link is None else self.body + ((self.landmark_link + 1) << 24)

    def landmark_centre_local(self) -> np.ndarray:
        """Centre of the robot's landmark sheet in the robot frame (x, y, z)."""
        return np.array([-self.spec.footprint[0] / 2 - ROBOT_LANDMARK_GAP, 0.0, ROBOT_LANDMARK_CENTRE_Z])

    def landmark_corners(self) -> np.ndarray:
        """World corners (TL, TR, BR, BL as seen from behind the robot) of its landmark sheet."""
        R = quad_frame(self.pose[2] + np.pi)
        c = self.landmark_centre_local()
        centre = np.array([*(self.pose[:2] + rot_z(self.pose[2])[:2, :2] @ c[:2]), c[2]])
        half = np.array([[-1, 1], [1, 1], [1, -1], [-1, -1]]) * np.array(ROBOT_LANDMARK_SIZE) / 2.0
        return centre + half @ R[:, :2].T

    @property
    def led_seg_ids(self) -> tuple[int, ...]:
        """Segmentation values (object + (link + 1) << 24) of the four LEDs."""
        return tuple(self.body + ((link + 1) << 24) for link in self.led_links)

    def led_positions(self) -> np.ndarray:
        """World positions (4, 3) of the LED diffuser centres."""
        local = self.spec.leds.positions()
        xy = (rot_z(self.pose[2])[:2, :2] @ local[:, :2].T).T + self.pose[:2]
        return np.column_stack([xy, local[:, 2]])


PARK_Z = -100.0
"""Height (m) where :meth:`World.park` puts a body out of every camera's view."""


def quad_frame(normal: float) -> np.ndarray:
    """Rotation of a vertical quad whose front faces the floor direction ``normal`` (columns: the
    quad's right, up and normal axes, as seen by a viewer in front of it)."""
    right, n = sheet_axes(normal)
    return np.column_stack([[*right, 0.0], [0.0, 0.0, 1.0], [*n, 0.0]])


class World:
    """A scenario built in its own PyBullet client."""

    def __init__(self, scenario: Scenario) -> None:
        self.scenario = scenario
        self.client = p.connect(p.DIRECT)
        self._tmp = tempfile.TemporaryDirectory(prefix="vispos-world-")
        self._textures: dict[str, int] = {}
        self.robots: dict[str, RobotBody] = {}
        self.landmark_quads: dict[int, Quad] = {}
        self._build_room()
        for lm in scenario.landmarks:
            self.landmark_quads[lm.id] = self._add_landmark(lm)
        for robot in scenario.robots:
            self.robots[robot.name] = self._add_robot(robot)
            self.set_robot_pose(robot.name, np.asarray(robot.start))

    # ----------------------------------------------------------------- lifecycle
    def close(self) -> None:
        """Disconnect the client and delete the generated files."""
        if self.client >= 0:
            p.disconnect(self.client)
            self.client = -1
            self._tmp.cleanup()

    def __enter__(self) -> World:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    def folder(self) -> Path:
        """The world's folder for generated meshes and textures."""
        return Path(self._tmp.name)

    # ----------------------------------------------------------------- state
    def set_robot_pose(self, name: str, pose: np.ndarray) -> None:
        """Place robot ``name`` at ``pose`` [x, y, theta] on the floor."""
        robot = self._robot(name)
        robot.pose = np.asarray(pose, dtype=float).copy()
        p.resetBasePositionAndOrientation(
            robot.body,
            [robot.pose[0], robot.pose[1], 0.0],
            quaternion(rot_z(robot.pose[2])),
            physicsClientId=self.client,
        )

    def set_leds(self, name: str, on: bool | list[bool] | np.ndarray) -> None:
        """Switch the LEDs of robot ``name`` on or off (one flag, or one per LED)."""
        robot = self._robot(name)
        state = np.broadcast_to(np.asarray(on, dtype=bool), (4,)).copy()
        for link, lit in zip(robot.led_links, state, strict=True):
            p.changeVisualShape(
                robot.body, link, rgbaColor=LED_ON_RGBA if lit else LED_OFF_RGBA, physicsClientId=self.client
            )
        robot.leds_on = state

    def emitters(self) -> dict[int, float]:
        """Segmentation id -> radiance of every LED that is switched on."""
        lit: dict[int, float] = {}
        for robot in self.robots.values():
            for seg_id, on in zip(robot.led_seg_ids, robot.leds_on, strict=True):
                if on:
                    lit[seg_id] = robot.spec.leds.radiance
        return lit

    def _robot(self, name: str) -> RobotBody:
        try:
            return self.robots[name]
        except KeyError:
            raise KeyError(f"no robot {name!r}; known: {', '.join(self.robots)}") from None

    # ----------------------------------------------------------------- textured quads
    def texture(self, image: np.ndarray, key: str) -> int:
        """Load an RGB uint8 ``image`` as a texture once per ``key`` (each load keeps its own copy)."""
        if key not in self._textures:
            path = self.folder / f"tex_{len(self._textures)}.png"
            cv2.imwrite(str(path), cv2.cvtColor(np.ascontiguousarray(image), cv2.COLOR_RGB2BGR))
            self._textures[key] = p.loadTexture(str(path), physicsClientId=self.client)
        return self._textures[key]

    def add_quad(
        self, image: np.ndarray, key: str, center: np.ndarray, R: np.ndarray, size: tuple[float, float]
    ) -> Quad:
        """A ``size`` (width, height) quad showing ``image`` upright on its front (+R[:, 2]) side."""
        vis = p.createVisualShape(
            p.GEOM_MESH, fileName=str(quad_obj_path()), meshScale=[size[0], size[1], 1.0], physicsClientId=self.client
        )
        body = p.createMultiBody(
            baseVisualShapeIndex=vis,
            basePosition=list(map(float, center)),
            baseOrientation=quaternion(R),
            physicsClientId=self.client,
        )
        p.changeVisualShape(
            body, -1, textureUniqueId=self.texture(image, key), rgbaColor=[1, 1, 1, 1], physicsClientId=self.client
        )
        half = np.array([[-1, 1], [1, 1], [1, -1], [-1, -1]]) * np.array(size) / 2.0
        corners = np.asarray(center) + half @ np.asarray(R)[:, :2].T
        return Quad(body, corners)

    def body_pose(self, body: int) -> tuple[tuple[float, ...], tuple[float, ...]]:
        """Position (m) and orientation quaternion (x, y, z, w) of a body."""
        pos, orn = p.getBasePositionAndOrientation(body, physicsClientId=self.client)
        return tuple(pos), tuple(orn)

    def set_body_pose(self, body: int, position: tuple[float, ...], orientation: tuple[float, ...]) -> None:
        """Move a body to ``position`` with ``orientation`` (as :meth:`body_pose` gives them)."""
        p.resetBasePositionAndOrientation(body, list(position), list(orientation), physicsClientId=self.client)

    def park(self, body: int) -> None:
        """Hide a body from every camera: move it to :data:`PARK_Z`, far beyond the renderer's far plane."""
        pos, orn = self.body_pose(body)
        self.set_body_pose(body, (pos[0], pos[1], PARK_Z), orn)

    def remove(self, body: int) -> None:
        """Remove a body (e.g. a calibration pattern) from the world."""
        p.removeBody(body, physicsClientId=self.client)

    # ----------------------------------------------------------------- building
    def _box(self, half: list[float], center: list[float], yaw: float, rgba: list[float]) -> int:
        vis = p.createVisualShape(p.GEOM_BOX, halfExtents=half, rgbaColor=rgba, physicsClientId=self.client)
        return p.createMultiBody(
            baseVisualShapeIndex=vis,
            basePosition=center,
            baseOrientation=quaternion(rot_z(yaw)),
            physicsClientId=self.client,
        )

    def _build_room(self) -> None:
        room = self.scenario.room
        sx, sy = room.size
        floor = floor_texture(sx, sy)
        self.add_quad(floor, "floor", np.array([sx / 2, sy / 2, 0.0]), np.eye(3), (sx, sy))
        t, h = room.wall_thickness, room.height
        for half, center in (
            ([sx / 2 + t, t / 2, h / 2], [sx / 2, -t / 2, h / 2]),
            ([sx / 2 + t, t / 2, h / 2], [sx / 2, sy + t / 2, h / 2]),
            ([t / 2, sy / 2, h / 2], [-t / 2, sy / 2, h / 2]),
            ([t / 2, sy / 2, h / 2], [sx + t / 2, sy / 2, h / 2]),
        ):
            self._box(half, center, 0.0, WALL_RGBA)
        for wall in room.walls:
            a, b = np.asarray(wall.start), np.asarray(wall.end)
            d = b - a
            mid = (a + b) / 2
            self._box(
                [float(np.hypot(*d)) / 2, wall.thickness / 2, wall.height / 2],
                [float(mid[0]), float(mid[1]), wall.height / 2],
                float(np.arctan2(d[1], d[0])),
                WALL_RGBA,
            )
        for i, obstacle in enumerate(self.scenario.obstacles):
            path = write_prism_obj(np.asarray(obstacle.polygon), obstacle.height, self.folder / f"obstacle_{i}.obj")
            vis = p.createVisualShape(
                p.GEOM_MESH, fileName=str(path), rgbaColor=OBSTACLE_RGBA, physicsClientId=self.client
            )
            p.createMultiBody(baseVisualShapeIndex=vis, physicsClientId=self.client)

    def _add_landmark(self, lm: Landmark) -> Quad:
        from vision.landmark.generator import render_landmark

        R = quad_frame(lm.normal)
        center = np.asarray(lm.position) + LANDMARK_STANDOFF * R[:, 2]
        return self.add_quad(render_landmark(lm.id, LANDMARK_PX_PER_M), f"landmark_{lm.id}", center, R, lm.size)

    def _add_robot(self, robot: Robot) -> RobotBody:
        length, width = robot.footprint
        body_h = robot.height - GROUND_CLEARANCE
        cl = self.client
        base = p.createVisualShape(
            p.GEOM_BOX,
            halfExtents=[length / 2, width / 2, body_h / 2],
            rgbaColor=BODY_RGBA,
            visualFramePosition=[0, 0, GROUND_CLEARANCE + body_h / 2],
            physicsClientId=cl,
        )
        links: list[tuple[int, list[float]]] = []
        radius = robot.leds.diameter / 2
        for xyz in robot.leds.positions():
            links.append(
                (
                    p.createVisualShape(p.GEOM_SPHERE, radius=radius, rgbaColor=LED_OFF_RGBA, physicsClientId=cl),
                    xyz.tolist(),
                )
            )
        deck = p.createVisualShape(
            p.GEOM_BOX,
            halfExtents=[length / 2 - 0.08, width / 2 - 0.08, 0.005],
            rgbaColor=DECK_RGBA,
            physicsClientId=cl,
        )
        links.append((deck, [0.0, 0.0, robot.height + 0.004]))
        cx, cy, cz = robot.camera.position
        mast_h = max(cz - robot.height - 0.03, 0.01)
        mast = p.createVisualShape(
            p.GEOM_BOX, halfExtents=[0.015, 0.015, mast_h / 2], rgbaColor=MOUNT_RGBA, physicsClientId=cl
        )
        links.append((mast, [cx - 0.05, cy, robot.height + mast_h / 2]))
        head = p.createVisualShape(p.GEOM_BOX, halfExtents=[0.03, 0.04, 0.03], rgbaColor=MOUNT_RGBA, physicsClientId=cl)
        links.append((head, [cx - 0.035, cy, cz]))
        orientations = [[0.0, 0.0, 0.0, 1.0]] * len(links)
        landmark_link = None
        if robot.landmark_id is not None:
            sheet = p.createVisualShape(
                p.GEOM_MESH, fileName=str(quad_obj_path()), meshScale=[*ROBOT_LANDMARK_SIZE, 1.0], physicsClientId=cl
            )
            landmark_link = len(links)
            links.append((sheet, [-length / 2 - ROBOT_LANDMARK_GAP, 0.0, ROBOT_LANDMARK_CENTRE_Z]))
            orientations = [*orientations, quaternion(quad_frame(np.pi))]
        n = len(links)
        body = p.createMultiBody(
            baseVisualShapeIndex=base,
            basePosition=[0, 0, 0],
            linkMasses=[0.0] * n,
            linkCollisionShapeIndices=[-1] * n,
            linkVisualShapeIndices=[v for v, _ in links],
            linkPositions=[pos for _, pos in links],
            linkOrientations=orientations,
            linkInertialFramePositions=[[0, 0, 0]] * n,
            linkInertialFrameOrientations=[[0, 0, 0, 1]] * n,
            linkParentIndices=[0] * n,
            linkJointTypes=[p.JOINT_FIXED] * n,
            linkJointAxis=[[0, 0, 1]] * n,
            physicsClientId=cl,
        )
        if landmark_link is not None:
            from vision.landmark.generator import render_landmark

            image = render_landmark(robot.landmark_id, LANDMARK_PX_PER_M)
            texture = self.texture(image, f"landmark_{robot.landmark_id}")
            p.changeVisualShape(
                body, landmark_link, textureUniqueId=texture, rgbaColor=[1, 1, 1, 1], physicsClientId=cl
            )
        return RobotBody(robot, body, (0, 1, 2, 3), np.asarray(robot.start, dtype=float), landmark_link=landmark_link)


def floor_texture(sx: float, sy: float, px_per_m: float = 100.0, tile: float = 0.5) -> np.ndarray:
    """A light grey tiled floor (RGB uint8), ``tile`` m tiles with 1 cm darker grout lines."""
    h, w = round(sy * px_per_m), round(sx * px_per_m)
    y, x = np.mgrid[0:h, 0:w] / px_per_m
    tiles = (np.floor(x / tile) * 7 + np.floor(y / tile) * 13) % 5
    grey = 0.66 + 0.02 * tiles
    grout = (np.mod(x, tile) < 0.01) | (np.mod(y, tile) < 0.01)
    grey = np.where(grout, 0.45, grey)
    return np.repeat((grey[::-1] * 255).astype(np.uint8)[:, :, None], 3, axis=2)
