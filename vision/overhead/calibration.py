"""The calibrated overhead camera: the paper's "spherical transformation" and primary uncertainty maps.

The pipeline never reads the simulator's true lens. It reads this calibration, obtained from rendered
calibration-pattern images as the paper's cameras were calibrated (section 3.2, Baczyk 2001):

* the image centre ``center`` (c_u, c_v) and an odd polynomial theta(r) = a1 r + a3 r^3 + a5 r^5 + ...
  (r in raw pixels from the centre, theta the angle off the optical axis, rad);
* the spherical transformation: only the distance from the image centre is corrected, to the radius an
  ideal long-focal-length lens would give, r_c = focal_c tan(theta(r)) (corrected pixels);
* the camera's pose: optical centre ``position`` (x_k, y_k, z_k), ``yaw`` psi (image u axis on the
  floor) and ``tilt`` (the optical axis's tilt as a rotation vector about world x and y, rad). The paper
  assumes a vertical camera (tilt 0; the mount error is what C_mount models): so does a camera calibrated on a
  stand, whose tilt as mounted is unknown. A camera calibrated as mounted has its tilt fitted, and its
  corrected pixels are rectified to the vertical camera's (:func:`uncertainty.overhead.rectify`), so that
  eq. 3-8 hold as printed;
* primary uncertainty maps (eq. 19): sigma_u, sigma_v of the corrected coordinates (corrected pixels)
  due to the fish-eye correction and due to a non-vertical mount, over the raw CCD (the paper's model);
* the two-level error model (:mod:`uncertainty.overhead_errors`): ``frame_noise``, the per-frame LED centroid
  noise measured on calibration frames, and ``errors``, the calibration workflow and its fit's own
  uncertainty (parameter covariance, how its fit absorbs a tilt or a height error).

Calibrations are made by :mod:`vision.overhead.calibrate` (``vispos calibrate overhead``); the package ships
those of the default scenario's cameras, found by :func:`default_calibration`.

Camera floor coordinates (eq. 6): x' = s (u_c - c_u), y' = -s (v_c - c_v), s = (z_k - h) / focal_c for
the plane at height h (the LED plane). The minus sign makes (x', y') right-handed seen from above (the
image v axis points to -y'); then eq. 7 turns them into world coordinates with theta_k = yaw.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import Any

import numpy as np

from uncertainty.fast_camera import FastCalibration
from uncertainty.overhead import rectify, untilt
from uncertainty.overhead_errors import CalibrationErrors, FrameNoise
from vision.atomic import write_files_atomically
from vision.calibration_files import ENVIRONMENT, calibration_file, searched
from vision.jsonable import jsonable

FORMAT = "vispos-overhead-calibration"
VERSION = 3
READS = (1, 2, 3)
"""Versions this code reads: 1 has no ``frame_noise`` nor ``errors`` (the two-level error model then falls
back to the paper's primary maps); 1 and 2 have no ``tilt_rad`` (a vertical camera) and their parameter
vector ends at the yaw (read with the tilt's rows and columns zero: not fitted)."""


class CalibrationError(ValueError):
    """A calibration file is missing, unreadable or of the wrong format/version."""


@dataclass(frozen=True)
class PrimaryMaps:
    """Primary uncertainty maps (paper Figs. 5 and 6): standard deviations (corrected pixels) on a
    regular grid over the raw CCD, bilinearly interpolated; ``valid`` marks calibrated grid nodes."""

    grid_u: np.ndarray
    grid_v: np.ndarray
    sigma_u_fisheye: np.ndarray
    sigma_v_fisheye: np.ndarray
    sigma_u_mount: np.ndarray
    sigma_v_mount: np.ndarray
    valid: np.ndarray

    def sample(self, uv: np.ndarray) -> dict[str, np.ndarray]:
        """Every map at raw pixels ``uv`` (..., 2) (clamped to the grid), plus ``valid`` (bool)."""
        q = np.asarray(uv, dtype=float)
        fu = np.interp(q[..., 0], self.grid_u, np.arange(len(self.grid_u)))
        fv = np.interp(q[..., 1], self.grid_v, np.arange(len(self.grid_v)))
        i0 = np.clip(np.floor(fv).astype(int), 0, len(self.grid_v) - 2)
        j0 = np.clip(np.floor(fu).astype(int), 0, len(self.grid_u) - 2)
        tv, tu = fv - i0, fu - j0
        out = {}
        for name in ("sigma_u_fisheye", "sigma_v_fisheye", "sigma_u_mount", "sigma_v_mount", "valid"):
            m = np.asarray(getattr(self, name), dtype=float)
            out[name] = (1 - tv) * ((1 - tu) * m[i0, j0] + tu * m[i0, j0 + 1]) + tv * (
                (1 - tu) * m[i0 + 1, j0] + tu * m[i0 + 1, j0 + 1]
            )
        out["valid"] = out["valid"] > 0.999
        return out

    def to_dict(self) -> dict:
        """JSON-ready arrays."""
        return {
            k: np.asarray(getattr(self, k)).tolist()
            for k in (
                "grid_u",
                "grid_v",
                "sigma_u_fisheye",
                "sigma_v_fisheye",
                "sigma_u_mount",
                "sigma_v_mount",
                "valid",
            )
        }

    def __post_init__(self) -> None:
        for name in ("grid_u", "grid_v"):
            g = np.asarray(getattr(self, name))
            if g.ndim != 1 or g.size < 2 or not np.all(np.isfinite(g)) or np.any(np.diff(g) <= 0):
                raise ValueError(f"maps.{name} must be at least two finite, increasing pixel positions")
        shape = (len(self.grid_v), len(self.grid_u))
        for name in ("sigma_u_fisheye", "sigma_v_fisheye", "sigma_u_mount", "sigma_v_mount", "valid"):
            m = np.asarray(getattr(self, name))
            if m.shape != shape:
                raise ValueError(f"maps.{name} must be {shape[0]} x {shape[1]} (grid_v x grid_u), got shape {m.shape}")
            if name != "valid" and not (np.all(np.isfinite(m)) and np.all(m >= 0.0)):
                raise ValueError(f"maps.{name} must hold finite standard deviations >= 0")

    @classmethod
    def from_dict(cls, d: dict) -> PrimaryMaps:
        """Inverse of :meth:`to_dict`."""
        return cls(**{k: np.asarray(v, dtype=bool if k == "valid" else float) for k, v in d.items()})


@dataclass(frozen=True)
class OverheadCalibration:
    """A calibrated overhead camera (see the module docstring for the model)."""

    scenario: str
    camera: str
    image_size: tuple[int, int]
    center: tuple[float, float]
    theta_coeffs: tuple[float, ...]
    r_max: float
    focal_c: float
    position: tuple[float, float, float]
    yaw: float
    maps: PrimaryMaps
    meta: dict = field(default_factory=dict)
    frame_noise: FrameNoise | None = None
    errors: CalibrationErrors | None = None
    tilt: tuple[float, float] = (0.0, 0.0)

    # ----------------------------------------------------------------- radial model
    def theta(self, r: np.ndarray) -> np.ndarray:
        """Angle off the optical axis of a raw radius r (pixels): the fitted odd polynomial."""
        r = np.asarray(r, dtype=float)
        out = np.zeros_like(r)
        for k, a in enumerate(self.theta_coeffs):
            out = out + a * r ** (2 * k + 1)
        return out

    def dtheta(self, r: np.ndarray) -> np.ndarray:
        """d theta / d r."""
        r = np.asarray(r, dtype=float)
        out = np.zeros_like(r)
        for k, a in enumerate(self.theta_coeffs):
            out = out + (2 * k + 1) * a * r ** (2 * k)
        return out

    def radius(self, theta: np.ndarray) -> np.ndarray:
        """Inverse of :meth:`theta` by Newton iterations (raw pixels)."""
        t = np.asarray(theta, dtype=float)
        r = t / self.theta_coeffs[0]
        for _ in range(30):
            step = (self.theta(r) - t) / self.dtheta(r)
            r = r - step
            if np.all(np.abs(step) < 1e-10):
                break
        return r

    # ----------------------------------------------------------------- spherical transformation
    def correct(self, uv: np.ndarray) -> np.ndarray:
        """Raw pixels (..., 2) -> corrected pixels (..., 2): the radius corrected (section 2.1), then, for a
        tilted camera, rectified to the vertical camera's (:func:`uncertainty.overhead.rectify`)."""
        out = self._radial_correct(uv)
        if any(self.tilt):
            out = rectify(out, self.center, self.focal_c, self.yaw, self.tilt)
        return out

    def _radial_correct(self, uv: np.ndarray) -> np.ndarray:
        q = np.asarray(uv, dtype=float)
        d = q - np.asarray(self.center)
        r = np.hypot(d[..., 0], d[..., 1])
        with np.errstate(invalid="ignore", divide="ignore"):
            ratio = np.where(
                r > 1e-9,
                self.focal_c * np.tan(self.theta(r)) / np.maximum(r, 1e-12),
                self.focal_c * self.theta_coeffs[0],
            )
        return np.asarray(self.center) + d * ratio[..., None]

    def distort(self, uv_c: np.ndarray) -> np.ndarray:
        """Corrected pixels -> raw pixels (inverse of :meth:`correct`)."""
        if any(self.tilt):
            uv_c = rectify(uv_c, self.center, self.focal_c, self.yaw, self.tilt, inverse=True)
        return self._radial_distort(uv_c)

    def _radial_distort(self, uv_c: np.ndarray) -> np.ndarray:
        q = np.asarray(uv_c, dtype=float)
        d = q - np.asarray(self.center)
        rc = np.hypot(d[..., 0], d[..., 1])
        r = self.radius(np.arctan(rc / self.focal_c))
        with np.errstate(invalid="ignore", divide="ignore"):
            ratio = np.where(rc > 1e-9, r / np.maximum(rc, 1e-12), 1.0 / (self.focal_c * self.theta_coeffs[0]))
        return np.asarray(self.center) + d * ratio[..., None]

    def scale(self, plane_height: float) -> float:
        """Metres on the plane at ``plane_height`` per corrected pixel (eq. 6's w / w')."""
        return (self.position[2] - plane_height) / self.focal_c

    # ----------------------------------------------------------------- camera <-> world
    def to_camera_floor(self, uv_c: np.ndarray, plane_height: float) -> np.ndarray:
        """Corrected pixels -> camera floor coordinates (x', y') on the plane (eq. 6, right-handed)."""
        q = np.asarray(uv_c, dtype=float)
        s = self.scale(plane_height)
        return np.stack([s * (q[..., 0] - self.center[0]), -s * (q[..., 1] - self.center[1])], axis=-1)

    def from_camera_floor(self, xy: np.ndarray, plane_height: float) -> np.ndarray:
        """Camera floor coordinates -> corrected pixels."""
        p = np.asarray(xy, dtype=float)
        s = self.scale(plane_height)
        return np.stack([self.center[0] + p[..., 0] / s, self.center[1] - p[..., 1] / s], axis=-1)

    def world_to_camera_floor(self, xy_world: np.ndarray) -> np.ndarray:
        """World floor (x, y) -> camera floor coordinates (inverse of eq. 7)."""
        p = np.asarray(xy_world, dtype=float) - np.asarray(self.position[:2])
        c, s = np.cos(self.yaw), np.sin(self.yaw)
        return np.stack([c * p[..., 0] + s * p[..., 1], -s * p[..., 0] + c * p[..., 1]], axis=-1)

    def camera_floor_to_world(self, xy: np.ndarray) -> np.ndarray:
        """Camera floor coordinates -> world floor (x, y) (eq. 7)."""
        p = np.asarray(xy, dtype=float)
        c, s = np.cos(self.yaw), np.sin(self.yaw)
        return np.stack(
            [self.position[0] + c * p[..., 0] - s * p[..., 1], self.position[1] + s * p[..., 0] + c * p[..., 1]],
            axis=-1,
        )

    def project_world(self, points: np.ndarray) -> np.ndarray:
        """World points (..., 3) -> raw pixels (..., 2) through the calibrated model; NaN beyond r_max."""
        p = untilt(points, self.position, self.tilt)
        xy = self.world_to_camera_floor(p[..., :2])
        dz = self.position[2] - p[..., 2]
        uv_c = np.stack(
            [self.center[0] + self.focal_c * xy[..., 0] / dz, self.center[1] - self.focal_c * xy[..., 1] / dz], axis=-1
        )
        uv = self._radial_distort(uv_c)
        r = np.hypot(uv[..., 0] - self.center[0], uv[..., 1] - self.center[1])
        return np.where(((r <= self.r_max) & (dz > 0))[..., None], uv, np.nan)

    # ----------------------------------------------------------------- primary uncertainty (eq. 18-19)
    def primary_cov(self, uv: np.ndarray) -> np.ndarray:
        """C_D(u, v) = C_mount(u, v) + C_fisheye(u, v) (eq. 19), diagonal (eq. 18), (..., 2, 2), in
        corrected pixels^2, at raw pixels ``uv``."""
        m = self.maps.sample(uv)
        var_u = m["sigma_u_fisheye"] ** 2 + m["sigma_u_mount"] ** 2
        var_v = m["sigma_v_fisheye"] ** 2 + m["sigma_v_mount"] ** 2
        cov = np.zeros((*np.shape(var_u), 2, 2))
        cov[..., 0, 0] = var_u
        cov[..., 1, 1] = var_v
        return cov

    def calibrated(self, uv: np.ndarray) -> np.ndarray:
        """True where raw pixels ``uv`` lie inside the calibrated area: within ``r_max`` of the image centre,
        the largest radius the pattern's dots reached (the correction is radial; the maps were fitted there)."""
        q = np.asarray(uv, dtype=float)
        with np.errstate(invalid="ignore"):
            return np.hypot(q[..., 0] - self.center[0], q[..., 1] - self.center[1]) <= self.r_max

    # ----------------------------------------------------------------- the fast form
    @cached_property
    def fast(self) -> FastCalibration:
        """This calibration tabulated for map-sized calls (:class:`uncertainty.fast_camera.FastCalibration`: the
        same model and maps, no Newton iterations), built once per calibration object. ValueError naming the
        camera if it cannot be tabulated (theta(r) not increasing from the image centre, a non-positive
        ``focal_c`` or ``r_max``): the LED pipeline and the maps have no slower path."""
        try:
            return FastCalibration.from_calibration(self)
        except ValueError as exc:
            raise ValueError(
                f"calibration of camera {self.camera!r} (scenario {self.scenario!r}) cannot be tabulated: {exc}"
            ) from exc

    @cached_property
    def image_circle(self) -> np.ndarray:
        """(H, W) uint8 mask, read-only: 1 on the pixels within ``r_max`` of the image centre (the calibrated
        area; the LED pipeline's field-of-view mask)."""
        W, H = (int(v) for v in self.image_size)
        u = np.arange(W, dtype=np.float64) - float(self.center[0])
        v = np.arange(H, dtype=np.float64) - float(self.center[1])
        mask = ((u[None, :] ** 2 + v[:, None] ** 2) <= float(self.r_max) ** 2).astype(np.uint8)
        mask.flags.writeable = False
        return mask

    def __getstate__(self) -> dict[str, Any]:
        """Pickled without the cached fast form and mask (rebuilt on first use where it is unpickled)."""
        return {k: v for k, v in self.__dict__.items() if k not in ("fast", "image_circle")}

    # ----------------------------------------------------------------- files
    def to_dict(self) -> dict:
        """JSON-ready, versioned."""
        return {
            "format": FORMAT,
            "version": VERSION,
            "scenario": self.scenario,
            "camera": self.camera,
            "image_size": list(self.image_size),
            "center_px": list(self.center),
            "theta_coeffs": list(self.theta_coeffs),
            "r_max_px": self.r_max,
            "focal_c_px": self.focal_c,
            "position_m": list(self.position),
            "yaw_rad": self.yaw,
            "tilt_rad": list(self.tilt),
            "maps": self.maps.to_dict(),
            "frame_noise": None if self.frame_noise is None else self.frame_noise.to_dict(),
            "errors": None if self.errors is None else self.errors.to_dict(),
            "meta": self.meta,
        }

    @classmethod
    def from_dict(cls, d: dict, source: str = "<dict>") -> OverheadCalibration:
        """Inverse of :meth:`to_dict`, checking format and version."""
        if d.get("format") != FORMAT:
            raise CalibrationError(f"{source}: not a vispos overhead calibration (format {d.get('format')!r})")
        if d.get("version") not in READS:
            raise CalibrationError(
                f"{source}: calibration version {d.get('version')!r}, this code reads {', '.join(map(str, READS))}"
            )
        try:
            noise, errors, tilt = d.get("frame_noise"), d.get("errors"), d.get("tilt_rad", (0.0, 0.0))
            if len(tilt) != 2:
                raise ValueError(f"tilt_rad must have two components, got {tilt!r}")
            calib = cls(
                _read(d, "scenario", str),
                _read(d, "camera", str),
                _read(d, "image_size", tuple),
                _read(d, "center_px", tuple),
                _read(d, "theta_coeffs", tuple),
                _read(d, "r_max_px", float),
                _read(d, "focal_c_px", float),
                _read(d, "position_m", tuple),
                _read(d, "yaw_rad", float),
                _read(d, "maps", PrimaryMaps.from_dict),
                dict(d.get("meta", {})),
                None if noise is None else _read(d, "frame_noise", FrameNoise.from_dict),
                None
                if errors is None
                else _with_tilt_rows(_read(d, "errors", CalibrationErrors.from_dict), d["version"]),
                (float(tilt[0]), float(tilt[1])),
            )
            _check_geometry(calib)
        except KeyError as exc:
            raise CalibrationError(f"{source}: malformed calibration: missing field {exc}") from None
        except (TypeError, ValueError) as exc:
            raise CalibrationError(f"{source}: malformed calibration: {exc}") from None
        return calib

    def to_json(self) -> str:
        """Strict, compact JSON (non-finite numbers in ``meta`` become null)."""
        return json.dumps(jsonable(self.to_dict()), allow_nan=False, separators=(",", ":")) + "\n"

    def save(self, path: str | Path) -> Path:
        """Write atomically as JSON."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        write_files_atomically([(path, self.to_json().encode("utf-8"))])
        return path

    @classmethod
    def load(cls, path: str | Path) -> OverheadCalibration:
        """Read a calibration file; CalibrationError names the file and the problem."""
        path = Path(path)
        try:
            data = json.loads(path.read_text(encoding="utf-8"))
        except FileNotFoundError:
            raise CalibrationError(f"{path}: no such calibration file (run `vispos calibrate overhead`)") from None
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise CalibrationError(f"{path}: cannot read calibration: {exc}") from None
        return cls.from_dict(data, str(path))


def _read(d: dict, key: str, convert: Callable[[Any], Any]) -> Any:
    """``convert(d[key])``: KeyError for a missing field, ValueError naming ``key`` for one ``convert`` refuses."""
    value = d[key]
    try:
        return convert(value)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{key}: {exc}") from None
    except KeyError as exc:
        raise ValueError(f"{key}: missing field {exc}") from None


def _check_geometry(calib: OverheadCalibration) -> None:
    """ValueError naming the field of ``calib`` (as read from a file) whose shape or values cannot be a camera:
    the image size two positive integers, the centre, position, yaw and tilt finite, the radial polynomial's
    coefficients finite with a positive first one, the radius and focal length finite and positive."""
    size = calib.image_size
    if len(size) != 2 or not all(isinstance(v, int) and not isinstance(v, bool) and v > 0 for v in size):
        raise ValueError(f"image_size must be two positive integers, got {list(size)!r}")
    for name, value, n in (
        ("center_px", calib.center, 2),
        ("position_m", calib.position, 3),
        ("yaw_rad", (calib.yaw,), 1),
        ("tilt_rad", calib.tilt, 2),
    ):
        if len(value) != n or not all(isinstance(v, int | float) and np.isfinite(v) for v in value):
            raise ValueError(f"{name} must be {n} finite number{'s' if n > 1 else ''}, got {list(value)!r}")
    coeffs = calib.theta_coeffs
    if not coeffs or not all(isinstance(v, int | float) and np.isfinite(v) for v in coeffs) or coeffs[0] <= 0:
        raise ValueError(f"theta_coeffs must be finite numbers, the first > 0, got {list(coeffs)!r}")
    for name, number in (("r_max_px", calib.r_max), ("focal_c_px", calib.focal_c)):
        if not (np.isfinite(number) and number > 0):
            raise ValueError(f"{name} must be a finite number > 0, got {number!r}")


def _with_tilt_rows(errors: CalibrationErrors, version: int) -> CalibrationErrors:
    """``errors`` of a file of ``version`` with the parameter vector of this one: before version 3 it ended at
    the yaw, and the tilt (not fitted) gets zero rows, columns and mode components."""
    if version >= 3:
        return errors
    C = np.asarray(errors.parameter_cov, dtype=float)
    p = C.shape[0]
    padded = np.zeros((p + 2, p + 2))
    padded[:p, :p] = C
    modes = {k: (*v, 0.0, 0.0) for k, v in errors.modes.items()}
    return CalibrationErrors(errors.workflow, padded, modes)


NO_CALIBRATION = "no calibration file"
"""How the message of a calibration that is nowhere to be found begins."""


def default_calibration(scenario: Any, camera: str) -> OverheadCalibration:
    """The calibration of ``camera`` of ``scenario`` (a scenario object with a ``name`` or the name itself):
    ``<scenario name>/<camera>.json`` in the user's calibration folders or else among the package's
    (:func:`vision.calibration_files.calibration_file`). CalibrationError names the places looked in and the
    command that makes the file when there is none, and the file when it is for another scenario or camera."""
    name = scenario if isinstance(scenario, str) else getattr(scenario, "name", None)
    if not isinstance(name, str) or not name:
        raise CalibrationError(f"default_calibration: need a scenario name, got {scenario!r}")
    resource, where = calibration_file(name, f"{camera}.json")
    if not resource.is_file():
        raise CalibrationError(
            f"{NO_CALIBRATION} for camera {camera!r} of scenario {name!r} (looked for "
            f"{searched(name, f'{camera}.json')}); run `vispos calibrate overhead --scenario FILE --camera {camera} "
            f"--out DIR` and put DIR on {ENVIRONMENT}"
        )
    try:
        data = json.loads(resource.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise CalibrationError(f"{where}: cannot read calibration: {exc}") from None
    calib = OverheadCalibration.from_dict(data, where)
    if calib.scenario != name or calib.camera != camera:
        raise CalibrationError(
            f"{where}: holds camera {calib.camera!r} of scenario {calib.scenario!r}, not {camera!r} of {name!r}"
        )
    return calib
