"""``vispos frames check``: render a golden set's frames again, run the pipelines again, and say what moved.

Three reports, kept apart (``docs/golden-frames.md``):

* renderer drift -- each frame rendered again from its recipe (:mod:`vispos.studies.golden.frames`) against the
  stored PNG, on the decoded pixels: identical or not, the fraction of pixels that changed and the largest
  change (skipped with ``frames_only``);
* pipeline drift -- the pipelines' outputs now (on the frames rendered again, or on the stored ones with
  ``frames_only``) against the recorded outputs, per quantity beyond its tolerance
  (:mod:`vispos.studies.golden.tolerances`, :func:`vispos.studies.golden.compare.drift`), reason codes included;
* accuracy against the ground truth, recorded and now (:func:`vispos.studies.golden.compare.accuracy_summary`).

The set is within tolerance when no frame and no output moved beyond its tolerance. With ``detector`` (a user's
function, :func:`vispos.studies.golden.pipelines.load_detector`) the outputs are that detector's: how they differ
from the recorded outputs of the paper's pipelines is reported, but is not drift; only the renderer's drift
counts then.
"""

from __future__ import annotations

import fnmatch
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from sim.scenario import loads_scenario
from vispos.progress import progress
from vispos.studies.golden import frames as gf
from vispos.studies.golden.compare import accuracy, accuracy_summary, drift, target
from vispos.studies.golden.manifest import package_versions, read_images, read_manifest, sha256
from vispos.studies.golden.pipelines import Contexts, Detector, OurPipelines, load_detector, run_detector
from vispos.studies.golden.tolerances import load_tolerances

__all__ = ["check_set", "format_report", "pixel_drift", "set_scenario"]


def pixel_drift(stored: np.ndarray, now: np.ndarray) -> dict[str, Any]:
    """``{"identical", "changed_fraction", "max_change"}`` of image ``now`` against ``stored`` (a pixel changed
    when any of its channels did; an image of another shape changed everywhere)."""
    if stored.shape != now.shape or stored.dtype != now.dtype:
        return {"identical": False, "changed_fraction": 1.0, "max_change": 255, "note": f"shape {now.shape}"}
    diff = np.abs(stored.astype(np.int16) - now.astype(np.int16))
    changed = diff.reshape(diff.shape[0], diff.shape[1], -1).max(axis=2)
    return {
        "identical": not changed.any(),
        "changed_fraction": float(np.count_nonzero(changed) / changed.size),
        "max_change": int(changed.max()),
    }


def set_scenario(folder: Path, manifest: Mapping[str, Any]) -> Any:
    """The scenario of the set in ``folder`` (its ``scenario.toml``, checked against the manifest's sha256)."""
    path = folder / manifest["scenario"]["file"]
    raw = path.read_bytes()
    if sha256(raw) != manifest["scenario"]["sha256"]:
        raise ValueError(f"{path}: sha256 does not match the manifest (the set's scenario was changed)")
    return loads_scenario(raw.decode("utf-8"), str(path))


def _selected(frames: Sequence[Mapping[str, Any]], only: Sequence[str] | None) -> tuple[list[dict], set[str]]:
    """The frames matching the glob patterns ``only`` (all without), and the ids of those and their sources."""
    chosen = [f for f in frames if only is None or any(fnmatch.fnmatchcase(f["id"], p) for p in only)]
    if not chosen:
        raise ValueError(f"--only {' '.join(only or [])}: no frame of the set matches")
    by_id = {f["id"]: f for f in frames}
    needed = set()
    for f in chosen:
        while f is not None:
            needed.add(f["id"])
            derive = f["recipe"].get("derive")
            f = by_id[derive["from"]] if derive else None
    return [dict(f) for f in chosen], needed


def _render_again(
    scenario: Any, frames: Sequence[Mapping[str, Any]], needed: set[str]
) -> dict[str, dict[str, np.ndarray]]:
    """The images of every frame in ``needed``, rendered or derived again from their recipes."""
    from sim.testbed import Testbed

    images: dict[str, dict[str, np.ndarray]] = {}
    by_id = {f["id"]: f for f in frames}
    todo = [f for f in frames if f["id"] in needed]
    with Testbed(scenario) as testbed:
        state = gf.start_state(testbed)
        for f in progress(todo, desc="frames check: render", unit="frame"):
            recipe = f["recipe"]
            if "derive" in recipe:
                d = recipe["derive"]
                images[f["id"]] = gf.derive(d["transform"], images[d["from"]], by_id[d["from"]]["truth"], d["seed"])
            elif f["kind"] == "overhead":
                r = recipe["render"]
                pair = gf.render_pair(testbed, state, r["camera"], r["robot"], r["pose"], r["seed"], r["roi"])
                images[f["id"]] = {"on": pair.on, "off": pair.off}
            else:
                r = recipe["render"]
                images[f["id"]] = {"frame": gf.render_view(testbed, state, r["robot"], r["pose"], r["seed"])[0]}
    return images


def _within(stats: Mapping[str, Any], tolerances: Mapping[str, float]) -> bool:
    return (
        stats["changed_fraction"] <= tolerances["pixels_changed_fraction"]
        and stats["max_change"] <= tolerances["pixel_change_max"]
    )


def check_set(
    folder: str | Path,
    *,
    tolerance_file: str | Path | None = None,
    frames_only: bool = False,
    detector: str | None = None,
    only: Sequence[str] | None = None,
) -> dict[str, Any]:
    """Check the golden set in ``folder`` (module docstring): the report as a JSON-ready dict, with ``ok`` (within
    tolerance). ``only``: glob patterns of frame ids to check (their source frames are rendered too). ValueError /
    OSError for a missing or corrupt set, tolerance file or detector."""
    t0 = time.perf_counter()
    folder = Path(folder)
    manifest = read_manifest(folder)
    tolerances = load_tolerances(tolerance_file)
    run: Detector = OurPipelines() if detector is None else load_detector(detector)
    scenario = set_scenario(folder, manifest)
    chosen, needed = _selected(manifest["frames"], only)
    stored = {f["id"]: read_images(folder, manifest, f) for f in manifest["frames"] if f["id"] in needed}
    now = stored if frames_only else _render_again(scenario, manifest["frames"], needed)
    contexts = Contexts(scenario)
    rows, renderer_rows, pipeline_rows = [], [], []
    acc_recorded, acc_now = [], []
    for f in progress(chosen, desc="frames check: pipelines", unit="frame"):
        fid, kind, truth = f["id"], f["kind"], f["truth"]
        rendered = None
        if not frames_only:
            rendered = []
            for name, file in f["files"].items():
                stats = {"image": name, "file": file, **pixel_drift(stored[fid][name], now[fid][name])}
                rendered.append(stats)
                if not _within(stats, tolerances):
                    renderer_rows.append({"frame": fid, **stats})
        output = run_detector(run, kind, now[fid], contexts(fid, kind, f["inputs"]))
        rec_t, now_t = target(kind, f["outputs"], truth), target(kind, output, truth)
        moved = drift(rec_t, now_t, tolerances)
        pipeline_rows += [{"frame": fid, **m} for m in moved]
        a_rec, a_now = accuracy(rec_t, truth), accuracy(now_t, truth)
        acc_recorded.append((kind, a_rec))
        acc_now.append((kind, a_now))
        rows.append(
            {
                "id": fid,
                "kind": kind,
                "case": f["case"],
                "renderer": rendered,
                "moved": moved,
                "accuracy_recorded": a_rec,
                "accuracy_now": a_now,
                "output": output,
            }
        )
    renderer_ok = not renderer_rows
    pipeline_ok = detector is not None or not pipeline_rows
    files = sum(len(r["renderer"]) for r in rows if r["renderer"] is not None)
    return {
        "set": manifest.get("set"),
        "folder": str(folder),
        "mode": "frames_only" if frames_only else "rendered_again",
        "detector": "ours" if detector is None else detector,
        "frames": len(rows),
        "tolerances": tolerances,
        "packages": {"recorded": manifest.get("packages"), "now": package_versions()},
        "renderer": {
            "checked": None if frames_only else files,
            "identical": None if frames_only else sum(s["identical"] for r in rows for s in r["renderer"] or []),
            "beyond_tolerance": renderer_rows,
        },
        "pipeline": {"counts_as_drift": detector is None, "beyond_tolerance": pipeline_rows},
        "accuracy": {"recorded": accuracy_summary(acc_recorded), "now": accuracy_summary(acc_now)},
        "per_frame": rows,
        "ok": renderer_ok and pipeline_ok,
        "seconds": round(time.perf_counter() - t0, 2),
    }


def _fmt(value: Any) -> str:
    if value is None:
        return "-"
    if isinstance(value, float):
        return f"{value:.6g}"
    if isinstance(value, list):
        return "[" + ", ".join(_fmt(v) for v in value) + "]"
    return str(value)


def _table(header: Sequence[str], rows: Sequence[Sequence[Any]]) -> list[str]:
    cells = [list(header), *[[_fmt(c) for c in r] for r in rows]]
    widths = [max(len(r[i]) for r in cells) for i in range(len(header))]
    return ["  " + "  ".join(c.ljust(w) for c, w in zip(r, widths, strict=True)).rstrip() for r in cells]


def _scaled(value: float | None, scale: float) -> float | None:
    return None if value is None else value * scale


def format_report(report: Mapping[str, Any]) -> str:
    """The human-readable table of a :func:`check_set` report."""
    mode = "stored frames (--frames-only)" if report["mode"] == "frames_only" else "frames rendered again"
    lines = [
        f"frames check {report['folder']}: {report['frames']} frames of set {report['set']!r}, {mode}, "
        f"detector {report['detector']}, {report['seconds']:.1f} s"
    ]
    packages = report["packages"]
    changed = [
        f"{k} {packages['recorded'].get(k)} -> {v}"
        for k, v in packages["now"].items()
        if packages["recorded"] and packages["recorded"].get(k) != v
    ]
    if changed:
        lines.append("packages changed since the recording: " + ", ".join(changed))
    ren = report["renderer"]
    if ren["checked"] is None:
        lines.append("renderer drift: not checked (--frames-only)")
    else:
        lines.append(f"renderer drift: {ren['identical']}/{ren['checked']} images identical")
        if ren["beyond_tolerance"]:
            rows = [
                [r["frame"], r["image"], 100.0 * r["changed_fraction"], r["max_change"]]
                for r in ren["beyond_tolerance"]
            ]
            lines += _table(["frame", "image", "pixels changed (%)", "largest change"], rows)
    pipe = report["pipeline"]
    title = "pipeline drift" if pipe["counts_as_drift"] else "against the recorded outputs of our pipelines"
    if not pipe["beyond_tolerance"]:
        lines.append(f"{title}: no output moved beyond its tolerance")
    else:
        lines.append(f"{title}: {len(pipe['beyond_tolerance'])} quantities beyond tolerance")
        rows = [
            [r["frame"], r["quantity"], r["recorded"], r["now"], r["change"], r["tolerance"]]
            for r in pipe["beyond_tolerance"]
        ]
        lines += _table(["frame", "quantity", "recorded", "now", "change", "tolerance"], rows)
    lines.append("accuracy against the ground truth:")
    acc_rows = []
    for kind, rec in report["accuracy"]["recorded"].items():
        cur = report["accuracy"]["now"][kind]
        acc_rows += [
            [f"{kind} fixes", f"{rec['fixes']}/{rec['frames']}", f"{cur['fixes']}/{cur['frames']}"],
            [f"{kind} position RMS (mm)", _scaled(rec["position_rms_m"], 1e3), _scaled(cur["position_rms_m"], 1e3)],
            [f"{kind} position max (mm)", _scaled(rec["position_max_m"], 1e3), _scaled(cur["position_max_m"], 1e3)],
            [f"{kind} heading RMS (mrad)", _scaled(rec["heading_rms_rad"], 1e3), _scaled(cur["heading_rms_rad"], 1e3)],
            [f"{kind} points RMS (px)", rec["points_rms_px"], cur["points_rms_px"]],
            [
                f"{kind} adversarial refused",
                f"{rec['refused']}/{rec['must_refuse']}",
                f"{cur['refused']}/{cur['must_refuse']}",
            ],
        ]
    lines += _table(["", "recorded", "now"], acc_rows)
    lines.append("result: within tolerance" if report["ok"] else "result: DRIFT beyond tolerance")
    return "\n".join(lines)
