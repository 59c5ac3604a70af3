"""The frames of a golden set and how each is made again from its recipe.

A frame is either RENDERED -- an overhead LEDs-on / LEDs-off pair (``images`` ``on``, ``off``: grey, the
region of interest the pipeline processes) or an on-board view (``frame``: RGB) -- or DERIVED from a rendered
one by a deterministic transform (:data:`TRANSFORMS`): the adversarial cases the pipelines must refuse.

Every rendered frame starts from the scenario's start state (every robot at its start pose with its LEDs as
built, :func:`start_state`, :func:`restore`), places one robot and draws its sensor effects from a generator of
its own seed, ``numpy.random.default_rng(numpy.random.SeedSequence(seed))`` -- as ``vispos render`` does -- so
a frame does not depend on the frames rendered before it, and ``vispos render overhead --leds pair --roi ...
--seed S`` or ``vispos render onboard --seed S`` at the recorded pose writes the same pixels.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from typing import TYPE_CHECKING, Any

import numpy as np

from sim.landmarks import turn_sheet

if TYPE_CHECKING:  # sim.testbed imports PyBullet
    from sim.groundtruth import QuadTruth
    from sim.testbed import OverheadPair, Testbed

__all__ = [
    "ONBOARD_ANGLE_BANDS_DEG",
    "ONBOARD_DISTANCE_BANDS_M",
    "OVERHEAD_BANDS_DEG",
    "TRANSFORMS",
    "StartState",
    "derive",
    "frame_rng",
    "render_pair",
    "render_view",
    "restore",
    "start_state",
]

OVERHEAD_BANDS_DEG: tuple[tuple[float, float], ...] = ((0.0, 20.0), (20.0, 40.0), (40.0, 55.0), (55.0, 70.0))
"""Off-axis bands (deg, robot centre at LED height from the camera's optical axis) of the overhead frames."""
ONBOARD_DISTANCE_BANDS_M: tuple[float, ...] = (1.0, 2.0, 3.0, 4.0, 5.0)
"""Edges of the camera-to-landmark distance bands (m, the paper's ``l``) of the on-board frames."""
ONBOARD_ANGLE_BANDS_DEG: tuple[float, ...] = (0.0, 30.0, 60.0)
"""Edges of the bands of the viewing angle off the landmark's normal (deg) of the on-board frames."""

StartState = dict[str, tuple[np.ndarray, np.ndarray]]
"""Robot name -> (start pose, LED states) of a testbed."""


def start_state(testbed: Testbed) -> StartState:
    """Every robot's pose and LED states in ``testbed`` now (call it on a fresh testbed: the start state)."""
    return {name: (body.pose.copy(), body.leds_on.copy()) for name, body in testbed.world.robots.items()}


def restore(testbed: Testbed, state: StartState) -> None:
    """Put every robot of ``testbed`` back to its pose and LED states in ``state``."""
    for name, (pose, leds) in state.items():
        testbed.place(name, pose)
        testbed.leds(name, [bool(v) for v in leds])


def frame_rng(seed: int) -> np.random.Generator:
    """The generator of one frame's sensor effects, as ``vispos render --seed`` makes it."""
    return np.random.default_rng(np.random.SeedSequence(int(seed)))


def render_pair(
    testbed: Testbed,
    state: StartState,
    camera: str,
    robot: str,
    pose: Sequence[float],
    seed: int,
    roi: Sequence[int] | None = None,
) -> OverheadPair:
    """The sensed LEDs-on / LEDs-off pair of ``robot`` at ``pose`` under ``camera`` (its region of interest
    ``roi`` (u0, v0, w, h), or the whole image), from the start ``state``, sensor effects from ``seed``."""
    restore(testbed, state)
    testbed.place(robot, np.asarray(pose, dtype=float))
    region = None if roi is None else (int(roi[0]), int(roi[1]), int(roi[2]), int(roi[3]))
    return testbed.overhead_pair(testbed.fisheye(camera), robot, frame_rng(seed), region)


def render_view(
    testbed: Testbed, state: StartState, robot: str, pose: Sequence[float], seed: int
) -> tuple[np.ndarray, tuple[QuadTruth, ...]]:
    """The sensed on-board RGB view of ``robot`` at ``pose`` from the start ``state`` (sensor effects from
    ``seed``) and the landmark sheets' ground truth; ``robot`` stays placed (for more ground truth)."""
    restore(testbed, state)
    testbed.place(robot, np.asarray(pose, dtype=float))
    return testbed.onboard_frame(robot, frame_rng(seed))


def _swap(images: Mapping[str, np.ndarray], truth: Mapping[str, Any], seed: int) -> dict[str, np.ndarray]:
    """The ON and OFF frames exchanged (the pipeline must answer ``frames_swapped``)."""
    return {"on": images["off"], "off": images["on"]}


def _noise(images: Mapping[str, np.ndarray], truth: Mapping[str, Any], seed: int) -> dict[str, np.ndarray]:
    """Two frames of uniform noise of the source's size (the same prior and region of interest)."""
    rng = frame_rng(seed)
    return {key: rng.integers(0, 256, images[key].shape, dtype=np.uint8) for key in ("on", "off")}


def _turn_90(images: Mapping[str, np.ndarray], truth: Mapping[str, Any], seed: int) -> dict[str, np.ndarray]:
    """The target landmark's sheet turned by 90 deg in its plane (:func:`sim.landmarks.turn_sheet`): not the
    sheet the map describes, so no pose."""
    return {"frame": turn_sheet(images["frame"], np.asarray(truth["points_px"], dtype=float), 1)}


TRANSFORMS: dict[str, Callable[[Mapping[str, np.ndarray], Mapping[str, Any], int], dict[str, np.ndarray]]] = {
    "swap": _swap,
    "noise": _noise,
    "turn_90": _turn_90,
}
"""Transform name -> ``f(source images, source truth, seed) -> images`` of a derived frame."""


def derive(
    transform: str, images: Mapping[str, np.ndarray], truth: Mapping[str, Any], seed: int
) -> dict[str, np.ndarray]:
    """The images of a frame derived from a source frame's ``images`` and ``truth`` by ``transform``."""
    try:
        make = TRANSFORMS[transform]
    except KeyError:
        raise ValueError(f"unknown frame transform {transform!r}; known: {', '.join(TRANSFORMS)}") from None
    return make(images, truth, seed)
