"""Tests for vispos.studies.campaign.{analysis,primary} on synthetic campaigns with known truth: errors drawn from
the closed-form model of the default scenario with known primary parameters, plus injected outliers."""

import json
import math

import numpy as np
import pytest

from uncertainty.consistency import mean_nees_band
from uncertainty.ellipse import area95
from uncertainty.landmark import facing_heading
from uncertainty.se2 import wrap_angle
from vispos.studies.campaign.analysis import fit_primary, linearisation_check, summarise
from vispos.studies.campaign.primary import NOMINAL, sensor_model
from vispos.studies.campaign.record import from_json as typed

pytestmark = pytest.mark.slow  # renders, calibrations or processes: seconds to minutes

STABLE_POSE_KEYS = {
    "pose",
    "mean_nees",
    "nees_band",
    "consistent",
    "inside95_frac",
    "area_ratio",
    "detection_rate",
    "outliers",
}


@pytest.fixture(scope="module")
def landmark_model():
    return sensor_model({"sensor": "landmark", "scenario": None})


@pytest.fixture(scope="module")
def overhead_model():
    return sensor_model({"sensor": "overhead", "scenario": None})


def landmark_poses(model, distances=(1.0, 1.4, 1.8, 2.2), angles=(-30.0, 0.0, 30.0)):
    """Nominal robot poses facing landmark 3 (east wall) with the camera at these distances and angles."""
    lm = model.scenario.landmark(3)
    out = []
    for d in distances:
        for a in angles:
            ang = lm.normal + math.radians(a)
            xy = np.asarray(lm.position[:2]) + (d + 0.38) * np.array([math.cos(ang), math.sin(ang)])
            th = float(facing_heading(xy[None], lm.pose, model.mount)[0])
            out.append({"aid": 3, "nominal": [xy[0], xy[1], th], "distance_m": d, "angle_deg": a})
    return out


def overhead_poses(rng, n=12):
    out = []
    for _ in range(n):
        r, phi = rng.uniform(0.0, 1.6), rng.uniform(-math.pi, math.pi)
        out.append(
            {
                "aid": "cam_west",
                "nominal": [2.6 + r * math.cos(phi), 3.0 + r * math.sin(phi), rng.uniform(-math.pi, math.pi)],
                "off_axis_deg": 0.0,
            }
        )
    return out


def campaign(model, poses, trials, true_params, rng, undetected=0.0):
    """Records and manifest: truth = nominal + 1 mm / 1 mrad jitter, error ~ N(0, C(true_params)), pred_cov =
    C(nominal), reported cov = pred_cov; a fraction ``undetected`` of trials fails."""
    sensor = model.sensor
    manifest = {"sensor": sensor, "scenario": None, "seed": 1, "poses": []}
    truths, aids, keys = [], [], []
    for p, pose in enumerate(poses):
        manifest["poses"].append({"pose": p, **pose})
        for t in range(trials):
            truths.append(np.asarray(pose["nominal"]) + rng.normal(0.0, 1e-3, 3))
            aids.append(pose["aid"])
            keys.append((p, t))
    truths = np.asarray(truths)
    C_true = model.predict(truths, aids, true_params)
    C_pred = model.predict(truths, aids, NOMINAL[sensor])
    records = []
    for (p, t), truth, aid, Ct, Cp in zip(keys, truths, aids, C_true, C_pred, strict=True):
        detected = rng.uniform() >= undetected
        e = rng.multivariate_normal(np.zeros(3), Ct) if detected else None
        if e is not None:
            e[2] = wrap_angle(e[2])
        records.append(
            {
                "pose": p,
                "trial": t,
                "seed": [1, p, t],
                "sensor": sensor,
                "aid": aid,
                "truth": truth.tolist(),
                "detected": detected,
                "reason": None if detected else "not_found",
                "estimate": None if e is None else (truth + e).tolist(),
                "error": None if e is None else e.tolist(),
                "cov": Cp.tolist() if detected else None,
                "pred_cov": Cp.tolist(),
                "features": {"measured": [None] * 4, "true": [None] * 4},
                "flags": {"wrong_id": False, "heading_flip": False},
            }
        )
    return records, manifest


class TestPrimaryModels:
    def test_overhead_radial_growth(self, overhead_model):
        calib = overhead_model.base_calibration("cam_west")
        near = np.array([[2.65, 3.0, 0.3]])
        r = np.hypot(*(overhead_model.led_pixels(near[0], "cam_west")[0] - np.asarray(calib.center)))
        assert r < 40.0  # LEDs within a few degrees of the axis
        far = np.array([[2.6 + 2.4, 3.0, 0.3]])  # atan(2.4 / 2.58) = 43 deg: 1 / cos^2 = 1.87
        for X, lo, hi in ((near, 0.98, 1.1), (far, 1.6, 2.3)):
            a1 = area95(overhead_model.predict(X, ["cam_west"], {"radial_exponent": 1.0}))
            a0 = area95(overhead_model.predict(X, ["cam_west"], {}))
            assert lo < float(a1[0] / a0[0]) < hi  # C_D grows by 1 / cos^2 off axis

    def test_landmark_sigma_profile(self, landmark_model):
        lm = landmark_model.scenario.landmark(3)
        X = np.array([[lm.position[0] - 2.5 - 0.38, lm.position[1], 0.0]])  # facing the wall (+x)
        assert landmark_model.camera_distance(X, 3)[0] == pytest.approx(2.5)
        params = {"sigma_factor_2m": 0.5, "sigma_factor_3m": 2.0}
        assert landmark_model.sigma(X, 3, params)[0] == pytest.approx(1.0)  # geometric mean of 0.5 and 2
        assert landmark_model.sigma(X, 3, {"sigma_px": 0.5, "distance_exponent": 1.0})[0] == pytest.approx(1.25)
        C1 = landmark_model.predict(X, [3], {"sigma_px": 1.0})
        # the x1, x2 part plus the y1, y2 part of C_R is the closed form of uncertainty.landmark.predict_covariance
        np.testing.assert_allclose(landmark_model.predict(X, [3], {"y_factor": 1.0 + 1e-9}), C1, rtol=1e-6, atol=1e-12)
        assert landmark_model.predict(X, [3], {"y_factor": 0.1})[0, 2, 2] < 0.05 * C1[0, 2, 2]
        np.testing.assert_allclose(landmark_model.predict(X, [3], {"sigma_px": 0.3}), 0.09 * C1, rtol=1e-12)
        with pytest.raises(ValueError, match="non-negative"):
            landmark_model.sigma(X, 3, {"sigma_px": -1.0})


class TestSummary:
    def test_consistent_campaign_keys_and_values(self, landmark_model):
        rng = np.random.default_rng(1)
        records, manifest = campaign(
            landmark_model, landmark_poses(landmark_model), 60, {"sigma_px": 1.0}, rng, undetected=0.1
        )
        s = summarise(typed(records), manifest, "serial", linearisation=False)
        json.dumps(s, allow_nan=False)
        assert s["sensor"] == "landmark" and s["executor"] == "serial"
        assert len(s["poses"]) == 12 and all(set(p) >= STABLE_POSE_KEYS for p in s["poses"])
        assert s["consistent_fraction"] >= 10 / 12
        assert sum(s["counts"].values()) == 12 and s["per_aid"]["3"]["poses"] == 12
        for p in s["poses"]:
            n = p["n_gaussian"]
            assert p["detection_rate"] == pytest.approx(p["n_detected"] / 60)
            assert p["nees_band"] == pytest.approx(list(mean_nees_band(3, n)))
            assert p["consistent"] == (p["nees_band"][0] <= p["mean_nees"] <= p["nees_band"][1])
            assert p["mean_nees_reported"] == pytest.approx(p["mean_nees"])  # reported cov = pred_cov here
            assert p["distance_m"] in (1.0, 1.4, 1.8, 2.2)
        assert np.median([p["area_ratio"] for p in s["poses"]]) == pytest.approx(1.0, abs=0.15)
        assert np.median([p["inside95_frac"] for p in s["poses"]]) == pytest.approx(0.95, abs=0.04)

    @pytest.mark.parametrize(("scale", "verdict"), [(2.0, "optimistic"), (0.5, "conservative")])
    def test_scaled_covariances_are_found(self, overhead_model, scale, verdict):
        rng = np.random.default_rng(2)
        params = {"fisheye_scale": scale, "mount_scale": scale}  # C_D and C_R scale by scale^2
        records, manifest = campaign(overhead_model, overhead_poses(rng, 8), 50, params, rng)
        s = summarise(typed(records), manifest, "serial", linearisation=False)
        assert s["counts"][verdict] == 8 and s["consistent_fraction"] == 0.0
        for p in s["poses"]:
            assert p["area_ratio"] == pytest.approx(scale**2, rel=0.35)
            assert p["sigma_theta_ratio"] == pytest.approx(scale, rel=0.3)

    def test_outliers_counted_apart(self, landmark_model):
        rng = np.random.default_rng(3)
        records, manifest = campaign(
            landmark_model, landmark_poses(landmark_model, (1.2,), (0.0,)), 100, {"sigma_px": 1.0}, rng
        )
        for r in records[:3]:
            r["error"][2] = wrap_angle(r["error"][2] + math.pi)
            r["flags"]["heading_flip"] = True
        records[3]["flags"]["wrong_id"] = True
        for r in records[4:8]:
            r["error"] = (50.0 * np.asarray(r["error"])).tolist()
        s = summarise(typed(records), manifest, "serial", linearisation=False)
        (p,) = s["poses"]
        assert p["outlier_kinds"] == {"wrong_id": 1, "heading_flip": 3, "far": 4}
        assert p["outliers"] == 8 and p["n_gaussian"] == 92
        assert p["verdict"] == "consistent"

    def test_bias_and_spread_parts(self, overhead_model):
        # a constant per-pose error (a calibration residual) of 3 sigma: the pose fails the band through its
        # bias part while its trial-to-trial spread is consistent
        rng = np.random.default_rng(11)
        records, manifest = campaign(overhead_model, overhead_poses(rng, 1), 150, NOMINAL["overhead"], rng)
        C = np.asarray(records[0]["pred_cov"])
        offset = 3.0 * np.sqrt(np.diag(C)) * np.array([1.0, 0.0, 0.0])
        for r in records:
            r["error"] = (np.asarray(r["error"]) + offset).tolist()
        (p,) = summarise(typed(records), manifest, "serial", linearisation=False)["poses"]
        n = p["n_gaussian"]
        assert p["mean_nees"] == pytest.approx(p["nees_bias"] + p["nees_spread"] * (n - 1) / n, rel=1e-9)
        assert p["nees_bias"] == pytest.approx(9.0, rel=0.3)
        assert p["verdict"] == "optimistic" and p["verdict_spread"] == "consistent"

    def test_reprediction_with_primary(self, landmark_model):
        rng = np.random.default_rng(4)
        records, manifest = campaign(landmark_model, landmark_poses(landmark_model, (1.5,)), 80, {"sigma_px": 0.5}, rng)
        assert summarise(typed(records), manifest, "serial", linearisation=False)["counts"]["conservative"] == 3
        s = summarise(typed(records), manifest, "serial", {"sigma_px": 0.5}, linearisation=False)
        assert s["primary"] == {"sigma_px": 0.5} and s["counts"]["consistent"] >= 2
        with pytest.raises(KeyError, match="unknown primary parameter"):
            summarise(typed(records), manifest, "serial", {"sigma": 0.5}, linearisation=False)


class TestFitPrimary:
    def test_recovers_a_global_sigma(self, landmark_model):
        rng = np.random.default_rng(5)
        records, manifest = campaign(landmark_model, landmark_poses(landmark_model), 60, {"sigma_px": 0.6}, rng)
        fit = fit_primary(typed(records), manifest)
        json.dumps(fit, allow_nan=False)
        lo, hi = fit["interval95"]["sigma_px"]
        assert lo <= 0.6 <= hi and hi - lo < 0.07
        assert fit["model"] == ["sigma_px"] and not fit["richer_model_needed"]
        assert fit["nominal_verdict"] == "conservative"
        assert fit["nominal_variance_factor"] == pytest.approx(0.36, rel=0.1)
        assert fit["consistent_fraction_before"] == 0.0
        assert fit["consistent_fraction_after_held_out"] >= 0.8 and fit["consistent_fraction_after"] >= 0.8

    def test_separate_sigma_for_the_half_lengths(self, landmark_model):
        rng = np.random.default_rng(12)
        truth = {"sigma_px": 0.5, "y_factor": 0.2}
        records, manifest = campaign(landmark_model, landmark_poses(landmark_model), 60, truth, rng)
        fit = fit_primary(typed(records), manifest)
        assert fit["model"] == ["sigma_px", "y_factor"]
        for name, value in truth.items():
            lo, hi = fit["interval95"][name]
            assert lo <= value <= hi
        assert fit["consistent_fraction_after_held_out"] >= 0.8

    def test_distance_law_when_one_constant_cannot(self, landmark_model):
        rng = np.random.default_rng(6)
        truth = {"sigma_px": 0.3, "distance_exponent": 2.0}
        records, manifest = campaign(
            landmark_model, landmark_poses(landmark_model, (1.0, 1.5, 2.0, 2.5, 3.0)), 60, truth, rng
        )
        fit = fit_primary(typed(records), manifest)
        assert fit["richer_model_needed"] and fit["model"] == ["sigma_px", "y_factor", "distance_exponent"]
        assert fit["candidates"][0]["consistent_fraction_held_out"] < 0.8
        for name, value in {**truth, "y_factor": 1.0}.items():
            lo, hi = fit["interval95"][name]
            assert lo <= value <= hi
        assert fit["consistent_fraction_after_held_out"] >= 0.8

    def test_overhead_dominant_scale_recovered(self, overhead_model):
        # mount term negligible (0.001 x ~14 px): the fish-eye scale is recovered within its interval
        rng = np.random.default_rng(7)
        records, manifest = campaign(
            overhead_model, overhead_poses(rng, 12), 60, {"fisheye_scale": 2.0, "mount_scale": 0.001}, rng
        )
        fit = fit_primary(typed(records), manifest)
        assert fit["model"] == ["fisheye_scale", "mount_scale"]
        lo, hi = fit["interval95"]["fisheye_scale"]
        assert lo <= 2.0 <= hi and hi - lo < 0.3
        assert fit["fitted"]["mount_scale"] < 0.05
        assert fit["consistent_fraction_after_held_out"] >= 0.8 and fit["consistent_fraction_before"] == 0.0

    def test_overhead_confounded_scales_still_give_the_right_covariance(self, overhead_model):
        # Both terms matter: over these poses the two maps have nearly the same shape, so the split between them
        # is poorly determined, but the fitted model predicts the true covariance.
        rng = np.random.default_rng(8)
        truth = {"fisheye_scale": 0.5, "mount_scale": 0.3}
        poses = overhead_poses(rng, 12)
        records, manifest = campaign(overhead_model, poses, 60, truth, rng)
        fit = fit_primary(typed(records), manifest)
        X = np.array([p["nominal"] for p in poses])
        aids = ["cam_west"] * len(poses)
        ratio = area95(overhead_model.predict(X, aids, fit["fitted"])) / area95(overhead_model.predict(X, aids, truth))
        np.testing.assert_allclose(ratio, 1.0, atol=0.1)
        assert fit["consistent_fraction_after_held_out"] >= 0.8 and fit["consistent_fraction_before"] == 0.0


class TestLinearisation:
    def test_overhead_first_order_holds(self, overhead_model):
        rng = np.random.default_rng(8)
        records, manifest = campaign(overhead_model, overhead_poses(rng, 5), 60, NOMINAL["overhead"], rng)
        check = linearisation_check(typed(records), manifest, model=overhead_model)
        assert check["n_poses"] == 5 and check["n_breaks_down"] == 0
        for row in check["poses"]:
            assert row["ut_over_first_order_area"] == pytest.approx(1.0, abs=0.05)
            assert row["mc_over_first_order_area"] == pytest.approx(1.0, abs=0.45)  # 60 trials: sd ~0.13

    def test_landmark_breaks_down_with_distance(self, landmark_model):
        rng = np.random.default_rng(9)
        params = {"sigma_px": 0.3}
        records, manifest = campaign(
            landmark_model, landmark_poses(landmark_model, (0.7, 2.5), (0.0,)), 10, params, rng
        )
        near, far = linearisation_check(typed(records), manifest, params, model=landmark_model)["poses"]
        assert not near["breaks_down"] and near["ut_over_first_order_area"] < 1.1
        assert far["breaks_down"] and far["ut_over_first_order_area"] > 1.5


class TestFigures:
    def test_campaign_figures_written(self, landmark_model, tmp_path):
        from vispos.report.campaign import campaign_figures, magnification
        from vispos.studies.campaign.levels import level_summary

        rng = np.random.default_rng(10)
        records, manifest = campaign(
            landmark_model, landmark_poses(landmark_model, (1.0, 1.6)), 12, {"sigma_px": 0.5}, rng
        )
        for r in records:  # a two-level split of the reported covariance: 3/4 per frame
            if r["cov"] is not None:
                r["cov_frame"] = (0.75 * np.asarray(r["cov"])).tolist()
                r["cov_sys"] = (0.25 * np.asarray(r["cov"])).tolist()
        levels = level_summary(typed(records))
        summary = {
            "sensor": "landmark",
            "installations": 1,
            "estimator": "sheet",
            "groups": levels["groups"],
            "levels": {k: levels[k] for k in ("frame", "systematic", "total")},
        }
        paths = campaign_figures(summary, typed(records), manifest, tmp_path)
        assert sorted(p.name for p in paths) == ["landmark_ellipses.png", "landmark_levels.png"]
        for p in paths:
            assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
            assert p.stat().st_size > 20_000  # drawn, not an empty canvas
        assert not list(tmp_path.glob(".*"))  # no temporary files left
        # a 1.5 mm major semi-axis is magnified x100 to ~15 cm
        assert magnification([np.diag([(1.5e-3) ** 2 / 5.99, 1e-8, 1e-8])]) == 100.0
