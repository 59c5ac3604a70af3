"""Primary-uncertainty parameters of the two sensors and the re-prediction of pose covariances (docs/consistency.md).

A validation campaign asks whether the closed-form models (paper 3.2-3.3) are right; when they are not, it
fits their *primary* uncertainty -- the one input the paper sets by hand or by experiment -- so that a user
gets a model that is consistent for their setup. This module holds, per sensor, the parameters, their
nominal values, and two things computed from them at given true poses:

* :meth:`SensorModel.predict`: the closed-form (first-order) covariance, through the existing models;
* :meth:`SensorModel.feature_chain`: the same measurement chain as a function of the primary features with
  their Gaussian noise, for the unscented transform (``uncertainty.unscented``) of the linearisation check.

Overhead (:class:`OverheadModel`, eq. 18-23). ``C_D = C_mount + C_fisheye`` (eq. 19) is read from the
calibration's primary maps (``vision.overhead.calibration.PrimaryMaps``, Figs. 5-6). Parameters:
``fisheye_scale`` and ``mount_scale`` multiply the standard deviations of the two maps (nominal 1, 1);
``floor_px`` (nominal 0) adds an isotropic standard deviation in corrected pixels (the LED centroid's own
noise, which the paper's model leaves out), ``C_D = k_m^2 C_mount + k_f^2 C_fisheye + floor^2 I``; and
``radial_exponent`` gamma (nominal 0) lets the whole ``C_D`` grow off axis by ``cos(theta)^(-2 gamma)``. They act
on a copy of the calibration whose maps are replaced (:meth:`OverheadModel.calibration`) and the covariance
comes from ``uncertainty.overhead.predict_covariance`` on it. The feature chain: the raw pixels of the LEDs
(noise ``J_c^-1 C_D J_c^-T``, with ``J_c`` the Jacobian of the calibration's ``correct()`` at the raw pixel,
so that its first order is exactly ``C_D`` in corrected pixels) -> ``correct()`` -> eq. 3-8 per diagonal
(``hypotenuse_pose``) -> eq. 23 (``fuse_two``).

Landmark (:class:`LandmarkModel`, eq. 24-29). ``sigma_px`` (nominal 1 px, paper 3.3) scales
``C_P = primary_covariance(pixel_pitch, sigma_px)``; ``y_factor`` (nominal 1) gives the half-lengths y1, y2 of
P (from which l and phi2, hence the heading, come: eq. 9-10) their own sigma, ``y_factor`` times that of the
edge positions x1, x2 (C_R is then the x1, x2 part of eq. 28-29 plus ``y_factor^2`` times the y1, y2 part,
through ``uncertainty.landmark.landmark_covariance`` at the true P); and two richer models let the primary
sigma depend on l, the camera's distance to the landmark centre: a power law ``sigma(l) = sigma_px (l / 1 m)^gamma``
(``distance_exponent`` gamma, nominal 0), and a free profile, factors ``sigma_factor_<k>m`` (nominal 1) at
l = 1, 2, 3, 4, 5 m interpolated in log (:meth:`LandmarkModel.sigma`). The covariance is
``uncertainty.landmark.predict_covariance`` at sigma 1 times ``sigma(l)^2`` (C_R is linear in C_P). The
feature chain: the four inner-frame corners on the CCD with independent noise ``sqrt(2) sigma`` per
coordinate (which gives P the diagonal ``sigma^2`` of eq. 24-26, ``uncertainty.landmark.primary_covariance``)
-> P -> L (eq. 9-11) -> X_R (eq. 12-13, corrected).

:func:`sensor_model` builds the model of a campaign manifest (``sensor``, ``scenario`` path or None for the
embedded default, optional ``calibrations``: camera -> calibration file; else the package's shipped ones).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np
from numpy.typing import ArrayLike, NDArray

from sim.scenario import Scenario
from uncertainty.landmark import (
    landmark_covariance,
    landmark_vector,
    measurement_from_corners,
    predict_corners,
    predict_measurement,
    primary_covariance,
    robot_pose,
)
from uncertainty.landmark import predict_covariance as predict_landmark
from uncertainty.onboard_camera import CameraMount
from uncertainty.overhead import DIAGONALS, diagonal_alphas, fuse_two, hypotenuse_pose
from uncertainty.overhead import predict_covariance as predict_overhead
from uncertainty.se2 import compose
from vision.landmark.layout import DEFAULT_LAYOUT, LandmarkLayout
from vision.overhead.calibration import OverheadCalibration, default_calibration
from vispos.files import read_scenario

__all__ = ["NOMINAL", "FeatureChain", "LandmarkModel", "OverheadModel", "SensorModel", "sensor_model"]

NOMINAL: dict[str, dict[str, float]] = {
    "overhead": {"fisheye_scale": 1.0, "mount_scale": 1.0},
    "landmark": {"sigma_px": 1.0},
}
"""The paper's primary uncertainty of each sensor: the calibration's maps as they are (eq. 19) and 1 px (3.3)."""

_F = NDArray[np.float64]
_JACOBIAN_STEP_PX = 1e-3


@dataclass(frozen=True)
class FeatureChain:
    """The measurement chain at one true pose: primary features ``mean`` (m,) with Gaussian noise ``cov``
    (m, m), and ``f`` mapping a batch of feature vectors (K, m) to poses (K, 3)."""

    mean: _F
    cov: _F
    f: Callable[[_F], _F]


class SensorModel(Protocol):
    """What the analysis needs of a sensor's uncertainty model."""

    sensor: str
    defaults: Mapping[str, float]

    def predict(
        self, truths: ArrayLike, aids: Sequence[Any], params: Mapping[str, float], visible: ArrayLike | None = None
    ) -> _F:
        """Closed-form covariances (N, 3, 3) at true poses (N, 3) seen by ``aids``; NaN where not valid."""
        ...

    def feature_chain(self, truth: ArrayLike, aid: Any, params: Mapping[str, float]) -> FeatureChain | None:
        """The chain for the unscented transform at one true pose, None where the model has no fix."""
        ...


def _params(params: Mapping[str, float], allowed: Mapping[str, float]) -> dict[str, float]:
    """``params`` over the defaults ``allowed``; unknown names and negative values raise KeyError/ValueError."""
    unknown = sorted(set(params) - set(allowed))
    if unknown:
        raise KeyError(f"unknown primary parameter(s) {unknown}; this sensor has {sorted(allowed)}")
    out = {**allowed, **{k: float(v) for k, v in params.items()}}
    bad = [k for k, v in out.items() if not np.isfinite(v) or (not k.endswith("_exponent") and v < 0)]
    if bad:
        raise ValueError(f"primary parameter(s) {bad} must be finite and non-negative, got {out}")
    return out


def _groups(aids: Sequence[Any]) -> dict[Any, NDArray[np.intp]]:
    """Indices of each distinct aid, in first-seen order."""
    out: dict[Any, list[int]] = {}
    for i, a in enumerate(aids):
        out.setdefault(a, []).append(i)
    return {a: np.asarray(ix, dtype=np.intp) for a, ix in out.items()}


# ============================================================================================= overhead
class OverheadModel:
    """Primary uncertainty of the overhead cameras (module docstring): parameters ``fisheye_scale``,
    ``mount_scale`` (nominal 1), ``floor_px`` and ``radial_exponent`` (nominal 0)."""

    sensor = "overhead"
    defaults: Mapping[str, float] = {**NOMINAL["overhead"], "floor_px": 0.0, "radial_exponent": 0.0}
    MAX_OFF_AXIS_RAD = np.radians(85.0)

    def __init__(
        self,
        scenario: Scenario,
        calibrations: Mapping[str, OverheadCalibration] | None = None,
        robot: str | None = None,
    ) -> None:
        self.scenario = scenario
        self.leds = scenario.robot(robot).leds
        self._calibrations = dict(calibrations or {})

    def base_calibration(self, camera: str) -> OverheadCalibration:
        """The calibration of ``camera`` as given, else the one shipped for the scenario."""
        if camera not in self._calibrations:
            self._calibrations[camera] = default_calibration(self.scenario.name, camera)
        return self._calibrations[camera]

    def calibration(self, camera: str, params: Mapping[str, float]) -> OverheadCalibration:
        """A copy of the calibration with the primary maps replaced (eq. 19 with the parameters):
        ``sigma_fisheye' = g sqrt(k_f^2 sigma_fisheye^2 + floor^2)``, ``sigma_mount' = g k_m sigma_mount`` with
        the radial growth ``g = cos(theta)^-gamma`` (``radial_exponent`` gamma, nominal 0), theta the angle off
        the optical axis of the map node (the calibration's theta(r), capped at 85 deg)."""
        p = _params(params, self.defaults)
        calib = self.base_calibration(camera)
        m = calib.maps
        kf, km, floor2 = p["fisheye_scale"], p["mount_scale"], p["floor_px"] ** 2
        gu, gv = np.meshgrid(
            np.asarray(m.grid_u, dtype=float) - calib.center[0], np.asarray(m.grid_v, dtype=float) - calib.center[1]
        )
        theta = np.minimum(np.abs(calib.theta(np.hypot(gu, gv))), self.MAX_OFF_AXIS_RAD)
        g = np.cos(theta) ** -p["radial_exponent"]
        maps = dataclasses.replace(
            m,
            sigma_u_fisheye=g * np.sqrt((kf * np.asarray(m.sigma_u_fisheye)) ** 2 + floor2),
            sigma_v_fisheye=g * np.sqrt((kf * np.asarray(m.sigma_v_fisheye)) ** 2 + floor2),
            sigma_u_mount=g * km * np.asarray(m.sigma_u_mount),
            sigma_v_mount=g * km * np.asarray(m.sigma_v_mount),
        )
        return dataclasses.replace(calib, maps=maps)

    def predict(
        self, truths: ArrayLike, aids: Sequence[Any], params: Mapping[str, float], visible: ArrayLike | None = None
    ) -> _F:
        """Eq. 18-23 at the true poses (``uncertainty.overhead.predict_covariance``), per camera;
        ``visible`` (N, 4) marks the LEDs seen (default all)."""
        X = np.asarray(truths, dtype=float).reshape(-1, 3)
        vis = None if visible is None else np.asarray(visible, dtype=bool).reshape(-1, 4)
        out = np.full((X.shape[0], 3, 3), np.nan)
        for cam, ix in _groups(aids).items():
            pred = predict_overhead(
                self.calibration(str(cam), params), X[ix], self.leds, None if vis is None else vis[ix]
            )
            out[ix] = pred.cov
        return out

    def led_pixels(self, truth: ArrayLike, camera: str) -> _F:
        """Raw pixels (4, 2) of the LEDs of a robot at ``truth`` through the calibrated model (NaN off the
        image circle)."""
        P = self.leds.positions()
        xy = compose(np.asarray(truth, dtype=float), np.column_stack([P[:, :2], np.zeros(4)]))[:, :2]
        return self.base_calibration(camera).project_world(np.column_stack([xy, P[:, 2]]))

    def feature_chain(self, truth: ArrayLike, aid: Any, params: Mapping[str, float]) -> FeatureChain | None:
        """Raw LED pixels -> ``correct()`` -> eq. 3-8 per usable diagonal -> eq. 23 (module docstring)."""
        calib = self.calibration(str(aid), params)
        raw = self.led_pixels(truth, str(aid))
        usable = np.all(np.isfinite(raw), axis=1)
        usable[usable] = np.asarray(calib.calibrated(raw[usable]), dtype=bool)
        diagonals = [(k, a, b) for k, (a, b) in enumerate(DIAGONALS) if usable[a] and usable[b]]
        if not diagonals:
            return None
        leds = sorted({i for _, a, b in diagonals for i in (a, b)})
        C_D = np.asarray(calib.primary_cov(raw[leds]), dtype=float)
        h = _JACOBIAN_STEP_PX
        J = np.stack(
            [
                (calib.correct(raw[leds] + d) - calib.correct(raw[leds] - d)) / (2 * h)
                for d in (np.array([h, 0.0]), np.array([0.0, h]))
            ],
            axis=-1,
        )  # (k, 2, 2) d uv_c / d uv
        Jinv = np.linalg.inv(J)
        cov_raw = Jinv @ C_D @ np.swapaxes(Jinv, -1, -2)
        m = len(leds)
        cov = np.zeros((2 * m, 2 * m))
        for j in range(m):
            cov[2 * j : 2 * j + 2, 2 * j : 2 * j + 2] = 0.5 * (cov_raw[j] + cov_raw[j].T)
        where = {led: j for j, led in enumerate(leds)}
        s = calib.scale(float(self.leds.height))
        alphas = diagonal_alphas(self.leds.positions())
        X_K = (float(calib.position[0]), float(calib.position[1]), float(calib.yaw))

        def f(batch: _F) -> _F:
            uvc = calib.correct(np.asarray(batch, dtype=float).reshape(-1, m, 2))
            poses = []
            for k, a, b in diagonals:
                poses.append(
                    hypotenuse_pose(
                        uvc[:, where[a]],
                        uvc[:, where[b]],
                        C_D[where[a]],
                        C_D[where[b]],
                        calib.center,
                        s,
                        alphas[k],
                        X_K,
                    )
                )
            if len(poses) == 1:
                return poses[0][0]
            return fuse_two(poses[0][0], poses[0][1], poses[1][0], poses[1][1])[0]

        return FeatureChain(raw[leds].ravel(), cov, f)


# ============================================================================================= landmark
class LandmarkModel:
    """Primary uncertainty of the on-board camera with the coded landmarks (module docstring): ``sigma_px``
    (nominal 1), ``y_factor`` (nominal 1), ``distance_exponent`` gamma (nominal 0) and the distance profile
    factors (nominal 1)."""

    sensor = "landmark"
    KNOTS_M = (1.0, 2.0, 3.0, 4.0, 5.0)
    KNOT_PARAMS = tuple(f"sigma_factor_{k:g}m" for k in KNOTS_M)
    defaults: Mapping[str, float] = {
        **NOMINAL["landmark"],
        "y_factor": 1.0,
        "distance_exponent": 0.0,
        **dict.fromkeys(KNOT_PARAMS, 1.0),
    }
    REFERENCE_DISTANCE_M = 1.0

    def __init__(self, scenario: Scenario, robot: str | None = None, layout: LandmarkLayout = DEFAULT_LAYOUT) -> None:
        self.scenario = scenario
        self.camera = scenario.robot(robot).camera
        self.mount = CameraMount.of(self.camera)
        self.v_l = layout.inner_frame_size[1] / 2.0
        self.half_width = layout.inner_frame_size[0] / 2.0

    def camera_distance(self, truths: ArrayLike, landmark_id: Any) -> _F:
        """Horizontal distance (m) from the on-board camera to the landmark centre (the paper's l, eq. 9)."""
        X = np.asarray(truths, dtype=float).reshape(-1, 3)
        cam = compose(X, np.array([self.mount.x, self.mount.y, 0.0]))
        lm = self.scenario.landmark(int(landmark_id))
        return np.hypot(cam[:, 0] - lm.position[0], cam[:, 1] - lm.position[1])

    def sigma(self, truths: ArrayLike, landmark_id: Any, params: Mapping[str, float]) -> _F:
        """The primary sigma (px) at each true pose: ``sigma_px (l / 1 m)^gamma f(l)``, with ``f`` the factors
        ``sigma_factor_<k>m`` at the camera distances :data:`KNOTS_M` interpolated linearly in ``ln f``
        (constant beyond the end knots; all 1 by default)."""
        p = _params(params, self.defaults)
        dist = self.camera_distance(truths, landmark_id)
        log_f = np.interp(dist, self.KNOTS_M, np.log([max(p[k], 1e-300) for k in self.KNOT_PARAMS]))
        return p["sigma_px"] * (dist / self.REFERENCE_DISTANCE_M) ** p["distance_exponent"] * np.exp(log_f)

    def _height_offset(self, landmark_id: Any) -> float:
        return float(self.camera.position[2] - self.scenario.landmark(int(landmark_id)).position[2])

    def predict(
        self, truths: ArrayLike, aids: Sequence[Any], params: Mapping[str, float], visible: ArrayLike | None = None
    ) -> _F:
        """Eq. 24-29 at the true poses (``uncertainty.landmark.predict_covariance`` at sigma 1, times
        ``sigma(l)^2``), per landmark; ``visible`` is not used (a landmark fix needs all four corners)."""
        X = np.asarray(truths, dtype=float).reshape(-1, 3)
        out = np.full((X.shape[0], 3, 3), np.nan)
        cam = self.camera
        for lid, ix in _groups(aids).items():
            lm = self.scenario.landmark(int(lid))
            pred = predict_landmark(
                X[ix], lm.pose, (self.half_width, self.v_l), cam, 1.0, camera_height_offset=self._height_offset(lid)
            )
            cov = pred.cov
            y_factor = _params(params, self.defaults)["y_factor"]
            if y_factor != 1.0 and np.any(pred.valid):
                # C_R is linear in C_P = diag(sx^2, sy^2, sx^2, sy^2): its x1, x2 part plus y_factor^2 its y1, y2 part
                P = predict_measurement(
                    X[ix], lm.pose, self.mount, focal=cam.focal, v_l=self.v_l, half_width=self.half_width
                )
                sx2, sy2 = np.diag(primary_covariance(cam.pixel_pitch, 1.0))[:2]
                parts = [
                    landmark_covariance(
                        np.where(pred.valid[:, None], P, 1.0), np.diag(d), cam.focal, self.v_l, lm.pose, self.mount
                    )[1]
                    for d in ([sx2, 0, sx2, 0], [0, sy2, 0, sy2])
                ]
                cov = np.where(pred.valid[:, None, None], parts[0] + y_factor**2 * parts[1], np.nan)
            out[ix] = cov * (self.sigma(X[ix], lid, params) ** 2)[:, None, None]
        return out

    def feature_chain(self, truth: ArrayLike, aid: Any, params: Mapping[str, float]) -> FeatureChain | None:
        """Inner-frame corners (CCD m) -> P -> L (eq. 9-11) -> X_R (eq. 12-13) (module docstring)."""
        X = np.asarray(truth, dtype=float).reshape(1, 3)
        if not np.isfinite(self.predict(X, [aid], params)[0, 0, 0]):
            return None
        lm = self.scenario.landmark(int(aid))
        cam = self.camera
        corners = predict_corners(
            X, lm.pose, self.mount, self._height_offset(aid), focal=cam.focal, v_l=self.v_l, half_width=self.half_width
        )[0]
        y_factor = _params(params, self.defaults)["y_factor"]
        sigma_c = np.sqrt(2.0) * float(self.sigma(X, aid, params)[0]) * np.asarray(cam.pixel_pitch) * [1.0, y_factor]
        cov = np.diag(np.tile(sigma_c**2, 4))
        X_L = lm.pose
        mount, focal, v_l = self.mount, cam.focal, self.v_l

        def f(batch: _F) -> _F:
            P = measurement_from_corners(np.asarray(batch, dtype=float).reshape(-1, 4, 2))
            return robot_pose(X_L, landmark_vector(P, focal, v_l), mount)

        return FeatureChain(corners.ravel(), cov, f)


# ============================================================================================= manifest
def sensor_model(manifest: Mapping[str, Any]) -> OverheadModel | LandmarkModel:
    """The model of a campaign: ``manifest["sensor"]`` ("overhead" or "landmark"), its ``scenario`` (a path,
    or None for the embedded default, loaded with ``vispos.files.read_scenario``), ``robot``
    (optional) and, for overhead, ``calibrations`` (optional camera -> calibration file)."""
    if "sensor" not in manifest:
        raise KeyError("campaign manifest has no 'sensor' key")
    if "scenario" not in manifest:
        raise KeyError("campaign manifest has no 'scenario' key (a path, or null for the embedded default)")
    sensor = manifest["sensor"]
    path = manifest["scenario"]
    scenario = read_scenario(None if path is None else str(path))
    if scenario is None:
        raise ValueError(f"campaign manifest: cannot load scenario {path!r}")
    robot = manifest.get("robot")
    if sensor == "overhead":
        calibrations = {cam: OverheadCalibration.load(f) for cam, f in (manifest.get("calibrations") or {}).items()}
        return OverheadModel(scenario, calibrations, robot)
    if sensor == "landmark":
        return LandmarkModel(scenario, robot)
    raise ValueError(f"campaign manifest: sensor must be 'overhead' or 'landmark', got {sensor!r}")
