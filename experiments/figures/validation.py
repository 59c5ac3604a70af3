"""Figures and report section of the validation campaigns (issue 5): does the paper's closed-form covariance
(3.2-3.3) describe the Monte Carlo error of the real pipelines?

:func:`campaign_figures` draws, from a campaign's summary, records and manifest:

* ``<sensor>_ellipses.png``: predicted (left) and empirical (right) 95 % position ellipses (eq. 15-17) at every
  nominal pose over the room map (:func:`experiments.figures.layout.draw_layout`), each panel magnified by a
  stated power-of-ten factor (:func:`magnification`) so that mm-level ellipses are visible, coloured by the
  pose's verdict;
* ``<sensor>_nees.png``: the mean NEES of each pose (log scale) against the pose's distance or off-axis angle,
  with its chi-square 95 % band (DESIGN.md 7.5), colour by verdict; hollow markers: the NEES of the covariance
  the pipeline reported; crosses: its spread part, the bias of the pose removed (``nees_spread`` of
  :mod:`experiments.campaign.analysis`), coloured by its own verdict -- where the dot is out of the band and
  the cross in it, a per-pose bias is the reason;
* ``<sensor>_area_ratio.png``: empirical / predicted 95 % area as a map (log colour scale centred on 1);
* ``<sensor>_nees_fitted.png`` when the summary carries a ``primary_fit``: the NEES figure with the fitted
  primary uncertainty.

:func:`validation_section` runs a quick campaign per sensor through
:func:`experiments.campaign.runner.run_campaign` for ``vispos reproduce``.
"""

from __future__ import annotations

import math
import os
import tempfile
import textwrap
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.colors import LogNorm
from matplotlib.figure import Figure as MplFigure
from matplotlib.lines import Line2D
from matplotlib.patches import Polygon

from experiments.campaign.analysis import pose_covariances
from experiments.figures.layout import draw_layout
from experiments.report import Figure, Section, Table
from experiments.scenario_cmd import read_scenario
from uncertainty.ellipse import ellipse, ellipse_points

if TYPE_CHECKING:
    from experiments.reproduce_cmd import Context

__all__ = ["VERDICT_COLOURS", "campaign_figures", "magnification", "validation_section"]

VERDICT_COLOURS = {"consistent": "#1b9e77", "optimistic": "#d95f02", "conservative": "#386cb0",
                   "insufficient": "0.6"}
TARGET_SEMI_AXIS_M = 0.15
"""The magnification makes the median predicted major semi-axis about this long on the map."""
DPI = 110
SIZES = {"quick": {"poses": 3, "trials": 10}, "full": {"poses": 8, "trials": 30}}
"""Campaign size per sensor in ``vispos reproduce`` (``--quick``, serial; default, a 2-worker process pool).
Measured here on one core: overhead ~9 trials/s, landmark ~2.6 trials/s."""


def _save(fig: MplFigure, path: Path) -> Path:
    """Write the PNG atomically (temporary file + rename)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.stem}.", suffix=".png")
    os.close(fd)
    try:
        fig.savefig(tmp, dpi=DPI)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    finally:
        plt.close(fig)
    return path


def magnification(covs: Sequence[np.ndarray], target: float = TARGET_SEMI_AXIS_M) -> float:
    """A power of ten that makes the median 95 % major semi-axis of ``covs`` about ``target`` metres."""
    axes = [ellipse(C).a_major for C in covs if C is not None and np.all(np.isfinite(C))]
    if not axes or float(np.median(axes)) <= 0:
        return 1.0
    return float(10.0 ** round(math.log10(target / float(np.median(axes)))))


def _metric(poses: Sequence[Mapping[str, Any]]) -> tuple[str, list[float]]:
    """The x axis of the NEES figure: camera distance (landmark) or angle off the optical axis (overhead)."""
    for key, label in (("distance_m", "camera distance from the landmark (m)"),
                       ("off_axis_deg", "robot centre off the camera's optical axis (deg)")):
        if poses and all(p.get(key) is not None for p in poses):
            return label, [float(p[key]) for p in poses]
    return "pose", [float(p["pose"]) for p in poses]


def _nees_figure(poses: Sequence[Mapping[str, Any]], title: str, path: Path, reported: bool = True) -> Path:
    label, xs = _metric(poses)
    fig, ax = plt.subplots(figsize=(8.5, 4.6))
    for x, p in zip(xs, poses, strict=True):
        if p.get("mean_nees") is None:
            continue
        c = VERDICT_COLOURS[p["verdict"]]
        lo, hi = p["nees_band"]
        ax.plot([x, x], [lo, hi], color="0.55", lw=3.0, alpha=0.6, solid_capstyle="butt", zorder=1)
        ax.plot(x, p["mean_nees"], "o", color=c, ms=6, zorder=3)
        if reported and p.get("mean_nees_reported") is not None:
            ax.plot(x, p["mean_nees_reported"], "o", mfc="none", mec=c, ms=8, zorder=2)
        if p.get("nees_spread") is not None:
            ax.plot(x, p["nees_spread"], "x", color=VERDICT_COLOURS[p["verdict_spread"]], ms=6, zorder=3)
    ax.axhline(3.0, color="k", lw=0.8, ls=":")
    ax.set_yscale("log")
    ax.set_xlabel(label)
    ax.set_ylabel("mean NEES (3 dof)")
    ax.set_title("\n".join(textwrap.wrap(title, 110)), fontsize=9)
    handles = [Line2D([], [], marker="o", ls="", color=c, label=v) for v, c in VERDICT_COLOURS.items()
               if any(p.get("verdict") == v for p in poses)]
    handles.append(Line2D([], [], color="0.55", lw=3, alpha=0.6, label="chi-square 95 % band"))
    if reported:
        handles.append(Line2D([], [], marker="o", ls="", mfc="none", mec="k", label="with the reported cov"))
    if any(p.get("nees_spread") is not None for p in poses):
        handles.append(Line2D([], [], marker="x", ls="", color="k", label="spread part (bias removed)"))
    ax.legend(handles=handles, fontsize=8, loc="best")
    fig.tight_layout()
    return _save(fig, path)


def _ellipse_figure(summary: Mapping[str, Any], covs: Mapping[int, Mapping[str, Any]], scenario: Any, path: Path
                    ) -> Path:
    verdict = {int(p["pose"]): p["verdict"] for p in summary["poses"]}
    fig, axes = plt.subplots(1, 2, figsize=(15.0, 4.6))
    for ax, key, name in ((axes[0], "predicted", "predicted (model at the true pose)"),
                          (axes[1], "empirical", "empirical (Monte Carlo errors)")):
        # each panel its own power of ten: the two can differ by orders of magnitude (the ratio map shows by how
        # much); shapes and orientations compare directly
        k = magnification([c[key] for c in covs.values()])
        draw_layout(ax, scenario, show_robots=False)
        for p, c in covs.items():
            C = c[key]
            if C is None or not np.all(np.isfinite(C)):
                continue
            pts = ellipse_points(c["truth"][:2], k * k * np.asarray(C)[:2, :2])
            ax.add_patch(Polygon(pts, closed=True, fill=False, lw=1.2, zorder=8,
                                 edgecolor=VERDICT_COLOURS.get(verdict.get(p, "insufficient"), "k")))
            ax.plot(*c["truth"][:2], "k.", ms=2, zorder=9)
        ax.set_title(f"{summary['sensor']}: 95 % position ellipses, {name}; magnified x{k:g}", fontsize=10)
    fig.tight_layout()
    return _save(fig, path)


def _ratio_figure(summary: Mapping[str, Any], covs: Mapping[int, Mapping[str, Any]], scenario: Any, path: Path
                  ) -> Path:
    pts = [(covs[int(p["pose"])]["truth"][:2], p["area_ratio"]) for p in summary["poses"]
           if p.get("area_ratio") is not None and int(p["pose"]) in covs]
    fig, ax = plt.subplots(figsize=(9.5, 5.0))
    draw_layout(ax, scenario, show_robots=False)
    if pts:
        xy = np.array([q for q, _ in pts])
        r = np.array([v for _, v in pts])
        span = max(float(np.max(np.abs(np.log10(r)))), 0.1)
        sc = ax.scatter(xy[:, 0], xy[:, 1], c=r, cmap="coolwarm", norm=LogNorm(10 ** -span, 10 ** span), s=60,
                        edgecolors="k", linewidths=0.5, zorder=9)
        fig.colorbar(sc, ax=ax, shrink=0.8, label="empirical / predicted 95 % area (log)")
    ax.set_title(f"{summary['sensor']}: area ratio by pose (blue: model conservative, red: optimistic)", fontsize=10)
    fig.tight_layout()
    return _save(fig, path)


def campaign_figures(summary: dict, records: list[dict], manifest: dict, out_dir: str | Path) -> list[Path]:
    """Write the campaign's PNG figures into ``out_dir`` (module docstring) and return their paths."""
    out = Path(out_dir)
    sensor = summary["sensor"]
    scenario = read_scenario(manifest.get("scenario"))
    if scenario is None:
        raise ValueError(f"campaign manifest: cannot load scenario {manifest.get('scenario')!r}")
    covs = pose_covariances(records)
    n_trials = manifest.get("n_trials", "?")
    paths = []
    paths.append(_ellipse_figure(summary, covs, scenario, out / f"{sensor}_ellipses.png"))
    paths.append(_nees_figure(summary["poses"], f"{sensor}: mean NEES by pose ({n_trials} trials per pose), nominal "
                              "primary uncertainty", out / f"{sensor}_nees.png"))
    paths.append(_ratio_figure(summary, covs, scenario, out / f"{sensor}_area_ratio.png"))
    fit = summary.get("primary_fit")
    if fit:
        meta = {int(p["pose"]): p for p in summary["poses"]}
        after = [{**meta.get(int(p["pose"]), {}), **p} for p in fit["after"]["poses"]]
        params = ", ".join(f"{n} = {fit['fitted'][n]:.3g}" for n in fit["model"])
        paths.append(_nees_figure(after, f"{sensor}: mean NEES by pose with the fitted primary ({params})",
                                  out / f"{sensor}_nees_fitted.png", reported=False))
    return paths


# ============================================================================================= report section
def _verdict_rows(summary: Mapping[str, Any]) -> list[list[Any]]:
    after = (summary.get("primary_fit") or {}).get("after", {}).get("per_aid", {})
    rows = []
    for aid, c in summary["per_aid"].items():
        a = after.get(aid, {})
        rows.append([summary["sensor"], aid, c["poses"], c["consistent"], c["optimistic"], c["conservative"],
                     c["insufficient"], c["consistent_fraction"], a.get("consistent_fraction")])
    return rows


def _fit_rows(fit: Mapping[str, Any]) -> list[list[Any]]:
    rows = []
    for name in fit["model"]:
        iv = fit["interval95"].get(name)
        rows.append([fit["sensor"], name, fit["parameter_defaults"][name], fit["fitted"][name],
                     "not identified" if iv is None else f"[{iv[0]:.3g}, {iv[1]:.3g}]",
                     fit["nominal_variance_factor"], fit["consistent_fraction_before_held_out"],
                     fit["consistent_fraction_after_held_out"], fit["consistent_fraction_after_in_sample"]])
    return rows


def _linearisation_rows(summary: Mapping[str, Any]) -> list[list[Any]]:
    meta = {int(p["pose"]): p for p in summary["poses"]}
    rows = []
    for r in summary.get("linearisation", {}).get("poses", []):
        if not r.get("valid"):
            continue
        m = meta.get(int(r["pose"]), {})
        where = m.get("distance_m", m.get("off_axis_deg"))
        rows.append([summary["sensor"], r["pose"], r["aid"], where, r["area95_first_order_cm2"],
                     r["ut_over_first_order_area"], r["ut_over_first_order_sigma_theta"],
                     r.get("mc_over_first_order_area"), r.get("mc_over_first_order_sigma_theta"),
                     "yes" if r["breaks_down"] else "no"])
    return rows


def _pct(x: float | None) -> str:
    return "-" if x is None else f"{100.0 * x:.0f} %"


def _fit_paragraph(summary: Mapping[str, Any], fit: Mapping[str, Any]) -> str:
    """What the campaign of one sensor found, in words."""
    params = ", ".join(f"{n} = {fit['fitted'][n]:.3g}" for n in fit["model"])
    factor = fit["nominal_variance_factor"]
    how = f"{1 / factor:.3g}x too large" if factor < 1 else f"{factor:.3g}x too small"
    richer = "richer model: " if fit["richer_model_needed"] else ""
    return (f"{summary['sensor']}: with the nominal primary the model is consistent at "
            f"{_pct(summary['consistent_fraction'])} of the poses; its covariances are on average {how} "
            f"({fit['nominal_verdict']}: mean NEES / 3 = {factor:.3g}). Fitted ({richer}{params}): consistent at "
            f"{_pct(fit['consistent_fraction_after'])} of the poses "
            f"({_pct(fit['consistent_fraction_after_held_out'])} on the held-out odd trials, "
            f"{_pct(fit['consistent_fraction_after_in_sample'])} in sample). The trial-to-trial part alone (bias of "
            f"each pose removed) is consistent at {_pct(fit['consistent_fraction_spread_after'])} of the poses after "
            "the fit: where the dots of the NEES figure leave the band but the crosses do not, a per-pose bias (e.g. "
            f"the calibration residual at that spot of the image, the same in every trial) is the reason. "
            f"Linearisation breaks down (UT vs first order > 10 %) at {summary['linearisation']['n_breaks_down']} of "
            f"{summary['linearisation']['n_poses']} poses with the nominal primary, "
            f"{fit['linearisation_after']['n_breaks_down']} with the fitted one.")


def validation_section(ctx: Context) -> Section:
    """A quick validation campaign per sensor (:data:`SIZES`), its figures, per-aid verdicts, the fitted
    primary uncertainty and the linearisation check."""
    from experiments.campaign.runner import CampaignSpec, run_campaign

    size = SIZES["quick" if ctx.quick else "full"]
    executor, workers = ("serial", None) if ctx.quick else ("process", 2)
    section = Section("validation", "Validation campaigns: predicted covariance against the Monte Carlo error")
    section.paragraphs.append(
        f"For each sensor, {size['poses']} nominal poses over its working area (overhead: centre to edge of each "
        f"camera's field; landmark: distances and angles in front of the landmarks) x {size['trials']} independent "
        "trials (a new render with fresh sensor noise and illumination, a sub-pixel jitter of the true pose), the "
        "real pipeline, and the closed-form covariance at the TRUE pose with the paper's primary uncertainty "
        "(overhead: the calibration's primary maps, eq. 18-19; landmark: 1 px, eq. 24-26). Per pose, outliers "
        "(wrong pattern or id, pi flips, errors beyond chi2_0.9999(3) of the ensemble's own robust spread) are "
        "counted apart; on the rest, the mean NEES is judged against its chi-square 95 % band (DESIGN.md 7.5). "
        f"Campaigns ran with `vispos validate` machinery ({executor} executor); `vispos validate ... --poses 30 "
        "--trials 200` is the full-size run. These quick sizes give wide bands: read them as a smoke test.")
    data: dict[str, Any] = {"size": size, "executor": executor, "sensors": {}}
    verdicts, fits, lin = [], [], []
    for sensor in ("overhead", "landmark"):
        seed = int(ctx.rng(f"validation/{sensor}").integers(2 ** 31))
        out = ctx.out_dir / "validation" / sensor
        summary = run_campaign(CampaignSpec(sensor, ctx.scenario.source, size["poses"], size["trials"], seed), out,
                               executor=executor, workers=workers, force=True, fit_primary=True)
        for p in summary.get("figures", []):
            rel = Path(p).relative_to(ctx.out_dir).as_posix()
            section.figures.append(Figure(rel, f"{sensor}: {Path(p).stem.split('_', 1)[1].replace('_', ' ')} "
                                               "(see the module docstring of experiments.figures.validation)."))
        verdicts += _verdict_rows(summary)
        fit = summary.get("primary_fit")
        if fit:
            fits += _fit_rows(fit)
            section.paragraphs.append(_fit_paragraph(summary, fit))
        lin += _linearisation_rows(summary)
        data["sensors"][sensor] = {
            "consistent_fraction": summary["consistent_fraction"], "counts": summary["counts"],
            "consistent_fraction_after_fit": fit and fit["consistent_fraction_after"],
            "fitted": fit and fit["fitted"], "linearisation_breaks_down": summary["linearisation"]["n_breaks_down"],
            "seed": seed, "out_dir": out.relative_to(ctx.out_dir).as_posix(), "run": summary.get("run")}
    section.tables.append(Table("Verdicts per navigation aid (camera or landmark id), nominal primary uncertainty, "
                                "and the consistent fraction with the fitted primary.",
                                ["sensor", "aid", "poses", "consistent", "optimistic", "conservative", "insufficient",
                                 "consistent fraction", "after fit"], verdicts))
    section.tables.append(Table("Fitted primary uncertainty (maximum likelihood on the even trials, judged on the odd "
                                "ones). Variance factor: mean NEES / 3 under the nominal model (< 1: conservative).",
                                ["sensor", "parameter", "nominal", "fitted", "95 % interval", "nominal variance factor",
                                 "consistent before (held out)", "after (held out)", "after (in sample)"], fits))
    section.tables.append(Table("Linearisation check at each nominal pose: first-order area, unscented transform / "
                                "first order, Monte Carlo / first order (breaks down: UT and first order differ by "
                                "> 10 % in area or sigma_theta).",
                                ["sensor", "pose", "aid", "distance (m) / off-axis (deg)", "area95 first order (cm2)",
                                 "UT / FO area", "UT / FO sigma_theta", "MC / FO area", "MC / FO sigma_theta",
                                 "breaks down"], lin))
    section.data = data
    return section
