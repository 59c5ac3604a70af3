"""Report section of the overhead-camera positioning: Fig. 7 (predicted 95 % area over the field of view)
and the accuracy of the real pipeline on rendered frames."""

from __future__ import annotations

import json
from typing import Any

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.colors import LogNorm

from uncertainty.overhead import predict_covariance
from vision.overhead.calibration import OverheadCalibration, default_calibration
from vispos.report.context import Context
from vispos.report.html import Claim, Figure, Section, Table
from vispos.report.layout import draw_layout
from vispos.studies.overhead_eval import (
    ACCURACY_COLUMNS,
    GOAL_DETECTION_PCT,
    GOAL_NEAR_AXIS_DEG,
    GOAL_NEAR_AXIS_RMS_CM,
    accuracy_rows,
    goal_measures,
    random_poses,
    run_trials,
)

POSES = 200
POSES_QUICK = 30
MAP_STEP_M = 0.05
DPI = 110


def section_calibration(ctx: Context, camera: str) -> OverheadCalibration:
    """The calibration this run's calibration section wrote, else the shipped one."""
    path = ctx.out_dir / "calibration" / f"{camera}.json"
    return OverheadCalibration.load(path) if path.exists() else default_calibration(ctx.scenario.name, camera)


def area_map(
    calib: OverheadCalibration,
    leds: Any,
    room_size: tuple[float, float],
    heading: float = 0.0,
    step: float = MAP_STEP_M,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Predicted 95 % ellipse area (cm^2, NaN where the camera cannot position) on a floor grid (Fig. 7)."""
    xs = np.arange(step / 2, room_size[0], step)
    ys = np.arange(step / 2, room_size[1], step)
    X, Y = np.meshgrid(xs, ys)
    poses = np.column_stack([X.ravel(), Y.ravel(), np.full(X.size, heading)])
    pred = predict_covariance(calib.fast, poses, leds)
    return xs, ys, pred.area95_cm2.reshape(X.shape)


def _map_figure(ctx: Context, calib: OverheadCalibration, path: str) -> dict[str, float]:
    robot = ctx.scenario.robot()
    xs, ys, area = area_map(calib, robot.leds, ctx.scenario.room.size)
    fig, ax = plt.subplots(figsize=(9.5, 5.2))
    finite = area[np.isfinite(area)]
    im = ax.imshow(
        area,
        origin="lower",
        extent=(0, xs[-1] + MAP_STEP_M / 2, 0, ys[-1] + MAP_STEP_M / 2),
        norm=LogNorm(vmin=max(finite.min(), 1e-3), vmax=finite.max()),
        cmap="viridis",
        zorder=1,
    )
    draw_layout(ax, ctx.scenario, show_robots=False)
    ax.plot(*calib.position[:2], "r+", ms=12, mew=2, zorder=6)
    ax.set_title(f"Fig. 7, {calib.camera}: predicted 95 % position ellipse area (cm², log scale), robot heading 0")
    fig.colorbar(im, ax=ax, shrink=0.8, label="area95 (cm²)")
    fig.tight_layout()
    fig.savefig(ctx.path(path), dpi=DPI)
    plt.close(fig)
    return {
        "min_cm2": float(finite.min()),
        "median_cm2": float(np.median(finite)),
        "max_cm2": float(finite.max()),
        "covered_fraction": float(np.isfinite(area).mean()),
    }


def overhead_section(ctx: Context) -> Section:
    """Fig. 7 for every overhead camera and the accuracy table of the LED pipeline on rendered pairs."""
    section = Section("overhead", "Overhead-camera positioning: uncertainty map (Fig. 7) and accuracy")
    n = POSES_QUICK if ctx.quick else POSES
    section.paragraphs.append(
        f"For each camera, {n} random free robot poses within 70 deg of the optical axis; at each, the LEDs on/off "
        "pair of the region of interest predicted from a prior (truth + N(0, 5 cm) in x, y, N(0, 10 deg) in "
        "heading) is rendered with the sensor effects, and `locate_robot` runs with the camera's calibration "
        "(never the true lens). Detection rate counts poses with at least 3 LEDs visible (ground truth) within "
        "70 deg. The predicted areas come from the closed-form model (eq. 18-23) with the calibration's primary "
        "maps, which include the 1 deg mount uncertainty of Fig. 6: they are far larger than the errors "
        "measured here, where each camera is calibrated as mounted (the validation campaigns test this)."
    )
    data: dict[str, Any] = {"poses_per_camera": n, "cameras": {}}
    for cam in ctx.scenario.cameras:
        calib = section_calibration(ctx, cam.name)
        stats = _map_figure(ctx, calib, f"overhead/{cam.name}_fig7.png")
        section.figures.append(
            Figure(
                f"overhead/{cam.name}_fig7.png",
                f"Fig. 7, {cam.name}: predicted 95 % area of the overhead positioning over the "
                "floor (blank: fewer than three LEDs in the calibrated field of view).",
            )
        )
        rng = ctx.rng(f"overhead/{cam.name}")
        trials = run_trials(ctx.testbed, cam.name, calib, random_poses(ctx.testbed, cam.name, n, rng), rng)
        ctx.path(f"overhead/{cam.name}_trials.json").write_text(json.dumps([t.to_dict() for t in trials]))
        rows = accuracy_rows(trials)
        section.tables.append(
            Table(
                f"{cam.name}: accuracy of the LED pipeline by angle off the optical axis "
                f"({n} rendered pairs, sensor effects on).",
                ACCURACY_COLUMNS,
                rows,
            )
        )
        goals = goal_measures(trials)
        section.claims += [
            Claim(
                f"{cam.name}: robot located (LED pipeline, rendered pairs up to 70 deg off axis)",
                f"{goals['detection_pct']:.1f} % of {goals['eligible']} eligible poses",
                f">= {GOAL_DETECTION_PCT:g} %",
                bool(goals["detection_pct"] >= GOAL_DETECTION_PCT) if goals["eligible"] else None,
            ),
            Claim(
                f"{cam.name}: position RMS within {GOAL_NEAR_AXIS_DEG:g} deg of the optical axis",
                f"{goals['near_axis_rms_cm']:.3g} cm over {goals['near_axis_fixes']} fixes",
                f"<= {GOAL_NEAR_AXIS_RMS_CM:g} cm",
                bool(goals["near_axis_rms_cm"] <= GOAL_NEAR_AXIS_RMS_CM) if goals["near_axis_fixes"] else None,
            ),
        ]
        data["cameras"][cam.name] = {
            "map": stats,
            "all": dict(zip(ACCURACY_COLUMNS, rows[-1], strict=True)),
            "goals": goals,
            "trials_file": f"overhead/{cam.name}_trials.json",
        }
    section.data = data
    return section
