"""The report section of the validation campaigns (``vispos reproduce``): small campaigns of each sensor and
variant (:data:`VARIANTS`) through :func:`vispos.studies.campaign.runner.run_campaign`, their three levels, the
paper's models' variance factors, accuracy by band and the campaigns' figures
(:mod:`vispos.report.campaign`)."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

from vispos.report.campaign import campaign_figures, format_band, format_number
from vispos.report.context import Context
from vispos.report.html import Claim, Figure, Section, Table
from vispos.studies.campaign.runner import CampaignSpec, run_campaign

__all__ = ["GOAL_SIZE", "SIZES", "VARIANTS", "validation_section"]

SIZES = {"quick": {"installations": 1, "poses": 2, "trials": 4}, "full": {"installations": 2, "poses": 8, "trials": 10}}
"""Campaign size per sensor in ``vispos reproduce`` (``--quick``, serial; default, a 2-worker process pool). Each
installation calibrates the overhead cameras it uses (~40 s each here)."""


def _level_row(name: str, summary: Mapping[str, Any]) -> list[Any]:
    lv = summary["levels"]
    f, sy, t = lv["frame"], lv["systematic"], lv["total"]
    iv, ic = t.get("inside95_interval"), t.get("inside95_interval_clustered")
    return [
        name,
        summary["installations"],
        f"{_pct(f['consistent_fraction'])} (goal {_pct(f['goal'])})",
        f"{format_number(f['pooled_mean_nees'])} in {format_band(f['pooled_band'])}",
        f"{format_number(sy['mean_nees'])} in {format_band(sy['band_clustered'])}",
        f"{format_number(t['mean_nees'])} in {format_band(t['band_clustered'])}",
        f"{_pct(t.get('inside95'))} [{format_number(iv and iv[0], '.3f')}, {format_number(iv and iv[1], '.3f')}]; "
        f"[{format_number(ic and ic[0], '.3f')}, {format_number(ic and ic[1], '.3f')}]",
        _pct(summary["detection_rate"]),
        sum(summary["outliers"].values()),
    ]


def _paper_row(name: str, summary: Mapping[str, Any]) -> list[Any]:
    pm = summary["paper_model"]
    cells = []
    for level in ("frame", "systematic", "total"):
        v = pm.get(level)
        cells.append("-" if v is None else f"{v['factor']:.3g} {format_band(v['interval'])}")
    return [name, *cells]


def _accuracy_rows(name: str, summary: Mapping[str, Any]) -> list[list[Any]]:
    acc = summary["accuracy"]
    unit = "m" if acc["by"] == "distance_m" else "deg"
    rows = []
    for b in acc["bands"]:
        if not b.get("fixes"):
            continue
        keys = (
            "position_rms_cm",
            "heading_rms_deg",
            "bias_position_rms_cm",
            "spread_position_rms_cm",
            "rms_over_crb_position",
            "rms_over_crb_heading",
            "rms_over_bound_position",
            "rms_over_bound_heading",
        )
        rows.append(
            [name, f"{b['band'][0]:g}-{b['band'][1]:g} {unit}", b["fixes"], *(format_number(b.get(k)) for k in keys)]
        )
    return rows


def _pct(x: float | None) -> str:
    return "-" if x is None else f"{100.0 * x:.1f} %"


def _conclusion(name: str, summary: Mapping[str, Any]) -> str:
    lv = summary["levels"]
    f, sy, t = lv["frame"], lv["systematic"], lv["total"]
    met = [f.get("met"), sy.get("met"), t.get("met"), t.get("inside95_met")]
    names = ("the frame level", "the systematic level", "the total level's NEES", "the total level's 95 % coverage")
    open_ = [n for n, level in zip(names[1:3], (sy, t), strict=True) if level.get("verdict") == "inconclusive"]
    missed = [n for n, ok in zip(names, met, strict=True) if not ok and n not in open_]
    words = (
        "misses " + ", ".join(missed)
        if missed
        else "holds at every level it can judge"
        if open_
        else "holds at every level"
    )
    if open_:
        words += (
            f" ({' and '.join(open_)} inconclusive: {summary['installations']} installations disagree too much "
            "for their mean to be tested)"
        )
    pm = summary["paper_model"].get("total")
    paper = (
        ""
        if pm is None
        else f" The paper's one-level model on the same fixes has a variance factor of "
        f"{pm['factor']:.3g} for a single fix ({'conservative' if pm['factor'] < 1 else 'optimistic'})."
    )
    return (
        f"{name}: the two-level model {words}: frame level consistent at {_pct(f['consistent_fraction'])} of "
        f"the groups, systematic mean NEES {format_number(sy['mean_nees'])}, "
        f"total mean NEES {format_number(t['mean_nees'])} "
        f"(expected 3), truths inside the 95 % ellipse {_pct(t.get('inside95'))}.{paper}"
    )


GOAL_SIZE = {"installations": 10, "poses": 30, "trials": 50}
"""The campaign size at which the consistency goals are judged (``vispos validate``, quoted in the README)."""


def _claims(name: str, summary: Mapping[str, Any], size: Mapping[str, int]) -> list[Claim]:
    """The summary's rows of one campaign: each level with its verdict. A campaign smaller than
    :data:`GOAL_SIZE` reports its levels without judging the goals (with two installations the clustered bands
    reach below zero: nothing can be concluded from them)."""
    lv = summary["levels"]
    f, sy, t = lv["frame"], lv["systematic"], lv["total"]
    iv = t.get("inside95_interval_clustered")
    judged = all(size[k] >= v for k, v in GOAL_SIZE.items())
    of_size = f"{size['installations']} x {size['poses']} x {size['trials']}"
    goal = (
        ""
        if judged
        else f" (judged at {GOAL_SIZE['installations']} x {GOAL_SIZE['poses']} x "
        f"{GOAL_SIZE['trials']}; this run {of_size})"
    )

    def verdict(met: bool | None) -> bool | None:
        return met if judged else None

    def mean(level: Mapping[str, Any]) -> str:
        return (
            f"{format_number(level['mean_nees'])} ({level.get('verdict')}, clustered band "
            f"{format_band(level['band_clustered'])})"
        )

    return [
        Claim(
            f"{name}: frame level, groups consistent",
            _pct(f["consistent_fraction"]),
            f">= {_pct(f['goal'])}{goal}",
            verdict(f.get("met")),
        ),
        Claim(
            f"{name}: systematic level, mean NEES", mean(sy), f"inside the clustered band{goal}", verdict(sy.get("met"))
        ),
        Claim(
            f"{name}: total level, mean NEES of single fixes",
            mean(t),
            f"inside the clustered band{goal}",
            verdict(t.get("met")),
        ),
        Claim(
            f"{name}: truths inside the reported 95 % ellipse",
            f"{_pct(t.get('inside95'))}, clustered interval {format_band(iv)}",
            f"interval contains 95 %{goal}",
            verdict(t.get("inside95_met")),
        ),
    ]


VARIANTS = (
    ("overhead", {"calibration": "in_place"}),
    ("overhead", {"calibration": "on_stand"}),
    ("landmark", {"estimator": "sheet"}),
)
"""The campaigns of the report: both overhead calibration workflows and the landmark sheet estimator."""


def validation_section(ctx: Context) -> Section:
    """Small validation campaigns (:data:`SIZES`) of the two-level error models, per sensor and variant: the
    three levels, the paper's models' variance factors, accuracy by band, and the figures."""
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
        "50 trials)."
    )
    data: dict[str, Any] = {"size": size, "executor": executor, "campaigns": {}}
    levels, paper, accuracy = [], [], []
    for sensor, variant in VARIANTS:
        name = f"{sensor} ({next(iter(variant.values()))})"
        key = f"{sensor}_{next(iter(variant.values()))}"
        seed = int(ctx.rng(f"validation/{key}").integers(2**31))
        out = ctx.out_dir / "validation" / key
        spec = CampaignSpec(
            sensor, ctx.scenario.source, size["poses"], size["trials"], seed, size["installations"], **variant
        )
        summary = run_campaign(spec, out, executor=executor, workers=workers, force=True, figures=campaign_figures)
        captions = {
            "levels": f"{name}: the three levels. Left, each (installation, pose) group's scatter about its "
            "own mean against C_frame, with its chi-square 95 % band, coloured by verdict; middle, "
            "the groups' mean errors against C_sys + C_frame / N (chi2(3) 95 % quantile dashed), "
            "coloured by installation; right, one fix per group against its reported covariance, "
            "with the chi2(3) density.",
            "ellipses": f"{name}: at every nominal pose, the reported 95 % position ellipse (mean over the "
            "fixes, green) and the paper's (dashed), with one fix's error per installation "
            "(orange), all magnified by the stated factor.",
        }
        for p in summary.get("figures", []):
            rel = Path(p).relative_to(ctx.out_dir).as_posix()
            section.figures.append(Figure(rel, captions[Path(p).stem.split("_", 1)[1]]))
        levels.append(_level_row(name, summary))
        paper.append(_paper_row(name, summary))
        accuracy += _accuracy_rows(name, summary)
        section.paragraphs.append(_conclusion(name, summary))
        section.claims += _claims(name, summary, size)
        data["campaigns"][key] = {
            "levels": summary["levels"],
            "paper_model": summary["paper_model"],
            "accuracy": summary["accuracy"],
            "seed": seed,
            "run": summary.get("run"),
            "out_dir": out.relative_to(ctx.out_dir).as_posix(),
        }
    section.tables.append(
        Table(
            "The two-level model at each level (verdict bands: frame, chi-square; systematic and "
            "total, clustered by installation).",
            [
                "campaign",
                "installations",
                "frame: groups consistent",
                "frame: pooled mean NEES",
                "systematic: mean NEES",
                "total: mean NEES",
                "total: inside 95 % [Clopper-Pearson]; [clustered]",
                "detected",
                "outliers",
            ],
            levels,
        )
    )
    section.tables.append(
        Table(
            "The paper's one-level models on the same fixes: variance factor (mean NEES / 3; < 1 "
            "conservative, > 1 optimistic) with its 95 % interval, per level.",
            ["campaign", "frame", "systematic (group means vs C / N)", "total (single fixes)"],
            paper,
        )
    )
    section.tables.append(
        Table(
            "Accuracy by band: RMS position and heading error, the RMS of the groups' mean errors "
            "(bias) and of the deviations from them (spread), the RMS over the per-frame "
            "prediction (for the sheet estimator the Cramer-Rao bound of one frame in a known "
            "installation) and over the bound for a user who does not know the installation "
            "(the per-frame bound plus the systematic prediction, the hybrid Cramer-Rao bound "
            "where the installation's errors act as a pose change; docs/error-model.md).",
            [
                "campaign",
                "band",
                "fixes",
                "position RMS (cm)",
                "heading RMS (deg)",
                "bias RMS (cm)",
                "spread RMS (cm)",
                "RMS / CRB position",
                "RMS / CRB heading",
                "RMS / bound position",
                "RMS / bound heading",
            ],
            accuracy,
        )
    )
    section.data = data
    return section
