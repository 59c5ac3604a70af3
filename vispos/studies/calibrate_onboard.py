"""``vispos calibrate onboard``: the per-frame edge noise and the edge detector's response of a robot's on-board
camera, measured on rendered frames of the scenario's landmarks with their ground truth (the sheet estimator's
frame level, :class:`uncertainty.sheet_errors.EdgeNoise`, and the correction and systematic offsets of its edge
detector, :class:`~uncertainty.sheet_errors.EdgeResponse`; ``docs/error-model.md``).

Procedure (:func:`calibrate_onboard`): ``poses`` poses in front of the landmarks, stratified over 1-5 m and
0-60 deg off the normal (:func:`vispos.studies.landmark_eval.sample_poses`); at each, ``frames`` renders, the
robot placed each time within :data:`PHASE_JITTER` (+-2 mm, +-0.1 deg) of the pose, so that the near-vertical
edges fall at new sub-pixel phases, and each render sensed :data:`SENSINGS` times (fresh noise and
illumination) and run through the landmark pipeline without any response correction. For every edge of the
inner and the outer frame found in both sensings of a render, the fitted line's offset from the true projected
edge at the edge's midpoint, along the estimator's edge normal (:func:`uncertainty.sheet.residuals`):

* the difference of the two sensings' offsets is the frame level, free of everything fixed in the render: with
  ``n`` points, ``Var(o_1 - o_2) = 2 sigma^2 / n`` defines the edges' effective point noise ``sigma``, fitted by
  maximum likelihood as ``log sigma = a_kind + p log(s_kind / strength) + log(wide_factor) [wide window]``
  (:func:`fit_edge_noise`: the kind inner or outer, ``s_kind`` its median gradient strength). It is larger than
  the line fit's residual RMS says where neighbouring scan lines share pixels, and grows with the centroid
  window;
* over the renders of a pose, the mean of the two offsets is the detector's bias there; for an edge that
  travelled a pixel or more across the renders, its variance less the frame level's share is the variance of
  the sampling-phase error, which stays put while the robot stands still (systematic at a pose). The
  near-horizontal edges barely move with the robot and do not sample it; the detector treats both directions
  alike, so the near-vertical edges' phase error stands for all.

* a second pass, with the detector as just calibrated (its edge noise and response), renders each pose
  :data:`RESENSE_RENDERS` more times and senses each render twice; each detection re-senses its own image
  (:mod:`vision.landmark.resense`), and the two sensings' pose difference against the sum of their re-sensed
  ``cov_frame`` gives the correction the detector applies to it,
  a variance factor against the band's width (:func:`fit_resense`: re-sensing lays the last pass's scan lines
  where they were, a new frame lays them where its earlier pass put them; and it takes the edges as
  independent, where the band's two edges share pixels).

* every sensed frame of the first pass also measures its frame band's edge spread (:func:`vision.landmark.
  sharpness.measure_spread`) and the wall's contrast beside the sheet (:func:`vision.landmark.backdrop.
  wall_contrast`); the spreads' median and largest value and the contrasts' range by the band's width
  (:func:`fit_spread`) are what the detector checks each frame's sharpness and wall against
  (:class:`uncertainty.sheet_errors.EdgeSpread`).

Against the band's width in the image (:func:`vision.landmark.detect.band_widths_px`), the biases give the
response's offsets, a least-squares linear spline at :data:`KNOTS_PX` (lightly smoothed where few poses fall);
its residual RMS at one pose over the travelled edges, less the frames' own scatter, is the response's
residual; the phase variances give the phase term, a constant plus an exponential decay with the band's width
(single-pose variance estimates of 8 frames are too noisy for a free spline). Output:
``<out>/<scenario>/onboard_<robot>.json`` (:class:`vision.landmark.noise.OnboardNoise`) with the per-pose rows.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np
from scipy.optimize import minimize, nnls

from sim.fix_models import known_landmarks
from sim.placement import footprint
from sim.scenario import Scenario
from sim.testbed import onboard_intrinsics
from uncertainty.onboard_camera import CameraMount
from uncertainty.sheet import SheetCamera, SheetEdges, project_sheet, residuals
from uncertainty.sheet_errors import EdgeNoise, EdgeResponse, EdgeSpread, ResenseCorrection, WallContrastRange
from vision.landmark.detect import DEFAULT_CONFIG, sheet_camera, sheet_edges
from vision.landmark.layout import DEFAULT_LAYOUT
from vision.landmark.noise import OnboardNoise
from vispos.files import check_seed
from vispos.progress import progress
from vispos.studies.campaign.runner import jitter_pose
from vispos.studies.landmark_eval import observe_onboard, onboard_detector, render_onboard, sample_poses

__all__ = [
    "DEFAULT_FRAMES",
    "DEFAULT_POSES",
    "KNOTS_PX",
    "PHASE_JITTER",
    "RESENSE_KNOTS_PX",
    "RESENSE_RENDERS",
    "SENSINGS",
    "calibrate_onboard",
    "fit_edge_noise",
    "fit_resense",
    "fit_response",
    "fit_spread",
]

DEFAULT_POSES = 48
DEFAULT_FRAMES = 8
DEFAULT_OUT = "out/calibration"


PHASE_JITTER = {"xy_m": 0.002, "theta_rad": math.radians(0.1)}
"""Each calibration frame places the robot uniformly within this of its pose (the heading's +-0.1 deg moves the
image by ~+-0.9 px)."""

SENSINGS = 2
"""Sensed frames per render: their differences measure the per-frame noise alone."""

KNOTS_PX = (1.5, 2.0, 2.5, 3.0, 3.5, 4.0, 5.0, 6.0, 8.0, 12.0)
"""Band widths (pixels) at which the response is tabulated."""

RESENSE_KNOTS_PX = (3.0,)
"""Band widths (pixels) at which the re-sensing correction is tabulated: one, a single factor. Two knots (2 and 4
px) predicted the calibration's own pairs better, held out by pose (negative log-likelihood 4-6 lower over 384
pairs), and yet made the 10 x 30 x 50 landmark campaign worse (frame level 72 % against 85 % with one factor:
near views made optimistic, docs/error-model.md); six bands from 1.5 to 6 px did not repeat between two draws
of the renders. A view's factor is the same in all its renders, so 48 poses are ~8 per band: one factor is what
they support."""

_RESENSE_SMOOTHING = 0.1
"""Weight, per render, of the squared second differences of the re-sensing correction's log factor."""

RESENSE_RENDERS = 8
"""Renders per calibration pose, each sensed twice, in the pass that measures the re-sensing correction."""

_JUMP_NEES = 50.0
"""A pose difference beyond this squared Mahalanobis distance is a jump (a line, a mode), not frame noise."""

_SMOOTHING = 1e-4
"""Weight of the response spline's second differences (per pose, pixels^2): keeps knots with few poses near
their neighbours, negligible where poses are many."""


def _edge_offsets(
    det: Any, truth: np.ndarray, X_L: np.ndarray, z_l: float, edges: SheetEdges, cam: SheetCamera
) -> list[dict[str, float]]:
    """Per sheet edge the detection found (image side k is sheet edge k; inner 0-3, outer 4-7): the fitted
    line's offset (pixels) from the true edge at its midpoint along the estimator's normal, the inliers' residual
    noise, their count and mean strength, whether the detector used its wide centroid window and the band's
    width in the image (module docstring)."""
    ends = project_sheet(truth[None], X_L, z_l, np.asarray(edges.endpoints).reshape(-1, 2), cam)[0].reshape(-1, 2, 2)
    band = det.diagnostics["sheet"]["band_px"]
    out = []
    for kind, base in (("inner", 0), ("outer", 4)):
        e = det.diagnostics["sheet"]["edges"][kind]
        if e is None:
            continue
        for k in range(4):
            a, b, c = e["lines"][k]
            n = int(e["n_inliers"][k])
            if n < 3 or not np.all(np.isfinite([a, b, c])):
                continue
            mid = ends[base + k].mean(axis=0)
            foot = mid - (a * mid[0] + b * mid[1] - c) * np.array([a, b])
            offset = float(residuals(truth, X_L, z_l, edges, cam, foot[None], [base + k])[0])
            out.append(
                {
                    "edge": base + k,
                    "offset_px": offset,
                    "n": n,
                    "band_px": float(band[k]),
                    "at_px": float(a * mid[0] + b * mid[1]),
                    "sigma_px": float(e["rms_px"][k] * np.sqrt(n / (n - 2.0))),
                    "strength": float(e["strength"][k]),
                    "wide": bool(DEFAULT_CONFIG.is_wide(e["window_px"][k])),
                    "phase": [float(v) for v in e["phase"][k]],
                }
            )
    return out


def _pose_edges(renders: list[list[list[dict[str, float]]]]) -> list[dict[str, float]]:
    """Per edge seen in both sensings of at least 3 of a pose's renders: the mean offset (bias), the phase
    variance estimate (the render means' variance less the frame level's share, may be negative), the variance
    of the bias estimate, how far the true edge travelled across the renders (pixels, along its normal), the
    sensings' offset differences (the frame level), the residual noise, strength, count and band width, and
    whether the detector used its wide centroid window in every sensing, and each render's sub-pixel phase of the
    edge [re, im] (:func:`vision.landmark.detect.edge_phases`, the sensings' mean)."""
    by_edge: dict[int, list[tuple[dict[str, float], dict[str, float]]]] = {}
    for render in renders:
        found = [{int(e["edge"]): e for e in sensing} for sensing in render]
        for k in set(found[0]).intersection(*found[1:]):
            by_edge.setdefault(k, []).append(tuple(f[k] for f in found))
    out = []
    for k, pairs in sorted(by_edge.items()):
        if len(pairs) < 3:
            continue
        es = [e for pair in pairs for e in pair]
        off = np.array([[e["offset_px"] for e in pair] for pair in pairs])  # (R, SENSINGS)
        means = off.mean(axis=1)
        frame_var = float(np.mean(off.var(axis=1, ddof=1)))  # one offset's variance from frame to frame
        var = float(means.var(ddof=1))
        at = [pair[0]["at_px"] for pair in pairs]
        out.append(
            {
                "edge": k,
                "frames": len(pairs),
                "bias_px": float(means.mean()),
                "phase_var_px2": var - frame_var / off.shape[1],
                "bias_var_px2": var / len(pairs),
                "travel_px": float(max(at) - min(at)),
                "diffs_px": (off[:, 0] - off[:, 1]).tolist(),
                "phases": [np.mean([e["phase"] for e in pair], axis=0).tolist() for pair in pairs],
                "frame_sigma_px": float(np.sqrt(frame_var * np.mean([e["n"] for e in es]))),
                "sigma_px": float(np.sqrt(np.mean([e["sigma_px"] ** 2 for e in es]))),
                "strength": float(np.mean([e["strength"] for e in es])),
                "wide": all(e["wide"] for e in es),
                "n": float(np.mean([e["n"] for e in es])),
                "band_px": float(np.mean([e["band_px"] for e in es])),
            }
        )
    return out


def _sensed_render(
    tb: Any, robot: str, sample: Any, detect: Callable[[np.ndarray], Any], rng: np.random.Generator
) -> tuple[np.ndarray, list[Any] | None]:
    """One render of ``sample``'s landmark with the robot placed within :data:`PHASE_JITTER` of its pose, sensed
    :data:`SENSINGS` times: (the robot's true pose, the detections of the landmark in every sensing, or None when
    a sensing did not detect it with a pose or read it upside down)."""
    truth = jitter_pose(sample.pose, rng, PHASE_JITTER["xy_m"], PHASE_JITTER["theta_rad"])
    tb.place(robot, truth)
    clean = render_onboard(tb, robot, sample.landmark)
    dets = []
    for _ in range(SENSINGS):
        obs = observe_onboard(tb, robot, sample.landmark, rng, clean=clean)
        det = next((d for d in detect(obs.image).detections if d.id == sample.landmark and d.pose is not None), None)
        dets.append(None if det is None or det.rotated else det)
    return truth, None if any(d is None for d in dets) else dets


def _pose_pair(dets: list[Any]) -> dict[str, Any] | None:
    """The two sensings' detections of one render as a row for :func:`fit_resense`: the pose difference, the sum
    of their re-sensed ``cov_frame`` and the median of the frame band's width over the four sides (pixels); None
    when a detection was not re-sensed."""
    if any(d.diagnostics["sheet"].get("noise_source") != "resensed" for d in dets):
        return None
    diff = np.asarray(dets[0].pose, dtype=float) - np.asarray(dets[1].pose, dtype=float)
    diff[2] = math.remainder(diff[2], 2.0 * math.pi)
    return {
        "diff": diff.tolist(),
        "cov_sum": (np.asarray(dets[0].cov_frame) + np.asarray(dets[1].cov_frame)).tolist(),
        "band_px": float(np.median(dets[0].diagnostics["sheet"]["band_px"])),
    }


def fit_resense(
    pairs: list[dict[str, Any]], knots: tuple[float, ...] = RESENSE_KNOTS_PX
) -> tuple[ResenseCorrection, dict[str, Any]]:
    """The correction of the re-sensed frame covariance (:class:`uncertainty.sheet_errors.ResenseCorrection`)
    from the renders' two sensings (:func:`_pose_pair` rows): maximum likelihood of ``d ~ N(0, f(w) (C_1 +
    C_2))``, ``d`` the pose difference, ``C_i`` the sensings' re-sensed ``cov_frame``, ``w`` the band's median
    width, ``log f`` a linear spline at ``knots`` with second differences penalised (:data:`_RESENSE_SMOOTHING`);
    pairs beyond a squared Mahalanobis distance of 50 of the first fit (a line that jumped, a mode that
    flipped) dropped and the fit repeated. Returns it and what the fit saw (counts, and the mean NEES of the
    differences by band before the correction, 3 if re-sensing were right)."""
    if len(pairs) < 8:
        raise ValueError(f"too few renders re-sensed in both sensings to calibrate the correction ({len(pairs)})")
    d = np.array([p["diff"] for p in pairs])
    C = np.array([p["cov_sum"] for p in pairs])
    q = np.einsum("ni,nij,nj->n", d, np.linalg.inv(C), d)  # chi-square(3) times f(w) when the correction is f
    w = np.array([p["band_px"] for p in pairs])
    basis, D = _hat_basis(w, knots)
    keep = q <= _JUMP_NEES

    def nll(beta: np.ndarray) -> tuple[float, np.ndarray]:
        log_f = basis[keep] @ beta
        r = q[keep] * np.exp(-log_f)
        pen = _RESENSE_SMOOTHING * keep.sum()
        value = 0.5 * float(np.sum(3.0 * log_f + r)) + pen * float(np.sum((D @ beta) ** 2))
        return value, 0.5 * basis[keep].T @ (3.0 - r) + 2.0 * pen * D.T @ (D @ beta)

    beta = np.zeros(basis.shape[1])
    for _ in range(2):
        beta = minimize(nll, beta, jac=True, method="BFGS").x
        keep = q <= _JUMP_NEES * np.exp(basis @ beta)
    bands = [(lo, hi) for lo, hi in zip((0.0, *knots), (*knots, math.inf), strict=True)]
    seen = {
        f"{lo:g}-{hi:g}": {"renders": int(m.sum()), "mean_nees": float(q[m].mean())}
        for lo, hi in bands
        if (m := keep & (w >= lo) & (w < hi)).sum() > 0
    }
    fit = {"renders": int(q.size), "dropped": int((~keep).sum()), "by_band_px": seen}
    return ResenseCorrection(tuple(float(x) for x in knots), tuple(float(x) for x in np.exp(beta))), fit


def fit_edge_noise(
    edges: list[dict[str, Any]],
    *,
    wide_clear_px: float,
    outer_min_margin_px: float = EdgeNoise.outer_min_margin_px,
    max_sigmas: float = 5.0,
) -> tuple[EdgeNoise, dict[str, Any]]:
    """The effective edge-point noise from the sensing pairs' offset differences (:func:`_pose_edges` rows, each
    with ``edge``, ``diffs_px``, ``n``, ``strength``, ``wide`` and the renders' ``phases``): maximum likelihood of
    ``d ~ N(0, 2 sigma^2 / n)`` with ``log sigma`` linear in the edge's kind, ``log(s_kind / strength)``, the wide
    window and the real and imaginary parts of its sub-pixel phase (module docstring, :class:`EdgeNoise`);
    differences beyond ``max_sigmas`` of the first fit (a line that jumped) are dropped and the fit repeated.
    Returns the :class:`EdgeNoise` and what the fit saw (counts, dropped, the exponent's, the phase terms' and the
    wide factor's standard errors)."""
    outer = np.array([e["edge"] >= 4 for e in edges])
    ref = {
        kind: float(np.median([e["strength"] for e, o in zip(edges, outer, strict=True) if o == kind]))
        for kind in (False, True)
    }
    rep = np.array([len(e["diffs_px"]) for e in edges])
    d = np.concatenate([e["diffs_px"] for e in edges])
    n = np.repeat([e["n"] for e in edges], rep)
    o = np.repeat(outer, rep)
    log_s = np.repeat([math.log(ref[bool(k)] / e["strength"]) for e, k in zip(edges, outer, strict=True)], rep)
    wide = np.repeat([float(e["wide"]) for e in edges], rep)
    phase = np.concatenate([np.reshape(e["phases"], (-1, 2)) for e in edges])
    X = np.column_stack([~o, o, log_s, phase, wide]).astype(float)
    if not wide.any():  # no wide window seen: its factor is not identified
        X = X[:, :5]
    keep = np.ones(d.size, dtype=bool)

    def nll(beta: np.ndarray) -> tuple[float, np.ndarray]:
        log_v = math.log(2.0) + 2.0 * (X[keep] @ beta) - np.log(n[keep])
        r = d[keep] ** 2 * np.exp(-log_v)
        return 0.5 * float(np.sum(log_v + r)), X[keep].T @ (1.0 - r)

    beta = np.zeros(X.shape[1])
    for _ in range(2):
        beta[:2] = 0.5 * np.log(np.mean(d[keep] ** 2 * n[keep]) / 2.0)
        res = minimize(nll, beta, jac=True, method="BFGS")
        beta = res.x
        sigma_d = np.sqrt(2.0 / n) * np.exp(X @ beta)
        keep = np.abs(d) <= max_sigmas * sigma_d
    se = np.sqrt(np.clip(np.diag(res.hess_inv), 0.0, None)) if res.hess_inv is not None else np.full(beta.size, np.nan)
    wide_factor = float(math.exp(beta[5])) if X.shape[1] == 6 else 1.0
    noise = EdgeNoise(
        float(math.exp(beta[0])),
        float(math.exp(beta[1])),
        ref[False],
        ref[True],
        outer_min_margin_px,
        float(beta[2]),
        wide_factor,
        wide_clear_px,
        float(beta[3]),
        float(beta[4]),
    )
    fit = {
        "differences": int(d.size),
        "dropped": int((~keep).sum()),
        "wide_edges": int(sum(e["wide"] for e in edges)),
        "strength_exponent_se": float(se[2]),
        "phase_se": [float(se[3]), float(se[4])],
        "log_wide_factor_se": float(se[5]) if X.shape[1] == 6 else None,
    }
    return noise, fit


def _hat_basis(band_px: np.ndarray, knots: tuple[float, ...]) -> tuple[np.ndarray, np.ndarray]:
    """A linear spline's design at ``knots``: the hat functions at the band widths ``band_px`` (clamped to the
    knots' range), (N, K), and the second-difference operator of its knot values, (K - 2, K)."""
    k = np.asarray(knots, dtype=float)
    x = np.clip(np.asarray(band_px, dtype=float), k[0], k[-1])
    basis = np.column_stack([np.interp(x, k, np.eye(len(k))[j]) for j in range(len(k))])
    return basis, np.diff(np.eye(len(k)), 2, axis=0)


def _spline(band_px: np.ndarray, y: np.ndarray, knots: tuple[float, ...]) -> tuple[np.ndarray, np.ndarray]:
    """Least-squares linear spline of ``y`` against ``band_px`` at ``knots``, smoothed (:data:`_SMOOTHING`):
    (values at the knots, the data's residuals)."""
    basis, D = _hat_basis(band_px, knots)
    D = D * np.sqrt(_SMOOTHING * basis.shape[0])
    values = np.linalg.lstsq(np.vstack([basis, D]), np.concatenate([y, np.zeros(D.shape[0])]), rcond=None)[0]
    return values, y - basis @ values


def fit_response(
    band_px: np.ndarray,
    bias_px: np.ndarray,
    bias_var_px2: np.ndarray,
    phase_var_px2: np.ndarray,
    moved: np.ndarray,
    knots: tuple[float, ...] = KNOTS_PX,
) -> tuple[np.ndarray, np.ndarray, float]:
    """From per-pose edges at band widths ``band_px``: the response's offsets at ``knots`` (a spline of the
    biases ``bias_px``), the phase error's standard deviations there (a fit of the variance estimates
    ``phase_var_px2`` of the edges that ``moved`` across a pixel or more over the frames, floored at 0) and the
    RMS (pixels) of what the offsets leave out at one pose besides the phase: over the moved edges, whose biases
    average the phase out, less the biases' own sampling variance ``bias_var_px2`` (module docstring)."""
    moved = np.asarray(moved, dtype=bool)
    if moved.sum() < 4:
        raise ValueError(f"too few edges moved across a pixel over their pose's frames ({int(moved.sum())})")
    offsets, left = _spline(band_px, np.asarray(bias_px, dtype=float), knots)
    left, bias_var = left[moved], np.asarray(bias_var_px2, dtype=float)[moved]
    residual = float(np.sqrt(max(np.mean(left * left) - np.mean(bias_var), 0.0)))
    phase = np.sqrt(_decay(np.asarray(band_px)[moved], np.asarray(phase_var_px2)[moved], knots))
    return offsets, phase, residual


def _decay(band_px: np.ndarray, var: np.ndarray, knots: tuple[float, ...]) -> np.ndarray:
    """The phase error's variance at ``knots``: ``v0 + v1 exp(-(w - w_0) / l)`` (v0, v1 >= 0, least
    squares weighted by the model's inverse, ``l`` the best on a grid, ``w_0`` the first knot) fitted to
    single-pose estimates ``var`` (noisy, some negative) at band widths ``band_px``: the phase dependence fades
    as the band's two edges part."""
    w = np.asarray(band_px, dtype=float) - knots[0]
    y = np.asarray(var, dtype=float)
    weight = np.ones_like(y)
    for _ in range(4):  # a variance estimate's scatter grows with the variance: reweight by it
        best = None
        for scale in np.geomspace(0.2, 5.0, 25):
            A = np.column_stack([np.ones_like(w), np.exp(-w / scale)])
            v, rnorm = nnls(A * weight[:, None], y * weight)
            if best is None or rnorm < best[0]:
                best = (rnorm, v, scale)
        _, (v0, v1), scale = best
        model = v0 + v1 * np.exp(-w / scale)
        weight = 1.0 / np.maximum(model, 1e-3 * max(float(model.max()), 1e-12))
    return v0 + v1 * np.exp(-(np.asarray(knots) - knots[0]) / scale)


CONTRAST_FRAMES_PER_WIDTH = 80
"""Calibration frames per band-width class of the wall contrast range (:func:`fit_spread`): its percentiles rest on
the two frames at each end of 80."""

CONTRAST_WIDTH_CLASSES = 6
"""The most band-width classes of the wall contrast range."""


def fit_spread(
    spreads: list[float], contrasts: list[float] | None = None, band_px: list[float] | None = None
) -> EdgeSpread:
    """The calibration frames' edge spread (:class:`uncertainty.sheet_errors.EdgeSpread`) from each sensed frame's
    measured spread (pixels, :func:`vision.landmark.sharpness.measure_spread`; the not finite left out): their
    median and largest value; and from the frames' wall ``contrasts`` (:func:`vision.landmark.backdrop.
    wall_contrast`; None, or none finite: not measured) and their bands' widths in the image ``band_px`` (the
    median over a frame's four sides), the contrasts' median and their range by band width
    (:class:`uncertainty.sheet_errors.WallContrastRange`): the frames sorted by width in classes of equal count
    (:data:`CONTRAST_FRAMES_PER_WIDTH` each, at most :data:`CONTRAST_WIDTH_CLASSES`), each class's 2.5 and 97.5
    percentiles at its median width, never narrower than those over all frames (a class holds the frames of a few
    poses, whose contrasts are alike: alone, the classes of wide bands were narrower than the wall's own variation
    over the room, and the lab's frames at 2.8 m were corrected)."""
    v = np.asarray(spreads, dtype=float)
    v = v[np.isfinite(v)]
    if v.size == 0:
        raise ValueError("no calibration frame's edge spread was measured")
    c = np.asarray([] if contrasts is None else contrasts, dtype=float)
    w = np.asarray([] if band_px is None else band_px, dtype=float)
    if w.shape != c.shape:
        raise ValueError(f"one band width per wall contrast, got {w.size} and {c.size}")
    keep = np.isfinite(c) & np.isfinite(w) & (w > 0)
    c, w = c[keep], w[keep]
    if c.size == 0:
        return EdgeSpread(float(np.median(v)), float(v.max()), int(v.size))
    order = np.argsort(w, kind="stable")
    classes = np.array_split(order, min(max(c.size // CONTRAST_FRAMES_PER_WIDTH, 1), CONTRAST_WIDTH_CLASSES))
    knots = np.array([np.median(w[k]) for k in classes])
    whole = np.percentile(c, [2.5, 97.5])
    lo = np.minimum([np.percentile(c[k], 2.5) for k in classes], whole[0])
    hi = np.maximum([np.percentile(c[k], 97.5) for k in classes], whole[1])
    if np.any(np.diff(knots) <= 0):  # classes of one width (a calibration at one distance): one range
        knots, lo, hi = knots[:1], whole[:1], whole[1:]
    spread_range = WallContrastRange(tuple(knots.tolist()), tuple(lo.tolist()), tuple(hi.tolist()))
    return EdgeSpread(float(np.median(v)), float(v.max()), int(v.size), float(np.median(c)), spread_range)


def calibrate_onboard(
    scenario: Scenario,
    robot: str | None = None,
    *,
    poses: int = DEFAULT_POSES,
    frames: int = DEFAULT_FRAMES,
    seed: int = 0,
) -> OnboardNoise:
    """The on-board calibration of ``robot`` (default: the scenario's first) (module docstring)."""
    from sim.testbed import Testbed

    if poses < 3 or frames < 3:
        raise ValueError(f"--poses and --frames must be >= 3, got {poses} and {frames}")
    spec = scenario.robot(robot)
    rng = np.random.default_rng(np.random.SeedSequence(check_seed(seed)))
    others = [footprint(r, np.asarray(r.start)) for r in scenario.robots if r.name != spec.name]
    samples = sample_poses(scenario, spec, poses, rng, others=others, strata=4, angle_strata=3)
    detect = onboard_detector(scenario, spec.name, shipped=False)
    cam = sheet_camera(onboard_intrinsics(scenario, spec.name), CameraMount.of(spec.camera))
    edges = sheet_edges(DEFAULT_LAYOUT, DEFAULT_CONFIG.scan_t_range)
    known = known_landmarks(scenario)
    rows = []
    spreads: list[float] = []
    contrasts: list[float] = []
    band_px: list[float] = []
    with Testbed(scenario) as tb:
        for s in progress(samples, total=len(samples), desc="calibrate onboard", unit="pose"):
            X_L, z_l = np.asarray(known[s.landmark][:3]), float(known[s.landmark][3])
            renders = []
            for _ in range(frames):
                truth, dets = _sensed_render(tb, spec.name, s, detect, rng)
                if dets is not None:
                    renders.append([_edge_offsets(det, truth, X_L, z_l, edges, cam) for det in dets])
                    spreads.extend(float(det.diagnostics["sharpness"]["spread_px"]) for det in dets)
                    contrasts.extend(float(det.diagnostics["sharpness"]["wall_contrast"]) for det in dets)
                    band_px.extend(float(np.median(det.diagnostics["sheet"]["band_px"])) for det in dets)
            rows.append(
                {
                    "landmark": s.landmark,
                    "distance_m": s.distance_m,
                    "angle_deg": s.angle_deg,
                    "frames": len(renders),
                    "edges": _pose_edges(renders),
                }
            )
    groups = {
        kind: [e for r in rows for e in r["edges"] if (e["edge"] >= 4) == (kind == "outer")]
        for kind in ("inner", "outer")
    }
    if min(len(g) for g in groups.values()) < 8:
        raise ValueError(
            f"too few edges seen in 3 or more frames of a pose to calibrate (inner "
            f"{len(groups['inner'])}, outer {len(groups['outer'])})"
        )

    def med(g: list[dict[str, float]], key: str) -> float:
        return float(np.median([e[key] for e in g]))

    keys = ("band_px", "bias_px", "bias_var_px2", "phase_var_px2")
    fits = {
        kind: fit_response(
            *(np.array([e[key] for e in g]) for key in keys), np.array([e["travel_px"] >= 1.0 for e in g])
        )
        for kind, g in groups.items()
    }
    inner, outer = groups["inner"], groups["outer"]
    noise, noise_fit = fit_edge_noise(inner + outer, wide_clear_px=DEFAULT_CONFIG.wide_clear_px)

    def knots(values: np.ndarray) -> tuple[float, ...]:
        return tuple(float(v) for v in values)

    response = EdgeResponse(
        KNOTS_PX,
        knots(fits["inner"][0]),
        knots(fits["outer"][0]),
        knots(fits["inner"][1]),
        knots(fits["outer"][1]),
        fits["inner"][2],
        fits["outer"][2],
    )
    # second pass: the two sensings' pose differences with the detector as calibrated, against its re-sensing
    calibrated = onboard_detector(scenario, spec.name, noise=noise, response=response, shipped=False)
    pair_rng = np.random.default_rng(np.random.SeedSequence(check_seed(seed), spawn_key=(1,)))
    pairs = []
    with Testbed(scenario) as tb:
        for s in progress(samples, total=len(samples), desc="calibrate onboard: re-sensing", unit="pose"):
            for _ in range(RESENSE_RENDERS):
                _, dets = _sensed_render(tb, spec.name, s, calibrated, pair_rng)
                pair = None if dets is None else _pose_pair(dets)
                if pair is not None:
                    pairs.append(pair)
    resense, resense_fit = fit_resense(pairs)
    spread = fit_spread(spreads, contrasts, band_px)
    meta = {
        "poses": poses,
        "frames": frames,
        "seed": seed,
        "jitter": PHASE_JITTER,
        "edges_inner": len(inner),
        "edges_outer": len(outer),
        "bias_rms_px": {k: float(np.sqrt(np.mean([e["bias_px"] ** 2 for e in g]))) for k, g in groups.items()},
        "noise_fit": noise_fit,
        "resense_fit": resense_fit,
        "resense_pairs": pairs,
        "spread_quartiles_px": [float(np.percentile(spreads, q)) for q in (25, 50, 75)],
        "residual_sigma_px": {k: med(g, "sigma_px") for k, g in groups.items()},
        "frame_sigma_quartiles_px": {
            k: [float(np.percentile([e["frame_sigma_px"] for e in g], q)) for q in (25, 75)] for k, g in groups.items()
        },
        "rows": rows,
    }
    return OnboardNoise(scenario.name, spec.name, noise, meta, response, resense, spread)
