"""Load and validate a scenario TOML file into the frozen objects of :mod:`sim.scenario.model`.

TOML units: lengths in metres; angles in degrees in keys ending ``_deg``; CCD sizes and focal lengths
in millimetres in keys ending ``_mm``; times in seconds in keys ending ``_s``. The objects returned are
in SI units (m, rad, s); pose and heading angles are wrapped to (-pi, pi].

Besides the types and ranges of single values, the geometry is checked: everything lies in the room, every
landmark hangs on a free face of a wall or an obstacle (:mod:`sim.scenario.faces`), facing out of it, with its whole
sheet on it and clear of every other sheet, and the ``[tolerances]`` (one standard deviation of each build error,
``docs/tolerances.md``) keep cameras in the room, sheets on their faces and LEDs on their robots at 3 sigma.

Every problem is reported as a :class:`ScenarioError` with one line ``"<file>: <key.path>: <problem>"``;
the first problem found (in file order, roughly) is the one raised. Unknown keys are errors at every
level, with a suggestion for near misses, so that a typo never passes silently.

The reading is driven by two small pieces: ``_KEYS``, the allowed keys of each kind of table, and
``_Node``, a typed reader over one table that knows its key path for error messages.
"""

from __future__ import annotations

import difflib
import importlib.resources
import math
import re
import tomllib
import unicodedata
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

from sim.scenario.faces import face_of, nearest_face
from sim.scenario.geometry import (
    counter_clockwise,
    footprint_corners,
    point_in_polygon,
    polygon_problem,
    polygons_overlap,
)
from sim.scenario.model import (
    LENS_MODELS,
    CameraTolerance,
    CostBand,
    CostTable,
    Landmark,
    LandmarkTolerance,
    LedLayout,
    Lens,
    Mission,
    Obstacle,
    Odometry,
    OnboardCamera,
    OverheadCamera,
    Robot,
    RobotTolerance,
    Room,
    Scenario,
    SensorEffects,
    Tolerances,
    Wall,
)
from sim.scenario.walls import WallFace, wall_polygon
from uncertainty.se2 import wrap_angle
from uncertainty.truncated import TRUNCATION_SIGMA
from vision.lens import RadialLens

__all__ = ["ScenarioError", "default_scenario_path", "load_scenario", "loads_scenario"]

_EPS = 1e-9  # tolerance (m) for "on the boundary" tests
_MAX_SUPERSAMPLE = 8
_MAX_REGION_SUPERSAMPLE = 16
_MAX_ROOM_M = 1000.0  # the largest room side and height (m): PyBullet's world and the renderers stay finite
_RESOLUTION_PX = (16, 16384)  # the smallest and largest image side (pixels) a camera may have
_ONBOARD_REACH_M = 0.25  # how far (m) an on-board camera may sit outside its robot's footprint


class ScenarioError(ValueError):
    """An invalid scenario: ``str(err)`` is one line ``"<file>: <key.path>: <problem>"``.

    The parts are also available as ``source``, ``path`` (empty for the top level) and ``problem``.
    """

    def __init__(self, source: str, path: str, problem: str) -> None:
        self.source = source
        self.path = path
        self.problem = problem
        where = f"{source}: {path}" if path else source
        super().__init__(f"{where}: {problem}")

    def __reduce__(self) -> tuple[type[ScenarioError], tuple[str, str, str]]:
        return (type(self), (self.source, self.path, self.problem))


# --------------------------------------------------------------------------------------------------
# Schema: the allowed keys of each kind of table.

_SENSOR_KEYS = (
    "grey",
    "illumination_amplitude",
    "illumination_scale",
    "illumination_pair_change",
    "vignetting",
    "exposure",
    "shot_noise_gain",
    "read_noise_sigma",
    "blur_sigma_px",
    "centroid_offset_px",
    "edge_offset_px",
)

_KEYS: dict[str, tuple[str, ...]] = {
    "root": (
        "scenario",
        "room",
        "obstacles",
        "cameras",
        "landmarks",
        "robots",
        "mission",
        "costs",
        "sensor",
        "tolerances",
    ),
    "scenario": ("name", "description"),
    "room": ("size", "height", "wall_thickness", "walls"),
    "wall": ("name", "start", "end", "thickness", "height"),
    "obstacle": ("name", "polygon", "height"),
    "camera": (
        "name",
        "position",
        "yaw_deg",
        "tilt_deg",
        "tilt_azimuth_deg",
        "resolution",
        "ccd_size_mm",
        "supersample",
        "led_supersample",
        "principal_offset_px",
        "lens",
    ),
    "lens": ("model", "focal_mm", "fov_deg", "k"),
    "landmark": ("id", "position", "height", "normal_deg", "size"),
    "robot": ("name", "footprint", "height", "start", "landmark_id", "leds", "camera", "odometry"),
    "leds": ("rectangle", "height", "diameter", "radiance"),
    "onboard_camera": (
        "resolution",
        "ccd_size_mm",
        "focal_mm",
        "position",
        "yaw_deg",
        "pitch_deg",
        "supersample",
        "landmark_supersample",
    ),
    "odometry": ("k_r", "k_l", "wheel_base"),
    "mission": ("start", "goal"),
    "costs": ("overhead", "landmark", "turn_s_per_rad"),
    "overhead_band": ("upto_deg", "t_s"),
    "landmark_band": ("upto_m", "t_s"),
    "sensor": ("overhead", "onboard"),
    "sensor_effects": _SENSOR_KEYS,
    "tolerances": ("cameras", "lens", "landmarks", "robot_camera", "leds"),
    "tol_cameras": ("position_m", "height_m", "yaw_deg", "tilt_deg"),
    "tol_lens": ("focal_rel", "principal_px"),
    "tol_landmarks": ("position_m", "yaw_deg"),
    "tol_robot_camera": ("pitch_deg", "yaw_deg"),
    "tol_leds": ("position_m",),
}

# Bounds of the SensorEffects numbers: key -> keyword bounds for _Node.number.
_SENSOR_BOUNDS: dict[str, dict[str, float]] = {
    "illumination_amplitude": {"ge": 0.0},
    "illumination_scale": {"gt": 0.0},
    "illumination_pair_change": {"ge": 0.0},
    "vignetting": {"ge": 0.0, "le": 1.0},
    "exposure": {"gt": 0.0},
    "shot_noise_gain": {"ge": 0.0},
    "read_noise_sigma": {"ge": 0.0},
    "blur_sigma_px": {"ge": 0.0},
    "centroid_offset_px": {"ge": 0.0, "lt": 5.0},
    "edge_offset_px": {"ge": 0.0, "lt": 5.0},
}

_REQUIRED: Any = object()


# --------------------------------------------------------------------------------------------------
# Value checks shared by the reader methods.


def _describe(value: Any) -> str:
    """A TOML-flavoured description of a value's type, for 'must be X, got Y' messages."""
    if isinstance(value, bool):
        return f"a boolean ({str(value).lower()})"
    if isinstance(value, int | float):
        return f"a number ({value!r})"
    if isinstance(value, str):
        return f"a string ({value!r})"
    if isinstance(value, list):
        return f"an array of {len(value)}"
    if isinstance(value, dict):
        return "a table"
    return f"a date/time ({value})"


def _g(x: float) -> str:
    return f"{x:g}"


def _range_text(gt: float | None, ge: float | None, lt: float | None, le: float | None) -> str:
    lo = (f"({_g(gt)}" if gt is not None else f"[{_g(ge)}") if (gt is not None or ge is not None) else None
    hi = (f"{_g(lt)})" if lt is not None else f"{_g(le)}]") if (lt is not None or le is not None) else None
    if lo and hi:
        return f"in {lo}, {hi}"
    if lo:
        return f"> {_g(gt)}" if gt is not None else f">= {_g(ge)}"
    return f"< {_g(lt)}" if lt is not None else f"<= {_g(le)}"


def _check_number(
    src: str,
    path: str,
    value: Any,
    *,
    integer: bool = False,
    gt: float | None = None,
    ge: float | None = None,
    lt: float | None = None,
    le: float | None = None,
) -> float:
    """``value`` as a finite number (an int when ``integer``) within the given bounds."""
    if integer:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ScenarioError(src, path, f"must be an integer, got {_describe(value)}")
    elif isinstance(value, bool) or not isinstance(value, int | float):
        raise ScenarioError(src, path, f"must be a number, got {_describe(value)}")
    if not math.isfinite(value):
        raise ScenarioError(src, path, f"must be finite, got {value!r}")
    if (
        (gt is not None and not value > gt)
        or (ge is not None and not value >= ge)
        or (lt is not None and not value < lt)
        or (le is not None and not value <= le)
    ):
        raise ScenarioError(src, path, f"must be {_range_text(gt, ge, lt, le)}, got {value!r}")
    return value if integer else float(value)


def _check_vec(src: str, path: str, value: Any, n: int, **bounds: Any) -> tuple:
    """``value`` as a tuple of exactly ``n`` numbers, each checked by :func:`_check_number`."""
    if not isinstance(value, list) or len(value) != n:
        raise ScenarioError(src, path, f"must be an array of {n} numbers, got {_describe(value)}")
    return tuple(_check_number(src, f"{path}[{i}]", v, **bounds) for i, v in enumerate(value))


def _rad(deg: float) -> float:
    return float(wrap_angle(math.radians(deg)))


def _mm(values: Iterable[float]) -> tuple[float, ...]:
    return tuple(v * 1e-3 for v in values)


class _Node:
    """A typed reader over one TOML table at key path ``path`` of file ``src``.

    Unknown keys are rejected when the node is made (before any missing-key error, so that a typo is
    reported as such, with a suggestion). Each reader method takes the key and validates its value.
    """

    def __init__(self, src: str, path: str, data: dict[str, Any], keys: Sequence[str]) -> None:
        self.src, self.path, self.data, self.keys = src, path, data, tuple(keys)
        for key in data:
            if key not in self.keys:
                close = difflib.get_close_matches(key, self.keys, n=1)
                hint = f"did you mean {close[0]!r}?" if close else f"allowed: {', '.join(self.keys)}"
                raise self.error(None, f"unknown key {key!r} ({hint})")

    def sub(self, key: str) -> str:
        """Key path of ``key`` inside this table."""
        return f"{self.path}.{key}" if self.path else key

    def error(self, key: str | None, problem: str) -> ScenarioError:
        """An error about ``key`` (or the whole table when None)."""
        return ScenarioError(self.src, self.path if key is None else self.sub(key), problem)

    def has(self, key: str) -> bool:
        """Whether ``key`` is present."""
        return key in self.data

    def _get(self, key: str, default: Any) -> Any:
        assert key in self.keys, f"schema for {self.path!r} lacks {key!r}"
        if key in self.data:
            return self.data[key]
        if default is _REQUIRED:
            raise self.error(None, f"missing key {key!r}")
        return default

    def number(self, key: str, *, default: Any = _REQUIRED, positive: bool = False, **bounds: Any) -> float:
        """A finite number (int or float, never bool); ``positive`` means > 0."""
        value = self._get(key, default)
        if key not in self.data:
            return value
        if positive:
            bounds["gt"] = 0.0
        return _check_number(self.src, self.sub(key), value, **bounds)

    def integer(self, key: str, *, default: Any = _REQUIRED, **bounds: Any) -> int:
        """An integer (never bool) within bounds."""
        value = self._get(key, default)
        if key not in self.data:
            return value
        return int(_check_number(self.src, self.sub(key), value, integer=True, **bounds))

    def boolean(self, key: str, *, default: Any = _REQUIRED) -> bool:
        """A TOML boolean."""
        value = self._get(key, default)
        if key in self.data and not isinstance(value, bool):
            raise self.error(key, f"must be a boolean (true/false), got {_describe(value)}")
        return value

    def string(self, key: str, *, default: Any = _REQUIRED, choices: Sequence[str] | None = None) -> str:
        """A non-empty string, one of ``choices`` when given."""
        value = self._get(key, default)
        if key not in self.data:
            return value
        if not isinstance(value, str):
            raise self.error(key, f"must be a string, got {_describe(value)}")
        if not value.strip():
            raise self.error(key, "must not be empty")
        bad = next((c for c in value if unicodedata.category(c).startswith("C")), None)
        if bad is not None:
            raise self.error(key, f"must not contain control characters, got {value!r} (U+{ord(bad):04X})")
        if choices is not None and value not in choices:
            close = difflib.get_close_matches(value, choices, n=1)
            hint = f" (did you mean {close[0]!r}?)" if close else ""
            raise self.error(key, f"must be one of {', '.join(choices)}; got {value!r}{hint}")
        return value

    def vec(self, key: str, n: int, *, default: Any = _REQUIRED, positive: bool = False, **bounds: Any) -> tuple:
        """Exactly ``n`` numbers (ints with ``integer=True``); ``positive`` means each > 0."""
        value = self._get(key, default)
        if key not in self.data:
            return value
        if positive:
            bounds["gt"] = 0
        return _check_vec(self.src, self.sub(key), value, n, **bounds)

    def points(self, key: str, *, min_count: int) -> list[tuple[float, float]]:
        """An array of at least ``min_count`` [x, y] points."""
        value = self._get(key, _REQUIRED)
        if not isinstance(value, list):
            raise self.error(key, f"must be an array of [x, y] points, got {_describe(value)}")
        if len(value) < min_count:
            raise self.error(key, f"needs at least {min_count} points, got {len(value)}")
        return [_check_vec(self.src, f"{self.sub(key)}[{i}]", p, 2) for i, p in enumerate(value)]

    def table(self, key: str, kind: str, *, default: Any = _REQUIRED) -> _Node:
        """The sub-table ``key``, read with the schema ``_KEYS[kind]`` (empty when absent with a default)."""
        value = self._get(key, default)
        if not isinstance(value, dict):
            raise self.error(key, f"must be a table, got {_describe(value)}")
        return _Node(self.src, self.sub(key), value, _KEYS[kind])

    def tables(self, key: str, kind: str, *, min_count: int = 0, required: bool = True) -> list[_Node]:
        """The array of tables ``key`` (``[[key]]`` or an array of inline tables)."""
        value = self._get(key, _REQUIRED if required else [])
        if not isinstance(value, list):
            raise self.error(key, f"must be an array of tables ([[{self.sub(key)}]]), got {_describe(value)}")
        if len(value) < min_count:
            raise self.error(
                key, f"needs at least {min_count} entr{'y' if min_count == 1 else 'ies'}, got {len(value)}"
            )
        nodes = []
        for i, item in enumerate(value):
            path = f"{self.sub(key)}[{i}]"
            if not isinstance(item, dict):
                raise ScenarioError(self.src, path, f"must be a table, got {_describe(item)}")
            nodes.append(_Node(self.src, path, item, _KEYS[kind]))
        return nodes


class _Unique:
    """Registry that rejects a value seen before, naming both places."""

    def __init__(self, src: str, what: str) -> None:
        self.src, self.what, self.seen = src, what, {}

    def add(self, value: Any, path: str) -> None:
        if value in self.seen:
            raise ScenarioError(self.src, path, f"duplicate {self.what} {value!r} (also {self.seen[value]})")
        self.seen[value] = path


# --------------------------------------------------------------------------------------------------
def _footprint_problem(
    size: Sequence[float], pose: Sequence[float], room: Room, obstacles: Sequence[Obstacle]
) -> str | None:
    """Why a robot of footprint ``size`` cannot stand at ``pose`` (outside the room, on an obstacle or an
    interior wall), or None."""
    corners = footprint_corners(size, pose)
    at = f"a {_g(size[0])} x {_g(size[1])} m robot at ({_g(pose[0])}, {_g(pose[1])})"
    if not all(-_EPS <= x <= room.size[0] + _EPS and -_EPS <= y <= room.size[1] + _EPS for x, y in corners):
        return f"{at} sticks out of {_room_text(room)}"
    for ob in obstacles:
        if polygons_overlap(corners, ob.polygon):
            return f"{at} stands on obstacle {ob.name!r}"
    for wall in room.walls:
        if polygons_overlap(corners, [tuple(v) for v in wall_polygon(wall)]):
            return f"{at} stands on wall {wall.name!r}"
    return None


def _room_text(room: Room) -> str:
    return f"the room [0, {_g(room.size[0])}] x [0, {_g(room.size[1])}]"


def _check_on_floor(n: _Node, key: str, xy: Sequence[float], room: Room, *, strict: bool) -> None:
    """``xy`` inside the room's floor rectangle (strictly, or with the boundary allowed)."""
    sx, sy = room.size
    if strict:
        ok = 0.0 < xy[0] < sx and 0.0 < xy[1] < sy
    else:
        ok = -_EPS <= xy[0] <= sx + _EPS and -_EPS <= xy[1] <= sy + _EPS
    if not ok:
        where = "strictly inside" if strict else "inside"
        raise n.error(key, f"({_g(xy[0])}, {_g(xy[1])}) must be {where} {_room_text(room)}")


# --------------------------------------------------------------------------------------------------
# Readers, one per kind of table.


def _read_room(n: _Node) -> Room:
    sx, sy = n.vec("size", 2, positive=True, le=_MAX_ROOM_M)
    room = Room(
        size=(sx, sy),
        height=n.number("height", positive=True, le=_MAX_ROOM_M),
        wall_thickness=n.number("wall_thickness", positive=True),
    )
    names = _Unique(n.src, "name")
    walls = []
    for w in n.tables("walls", "wall", required=False):
        name = w.string("name")
        start = w.vec("start", 2)
        end = w.vec("end", 2)
        _check_on_floor(w, "start", start, room, strict=False)
        _check_on_floor(w, "end", end, room, strict=False)
        if math.dist(start, end) <= _EPS:
            raise w.error(None, f"start and end coincide at ({_g(start[0])}, {_g(start[1])}): zero length")
        walls.append(
            Wall(
                name=name,
                start=start,
                end=end,
                thickness=w.number("thickness", positive=True),
                height=w.number("height", positive=True),
            )
        )
        names.add(name, w.sub("name"))
    return Room(size=room.size, height=room.height, wall_thickness=room.wall_thickness, walls=tuple(walls))


def _read_obstacle(n: _Node, room: Room) -> Obstacle:
    name = n.string("name")
    pts = n.points("polygon", min_count=3)
    problem = polygon_problem(pts)
    if problem:
        raise n.error("polygon", problem)
    for i, p in enumerate(pts):
        _check_on_floor(n, f"polygon[{i}]", p, room, strict=False)
    return Obstacle(name=name, polygon=counter_clockwise(pts), height=n.number("height", positive=True))


def _read_lens(n: _Node) -> Lens:
    model = n.string("model", choices=LENS_MODELS)
    focal = n.number("focal_mm", positive=True) * 1e-3
    fov_deg = n.number("fov_deg", gt=0.0, lt=360.0)
    if model == "gnomonic" and not fov_deg < 180.0:
        raise n.error("fov_deg", f"must be < 180 for the gnomonic model (tan diverges), got {fov_deg!r}")
    if model != "gnomonic" and not fov_deg <= 200.0:
        raise n.error("fov_deg", f"must be <= 200, got {fov_deg!r}")
    if model == "kannala_brandt":
        k = n.vec("k", 4)
    elif n.has("k"):
        raise n.error("k", f"allowed only with model 'kannala_brandt', not {model!r}")
    else:
        k = (0.0, 0.0, 0.0, 0.0)
    try:
        RadialLens(model, focal, math.radians(fov_deg), k)  # r(theta) must increase over the field of view
    except ValueError as exc:
        raise n.error("k" if model == "kannala_brandt" else "fov_deg", str(exc)) from None
    return Lens(model=model, focal=focal, fov=math.radians(fov_deg), k=k)


def _region_supersample(n: _Node, key: str, supersample: int, what: str) -> int:
    """The supersample factor ``key`` of the regions around each ``what`` (:mod:`sim.regions`): an integer
    from the frame's ``supersample`` (the default: no finer regions) to 16."""
    value = n.integer(key, default=supersample, ge=1, le=_MAX_REGION_SUPERSAMPLE)
    if value < supersample:
        raise n.error(
            key,
            f"must be >= supersample ({supersample}): the {what} regions are rendered at least as "
            f"finely as the frame, got {value}",
        )
    return value


def _read_camera(n: _Node, room: Room, obstacles: Sequence[Obstacle]) -> OverheadCamera:
    name = n.string("name")
    pos = n.vec("position", 3)
    _check_on_floor(n, "position", pos, room, strict=True)
    if not 0.0 < pos[2] < room.height:
        raise n.error(
            "position",
            f"z = {_g(pos[2])} must be above the floor and strictly below the "
            f"ceiling (room.height = {_g(room.height)})",
        )
    solids = [(f"obstacle {ob.name!r}", ob.polygon, ob.height) for ob in obstacles]
    solids += [(f"wall {w.name!r}", [tuple(v) for v in wall_polygon(w)], w.height) for w in room.walls]
    for what, poly, top in solids:
        if pos[2] <= top + _EPS and point_in_polygon(pos[:2], poly):
            raise n.error(
                "position", f"({_g(pos[0])}, {_g(pos[1])}, {_g(pos[2])}) is inside {what} (up to z = {_g(top)})"
            )
    supersample = n.integer("supersample", default=2, ge=1, le=_MAX_SUPERSAMPLE)
    return OverheadCamera(
        name=name,
        position=pos,
        yaw=_rad(n.number("yaw_deg")),
        tilt=math.radians(n.number("tilt_deg", default=0.0, ge=0.0, lt=90.0)),
        tilt_azimuth=_rad(n.number("tilt_azimuth_deg", default=0.0)),
        resolution=n.vec("resolution", 2, integer=True, ge=_RESOLUTION_PX[0], le=_RESOLUTION_PX[1]),
        ccd_size=_mm(n.vec("ccd_size_mm", 2, positive=True)),
        supersample=supersample,
        led_supersample=_region_supersample(n, "led_supersample", supersample, "LED"),
        principal_offset_px=n.vec("principal_offset_px", 2, default=(0.0, 0.0)),
        lens=_read_lens(n.table("lens", "lens")),
    )


def _sheet_off_face(lm: Landmark, face: WallFace, margin: float) -> str | None:
    """Why landmark ``lm``'s sheet, widened by ``margin`` (m) each side, is not within its face, or None."""
    s, half = face.along(lm.position), lm.size[0] / 2.0 + margin
    if s - half < -_EPS or s + half > face.length + _EPS:
        return f"the sheet spans {_g(s - half)}..{_g(s + half)} m along the {face.describe()} (0..{_g(face.length)} m)"
    return None


def _sheet_off_height(lm: Landmark, face: WallFace, margin: float) -> str | None:
    """Why landmark ``lm``'s sheet, heightened by ``margin`` (m) each side, is not between the floor and the
    top of its face, or None."""
    z, half = lm.position[2], lm.size[1] / 2.0 + margin
    if z - half < -_EPS or z + half > face.height + _EPS:
        return (
            f"the sheet spans z = {_g(z - half)}..{_g(z + half)} m, outside [0, top of the {face.name} = "
            f"{_g(face.height)}]"
        )
    return None


def _no_face_problem(room: Room, obstacles: Sequence[Obstacle], xy: Sequence[float], normal: float) -> str:
    """Why a sheet at floor point ``xy`` facing ``normal`` hangs on no face: it faces into one, or the nearest face
    facing its way."""
    at = f"a sheet at ({_g(xy[0])}, {_g(xy[1])}) facing {_g(math.degrees(normal))} deg"
    behind = face_of(room, obstacles, xy, normal + math.pi)
    if behind is not None:
        return (
            f"{at} faces into the {behind.describe()} (a sheet faces out of its face: "
            f"{_g(round(math.degrees(behind.normal), 6))} deg)"
        )
    near = nearest_face(room, obstacles, xy, normal)
    hint = (
        f"nearest face facing that way: the {near[0].describe()}, {_g(near[1])} m away"
        if near
        else "no face faces that way"
    )
    return f"{at} hangs on no wall or obstacle face ({hint})"


def _read_landmark(n: _Node, room: Room, obstacles: Sequence[Obstacle]) -> tuple[Landmark, WallFace]:
    """A landmark and the face it hangs on (:func:`sim.scenario.faces.face_of`), its whole sheet on the face."""
    lid = n.integer("id", ge=0, le=255)
    xy = n.vec("position", 2)
    _check_on_floor(n, "position", xy, room, strict=False)
    z = n.number("height", positive=True)
    normal = _rad(n.number("normal_deg"))
    w, h = n.vec("size", 2, positive=True)
    lm = Landmark(id=lid, position=(xy[0], xy[1], z), normal=normal, size=(w, h))
    face = face_of(room, obstacles, xy, normal)
    if face is None:
        raise n.error("position", _no_face_problem(room, obstacles, xy, normal))
    for key, problem in (
        ("position", _sheet_off_face(lm, face, 0.0)),
        ("height", _sheet_off_height(lm, face, 0.0)),
        ("position", _sheet_behind_obstacle(lm, obstacles)),
    ):
        if problem:
            raise n.error(key, problem)
    return lm, face


def _sheet_behind_obstacle(lm: Landmark, obstacles: Sequence[Obstacle]) -> str | None:
    """Why sheet ``lm`` cannot be seen: an obstacle stands against it, taller than the sheet's lower edge (it
    covers the floor strip 1-10 mm in front of the sheet, the sheet's width), or None. Obstacle faces are cut where
    another obstacle stands in front of them; a wall's are not, so a wall sheet behind a bench is caught here."""
    x, y, z = lm.position
    c, s = math.cos(lm.normal), math.sin(lm.normal)
    half, bottom = lm.size[0] / 2.0, z - lm.size[1] / 2.0
    strip = [
        (x + d * c - a * s, y + d * s + a * c) for d, a in ((0.001, -half), (0.01, -half), (0.01, half), (0.001, half))
    ]
    for ob in obstacles:
        if ob.height > bottom and polygons_overlap(strip, ob.polygon):
            return (
                f"the sheet is behind obstacle {ob.name!r}: it stands against the sheet up to {_g(ob.height)} m, "
                f"over the sheet's lower edge at {_g(bottom)} m"
            )
    return None


def _sheets_overlap(a: Landmark, b: Landmark, face: WallFace) -> str | None:
    """How sheets ``a`` and ``b`` on one ``face`` overlap (touching does not), or None."""
    spans = []
    for lm in (a, b):
        s, z, half_w, half_h = face.along(lm.position), lm.position[2], lm.size[0] / 2.0, lm.size[1] / 2.0
        spans.append(((s - half_w, s + half_w), (z - half_h, z + half_h)))
    (sa, za), (sb, zb) = spans
    if min(sa[1], sb[1]) - max(sa[0], sb[0]) <= _EPS or min(za[1], zb[1]) - max(za[0], zb[0]) <= _EPS:
        return None
    return (
        f"the sheet ({_g(sa[0])}..{_g(sa[1])} m along the {face.describe()}, z = {_g(za[0])}..{_g(za[1])} m) "
        f"overlaps landmark {b.id}'s ({_g(sb[0])}..{_g(sb[1])} m, z = {_g(zb[0])}..{_g(zb[1])} m)"
    )


def _leds_off_footprint(leds: LedLayout, footprint: Sequence[float], margin: float) -> tuple[int, str] | None:
    """(axis, why) when the LEDs, each moved ``margin`` (m) outwards, stick out of the footprint, or None."""
    for axis in range(2):
        half, limit = leds.rectangle[axis] / 2.0 + margin, footprint[axis] / 2.0 + leds.diameter / 2.0
        if half > limit + _EPS:
            return axis, (
                f"LEDs at +/-{_g(half)} m stick out of the footprint (footprint[{axis}]/2 + diameter/2 = {_g(limit)} m)"
            )
    return None


def _read_robot(n: _Node, room: Room, obstacles: Sequence[Obstacle]) -> Robot:
    name = n.string("name")
    footprint = n.vec("footprint", 2, positive=True)
    height = n.number("height", positive=True)
    x, y, th_deg = n.vec("start", 3)
    _check_on_floor(n, "start", (x, y), room, strict=True)
    problem = _footprint_problem(footprint, (x, y, _rad(th_deg)), room, obstacles)
    if problem:
        raise n.error("start", problem)
    landmark_id = n.integer("landmark_id", default=None, ge=0, le=255)

    ln = n.table("leds", "leds")
    leds = LedLayout(
        rectangle=ln.vec("rectangle", 2, positive=True),
        height=ln.number("height", positive=True),
        diameter=ln.number("diameter", positive=True),
        radiance=ln.number("radiance", default=4.0, positive=True),
    )
    off = _leds_off_footprint(leds, footprint, 0.0)
    if off:
        raise ln.error(f"rectangle[{off[0]}]", off[1])

    cn = n.table("camera", "onboard_camera")
    supersample = cn.integer("supersample", default=2, ge=1, le=_MAX_SUPERSAMPLE)
    camera = OnboardCamera(
        resolution=cn.vec("resolution", 2, integer=True, ge=_RESOLUTION_PX[0], le=_RESOLUTION_PX[1]),
        ccd_size=_mm(cn.vec("ccd_size_mm", 2, positive=True)),
        focal=cn.number("focal_mm", positive=True) * 1e-3,
        position=cn.vec("position", 3),
        yaw=_rad(cn.number("yaw_deg", default=0.0)),
        pitch=math.radians(cn.number("pitch_deg", default=0.0, gt=-90.0, lt=90.0)),
        supersample=supersample,
        landmark_supersample=_region_supersample(cn, "landmark_supersample", supersample, "landmark sheet"),
    )
    cx, cy, cz = camera.position
    if abs(cx) > footprint[0] / 2 + _ONBOARD_REACH_M or abs(cy) > footprint[1] / 2 + _ONBOARD_REACH_M:
        raise cn.error(
            "position",
            f"({_g(cx)}, {_g(cy)}) m in the robot frame is more than {_g(_ONBOARD_REACH_M)} m "
            f"outside the robot's {_g(footprint[0])} x {_g(footprint[1])} m footprint",
        )
    if not 0.0 < cz < room.height:
        raise cn.error(
            "position", f"z = {_g(cz)} must be above the floor and below the ceiling (room.height = {_g(room.height)})"
        )

    on = n.table("odometry", "odometry")
    odometry = Odometry(
        k_r=on.number("k_r", ge=0.0), k_l=on.number("k_l", ge=0.0), wheel_base=on.number("wheel_base", positive=True)
    )
    return Robot(
        name=name,
        footprint=footprint,
        height=height,
        leds=leds,
        camera=camera,
        odometry=odometry,
        start=(x, y, _rad(th_deg)),
        landmark_id=landmark_id,
    )


def _read_mission(n: _Node, room: Room, obstacles: Sequence[Obstacle], robot: Robot) -> Mission:
    """The mission of the scenario's first robot: its start and goal must be poses that robot can stand at."""
    poses = {}
    for key in ("start", "goal"):
        x, y, th_deg = n.vec(key, 3)
        _check_on_floor(n, key, (x, y), room, strict=True)
        poses[key] = (x, y, _rad(th_deg))
        problem = _footprint_problem(robot.footprint, poses[key], room, obstacles)
        if problem:
            raise n.error(key, f"{problem} (the mission's robot {robot.name!r})")
    return Mission(**poses)


def _read_bands(n: _Node, key: str, kind: str, upto_key: str, scale: float, **bounds: Any) -> tuple[CostBand, ...]:
    bands: list[CostBand] = []
    prev = None
    for b in n.tables(key, kind, min_count=1):
        upto = b.number(upto_key, gt=0.0, **bounds)
        if prev is not None and not upto > prev:
            raise b.error(upto_key, f"must be strictly greater than the previous band's ({_g(prev)}), got {upto!r}")
        prev = upto
        bands.append(CostBand(upto=upto * scale, t=b.number("t_s", ge=0.0)))
    return tuple(bands)


def _read_costs(n: _Node) -> CostTable:
    return CostTable(
        overhead=_read_bands(n, "overhead", "overhead_band", "upto_deg", math.pi / 180.0, le=180.0),
        landmark=_read_bands(n, "landmark", "landmark_band", "upto_m", 1.0),
        turn_per_rad=n.number("turn_s_per_rad", default=0.0, ge=0.0),
    )


def _read_sensor(n: _Node, defaults: SensorEffects) -> SensorEffects:
    values: dict[str, Any] = {"grey": n.boolean("grey", default=defaults.grey)}
    for key, bounds in _SENSOR_BOUNDS.items():
        values[key] = n.number(key, default=getattr(defaults, key), **bounds)
    return SensorEffects(**values)


_IMPLAUSIBLE: dict[str, float] = {"tilt_deg": 10.0, "pitch_deg": 10.0, "yaw_deg": 45.0, "focal_rel": 0.5}
"""Exclusive upper bounds of tolerances (1 sigma) beyond which a build error is not a tolerance any more."""

_BARE_KEY = re.compile(r"^[A-Za-z0-9_-]+$")

# name -> TOML key -> (value, key path the value came from)
_ItemTolerances = dict[str, dict[str, tuple[float, str]]]


def _tolerance(n: _Node, key: str) -> float:
    """A tolerance: a finite number >= 0 (default 0), below its :data:`_IMPLAUSIBLE` bound."""
    value = n.number(key, default=0.0, ge=0.0)
    limit = _IMPLAUSIBLE.get(key)
    if limit is not None and value >= limit:
        raise n.error(
            key,
            f"{_g(value)} is implausible for a tolerance (one standard deviation of a build "
            f"error): must be < {_g(limit)}",
        )
    return value


def _read_item_tolerances(parent: _Node, kind: str, what: str, names: Sequence[str]) -> _ItemTolerances:
    """The table ``tolerances.<kind>``: its own keys are the defaults of every item; a sub-table named after
    an item (a ``what`` of ``names``) overrides them for that item."""
    raw = parent.data.get(kind, {})
    if not isinstance(raw, dict):
        raise parent.error(kind, f"must be a table, got {_describe(raw)}")
    path = parent.sub(kind)
    items = {k: v for k, v in raw.items() if isinstance(v, dict)}
    for name in items:
        if name not in names:
            close = difflib.get_close_matches(name, names, n=1)
            hint = f"did you mean {close[0]!r}? " if close else ""
            raise ScenarioError(parent.src, path, f"unknown {what} {name!r} ({hint}known: {', '.join(names)})")
    defaults = _Node(parent.src, path, {k: v for k, v in raw.items() if k not in items}, _KEYS[f"tol_{kind}"])
    base = {key: (_tolerance(defaults, key), defaults.sub(key)) for key in defaults.keys}
    out: _ItemTolerances = {}
    for name in names:
        if name not in items:
            out[name] = base
            continue
        node = _Node(parent.src, f"{path}.{name if _BARE_KEY.match(name) else repr(name)}", items[name], defaults.keys)
        out[name] = {
            key: (_tolerance(node, key), node.sub(key)) if node.has(key) else base[key] for key in defaults.keys
        }
    return out


def _camera_tolerance(src: str, cam: OverheadCamera, room: Room, t: dict[str, tuple[float, str]]) -> CameraTolerance:
    """The tolerances of one overhead camera, checked to keep it in the room and its lens sane at 3 sigma."""
    k = TRUNCATION_SIGMA
    (pos, pos_path), (height, height_path) = t["position_m"], t["height_m"]
    x, y, z = cam.position
    if min(x, y) - k * pos <= 0.0 or x + k * pos >= room.size[0] or y + k * pos >= room.size[1]:
        raise ScenarioError(
            src,
            pos_path,
            f"at {_g(k)} sigma ({_g(k * pos)} m) camera {cam.name!r} at ({_g(x)}, "
            f"{_g(y)}) could leave {_room_text(room)}",
        )
    where = (
        f"{_g(z + k * height)} m, at or above the ceiling (room.height = {_g(room.height)})"
        if z + k * height >= room.height
        else f"{_g(z - k * height)} m, at or below the floor"
        if z - k * height <= 0.0
        else None
    )
    if where:
        raise ScenarioError(
            src,
            height_path,
            f"at {_g(k)} sigma ({_g(k * height)} m) camera {cam.name!r} at z = {_g(z)} could reach z = {where}",
        )
    (focal, focal_path), (principal, principal_path) = t["focal_rel"], t["principal_px"]
    if not k * focal < 1.0:
        raise ScenarioError(src, focal_path, f"at {_g(k)} sigma the focal length of camera {cam.name!r} could reach 0")
    if not k * principal < min(cam.resolution) / 2.0:
        raise ScenarioError(
            src,
            principal_path,
            f"at {_g(k)} sigma the principal point of camera {cam.name!r} "
            f"could leave its {cam.resolution[0]}x{cam.resolution[1]} image",
        )
    return CameraTolerance(
        position_m=pos,
        height_m=height,
        yaw=math.radians(t["yaw_deg"][0]),
        tilt=math.radians(t["tilt_deg"][0]),
        focal_rel=focal,
        principal_px=principal,
    )


def _landmark_tolerance(src: str, lm: Landmark, face: WallFace, t: dict[str, tuple[float, str]]) -> LandmarkTolerance:
    """The tolerances of one landmark, checked to keep its sheet on its ``face`` at 3 sigma."""
    (pos, path), k = t["position_m"], TRUNCATION_SIGMA
    for problem in (_sheet_off_face(lm, face, k * pos), _sheet_off_height(lm, face, k * pos)):
        if problem:
            raise ScenarioError(
                src, path, f"at {_g(k)} sigma ({_g(k * pos)} m) landmark {lm.id} could leave its face: {problem}"
            )
    return LandmarkTolerance(position_m=pos, yaw=math.radians(t["yaw_deg"][0]))


def _robot_tolerance(
    src: str, robot: Robot, camera: dict[str, tuple[float, str]], leds: dict[str, tuple[float, str]]
) -> RobotTolerance:
    """The tolerances of one robot, checked to keep its LEDs on its body at 3 sigma."""
    (pos, path), k = leds["position_m"], TRUNCATION_SIGMA
    off = _leds_off_footprint(robot.leds, robot.footprint, k * pos)
    if off:
        raise ScenarioError(
            src, path, f"at {_g(k)} sigma ({_g(k * pos)} m) the LEDs of robot {robot.name!r} could leave it: {off[1]}"
        )
    return RobotTolerance(
        camera_pitch=math.radians(camera["pitch_deg"][0]),
        camera_yaw=math.radians(camera["yaw_deg"][0]),
        led_position_m=pos,
    )


def _read_tolerances(
    n: _Node,
    room: Room,
    cameras: Sequence[OverheadCamera],
    landmarks: Sequence[tuple[Landmark, WallFace]],
    robots: Sequence[Robot],
) -> Tolerances:
    """``[tolerances]``: one standard deviation of each build error, per item (``docs/tolerances.md``); each
    landmark with the face it hangs on."""
    cam_names, robot_names = [c.name for c in cameras], [r.name for r in robots]
    lens = _read_item_tolerances(n, "lens", "camera", cam_names)
    mount = _read_item_tolerances(n, "cameras", "camera", cam_names)
    sheets = _read_item_tolerances(n, "landmarks", "landmark", [str(lm.id) for lm, _ in landmarks])
    onboard = _read_item_tolerances(n, "robot_camera", "robot", robot_names)
    leds = _read_item_tolerances(n, "leds", "robot", robot_names)
    return Tolerances(
        cameras={c.name: _camera_tolerance(n.src, c, room, {**mount[c.name], **lens[c.name]}) for c in cameras},
        landmarks={lm.id: _landmark_tolerance(n.src, lm, face, sheets[str(lm.id)]) for lm, face in landmarks},
        robots={r.name: _robot_tolerance(n.src, r, onboard[r.name], leds[r.name]) for r in robots},
    )


def _read_scenario(root: _Node, source: str) -> Scenario:
    meta = root.table("scenario", "scenario")
    name = meta.string("name")
    meta.string("description", default="")
    room = _read_room(root.table("room", "room"))

    obstacles = []
    names = _Unique(root.src, "name")
    for o in root.tables("obstacles", "obstacle", required=False):
        obstacles.append(_read_obstacle(o, room))
        names.add(obstacles[-1].name, o.sub("name"))

    cameras = []
    names = _Unique(root.src, "name")
    for c in root.tables("cameras", "camera"):
        cameras.append(_read_camera(c, room, obstacles))
        names.add(cameras[-1].name, c.sub("name"))

    landmarks: list[tuple[Landmark, WallFace]] = []
    ids = _Unique(root.src, "id")
    for node in root.tables("landmarks", "landmark", required=False):
        lm, face = _read_landmark(node, room, obstacles)
        ids.add(lm.id, node.sub("id"))
        for other, other_face in landmarks:
            overlap = _sheets_overlap(lm, other, face) if other_face == face else None
            if overlap:
                raise node.error("position", overlap)
        landmarks.append((lm, face))

    robots = []
    names = _Unique(root.src, "name")
    for r in root.tables("robots", "robot", min_count=1):
        robots.append(_read_robot(r, room, obstacles))
        names.add(robots[-1].name, r.sub("name"))
        here = footprint_corners(robots[-1].footprint, robots[-1].start)
        for other in robots[:-1]:
            if polygons_overlap(here, footprint_corners(other.footprint, other.start)):
                raise r.error(
                    "start",
                    f"robot {robots[-1].name!r} at ({_g(robots[-1].start[0])}, "
                    f"{_g(robots[-1].start[1])}) overlaps robot {other.name!r} at "
                    f"({_g(other.start[0])}, {_g(other.start[1])})",
                )
        if robots[-1].landmark_id is not None:
            ids.add(robots[-1].landmark_id, r.sub("landmark_id"))

    mission = _read_mission(root.table("mission", "mission"), room, obstacles, robots[0])
    costs = _read_costs(root.table("costs", "costs"))
    sensor = root.table("sensor", "sensor", default={})
    overhead = _read_sensor(sensor.table("overhead", "sensor_effects", default={}), SensorEffects())
    onboard = _read_sensor(sensor.table("onboard", "sensor_effects", default={}), SensorEffects(grey=False))
    tolerances = _read_tolerances(root.table("tolerances", "tolerances", default={}), room, cameras, landmarks, robots)
    return Scenario(
        name=name,
        source=source,
        room=room,
        obstacles=tuple(obstacles),
        cameras=tuple(cameras),
        landmarks=tuple(lm for lm, _ in landmarks),
        robots=tuple(robots),
        mission=mission,
        costs=costs,
        overhead_sensor=overhead,
        onboard_sensor=onboard,
        tolerances=tolerances,
    )


# --------------------------------------------------------------------------------------------------
# Public API.

_TOML_POS = re.compile(r"^(?P<msg>.*) \(at (?:line (?P<line>\d+), column (?P<col>\d+)|end of document)\)$")


def loads_scenario(text: str, source: str = "<string>") -> Scenario:
    """Parse and validate scenario TOML ``text``; ``source`` names it in errors and in ``Scenario.source``.

    Raises :class:`ScenarioError` (one line) on the first problem found.
    """
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        m = _TOML_POS.match(str(exc))
        if m is None:
            raise ScenarioError(source, "", f"TOML syntax error: {exc}") from None
        where = f"line {m['line']}, column {m['col']}" if m["line"] else "end of document"
        raise ScenarioError(source, where, f"TOML syntax error: {m['msg']}") from None
    return _read_scenario(_Node(source, "", data, _KEYS["root"]), source)


def default_scenario_path() -> Path:
    """Path of the embedded default scenario ``assets/scenarios/lab.toml``."""
    return Path(str(importlib.resources.files("vispos.assets") / "scenarios" / "lab.toml"))


def load_scenario(path: str | Path | None = None) -> Scenario:
    """Load and validate the scenario file at ``path`` (the embedded default when None).

    Raises :class:`ScenarioError` for invalid content (including a file that is not UTF-8) and
    :class:`OSError` (e.g. FileNotFoundError) when the file cannot be read.
    """
    if path is None:
        resource = importlib.resources.files("vispos.assets") / "scenarios" / "lab.toml"
        source, raw = str(resource), resource.read_bytes()
    else:
        source, raw = str(path), Path(path).read_bytes()
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ScenarioError(source, "", f"not a UTF-8 text file ({exc.reason} at byte {exc.start})") from None
    return loads_scenario(text, source)
