"""``vispos bench overhead``: time of the overhead LED pipeline beside OpenCV's ArUco detector.

In ONE process, interleaved round-robin, medians over the repeats:

- ``pipeline_full_ms``: :func:`vision.overhead.leds.locate_robot` on a whole 640x480 LEDs on/off pair
  (rendered once, sensor effects on, robot about 20 deg off the optical axis, with a prior);
- ``pipeline_roi_ms``: the same on the region of interest that :func:`roi_for_prior` predicts;
- ``aruco_detect_ms``: ``cv2.aruco.ArucoDetector.detectMarkers`` (CORNER_REFINE_SUBPIX) on a 640x480 grey
  frame with one marker (the field's yardstick, docs/benchmarks.md); ``full_over_aruco`` = full / ArUco;
- ``map_poses_per_s``: robot poses per second of the vectorised predicted-covariance map (eq. 18-23).
Goals: full pair <= 3 ms, ROI <= 1 ms (docs/benchmarks.md).
"""

from __future__ import annotations

import math
import statistics
import time
from collections.abc import Callable
from typing import Any

import cv2
import numpy as np

from sim.scenario import Scenario
from sim.testbed import Testbed
from uncertainty.overhead import CalibratedCamera, LedLayoutLike, predict_covariance
from vision.overhead.calibration import default_calibration
from vision.overhead.leds import LedPipelineConfig, locate_robot, pipeline_roi
from vispos.progress import progress
from vispos.studies.aruco import aruco_detector
from vispos.studies.bench.common import robot_off_axis

GOALS = {"pipeline_full_ms_max": 3.0, "pipeline_roi_ms_max": 1.0}


def aruco_frame(rng: np.random.Generator, size: tuple[int, int] = (640, 480), noise_sigma: float = 2.0) -> np.ndarray:
    """A grey frame with one 6x6 ArUco marker seen in perspective, plus Gaussian noise."""
    W, H = size
    marker = cv2.aruco.generateImageMarker(cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_6X6_250), 7, 160)
    marker = cv2.copyMakeBorder(marker, 20, 20, 20, 20, cv2.BORDER_CONSTANT, value=255)
    m = marker.shape[0]
    src = np.float32([[0, 0], [m, 0], [m, m], [0, m]])
    dst = np.float32([[250, 140], [420, 160], [410, 330], [240, 310]])
    frame = cv2.warpPerspective(
        marker, cv2.getPerspectiveTransform(src, dst), (W, H), flags=cv2.INTER_AREA, borderValue=150
    )
    noisy = frame.astype(np.float32) + rng.normal(0.0, noise_sigma, frame.shape).astype(np.float32)
    return np.clip(noisy, 0, 255).astype(np.uint8)


def bench_overhead(scenario: Scenario, camera: str | None = None, repeats: int = 50, seed: int = 0) -> dict[str, Any]:
    """Median times of the pipeline (whole pair, ROI) and of ArUco detection, side by side."""
    cam = scenario.cameras[0] if camera is None else scenario.camera(camera)
    robot = scenario.robot()
    calib = default_calibration(scenario.name, cam.name)
    rng = np.random.default_rng(seed)
    cfg = LedPipelineConfig()
    with Testbed(scenario) as tb:
        fe = tb.fisheye(cam.name)
        pose, _ = robot_off_axis(scenario, fe, robot.name, 20.0)
        pose[2] = 0.4
        tb.place(robot.name, pose)
        full = tb.overhead_pair(fe, robot.name, rng)
        roi = pipeline_roi(calib, pose, robot.leds, cfg)
        small = tb.overhead_pair(fe, robot.name, rng, roi=roi)
    frame = aruco_frame(rng)
    detector = aruco_detector(cv2.aruco.DICT_6X6_250)
    cases = {
        "pipeline_full_ms": lambda: locate_robot(full.on, full.off, calib, robot.leds, prior=pose, config=cfg),
        "pipeline_roi_ms": lambda: locate_robot(
            small.on, small.off, calib, robot.leds, prior=pose, roi=roi, config=cfg
        ),
        "aruco_detect_ms": lambda: detector.detectMarkers(frame),
    }
    checks = {
        "pipeline_full_ok": cases["pipeline_full_ms"]().ok,
        "pipeline_roi_ok": cases["pipeline_roi_ms"]().ok,
        "aruco_found": len(cases["aruco_detect_ms"]()[0]) == 1,
    }
    samples: dict[str, list[float]] = {k: [] for k in cases}
    for _ in progress(range(repeats), total=repeats, desc="bench overhead", unit="round"):
        for key, fn in cases.items():
            t0 = time.perf_counter()
            fn()
            samples[key].append(1e3 * (time.perf_counter() - t0))
    result: dict[str, Any] = {k: round(statistics.median(v), 4) for k, v in samples.items()}
    result["full_over_aruco"] = round(result["pipeline_full_ms"] / result["aruco_detect_ms"], 3)
    result["roi_over_aruco"] = round(result["pipeline_roi_ms"] / result["aruco_detect_ms"], 3)
    result["map_poses_per_s"] = round(map_poses_per_s(calib.fast, robot.leds, 1_000_000))
    result["goals"] = {
        **GOALS,
        "met": {
            "pipeline_full": result["pipeline_full_ms"] <= GOALS["pipeline_full_ms_max"],
            "pipeline_roi": result["pipeline_roi_ms"] <= GOALS["pipeline_roi_ms_max"],
            "map_1e6_per_s": result["map_poses_per_s"] >= 1e6,
        },
    }
    result.update(checks)
    result.update(
        {
            "camera": cam.name,
            "roi": list(roi) if roi else None,
            "robot_pose": [float(v) for v in pose],
            "off_axis_deg": 20.0,
            "repeats": repeats,
            "image_size": list(cam.resolution),
            "step_ms_full": cases["pipeline_full_ms"]().diagnostics["timings_ms"],
        }
    )
    return result


def format_overhead(result: dict[str, Any]) -> str:
    """A short text table of :func:`bench_overhead`'s result."""
    lines = [
        f"bench overhead: camera {result['camera']}, medians of {result['repeats']} interleaved rounds (ms)",
        f"pipeline, whole 640x480 pair   {result['pipeline_full_ms']:8.3f}   goal <= 3",
        f"pipeline, ROI {result['roi']}   {result['pipeline_roi_ms']:8.3f}   goal <= 1",
        f"ArUco detectMarkers 640x480    {result['aruco_detect_ms']:8.3f}",
        f"full / ArUco                   {result['full_over_aruco']:8.2f}",
        f"predicted-covariance map       {result['map_poses_per_s'] / 1e6:8.2f} M poses/s (goal >= 1)",
    ]
    return "\n".join(lines)


def map_poses_per_s(
    calib: CalibratedCamera,
    leds: LedLayoutLike,
    n: int = 1_000_000,
    *,
    repeats: int = 3,
    extent: float = 3.0,
    seed: int = 0,
    workers: int | None = None,
    timer: Callable[[], float] = time.perf_counter,
) -> float:
    """Robot poses per second of :func:`predict_covariance` on an uncertainty map (median of ``repeats``).

    The poses are a square grid of about ``n`` cells, ``extent`` metres either side of the camera's nadir,
    with seeded random headings; ``calib`` is used as given (give an ``OverheadCalibration``'s ``fast``
    twin: that is what maps use).
    """
    if n < 1 or repeats < 1:
        raise ValueError(f"n and repeats must be positive, got {n}, {repeats}")
    side = max(1, round(math.sqrt(n)))
    xk, yk, _ = calib.position
    gx, gy = np.meshgrid(np.linspace(xk - extent, xk + extent, side), np.linspace(yk - extent, yk + extent, side))
    rng = np.random.default_rng(seed)
    poses = np.stack([gx.ravel(), gy.ravel(), rng.uniform(-np.pi, np.pi, side * side)], axis=-1)
    rates = []
    for _ in range(repeats):
        t0 = timer()
        predict_covariance(calib, poses, leds, workers=workers)
        rates.append(poses.shape[0] / max(timer() - t0, 1e-12))
    return float(np.median(rates))
