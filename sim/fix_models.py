"""The positioning fixes a scenario's aids give, predicted before any image: the two-level error models
(``docs/error-model.md``) bound to a scenario's cameras, landmarks and robots, for the planner, the agents and
the campaigns.

* :class:`OverheadFixModel`: an overhead camera's calibration (its tabulated twin for speed, its per-frame LED
  centroid noise and its fit's own errors) with the robot's nominal LED layout and the scenario's systematic
  standard deviations (:func:`sim.systematics.overhead_systematics`): ``model(poses, visible)`` is
  :func:`uncertainty.overhead_errors.predict_fix`.
* :class:`LandmarkFixModel`: a wall landmark seen by a robot's on-board camera with the sheet estimator: the
  camera's intrinsics and nominal mount, the calibrated per-frame edge noise and the scenario's systematic
  standard deviations (:func:`sim.systematics.sheet_systematics`): ``model(poses)`` is
  :func:`uncertainty.sheet_errors.predict_fix`.

Both return predictions with ``valid``, ``cov`` (the total, ``cov_frame + cov_sys``), ``cov_frame``,
``cov_sys`` and ``area95_cm2``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from sim.scenario.model import Landmark, LedLayout, Scenario, SensorEffects
from sim.sensor import LUMA_WEIGHTS
from sim.systematics import overhead_systematics, sheet_systematics
from uncertainty.onboard_camera import CameraMount
from uncertainty.overhead_errors import CalibrationErrors, FrameNoise, OverheadSystematics
from uncertainty.overhead_errors import FixPrediction as OverheadPrediction
from uncertainty.overhead_errors import predict_fix as overhead_fix
from uncertainty.sheet import SheetCamera, SheetEdges
from uncertainty.sheet_errors import (
    EdgeNoise,
    EdgeResponse,
    EdgeSpread,
    PixelNoise,
    ResenseCorrection,
    SheetModel,
    SheetSystematics,
)
from uncertainty.sheet_errors import FixPrediction as LandmarkPrediction
from uncertainty.sheet_errors import predict_fix as landmark_fix
from vision.landmark.detect import sheet_camera, sheet_edges
from vision.landmark.layout import DEFAULT_LAYOUT, LandmarkLayout
from vision.landmark.noise import OnboardNoise, default_onboard_noise, find_onboard_noise
from vision.overhead.calibration import CalibrationError, OverheadCalibration, default_calibration
from vision.pinhole import PinholeIntrinsics

__all__ = [
    "LandmarkFixModel",
    "OverheadFixModel",
    "known_landmarks",
    "onboard_noise",
    "onboard_resense",
    "onboard_response",
    "onboard_spread",
    "pixel_noise",
    "sheet_models",
]


@dataclass(frozen=True, eq=False)
class OverheadFixModel:
    """The two-level fix of a robot by one overhead camera (module docstring)."""

    camera: str
    calib: Any
    noise: FrameNoise
    errors: CalibrationErrors | None
    leds: LedLayout
    systematics: OverheadSystematics

    @classmethod
    def of(
        cls, scenario: Scenario, camera: str, calib: OverheadCalibration | None = None, robot: str | None = None
    ) -> OverheadFixModel:
        """The model of ``camera`` in ``scenario`` with ``calib`` (default: the scenario's calibration file) for
        ``robot`` (default: the scenario's first). CalibrationError when the calibration has no per-frame noise
        (a calibration made before the two-level model: recalibrate with ``vispos calibrate overhead``)."""
        c = default_calibration(scenario, camera) if calib is None else calib
        if c.frame_noise is None:
            raise CalibrationError(
                f"the calibration of {camera!r} carries no per-frame noise (made by an older "
                f"vispos); recalibrate it with `vispos calibrate overhead --camera {camera}`"
            )
        spec = scenario.robot(robot)
        return cls(
            camera,
            c.fast,
            c.frame_noise,
            c.errors,
            spec.leds,
            overhead_systematics(scenario, camera, spec.name),
        )

    @property
    def position(self) -> tuple[float, float, float]:
        """The calibrated camera's optical centre (m)."""
        return tuple(float(v) for v in self.calib.position)

    def __call__(self, poses: ArrayLike, visible: ArrayLike | None = None) -> OverheadPrediction:
        """The fixes of robot ``poses`` (N, 3) with the LEDs ``visible`` (N, 4) (None: all)."""
        return overhead_fix(
            self.calib,
            self.noise,
            self.errors,
            np.asarray(poses, dtype=float).reshape(-1, 3),
            self.leds,
            self.systematics,
            visible,
        )


@dataclass(frozen=True, eq=False)
class LandmarkFixModel:
    """The two-level fix of a robot on one landmark by the sheet estimator (module docstring)."""

    landmark: Landmark
    mount: CameraMount
    camera: SheetCamera
    edges: SheetEdges
    resolution: tuple[int, int]
    noise: EdgeNoise
    systematics: SheetSystematics
    margin_m: float
    band_m: float
    response: EdgeResponse | None = None
    gap_m: float | None = None

    @classmethod
    def of(
        cls,
        scenario: Scenario,
        landmark: int | Landmark,
        robot: str | None = None,
        noise: EdgeNoise | None = None,
        layout: LandmarkLayout = DEFAULT_LAYOUT,
        response: EdgeResponse | None = None,
    ) -> LandmarkFixModel:
        """The model of ``landmark`` (an id of the scenario's wall landmarks, or a :class:`Landmark`, e.g. one a
        robot carries) seen by ``robot``'s on-board camera, with the per-frame edge ``noise`` and the edge
        detector's ``response`` (defaults: the calibration file of that camera; CalibrationError names the
        file when there is none and no ``noise`` is given)."""
        lm = scenario.landmark(landmark) if isinstance(landmark, int) else landmark
        spec = scenario.robot(robot)
        cam = spec.camera
        if noise is None:
            noise = default_onboard_noise(scenario, spec.name).edge_noise
        if response is None:
            response = onboard_response(scenario, spec.name)
        K = PinholeIntrinsics.from_ccd(cam.resolution, cam.ccd_size, cam.focal)
        mount = CameraMount.of(cam)
        sys = (
            sheet_systematics(scenario, lm.id, spec.name)
            if lm in scenario.landmarks
            else SheetSystematics(edge_offset_px=scenario.onboard_sensor.edge_offset_px)
        )
        return cls(
            lm,
            mount,
            sheet_camera(K, mount),
            sheet_edges(layout),
            tuple(cam.resolution),
            noise,
            sys,
            layout.margin,
            layout.frame_band,
            response,
            min(layout.gap),
        )

    def __call__(self, poses: ArrayLike) -> LandmarkPrediction:
        """The fixes of robot ``poses`` (N, 3) (the camera must face the landmark)."""
        return landmark_fix(
            np.asarray(poses, dtype=float).reshape(-1, 3),
            self.landmark.pose,
            self.landmark.position[2],
            self.edges,
            self.camera,
            self.resolution,
            self.noise,
            self.systematics,
            margin_m=self.margin_m,
            band_m=self.band_m,
            gap_m=self.gap_m,
            response=self.response,
        )


def _calibration(scenario: Scenario, robot: str | None) -> OnboardNoise | None:
    return find_onboard_noise(scenario, scenario.robot(robot).name)


def onboard_noise(scenario: Scenario, robot: str | None = None) -> EdgeNoise | None:
    """The per-frame edge noise of ``robot``'s on-board camera: the scenario's calibration file
    (``<scenario>/onboard_<robot>.json`` in the user's calibration folders or the package's,
    :func:`vision.landmark.noise.find_onboard_noise`) when there is one, else None (the sheet estimator then
    estimates each image's edge noise from its line-fit residuals); CalibrationError when the file cannot be
    read."""
    cal = _calibration(scenario, robot)
    return None if cal is None else cal.edge_noise


def onboard_response(scenario: Scenario, robot: str | None = None) -> EdgeResponse | None:
    """The edge detector's response of ``robot``'s on-board camera from the scenario's calibration file (as
    :func:`onboard_noise`), or None when there is none or it has no response table."""
    cal = _calibration(scenario, robot)
    return None if cal is None else cal.response


def onboard_resense(scenario: Scenario, robot: str | None = None) -> ResenseCorrection | None:
    """The correction of re-sensed edge noise of ``robot``'s on-board camera from the scenario's calibration file (as
    :func:`onboard_noise`), or None when there is none or it has no correction."""
    cal = _calibration(scenario, robot)
    return None if cal is None else cal.resense


def onboard_spread(scenario: Scenario, robot: str | None = None) -> EdgeSpread | None:
    """The edge spread of ``robot``'s on-board calibration frames from the scenario's calibration file (as
    :func:`onboard_noise`), or None when there is none or it did not measure it."""
    cal = _calibration(scenario, robot)
    return None if cal is None else cal.spread


def sheet_models(
    scenario: Scenario,
    robot: str | None = None,
    noise: EdgeNoise | None = None,
    response: EdgeResponse | None = None,
    *,
    shipped: bool = True,
) -> dict[int, SheetModel]:
    """What the sheet estimator knows of its errors on each wall landmark, as ``robot``'s on-board camera
    sees it: the per-frame edge ``noise``, the edge detector's ``response`` (each defaulting to the shipped
    calibration's, :func:`onboard_noise` / :func:`onboard_response`, unless ``shipped`` is False: then None
    means none), the scenario's systematic standard deviations (:func:`sim.systematics.sheet_systematics`) and
    the camera's pixel noise (:func:`pixel_noise`, with which each detection measures its own edges' noise,
    corrected by the shipped calibration's :func:`onboard_resense`) and the calibration frames' edge spread
    (:func:`onboard_spread`, against which each detection checks its frame's sharpness); the detector's
    ``sheet_model``."""
    n = onboard_noise(scenario, robot) if noise is None and shipped else noise
    r = onboard_response(scenario, robot) if response is None and shipped else response
    pixels = pixel_noise(scenario.onboard_sensor)
    resense = onboard_resense(scenario, robot) if shipped else None
    spread = onboard_spread(scenario, robot) if shipped else None
    return {
        lm.id: SheetModel(
            n,
            sheet_systematics(scenario, lm.id, robot),
            response=r,
            pixel_noise=pixels,
            resense=resense,
            spread=spread,
        )
        for lm in scenario.landmarks
    }


def pixel_noise(effects: SensorEffects) -> PixelNoise:
    """The pixel noise of a camera with sensor ``effects`` as the sheet estimator is told it (the shot-noise gain
    and read noise of ``[sensor.onboard]``; a colour camera's edges are found on its luminance)."""
    return PixelNoise(effects.shot_noise_gain, effects.read_noise_sigma, None if effects.grey else LUMA_WEIGHTS)


def known_landmarks(scenario: Scenario) -> dict[int, list[float]]:
    """The wall landmarks as the detector is told them: id -> ``[x, y, theta, z]`` (the sheet centre's
    position, the normal's heading and the centre's height)."""
    return {lm.id: [*(float(v) for v in lm.pose), float(lm.position[2])] for lm in scenario.landmarks}
