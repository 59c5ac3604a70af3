"""Figures and report section of the validation campaigns: do the two-level covariances (``docs/error-model.md``)
describe the errors of the real pipelines, at the frame, systematic and total levels?

:func:`campaign_figures` draws, from a campaign's summary, records and manifest:

* ``<sensor>_levels.png``: the three levels (:mod:`experiments.campaign.levels`) -- each (installation, pose)
  group's frame-level mean NEES with its chi-square 95 % band against the pose's distance or off-axis angle,
  coloured by verdict; the groups' mean errors' NEES against ``C_sys + C_frame / N``, coloured by
  installation; the single fixes' NEES as a histogram with the chi2(3) density;
* ``<sensor>_ellipses.png``: at every nominal pose over the room map (:func:`experiments.figures.layout.
  draw_layout`), the reported 95 % position ellipse (eq. 15-17; the mean over the fixes) and the paper's model's,
  with one fix's error per installation, all magnified by one stated power of ten (:func:`magnification`).

:func:`validation_section` runs small campaigns of each sensor and variant (:data:`VARIANTS`) through
:func:`experiments.campaign.runner.run_campaign` for ``vispos reproduce``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.figure import Figure as MplFigure
from matplotlib.lines import Line2D
from matplotlib.patches import Polygon

from experiments.figures.layout import draw_layout
from experiments.report import Figure, Section, Table
from experiments.scenario_cmd import read_scenario
from uncertainty.ellipse import ellipse, ellipse_points
from vision.atomic import staged_file

if TYPE_CHECKING:
    from experiments.reproduce_cmd import Context

__all__ = ["VERDICT_COLOURS", "campaign_figures", "magnification", "validation_section"]

VERDICT_COLOURS = {"consistent": "#1b9e77", "optimistic": "#d95f02", "conservative": "#386cb0",
                   "insufficient": "0.6"}
TARGET_SEMI_AXIS_M = 0.15
"""The magnification makes the median predicted major semi-axis about this long on the map."""
DPI = 110
SIZES = {"quick": {"installations": 1, "poses": 2, "trials": 4}, "full": {"installations": 2, "poses": 8, "trials": 10}}
"""Campaign size per sensor in ``vispos reproduce`` (``--quick``, serial; default, a 2-worker process pool). Each
installation calibrates the overhead cameras it uses (~40 s each here)."""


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
    for key, label in (("distance_m", "camera distance from the landmark (m)"),
                       ("off_axis_deg", "robot centre off the camera's optical axis (deg)")):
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
    ax.set_title(f"frame level: deviations from each group's mean vs C_frame\nconsistent at "
                 f"{'-' if frac is None else f'{frac:.0%}'} of groups (goal {f['goal']:.0%})", fontsize=9)
    ax.set_yscale("log")
    ax.axhline(3.0, color="k", lw=0.8, ls=":")
    ax.set_xlabel(label)
    ax.set_ylabel("mean NEES (3 dof)")
    ax.legend(handles=[Line2D([], [], marker="o", ls="", color=c, label=v) for v, c in VERDICT_COLOURS.items()
                       if v != "insufficient"] + [Line2D([], [], color="0.7", lw=3, label="95 % band")],
              fontsize=7, loc="upper left", bbox_to_anchor=(1.0, 1.0))
    ax = axes[1]
    xs = [where.get(int(r["pose"]), float(r["pose"])) for r in rows if r.get("systematic_nees") is not None]
    ys = [r["systematic_nees"] for r in rows if r.get("systematic_nees") is not None]
    ks = [r["installation"] for r in rows if r.get("systematic_nees") is not None]
    sc = ax.scatter(xs, ys, c=ks, cmap="tab10", s=14, zorder=3)
    ax.axhline(stats.chi2.ppf(0.95, 3), color="k", lw=0.8, ls="--", label="chi2(3) 95 %")
    ax.axhline(3.0, color="k", lw=0.8, ls=":", label="expected mean 3")
    s_ = lv["systematic"]
    ax.set_title(f"systematic level: group means vs C_sys + C_frame / N\nmean NEES {_num(s_.get('mean_nees'))}, "
                 f"band {_band(s_.get('band_clustered'))} (clustered by installation)", fontsize=9)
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
    ax.set_title(f"total level: single fixes vs the reported cov\nmean NEES {_num(tl.get('mean_nees'))}, "
                 f"inside 95 %: {'-' if inside is None else f'{inside:.1%}'}", fontsize=9)
    ax.set_xlabel("NEES (3 dof)")
    ax.set_ylabel("density")
    ax.legend(fontsize=7)
    variant = summary.get("estimator") if summary["sensor"] == "landmark" else summary.get("calibration")
    fig.suptitle(f"{summary['sensor']} ({variant}): {summary.get('installations')} installations x "
                 f"{manifest.get('n_poses')} poses x "
                 f"{manifest.get('n_trials')} trials", fontsize=10)
    fig.tight_layout()
    return _save(fig, path)


def _num(v: float | None) -> str:
    return "-" if v is None else f"{v:.3g}"


def _band(b: Sequence[float] | None) -> str:
    return "-" if not b else f"[{b[0]:.2f}, {b[1]:.2f}]"


def _ellipse_figure(summary: Mapping[str, Any], records: Sequence[Mapping[str, Any]], scenario: Any, path: Path
                    ) -> Path:
    """Per nominal pose, over the room map: the reported total 95 % ellipse (mean over the fixes) and the paper's
    (dashed), both magnified by one stated power of ten, with one fix's error per installation as dots."""
    by_pose: dict[int, list[Mapping[str, Any]]] = {}
    for r in records:
        if r.get("detected") and r.get("cov") is not None:
            by_pose.setdefault(int(r["pose"]), []).append(r)
    mean_cov = {p: np.mean([np.asarray(r["cov"]) for r in rs], axis=0) for p, rs in by_pose.items()}
    k = magnification(list(mean_cov.values()))
    fig, ax = plt.subplots(figsize=(11.0, 5.6))
    draw_layout(ax, scenario, show_robots=False)
    for p, rs in by_pose.items():
        centre = np.mean([np.asarray(r["truth"][:2]) for r in rs], axis=0)
        pts = ellipse_points(centre, k * k * mean_cov[p][:2, :2])
        ax.add_patch(Polygon(pts, closed=True, fill=False, lw=1.2, edgecolor="#1b9e77", zorder=8))
        paper = [np.asarray(r["pred_cov"]) for r in rs if r.get("pred_cov") is not None]
        if paper:
            q = ellipse_points(centre, k * k * np.mean(paper, axis=0)[:2, :2])
            ax.add_patch(Polygon(q, closed=True, fill=False, lw=0.8, ls="--", edgecolor="0.4", zorder=7))
        first = {}
        for r in rs:
            first.setdefault(int(r.get("installation", 0)), r)
        e = np.array([np.asarray(r["error"][:2]) for r in first.values()])
        ax.plot(centre[0] + k * e[:, 0], centre[1] + k * e[:, 1], ".", color="#d95f02", ms=3, zorder=9)
    ax.legend(handles=[Line2D([], [], color="#1b9e77", label="reported 95 % ellipse (two-level model)"),
                       Line2D([], [], color="0.4", ls="--", label="the paper's model"),
                       Line2D([], [], marker=".", ls="", color="#d95f02", label="one fix's error per installation")],
              fontsize=8, loc="upper left", bbox_to_anchor=(1.0, 1.0))
    ax.set_title(f"{summary['sensor']}: errors and ellipses magnified x{k:g} (same factor for all)", fontsize=10)
    fig.tight_layout()
    return _save(fig, path)


def campaign_figures(summary: dict, records: list[dict], manifest: dict, out_dir: str | Path) -> list[Path]:
    """Write the campaign's PNG figures into ``out_dir`` (module docstring) and return their paths."""
    out = Path(out_dir)
    sensor = summary["sensor"]
    scenario = read_scenario(manifest.get("scenario"))
    if scenario is None:
        raise ValueError(f"campaign manifest: cannot load scenario {manifest.get('scenario')!r}")
    return [_levels_figure(summary, manifest, out / f"{sensor}_levels.png"),
            _ellipse_figure(summary, records, scenario, out / f"{sensor}_ellipses.png")]


# ============================================================================================= report section
def _f(v: float | None, fmt: str = ".3g") -> str:
    return "-" if v is None else format(v, fmt)


def _level_row(name: str, summary: Mapping[str, Any]) -> list[Any]:
    lv = summary["levels"]
    f, sy, t = lv["frame"], lv["systematic"], lv["total"]
    iv, ic = t.get("inside95_interval"), t.get("inside95_interval_clustered")
    return [name, summary["installations"], f"{_pct(f['consistent_fraction'])} (goal {_pct(f['goal'])})",
            f"{_f(f['pooled_mean_nees'])} in {_band(f['pooled_band'])}",
            f"{_f(sy['mean_nees'])} in {_band(sy['band_clustered'])}",
            f"{_f(t['mean_nees'])} in {_band(t['band_clustered'])}",
            f"{_pct(t.get('inside95'))} [{_f(iv and iv[0], '.3f')}, {_f(iv and iv[1], '.3f')}]; "
            f"[{_f(ic and ic[0], '.3f')}, {_f(ic and ic[1], '.3f')}]",
            _pct(summary["detection_rate"]), sum(summary["outliers"].values())]


def _paper_row(name: str, summary: Mapping[str, Any]) -> list[Any]:
    pm = summary["paper_model"]
    cells = []
    for level in ("frame", "systematic", "total"):
        v = pm.get(level)
        cells.append("-" if v is None else f"{v['factor']:.3g} {_band(v['interval'])}")
    return [name, *cells]


def _accuracy_rows(name: str, summary: Mapping[str, Any]) -> list[list[Any]]:
    acc = summary["accuracy"]
    unit = "m" if acc["by"] == "distance_m" else "deg"
    rows = []
    for b in acc["bands"]:
        if not b.get("fixes"):
            continue
        rows.append([name, f"{b['band'][0]:g}-{b['band'][1]:g} {unit}", b["fixes"], _f(b["position_rms_cm"]),
                     _f(b["heading_rms_deg"]), _f(b["bias_position_rms_cm"]), _f(b["spread_position_rms_cm"]),
                     _f(b.get("rms_over_crb_position")), _f(b.get("rms_over_crb_heading")),
                     _f(b.get("rms_over_bound_position")), _f(b.get("rms_over_bound_heading"))])
    return rows


def _pct(x: float | None) -> str:
    return "-" if x is None else f"{100.0 * x:.1f} %"


def _conclusion(name: str, summary: Mapping[str, Any]) -> str:
    lv = summary["levels"]
    f, sy, t = lv["frame"], lv["systematic"], lv["total"]
    met = [f.get("met"), sy.get("met"), t.get("met"), t.get("inside95_met")]
    words = "holds at every level" if all(met) else "misses " + ", ".join(
        n for n, ok in zip(("the frame level", "the systematic level", "the total level's NEES",
                            "the total level's 95 % coverage"), met, strict=True) if not ok)
    pm = summary["paper_model"].get("total")
    paper = ("" if pm is None else f" The paper's one-level model on the same fixes has a variance factor of "
             f"{pm['factor']:.3g} for a single fix ({'conservative' if pm['factor'] < 1 else 'optimistic'}).")
    return (f"{name}: the two-level model {words}: frame level consistent at {_pct(f['consistent_fraction'])} of "
            f"the groups, systematic mean NEES {_f(sy['mean_nees'])}, total mean NEES {_f(t['mean_nees'])} "
            f"(expected 3), truths inside the 95 % ellipse {_pct(t.get('inside95'))}.{paper}")


VARIANTS = (("overhead", {"calibration": "in_place"}), ("overhead", {"calibration": "on_stand"}),
            ("landmark", {"estimator": "sheet"}))
"""The campaigns of the report: both overhead calibration workflows and the landmark sheet estimator."""


def validation_section(ctx: Context) -> Section:
    """Small validation campaigns (:data:`SIZES`) of the two-level error models, per sensor and variant: the
    three levels, the paper's models' variance factors, accuracy by band, and the figures."""
    from experiments.campaign.runner import CampaignSpec, run_campaign

    size = SIZES["quick" if ctx.quick else "full"]
    executor, workers = ("serial", None) if ctx.quick else ("process", 2)
    section = Section("validation", "Validation campaigns: do the predicted covariances hold?")
    section.paragraphs.append(
        f"For each sensor, {size['installations']} installations drawn from the scenario's tolerances (the true "
        f"world the testbed renders; the pipelines know only the nominal design and calibrate it) x "
        f"{size['poses']} nominal poses over the working area x {size['trials']} trials (a fresh frame with new "
        "sensor noise and illumination; the robot stands at the pose), the real pipeline, and its reported "
        "covariance split into a per-frame and a systematic part (docs/error-model.md). The frame level judges "
        "each group's scatter about its own mean against C_frame; the systematic level the groups' means against "
        "C_sys + C_frame / N; the total level single fixes against the reported covariance, with the band of the "
        "installations' means (the poses of one installation share its errors). These report-sized campaigns "
        "give wide bands; the README quotes full-size runs of `vispos validate` (10 installations x 30 poses x "
        "50 trials).")
    data: dict[str, Any] = {"size": size, "executor": executor, "campaigns": {}}
    levels, paper, accuracy = [], [], []
    for sensor, variant in VARIANTS:
        name = f"{sensor} ({next(iter(variant.values()))})"
        key = f"{sensor}_{next(iter(variant.values()))}"
        seed = int(ctx.rng(f"validation/{key}").integers(2 ** 31))
        out = ctx.out_dir / "validation" / key
        spec = CampaignSpec(sensor, ctx.scenario.source, size["poses"], size["trials"], seed, size["installations"],
                            **variant)
        summary = run_campaign(spec, out, executor=executor, workers=workers, force=True)
        captions = {"levels": f"{name}: the three levels. Left, each (installation, pose) group's scatter about its "
                              "own mean against C_frame, with its chi-square 95 % band, coloured by verdict; middle, "
                              "the groups' mean errors against C_sys + C_frame / N (chi2(3) 95 % quantile dashed), "
                              "coloured by installation; right, one fix per group against its reported covariance, "
                              "with the chi2(3) density.",
                    "ellipses": f"{name}: at every nominal pose, the reported 95 % position ellipse (mean over the "
                                "fixes, green) and the paper's (dashed), with one fix's error per installation "
                                "(orange), all magnified by the stated factor."}
        for p in summary.get("figures", []):
            rel = Path(p).relative_to(ctx.out_dir).as_posix()
            section.figures.append(Figure(rel, captions[Path(p).stem.split("_", 1)[1]]))
        levels.append(_level_row(name, summary))
        paper.append(_paper_row(name, summary))
        accuracy += _accuracy_rows(name, summary)
        section.paragraphs.append(_conclusion(name, summary))
        data["campaigns"][key] = {"levels": summary["levels"], "paper_model": summary["paper_model"],
                                  "accuracy": summary["accuracy"], "seed": seed, "run": summary.get("run"),
                                  "out_dir": out.relative_to(ctx.out_dir).as_posix()}
    section.tables.append(Table("The two-level model at each level (verdict bands: frame, chi-square; systematic and "
                                "total, clustered by installation).",
                                ["campaign", "installations", "frame: groups consistent", "frame: pooled mean NEES",
                                 "systematic: mean NEES", "total: mean NEES",
                                 "total: inside 95 % [Clopper-Pearson]; [clustered]",
                                 "detected", "outliers"], levels))
    section.tables.append(Table("The paper's one-level models on the same fixes: variance factor (mean NEES / 3; < 1 "
                                "conservative, > 1 optimistic) with its 95 % interval, per level.",
                                ["campaign", "frame", "systematic (group means vs C / N)", "total (single fixes)"],
                                paper))
    section.tables.append(Table("Accuracy by band: RMS position and heading error, the RMS of the groups' mean errors "
                                "(bias) and of the deviations from them (spread), the RMS over the per-frame "
                                "prediction (for the sheet estimator the Cramer-Rao bound of one frame in a known "
                                "installation) and over the bound for a user who does not know the installation "
                                "(the per-frame bound plus the systematic prediction, the hybrid Cramer-Rao bound "
                                "where the installation's errors act as a pose change; docs/error-model.md).",
                                ["campaign", "band", "fixes", "position RMS (cm)", "heading RMS (deg)",
                                 "bias RMS (cm)", "spread RMS (cm)", "RMS / CRB position", "RMS / CRB heading",
                                 "RMS / bound position", "RMS / bound heading"],
                                accuracy))
    section.data = data
    return section
