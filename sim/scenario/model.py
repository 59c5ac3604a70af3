"""Typed, validated scenario objects (SI units inside: metres, radians, seconds).

A scenario file (TOML) is turned into these by :mod:`sim.scenario.load`; every other module reads
only these objects. They are frozen: a scenario does not change while it is simulated.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields

import numpy as np

from uncertainty.truncated import TRUNCATION_SIGMA, truncated_normal_variance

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

    Grey levels are on the 0-255 scale of the 8-bit output. ``centroid_offset_px`` (overhead) and
    ``edge_offset_px`` (on-board) declare the simulated camera's own systematic errors, measured against
    analytic ground truth (``docs/renderer.md``): the standard deviation of a small blob's centroid offset per
    axis and of a straight edge's perpendicular offset (pixels, fixed for a given view); the two-level error
    models count them as systematic (``sim.systematics``). A real camera has its own; 0: none declared.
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
    centroid_offset_px: float = 0.0
    edge_offset_px: float = 0.0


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
    """A planar landmark on a free face of a wall or an obstacle (``sim.scenario.faces``): ``position`` is its centre
    (x, y, z); ``normal`` the heading (rad) of its outward normal into the room; ``size`` (width, height) of the
    sheet (m)."""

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
    offsets: tuple[tuple[float, float], ...] = ((0.0, 0.0),) * 4

    def positions(self) -> np.ndarray:
        """LED centres in the robot frame, shape (4, 3), order (+x,+y), (+x,-y), (-x,-y), (-x,+y).

        ``offsets`` (4, 2) move each LED in the robot's x, y (m) off its rectangle corner: zero in a
        scenario (the design is symmetric), drawn in an installation's true robot (``docs/tolerances.md``).
        """
        a, b = self.rectangle[0] / 2.0, self.rectangle[1] / 2.0
        z = self.height
        corners = np.array([[a, b, z], [a, -b, z], [-a, -b, z], [-a, b, z]])
        corners[:, :2] += np.asarray(self.offsets, dtype=float)
        return corners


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
    """Differential-drive odometry noise (docs/odometry.md): variance k_r |ds_r|, k_l |ds_l| (m)."""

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
class CameraTolerance:
    """How far an overhead camera as built may differ from its drawing: one standard deviation of each
    installation error (normal draws truncated at ``Tolerances.truncation_sigma``, ``docs/tolerances.md``).

    ``position_m`` each horizontal axis of the optical centre, ``height_m`` its z (m); ``yaw`` about the
    vertical, ``tilt`` each of two orthogonal tilt components of the optical axis (world x, y) (rad);
    ``focal_rel`` the relative focal length error; ``principal_px`` each axis of the principal point (px).
    """

    position_m: float = 0.0
    height_m: float = 0.0
    yaw: float = 0.0
    tilt: float = 0.0
    focal_rel: float = 0.0
    principal_px: float = 0.0


@dataclass(frozen=True)
class LandmarkTolerance:
    """One standard deviation of a landmark's placement errors: ``position_m`` along its face and
    vertically, each (m); ``yaw`` of the sheet's normal about the vertical (rad)."""

    position_m: float = 0.0
    yaw: float = 0.0


@dataclass(frozen=True)
class RobotTolerance:
    """One standard deviation of a robot's build errors: its on-board camera mount's ``camera_pitch`` and
    ``camera_yaw`` (rad), and ``led_position_m`` each LED's position, each horizontal axis of the robot frame (m)."""

    camera_pitch: float = 0.0
    camera_yaw: float = 0.0
    led_position_m: float = 0.0


@dataclass(frozen=True)
class Tolerances:
    """A scenario's tolerances per item: overhead cameras by name, wall landmarks by id, robots by name.

    A loaded scenario lists every item (the table's defaults filled in); an item missing from a dict (e.g. a
    scenario built in code) is exact, as :meth:`camera`, :meth:`landmark` and :meth:`robot` return.
    """

    cameras: dict[str, CameraTolerance] = field(default_factory=dict)
    landmarks: dict[int, LandmarkTolerance] = field(default_factory=dict)
    robots: dict[str, RobotTolerance] = field(default_factory=dict)
    truncation_sigma: float = TRUNCATION_SIGMA

    def camera(self, name: str) -> CameraTolerance:
        """Tolerances of overhead camera ``name`` (zero when not listed)."""
        return self.cameras.get(name, CameraTolerance())

    def landmark(self, landmark_id: int) -> LandmarkTolerance:
        """Tolerances of wall landmark ``landmark_id`` (zero when not listed)."""
        return self.landmarks.get(landmark_id, LandmarkTolerance())

    def robot(self, name: str) -> RobotTolerance:
        """Tolerances of robot ``name`` (zero when not listed)."""
        return self.robots.get(name, RobotTolerance())

    @property
    def variance_factor(self) -> float:
        """Variance of the draws over the squared tolerance: 0.97334 for the truncation at 3 sigma
        (:data:`uncertainty.truncated.TRUNCATED_NORMAL_VARIANCE`)."""
        return truncated_normal_variance(self.truncation_sigma)

    @property
    def exact(self) -> bool:
        """Whether every tolerance is zero (every installation is the drawing)."""
        items = (*self.cameras.values(), *self.landmarks.values(), *self.robots.values())
        return not any(any(getattr(t, f.name) for f in fields(t)) for t in items)


@dataclass(frozen=True)
class Scenario:
    """A whole validated scenario: the NOMINAL design, with the ``tolerances`` of how a built room may
    differ from it (one drawn installation's true scenario: ``sim.scenario.installation``)."""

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
    tolerances: Tolerances = field(default_factory=Tolerances)

    def camera(self, name: str) -> OverheadCamera:
        """The overhead camera called ``name``; KeyError lists the known names."""
        for cam in self.cameras:
            if cam.name == name:
                return cam
        raise KeyError(
            f"no overhead camera {name!r} in scenario {self.name!r}; known: {', '.join(c.name for c in self.cameras)}"
        )

    def robot(self, name: str | None = None) -> Robot:
        """The robot called ``name`` (the first robot when ``name`` is None)."""
        if name is None:
            return self.robots[0]
        for robot in self.robots:
            if robot.name == name:
                return robot
        raise KeyError(f"no robot {name!r} in scenario {self.name!r}; known: {', '.join(r.name for r in self.robots)}")

    def landmark(self, landmark_id: int) -> Landmark:
        """The landmark with ``landmark_id``."""
        for lm in self.landmarks:
            if lm.id == landmark_id:
                return lm
        raise KeyError(f"no landmark {landmark_id} in scenario {self.name!r}")
