"""Does the first-order frame covariance hold, or does the estimator's nonlinearity matter? First order against
the unscented transform against the Monte Carlo scatter of a campaign (``docs/error-model.md``).

For every group (pose) of the first installation of a campaign, the per-frame measurement noise is pushed through
the EXACT estimator by the unscented transform (:func:`uncertainty.unscented.unscented_transform`) and compared
with the first-order ``C_frame`` the model predicts at the true pose and with the sample covariance of the
group's fixes about their mean (the real pipeline on rendered frames):

* overhead: the 8 raw LED pixel coordinates, each LED with its radial / tangential frame noise
  (:class:`uncertainty.overhead_errors.FrameNoise`, the used LEDs' radial errors correlated), through the
  spherical transformation and eq. 3-8, 23 of the installation's calibration
  (:func:`uncertainty.overhead.chain_estimate`);
* landmark: the perpendicular offsets of each edge's two endpoints (16 numbers) with the covariance a
  least-squares line through the scan lines' points of noise sigma_k has, applied to the exact edge points of
  the true pose, through the sheet fit (:func:`uncertainty.sheet.estimate_pose`, pitch estimated as the
  pipeline does).

A group where the unscented transform and first order differ by more than :data:`TOLERANCE` in the 95 % area or
in sigma_theta is flagged, with which of the two is nearer the Monte Carlo (in log ratio).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray

from sim.fix_models import LandmarkFixModel
from sim.scenario import load_scenario
from uncertainty.ellipse import area95
from uncertainty.overhead import chain_estimate, diagonal_alphas, led_pixels
from uncertainty.overhead_errors import correct_with, frame_cov, radial_sd
from uncertainty.sheet import edge_fractions, estimate_pose, project_sheet
from uncertainty.sheet_errors import EdgeNoise
from uncertainty.unscented import unscented_transform
from vision.overhead.calibration import OverheadCalibration
from vispos.studies.campaign.levels import groups
from vispos.studies.campaign.record import TrialRecord

__all__ = ["TOLERANCE", "linearisation"]

TOLERANCE = 0.10
_F = NDArray[np.float64]
_CM2 = 1e4


def _overhead_chain(
    calib: OverheadCalibration, pose: _F, leds: Any, visible: NDArray[np.bool_]
) -> tuple[Any, _F, _F] | None:
    """(f, mean, cov) of the overhead estimate as a function of the 8 raw LED pixel coordinates."""
    fast = calib.fast
    L = np.asarray(leds.positions(), dtype=float)
    raw, usable, valid, _ = led_pixels(fast, pose[None], L, visible[None])
    if not valid[0]:
        return None
    CD = frame_cov(calib, calib.frame_noise, raw)
    cu, cv = calib.center
    d = raw[0] - np.array([cu, cv])
    r = np.hypot(d[:, 0], d[:, 1])
    p_r, p_t = calib.frame_noise.raw_variances(r)
    # the LEDs' shared radial error between the used LEDs (off the diagonal blocks), then each LED's own
    sd = radial_sd(calib.center, calib.frame_noise, raw, usable)[0].ravel()
    cov = calib.frame_noise.radial_correlation * np.outer(sd, sd)
    for i in range(4):
        n = d[i] / max(r[i], 1e-9)
        R = np.column_stack([n, [-n[1], n[0]]])
        cov[2 * i : 2 * i + 2, 2 * i : 2 * i + 2] = R @ np.diag([max(p_r[i], 1e-8), max(p_t[i], 1e-8)]) @ R.T
    s = fast.scale(float(leds.height))
    alphas = diagonal_alphas(L)

    def f(x: _F) -> _F:
        uv = x.reshape(-1, 4, 2)
        n = uv.shape[0]
        m, _, _, _ = chain_estimate(
            correct_with(uv, calib.center, calib.theta_coeffs, calib.yaw, calib.tilt),
            np.broadcast_to(CD, (n, 4, 2, 2)),
            np.broadcast_to(usable, (n, 4)),
            np.broadcast_to(valid, (n,)),
            s,
            calib.center,
            alphas,
            calib.position,
            float(calib.yaw),
        )
        return m

    return f, raw[0].ravel(), cov


def _landmark_chain(model: LandmarkFixModel, pose: _F) -> tuple[Any, _F, _F] | None:
    """(f, mean, cov) of the sheet fit as a function of the 16 endpoint perpendicular offsets."""
    pred = model(pose[None])
    if not pred.valid[0]:
        return None
    edges, cam = model.edges, model.camera
    X_L, z_l = model.landmark.pose, model.landmark.position[2]
    ends = project_sheet(pose[None], X_L, z_l, np.asarray(edges.endpoints).reshape(-1, 2), cam)[0].reshape(-1, 2, 2)
    length = np.linalg.norm(ends[:, 1] - ends[:, 0], axis=1)
    use = np.ones(len(edges), dtype=bool)
    use[4:] = bool(pred.outer[0])
    noise: EdgeNoise = model.noise
    sigma = np.where(np.arange(len(edges)) < 4, noise.inner_px, noise.outer_px)
    n_lines, _, _, _ = edge_fractions(length, edges.t_range, 1.5, 6, 48)
    t0, t1 = edges.t_range
    base, normal, frac, lab = [], [], [], []
    blocks = []
    for k in np.flatnonzero(use):
        m = int(n_lines[k])
        t = t0 + (t1 - t0) * (np.arange(m) + 0.5) / m
        a, b = ends[k]
        dvec = b - a
        base.append(a + t[:, None] * dvec)
        normal.append(np.repeat((np.array([-dvec[1], dvec[0]]) / np.linalg.norm(dvec))[None], m, axis=0))
        frac.append(t)
        lab.append(np.full(m, k))
        A = np.column_stack([1.0 - t, t])
        blocks.append(sigma[k] ** 2 * np.linalg.inv(A.T @ A))
    base_p, nrm, tt, labels = np.concatenate(base), np.concatenate(normal), np.concatenate(frac), np.concatenate(lab)
    edge_index = {int(k): j for j, k in enumerate(np.flatnonzero(use))}
    cov = np.zeros((2 * len(blocks), 2 * len(blocks)))
    for j, B in enumerate(blocks):
        cov[2 * j : 2 * j + 2, 2 * j : 2 * j + 2] = B
    sig = np.where(use, sigma, 1e6)

    j = np.array([edge_index[int(k)] for k in labels])

    def f(x: _F) -> _F:
        out = []
        for xi in np.atleast_2d(x):
            off = (1.0 - tt) * xi[2 * j] + tt * xi[2 * j + 1]
            pts = base_p + off[:, None] * nrm
            out.append(
                estimate_pose(pts, labels, sig, [pose], X_L, z_l, edges, cam, pitch_sigma=math.radians(1.0)).pose
            )
        return np.asarray(out)

    return f, np.zeros(2 * len(blocks)), cov


def _compare(fo: _F, ut: _F, mc: _F | None) -> dict[str, Any]:
    a_fo, a_ut = float(area95(fo)) * _CM2, float(area95(ut)) * _CM2
    st_fo, st_ut = math.sqrt(fo[2, 2]), math.sqrt(ut[2, 2])
    row: dict[str, Any] = {
        "area95_first_order_cm2": a_fo,
        "area95_ut_cm2": a_ut,
        "sigma_theta_first_order_rad": st_fo,
        "sigma_theta_ut_rad": st_ut,
        "ut_over_first_order_area": a_ut / a_fo,
        "ut_over_first_order_sigma_theta": st_ut / st_fo,
    }
    row["disagree"] = bool(abs(a_ut / a_fo - 1) > TOLERANCE or abs(st_ut / st_fo - 1) > TOLERANCE)
    if mc is not None:
        a_mc, st_mc = float(area95(mc)) * _CM2, math.sqrt(mc[2, 2])
        row.update(
            {
                "area95_mc_cm2": a_mc,
                "sigma_theta_mc_rad": st_mc,
                "mc_over_first_order_area": a_mc / a_fo,
                "mc_over_first_order_sigma_theta": st_mc / st_fo,
            }
        )
        d_fo = abs(math.log(a_mc / a_fo)) + abs(math.log(st_mc / st_fo))
        d_ut = abs(math.log(a_mc / a_ut)) + abs(math.log(st_mc / st_ut))
        row["nearer_mc"] = "first order" if d_fo <= d_ut else "unscented"
    return row


def linearisation(
    records: Sequence[TrialRecord], manifest: Mapping[str, Any], setup: Mapping[str, Mapping[str, Any]]
) -> dict[str, Any]:
    """The check of the module docstring on the first installation's groups; ``setup`` are that installation's
    setup results (the overhead calibrations)."""
    scenario = load_scenario(manifest["scenario"])
    robot = scenario.robot()
    first = min(r.installation for r in records) if records else 0
    meta = {int(p["pose"]): p for p in manifest["poses"]}
    rows = []
    for (k, p), ix in groups(records).items():
        if k != first:
            continue
        entry = meta[p]
        pose = np.asarray(entry["nominal"], dtype=float)
        if manifest["sensor"] == "overhead":
            calib = OverheadCalibration.from_dict(dict(setup[str(entry["aid"])]))
            true = records[ix[0]].true_points or (None,) * 4
            chain = _overhead_chain(calib, pose, robot.leds, np.array([t is not None for t in true]))
        else:
            chain = _landmark_chain(LandmarkFixModel.of(scenario, int(entry["aid"]), robot.name), pose)
        row: dict[str, Any] = {
            "installation": k,
            "pose": p,
            "aid": entry["aid"],
            "where": entry.get("distance_m", entry.get("off_axis_deg")),
            "valid": chain is not None,
        }
        pf = [records[i].pred_frame for i in ix if records[i].pred_frame is not None]
        if chain is None or not pf:
            row["valid"] = False
            rows.append(row)
            continue
        f, mean, cov = chain
        ut = unscented_transform(f, mean, cov).cov
        e = np.array(
            [
                records[i].error
                for i in ix
                if records[i].detected
                and records[i].error is not None
                and not (records[i].wrong_id or records[i].heading_flip)
            ],
            dtype=float,
        )
        mc = np.cov(e, rowvar=False) if len(e) >= 5 else None
        row.update(_compare(np.mean(pf, axis=0), ut, mc))
        rows.append(row)
    valid = [r for r in rows if r["valid"]]
    disagree = [r for r in valid if r["disagree"]]
    return {
        "tolerance": TOLERANCE,
        "installation": first,
        "n_groups": len(valid),
        "n_disagree": len(disagree),
        "nearer_mc_where_they_disagree": {
            w: sum(r.get("nearer_mc") == w for r in disagree) for w in ("first order", "unscented")
        },
        "groups": rows,
    }
