"""``vispos calibrate onboard``: the per-frame edge-point noise of a robot's on-board camera, measured on
rendered frames of the scenario's landmarks (the frame level of the sheet estimator's two-level error model,
:class:`uncertainty.sheet_errors.EdgeNoise`; ``docs/error-model.md``).

Procedure (:func:`calibrate_onboard`): ``poses`` poses in front of the landmarks, stratified over 1-5 m and
0-60 deg off the normal (:func:`experiments.landmark_eval.sample_poses`); at each, ``frames`` sensed frames
(fresh noise and illumination) run through the landmark pipeline. For every side of the inner and the outer
frame found in all frames, the fitted line's perpendicular offset at the side's mean midpoint scatters across
the frames with variance ``sigma^2 / n`` (a least-squares line through n points of noise sigma, at their
centroid): ``sigma = sqrt(n var)`` is that side's per-frame edge-point noise, free of whatever does not change
between frames (a sampling staircase, a print defect), which the line-fit residuals would count. The medians
over the sides give ``inner_px`` / ``outer_px``, with the medians of the sides' gradient strengths as the
contrast they hold at. Output: ``<out>/<scenario>/onboard_<robot>.json`` (:class:`vision.landmark.noise.
OnboardNoise`) with the per-pose rows.
"""

from __future__ import annotations

import argparse
import sys
import time
from typing import Any

import numpy as np

from experiments.landmark_eval import observe_onboard, onboard_detector, sample_poses
from experiments.placement import footprint
from experiments.progress import progress
from experiments.render_cmd import check_seed
from sim.scenario import Scenario, load_scenario
from uncertainty.sheet_errors import EdgeNoise
from vision.landmark.noise import OnboardNoise, onboard_noise_path

__all__ = ["DEFAULT_FRAMES", "DEFAULT_POSES", "add_parser", "calibrate_onboard", "onboard_command"]

DEFAULT_POSES = 24
DEFAULT_FRAMES = 10
DEFAULT_OUT = "out/calibration"


def _side_noise(edges: list[dict[str, Any]]) -> list[dict[str, float]]:
    """Per side: the per-frame edge-point noise from the line offsets across frames, the mean strength, the
    mean residual RMS and the mean inlier count (module docstring)."""
    out = []
    for k in range(4):
        lines = np.array([e["lines"][k] for e in edges], dtype=float)
        corners = np.array([e["corners_px"] for e in edges], dtype=float)
        mid = 0.5 * (corners[:, k] + corners[:, (k + 1) % 4]).mean(axis=0)
        offset = lines[:, 0] * mid[0] + lines[:, 1] * mid[1] - lines[:, 2]
        n = float(np.mean([e["n_inliers"][k] for e in edges]))
        out.append({"sigma_px": float(np.sqrt(n * offset.var(ddof=1))), "n_points": n,
                    "strength": float(np.mean([e["strength"][k] for e in edges])),
                    "rms_px": float(np.mean([e["rms_px"][k] for e in edges]))})
    return out


def calibrate_onboard(scenario: Scenario, robot: str | None = None, *, poses: int = DEFAULT_POSES,
                      frames: int = DEFAULT_FRAMES, seed: int = 0) -> OnboardNoise:
    """The on-board noise calibration of ``robot`` (default: the scenario's first) (module docstring)."""
    from sim.testbed import Testbed

    if poses < 3 or frames < 3:
        raise ValueError(f"--poses and --frames must be >= 3, got {poses} and {frames}")
    spec = scenario.robot(robot)
    rng = np.random.default_rng(np.random.SeedSequence(check_seed(seed)))
    others = [footprint(r, np.asarray(r.start)) for r in scenario.robots if r.name != spec.name]
    samples = sample_poses(scenario, spec, poses, rng, others=others, strata=4, angle_strata=3)
    detect = onboard_detector(scenario, spec.name)
    rows = []
    inner, outer = [], []
    with Testbed(scenario) as tb:
        for s in progress(samples, total=len(samples), desc="calibrate onboard", unit="pose"):
            tb.place(spec.name, np.asarray(s.pose))
            seen: dict[str, list[dict[str, Any]]] = {"inner": [], "outer": []}
            for _ in range(frames):
                obs = observe_onboard(tb, spec.name, s.landmark, rng)
                det = next((d for d in detect(obs.image).detections if d.id == s.landmark and d.pose is not None),
                           None)
                if det is None:
                    continue
                for kind in seen:
                    e = det.diagnostics["sheet"]["edges"][kind]
                    if e is not None and not det.rotated:
                        seen[kind].append(e)
            row: dict[str, Any] = {"landmark": s.landmark, "distance_m": s.distance_m, "angle_deg": s.angle_deg}
            for kind, target in (("inner", inner), ("outer", outer)):
                if len(seen[kind]) == frames:
                    sides = _side_noise(seen[kind])
                    row[kind] = sides
                    target.extend(sides)
                else:
                    row[kind] = None
            rows.append(row)
    if len(inner) < 8 or len(outer) < 8:
        raise ValueError(f"too few sides seen in every frame to calibrate (inner {len(inner)}, outer {len(outer)})")

    def med(sides: list[dict[str, float]], key: str) -> float:
        return float(np.median([v[key] for v in sides]))

    noise = EdgeNoise(med(inner, "sigma_px"), med(outer, "sigma_px"), med(inner, "strength"), med(outer, "strength"))
    meta = {"poses": poses, "frames": frames, "seed": seed, "sides_inner": len(inner), "sides_outer": len(outer),
            "residual_rms_px": {"inner": med(inner, "rms_px"), "outer": med(outer, "rms_px")},
            "sigma_quartiles_px": {k: [float(np.percentile([v["sigma_px"] for v in s], q)) for q in (25, 75)]
                                   for k, s in (("inner", inner), ("outer", outer))},
            "outer_found_poses": sum(r["outer"] is not None for r in rows), "rows": rows}
    return OnboardNoise(scenario.name, spec.name, noise, meta)


def add_parser(kinds: Any) -> argparse.ArgumentParser:
    """Register ``calibrate onboard`` on the ``calibrate`` command's sub-parsers."""
    p = kinds.add_parser("onboard", help="an on-board camera: the per-frame edge-point noise of the landmark sheets",
                         description="Render the scenario's landmarks from poses over 1-5 m and 0-60 deg, several "
                                     "sensed frames each, and measure the per-frame noise of the sheets' edge points "
                                     "from the scatter of the fitted edges across frames. Writes "
                                     "OUT/<scenario>/onboard_<robot>.json.")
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
    n = cal.edge_noise
    print(f"calibrated the on-board camera of {spec.name}: per-frame edge-point noise {n.inner_px:.4f} px (inner "
          f"edges, strength {n.inner_strength:.1f}), {n.outer_px:.4f} px (outer, strength {n.outer_strength:.1f}); "
          f"residual RMS {cal.meta['residual_rms_px']['inner']:.4f} / {cal.meta['residual_rms_px']['outer']:.4f} px; "
          f"{path} ({time.perf_counter() - t0:.0f} s)")
    sys.stdout.flush()
    return 0
