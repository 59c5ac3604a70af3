"""Section "calibration": the overhead cameras calibrated from rendered floor patterns (paper 2.1, 3.2).

For every overhead camera of the scenario, :func:`vispos.studies.calibration.calibrate_overhead` renders
the floor dot pattern through the camera's true lens with the sensor effects, fits the spherical
transformation and the camera pose, and derives the primary uncertainty maps: Fig. 5 (C_fisheye, the
errors left by the correction) and Fig. 6 (C_mount, the errors of a 1 deg non-vertical mount). The
section shows both figures per camera, the sensed pattern frame, a table of the fit (RMS, held-out
RMS, map values at the centre and at the edge of the calibrated area), the degree study (held-out
error vs number of polynomial terms) and the agreement with the simulator's true lens (which the
calibration never reads). The calibration files are written beside the figures, so later sections
can load them. With ``ctx.quick``: 4 tilt azimuths instead of 8 and no degree study.
"""

from __future__ import annotations

import io
from typing import Any

import cv2
import numpy as np

from vision.overhead.calibration import OverheadCalibration
from vispos.report.context import Context
from vispos.report.html import Claim, Figure, Section, Table
from vispos.studies.calibration import (
    DEFAULT_AZIMUTHS,
    DEFAULT_TILT_DEG,
    DEGREE_STUDY,
    CalibrationRun,
    calibrate_overhead,
    map_summary,
)

__all__ = ["QUICK_AZIMUTHS", "calibration_section", "figure_bytes"]

QUICK_AZIMUTHS = 4


# ------------------------------------------------------------------------------------------ Figs. 5 and 6
def _minor_label(value: float, _pos: int) -> str:
    """Labels of the minor log ticks 2, 3 and 5 x 10^k (the others stay unlabelled)."""
    if value <= 0:
        return ""
    mantissa = round(value / 10 ** np.floor(np.log10(value)), 6)
    return f"{value:g}" if mantissa in (2.0, 3.0, 5.0) else ""


def _heatmaps(calib: OverheadCalibration, kind: str, title: str, points: np.ndarray | None = None) -> bytes:
    """Two heat maps (sigma_u, sigma_v of ``kind``) over the CCD as the pipeline samples them (bilinear
    on the grid), log colour scale; grey outside the calibrated radius (dashed circle)."""
    from matplotlib.colors import LogNorm
    from matplotlib.figure import Figure as MplFigure
    from matplotlib.ticker import FuncFormatter

    m = calib.maps
    W, H = calib.image_size
    step = 2
    j, i = np.meshgrid(np.arange(0, W, step), np.arange(0, H, step))
    sample = m.sample(np.stack([j, i], axis=-1).astype(float))
    both = np.concatenate([sample[f"sigma_u_{kind}"][sample["valid"]], sample[f"sigma_v_{kind}"][sample["valid"]]])
    lo, hi = (float(both.min()), float(both.max())) if both.size else (0.01, 1.0)
    norm = LogNorm(vmin=lo, vmax=max(hi, lo * 1.01))
    fig = MplFigure(figsize=(11.0, 4.6))
    axes = fig.subplots(1, 2)
    ang = np.linspace(0, 2 * np.pi, 200)
    extent = (-0.5, W - 0.5, H - 0.5, -0.5)
    for ax, axis in zip(axes, ("u", "v"), strict=True):
        values = np.where(sample["valid"], sample[f"sigma_{axis}_{kind}"], np.nan)
        ax.set_facecolor("0.85")
        im = ax.imshow(values, extent=extent, cmap="viridis", norm=norm, interpolation="nearest")
        ax.plot(calib.center[0] + calib.r_max * np.cos(ang), calib.center[1] + calib.r_max * np.sin(ang), "k--", lw=0.7)
        if points is not None and len(points):
            ax.plot(points[:, 0], points[:, 1], ".", ms=0.7, color="w", alpha=0.45)
        ax.set_xlim(-0.5, W - 0.5)
        ax.set_ylim(H - 0.5, -0.5)
        ax.set_aspect("equal")
        ax.set_xlabel("u (raw px)")
        ax.set_ylabel("v (raw px)")
        ax.set_title(f"({'a' if axis == 'u' else 'b'}) sigma_{axis}", fontsize=9)
        bar = fig.colorbar(im, ax=ax, shrink=0.85, label=f"sigma_{axis} (corrected px)")
        bar.ax.yaxis.set_major_formatter(FuncFormatter(lambda v, _: f"{v:g}"))
        bar.ax.yaxis.set_minor_formatter(FuncFormatter(_minor_label))
    fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=90)
    return buf.getvalue()


def figure_bytes(calib: OverheadCalibration, run: CalibrationRun | None = None) -> tuple[bytes, bytes]:
    """PNG bytes of Fig. 5 (C_fisheye) and Fig. 6 (C_mount) for ``calib``."""
    meta = calib.meta
    pts = None if run is None else run.matched_uv
    fig5 = _heatmaps(
        calib,
        "fisheye",
        (
            f"Fig. 5 - {calib.camera}: errors after the fish-eye correction ({meta.get('lens_model', '')}), "
            "corrected px\n"
            f"from {meta.get('inliers', '?')} pattern dots (white); grey: outside the calibrated radius (dashed)"
        ),
        pts,
    )
    tilt = meta.get("mount_tilt_deg")
    az = len(meta.get("mount_azimuths_deg") or [])
    fig6 = _heatmaps(
        calib,
        "mount",
        (
            f"Fig. 6 - {calib.camera}: errors due to a {tilt:g} deg non-vertical camera mount, corrected px\n"
            f"RMS over {az} tilt azimuths of {meta.get('mount_points', '?')} pattern dots"
            if tilt is not None
            else f"Fig. 6 - {calib.camera}: no mount maps computed (floor value)"
        ),
    )
    return fig5, fig6


def _seed(ctx: Context, name: str) -> np.random.SeedSequence:
    return np.random.SeedSequence(int(ctx.rng(name).integers(2**63)))


def calibration_section(ctx: Context) -> Section:
    """Build the calibration section (Figs. 5 and 6 for every overhead camera, tables)."""
    azimuths = QUICK_AZIMUTHS if ctx.quick else DEFAULT_AZIMUTHS
    study = () if ctx.quick else DEGREE_STUDY
    section = Section("calibration", "Overhead camera calibration and primary uncertainty maps (Figs. 5, 6)")
    rows: list[list[Any]] = []
    truth_rows: list[list[Any]] = []
    study_rows: dict[int, list[Any]] = {}
    data: dict[str, Any] = {"mount_tilt_deg": DEFAULT_TILT_DEG, "azimuths": azimuths, "cameras": {}}
    for cam in ctx.scenario.cameras:
        calib, run = calibrate_overhead(
            ctx.testbed,
            cam.name,
            mount_tilt_deg=DEFAULT_TILT_DEG,
            azimuths=azimuths,
            seed=_seed(ctx, f"calibration/{cam.name}"),
            degree_study=study,
        )
        base = f"calibration/{cam.name}"
        fig5, fig6 = figure_bytes(calib, run)
        ctx.path(f"{base}_fig5_fisheye.png").write_bytes(fig5)
        ctx.path(f"{base}_fig6_mount.png").write_bytes(fig6)
        ctx.path(f"{base}.json").write_text(calib.to_json(), encoding="utf-8")
        cv2.imwrite(str(ctx.path(f"{base}_pattern.png")), run.image)
        meta = calib.meta
        section.figures += [
            Figure(
                f"{base}_pattern.png",
                f"{cam.name}: the calibration pattern as the camera sees it (true lens and "
                f"mount, sensor effects): {run.pattern_dots} black discs on a white sheet, "
                f"rings around the nominal nadir; {meta['detected']} detected.",
            ),
            Figure(
                f"{base}_fig5_fisheye.png",
                f"Fig. 5, {cam.name}: sigma_u (a) and sigma_v (b) of C_fisheye, the "
                "errors left after the spherical transformation, corrected pixels "
                "(log colour scale), from the residuals of the pattern dots (white).",
            ),
            Figure(
                f"{base}_fig6_mount.png",
                f"Fig. 6, {cam.name}: sigma_u (a) and sigma_v (b) of C_mount, the "
                f"errors due to a {DEFAULT_TILT_DEG:g} deg non-vertical mount (RMS over "
                f"{azimuths} tilt azimuths), corrected pixels (log colour scale).",
            ),
        ]
        s = map_summary(calib)
        rows.append(
            [
                cam.name,
                meta["inliers"],
                meta["outliers"],
                meta["fit_rms_px"],
                meta["heldout_rms_px"],
                meta["fit_rms_corrected_px"],
                meta["heldout_rms_corrected_px"],
                calib.r_max,
                meta["theta_data_max_deg"],
                s["sigma_u_fisheye"]["centre"],
                s["sigma_u_fisheye"]["edge"],
                s["sigma_u_mount"]["centre"],
                s["sigma_v_mount"]["centre"],
                s["sigma_u_mount"]["edge"],
                s["sigma_v_mount"]["edge"],
                s["edge_angle_deg"],
            ]
        )
        v = run.validation
        bands = {tuple(b["deg"]): b["max_px"] for b in v["bands"]}
        truth_rows.append(
            [
                cam.name,
                bands.get((0, 30), float("nan")),
                bands.get((30, 50), float("nan")),
                bands.get((50, 60), float("nan")),
                bands.get((60, 70), float("nan")),
                *[round(x, 3) for x in v["centre_minus_principal_point_px"]],
                *[round(x, 3) for x in v["centre_minus_nadir_image_px"]],
                *[round(x, 2) for x in v["position_error_mm"]],
                v["yaw_error_deg"],
                v["true_tilt_deg"],
            ]
        )
        for entry in meta["degree_study"]:
            study_rows.setdefault(entry["terms"], [entry["terms"]]).extend(
                [entry["fit_rms_px"], entry["heldout_rms_px"]]
            )
        error = np.asarray(v["position_error_mm"], dtype=float)
        section.claims.append(
            Claim(
                f"{cam.name}: calibration residual on held-out dots, and the calibrated pose against the truth",
                f"{meta['heldout_rms_corrected_px']:.3g} px RMS (corrected pixels) to {meta['theta_data_max_deg']:.1f} "
                f"deg; position {np.hypot(*error[:2]):.2g} mm, yaw {v['yaw_error_deg']:.2g} deg off",
                "-",
                None,
            )
        )
        expected = calib.focal_c * np.tan(np.radians(DEFAULT_TILT_DEG))
        data["cameras"][cam.name] = {
            "meta": meta,
            "maps": s,
            "validation": v,
            "timings_s": run.timings_s,
            "mount_centre_expected_px": expected,
        }
    f_c = ctx.scenario.cameras[0].lens.focal / ctx.scenario.cameras[0].pixel_pitch[0]
    section.paragraphs += [
        "Each overhead camera is calibrated as the paper's were: a floor pattern (black discs on a white sheet, "
        "rings equally spaced in the angle off the nominal axis so that the discs stay a few pixels wide out to "
        "~70 deg) is rendered through the camera's TRUE lens and mount with the scenario's sensor effects; the "
        "dots are detected (background-normalised threshold, connected components, grey-weighted centroids), "
        "matched starting from the NOMINAL camera (where it hangs, its datasheet focal length with an "
        "equidistant guess), and the spherical transformation (odd polynomial theta(r), 4 terms) is fitted "
        "with the image centre and the camera's x, y and yaw; the height stays nominal. Disc-centroid offsets "
        "(a disc's image centroid is not the image of its centre) are corrected through the fitted model.",
        "C_fisheye (Fig. 5) comes from the residuals of the pattern dots against their known positions, C_mount "
        f"(Fig. 6) from {azimuths} views with the mount tilted by {DEFAULT_TILT_DEG:g} deg, corrected with the "
        "vertical calibration (not refitted). Both are smooth radial/tangential fits over the whole CCD, in "
        "corrected pixels, floored at 0.02 px; outside the calibrated radius (no pattern dots) they are marked "
        "invalid. C_D = C_mount + C_fisheye (eq. 19).",
        f"Physics check: a tilt tau moves the image centre by f_c tan(tau) = {f_c * np.tan(np.radians(1.0)):.2f} px "
        "for f_c ~ the datasheet focal length, i.e. h tan(tau) / s on the floor; over uniformly spread tilt "
        "directions that is f_c tan(tau) / sqrt(2) per axis. A camera whose mount is already tilted (the "
        "calibration absorbs it into its centre) sees sqrt(tau^2 + tau_0^2) instead.",
    ]
    section.tables.append(
        Table(
            "Calibration fit and primary maps (px = pixels; raw = image, corrected = after the spherical "
            "transformation). Held-out: 5-fold cross-validation over the pattern dots. Edge: mean over 8 directions "
            "at 0.97 x the calibrated radius, at the angle in the last column.",
            [
                "camera",
                "dots used",
                "outliers",
                "fit RMS raw (px)",
                "held-out RMS raw (px)",
                "fit RMS corrected (px)",
                "held-out RMS corrected (px)",
                "r_max (px)",
                "r_max angle (deg)",
                "fisheye sigma centre (px)",
                "fisheye sigma_u edge (px)",
                "mount sigma_u centre (px)",
                "mount sigma_v centre (px)",
                "mount sigma_u edge (px)",
                "mount sigma_v edge (px)",
                "edge angle (deg)",
            ],
            rows,
        )
    )
    section.tables.append(
        Table(
            "Calibrated model against the simulator's TRUE lens and mount (ground truth the calibration never "
            "reads): max |projection error| of random points at the LED plane height per band of angle off the "
            "axis, the fitted centre against the true principal point and against the image of the nadir (a tilted "
            "camera's vertical-model centre is the latter), position and yaw errors.",
            [
                "camera",
                "0-30 deg max (px)",
                "30-50 deg max (px)",
                "50-60 deg max (px)",
                "60-70 deg max (px)",
                "centre - pp u (px)",
                "centre - pp v (px)",
                "centre - nadir u (px)",
                "centre - nadir v (px)",
                "x error (mm)",
                "y error (mm)",
                "yaw error (deg)",
                "true tilt (deg)",
            ],
            truth_rows,
        )
    )
    if study_rows:
        names = [c.name for c in ctx.scenario.cameras]
        section.tables.append(
            Table(
                "Degree study: fit and held-out (5-fold) RMS, raw px, vs the number of odd polynomial terms of "
                "theta(r). The held-out error stops falling at 3 terms; 4 are used (no cost, a margin for lenses "
                "with stronger high-order distortion).",
                ["terms"] + [f"{n} {k} (px)" for n in names for k in ("fit", "held-out")],
                [study_rows[k] for k in sorted(study_rows)],
            )
        )
    section.data = data
    return section
