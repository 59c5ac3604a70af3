"""A small report model for ``vispos reproduce``: sections of text, figures (PNG files) and tables.

:meth:`Report.write` writes ``report.html`` (self-contained apart from the PNG files beside it: inline
CSS, a table of contents, captions, the generation time, the vispos version, the scenario path and the
wall time of each section) and ``report.json`` (the same content as data), each atomically (temporary
file + ``os.replace``). Every text is HTML-escaped; in paragraphs only `code` spans (backticks) are
formatted. Figure paths are relative to the report folder.
"""

from __future__ import annotations

import html
import json
import math
import re
from dataclasses import asdict, dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np

from vision.atomic import write_files_atomically
from vision.jsonable import jsonable
from vispos import version

__all__ = ["Claim", "Figure", "Report", "Section", "Table", "conclusion"]


@dataclass(frozen=True)
class Figure:
    """A PNG file (path relative to the report folder) with its caption."""

    path: str
    caption: str


@dataclass(frozen=True)
class Table:
    """A table: caption, column names (with units) and rows of cells (numbers or text)."""

    caption: str
    columns: list[str]
    rows: list[list[Any]]


@dataclass(frozen=True)
class Claim:
    """One of the project's claims as a section measured it, for the report's summary: what is claimed, the
    measured value and the goal (as text), and whether the goal was met (None: measured, no goal to judge)."""

    claim: str
    measured: str
    goal: str
    met: bool | None


@dataclass
class Section:
    """One part of the report, built by one section builder; ``claims`` go to the summary at the top and make the
    section's conclusion (:func:`conclusion`), ``data`` carries extra JSON-ready results and ``wall_s`` the
    builder's wall time (set by the runner)."""

    key: str
    title: str
    paragraphs: list[str] = field(default_factory=list)
    figures: list[Figure] = field(default_factory=list)
    tables: list[Table] = field(default_factory=list)
    data: dict[str, Any] = field(default_factory=dict)
    wall_s: float | None = None
    claims: list[Claim] = field(default_factory=list)


def conclusion(section: Section) -> str:
    """The section's conclusion, computed from its claims: how many of its goals are met, each missed one with
    what was measured against its goal, and the measurements without a goal; empty for a section without claims."""
    judged = [c for c in section.claims if c.met is not None]
    missed = [c for c in judged if not c.met]
    free = [c for c in section.claims if c.met is None]
    parts = []
    if judged and not missed:
        parts.append("Its one goal is met." if len(judged) == 1 else f"All {len(judged)} goals it judges are met.")
    elif judged:
        parts.append(
            f"{len(judged) - len(missed)} of the {len(judged)} goals it judges are met; missed: "
            + "; ".join(f"{c.claim}: {c.measured} (goal {c.goal})" for c in missed)
            + "."
        )
    if free:
        parts.append(f"Measured without a goal: {'; '.join(f'{c.claim}: {c.measured}' for c in free)}.")
    return " ".join(parts)


def _cell(value: Any) -> str:
    if isinstance(value, float | np.floating):
        return "&ndash;" if not math.isfinite(value) else f"{value:.4g}"
    return html.escape(str(value))


def _paragraph(text: str) -> str:
    return re.sub(r"`([^`]+)`", r"<code>\1</code>", html.escape(text))


def _png_size(path: Path) -> tuple[int, int] | None:
    """(width, height) from a PNG header, None when the file is missing or not a PNG."""
    try:
        with open(path, "rb") as f:
            head = f.read(24)
    except OSError:
        return None
    if len(head) < 24 or head[:8] != b"\x89PNG\r\n\x1a\n":
        return None
    return int.from_bytes(head[16:20], "big"), int.from_bytes(head[20:24], "big")


CSS = """body{font-family:system-ui,-apple-system,Segoe UI,Helvetica,Arial,sans-serif;max-width:1100px;margin:2em auto;
padding:0 1em;color:#222;line-height:1.45}h1{margin-bottom:.2em}.meta{color:#555;font-size:.9em}
nav{background:#f4f4f6;padding:.6em 1.2em;border-radius:6px}section{margin-top:2.2em;border-top:1px solid #ddd}
.wall{color:#777;font-size:.85em}.figs{display:flex;flex-wrap:wrap;gap:1em}
figure{margin:0;flex:1 1 460px;max-width:100%}figure.wide{flex-basis:100%}
figure img{max-width:100%;border:1px solid #ccc}
.conclusion{background:#f4f4f6;padding:.5em .8em;border-left:4px solid #889}
.scroll{overflow-x:auto;max-width:100%}.met{background:#e3f4e8}.missed{background:#fbe3e1}.open{background:#f4f4f6}
td.text{text-align:left}
figcaption{font-size:.85em;color:#444;max-width:660px}
table{border-collapse:collapse;margin:1em 0;font-size:.9em}caption{text-align:left;font-weight:600;padding:.3em 0}
th,td{border:1px solid #ccc;padding:.25em .6em;text-align:right}th{background:#f0f0f3}
code{background:#f4f4f6;padding:0 .2em}"""


class Report:
    """The report of one run: a title, the scenario it used, run metadata and ordered sections."""

    def __init__(self, title: str, scenario_source: str, meta: dict[str, Any] | None = None) -> None:
        self.title = title
        self.scenario_source = scenario_source
        self.meta = dict(meta or {})
        self.sections: list[Section] = []
        self.generated_at = datetime.now(UTC).isoformat(timespec="seconds")
        self.version = version()

    def add_section(self, section: Section) -> None:
        """Append a section (keys must be unique: they are the HTML anchors)."""
        if any(s.key == section.key for s in self.sections):
            raise ValueError(f"duplicate report section key {section.key!r}")
        self.sections.append(section)

    def summary(self) -> list[dict[str, Any]]:
        """Every section's claims in report order (``section`` = its key), and a missed claim for each section
        whose builder failed (its title ends in "FAILED")."""
        rows = []
        for s in self.sections:
            if s.title.endswith("FAILED"):
                rows.append(
                    {
                        "section": s.key,
                        "claim": f"section {s.key.removesuffix('-failed')} built",
                        "measured": "failed (traceback in its section)",
                        "goal": "built",
                        "met": False,
                    }
                )
            rows += [{"section": s.key, **asdict(c)} for c in s.claims]
        return rows

    def to_dict(self, out_dir: Path | None = None) -> dict[str, Any]:
        """The report as JSON-ready data (figure sizes read from the PNGs in ``out_dir``, if given)."""
        sections = []
        for s in self.sections:
            figures = []
            for fig in s.figures:
                size = _png_size(out_dir / fig.path) if out_dir is not None else None
                figures.append(
                    {
                        "path": fig.path,
                        "caption": fig.caption,
                        "width_px": size[0] if size else None,
                        "height_px": size[1] if size else None,
                    }
                )
            sections.append(
                {
                    "key": s.key,
                    "title": s.title,
                    "wall_s": s.wall_s,
                    "conclusion": conclusion(s),
                    "paragraphs": s.paragraphs,
                    "figures": figures,
                    "tables": [{"caption": t.caption, "columns": t.columns, "rows": t.rows} for t in s.tables],
                    "data": s.data,
                }
            )
        return jsonable(
            {
                "title": self.title,
                "generated_at": self.generated_at,
                "vispos_version": self.version,
                "scenario": self.scenario_source,
                "meta": self.meta,
                "wall_s": sum(s.wall_s or 0.0 for s in self.sections),
                "summary": self.summary(),
                "sections": sections,
            }
        )

    def _summary_html(self) -> list[str]:
        e = html.escape
        rows = self.summary()
        if not rows:
            return []
        judged = [r for r in rows if r["met"] is not None]
        met = sum(bool(r["met"]) for r in judged)
        out = [
            "<h2 id='summary'>Summary</h2>",
            f"<p>{met} of the {len(judged)} goals this run judges are met"
            + (f", {len(judged) - met} missed" if met < len(judged) else "")
            + f"; {len(rows) - len(judged)} further measurements without a goal. Each row links to the section "
            "that measured it; the numbers are this run's.</p>",
            "<div class='scroll'><table><tr><th>section</th><th>claim</th><th>measured</th><th>goal</th>"
            "<th>verdict</th></tr>",
        ]
        titles = {s.key: s.title for s in self.sections}
        for r in rows:
            verdict, cls = {True: ("met", "met"), False: ("missed", "missed"), None: ("-", "open")}[r["met"]]
            out.append(
                f"<tr class='{cls}'><td class='text'><a href='#{e(r['section'])}'>"
                f"{e(titles.get(r['section'], r['section']).split(':')[0])}</a></td>"
                f"<td class='text'>{e(r['claim'])}</td><td class='text'>{e(r['measured'])}</td>"
                f"<td class='text'>{e(r['goal'])}</td><td class='text'>{verdict}</td></tr>"
            )
        out.append("</table></div>")
        return out

    def to_html(self, out_dir: Path | None = None) -> str:
        """The report as one HTML page (figures referenced by their relative paths; with ``out_dir``, figures
        read there that are wide or large span the page). A summary of every section's claims comes first;
        each figure opens at full size when clicked; wide tables scroll."""
        e = html.escape
        total = sum(s.wall_s or 0.0 for s in self.sections)
        meta = ", ".join(f"{e(str(k))} = {e(str(v))}" for k, v in self.meta.items())
        out = [
            f"<!DOCTYPE html><html lang='en'><head><meta charset='utf-8'><title>{e(self.title)}</title>",
            f"<style>{CSS}</style></head><body><h1>{e(self.title)}</h1>",
            f"<p class='meta'>Generated {e(self.generated_at)} by vispos {e(self.version)} from scenario "
            f"<code>{e(self.scenario_source)}</code>; total section wall time {total:.1f} s."
            + (f"<br>{meta}" if meta else "")
            + "</p>",
            *self._summary_html(),
            "<nav><strong>Contents</strong><ol>",
        ]
        out += [f"<li><a href='#{e(s.key)}'>{e(s.title)}</a></li>" for s in self.sections]
        out.append("</ol></nav>")
        for s in self.sections:
            wall = "" if s.wall_s is None else f"<p class='wall'>wall time {s.wall_s:.2f} s</p>"
            out.append(f"<section id='{e(s.key)}'><h2>{e(s.title)}</h2>{wall}")
            if text := conclusion(s):
                out.append(f"<p class='conclusion'><strong>Conclusion.</strong> {_paragraph(text)}</p>")
            out += [f"<p>{_paragraph(p)}</p>" for p in s.paragraphs]
            if s.figures:
                out.append("<div class='figs'>")
                for f in s.figures:
                    size = _png_size(out_dir / f.path) if out_dir is not None else None
                    wide = size is not None and (size[0] > 1.6 * size[1] or size[0] > 1000)
                    cls = " class='wide'" if wide else ""
                    out.append(
                        f"<figure{cls}><a href='{e(f.path)}'><img src='{e(f.path)}' alt='{e(f.caption)}'>"
                        f"</a><figcaption>{e(f.caption)}</figcaption></figure>"
                    )
                out.append("</div>")
            for t in s.tables:
                out.append(
                    f"<div class='scroll'><table><caption>{e(t.caption)}</caption><tr>"
                    + "".join(f"<th>{e(str(c))}</th>" for c in t.columns)
                    + "</tr>"
                )
                out += ["<tr>" + "".join(f"<td>{_cell(c)}</td>" for c in row) + "</tr>" for row in t.rows]
                out.append("</table></div>")
            out.append("</section>")
        out.append("</body></html>\n")
        return "\n".join(out)

    def write(self, out_dir: str | Path) -> Path:
        """Write ``report.html`` and ``report.json`` into ``out_dir`` (created); returns the HTML path."""
        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        path = out / "report.html"
        record = json.dumps(self.to_dict(out), indent=2) + "\n"
        page = self.to_html(out)
        write_files_atomically([(out / "report.json", record.encode("utf-8")), (path, page.encode("utf-8"))])
        return path
