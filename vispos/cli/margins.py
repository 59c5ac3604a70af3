"""``vispos validate margins``: combine validation campaigns into the fix margins ``vispos plan`` uses.

``vispos validate margins SUMMARY [SUMMARY ...] --out FILE``: each ``summary.json`` of a ``vispos validate
overhead|landmark`` campaign holds ``fix_margins``, the quantiles of how much larger than predicted the
covariances its pipeline reported came out (:mod:`vispos.studies.campaign.margins`); this writes one
:class:`planning.risk.FixMargins` file with a table per sensor and where each came from. The shipped
``assets/calibration/lab/fix_margins.json`` was made so (docs/planning.md). Exit 0, or 2 naming the file and key
for a summary that is missing, not a campaign's, without margins, or a second one of the same sensor.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from planning.risk import FORMAT, VERSION, FixMargins
from vision.atomic import write_files_atomically
from vision.jsonable import read_json
from vispos.files import ensure_parent, json_bytes

__all__ = ["add_parser", "margins_command", "read_summary"]


def add_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Register ``margins`` under ``validate`` (``func`` = :func:`margins_command`)."""
    p = subparsers.add_parser(
        "margins",
        help="combine campaigns' summaries into the fix margins of chance-constrained plans",
        description="Read the fix_margins of each campaign's summary.json (one per sensor) and write the file "
        "`vispos plan --margins` reads.",
    )
    p.add_argument("summaries", nargs="+", metavar="SUMMARY", help="summary.json of a validation campaign")
    p.add_argument("--out", metavar="FILE", required=True, help="fix margins file to write (JSON)")
    p.set_defaults(func=margins_command)
    return p


def read_summary(path: str | Path) -> tuple[str, dict[str, Any], dict[str, Any], dict[str, Any] | None]:
    """``(sensor, fix margins table, source, detection by band or None)`` of a campaign's summary.json;
    ValueError naming the file and key."""
    p = Path(path)
    s = read_json(p, "the campaign summary")
    sensor = s.get("sensor") if isinstance(s, dict) else None
    if sensor not in ("overhead", "landmark"):
        raise ValueError(f"{p}: not a validation campaign's summary (key 'sensor')")
    table = s.get("fix_margins")
    if not isinstance(table, dict):
        raise ValueError(f"{p}: no 'fix_margins' (a campaign with too few detected fixes, or made before them)")
    run = s.get("run") or {}
    source = {
        "installations": s.get("installations"),
        "calibration": s.get("calibration"),
        "estimator": s.get("estimator"),
        "trials": run.get("trials"),
        "fixes": table.get("n"),
    }
    manifest = p.with_name("manifest.json")
    if manifest.is_file():  # the campaign's folder: its manifest documents the source further
        m = read_json(manifest, "the campaign manifest")
        if isinstance(m, dict):
            option = (
                f" --calibration {m.get('calibration')}"
                if sensor == "overhead"
                else f" --estimator {m.get('estimator')}"
            )
            source.update(
                seed=m.get("seed"),
                scenario=m.get("scenario_name"),
                command=f"vispos validate {sensor} --installations {m.get('n_installations')} --poses "
                f"{m.get('n_poses')} --trials {m.get('n_trials')} --seed {m.get('seed')}{option}",
            )
    detection = s.get("detection")
    return sensor, table, source, detection if isinstance(detection, dict) else None


def margins_command(args: argparse.Namespace) -> int:
    """Handler of ``validate margins`` (module docstring)."""
    tables: dict[str, Any] = {}
    sources: dict[str, Any] = {}
    success: dict[str, Any] = {}
    for path in args.summaries:
        sensor, table, source, detection = read_summary(path)
        if sensor in tables:
            raise ValueError(f"{path}: a second {sensor} campaign (one summary per sensor)")
        tables[sensor] = table
        sources[sensor] = source
        if detection is not None:
            success[sensor] = detection
    margins = FixMargins.from_dict(
        {"format": FORMAT, "version": VERSION, "tables": tables, "source": sources, "success": success or None}
    )
    out = Path(args.out)
    ensure_parent(out)
    write_files_atomically([(out, json_bytes(margins.to_dict()))])
    parts = [
        f"{sensor} x{margins.factor(sensor, 0.99):.3f} at 99 % ({table['n']} fixes)" for sensor, table in tables.items()
    ]
    print(f"fix margins: {'; '.join(parts)} -> {out}")
    return 0
