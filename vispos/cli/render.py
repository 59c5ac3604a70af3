"""``vispos render overhead|onboard``: render one frame of a scenario with its ground truth.

``render overhead`` places a robot, renders the fish-eye view of an overhead camera through the
camera's TRUE lens (the simulator's, not a calibration), applies the seeded sensor effects (or not,
with ``--clean``) and writes ``F.png`` and ``F.json``; ``--leds pair`` writes the LEDs-on / LEDs-off
pair ``F_on.png``, ``F_off.png`` and one ``F.json``. ``render onboard`` writes the robot's on-board RGB
view and the landmark corners.

JSON (a stable interface; SI units, angles in rad, image coordinates in pixels, u right, v down):

- overhead: ``camera``, ``robot``, ``robot_pose`` [x, y, theta], ``image_size`` [W, H] of the PNG
  (the ROI size with ``--roi``), ``full_image_size``, ``leds`` (every robot's four LEDs,
  ``{"robot", "index", "u", "v", "visible", "pixels"}``: u, v in FULL-image pixels through the true
  lens, null outside the field of view; ``visible``/``pixels`` say what the written frame shows),
  ``seed``, ``leds_state`` (on / off / pair), ``roi`` (null or [u0, v0, w, h]), ``supersample``,
  ``clean``, ``scenario`` (source path), ``lens`` (the true lens model name), ``true_lens`` (its
  parameters, marked as simulator truth), ``images`` (file names written).
- onboard: ``camera`` ("onboard:<robot>"), ``robot``, ``robot_pose``, ``image_size``, ``landmarks``
  (``{"id", "corners_px", "visible", "pixels"}``, corners TL, TR, BR, BL as seen from the front),
  ``seed``, ``face_landmark``, ``supersample``, ``clean``, ``scenario``, ``true_intrinsics``, ``images``.

Robots other than the placed one stay at their scenario start poses with their LEDs off. Files are
written atomically (a temporary file in the same folder, then ``os.replace``), images before the JSON.
"""

from __future__ import annotations

import argparse
import math
import os
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from sim.scenario import Landmark, Scenario, load_scenario
from sim.sensor import CleanFrame, Window, apply_sensor
from uncertainty.se2 import wrap_angle
from vision.atomic import write_files_atomically
from vispos.files import check_seed, encode_png, ensure_parent, json_bytes

if TYPE_CHECKING:  # sim.render imports PyBullet: only load it when a frame is rendered
    from sim.render import Layers

__all__ = [
    "add_parser",
    "check_out_path",
    "check_pose",
    "check_roi",
    "clean_to_uint8",
    "encode_png",
    "ensure_parent",
    "find_landmark",
    "json_bytes",
    "onboard_command",
    "overhead_command",
    "write_files_atomically",
]

LED_STATES = ("on", "off", "pair")
TRUE_LENS_NOTE = (
    "simulator ground truth: the lens this frame was rendered through, not a calibration "
    "(the pipeline must calibrate from images)"
)


# ------------------------------------------------------------------------------------------ parser
def add_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Register ``render overhead`` and ``render onboard`` on an argparse ``subparsers`` object."""
    render = subparsers.add_parser(
        "render",
        description="Render one overhead (fish-eye) or on-board frame of a "
        "scenario and write it as PNG with a JSON ground-truth file.",
    )
    views = render.add_subparsers(dest="render_command", required=True, metavar="VIEW")

    over = views.add_parser(
        "overhead",
        help="fish-eye view of an overhead camera",
        description="Place a robot and render the fish-eye view of an overhead camera through its TRUE lens, "
        "with the seeded sensor effects (or clean). Writes F.png and F.json (with --leds pair: "
        "F_on.png, F_off.png and F.json).",
    )
    over.add_argument("--camera", required=True, metavar="NAME", help="overhead camera name (see scenario check)")
    _common(over)
    over.add_argument(
        "--leds",
        choices=LED_STATES,
        default="on",
        help="LEDs of the placed robot: on, off, or pair (writes F_on.png and F_off.png); default: on",
    )
    over.add_argument(
        "--roi",
        nargs=4,
        type=int,
        metavar=("U0", "V0", "W", "H"),
        default=None,
        help="render only this region of interest (top-left pixel and size, in pixels of the "
        "full image); the PNG is W x H, LED u, v stay in full-image pixels",
    )
    over.set_defaults(func=overhead_command)

    onboard = views.add_parser(
        "onboard",
        help="on-board RGB camera view of a robot",
        description="Place a robot and render its on-board RGB camera view with the seeded sensor effects "
        "(or clean). Writes F.png and F.json with the landmark corners.",
    )
    _common(onboard)
    onboard.add_argument(
        "--face-landmark",
        type=int,
        metavar="ID",
        default=None,
        help="turn the robot on the spot (replacing THETA) so its camera faces landmark ID",
    )
    onboard.set_defaults(func=onboard_command)
    return render


def _common(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--robot-pose",
        nargs=3,
        type=float,
        required=True,
        metavar=("X", "Y", "THETA"),
        help="robot pose: X, Y in metres (world frame), THETA in RADIANS, CCW from +x",
    )
    parser.add_argument(
        "--robot", metavar="NAME", default=None, help="robot to place (default: the scenario's first robot)"
    )
    parser.add_argument(
        "--scenario",
        metavar="FILE",
        default=None,
        help="scenario TOML file (default: the embedded assets/scenarios/lab.toml)",
    )
    parser.add_argument(
        "--seed", type=int, default=0, metavar="S", help="seed of the sensor effects (non-negative integer; default: 0)"
    )
    parser.add_argument(
        "--clean", action="store_true", help="write the clean render without sensor effects (8-bit, irradiance 1 = 255)"
    )
    parser.add_argument(
        "--out",
        required=True,
        metavar="F.png",
        help="output PNG; the JSON is written beside it (F.json); parent folders are created",
    )


# ------------------------------------------------------------------------------------------ checks
def check_pose(scenario: Scenario, pose: Sequence[float]) -> np.ndarray:
    """A robot pose [x, y, theta] strictly inside the room, theta wrapped; ValueError otherwise."""
    x, y, theta = (float(v) for v in pose)
    if not all(math.isfinite(v) for v in (x, y, theta)):
        raise ValueError(f"robot pose ({x:g}, {y:g}, {theta:g}) must be finite numbers")
    sx, sy = scenario.room.size
    if not (0.0 < x < sx and 0.0 < y < sy):
        raise ValueError(
            f"robot pose ({x:g}, {y:g}) is outside the room [0, {sx:g}] x [0, {sy:g}] m of scenario {scenario.name!r}"
        )
    return np.array([x, y, float(wrap_angle(theta))])


def check_roi(roi: Sequence[int] | None, resolution: tuple[int, int], camera: str) -> tuple[int, int, int, int] | None:
    """A region of interest (u0, v0, w, h) inside a ``resolution`` (W, H) image; ValueError otherwise."""
    if roi is None:
        return None
    u0, v0, w, h = (int(v) for v in roi)
    W, H = resolution
    if w <= 0 or h <= 0:
        raise ValueError(f"--roi {u0} {v0} {w} {h}: width and height must be positive")
    if u0 < 0 or v0 < 0 or u0 + w > W or v0 + h > H:
        raise ValueError(
            f"--roi {u0} {v0} {w} {h} (U0 V0 W H) is not inside the {W}x{H} image of camera "
            f"{camera!r}: need 0 <= U0, U0 + W <= {W}, 0 <= V0, V0 + H <= {H}"
        )
    return (u0, v0, w, h)


def check_out_path(out: str | os.PathLike[str]) -> Path:
    """The output PNG path: must end in .png and not be a folder; its parent folders are created."""
    path = Path(out)
    if path.suffix.lower() != ".png":
        raise ValueError(f"--out {str(out)!r}: the output must be a .png file (the JSON is written beside it)")
    if path.is_dir():
        raise ValueError(f"--out {str(out)!r} is a folder; give a file name ending in .png")
    ensure_parent(path)
    return path


def find_landmark(scenario: Scenario, landmark_id: int) -> Landmark:
    """The landmark ``landmark_id``; KeyError listing the known ids otherwise."""
    for lm in scenario.landmarks:
        if lm.id == landmark_id:
            return lm
    known = ", ".join(str(lm.id) for lm in scenario.landmarks) or "none"
    raise KeyError(f"no landmark {landmark_id} in scenario {scenario.name!r}; known: {known}")


# ------------------------------------------------------------------------------------------ output
def clean_to_uint8(layers: Layers) -> np.ndarray:
    """A clean render as 8-bit: irradiance (reflectance + emission, uniform light) clipped to [0, 1] x 255."""
    irradiance = np.clip(layers.reflectance + layers.emission, 0.0, 1.0)
    return np.rint(irradiance * 255.0).astype(np.uint8)


def _pose_list(pose: np.ndarray) -> list[float]:
    return [round(float(v), 9) for v in pose]


# ------------------------------------------------------------------------------------------ commands
def overhead_command(args: argparse.Namespace) -> int:
    """Handler of ``render overhead``: writes the PNG(s) and the JSON; returns 0."""
    scenario = load_scenario(args.scenario)
    cam = scenario.camera(args.camera)
    robot = scenario.robot(args.robot).name
    pose = check_pose(scenario, args.robot_pose)
    roi = check_roi(args.roi, cam.resolution, cam.name)
    seed = check_seed(args.seed)
    out = check_out_path(args.out)
    rng = np.random.default_rng(np.random.SeedSequence(seed))

    from sim.testbed import Testbed  # PyBullet only once the arguments are checked

    with Testbed(scenario) as tb:
        tb.place(robot, pose)
        fisheye = tb.fisheye(cam.name)
        if args.leds == "pair":
            if args.clean:
                tb.leds(robot, True)
                on = tb.overhead_clean(fisheye, roi)
                truth = tb.led_truth(fisheye, on)
                tb.leds(robot, False)
                frames = {"on": clean_to_uint8(on), "off": clean_to_uint8(tb.overhead_clean(fisheye, roi))}
            else:
                pair = tb.overhead_pair(fisheye, robot, rng, roi)
                truth = pair.leds
                frames = {"on": pair.on, "off": pair.off}
            names = {key: out.with_name(f"{out.stem}_{key}{out.suffix}") for key in frames}
        else:
            tb.leds(robot, args.leds == "on")
            layers = tb.overhead_clean(fisheye, roi)
            truth = tb.led_truth(fisheye, layers)
            if args.clean:
                image = clean_to_uint8(layers)
            else:
                window = None if roi is None else Window(roi[0], roi[1], *cam.resolution)
                image = apply_sensor(
                    CleanFrame(layers.reflectance, layers.emission), scenario.overhead_sensor, rng, window=window
                )
            frames, names = {"frame": image}, {"frame": out}
        supersample = fisheye.supersample
        projection = fisheye.projection

    first = next(iter(frames.values()))
    lens = cam.lens
    record: dict[str, Any] = {
        "camera": cam.name,
        "robot": robot,
        "robot_pose": _pose_list(pose),
        "image_size": [int(first.shape[1]), int(first.shape[0])],
        "full_image_size": [int(v) for v in cam.resolution],
        "leds_state": args.leds,
        "leds": [t.to_dict() for t in truth],
        "uv_frame": "full image pixels (subtract roi[0], roi[1] for ROI pixels)",
        "seed": seed,
        "clean": bool(args.clean),
        "roi": None if roi is None else list(roi),
        "supersample": int(supersample),
        "led_supersample": int(cam.led_supersample),
        "scenario": scenario.source,
        "lens": lens.model,
        "true_lens": {
            "model": lens.model,
            "focal_m": float(lens.focal),
            "fov_rad": float(lens.fov),
            "k": [float(v) for v in lens.k],
            "principal_point_px": [float(v) for v in projection.principal_point],
            "pixel_pitch_m": [float(v) for v in projection.pixel_pitch],
            "note": TRUE_LENS_NOTE,
        },
        "images": {key: path.name for key, path in names.items()},
    }
    files = [(names[key], encode_png(img)) for key, img in frames.items()]
    write_files_atomically([*files, (out.with_suffix(".json"), json_bytes(record))])
    return 0


def onboard_command(args: argparse.Namespace) -> int:
    """Handler of ``render onboard``: writes the PNG and the JSON; returns 0."""
    scenario = load_scenario(args.scenario)
    robot = scenario.robot(args.robot).name
    pose = check_pose(scenario, args.robot_pose)
    landmark = None if args.face_landmark is None else find_landmark(scenario, args.face_landmark)
    seed = check_seed(args.seed)
    out = check_out_path(args.out)
    rng = np.random.default_rng(np.random.SeedSequence(seed))

    from sim.testbed import Testbed, onboard_intrinsics  # PyBullet only once the arguments are checked

    with Testbed(scenario) as tb:
        if landmark is not None:
            pose = np.array([pose[0], pose[1], tb.facing(robot, pose[:2], np.asarray(landmark.position[:2]))])
        tb.place(robot, pose)
        if args.clean:
            layers = tb.onboard_clean(robot)
            image = clean_to_uint8(layers)
            truth = tb.landmark_truth(robot, layers)
        else:
            image, truth = tb.onboard_frame(robot, rng)
    K = onboard_intrinsics(scenario, robot)
    record: dict[str, Any] = {
        "camera": f"onboard:{robot}",
        "robot": robot,
        "robot_pose": _pose_list(pose),
        "image_size": [int(image.shape[1]), int(image.shape[0])],
        "landmarks": [t.to_dict() for t in truth],
        "seed": seed,
        "face_landmark": args.face_landmark,
        "clean": bool(args.clean),
        "supersample": int(scenario.robot(robot).camera.supersample),
        "landmark_supersample": int(scenario.robot(robot).camera.landmark_supersample),
        "scenario": scenario.source,
        "true_intrinsics": {
            "width": K.width,
            "height": K.height,
            "fx": K.fx,
            "fy": K.fy,
            "cx": K.cx,
            "cy": K.cy,
            "note": "simulator ground truth, not a calibration",
        },
        "images": {"frame": out.name},
    }
    write_files_atomically([(out, encode_png(image)), (out.with_suffix(".json"), json_bytes(record))])
    return 0
