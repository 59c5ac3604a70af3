"""``vispos calibrate onboard``: the per-frame edge noise and the edge detector's response of a robot's on-board
camera, measured on rendered frames of the scenario's landmarks with their ground truth (the sheet estimator's
frame level, :class:`uncertainty.sheet_errors.EdgeNoise`, and the correction and systematic offsets of its edge
detector, :class:`~uncertainty.sheet_errors.EdgeResponse`; ``docs/error-model.md``).

Procedure (:func:`calibrate_onboard`): ``poses`` poses in front of the landmarks, stratified over 1-5 m and
0-60 deg off the normal (:func:`experiments.landmark_eval.sample_poses`); at each, ``frames`` sensed frames
(fresh noise and illumination), the robot placed each time within :data:`PHASE_JITTER` (+-2 mm, +-0.1 deg) of
the pose, so that the near-vertical edges fall at new sub-pixel phases, and run through the landmark pipeline
without any response correction. For every edge of the inner and the outer frame found:

* the edge points' noise ``sigma`` from the line fit's inlier residuals (``rms^2 n / (n - 2)``), and its
  gradient strength: the frame level;
* the fitted line's offset from the true projected edge at the edge's midpoint, along the estimator's edge
  normal (:func:`uncertainty.sheet.residuals`). Over the frames of a pose its mean is the detector's bias
  there; for an edge that travelled a pixel or more across the frames, its variance less ``sigma^2 / n`` (the
  points' own noise) is the variance of the sampling-phase error, which stays put while the robot stands still
  (systematic at a pose). The near-horizontal edges barely move with the robot and do not sample it; the
  detector treats both directions alike, so the near-vertical edges' phase error stands for all.

Against the band's width in the image (:func:`vision.landmark.detect.band_widths_px`), the biases give the
response's offsets, a least-squares linear spline at :data:`KNOTS_PX` (lightly smoothed where few poses fall);
its residual RMS at one pose over the travelled edges, less the frames' own scatter, is the response's
residual; the phase variances give the phase term, a constant plus an exponential decay with the band's width
(single-pose variance estimates of 8 frames are too noisy for a free spline). Output:
``<out>/<scenario>/onboard_<robot>.json`` (:class:`vision.landmark.noise.OnboardNoise`) with the per-pose rows.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from typing import Any

import numpy as np
from scipy.optimize import nnls

from experiments.campaign.runner import jitter_pose
from experiments.landmark_eval import observe_onboard, onboard_detector, sample_poses
from experiments.placement import footprint
from experiments.progress import progress
from experiments.render_cmd import check_seed
from sim.fix_models import known_landmarks
from sim.scenario import Scenario, load_scenario
from sim.testbed import onboard_intrinsics
from uncertainty.landmark import CameraMount
from uncertainty.sheet import SheetCamera, SheetEdges, project_sheet, residuals
from uncertainty.sheet_errors import EdgeNoise, EdgeResponse
from vision.landmark.detect import DEFAULT_CONFIG, sheet_camera, sheet_edges
from vision.landmark.layout import DEFAULT_LAYOUT
from vision.landmark.noise import OnboardNoise, onboard_noise_path

__all__ = ["DEFAULT_FRAMES", "DEFAULT_POSES", "KNOTS_PX", "PHASE_JITTER", "add_parser", "calibrate_onboard",
           "fit_response", "onboard_command"]

DEFAULT_POSES = 48
DEFAULT_FRAMES = 8
DEFAULT_OUT = "out/calibration"


PHASE_JITTER = {"xy_m": 0.002, "theta_rad": math.radians(0.1)}
"""Each calibration frame places the robot uniformly within this of its pose (the heading's +-0.1 deg moves the
image by ~+-0.9 px)."""

KNOTS_PX = (1.5, 2.0, 2.5, 3.0, 3.5, 4.0, 5.0, 6.0, 8.0, 12.0)
"""Band widths (pixels) at which the response is tabulated."""

_SMOOTHING = 1e-4
"""Weight of the response spline's second differences (per pose, pixels^2): keeps knots with few poses near
their neighbours, negligible where poses are many."""


def _edge_offsets(det: Any, truth: np.ndarray, X_L: np.ndarray, z_l: float, edges: SheetEdges,
                  cam: SheetCamera) -> list[dict[str, float]]:
    """Per sheet edge the detection found (image side k is sheet edge k; inner 0-3, outer 4-7): the fitted
    line's offset (pixels) from the true edge at its midpoint along the estimator's normal, the inliers' noise
    estimate, their count and mean strength, and the band's width in the image (module docstring)."""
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
            out.append({"edge": base + k, "offset_px": offset, "n": n, "band_px": float(band[k]),
                        "at_px": float(a * mid[0] + b * mid[1]),
                        "sigma_px": float(e["rms_px"][k] * np.sqrt(n / (n - 2.0))),
                        "strength": float(e["strength"][k])})
    return out


def _pose_edges(frames: list[list[dict[str, float]]]) -> list[dict[str, float]]:
    """Per edge seen in at least 3 of a pose's frames: the mean offset (bias), the phase variance estimate (the
    offset's variance over the frames less the points' sigma^2 / n, may be negative), the variance of the bias
    estimate, how far the true edge travelled across the frames (pixels, along its normal), the mean noise,
    strength, count and band width."""
    by_edge: dict[int, list[dict[str, float]]] = {}
    for frame in frames:
        for e in frame:
            by_edge.setdefault(int(e["edge"]), []).append(e)
    out = []
    for k, es in sorted(by_edge.items()):
        if len(es) < 3:
            continue
        off = np.array([e["offset_px"] for e in es])
        point_var = float(np.mean([e["sigma_px"] ** 2 / e["n"] for e in es]))
        var = float(off.var(ddof=1))
        at = [e["at_px"] for e in es]
        out.append({"edge": k, "frames": len(es), "bias_px": float(off.mean()), "phase_var_px2": var - point_var,
                    "bias_var_px2": var / len(es), "travel_px": float(max(at) - min(at)),
                    "sigma_px": float(np.sqrt(np.mean([e["sigma_px"] ** 2 for e in es]))),
                    "strength": float(np.mean([e["strength"] for e in es])),
                    "n": float(np.mean([e["n"] for e in es])), "band_px": float(np.mean([e["band_px"] for e in es]))})
    return out


def _spline(band_px: np.ndarray, y: np.ndarray, knots: tuple[float, ...]) -> tuple[np.ndarray, np.ndarray]:
    """Least-squares linear spline of ``y`` against ``band_px`` at ``knots``, smoothed (:data:`_SMOOTHING`):
    (values at the knots, the data's residuals)."""
    x = np.clip(np.asarray(band_px, dtype=float), knots[0], knots[-1])
    k = np.asarray(knots, dtype=float)
    basis = np.column_stack([np.interp(x, k, np.eye(len(k))[j]) for j in range(len(k))])   # hat functions
    D = np.diff(np.eye(len(k)), 2, axis=0) * np.sqrt(_SMOOTHING * len(x))
    values = np.linalg.lstsq(np.vstack([basis, D]), np.concatenate([y, np.zeros(D.shape[0])]), rcond=None)[0]
    return values, y - basis @ values


def fit_response(band_px: np.ndarray, bias_px: np.ndarray, bias_var_px2: np.ndarray, phase_var_px2: np.ndarray,
                 moved: np.ndarray, knots: tuple[float, ...] = KNOTS_PX) -> tuple[np.ndarray, np.ndarray, float]:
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
    for _ in range(4):                  # a variance estimate's scatter grows with the variance: reweight by it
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


def calibrate_onboard(scenario: Scenario, robot: str | None = None, *, poses: int = DEFAULT_POSES,
                      frames: int = DEFAULT_FRAMES, seed: int = 0) -> OnboardNoise:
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
    with Testbed(scenario) as tb:
        for s in progress(samples, total=len(samples), desc="calibrate onboard", unit="pose"):
            X_L, z_l = np.asarray(known[s.landmark][:3]), float(known[s.landmark][3])
            seen = []
            for _ in range(frames):
                truth = jitter_pose(s.pose, rng, PHASE_JITTER["xy_m"], PHASE_JITTER["theta_rad"])
                tb.place(spec.name, truth)
                obs = observe_onboard(tb, spec.name, s.landmark, rng)
                det = next((d for d in detect(obs.image).detections if d.id == s.landmark and d.pose is not None),
                           None)
                if det is not None and not det.rotated:
                    seen.append(_edge_offsets(det, truth, X_L, z_l, edges, cam))
            rows.append({"landmark": s.landmark, "distance_m": s.distance_m, "angle_deg": s.angle_deg,
                         "frames": len(seen), "edges": _pose_edges(seen)})
    groups = {kind: [e for r in rows for e in r["edges"] if (e["edge"] >= 4) == (kind == "outer")]
              for kind in ("inner", "outer")}
    if min(len(g) for g in groups.values()) < 8:
        raise ValueError(f"too few edges seen in 3 or more frames of a pose to calibrate (inner "
                         f"{len(groups['inner'])}, outer {len(groups['outer'])})")

    def med(g: list[dict[str, float]], key: str) -> float:
        return float(np.median([e[key] for e in g]))

    keys = ("band_px", "bias_px", "bias_var_px2", "phase_var_px2")
    fits = {kind: fit_response(*(np.array([e[key] for e in g]) for key in keys),
                               np.array([e["travel_px"] >= 1.0 for e in g])) for kind, g in groups.items()}
    inner, outer = groups["inner"], groups["outer"]
    noise = EdgeNoise(med(inner, "sigma_px"), med(outer, "sigma_px"), med(inner, "strength"), med(outer, "strength"))

    def knots(values: np.ndarray) -> tuple[float, ...]:
        return tuple(float(v) for v in values)

    response = EdgeResponse(KNOTS_PX, knots(fits["inner"][0]), knots(fits["outer"][0]), knots(fits["inner"][1]),
                            knots(fits["outer"][1]), fits["inner"][2], fits["outer"][2])
    meta = {"poses": poses, "frames": frames, "seed": seed, "jitter": PHASE_JITTER,
            "edges_inner": len(inner), "edges_outer": len(outer),
            "bias_rms_px": {k: float(np.sqrt(np.mean([e["bias_px"] ** 2 for e in g]))) for k, g in groups.items()},
            "sigma_quartiles_px": {k: [float(np.percentile([e["sigma_px"] for e in g], q)) for q in (25, 75)]
                                   for k, g in groups.items()},
            "rows": rows}
    return OnboardNoise(scenario.name, spec.name, noise, meta, response)


def add_parser(kinds: Any) -> argparse.ArgumentParser:
    """Register ``calibrate onboard`` on the ``calibrate`` command's sub-parsers."""
    p = kinds.add_parser("onboard", help="an on-board camera: the landmark edges' noise and the edge detector's "
                                         "response",
                         description="Render the scenario's landmarks from poses over 1-5 m and 0-60 deg, several "
                                     "sensed frames each with the robot placed within +-2 mm / +-0.1 deg, and "
                                     "measure against the ground truth the noise of the sheets' edge points, and the "
                                     "edge detector's bias and sampling-phase error as functions of the frame band's "
                                     "width in the image. Writes OUT/<scenario>/onboard_<robot>.json.")
    p.add_argument("--robot", metavar="NAME", default=None, help="robot (default: the scenario's first)")
    p.add_argument("--scenario", metavar="FILE", default=None,
                   help="scenario TOML file (default: the embedded assets/scenarios/lab.toml)")
    p.add_argument("--poses", type=int, default=DEFAULT_POSES, metavar="P", help=f"poses (default {DEFAULT_POSES})")
    p.add_argument("--frames", type=int, default=DEFAULT_FRAMES, metavar="N",
                   help=f"frames per pose (default {DEFAULT_FRAMES})")
    p.add_argument("--seed", type=int, default=0, metavar="S", help="seed (default 0)")
    p.add_argument("--out", metavar="DIR", default=DEFAULT_OUT, help=f"output folder (default: {DEFAULT_OUT})")
    p.set_defaults(func=onboard_command)
    return p


def onboard_command(args: argparse.Namespace) -> int:
    """Handler of ``calibrate onboard``: measure, write, print a summary; 0."""
    t0 = time.perf_counter()
    scenario = load_scenario(args.scenario)
    spec = scenario.robot(args.robot)
    cal = calibrate_onboard(scenario, spec.name, poses=args.poses, frames=args.frames, seed=args.seed)
    path = cal.save(onboard_noise_path(args.out, scenario.name, spec.name))
    n, r = cal.edge_noise, cal.response
    print(f"calibrated the on-board camera of {spec.name}: edge-point noise {n.inner_px:.4f} px (inner edges, "
          f"strength {n.inner_strength:.1f}), {n.outer_px:.4f} px (outer, strength {n.outer_strength:.1f}); "
          f"sampling-phase offsets up to {max(r.inner_phase_px):.4f} / {max(r.outer_phase_px):.4f} px; "
          f"detector bias RMS {cal.meta['bias_rms_px']['inner']:.4f} / {cal.meta['bias_rms_px']['outer']:.4f} px, "
          f"after its correction {r.inner_residual_px:.4f} / {r.outer_residual_px:.4f} px; {path} "
          f"({time.perf_counter() - t0:.0f} s)")
    sys.stdout.flush()
    return 0
