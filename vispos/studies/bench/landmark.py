"""``vispos bench landmark``: time of the coded-landmark pipeline beside OpenCV's ArUco detector.

A handful of robot poses (``--poses``, default 6) with the camera 2-3 m from a landmark, up to 60 deg off its
normal, facing it +-8 deg (:func:`vispos.studies.landmark_eval.sample_poses`, fixed seed). At each, two 640x480
on-board frames are rendered with the same camera and the same sensor effects (the same seed): one of our
landmark, one with the ArUco stand-in (DICT_4X4_250, black square 190 mm on the same A4 sheet, see
:mod:`vispos.studies.landmark_eval`) in its place. The testbed is closed before timing; then, in ONE process,
interleaved round-robin, medians over every (round, frame):

- ``pipeline_ms``: :func:`vision.landmark.detect.detect_landmarks` on our frame (RGB, the whole pipeline:
  segmentation, edges, code, pose and covariance, for every landmark in view: ``poses[k].landmarks_read``);
- ``aruco_detect_ms``: ``cv2.aruco.ArucoDetector.detectMarkers`` (CORNER_REFINE_SUBPIX) on the grey ArUco
  frame (no pose; ``aruco_pnp_ms`` is ``solvePnP(SOLVEPNP_IPPE_SQUARE)`` on its corners);
  ``ours_over_aruco`` = pipeline / ArUco (goal <= 2); ``aruco_detect_ms_on_our_frames``: detectMarkers on
  our frames, which hold no marker;
- ``corner_err_px_ours`` / ``corner_err_px_aruco``: median corner error (px) of each against its ground
  truth (our inner-frame corners; the marker's black-square corners) over all corners of those frames
  (goal: ours <= ArUco's), with the maxima beside; ``corner_err_px_aruco_w1``: ArUco with
  ``relativeCornerRefinmentWinSize`` = 1.0 (see :mod:`vispos.studies.landmark_eval`);
- ``map_poses_per_s``: robot poses per second of :func:`uncertainty.landmark.predict_covariance` on a
  1e6-cell map (:func:`map_poses_per_s`; goal >= 1e6).
"""

from __future__ import annotations

import math
import statistics
import time
from typing import Any

import cv2
import numpy as np

from sim.frames import onboard_pose
from sim.landmarks import inner_frame_corners_px
from sim.scenario import Scenario
from sim.scenario.model import OnboardCamera
from sim.sensor import CleanFrame, apply_sensor
from sim.testbed import Testbed, onboard_intrinsics
from uncertainty.landmark import facing_heading, predict_covariance
from uncertainty.onboard_camera import CameraMount
from vispos.progress import progress
from vispos.studies.aruco import (
    ARUCO_DICT_NAME,
    ARUCO_WIDE_WINDOW,
    ArucoStandIn,
    aruco_corners_world,
    aruco_detector,
    aruco_robot_pose,
    aruco_side,
)
from vispos.studies.landmark_eval import onboard_detector, other_outlines, sample_poses

GOALS = {"ours_over_aruco_max": 2.0, "map_poses_per_s_min": 1e6, "corner_err": "median of ours <= median of ArUco"}
DIST_RANGE_M = (2.0, 3.0)


def _frame(tb: Testbed, robot: str, seed: int) -> np.ndarray:
    layers = tb.onboard_clean(robot)
    return apply_sensor(
        CleanFrame(layers.reflectance, layers.emission), tb.scenario.onboard_sensor, np.random.default_rng(seed)
    )


def bench_landmark(
    scenario: Scenario, robot: str | None = None, repeats: int = 50, n_poses: int = 6, seed: int = 0
) -> dict[str, Any]:
    """Median times of our pipeline and of ArUco detection on the same poses, their corner errors and the
    speed of the predicted-covariance map (module docstring)."""
    spec = scenario.robot(robot)
    cam = spec.camera
    K = onboard_intrinsics(scenario, spec.name)
    mount = CameraMount.of(cam)
    detect = onboard_detector(scenario, spec.name)
    frames: list[dict[str, Any]] = []
    with Testbed(scenario) as tb, ArucoStandIn(tb) as stand_in:
        samples = sample_poses(
            scenario,
            spec,
            n_poses,
            np.random.default_rng(seed),
            dist_range=DIST_RANGE_M,
            strata=1,
            others=other_outlines(tb, spec.name),
        )
        for s in samples:
            pose = np.asarray(s.pose, dtype=float)
            tb.place(spec.name, pose)
            ours = _frame(tb, spec.name, s.seed)
            truth = inner_frame_corners_px(tb, spec.name, s.landmark)
            with stand_in.shown(s.landmark) as marker:
                aruco = _frame(tb, spec.name, s.seed)
                R_wc, t_wc = onboard_pose(cam, pose)
                a_truth = K.project((aruco_corners_world(marker.corners) - t_wc) @ R_wc)
            frames.append(
                {
                    "sample": s,
                    "rgb": ours,
                    "truth": truth,
                    "grey": cv2.cvtColor(aruco, cv2.COLOR_RGB2GRAY),
                    "our_grey": cv2.cvtColor(ours, cv2.COLOR_RGB2GRAY),
                    "aruco_truth": a_truth,
                    "marker_id": stand_in.marker_id(s.landmark),
                }
            )
    detector = aruco_detector()
    wide = aruco_detector(relative_window=ARUCO_WIDE_WINDOW)

    def ours_fn(f: dict[str, Any]) -> Any:
        return detect(f["rgb"])

    # checks and corner errors (also the warm-up)
    err_ours: list[float] = []
    err_aruco: list[float] = []
    err_wide: list[float] = []
    pnp_ms: list[float] = []
    found = {"ours": 0, "aruco": 0}
    for f in frames:
        lid = f["sample"].landmark
        res = ours_fn(f)
        f["n_read"] = len(res.detections)
        det = next((d for d in res.detections if d.id == lid and d.pose is not None), None)
        if det is not None:
            found["ours"] += 1
            err_ours += np.linalg.norm(np.asarray(det.corners_px) - f["truth"], axis=1).tolist()
        corners, ids, _ = detector.detectMarkers(f["grey"])
        got = [] if ids is None else [int(i) for i in ids.ravel()]
        if f["marker_id"] in got:
            found["aruco"] += 1
            c = np.asarray(corners[got.index(f["marker_id"])], dtype=float).reshape(4, 2)
            err_aruco += np.linalg.norm(c - f["aruco_truth"], axis=1).tolist()
            t0 = time.perf_counter()
            aruco_robot_pose(c, K, scenario.landmark(lid), mount, aruco_side())
            pnp_ms.append(1e3 * (time.perf_counter() - t0))
        corners, ids, _ = wide.detectMarkers(f["grey"])
        got = [] if ids is None else [int(i) for i in ids.ravel()]
        if f["marker_id"] in got:
            c = np.asarray(corners[got.index(f["marker_id"])], dtype=float).reshape(4, 2)
            err_wide += np.linalg.norm(c - f["aruco_truth"], axis=1).tolist()
        detector.detectMarkers(f["our_grey"])

    cases = {
        "pipeline_ms": ours_fn,
        "aruco_detect_ms": lambda f: detector.detectMarkers(f["grey"]),
        "aruco_detect_ms_on_our_frames": lambda f: detector.detectMarkers(f["our_grey"]),
    }
    samples_ms: dict[str, list[list[float]]] = {k: [[] for _ in frames] for k in cases}
    for _ in progress(range(repeats), total=repeats, desc="bench landmark", unit="round"):
        for i, f in enumerate(frames):
            for key, fn in cases.items():
                t0 = time.perf_counter()
                fn(f)
                samples_ms[key][i].append(1e3 * (time.perf_counter() - t0))
    result: dict[str, Any] = {
        k: round(statistics.median([x for per in v for x in per]), 4) for k, v in samples_ms.items()
    }
    result["ours_over_aruco"] = round(result["pipeline_ms"] / result["aruco_detect_ms"], 3)
    result["corner_err_px_ours"] = round(float(np.median(err_ours)), 4) if err_ours else None
    result["corner_err_px_aruco"] = round(float(np.median(err_aruco)), 4) if err_aruco else None
    result["corner_err_px_aruco_w1"] = round(float(np.median(err_wide)), 4) if err_wide else None
    result["corner_err_px_ours_max"] = round(float(np.max(err_ours)), 4) if err_ours else None
    result["corner_err_px_aruco_max"] = round(float(np.max(err_aruco)), 4) if err_aruco else None
    result["aruco_pnp_ms"] = round(float(np.median(pnp_ms)), 4) if pnp_ms else None
    result["map_poses_per_s"] = round(map_poses_per_s(1_000_000))
    corner_ok = (
        result["corner_err_px_ours"] is not None
        and result["corner_err_px_aruco"] is not None
        and result["corner_err_px_ours"] <= result["corner_err_px_aruco"]
    )
    result["goals"] = {
        **GOALS,
        "met": {
            "ours_over_aruco": result["ours_over_aruco"] <= GOALS["ours_over_aruco_max"],
            "corner_err_ours_le_aruco": bool(corner_ok),
            "map_1e6_per_s": result["map_poses_per_s"] >= GOALS["map_poses_per_s_min"],
        },
    }
    result.update(
        {
            "detected_ours": found["ours"],
            "detected_aruco": found["aruco"],
            "frames": len(frames),
            "aruco_dictionary": ARUCO_DICT_NAME,
            "repeats": repeats,
            "image_size": list(cam.resolution),
            "robot": spec.name,
            "poses": [
                {
                    "landmark": f["sample"].landmark,
                    "robot_pose": [round(v, 6) for v in f["sample"].pose],
                    "distance_m": round(f["sample"].distance_m, 4),
                    "angle_deg": round(f["sample"].angle_deg, 3),
                    "jitter_deg": round(f["sample"].jitter_deg, 3),
                    "landmarks_read": f["n_read"],
                    "pipeline_ms": round(statistics.median(samples_ms["pipeline_ms"][i]), 4),
                    "aruco_detect_ms": round(statistics.median(samples_ms["aruco_detect_ms"][i]), 4),
                }
                for i, f in enumerate(frames)
            ],
            "method": "frames rendered first (testbed closed), then interleaved round-robin over rounds x frames "
            "in one process; medians, wall-clock ms",
        }
    )
    return result


def format_landmark(result: dict[str, Any]) -> str:
    """A short text table of :func:`bench_landmark`'s result."""
    lines = [
        f"bench landmark: {result['frames']} frames at 2-3 m, medians of {result['repeats']} interleaved rounds",
        f"ours: detect_landmarks (RGB, pose + covariance)  {result['pipeline_ms']:8.3f} ms",
        f"ArUco {result['aruco_dictionary']} detectMarkers (grey)   {result['aruco_detect_ms']:8.3f} ms"
        f"   (+ solvePnP {result['aruco_pnp_ms']} ms)",
        f"ours / ArUco                                    {result['ours_over_aruco']:8.2f}     goal <= 2",
        f"corner error median (px): ours {result['corner_err_px_ours']}, ArUco {result['corner_err_px_aruco']}"
        f"   (max {result['corner_err_px_ours_max']} / {result['corner_err_px_aruco_max']})   goal ours <= ArUco",
        f"predicted-covariance map  {result['map_poses_per_s'] / 1e6:8.2f} M poses/s (goal >= 1)",
    ]
    return "\n".join(lines)


def map_poses_per_s(n: int = 1_000_000, repeats: int = 3, workers: int = 1) -> float:
    """Poses per second of :func:`predict_covariance` on an ``n``-cell map in front of a landmark.

    The paper's camera (640 x 480, 7.5 um pixels, f = 4 mm, mounted 0.38 m ahead of the robot centre) and
    an A4 inner frame (154 x 241 mm); the robot faces the landmark (:func:`facing_heading`) at each cell of a
    square grid over 0.5-6 m in front of it. Best of ``repeats`` runs.
    """
    side = max(int(math.sqrt(n)), 1)
    gx, gy = np.meshgrid(np.linspace(0.5, 6.0, side), np.linspace(-3.0, 3.0, side))
    xy = np.column_stack([gx.ravel(), gy.ravel()])
    camera = OnboardCamera((640, 480), (4.8e-3, 3.6e-3), 4e-3, (0.38, 0.0, 0.0))
    X_L = np.array([0.0, 0.0, 0.0])
    poses = np.column_stack([xy, facing_heading(xy, X_L, CameraMount.of(camera))])
    poses = poses[np.isfinite(poses[:, 2])]
    best = math.inf
    for _ in range(max(int(repeats), 1)):
        t0 = time.perf_counter()
        predict_covariance(poses, X_L, (0.077, 0.1205), camera, workers=workers)
        best = min(best, time.perf_counter() - t0)
    return poses.shape[0] / best
