"""The LED pipeline's fix and its predicted covariance, pinned to the values of the code before its pose step was
made faster (commit 5f3f397, recorded in tests/reference/led_pose_5f3f397.json).

``predict_fix`` (uncertainty.overhead_errors) on both shipped calibrations (as shipped, calibrated in place;
the same with an on-stand workflow; a vertical camera without its fit's errors), single poses and batches
(an LED hidden, a pose outside the field of view), no systematics and the scenario's, a correlated and a
declared-offset frame noise; ``locate_robot`` (vision.overhead.leds) on the golden set's overhead pairs
(tests/golden/lab: region-of-interest frames, also placed in whole frames of one grey level), without and
with the scenario's systematics, a light beside one LED (a rectangle that misfits its layout), JPEG-coded
frames, the on-stand calibration and the swapped pair (a refusal); not the noise pair, whose random clusters'
centres the soft centroid's split of close clusters (after 5f3f397) changed. Every array agrees with the
recorded one to ``RTOL`` (relative to the array's largest entry), every flag and reason exactly. The same module
records the file again (``python tests/test_led_pose_pinned.py --record``), which is only right on the code the
values are meant to pin.

A batch of poses and each pose alone give the same prediction (the single-pose path is the batched one), and
the per-calibration constants predict_fix caches follow the values they are computed from.
"""

from __future__ import annotations

import dataclasses
import json
import math
import sys
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest

from sim.scenario import Scenario, load_scenario
from sim.systematics import overhead_systematics
from uncertainty.overhead_errors import OverheadSystematics, predict_fix
from vision.overhead import leds as L  # noqa: N812
from vision.overhead.calibration import OverheadCalibration
from vispos.files import load_calibration

ROOT = Path(__file__).resolve().parent
REFERENCE = ROOT / "reference" / "led_pose_5f3f397.json"
GOLDEN = ROOT / "golden" / "lab"
ROBOT = "labmate"
RTOL = 1e-9

POSES = {
    "cam_west": [[2.6, 3.0, 0.3], [3.9, 2.1, 1.2], [1.2, 4.6, -2.0], [5.9, 1.5, 2.9], [9.5, 5.5, 0.0]],
    "cam_east": [[6.9, 3.2, -1.0], [7.3, 2.3, 0.35], [5.3, 4.7, -0.1], [9.2, 1.1, 2.2], [0.5, 0.5, 1.0]],
}
"""Per camera: near the axis, 20-55 deg off it, far off it, and one outside the field of view."""


def _calibrations(scenario: Scenario) -> dict[str, OverheadCalibration]:
    """Name -> calibration: each shipped one (in place), on a stand (nothing refitted), vertical without errors."""
    out = {}
    for cam in ("cam_west", "cam_east"):
        calib = load_calibration(scenario, cam, None)
        assert calib.errors is not None
        n = np.asarray(calib.errors.parameter_cov).shape[0]
        stand = dataclasses.replace(
            calib.errors, workflow="on_stand", modes={m: (0.0,) * n for m in ("tilt_x", "tilt_y", "height")}
        )
        out[f"{cam}/in_place"] = calib
        out[f"{cam}/on_stand"] = dataclasses.replace(calib, errors=stand)
        out[f"{cam}/vertical"] = dataclasses.replace(calib, tilt=(0.0, 0.0), errors=None)
    return out


def _prediction_cases(scenario: Scenario) -> dict[str, dict[str, Any]]:
    """Name -> keyword arguments of predict_fix."""
    leds = scenario.robot(ROBOT).leds
    cases: dict[str, dict[str, Any]] = {}
    for name, calib in _calibrations(scenario).items():
        cam = name.split("/")[0]
        noise = calib.frame_noise
        assert noise is not None
        poses = np.asarray(POSES[cam], dtype=float)
        visible = np.ones((len(poses), 4), dtype=bool)
        visible[1, 3] = False
        scen = overhead_systematics(scenario, cam, ROBOT)
        base = {"calib": calib.fast, "noise": noise, "errors": calib.errors, "leds": leds}
        cases[f"{name}/one/none"] = {**base, "poses": poses[:1], "systematics": OverheadSystematics()}
        cases[f"{name}/one/scenario"] = {**base, "poses": poses[1:2], "systematics": scen}
        cases[f"{name}/batch/scenario"] = {
            **base,
            "poses": poses,
            "systematics": scen,
            "visible": visible,
            "variance_factor": 0.973,
        }
        if name.endswith("in_place"):
            correlated = dataclasses.replace(noise, radial_correlation=0.1)
            declared = dataclasses.replace(noise, offset_radii_px=(), offset_radial_px2=(), offset_tangential_px2=())
            cases[f"{name}/correlated"] = {**base, "noise": correlated, "poses": poses[:3], "systematics": scen}
            cases[f"{name}/declared_offsets"] = {
                **base,
                "noise": declared,
                "poses": poses[2:3],
                "systematics": dataclasses.replace(scen, centroid_px=0.05),
            }
            cases[f"{name}/slow_camera"] = {**base, "calib": calib, "poses": poses[:2], "systematics": scen}
    return cases


def _predict(case: dict[str, Any]) -> dict[str, Any]:
    """predict_fix of one case as JSON-ready lists."""
    kw = dict(case)
    p = predict_fix(
        kw.pop("calib"), kw.pop("noise"), kw.pop("errors"), kw.pop("poses"), kw.pop("leds"), kw.pop("systematics"), **kw
    )
    out = {
        k: np.asarray(getattr(p, k)).tolist()
        for k in ("mean", "cov", "cov_frame", "cov_sys", "frame_shared", "area95_cm2", "valid", "reason")
    }
    out["n_diagonals"] = np.asarray(p.n_diagonals).tolist()
    out["sources"] = {k: v.tolist() for k, v in sorted(p.sources.items())}
    return out


def _grey(name: str) -> np.ndarray:
    img = cv2.imread(str(GOLDEN / name), cv2.IMREAD_GRAYSCALE)
    assert img is not None, name
    return img


def _beside(on: np.ndarray, calib: OverheadCalibration, leds: Any, pose: list[float]) -> np.ndarray:
    """``on`` with a light a LED's size just outside LED 0 (one cluster with it: a rectangle off its layout)."""
    c, s = math.cos(pose[2]), math.sin(pose[2])
    P = np.asarray(leds.positions(), dtype=float)
    world = np.column_stack([pose[0] + c * P[:, 0] - s * P[:, 1], pose[1] + s * P[:, 0] + c * P[:, 1], P[:, 2]])
    uv = calib.project_world(world)
    size = math.sqrt(4.0 / math.pi * float(L.expected_led_area(calib, uv[:1], leds.diameter, leds.height)[0]))
    out = (uv[0] - uv.mean(axis=0)) / np.linalg.norm(uv[0] - uv.mean(axis=0))
    u, v = (int(np.rint(q)) for q in uv[0] + out * max(2.0, 0.9 * size))
    img = on.copy()
    cv2.circle(img, (u, v), max(1, int(size // 3)), 255, -1)
    return img


def _whole(img: np.ndarray, roi: list[int], fill: int, size: tuple[int, int] = (640, 480)) -> np.ndarray:
    """A region-of-interest frame placed in a whole frame of one grey level ``fill``."""
    out = np.full((size[1], size[0]), fill, dtype=np.uint8)
    u0, v0, w, h = roi
    out[v0 : v0 + h, u0 : u0 + w] = img
    return out


def _jpeg(img: np.ndarray, quality: int) -> np.ndarray:
    return cv2.imdecode(cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, quality])[1], cv2.IMREAD_GRAYSCALE)


def _pipeline_cases(scenario: Scenario) -> dict[str, dict[str, Any]]:
    """Name -> arguments of locate_robot on the golden set's overhead pairs and variants of them."""
    manifest = json.loads((GOLDEN / "manifest.json").read_text(encoding="utf-8"))
    calibs = _calibrations(scenario)
    leds = scenario.robot(ROBOT).leds
    cases: dict[str, dict[str, Any]] = {}
    for frame in manifest["frames"]:
        if frame["kind"] != "overhead" or frame["case"] == "noise":  # noise: see the module docstring
            continue
        inputs = frame["inputs"]
        cam = inputs["camera"]
        roi = inputs["roi"]
        small_on, small_off = _grey(frame["files"]["on"]), _grey(frame["files"]["off"])
        fill = int(np.median(small_off))
        on, off = _whole(small_on, roi, fill), _whole(small_off, roi, fill)
        calib = calibs[f"{cam}/in_place"]
        scen = overhead_systematics(scenario, cam, ROBOT)
        base = {"on": on, "off": off, "calib": calib, "prior": inputs["prior"]}
        fid = frame["id"]
        cases[f"{fid}/full"] = {**base, "systematics": None}
        cases[f"{fid}/full/scenario"] = {**base, "systematics": scen}
        cases[f"{fid}/roi/scenario"] = {**base, "on": small_on, "off": small_off, "systematics": scen, "roi": roi}
        if frame["case"] != "nominal":
            continue
        truth = frame["truth"]["pose"]
        cases[f"{fid}/beside/scenario"] = {**base, "on": _beside(on, calib, leds, truth), "systematics": scen}
        cases[f"{fid}/jpeg50/scenario"] = {**base, "on": _jpeg(on, 50), "off": _jpeg(off, 50), "systematics": scen}
        cases[f"{fid}/on_stand/scenario"] = {**base, "calib": calibs[f"{cam}/on_stand"], "systematics": scen}
    return cases


def _locate(case: dict[str, Any], leds: Any) -> dict[str, Any]:
    """locate_robot of one case, its figures as JSON-ready lists."""
    r = L.locate_robot(
        case["on"],
        case["off"],
        case["calib"],
        leds,
        prior=case["prior"],
        roi=case.get("roi"),
        systematics=case["systematics"],
    )
    d = r.diagnostics
    out: dict[str, Any] = {"ok": r.ok, "reason": r.reason, "leds_matched": [int(v) for v in r.leds_matched]}
    for key in ("pose", "cov", "cov_frame", "cov_sys"):
        value = getattr(r, key)
        out[key] = None if value is None else np.asarray(value).tolist()
    out["area95_cm2"] = r.area95_cm2
    for key in ("pattern_misfit_factor", "pattern_fit_rms_m", "rectangle_fit_rms_m", "diagonal_poses"):
        out[key] = d.get(key)
    out["diagonal_area95_cm2"] = d.get("diagonal_area95_cm2")
    return out


def record() -> None:
    """Write :data:`REFERENCE` from the code as it is (only right on the code the values pin)."""
    scenario = load_scenario(None)
    leds = scenario.robot(ROBOT).leds
    data = {
        "recorded_from": "5f3f397",
        "predict_fix": {k: _predict(c) for k, c in _prediction_cases(scenario).items()},
        "locate_robot": {k: _locate(c, leds) for k, c in _pipeline_cases(scenario).items()},
    }
    REFERENCE.parent.mkdir(parents=True, exist_ok=True)
    REFERENCE.write_text(json.dumps(data, indent=1, allow_nan=True) + "\n", encoding="utf-8")


# ------------------------------------------------------------------------------------------------ tests
@pytest.fixture(scope="module")
def reference() -> dict[str, Any]:
    return json.loads(REFERENCE.read_text(encoding="utf-8"))


def _same(got: Any, want: Any, where: str) -> None:
    """``got`` equals ``want``: numbers to RTOL of the array's largest entry, everything else exactly."""
    if want is None or isinstance(want, (bool, str)):
        assert got == want, where
        return
    if isinstance(want, dict):
        assert sorted(got) == sorted(want), where
        for k in want:
            _same(got[k], want[k], f"{where}/{k}")
        return
    a = np.asarray(got, dtype=float)
    b = np.asarray(want, dtype=float)
    assert a.shape == b.shape, where
    assert np.array_equal(np.isnan(a), np.isnan(b)), where
    scale = float(np.nanmax(np.abs(b))) if np.any(np.isfinite(b)) else 0.0
    np.testing.assert_allclose(a, b, rtol=RTOL, atol=RTOL * scale, equal_nan=True, err_msg=where)


def test_predict_fix_is_unchanged(lab, reference):
    """Every predict_fix case equals the recorded prediction (means, covariances, their parts and sources)."""
    cases = _prediction_cases(lab)
    assert sorted(cases) == sorted(reference["predict_fix"])
    for name, case in cases.items():
        got = _predict(case)
        want = reference["predict_fix"][name]
        for key in ("valid", "reason", "n_diagonals"):
            assert got[key] == want[key], (name, key)
        for key in ("mean", "cov", "cov_frame", "cov_sys", "frame_shared", "area95_cm2", "sources"):
            _same(got[key], want[key], f"{name}/{key}")


def test_locate_robot_is_unchanged(lab, reference):
    """Every locate_robot case gives the recorded result: outcome, reason, LEDs, pose, covariance and its parts,
    the rectangle's misfit and the per-diagonal poses."""
    cases = _pipeline_cases(lab)
    assert sorted(cases) == sorted(reference["locate_robot"])
    leds = lab.robot(ROBOT).leds
    outcomes = set()
    for name, case in cases.items():
        got, want = _locate(case, leds), reference["locate_robot"][name]
        for key, value in want.items():
            _same(got[key], value, f"{name}/{key}")
        outcomes.add((want["ok"], want["pattern_misfit_factor"] is not None and want["pattern_misfit_factor"] > 1))
    assert outcomes >= {(True, False), (True, True), (False, False)}  # plain fixes, a misfit, a refusal


def test_a_batch_predicts_each_pose_as_alone(lab):
    """predict_fix of a batch of poses equals predict_fix of each pose by itself, source by source."""
    for name, case in _prediction_cases(lab).items():
        if not name.endswith("batch/scenario"):
            continue
        kw = dict(case)
        args = [kw.pop(k) for k in ("calib", "noise", "errors", "poses", "leds", "systematics")]
        visible = kw.pop("visible")
        batch = predict_fix(*args, visible=visible, **kw)
        for i in range(len(args[3])):
            one = predict_fix(*args[:3], args[3][i : i + 1], *args[4:], visible=visible[i : i + 1], **kw)
            assert one.valid[0] == batch.valid[i] and one.reason[0] == batch.reason[i], (name, i)
            for key in ("mean", "cov", "cov_frame", "cov_sys", "frame_shared"):
                _same(getattr(one, key)[0], getattr(batch, key)[i], f"{name}/{i}/{key}")
            assert sorted(one.sources) == sorted(batch.sources)
            for key in one.sources:
                _same(one.sources[key][0], batch.sources[key][i], f"{name}/{i}/{key}")


def test_the_cached_calibration_constants_follow_the_values(lab):
    """predict_fix's per-calibration constants are keyed by the values they come from: a calibration rebuilt
    with other values, or whose errors' covariance array was changed in place, predicts as a fresh one would."""
    calib = load_calibration(lab, "cam_west", None)
    assert calib.errors is not None and calib.frame_noise is not None
    leds = lab.robot(ROBOT).leds
    pose = np.asarray(POSES["cam_west"][1:2])
    scen = overhead_systematics(lab, "cam_west", ROBOT)

    def predicted(c: OverheadCalibration, errors: Any) -> np.ndarray:
        return predict_fix(c.fast, c.frame_noise, errors, pose, leds, scen).cov_sys[0]

    first = predicted(calib, calib.errors)
    moved = dataclasses.replace(calib, yaw=calib.yaw + 0.01)
    assert not np.allclose(predicted(moved, calib.errors), first, rtol=1e-6, atol=0.0)
    errors = dataclasses.replace(calib.errors, parameter_cov=np.array(calib.errors.parameter_cov, dtype=float))
    np.testing.assert_array_equal(predicted(calib, errors), first)
    errors.parameter_cov[:] *= 4.0  # the same object, its array changed
    bigger = predicted(calib, errors)
    fresh = dataclasses.replace(errors, parameter_cov=np.array(errors.parameter_cov))
    np.testing.assert_array_equal(bigger, predicted(calib, fresh))
    assert not np.allclose(bigger, first, rtol=1e-6, atol=0.0)


if __name__ == "__main__":
    if sys.argv[1:] != ["--record"]:
        sys.exit("usage: python tests/test_led_pose_pinned.py --record   (rewrites the reference file)")
    record()
