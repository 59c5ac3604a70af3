"""The detector interface of golden-set checks, and the paper's two pipelines behind it.

A detector is a function ``detector(images, context) -> dict`` (``vispos frames check --detector
module:function``; ``docs/golden-frames.md``):

* ``images``: name -> uint8 array. Overhead frames: ``on`` and ``off``, grey (H, W), the region of interest
  ``context["roi"]`` cut from the whole image; on-board frames: ``frame``, RGB (480, 640, 3).
* ``context``: ``kind`` ("overhead" or "onboard"), ``frame`` (the frame's id), ``scenario`` (the
  :class:`sim.scenario.Scenario` of the set), ``robot`` (its name); overhead also ``camera`` (name),
  ``calibration`` (the camera's shipped :class:`vision.overhead.calibration.OverheadCalibration`), ``prior``
  ([x, y, theta], the noisy pose the request carries) and ``roi`` ([u0, v0, w, h], whole-image pixels);
  on-board also ``intrinsics`` (:class:`vision.pinhole.PinholeIntrinsics` of the robot's camera).
* The dict returned: ``ok`` (bool) and ``pose`` ([x, y, theta] in m and rad, or None) always; ``cov`` (3x3,
  order x, y, theta) and ``reason`` (a string when ``ok`` is false) when the detector has them. Overhead:
  ``centres_px`` (optional), the four LEDs' image centres [u, v] in whole-image pixels in the layout's order,
  None for an LED not found. On-board: ``detections`` instead of ``pose``, a list of ``{"id", "pose", "cov",
  "corners_px", "reason"}`` (``corners_px`` the inner frame's corners TL, TR, BR, BL), one per landmark read.

:class:`OurPipelines` is the paper's two pipelines behind that interface: :func:`vision.overhead.leds.locate_robot`
(section 2.1) with :data:`LED_CONFIG` and :func:`vision.landmark.detect.detect_landmarks` (section 2.2) with
:data:`LANDMARK_CONFIG` -- module attributes, so that a test can change a parameter and see what moves.
"""

from __future__ import annotations

import importlib
import importlib.util
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import numpy as np

from vision.landmark.config import DEFAULT_CONFIG, LandmarkPipelineConfig
from vision.overhead.leds import LedPipelineConfig

__all__ = [
    "LANDMARK_CONFIG",
    "LED_CONFIG",
    "Contexts",
    "Detector",
    "OurPipelines",
    "load_detector",
    "normalise",
    "run_detector",
]

Detector = Callable[[dict[str, np.ndarray], dict[str, Any]], dict[str, Any]]

LED_CONFIG: LedPipelineConfig = LedPipelineConfig()
"""The LED pipeline's parameters in golden-set checks (the defaults)."""
LANDMARK_CONFIG: LandmarkPipelineConfig = DEFAULT_CONFIG
"""The landmark pipeline's parameters in golden-set checks (the defaults)."""


class Contexts:
    """Builds the ``context`` of each frame of a set (module docstring), loading each camera's calibration and
    each robot's intrinsics once."""

    def __init__(self, scenario: Any) -> None:
        self.scenario = scenario
        self._cache: dict[tuple[str, str], Any] = {}

    def _once(self, key: tuple[str, str], make: Callable[[], Any]) -> Any:
        if key not in self._cache:
            self._cache[key] = make()
        return self._cache[key]

    def __call__(self, frame_id: str, kind: str, inputs: Mapping[str, Any]) -> dict[str, Any]:
        """The context of frame ``frame_id`` of ``kind`` with the recorded ``inputs``."""
        from sim.testbed import onboard_intrinsics
        from vispos.files import load_calibration

        robot = str(inputs["robot"])
        context: dict[str, Any] = {"kind": kind, "frame": frame_id, "scenario": self.scenario, "robot": robot}
        if kind == "overhead":
            camera = str(inputs["camera"])
            context.update(
                camera=camera,
                calibration=self._once(("calibration", camera), lambda: load_calibration(self.scenario, camera, None)),
                prior=[float(v) for v in inputs["prior"]],
                roi=[int(v) for v in inputs["roi"]],
            )
        else:
            context["intrinsics"] = self._once(("intrinsics", robot), lambda: onboard_intrinsics(self.scenario, robot))
        return context


class OurPipelines:
    """The paper's pipelines as a :data:`Detector` (module docstring), with the scenario's systematic error
    model (:func:`sim.systematics.overhead_systematics`, :func:`sim.fix_models.sheet_models`)."""

    def __init__(self) -> None:
        self._cache: dict[tuple[int, str, str], Any] = {}

    def _once(self, key: tuple[int, str, str], make: Callable[[], Any]) -> Any:
        if key not in self._cache:
            self._cache[key] = make()
        return self._cache[key]

    def __call__(self, images: dict[str, np.ndarray], context: dict[str, Any]) -> dict[str, Any]:
        from sim.systematics import overhead_systematics
        from vision.overhead.leds import locate_robot
        from vispos.studies.landmark_eval import onboard_detector

        scenario, robot = context["scenario"], context["robot"]
        if context["kind"] == "onboard":
            detect = self._once((id(scenario), "onboard", robot), lambda: onboard_detector(scenario, robot))
            found = detect(images["frame"], config=LANDMARK_CONFIG)
            return {
                "ok": bool(found.ok),
                "reason": found.reason,
                "detections": [
                    {k: v for k, v in d.to_dict().items() if k in ("id", "pose", "cov", "corners_px", "reason")}
                    for d in found.detections
                ],
            }
        camera = context["camera"]
        systematics = self._once((id(scenario), camera, robot), lambda: overhead_systematics(scenario, camera, robot))
        result = locate_robot(
            images["on"],
            images["off"],
            context["calibration"],
            scenario.robot(robot).leds,
            prior=context["prior"],
            roi=context["roi"],
            config=LED_CONFIG,
            systematics=systematics,
        )
        out = result.to_dict()
        return {k: out[k] for k in ("ok", "reason", "pose", "cov")} | {"centres_px": out["centres_px"] or [None] * 4}


def load_detector(spec: str) -> Detector:
    """The function named by ``spec``, ``module:function`` (an importable module) or ``path/file.py:function``;
    ValueError naming ``spec`` when it cannot be loaded or is not callable."""
    where, sep, name = spec.rpartition(":")
    if not sep or not where or not name:
        raise ValueError(f"--detector {spec!r}: expected module:function or file.py:function")
    try:
        if where.endswith(".py"):
            path = Path(where)
            if not path.is_file():
                raise ValueError(f"--detector {spec!r}: no such file {where}")
            loader = importlib.util.spec_from_file_location(path.stem, path)
            assert loader is not None and loader.loader is not None
            module = importlib.util.module_from_spec(loader)
            loader.loader.exec_module(module)
        else:
            module = importlib.import_module(where)
    except ImportError as exc:
        raise ValueError(f"--detector {spec!r}: cannot import {where}: {exc}") from None
    func = getattr(module, name, None)
    if not callable(func):
        raise ValueError(f"--detector {spec!r}: {where} has no function {name!r}")
    return func  # type: ignore[no-any-return]


def _vector(value: Any, n: int, what: str) -> list[float] | None:
    if value is None:
        return None
    arr = np.asarray(value, dtype=float).reshape(-1)
    if arr.size != n or not np.all(np.isfinite(arr)):
        raise ValueError(f"{what} must be {n} finite numbers or null, got {value!r}")
    return [float(v) for v in arr]


def _matrix(value: Any, what: str) -> list[list[float]] | None:
    flat = _vector(value, 9, what)
    return None if flat is None else [flat[0:3], flat[3:6], flat[6:9]]


def _points(value: Any, n: int, what: str) -> list[list[float] | None] | None:
    if value is None:
        return None
    if len(value) != n:
        raise ValueError(f"{what} must list {n} points, got {len(value)}")
    return [_vector(p, 2, f"{what}[{i}]") for i, p in enumerate(value)]


def _reason(value: Any, what: str) -> str | None:
    if value is not None and not isinstance(value, str):
        raise ValueError(f"{what} must be a string or null, got {value!r}")
    return value


def normalise(kind: str, output: Any, frame_id: str) -> dict[str, Any]:
    """A detector's ``output`` for frame ``frame_id`` checked against the interface (module docstring), with every
    key present and numbers as floats; ValueError naming the frame and the key otherwise."""
    where = f"detector output for frame {frame_id}"
    if not isinstance(output, Mapping) or not isinstance(output.get("ok"), bool | np.bool_):
        raise ValueError(f"{where}: must be a dict with a boolean 'ok', got {output!r:.200}")
    base = {"ok": bool(output["ok"]), "reason": _reason(output.get("reason"), f"{where}: reason")}
    if kind == "overhead":
        return base | {
            "pose": _vector(output.get("pose"), 3, f"{where}: pose"),
            "cov": _matrix(output.get("cov"), f"{where}: cov"),
            "centres_px": _points(output.get("centres_px"), 4, f"{where}: centres_px"),
        }
    detections = output.get("detections", [])
    if not isinstance(detections, list | tuple):
        raise ValueError(f"{where}: detections must be a list, got {detections!r:.200}")
    checked = []
    for i, det in enumerate(detections):
        at = f"{where}: detections[{i}]"
        if not isinstance(det, Mapping) or not isinstance(det.get("id"), int | np.integer):
            raise ValueError(f"{at} must be a dict with an integer 'id', got {det!r:.200}")
        checked.append(
            {
                "id": int(det["id"]),
                "pose": _vector(det.get("pose"), 3, f"{at}.pose"),
                "cov": _matrix(det.get("cov"), f"{at}.cov"),
                "corners_px": _points(det.get("corners_px"), 4, f"{at}.corners_px"),
                "reason": _reason(det.get("reason"), f"{at}.reason"),
            }
        )
    return base | {"detections": checked}


def run_detector(
    detector: Detector, kind: str, images: dict[str, np.ndarray], context: dict[str, Any]
) -> dict[str, Any]:
    """``detector``'s output on one frame, checked (:func:`normalise`); a detector that raises on the frame gives
    ``ok`` false with the reason ``raised <ExceptionType>`` (its outcome there, compared like any other)."""
    try:
        output = detector(images, context)
    except Exception as exc:  # the detector's failure on this frame is a result, not the check's
        output = {"ok": False, "reason": f"raised {type(exc).__name__}"}
    return normalise(kind, output, context["frame"])
