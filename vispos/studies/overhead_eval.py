"""Accuracy of the overhead-camera positioning on rendered frames.

For random free robot poses within a camera's field of view, render the LEDs on/off pair of the region
of interest predicted from a noisy prior (sensor effects on, seeded), run the paper's pipeline
(:func:`vision.overhead.leds.locate_robot`) with the CALIBRATED camera, and compare with the true pose.
The detection rate counts the poses where the pipeline should succeed: at least three LEDs visible
(ground truth) and the robot centre within 70 deg of the optical axis.
"""

from __future__ import annotations

import itertools
import time
from dataclasses import asdict, dataclass

import numpy as np

from sim.fisheye import FisheyeCamera
from sim.placement import footprint, off_axis_angle, sample_free_poses
from sim.scenario.model import Robot
from sim.systematics import overhead_systematics
from sim.testbed import OverheadPair, Testbed
from uncertainty.overhead_errors import OverheadSystematics
from uncertainty.se2 import wrap_angle
from vision.overhead.calibration import OverheadCalibration
from vision.overhead.leds import LedPipelineConfig, LedResult, locate_robot, pipeline_roi
from vispos.progress import progress

ELIGIBLE_MAX_OFF_AXIS_DEG = 70.0
BINS_DEG = (0.0, 10.0, 20.0, 30.0, 40.0, 50.0, 60.0, 70.0)
PRIOR_SIGMA = (0.05, 0.05, float(np.radians(10.0)))
"""Default prior noise (m, m, rad): the odometry drift a positioning request carries."""
GOAL_DETECTION_PCT = 99.0
"""Goal: the robot located at this share (%) of the eligible poses (>= 3 LEDs seen, <= 70 deg off axis)."""
GOAL_NEAR_AXIS_DEG, GOAL_NEAR_AXIS_RMS_CM = 30.0, 1.0
"""Goal: position RMS at most 1 cm for robots within 30 deg of the optical axis."""


def goal_measures(trials: list[OverheadTrial]) -> dict[str, float | int]:
    """What the goals judge: the detection rate (%) over the eligible trials and their number, and the position
    RMS (cm) of the detections within :data:`GOAL_NEAR_AXIS_DEG` and their number (NaN where there are none)."""
    near = [t for t in trials if t.ok and t.off_axis_deg < GOAL_NEAR_AXIS_DEG]
    return {
        "eligible": sum(t.eligible for t in trials),
        "detection_pct": _detection_pct(trials),
        "near_axis_fixes": len(near),
        "near_axis_rms_cm": _position_rms_cm(near),
    }


def _detection_pct(trials: list[OverheadTrial]) -> float:
    """The share (%) of the eligible trials in which the robot was located (NaN: none eligible)."""
    eligible = [t for t in trials if t.eligible]
    return 100.0 * sum(t.ok for t in eligible) / len(eligible) if eligible else float("nan")


def _position_rms_cm(found: list[OverheadTrial]) -> float:
    """RMS position error (cm) of the detections ``found`` (NaN: none)."""
    return 100.0 * float(np.sqrt(np.mean([t.error_xy_m**2 for t in found]))) if found else float("nan")


@dataclass(frozen=True)
class OverheadTrial:
    """One rendered pair and what the pipeline made of it (SI units; angles in rad unless _deg)."""

    camera: str
    pose: tuple[float, float, float]
    off_axis_deg: float
    leds_visible: int
    eligible: bool
    ok: bool
    reason: str | None
    estimate: tuple[float, float, float] | None
    error_xy_m: float | None
    error_theta_rad: float | None
    area95_cm2: float | None
    cov: list | None
    render_ms: float
    pipeline_ms: float

    def to_dict(self) -> dict:
        """JSON-ready record."""
        return asdict(self)


def sample_prior(pose: np.ndarray, rng: np.random.Generator, sigma: tuple[float, float, float]) -> np.ndarray:
    """A prior pose: the truth plus Gaussian noise of ``sigma`` (m, m, rad) (odometry drift)."""
    return pose + rng.normal(0.0, sigma)


@dataclass(frozen=True)
class OverheadObservation:
    """One sensed LEDs on/off pair of a robot at its true pose and what the pipeline made of it: the noisy
    ``prior`` the request carried, the region of interest predicted from it (None: whole image), the pair
    with its ground truth, the :class:`vision.overhead.leds.LedResult` and the render / pipeline wall times."""

    prior: np.ndarray
    roi: tuple[int, int, int, int] | None
    pair: OverheadPair
    result: LedResult
    render_ms: float
    pipeline_ms: float


def observe_pair(
    testbed: Testbed,
    fisheye: FisheyeCamera,
    calib: OverheadCalibration,
    robot: Robot,
    pose: np.ndarray,
    rng: np.random.Generator,
    *,
    prior_sigma: tuple[float, float, float] = PRIOR_SIGMA,
    config: LedPipelineConfig | None = None,
    use_roi: bool = True,
    systematics: OverheadSystematics | None = None,
) -> OverheadObservation:
    """One trial of the overhead positioning: place ``robot`` at ``pose``, draw the prior
    (:func:`sample_prior`) from ``rng``, predict the ROI from it (:func:`pipeline_roi`), render and sense the
    pair with ``rng`` (sensor noise, illumination) and run :func:`locate_robot` with the CALIBRATED camera,
    ``robot``'s (nominal) LED layout and the ``systematics`` of the two-level error model."""
    cfg = config or LedPipelineConfig()
    testbed.place(robot.name, pose)
    prior = sample_prior(pose, rng, prior_sigma)
    roi = pipeline_roi(calib, prior, robot.leds, cfg) if use_roi else None
    t0 = time.perf_counter()
    pair = testbed.overhead_pair(fisheye, robot.name, rng, roi=roi)
    t1 = time.perf_counter()
    result = locate_robot(
        pair.on, pair.off, calib, robot.leds, prior=prior, roi=roi, config=cfg, systematics=systematics
    )
    t2 = time.perf_counter()
    return OverheadObservation(prior, roi, pair, result, 1e3 * (t1 - t0), 1e3 * (t2 - t1))


def run_trials(
    testbed: Testbed,
    camera: str,
    calib: OverheadCalibration,
    poses: np.ndarray,
    rng: np.random.Generator,
    *,
    robot: str | None = None,
    prior_sigma: tuple[float, float, float] = PRIOR_SIGMA,
    config: LedPipelineConfig | None = None,
    use_roi: bool = True,
) -> list[OverheadTrial]:
    """Render and locate the robot at each of ``poses`` under ``camera`` (:func:`observe_pair`), with the
    scenario's systematic standard deviations in the reported covariance."""
    spec = testbed.scenario.robot(robot)
    systematics = overhead_systematics(testbed.scenario, camera, spec.name)
    cam = testbed.scenario.camera(camera)
    fe = testbed.fisheye(camera)
    trials = []
    for pose in progress(poses, total=len(poses), desc=f"overhead accuracy {camera}", unit="pose"):
        obs = observe_pair(
            testbed,
            fe,
            calib,
            spec,
            pose,
            rng,
            prior_sigma=prior_sigma,
            config=config,
            use_roi=use_roi,
            systematics=systematics,
        )
        result = obs.result
        visible = sum(1 for led in obs.pair.leds if led.robot == spec.name and led.visible)
        angle = float(np.degrees(off_axis_angle(cam, pose[:2], spec.leds.height)))
        err_xy = err_th = None
        if result.ok:
            err_xy = float(np.hypot(*(result.pose[:2] - pose[:2])))
            err_th = float(wrap_angle(result.pose[2] - pose[2]))
        trials.append(
            OverheadTrial(
                camera,
                tuple(float(v) for v in pose),
                angle,
                visible,
                visible >= 3 and angle <= ELIGIBLE_MAX_OFF_AXIS_DEG,
                result.ok,
                result.reason,
                None if result.pose is None else tuple(float(v) for v in result.pose),
                err_xy,
                err_th,
                result.area95_cm2,
                None if result.cov is None else np.asarray(result.cov).tolist(),
                obs.render_ms,
                obs.pipeline_ms,
            )
        )
    return trials


def random_poses(
    testbed: Testbed,
    camera: str,
    n: int,
    rng: np.random.Generator,
    robot: str | None = None,
    max_off_axis_deg: float = ELIGIBLE_MAX_OFF_AXIS_DEG,
) -> np.ndarray:
    """``n`` random free poses of ``robot`` whose centre is within ``max_off_axis_deg`` of ``camera``'s axis,
    clear of the other robots at their current poses."""
    spec = testbed.scenario.robot(robot)
    others = [footprint(r.spec, r.pose) for name, r in testbed.world.robots.items() if name != spec.name]
    return sample_free_poses(
        testbed.scenario,
        spec,
        n,
        rng,
        camera=testbed.scenario.camera(camera),
        max_off_axis=np.radians(max_off_axis_deg),
        others=others,
    )


def accuracy_rows(trials: list[OverheadTrial], bins_deg: tuple[float, ...] = BINS_DEG) -> list[list]:
    """Per off-axis bin: poses, eligible, detection rate among eligible (%), RMS position error (cm) and
    RMS heading error (deg) of the detections, mean predicted 95 % area (cm^2), failures by reason."""
    rows = []
    for lo, hi in itertools.pairwise(bins_deg):
        inside = [t for t in trials if lo <= t.off_axis_deg < hi]
        rows.append(_row(f"{lo:.0f}-{hi:.0f}", inside))
    rows.append(_row("all", trials))
    return rows


def _row(label: str, trials: list[OverheadTrial]) -> list:
    eligible = [t for t in trials if t.eligible]
    found = [t for t in trials if t.ok]
    rate = _detection_pct(trials)
    rms_xy = _position_rms_cm(found)
    rms_th = float(np.degrees(np.sqrt(np.mean([t.error_theta_rad**2 for t in found])))) if found else float("nan")
    area = float(np.mean([t.area95_cm2 for t in found])) if found else float("nan")
    reasons: dict[str, int] = {}
    for t in eligible:
        if not t.ok:
            reasons[t.reason or "?"] = reasons.get(t.reason or "?", 0) + 1
    return [
        label,
        len(trials),
        len(eligible),
        round(rate, 2),
        round(rms_xy, 3),
        round(rms_th, 3),
        round(area, 2),
        ", ".join(f"{k}: {v}" for k, v in sorted(reasons.items())) or "-",
    ]


ACCURACY_COLUMNS = [
    "off-axis (deg)",
    "poses",
    "eligible (>= 3 LEDs visible, <= 70 deg)",
    "detection rate (%)",
    "RMS position error (cm)",
    "RMS heading error (deg)",
    "mean predicted area95 (cm2)",
    "eligible failures",
]
