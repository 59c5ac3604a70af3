"""Figures of a validation campaign: do the two-level covariances (``docs/error-model.md``) describe the errors
of the real pipelines, at the frame, systematic and total levels? :func:`campaign_figures` draws, from a
campaign's summary, records and manifest:

* ``<sensor>_levels.png``: the three levels (:mod:`vispos.studies.campaign.levels`) -- each (installation, pose)
  group's frame-level mean NEES with its chi-square 95 % band against the pose's distance or off-axis angle,
  coloured by verdict; the groups' mean errors' NEES against ``C_sys + C_frame / N``, coloured by
  installation; the single fixes' NEES as a histogram with the chi2(3) density;
* ``<sensor>_ellipses.png``: at every nominal pose over the room map (:func:`vispos.report.layout.
  draw_layout`), the reported 95 % position ellipse (eq. 15-17; the mean over the fixes) and the paper's model's,
  with one fix's error per installation, all magnified by one stated power of ten (:func:`magnification`).

``vispos validate`` draws them at the end of a campaign (:mod:`vispos.studies.campaign.runner`), ``vispos reproduce``
shows them in its validation section (:mod:`vispos.report.validation`).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.figure import Figure as MplFigure
from matplotlib.lines import Line2D
from matplotlib.patches import Polygon

from uncertainty.ellipse import ellipse, ellipse_points
from vision.atomic import staged_file
from vispos.files import read_scenario
from vispos.report.layout import draw_layout
from vispos.studies.campaign.record import TrialRecord

__all__ = ["VERDICT_COLOURS", "campaign_figures", "format_band", "format_number", "magnification"]

VERDICT_COLOURS = {"consistent": "#1b9e77", "optimistic": "#d95f02", "conservative": "#386cb0", "insufficient": "0.6"}
TARGET_SEMI_AXIS_M = 0.15
"""The magnification makes the median predicted major semi-axis about this long on the map."""
DPI = 110


def _save(fig: MplFigure, path: Path) -> Path:
    """Write the PNG atomically (temporary file + rename)."""
    try:
        with staged_file(path) as tmp:
            fig.savefig(tmp, dpi=DPI, format="png")
    finally:
        plt.close(fig)
    return path


def magnification(covs: Sequence[np.ndarray], target: float = TARGET_SEMI_AXIS_M) -> float:
    """A power of ten that makes the median 95 % major semi-axis of ``covs`` about ``target`` metres."""
    axes = [ellipse(C).a_major for C in covs if C is not None and np.all(np.isfinite(C))]
    if not axes or float(np.median(axes)) <= 0:
        return 1.0
    return float(10.0 ** round(math.log10(target / float(np.median(axes)))))


def _metric(manifest: Mapping[str, Any]) -> tuple[str, dict[int, float]]:
    """The x axis of the level figures: camera distance (landmark) or angle off the optical axis (overhead)."""
    poses = manifest.get("poses", [])
    for key, label in (
        ("distance_m", "camera distance from the landmark (m)"),
        ("off_axis_deg", "robot centre off the camera's optical axis (deg)"),
    ):
        if poses and all(p.get(key) is not None for p in poses):
            return label, {int(p["pose"]): float(p[key]) for p in poses}
    return "pose", {int(p["pose"]): float(p["pose"]) for p in poses}


def _levels_figure(summary: Mapping[str, Any], manifest: Mapping[str, Any], path: Path) -> Path:
    """Three panels: frame-level NEES of every (installation, pose) group with its band; the group means' NEES
    against C_sys + C_frame / N with the chi2(3) 95 % quantile; the single fixes' NEES against the reported
    covariance, as a histogram with the chi2(3) density."""
    from scipy import stats

    label, where = _metric(manifest)
    rows = summary.get("groups", [])
    lv = summary["levels"]
    fig, axes = plt.subplots(1, 3, figsize=(16.5, 4.8))
    ax = axes[0]
    for r in rows:
        if r.get("frame_nees") is None:
            continue
        x = where.get(int(r["pose"]), float(r["pose"]))
        n = int(r["n_gaussian"]) - 1
        lo, hi = (stats.chi2.ppf(q, 3 * n) / n for q in (0.025, 0.975))
        ax.plot([x, x], [lo, hi], color="0.7", lw=3.0, solid_capstyle="butt", zorder=1)
        ax.plot(x, r["frame_nees"], "o", color=VERDICT_COLOURS[r["frame_verdict"]], ms=4, zorder=3)
    f = lv["frame"]
    frac = f.get("consistent_fraction")
    ax.set_title(
        f"frame level: deviations from each group's mean vs C_frame\nconsistent at "
        f"{'-' if frac is None else f'{frac:.0%}'} of groups (goal {f['goal']:.0%})",
        fontsize=9,
    )
    ax.set_yscale("log")
    ax.axhline(3.0, color="k", lw=0.8, ls=":")
    ax.set_xlabel(label)
    ax.set_ylabel("mean NEES (3 dof)")
    ax.legend(
        handles=[
            Line2D([], [], marker="o", ls="", color=c, label=v)
            for v, c in VERDICT_COLOURS.items()
            if v != "insufficient"
        ]
        + [Line2D([], [], color="0.7", lw=3, label="95 % band")],
        fontsize=7,
        loc="upper left",
        bbox_to_anchor=(1.0, 1.0),
    )
    ax = axes[1]
    xs = [where.get(int(r["pose"]), float(r["pose"])) for r in rows if r.get("systematic_nees") is not None]
    ys = [r["systematic_nees"] for r in rows if r.get("systematic_nees") is not None]
    ks = [r["installation"] for r in rows if r.get("systematic_nees") is not None]
    sc = ax.scatter(xs, ys, c=ks, cmap="tab10", s=14, zorder=3)
    ax.axhline(stats.chi2.ppf(0.95, 3), color="k", lw=0.8, ls="--", label="chi2(3) 95 %")
    ax.axhline(3.0, color="k", lw=0.8, ls=":", label="expected mean 3")
    s_ = lv["systematic"]
    ax.set_title(
        "systematic level: group means vs C_sys + C_frame / N\n"
        f"mean NEES {format_number(s_.get('mean_nees'))}, "
        f"band {format_band(s_.get('band_clustered'))} (clustered by installation)",
        fontsize=9,
    )
    ax.set_yscale("log")
    ax.set_xlabel(label)
    ax.set_ylabel("NEES of the group mean (3 dof)")
    if ks:
        fig.colorbar(sc, ax=ax, label="installation", shrink=0.8)
    ax.legend(fontsize=7, loc="lower left")
    ax = axes[2]
    t = [r["total_nees"] for r in rows if r.get("total_nees") is not None]
    tl = lv["total"]
    if t:
        hi = max(float(np.max(t)), 20.0)
        bins = np.logspace(-3, math.log10(hi), 40)
        ax.hist(t, bins=bins, density=True, color="#7570b3", alpha=0.7, label="one fix per group")
        grid = np.logspace(-3, math.log10(hi), 400)
        ax.plot(grid, stats.chi2.pdf(grid, 3), "k-", lw=1.0, label="chi2(3)")
        ax.set_xscale("log")
    inside = tl.get("inside95")
    ax.set_title(
        f"total level: single fixes vs the reported cov\nmean NEES {format_number(tl.get('mean_nees'))}, "
        f"inside 95 %: {'-' if inside is None else f'{inside:.1%}'}",
        fontsize=9,
    )
    ax.set_xlabel("NEES (3 dof)")
    ax.set_ylabel("density")
    ax.legend(fontsize=7)
    variant = summary.get("estimator") if summary["sensor"] == "landmark" else summary.get("calibration")
    fig.suptitle(
        f"{summary['sensor']} ({variant}): {summary.get('installations')} installations x "
        f"{manifest.get('n_poses')} poses x "
        f"{manifest.get('n_trials')} trials",
        fontsize=10,
    )
    fig.tight_layout()
    return _save(fig, path)


def format_number(v: float | None, fmt: str = ".3g") -> str:
    """A number for a title or a table cell ("-" for a missing one)."""
    return "-" if v is None else format(v, fmt)


def format_band(b: Sequence[float] | None) -> str:
    """A band [lo, hi] for a title or a table cell ("-" for a missing one)."""
    return "-" if not b else f"[{b[0]:.2f}, {b[1]:.2f}]"


def _ellipse_figure(summary: Mapping[str, Any], records: Sequence[TrialRecord], scenario: Any, path: Path) -> Path:
    """Per nominal pose, over the room map: the reported total 95 % ellipse (mean over the fixes) and the paper's
    (dashed), both magnified by one stated power of ten, with one fix's error per installation as dots."""
    by_pose: dict[int, list[TrialRecord]] = {}
    for r in records:
        if r.detected and r.cov is not None and r.truth is not None:
            by_pose.setdefault(r.pose, []).append(r)
    mean_cov = {p: np.mean([r.cov for r in rs], axis=0) for p, rs in by_pose.items()}
    k = magnification(list(mean_cov.values()))
    fig, ax = plt.subplots(figsize=(11.0, 5.6))
    draw_layout(ax, scenario, show_robots=False)
    for p, rs in by_pose.items():
        centre = np.mean([r.truth[:2] for r in rs], axis=0)
        pts = ellipse_points(centre, k * k * mean_cov[p][:2, :2])
        ax.add_patch(Polygon(pts, closed=True, fill=False, lw=1.2, edgecolor="#1b9e77", zorder=8))
        paper = [r.pred_cov for r in rs if r.pred_cov is not None]
        if paper:
            q = ellipse_points(centre, k * k * np.mean(paper, axis=0)[:2, :2])
            ax.add_patch(Polygon(q, closed=True, fill=False, lw=0.8, ls="--", edgecolor="0.4", zorder=7))
        first: dict[int, TrialRecord] = {}
        for r in rs:
            first.setdefault(r.installation, r)
        e = np.array([r.error[:2] for r in first.values() if r.error is not None])
        ax.plot(centre[0] + k * e[:, 0], centre[1] + k * e[:, 1], ".", color="#d95f02", ms=3, zorder=9)
    ax.legend(
        handles=[
            Line2D([], [], color="#1b9e77", label="reported 95 % ellipse (two-level model)"),
            Line2D([], [], color="0.4", ls="--", label="the paper's model"),
            Line2D([], [], marker=".", ls="", color="#d95f02", label="one fix's error per installation"),
        ],
        fontsize=8,
        loc="upper left",
        bbox_to_anchor=(1.0, 1.0),
    )
    ax.set_title(f"{summary['sensor']}: errors and ellipses magnified x{k:g} (same factor for all)", fontsize=10)
    fig.tight_layout()
    return _save(fig, path)


def campaign_figures(summary: dict, records: Sequence[TrialRecord], manifest: dict, out_dir: str | Path) -> list[Path]:
    """Write the campaign's PNG figures into ``out_dir`` (module docstring) and return their paths."""
    out = Path(out_dir)
    sensor = summary["sensor"]
    scenario = read_scenario(manifest.get("scenario"))
    if scenario is None:
        raise ValueError(f"campaign manifest: cannot load scenario {manifest.get('scenario')!r}")
    return [
        _levels_figure(summary, manifest, out / f"{sensor}_levels.png"),
        _ellipse_figure(summary, records, scenario, out / f"{sensor}_ellipses.png"),
    ]
