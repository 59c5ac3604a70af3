"""Typed, validated scenario objects (SI units inside: metres, radians, seconds).

A scenario file (TOML) is turned into these by :mod:`sim.scenario.load`; every other module reads
only these objects. They are frozen: a scenario does not change while it is simulated.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

LENS_MODELS = ("equidistant", "equisolid", "stereographic", "orthographic", "gnomonic", "kannala_brandt")


@dataclass(frozen=True)
class Wall:
    """An interior wall: a straight segment with thickness and height (outer walls are implicit)."""

    name: str
    start: tuple[float, float]
    end: tuple[float, float]
    thickness: float
    height: float


@dataclass(frozen=True)
class Room:
    """Rectangular room with its origin at a floor corner; outer walls bound [0, sx] x [0, sy]."""

    size: tuple[float, float]
    height: float
    wall_thickness: float
    walls: tuple[Wall, ...] = ()


@dataclass(frozen=True)
class Obstacle:
    """A vertical prism over a simple polygon (counter-clockwise vertices, m)."""

    name: str
    polygon: tuple[tuple[float, float], ...]
    height: float


@dataclass(frozen=True)
class Lens:
    """A radial lens mapping r(theta) (see :mod:`vision.lens`).

    ``k`` holds the Kannala-Brandt coefficients k1..k4 (zeros for the other models), ``fov`` is the
    full field-of-view angle (rad) beyond which the image is dark.
    """

    model: str
    focal: float
    fov: float
    k: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)


@dataclass(frozen=True)
class SensorEffects:
    """Seeded sensor model applied to a clean render (see :mod:`sim.sensor`).

    Grey levels are on the 0-255 scale of the 8-bit output.
    """

    grey: bool = True
    illumination_amplitude: float = 0.25
    illumination_scale: float = 0.6
    illumination_pair_change: float = 0.05
    vignetting: float = 0.25
    exposure: float = 0.85
    shot_noise_gain: float = 0.08
    read_noise_sigma: float = 1.5
    blur_sigma_px: float = 0.6


@dataclass(frozen=True)
class OverheadCamera:
    """A ceiling-mounted fish-eye camera looking down.

    ``yaw`` turns the image u axis from world +x about the vertical; the mount tilt rotates the optical
    axis away from the vertical by ``tilt`` towards the floor direction ``tilt_azimuth`` (world frame).
    ``principal_offset_px`` shifts the true principal point from the CCD centre. Frames are rendered
    ``supersample`` times finer and area-averaged; the region of every LED in view ``led_supersample`` times
    finer (:meth:`sim.testbed.Testbed.overhead_clean`; equal to ``supersample``: off).
    """

    name: str
    position: tuple[float, float, float]
    yaw: float
    lens: Lens
    resolution: tuple[int, int]
    ccd_size: tuple[float, float]
    tilt: float = 0.0
    tilt_azimuth: float = 0.0
    principal_offset_px: tuple[float, float] = (0.0, 0.0)
    supersample: int = 2
    led_supersample: int = 2

    @property
    def pixel_pitch(self) -> tuple[float, float]:
        """Physical size of one pixel (m) in u and v."""
        return (self.ccd_size[0] / self.resolution[0], self.ccd_size[1] / self.resolution[1])


@dataclass(frozen=True)
class Landmark:
    """A planar landmark: ``position`` is its centre (x, y, z); ``normal`` the heading (rad) of its
    outward normal into the room; ``size`` (width, height) of the sheet (m)."""

    id: int
    position: tuple[float, float, float]
    normal: float
    size: tuple[float, float]

    @property
    def pose(self) -> np.ndarray:
        """Planar pose [x, y, theta] with theta the direction of the normal (paper eq. 12-13, X_L)."""
        return np.array([self.position[0], self.position[1], self.normal])


@dataclass(frozen=True)
class LedLayout:
    """Four LED diffusers at the corners of a rectangle centred on the robot's centre.

    ``rectangle`` is (length along the robot's x, width along its y); ``height`` is the height of the
    diffuser centres above the floor; ``radiance`` is the emitted radiance relative to a white
    diffuse surface under full scene light (values > 1 saturate the camera).
    """

    rectangle: tuple[float, float]
    height: float
    diameter: float
    radiance: float = 4.0

    def positions(self) -> np.ndarray:
        """LED centres in the robot frame, shape (4, 3), order (+x,+y), (+x,-y), (-x,-y), (-x,+y)."""
        a, b = self.rectangle[0] / 2.0, self.rectangle[1] / 2.0
        z = self.height
        return np.array([[a, b, z], [a, -b, z], [-a, -b, z], [-a, b, z]])


@dataclass(frozen=True)
class OnboardCamera:
    """A pinhole camera fixed to the robot: ``position`` (x, y, z) in the robot frame, ``yaw`` its
    facing relative to the robot heading, ``pitch`` positive up (rad). Frames are rendered ``supersample``
    times finer and area-averaged; the region of every landmark sheet in view is rendered on a turned
    lattice ``landmark_supersample`` times finer (:mod:`sim.regions`; equal to ``supersample``: off)."""

    resolution: tuple[int, int]
    ccd_size: tuple[float, float]
    focal: float
    position: tuple[float, float, float]
    yaw: float = 0.0
    pitch: float = 0.0
    supersample: int = 2
    landmark_supersample: int = 2

    @property
    def pixel_pitch(self) -> tuple[float, float]:
        """Physical size of one pixel (m) in u and v."""
        return (self.ccd_size[0] / self.resolution[0], self.ccd_size[1] / self.resolution[1])


@dataclass(frozen=True)
class Odometry:
    """Differential-drive odometry noise (DESIGN.md 7.2): variance k_r |ds_r|, k_l |ds_l| (m)."""

    k_r: float
    k_l: float
    wheel_base: float


@dataclass(frozen=True)
class Robot:
    """A Labmate-like robot: rectangular body ``footprint`` (length, width) and ``height`` (m)."""

    name: str
    footprint: tuple[float, float]
    height: float
    leds: LedLayout
    camera: OnboardCamera
    odometry: Odometry
    start: tuple[float, float, float]
    landmark_id: int | None = None


@dataclass(frozen=True)
class CostBand:
    """One row of the positioning cost table: actions up to ``upto`` (rad off the optical axis for
    overhead cameras, m of distance for landmarks) cost ``t`` seconds."""

    upto: float
    t: float


@dataclass(frozen=True)
class CostTable:
    """Seconds spent per positioning action by type and by position relative to the aid (paper 5.2)."""

    overhead: tuple[CostBand, ...]
    landmark: tuple[CostBand, ...]
    turn_per_rad: float = 0.0


@dataclass(frozen=True)
class Mission:
    """Nominal start and goal poses [x, y, theta] for planning."""

    start: tuple[float, float, float]
    goal: tuple[float, float, float]


@dataclass(frozen=True)
class Scenario:
    """A whole validated scenario."""

    name: str
    source: str
    room: Room
    obstacles: tuple[Obstacle, ...]
    cameras: tuple[OverheadCamera, ...]
    landmarks: tuple[Landmark, ...]
    robots: tuple[Robot, ...]
    mission: Mission
    costs: CostTable
    overhead_sensor: SensorEffects = field(default_factory=SensorEffects)
    onboard_sensor: SensorEffects = field(default_factory=lambda: SensorEffects(grey=False))

    def camera(self, name: str) -> OverheadCamera:
        """The overhead camera called ``name``; KeyError lists the known names."""
        for cam in self.cameras:
            if cam.name == name:
                return cam
        raise KeyError(f"no overhead camera {name!r} in scenario {self.name!r}; known: "
                       f"{', '.join(c.name for c in self.cameras)}")

    def robot(self, name: str | None = None) -> Robot:
        """The robot called ``name`` (the first robot when ``name`` is None)."""
        if name is None:
            return self.robots[0]
        for robot in self.robots:
            if robot.name == name:
                return robot
        raise KeyError(f"no robot {name!r} in scenario {self.name!r}; known: "
                       f"{', '.join(r.name for r in self.robots)}")

    def landmark(self, landmark_id: int) -> Landmark:
        """The landmark with ``landmark_id``."""
        for lm in self.landmarks:
            if lm.id == landmark_id:
                return lm
        raise KeyError(f"no landmark {landmark_id} in scenario {self.name!r}")
