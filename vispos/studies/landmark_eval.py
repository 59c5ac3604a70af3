"""Accuracy of the coded-landmark positioning on rendered on-board frames, beside OpenCV's ArUco.

Poses. For each trial the position of the robot's CAMERA is drawn: at a distance ``l`` from the landmark
centre (the paper's ``l``, eq. 9; the robot centre is the mount's 0.38 m farther), stratified so that each of
1-2, 2-3, 3-4, 4-5 m gets a quarter of the poses (uniform within), at an angle uniform in +-60 deg off the
normal of a landmark of the scenario drawn at random (:func:`sample_poses`). The robot faces the landmark
(the heading that puts the landmark centre on the optical axis, as :func:`uncertainty.landmark.facing_heading`
turns it on the spot), turned further by a random ``delta`` uniform in +-8 deg so that the landmark is not
always at the image centre; the robot centre is put where that heading puts the camera on the drawn point.
A draw is kept when the robot's footprint is free (:func:`sim.placement.is_free`, clear of the other
robots) and the lines of sight from the camera to the sheet's centre and both vertical edges miss every
obstacle, interior wall and other robot (all are taller than the sheet's top); else it is drawn again. Each
trial has its own sensor seed.

Our pipeline. The on-board frame is rendered with the scenario's sensor effects (seeded) and
:func:`vision.landmark.detect.detect_landmarks` runs with the scenario's intrinsics, pixel pitch, focal
length, camera mount and landmark poses, twice on the same frame: with the default sheet estimator (every edge
of the sheet, its two-level covariance from the camera's shipped edge calibration, ``docs/error-model.md``)
and with the paper's estimator (eq. 9-13, its covariance eq. 24-29 with sigma = 1 px, the paper's primary
uncertainty). Compared: the target found with the right id and a pose ("detected"), id errors (a detection
whose id is none of the landmarks whose sheet covers any pixel of the frame: must be 0), the inner-frame
corner errors (px) against :func:`sim.landmarks.inner_frame_corners_px`, the position and heading errors
against the true robot pose (median, 95th percentile, RMS), and the covariance the pipeline reports (NEES)
and the paper's prediction at the true pose (:func:`uncertainty.landmark.predict_covariance`: area95 and
sigma_theta). A trial is "eligible" when at least 97 % of the sheet is seen (unoccluded) and the prediction
is valid (in view, <= 60 deg, not too small). The pipeline uses the scenario's landmark pose; the sheet's
face is ``sim.world.LANDMARK_STANDOFF`` = 0.1 mm in front of it (a sheet's thickness), negligible beside the
errors here.

ArUco. At the same poses, with the same camera and the same sensor effects (the same seed), the target
landmark's quad is swapped for an ArUco marker on the same A4 sheet and detected by OpenCV
(:mod:`vispos.studies.aruco`: the marker, the detector, the pose by IPPE, the swap).
Times: ours the whole ``detect_landmarks`` (the paper's estimator is timed once, after the others); ArUco
``detectMarkers`` alone (grey conversion not timed), ``solvePnP`` reported apart; each the fastest of
:data:`TIME_REPEATS` alternating runs (:func:`run_trials`).
"""

from __future__ import annotations

import functools
import itertools
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field, replace
from typing import Any

import cv2
import numpy as np

from sim.fix_models import known_landmarks, sheet_models
from sim.frames import onboard_pose
from sim.groundtruth import seen_pixels
from sim.landmarks import inner_frame_corners_px, sheet_visible_fraction
from sim.placement import footprint, is_free, line_of_sight, robot_behind_camera
from sim.scenario.model import Landmark, Robot, Scenario
from sim.sensor import CleanFrame, apply_sensor
from sim.testbed import Testbed, onboard_intrinsics
from uncertainty.landmark import Prediction, predict_covariance
from uncertainty.onboard_camera import CameraMount
from uncertainty.se2 import wrap_angle
from uncertainty.sheet_errors import EdgeNoise, EdgeResponse
from vision.jsonable import jsonable
from vision.landmark.detect import LandmarkResult, detect_landmarks
from vision.landmark.layout import DEFAULT_LAYOUT, LandmarkLayout
from vision.pinhole import PinholeIntrinsics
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

__all__ = [
    "ANGLE_BINS_DEG",
    "COMPARISON_COLUMNS",
    "DIST_BINS_M",
    "EVAL_COLUMNS",
    "FLIP_DEG",
    "GOAL_BAND_M",
    "GOAL_HEADING_RMS_DEG",
    "GOAL_POSITION_RMS_CM",
    "METHODS",
    "LandmarkTrial",
    "MethodResult",
    "OnboardObservation",
    "PoseSample",
    "comparison_rows",
    "eval_rows",
    "observe_onboard",
    "onboard_detector",
    "predicted_fix",
    "run_trials",
    "sample_poses",
    "target_result",
]

DIST_RANGE_M = (1.0, 5.0)
MAX_ANGLE_DEG = 60.0
JITTER_DEG = 8.0
DIST_BINS_M = (1.0, 2.0, 3.0, 4.0, 5.0)
ANGLE_BINS_DEG = (0.0, 20.0, 40.0, 60.0)
FLIP_DEG = 20.0
MIN_VISIBLE = 0.97
NEES_95_3DOF = 7.814727903251178  # chi2 quantile, 3 dof, 0.95
TIME_REPEATS = 3


# ==================================================================================== poses
@dataclass(frozen=True)
class PoseSample:
    """A robot pose in front of a landmark: camera distance ``l`` (m) and signed angle off the normal (deg,
    counter-clockwise seen from above), the heading turn ``jitter_deg`` off the facing heading, and the
    trial's sensor seed."""

    landmark: int
    pose: tuple[float, float, float]
    distance_m: float
    angle_deg: float
    jitter_deg: float
    seed: int


def camera_placed_pose(camera_xy: np.ndarray, lm: Landmark, mount: CameraMount, jitter: float = 0.0) -> np.ndarray:
    """The robot pose whose camera is at ``camera_xy`` with its optical axis ``jitter`` (rad) off the landmark
    centre: heading = facing heading + ``jitter``, robot centre = camera - R(heading) (m_x, m_y)."""
    d = np.asarray(lm.position[:2]) - np.asarray(camera_xy, dtype=float)
    return robot_behind_camera(camera_xy, np.arctan2(d[1], d[0]) - mount.yaw + jitter, mount)


def other_outlines(testbed: Testbed, robot: str) -> list[np.ndarray]:
    """Footprints of every other robot at its current pose."""
    return [footprint(r.spec, r.pose) for name, r in testbed.world.robots.items() if name != robot]


def sample_poses(
    scenario: Scenario,
    robot: Robot,
    n: int,
    rng: np.random.Generator,
    *,
    dist_range: tuple[float, float] = DIST_RANGE_M,
    max_angle_deg: float = MAX_ANGLE_DEG,
    jitter_deg: float = JITTER_DEG,
    others: Sequence[np.ndarray] = (),
    landmarks: Sequence[int] | None = None,
    strata: int = 4,
    angle_strata: int = 1,
    tries_per_geometry: int = 24,
    max_tries: int = 200_000,
) -> list[PoseSample]:
    """``n`` random poses in front of the scenario's landmarks (module docstring), each with a sensor seed.

    The camera distance is stratified: pose k is drawn uniformly in the ``k mod strata``-th of ``strata``
    equal parts of ``dist_range`` (1-2, 2-3, 3-4, 4-5 m by default), so every distance bin gets the same
    number of poses although far poses fit in front of fewer landmarks (42, on the partition, is 3.4 m from
    the east wall; oblique far views of 17 are cut by the partition). With the distance, the angle off the
    normal is drawn (uniform in +-``max_angle_deg``; with ``angle_strata`` > 1 its magnitude is stratified too:
    pose k takes the ``(k // strata) mod angle_strata``-th of ``angle_strata`` equal parts of [0, ``max_angle_deg``],
    uniform within, and a random sign); then a landmark and the heading turn are drawn until the pose is free with
    a clear line of sight (at most ``tries_per_geometry`` times, else a new distance and angle)."""
    mount = CameraMount.of(robot.camera)
    pool = [scenario.landmark(i) for i in landmarks] if landmarks is not None else list(scenario.landmarks)
    if not pool:
        raise ValueError(f"scenario {scenario.name!r} has no landmarks")
    out: list[PoseSample] = []
    tries = 0
    edges = np.linspace(dist_range[0], dist_range[1], max(int(strata), 1) + 1)
    angle_edges = np.linspace(0.0, max_angle_deg, max(int(angle_strata), 1) + 1)
    while tries < max_tries:
        k = len(out) % (len(edges) - 1)
        dist = float(rng.uniform(edges[k], edges[k + 1]))
        if len(angle_edges) == 2:
            angle = float(rng.uniform(-max_angle_deg, max_angle_deg))
        else:
            j = (len(out) // (len(edges) - 1)) % (len(angle_edges) - 1)
            angle = float(rng.uniform(angle_edges[j], angle_edges[j + 1]) * rng.choice((-1.0, 1.0)))
        for _ in range(tries_per_geometry):
            tries += 1
            lm = pool[int(rng.integers(len(pool)))]
            jitter = float(rng.uniform(-jitter_deg, jitter_deg))
            a = lm.normal + np.radians(angle)
            cam_xy = np.asarray(lm.position[:2]) + dist * np.array([np.cos(a), np.sin(a)])
            pose = camera_placed_pose(cam_xy, lm, mount, np.radians(jitter))
            if is_free(scenario, robot, pose, others=others) and line_of_sight(scenario, cam_xy, lm, others):
                out.append(
                    PoseSample(lm.id, tuple(float(v) for v in pose), dist, angle, jitter, int(rng.integers(2**63)))
                )
                break
        if len(out) == n:
            return out
    raise ValueError(
        f"found only {len(out)} of {n} free poses in front of landmarks of scenario "
        f"{scenario.name!r} after {max_tries} tries"
    )


# ==================================================================================== trials
@dataclass
class MethodResult:
    """What one method (ours or ArUco) made of one frame (SI units, angles in rad unless _deg)."""

    detected: bool
    reason: str | None
    ids: list[int]
    id_errors: int
    corners_px: list | None
    corner_err_px: list[float] | None
    estimate: tuple[float, float, float] | None
    error_xy_m: float | None
    error_theta_rad: float | None
    time_ms: float
    cov: list | None = None
    area95_cm2: float | None = None
    nees: float | None = None
    pnp_ms: float | None = None
    cov_frame: list | None = None
    cov_sys: list | None = None


@dataclass
class LandmarkTrial:
    """One pose: the frames of our landmark and of the ArUco stand-in, and what each method found (``ours``: the
    default sheet estimator; ``paper``: the paper's estimator, eq. 9-13, on the same frame)."""

    index: int
    landmark: int
    pose: tuple[float, float, float]
    distance_m: float
    angle_deg: float
    jitter_deg: float
    seed: int
    visible_fraction: float
    ids_in_view: list[int]
    predicted_valid: bool
    predicted_reason: int
    predicted_area95_cm2: float | None
    predicted_sigma_theta_deg: float | None
    eligible: bool
    ours: MethodResult
    aruco: MethodResult | None = None
    aruco_w1: MethodResult | None = None
    paper: MethodResult | None = None
    marker_id: int | None = None
    render_ms: float = 0.0
    extra: dict[str, Any] = field(default_factory=dict)

    def to_dict(self) -> dict:
        """JSON-ready record (NaN -> None)."""
        return jsonable(asdict(self))


def _pose_errors(estimate: np.ndarray | None, truth: np.ndarray) -> tuple[float | None, float | None]:
    if estimate is None:
        return None, None
    return float(np.hypot(*(estimate[:2] - truth[:2]))), float(wrap_angle(estimate[2] - truth[2]))


@dataclass(frozen=True)
class OnboardObservation:
    """One sensed on-board frame and its ground truth: the RGB ``image`` (None: rendered, not yet sensed), the
    render ``layers``, the ids of the landmark sheets covering any pixel (``in_view``), the fraction of the
    target sheet seen and the target's true inner-frame corners (4, 2) px
    (:func:`sim.landmarks.inner_frame_corners_px`)."""

    image: np.ndarray | None
    layers: Any
    in_view: list[int]
    visible_fraction: float
    truth_px: np.ndarray


def render_onboard(
    testbed: Testbed, robot: str, landmark_id: int, layout: LandmarkLayout = DEFAULT_LAYOUT
) -> OnboardObservation:
    """Render ``robot``'s on-board view in the current state with the ground truth of landmark ``landmark_id``,
    not yet sensed (``image`` None; :func:`observe_onboard` senses it)."""
    layers = testbed.onboard_clean(robot)
    in_view = [q.id for q in testbed.landmark_truth(robot, layers) if q.pixels > 0]
    return OnboardObservation(
        None,
        layers,
        in_view,
        sheet_visible_fraction(testbed, robot, landmark_id, layers),
        inner_frame_corners_px(testbed, robot, landmark_id, layout),
    )


def sense_onboard(testbed: Testbed, layers: Any, rng: np.random.Generator) -> np.ndarray:
    """A sensed RGB frame of on-board render ``layers`` (the scenario's on-board sensor effects, noise and
    illumination from ``rng``)."""
    return apply_sensor(CleanFrame(layers.reflectance, layers.emission), testbed.scenario.onboard_sensor, rng)


def observe_onboard(
    testbed: Testbed,
    robot: str,
    landmark_id: int,
    rng: np.random.Generator,
    layout: LandmarkLayout = DEFAULT_LAYOUT,
    clean: OnboardObservation | None = None,
) -> OnboardObservation:
    """Render (unless ``clean``, a :func:`render_onboard` of the same landmark in the same state, is given) and
    sense ``robot``'s on-board frame in the current state (sensor noise and illumination from ``rng``) with the
    ground truth of landmark ``landmark_id``."""
    clean = render_onboard(testbed, robot, landmark_id, layout) if clean is None else clean
    return replace(clean, image=sense_onboard(testbed, clean.layers, rng))


def onboard_detector(
    scenario: Scenario,
    robot: str | None = None,
    layout: LandmarkLayout = DEFAULT_LAYOUT,
    sigma_px: float = 1.0,
    *,
    estimator: str = "sheet",
    noise: EdgeNoise | None = None,
    response: EdgeResponse | None = None,
    shipped: bool = True,
) -> Callable[[np.ndarray], LandmarkResult]:
    """:func:`vision.landmark.detect.detect_landmarks` bound to ``robot``'s on-board camera (intrinsics, pixel
    pitch, focal length, mount) and the scenario's wall landmarks (poses and heights): ``detector(rgb) ->
    result``. ``estimator`` "sheet" (the default) or "paper"; the sheet estimator's error model takes the
    per-frame edge ``noise`` and the edge detector's ``response`` (default: the camera's shipped calibration,
    :func:`sim.fix_models.sheet_models`, unless ``shipped`` is False; without noise, each image's line-fit
    residuals; without a response, the edges where they are seen) and the systematic standard deviations of
    the scenario's tolerances (:func:`sim.systematics.sheet_systematics`)."""
    cam = scenario.robot(robot).camera
    return functools.partial(
        detect_landmarks,
        K=onboard_intrinsics(scenario, robot),
        pixel_pitch=cam.pixel_pitch,
        focal=cam.focal,
        mount=CameraMount.of(cam),
        landmark_poses=known_landmarks(scenario),
        layout=layout,
        sigma_px=sigma_px,
        estimator=estimator,
        sheet_model=sheet_models(scenario, robot, noise, response, shipped=shipped),
    )


def predicted_fix(
    scenario: Scenario,
    robot: Robot,
    lm: Landmark,
    pose: np.ndarray,
    layout: LandmarkLayout = DEFAULT_LAYOUT,
    sigma_px: float = 1.0,
) -> Prediction:
    """The paper's closed-form prediction (eq. 24-29, :func:`uncertainty.landmark.predict_covariance`) of the fix
    on ``lm`` at the robot pose ``pose`` [x, y, theta], with primary uncertainty ``sigma_px`` (1 px: the paper's)."""
    cam = robot.camera
    return predict_covariance(
        np.asarray(pose, dtype=float)[None],
        lm.pose,
        (layout.inner_frame_size[0] / 2.0, layout.inner_frame_size[1] / 2.0),
        cam,
        sigma_px,
        camera_height_offset=cam.position[2] - lm.position[2],
    )


def target_result(
    res: Any, ms: float, target: int, truth_px: np.ndarray, in_view: list[int], pose: np.ndarray
) -> MethodResult:
    """What :func:`vision.landmark.detect.detect_landmarks`' result ``res`` says of landmark ``target`` at the
    true robot ``pose``: detected (a detection of ``target`` with a pose), id errors (ids read whose sheet is
    not in view), corners and their errors against ``truth_px``, pose errors, covariance and NEES."""
    ids = [int(d.id) for d in res.detections]
    id_errors = sum(1 for i in ids if i not in in_view)
    det = next((d for d in res.detections if d.id == target and d.pose is not None), None)
    if det is None:
        reason = res.reason or ("wrong_id" if ids else "not_found")
        return MethodResult(False, reason, ids, id_errors, None, None, None, None, None, ms)
    corners = np.asarray(det.corners_px, dtype=float)
    err_xy, err_th = _pose_errors(det.pose, pose)
    e = np.asarray(det.pose, dtype=float) - pose
    e[2] = wrap_angle(e[2])
    try:
        nees = float(e @ np.linalg.solve(det.cov, e))
    except np.linalg.LinAlgError:
        nees = None
    return MethodResult(
        True,
        None,
        ids,
        id_errors,
        corners.tolist(),
        np.linalg.norm(corners - truth_px, axis=1).tolist(),
        tuple(float(v) for v in det.pose),
        err_xy,
        err_th,
        ms,
        np.asarray(det.cov).tolist(),
        det.area95_cm2,
        nees,
        cov_frame=None if det.cov_frame is None else np.asarray(det.cov_frame).tolist(),
        cov_sys=None if det.cov_sys is None else np.asarray(det.cov_sys).tolist(),
    )


def _aruco(
    detected: tuple,
    ms: float,
    marker_id: int,
    truth_px: np.ndarray,
    pose: np.ndarray,
    K: PinholeIntrinsics,
    lm: Landmark,
    mount: CameraMount,
    side: float,
) -> MethodResult:
    corners, ids, _ = detected
    found = [] if ids is None else [int(i) for i in np.asarray(ids).ravel()]
    id_errors = sum(1 for i in found if i != marker_id)
    if marker_id not in found:
        return MethodResult(
            False, "wrong_id" if found else "not_found", found, id_errors, None, None, None, None, None, ms
        )
    c = np.asarray(corners[found.index(marker_id)], dtype=float).reshape(4, 2)
    t0 = time.perf_counter()
    est = aruco_robot_pose(c, K, lm, mount, side)
    pnp_ms = 1e3 * (time.perf_counter() - t0)
    err_xy, err_th = _pose_errors(est, pose)
    return MethodResult(
        True,
        None if est is not None else "pnp_failed",
        found,
        id_errors,
        c.tolist(),
        np.linalg.norm(c - truth_px, axis=1).tolist(),
        None if est is None else tuple(float(v) for v in est),
        err_xy,
        err_th,
        ms,
        pnp_ms=pnp_ms,
    )


def run_trials(
    testbed: Testbed,
    samples: Sequence[PoseSample],
    robot: str | None = None,
    *,
    aruco: bool = True,
    layout: LandmarkLayout = DEFAULT_LAYOUT,
    time_repeats: int = TIME_REPEATS,
    desc: str = "landmark accuracy",
) -> list[LandmarkTrial]:
    """Render and evaluate every sample (module docstring); the robot's pose is restored afterwards.

    Both frames of a pose are rendered first; then the two detectors run alternately ``time_repeats``
    times on their frames; the first run's result is evaluated and the time is the FASTEST run: measured on
    the 2-core test machine, for a while after a render (a loop of 20 calls, ~40 ms) calls stall by ~4 ms
    scheduler ticks (medians of 3 alternating runs were then 2-4x the steady value for ours, whose calls are
    longer and get hit more often). ``vispos bench landmark`` times both on rendered frames with no render in
    between."""
    sc = testbed.scenario
    spec = sc.robot(robot)
    cam = spec.camera
    K = onboard_intrinsics(sc, spec.name)
    mount = CameraMount.of(cam)
    detect = onboard_detector(sc, spec.name, layout)
    detect_paper = onboard_detector(sc, spec.name, layout, estimator="paper")
    detectors = {"aruco": aruco_detector(), "aruco_w1": aruco_detector(relative_window=ARUCO_WIDE_WINDOW)}
    side = aruco_side(layout)
    home = testbed.world.robots[spec.name].pose.copy()
    trials: list[LandmarkTrial] = []
    with ArucoStandIn(testbed, layout) as stand_in:
        try:
            for i, s in enumerate(progress(samples, total=len(samples), desc=desc, unit="pose")):
                lm = sc.landmark(s.landmark)
                pose = np.asarray(s.pose, dtype=float)
                testbed.place(spec.name, pose)
                pred = predicted_fix(sc, spec, lm, pose, layout)
                t0 = time.perf_counter()
                obs = observe_onboard(testbed, spec.name, lm.id, np.random.default_rng(s.seed), layout)
                render_ms = 1e3 * (time.perf_counter() - t0)
                image, in_view, visible, truth_px = obs.image, obs.in_view, obs.visible_fraction, obs.truth_px
                extra: dict[str, Any] = {}
                if aruco:
                    with stand_in.shown(lm.id) as marker:
                        a_layers = testbed.onboard_clean(spec.name)
                        a_image = sense_onboard(testbed, a_layers, np.random.default_rng(s.seed))
                        R_wc, t_wc = onboard_pose(cam, pose)
                        a_truth = K.project((aruco_corners_world(marker.corners, layout) - t_wc) @ R_wc)
                        extra["aruco_seen_px"] = seen_pixels(a_layers, marker.body)
                    a_grey = cv2.cvtColor(a_image, cv2.COLOR_RGB2GRAY)
                    extra["aruco_truth_px"] = a_truth.tolist()

                def run_ours(image: np.ndarray = image) -> Any:
                    return detect(image)

                runs: dict[str, tuple[Any, list[float]]] = {}
                cases = {"ours": run_ours}
                if aruco:
                    for key, detector in detectors.items():
                        cases[key] = lambda g=a_grey, d=detector: d.detectMarkers(g)
                for _ in range(max(int(time_repeats), 1)):
                    for key, fn in cases.items():
                        t0 = time.perf_counter()
                        out = fn()
                        dt = 1e3 * (time.perf_counter() - t0)
                        runs.setdefault(key, (out, []))[1].append(dt)
                res, ts = runs["ours"]
                ours = target_result(res, float(np.min(ts)), lm.id, truth_px, in_view, pose)
                t0 = time.perf_counter()
                res_paper = detect_paper(image)
                paper = target_result(res_paper, 1e3 * (time.perf_counter() - t0), lm.id, truth_px, in_view, pose)
                valid = bool(pred.valid[0])
                trial = LandmarkTrial(
                    i,
                    lm.id,
                    s.pose,
                    s.distance_m,
                    s.angle_deg,
                    s.jitter_deg,
                    s.seed,
                    visible,
                    in_view,
                    valid,
                    int(pred.reason[0]),
                    float(pred.area95_cm2[0]) if valid else None,
                    float(np.degrees(pred.sigma_theta[0])) if valid else None,
                    valid and visible >= MIN_VISIBLE,
                    ours,
                    paper=paper,
                    render_ms=render_ms,
                    extra=extra,
                )
                if aruco:
                    trial.marker_id = stand_in.marker_id(lm.id)
                    for key in detectors:
                        det, ts = runs[key]
                        setattr(
                            trial,
                            key,
                            _aruco(det, float(np.min(ts)), trial.marker_id, a_truth, pose, K, lm, mount, side),
                        )
                trials.append(trial)
        finally:
            testbed.place(spec.name, home)
    return trials


# ==================================================================================== tables
def _bin_index(value: float, edges: Sequence[float]) -> int:
    """Index of the bin [edges[k], edges[k + 1]) holding ``value``, the outermost bins taking what is beyond."""
    return int(np.clip(np.searchsorted(edges, value, side="right") - 1, 0, len(edges) - 2))


def _pct(values: Sequence[float], q: float, scale: float = 1.0) -> float:
    return round(float(np.percentile(values, q)) * scale, 4) if len(values) else float("nan")


def _rms(values: Sequence[float], scale: float = 1.0) -> float:
    return round(float(np.sqrt(np.mean(np.square(values)))) * scale, 4) if len(values) else float("nan")


def _stats(trials: Sequence[LandmarkTrial], method: str) -> dict[str, Any]:
    """Aggregates of one method over ``trials``: detection among eligible, id errors, corner errors (all
    corners of the detections), position / heading errors, flips, time."""
    results = [(t, getattr(t, method)) for t in trials if getattr(t, method) is not None]
    eligible = [(t, r) for t, r in results if t.eligible]
    found = [(t, r) for t, r in results if r.detected and r.estimate is not None]
    corners = [e for _, r in found for e in (r.corner_err_px or [])]
    exy = [r.error_xy_m for _, r in found]
    eth = [abs(r.error_theta_rad) for _, r in found]
    flips = sum(1 for e in eth if np.degrees(e) > FLIP_DEG)
    reasons: dict[str, int] = {}
    for _, r in eligible:
        if not r.detected:
            reasons[r.reason or "?"] = reasons.get(r.reason or "?", 0) + 1
    return {
        "poses": len(results),
        "eligible": len(eligible),
        "detection_rate_pct": round(100.0 * sum(r.detected for _, r in eligible) / len(eligible), 2)
        if eligible
        else float("nan"),
        "id_errors": sum(r.id_errors for _, r in results),
        "corner_median_px": _pct(corners, 50),
        "corner_p95_px": _pct(corners, 95),
        "pos_median_cm": _pct(exy, 50, 100.0),
        "pos_p95_cm": _pct(exy, 95, 100.0),
        "head_median_deg": _pct(np.degrees(eth), 50),
        "head_p95_deg": _pct(np.degrees(eth), 95),
        "pos_rms_cm": _rms(exy, 100.0),
        "head_rms_deg": _rms(np.degrees(eth)),
        "flips": flips,
        "time_median_ms": _pct([r.time_ms for _, r in results], 50),
        "pnp_median_ms": _pct([r.pnp_ms for _, r in found if r.pnp_ms is not None], 50),
        "nees_in_95_pct": round(100.0 * float(np.mean([r.nees <= NEES_95_3DOF for _, r in found])), 1)
        if found and all(r.nees is not None for _, r in found)
        else float("nan"),
        "pred_area95_median_cm2": _pct(
            [t.predicted_area95_cm2 for t, _ in results if t.predicted_area95_cm2 is not None], 50
        ),
        "pred_sigma_theta_median_deg": _pct(
            [t.predicted_sigma_theta_deg for t, _ in results if t.predicted_sigma_theta_deg is not None], 50
        ),
        "failures": ", ".join(f"{k}: {v}" for k, v in sorted(reasons.items())) or "-",
    }


EVAL_COLUMNS = [
    "bin",
    "poses",
    "eligible",
    "detection rate (%)",
    "id errors",
    "corner err median (px)",
    "corner err p95 (px)",
    "position err median (cm)",
    "position err p95 (cm)",
    "heading err median (deg)",
    "heading err p95 (deg)",
    f"heading err > {FLIP_DEG:g} deg",
    "NEES <= chi2_3(0.95) (%)",
    "predicted area95 median (cm2)",
    "predicted sigma_theta median (deg)",
    "eligible failures",
]
_EVAL_KEYS = [
    "poses",
    "eligible",
    "detection_rate_pct",
    "id_errors",
    "corner_median_px",
    "corner_p95_px",
    "pos_median_cm",
    "pos_p95_cm",
    "head_median_deg",
    "head_p95_deg",
    "flips",
    "nees_in_95_pct",
    "pred_area95_median_cm2",
    "pred_sigma_theta_median_deg",
    "failures",
]


def _groups(trials: Sequence[LandmarkTrial], by: str) -> list[tuple[str, list[LandmarkTrial]]]:
    if by == "distance":
        edges, key, unit = DIST_BINS_M, (lambda t: t.distance_m), "m"
    elif by == "angle":
        edges, key, unit = ANGLE_BINS_DEG, (lambda t: abs(t.angle_deg)), "deg"
    else:
        raise ValueError(f"by must be 'distance' or 'angle', got {by!r}")
    out = []
    for k, (lo, hi) in enumerate(itertools.pairwise(edges)):
        out.append((f"{lo:g}-{hi:g} {unit}", [t for t in trials if _bin_index(key(t), edges) == k]))
    out.append(("all", list(trials)))
    return out


def eval_rows(trials: Sequence[LandmarkTrial], by: str = "distance") -> list[list]:
    """Rows of :data:`EVAL_COLUMNS` for our pipeline, binned ``by`` "distance" (camera, 1-2 ... 4-5 m) or
    "angle" (off the normal, 0-20, 20-40, 40-60 deg), plus "all"."""
    rows = []
    for label, group in _groups(trials, by):
        s = _stats(group, "ours")
        rows.append([label, *[s[k] for k in _EVAL_KEYS]])
    return rows


COMPARISON_COLUMNS = [
    "method",
    "distance",
    "poses",
    "detection rate (%)",
    "id errors",
    "corner err median (px)",
    "corner err p95 (px)",
    "position err median (cm)",
    "position err p95 (cm)",
    "position err RMS (cm)",
    "heading err median (deg)",
    "heading err p95 (deg)",
    "heading err RMS (deg)",
    f"flips / outliers (> {FLIP_DEG:g} deg)",
    "time per frame median (ms)",
    "covariance",
]
METHODS = (
    ("ours", "ours: sheet estimator (all edges of the sheet)", "yes (two-level)"),
    ("paper", "ours: the paper's estimator (eq. 9-13)", "yes (eq. 24-29)"),
    ("aruco", f"ArUco {ARUCO_DICT_NAME} (detectMarkers + IPPE_SQUARE)", "none"),
    ("aruco_w1", f"ArUco, SUBPIX window {ARUCO_WIDE_WINDOW:g} module", "none"),
)
"""(key on :class:`LandmarkTrial`, label, what covariance the method reports) of the compared methods."""
GOAL_BAND_M = (1.2, 3.0)
"""Camera distances of the accuracy goal: position RMS <= :data:`GOAL_POSITION_RMS_CM`, heading RMS <=
:data:`GOAL_HEADING_RMS_DEG` with the default estimator."""
GOAL_POSITION_RMS_CM = 5.0
GOAL_HEADING_RMS_DEG = 1.5


def comparison_rows(trials: Sequence[LandmarkTrial]) -> list[list]:
    """Both our estimators beside ArUco on the same poses, per distance bin and overall
    (:data:`COMPARISON_COLUMNS`)."""
    rows = []
    for method, label, cov in METHODS:
        for dist, group in _groups(trials, "distance"):
            s = _stats(group, method)
            if not s["poses"]:
                continue
            time_ms = s["time_median_ms"]
            if method.startswith("aruco") and np.isfinite(s["pnp_median_ms"]):
                time_ms = f"{time_ms:.3g} (+ solvePnP {s['pnp_median_ms']:.2g})"
            rows.append(
                [
                    label,
                    dist,
                    s["poses"],
                    s["detection_rate_pct"],
                    s["id_errors"],
                    s["corner_median_px"],
                    s["corner_p95_px"],
                    s["pos_median_cm"],
                    s["pos_p95_cm"],
                    s["pos_rms_cm"],
                    s["head_median_deg"],
                    s["head_p95_deg"],
                    s["head_rms_deg"],
                    s["flips"],
                    time_ms,
                    cov,
                ]
            )
    return rows


def _band_medians(trials: Sequence[LandmarkTrial]) -> list[dict[str, Any]]:
    """Per camera-distance band: the median position error of each method and whether ours (the default
    estimator) is below ArUco's (None where either has no detection)."""
    out = []
    for label, group in _groups(trials, "distance")[:-1]:
        med = {m: _stats(group, m)["pos_median_cm"] for m, _, _ in METHODS}
        below = bool(med["ours"] < med["aruco"]) if np.isfinite(med["ours"]) and np.isfinite(med["aruco"]) else None
        out.append(
            {
                "band": label,
                "poses": len(group),
                **{f"{m}_pos_median_cm": v for m, v in med.items()},
                "ours_below_aruco": below,
            }
        )
    return out


def _goal_band(trials: Sequence[LandmarkTrial], method: str) -> dict[str, Any]:
    lo, hi = GOAL_BAND_M
    s = _stats([t for t in trials if lo <= t.distance_m < hi], method)
    return {
        "band_m": list(GOAL_BAND_M),
        "poses": s["poses"],
        "position_rms_cm": s["pos_rms_cm"],
        "heading_rms_deg": s["head_rms_deg"],
        "flips": s["flips"],
    }


def summary(trials: Sequence[LandmarkTrial]) -> dict[str, Any]:
    """Overall aggregates of every method (:data:`METHODS`) and the goals: corner error and time per frame against
    ArUco, the median position error below ArUco's in each distance band, position and heading RMS at
    :data:`GOAL_BAND_M`, no id errors."""
    out: dict[str, Any] = {m: _stats(trials, m) for m, _, _ in METHODS}
    ours, aruco, wide = out["ours"], out["aruco"], out["aruco_w1"]
    out["bands"] = _band_medians(trials)
    out["goal_band"] = {m: _goal_band(trials, m) for m in ("ours", "paper", "aruco")}
    g = out["goal_band"]["ours"]
    goals: dict[str, Any] = {
        "id_errors_zero": ours["id_errors"] == 0,
        "position_rms_goal_band": bool(g["position_rms_cm"] <= GOAL_POSITION_RMS_CM),
        "heading_rms_goal_band": bool(g["heading_rms_deg"] <= GOAL_HEADING_RMS_DEG),
    }
    if aruco["poses"]:
        verdicts = [b["ours_below_aruco"] for b in out["bands"] if b["ours_below_aruco"] is not None]
        goals.update(
            {
                "ours_median_below_aruco_every_band": bool(verdicts) and all(verdicts),
                "corner_err_median_ours_le_aruco": bool(ours["corner_median_px"] <= aruco["corner_median_px"]),
                "corner_err_p95_ours_le_aruco": bool(ours["corner_p95_px"] <= aruco["corner_p95_px"]),
                "corner_err_median_ours_le_aruco_w1": bool(ours["corner_median_px"] <= wide["corner_median_px"]),
                "time_ours_le_2x_aruco_detect": bool(ours["time_median_ms"] <= 2.0 * aruco["time_median_ms"]),
                "ours_over_aruco_time": round(ours["time_median_ms"] / aruco["time_median_ms"], 3),
            }
        )
    out["goals"] = goals
    return out
