"""Report section of the on-board camera with the coded A4 landmarks: Fig. 8 (predicted 95 % ellipse area and
sigma_theta in front of a landmark), the accuracy of the real pipeline on rendered frames, and the same
poses with an ArUco marker in the landmark's place."""

from __future__ import annotations

import json
from typing import Any

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.colors import LogNorm

from uncertainty.landmark import REASONS, facing_heading, predict_covariance
from uncertainty.onboard_camera import CameraMount
from vision.landmark.layout import DEFAULT_LAYOUT
from vispos.report.context import Context
from vispos.report.html import Claim, Figure, Section, Table
from vispos.studies.aruco import ARUCO_DICT_NAME, aruco_side
from vispos.studies.landmark_eval import (
    COMPARISON_COLUMNS,
    EVAL_COLUMNS,
    FLIP_DEG,
    GOAL_BAND_M,
    GOAL_HEADING_RMS_DEG,
    GOAL_POSITION_RMS_CM,
    JITTER_DEG,
    comparison_rows,
    eval_rows,
    other_outlines,
    run_trials,
    sample_poses,
    summary,
)

POSES = 200
POSES_QUICK = 30
MAP_STEP_M = 0.02
MAP_STEP_QUICK_M = 0.05
MAP_DEPTH_M = 6.0
MAP_HALF_WIDTH_M = 4.0
SIGMA_PX = 1.0
DPI = 110


def uncertainty_maps(ctx: Context, step: float) -> dict[str, Any]:
    """Fig. 8 data: predicted area95 (cm²) and sigma_theta (deg) of the landmark fix on a floor grid of robot
    centres in front of a landmark at the origin facing +x (the robot turned on the spot to face it,
    sigma = 1 px); NaN where the prediction is not valid, with the reason codes."""
    robot = ctx.scenario.robot()
    cam = robot.camera
    mount = CameraMount.of(cam)
    lm = ctx.scenario.landmarks[0]
    xs = np.arange(step / 2, MAP_DEPTH_M, step)
    ys = np.arange(-MAP_HALF_WIDTH_M + step / 2, MAP_HALF_WIDTH_M, step)
    X, Y = np.meshgrid(xs, ys)
    xy = np.column_stack([X.ravel(), Y.ravel()])
    X_L = np.zeros(3)
    heading = facing_heading(xy, X_L, mount)
    good = np.isfinite(heading)
    poses = np.column_stack([xy, np.where(good, heading, 0.0)])
    iw, ih = DEFAULT_LAYOUT.inner_frame_size
    pred = predict_covariance(
        poses, X_L, (iw / 2, ih / 2), cam, SIGMA_PX, camera_height_offset=cam.position[2] - lm.position[2]
    )
    valid = pred.valid & good
    area = np.where(valid, pred.area95_cm2, np.nan).reshape(X.shape)
    sigma = np.where(valid, np.degrees(pred.sigma_theta), np.nan).reshape(X.shape)
    return {
        "xs": xs,
        "ys": ys,
        "area95_cm2": area,
        "sigma_theta_deg": sigma,
        "reason": np.where(good, pred.reason, -1).reshape(X.shape),
        "landmark": lm,
    }


def _fig8(ctx: Context, maps: dict[str, Any], path: str) -> dict[str, Any]:
    xs, ys, step = maps["xs"], maps["ys"], maps["xs"][1] - maps["xs"][0]
    extent = (xs[0] - step / 2, xs[-1] + step / 2, ys[0] - step / 2, ys[-1] + step / 2)
    fig, axes = plt.subplots(1, 2, figsize=(11.0, 5.2))
    stats: dict[str, Any] = {}
    for ax, key, title, label, levels in (
        (axes[0], "area95_cm2", "(A) 95 % position ellipse area", "area95 (cm², log scale)", [10, 100, 1e3, 1e4, 1e5]),
        (axes[1], "sigma_theta_deg", "(B) heading standard deviation σθ", "σθ (deg, log scale)", [2, 5, 10, 20, 50]),
    ):
        data = maps[key]
        finite = data[np.isfinite(data)]
        cmap = plt.get_cmap("viridis").with_extremes(bad="white")
        im = ax.imshow(
            np.ma.masked_invalid(data),
            origin="lower",
            extent=extent,
            cmap=cmap,
            aspect="equal",
            norm=LogNorm(vmin=max(float(finite.min()), 1e-6), vmax=float(finite.max())),
        )
        cs = ax.contour(
            xs, ys, data, levels=[v for v in levels if finite.min() < v < finite.max()], colors="w", linewidths=0.7
        )
        ax.clabel(cs, fmt=lambda v: f"{v:g}", fontsize=7)
        half = DEFAULT_LAYOUT.sheet_width / 2
        ax.plot([0, 0], [-MAP_HALF_WIDTH_M, MAP_HALF_WIDTH_M], color="0.4", lw=3)
        ax.plot([0, 0], [-half, half], color="tab:green", lw=6, solid_capstyle="butt")
        for s in (-1, 1):
            ax.plot([0, MAP_DEPTH_M], [0, s * MAP_DEPTH_M * np.tan(np.radians(60))], "k:", lw=0.8)
        ax.set_xlim(extent[0], extent[1])
        ax.set_ylim(extent[2], extent[3])
        ax.set_xlabel("robot centre along the landmark normal (m)")
        ax.set_ylabel("robot centre across (m)")
        ax.set_title(f"Fig. 8{title}, σ = {SIGMA_PX:g} px", fontsize=10)
        fig.colorbar(im, ax=ax, shrink=0.8, label=label)
        stats[key] = {"min": float(finite.min()), "median": float(np.median(finite)), "max": float(finite.max())}
    fig.tight_layout()
    fig.savefig(ctx.path(path), dpi=DPI)
    plt.close(fig)
    reason = maps["reason"]
    stats["cells"] = int(reason.size)
    stats["valid_fraction"] = float(np.mean(reason == 0))
    stats["reasons"] = {REASONS.get(int(k), "no facing heading"): int(np.sum(reason == k)) for k in np.unique(reason)}
    return stats


def _on_axis(maps: dict[str, Any], distances: tuple[float, ...] = (1.0, 2.0, 3.0, 4.0, 5.0)) -> list[list]:
    """Predicted area95 and sigma_theta on the landmark normal (robot centre at these distances)."""
    xs, ys = maps["xs"], maps["ys"]
    j = int(np.argmin(np.abs(ys)))
    rows = []
    for d in distances:
        i = int(np.argmin(np.abs(xs - d)))
        rows.append(
            [
                round(float(xs[i]), 3),
                round(float(maps["area95_cm2"][j, i]), 2),
                round(float(maps["sigma_theta_deg"][j, i]), 3),
            ]
        )
    return rows


def _accuracy_verdict(summ: dict[str, Any]) -> str:
    """One paragraph from :func:`vispos.studies.landmark_eval.summary`: the accuracy goal at 1.2-3 m for each
    estimator and the median position error against ArUco per distance band."""
    lo, hi = GOAL_BAND_M

    def band(m: str) -> str:
        g = summ["goal_band"][m]
        return (
            f"position RMS {g['position_rms_cm']:.3g} cm, heading RMS {g['heading_rms_deg']:.3g} deg over "
            f"{g['poses']} poses"
        )

    goals = summ["goals"]
    met = goals["position_rms_goal_band"] and goals["heading_rms_goal_band"]
    parts = [
        f"At {lo:g}-{hi:g} m from the landmark the sheet estimator gives {band('ours')} (goal <= "
        f"{GOAL_POSITION_RMS_CM:g} cm and <= {GOAL_HEADING_RMS_DEG:g} deg: {'met' if met else 'missed'}); the "
        f"paper's estimator on the same frames {band('paper')}; ArUco + IPPE {band('aruco')}."
    ]
    cells = [
        f"{b['band']}: {b['ours_pos_median_cm']:.3g} vs {b['aruco_pos_median_cm']:.3g} cm"
        for b in summ["bands"]
        if b["ours_below_aruco"] is not None
    ]
    if cells:
        every = goals.get("ours_median_below_aruco_every_band")
        parts.append(
            f"Median position error, ours vs ArUco, by camera distance: {'; '.join(cells)} (ours below "
            f"ArUco in every band: {'yes' if every else 'no'})."
        )
    return " ".join(parts)


def _claims(summ: dict[str, Any]) -> list[Claim]:
    """The summary's rows: the landmark goals of :func:`vispos.studies.landmark_eval.summary`."""
    lo, hi = GOAL_BAND_M
    g, goals, ours = summ["goal_band"]["ours"], summ["goals"], summ["ours"]
    claims = [
        Claim(
            f"landmark position RMS at {lo:g}-{hi:g} m (sheet estimator)",
            f"{g['position_rms_cm']:.3g} cm over {g['poses']} poses",
            f"<= {GOAL_POSITION_RMS_CM:g} cm",
            goals["position_rms_goal_band"] if g["poses"] else None,
        ),
        Claim(
            f"landmark heading RMS at {lo:g}-{hi:g} m (sheet estimator)",
            f"{g['heading_rms_deg']:.3g} deg over {g['poses']} poses",
            f"<= {GOAL_HEADING_RMS_DEG:g} deg",
            goals["heading_rms_goal_band"] if g["poses"] else None,
        ),
        Claim("landmark ids read wrongly", f"{ours['id_errors']}", "0", goals["id_errors_zero"]),
    ]
    if "ours_median_below_aruco_every_band" in goals:
        cells = [
            f"{b['band']}: {b['ours_pos_median_cm']:.3g} vs {b['aruco_pos_median_cm']:.3g} cm"
            for b in summ["bands"]
            if b["ours_below_aruco"] is not None
        ]
        aruco = summ["aruco"]
        claims += [
            Claim(
                "landmark median position error below ArUco + IPPE's in every distance band",
                "; ".join(cells) or "no band with both",
                "below in every band",
                goals["ours_median_below_aruco_every_band"],
            ),
            Claim(
                "landmark corner error, median (ours vs ArUco)",
                f"{ours['corner_median_px']:.3g} vs {aruco['corner_median_px']:.3g} px",
                "<= ArUco's",
                goals["corner_err_median_ours_le_aruco"],
            ),
            Claim(
                "landmark pipeline time per frame over ArUco's detectMarkers",
                f"{goals['ours_over_aruco_time']:.3g} x",
                "<= 2 x",
                goals["time_ours_le_2x_aruco_detect"],
            ),
        ]
    return claims


def landmark_section(ctx: Context) -> Section:
    """Fig. 8 and the accuracy tables of the landmark pipeline and of ArUco on the same rendered poses."""
    section = Section(
        "landmark", "On-board camera and coded landmarks: uncertainty maps (Fig. 8), accuracy, side by side with ArUco"
    )
    n = POSES_QUICK if ctx.quick else POSES
    robot = ctx.scenario.robot()
    maps = uncertainty_maps(ctx, MAP_STEP_QUICK_M if ctx.quick else MAP_STEP_M)
    fig_stats = _fig8(ctx, maps, "landmark/fig8.png")
    section.figures.append(
        Figure(
            "landmark/fig8.png",
            (
                f"Fig. 8: predicted uncertainty of the landmark fix (eq. 24-29, σ = {SIGMA_PX:g} px on the CCD) as a "
                "function of the robot centre in front of an A4 landmark (green, on the grey wall), the robot turned "
                f"on the spot to face it, camera of {robot.name} "
                f"({robot.camera.resolution[0]}x{robot.camera.resolution[1]}, "
                f"f = {robot.camera.focal * 1e3:g} mm, mounted {robot.camera.position[0]:g} m ahead of the centre). "
                "(A) area of the 95 % position ellipse, (B) σθ. Blank: no valid fix (landmark behind the camera, a "
                "corner outside the image, more than 60 deg off the normal (dotted), or inner frame edges shorter "
                "than 10 px)."
            ),
        )
    )
    section.tables.append(
        Table(
            "Fig. 8 on the landmark normal: predicted 95 % area and σθ (σ = 1 px).",
            ["robot centre distance (m)", "area95 (cm2)", "sigma_theta (deg)"],
            _on_axis(maps),
        )
    )

    rng = ctx.rng("landmark")
    samples = sample_poses(ctx.scenario, robot, n, rng, others=other_outlines(ctx.testbed, robot.name))
    trials = run_trials(ctx.testbed, samples, robot.name)
    ctx.path("landmark/trials.json").write_text(json.dumps([t.to_dict() for t in trials]))
    ids = sorted({t.landmark for t in trials})
    section.paragraphs.append(
        f"{n} random poses in front of the scenario's landmarks ({', '.join(map(str, ids))}): the camera 1-5 m from "
        f"the landmark centre (a quarter of the poses in each 1 m band, uniform within; the robot centre is "
        f"{robot.camera.position[0]:g} m farther) and up to 60 deg off its normal (uniform; few far, oblique views "
        f"fit in this room), the robot facing the landmark and turned by a further uniform ±{JITTER_DEG:g} deg "
        "(so the landmark is not always at the image centre), footprint free and line of sight clear. The sensed "
        "on-board frame (sensor effects on, one seed per pose) goes through `detect_landmarks` with the scenario's "
        "intrinsics, mount and landmark poses. Detected = the target's id read and a pose computed; the rate counts "
        "eligible poses (>= 97 % of the sheet seen, predicted fix valid). Id errors count detections whose id is "
        "none of the landmarks with any pixel in the frame. Corner errors are against the true inner-frame corners "
        "(pinhole projection), all four corners of every detection; pose errors against the true robot pose. The "
        "pipeline places the landmark at the scenario's pose, 0.1 mm behind the printed sheet (the world's stand-off "
        "from the wall, a sheet's thickness): negligible here. Two estimators run on every frame: the default sheet "
        "estimator (the robot pose by least squares on every edge of the sheet, with its two-level covariance "
        "from the camera's edge calibration) and the paper's (eq. 9-13, covariance eq. 24-29 with σ = 1 px); "
        "NEES uses the covariance each reports."
    )
    section.paragraphs.append(
        "Why two estimators: the paper's takes the heading from phi2 (eq. 10), i.e. from the difference of the two "
        "vertical edge lengths of a 154 mm wide frame, so a few tenths of a pixel on a corner turn into degrees of "
        "heading and, across the line of sight, into l x that in position; both grow like l^2 (σθ on Fig. 8B). The "
        "sheet estimator uses the inner and outer frame edges as lines over their whole length, which carries "
        "the landmark's yaw in their directions as well as their lengths."
    )
    for by, what in (("distance", "camera distance from the landmark centre"), ("angle", "angle off the normal")):
        section.tables.append(
            Table(
                f"Coded landmarks, {n} rendered poses, by {what}: our pipeline with the sheet "
                "estimator (sensor effects on; NEES against its reported covariance).",
                EVAL_COLUMNS,
                eval_rows(trials, by),
            )
        )
    side_mm = aruco_side() * 1e3
    section.paragraphs.append(
        f"Side by side with ArUco ({ARUCO_DICT_NAME}: 250 ids like our 256, 31.7 mm modules like our 30 mm cells). "
        f"Same outer size: the marker is printed on the same A4 sheet with the same 10 mm white quiet zone, so its "
        f"black square is {side_mm:g} mm, our outer frame's width, centred where our landmark is. At every pose above "
        "the target sheet is swapped for the ArUco sheet (same quad on the same wall), and the frame is rendered with "
        "the same camera and the same sensor seed (same illumination field and noise). ArUco: `ArucoDetector` with "
        "CORNER_REFINE_SUBPIX on the grey frame; corner errors against the projected black-square corners; pose by "
        "`solvePnP(SOLVEPNP_IPPE_SQUARE)` on the four corners with the true intrinsics, reduced to the planar robot "
        f"pose through the mount; flips / outliers (heading error > {FLIP_DEG:g} deg) counted separately. Time per "
        "frame: ours the whole `detect_landmarks` on the RGB frame (segmentation to pose and covariance), ArUco "
        "`detectMarkers` alone (solvePnP in brackets), each the fastest of 3 alternating runs after the frame's "
        "render; `vispos bench landmark` measures them without renders in between. Pose errors are over all "
        "detections, flips included. A second ArUco row runs the same frames with `relativeCornerRefinmentWinSize` "
        "= 1 (cornerSubPix window of a whole module instead of the default 0.3 module, which pulls the corners "
        "~0.3 px into the square), so that the comparison does not rest on a weak default."
    )
    section.tables.append(
        Table(
            f"Our two estimators vs ArUco {ARUCO_DICT_NAME} on the same {n} poses, by camera distance.",
            COMPARISON_COLUMNS,
            comparison_rows(trials),
        )
    )
    summ = summary(trials)
    section.paragraphs.append(_accuracy_verdict(summ))
    section.claims += _claims(summ)
    section.data = {
        "poses": n,
        "trials_file": "landmark/trials.json",
        "fig8": fig_stats,
        "summary": summ,
        "aruco": {
            "dictionary": ARUCO_DICT_NAME,
            "black_square_m": aruco_side(),
            "sheet_m": list(DEFAULT_LAYOUT.sheet_size),
        },
    }
    return section
