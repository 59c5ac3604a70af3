"""The tilted overhead camera model: a calibration with a fitted tilt rectifies its corrected pixels to the
vertical camera's (uncertainty.overhead.rectify), so that eq. 3-8 hold unchanged.

Checked on the shipped cam_west calibration with a tilt set by hand: world points projected and corrected land on
their own floor coordinates (the ideal vertical pinhole image), in both forms of the camera; the per-frame
covariance of a corrected pixel carries the rectification's Jacobian; files of the versions before the tilt read
as a vertical camera whose tilt was not fitted.
"""

import dataclasses
import math

import numpy as np
import pytest

from uncertainty.overhead import rectify, rectify_jacobian, tilt_rotation, untilt
from uncertainty.overhead_errors import correct_with, frame_cov
from vision.overhead.calibration import OverheadCalibration

TILT = (0.006, -0.004)  # rad: 0.34 and 0.23 deg about world x and y


@pytest.fixture(scope="module")
def tilted(shipped_calibrations):
    return dataclasses.replace(shipped_calibrations["cam_west"], tilt=TILT)


def _points(calib, n=300, z=0.37, seed=1):
    rng = np.random.default_rng(seed)
    x0, y0, _ = calib.position
    return np.column_stack([x0 + rng.uniform(-3, 3, n), y0 + rng.uniform(-2.2, 2.2, n), np.full(n, z)])


def test_tilt_rotation_is_rodrigues_and_a_rotation():
    R = tilt_rotation(np.array([[0.01, -0.02], [0.0, 0.0], [0.3, 0.4]]))
    assert np.allclose(R @ np.swapaxes(R, -1, -2), np.eye(3), atol=1e-12)
    assert np.allclose(np.linalg.det(R), 1.0)
    assert np.allclose(R[1], np.eye(3))
    # about the axis (0.6, 0.8, 0) by 0.5 rad: the axis is fixed, the optical axis turns by the angle
    axis = np.array([0.6, 0.8, 0.0])
    assert np.allclose(R[2] @ axis, axis)
    down = np.array([0.0, 0.0, -1.0])
    assert math.isclose(math.acos(down @ R[2] @ down), 0.5, rel_tol=1e-12)


@pytest.mark.parametrize("form", ["calibration", "fast"])
def test_corrected_pixels_of_a_tilted_camera_are_the_vertical_pinhole_image(tilted, form):
    camera = tilted if form == "calibration" else tilted.fast
    P = _points(tilted)
    uv = camera.project_world(P)
    ok = np.all(np.isfinite(uv), axis=1)
    assert ok.sum() > 250
    uv_c = camera.correct(uv[ok])
    floor = tilted.camera_floor_to_world(tilted.to_camera_floor(uv_c, 0.37))
    tol = 1e-9 if form == "calibration" else 1e-6
    assert np.abs(floor - P[ok, :2]).max() < tol
    assert np.abs(camera.distort(uv_c) - uv[ok]).max() < (1e-9 if form == "calibration" else 1e-6)
    # the raw pixels are those of the vertical model seeing the untilted world, not of the vertical camera
    vertical = dataclasses.replace(tilted, tilt=(0.0, 0.0))
    assert np.allclose(uv, vertical.project_world(untilt(P, tilted.position, TILT)), equal_nan=True)
    assert np.nanmax(np.hypot(*(uv - vertical.project_world(P)).T)) > 1.0


def test_rectify_inverse_and_correct_with(tilted):
    uv_c = tilted.fast.correct(tilted.project_world(_points(tilted, 50)))
    args = (tilted.center, tilted.focal_c, tilted.yaw, TILT)
    assert np.allclose(rectify(rectify(uv_c, *args, inverse=True), *args), uv_c, atol=1e-9)
    raw = tilted.project_world(_points(tilted, 50))
    assert np.allclose(
        correct_with(raw, tilted.center, tilted.theta_coeffs, tilted.yaw, tilted.tilt), tilted.correct(raw), atol=1e-9
    )


def test_frame_cov_of_a_tilted_camera_carries_the_rectification(tilted):
    vertical = dataclasses.replace(tilted, tilt=(0.0, 0.0))
    raw = tilted.project_world(_points(tilted, 40))
    raw = raw[np.all(np.isfinite(raw), axis=1)]
    C_v = frame_cov(vertical, tilted.frame_noise, raw)
    J = rectify_jacobian(vertical.correct(raw), tilted.center, tilted.focal_c, tilted.yaw, TILT)
    assert np.allclose(frame_cov(tilted, tilted.frame_noise, raw), J @ C_v @ np.swapaxes(J, -1, -2), rtol=1e-9)
    assert np.allclose(frame_cov(tilted.fast, tilted.frame_noise, raw), frame_cov(tilted, tilted.frame_noise, raw))
    # the Jacobian against finite differences of the whole correction
    h = 1e-3
    for i in range(0, len(raw), 7):
        G = np.column_stack(
            [
                (tilted.correct(raw[i] + e) - tilted.correct(raw[i] - e)) / (2 * h)
                for e in (np.array([h, 0.0]), [0.0, h])
            ]
        )
        G_v = np.column_stack(
            [
                (vertical.correct(raw[i] + e) - vertical.correct(raw[i] - e)) / (2 * h)
                for e in (np.array([h, 0.0]), [0.0, h])
            ]
        )
        assert np.allclose(G, J[i] @ G_v, rtol=1e-5, atol=1e-7)


def test_files_before_the_tilt_read_as_a_vertical_camera_whose_tilt_was_not_fitted(shipped_calibrations):
    calib = shipped_calibrations["cam_west"]
    d = calib.to_dict()
    assert d["version"] == 3 and len(d["tilt_rad"]) == 2
    old = {k: v for k, v in d.items() if k != "tilt_rad"}
    old["version"] = 2
    n = len(calib.errors.parameter_cov) - 2
    old["errors"] = dict(d["errors"])
    old["errors"]["parameter_cov"] = np.asarray(calib.errors.parameter_cov)[:n, :n].tolist()
    old["errors"]["modes"] = {k: list(v)[:n] for k, v in calib.errors.modes.items()}
    back = OverheadCalibration.from_dict(old)
    assert back.tilt == (0.0, 0.0)
    C = np.asarray(back.errors.parameter_cov)
    assert C.shape == (n + 2, n + 2) and not C[n:].any() and not C[:, n:].any()
    assert all(len(v) == n + 2 and v[n:] == (0.0, 0.0) for v in back.errors.modes.values())
    bad = dict(d, tilt_rad=[0.1])
    with pytest.raises(ValueError, match="tilt_rad"):
        OverheadCalibration.from_dict(bad)
