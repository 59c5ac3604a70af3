"""The report model: the summary of the sections' claims, each section's conclusion from them, links, scrolling
tables, wide figures."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np

from vispos.report.html import Claim, Figure, Report, Section, Table, conclusion


def _report(tmp_path: Path) -> Report:
    report = Report("t", "lab.toml")
    a = Section(
        "a",
        "Section A: things",
        figures=[Figure("wide.png", "a wide figure"), Figure("tall.png", "tall")],
        tables=[Table("t", ["x"], [[1.0]])],
    )
    a.claims += [
        Claim("x small", "0.5 cm", "<= 1 cm", True),
        Claim("y fast", "3 ms", "<= 1 ms", False),
        Claim("z seen", "12 %", "-", None),
    ]
    report.add_section(a)
    report.add_section(Section("b-failed", "b: FAILED", ["Traceback ..."]))
    cv2.imwrite(str(tmp_path / "wide.png"), np.zeros((100, 400), np.uint8))
    cv2.imwrite(str(tmp_path / "tall.png"), np.zeros((300, 200), np.uint8))
    return report


def test_summary_counts_met_missed_and_failed_sections(tmp_path: Path) -> None:
    report = _report(tmp_path)
    path = report.write(tmp_path)
    rows = json.loads((tmp_path / "report.json").read_text())["summary"]
    assert [(r["section"], r["met"]) for r in rows] == [("a", True), ("a", False), ("a", None), ("b-failed", False)]
    html = path.read_text()
    assert "1 of the 3 goals this run judges are met, 2 missed; 1 further measurements without a goal" in html
    assert html.index("id='summary'") < html.index("<nav>") < html.index("<section id='a'>")
    assert "<a href='#a'>Section A</a>" in html and "<a href='#b-failed'>b</a>" in html
    assert html.count("class='met'") == 1 and html.count("class='missed'") == 2 and html.count("class='open'") == 1


def test_figures_open_full_size_wide_ones_span_tables_scroll(tmp_path: Path) -> None:
    html = _report(tmp_path).write(tmp_path).read_text()
    assert "<figure class='wide'><a href='wide.png'><img src='wide.png'" in html
    assert "<figure><a href='tall.png'><img src='tall.png'" in html
    assert "<div class='scroll'><table><caption>t</caption>" in html


def test_each_section_opens_with_a_conclusion_computed_from_its_claims(tmp_path: Path) -> None:
    report = _report(tmp_path)
    text = conclusion(report.sections[0])
    assert text == (
        "1 of the 2 goals it judges are met; missed: y fast: 3 ms (goal <= 1 ms). "
        "Measured without a goal: z seen: 12 %."
    )
    html = report.write(tmp_path).read_text()
    assert html.index("<p class='conclusion'><strong>Conclusion.</strong> 1 of the 2") < html.index("<figure")
    sections = json.loads((tmp_path / "report.json").read_text())["sections"]
    assert sections[0]["conclusion"] == text and sections[1]["conclusion"] == ""
    one = Section("c", "C", claims=[Claim("x small", "0.5 cm", "<= 1 cm", True)])
    assert conclusion(one) == "Its one goal is met."
    one.claims.append(Claim("w small", "0.1 cm", "<= 1 cm", True))
    assert conclusion(one) == "All 2 goals it judges are met."


def test_no_claims_no_summary(tmp_path: Path) -> None:
    report = Report("t", "lab.toml")
    report.add_section(Section("a", "A"))
    html = report.write(tmp_path).read_text()
    assert "id='summary'" not in html and "class='conclusion'" not in html
    assert json.loads((tmp_path / "report.json").read_text())["summary"] == []
