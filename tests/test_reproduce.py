"""``vispos reproduce --quick``: the report skeleton and its views section (rendered end to end)."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import cv2
import pytest

from sim.scenario import load_scenario
from vispos.cli.reproduce import add_parser
from vispos.report.views import LED_PIXELS_COLUMN

pytestmark = pytest.mark.slow


def _args(*argv: str) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog="vispos")
    add_parser(parser.add_subparsers(dest="command", required=True))
    return parser.parse_args(["reproduce", *argv])


@pytest.fixture(scope="module")
def quick_run(tmp_path_factory: pytest.TempPathFactory) -> tuple[int, Path]:
    out = tmp_path_factory.mktemp("reproduce")
    args = _args("--quick", "--out", str(out))
    return args.func(args), out


def test_quick_run_writes_the_report(quick_run: tuple[int, Path]) -> None:
    rc, out = quick_run
    assert rc == 0
    assert (out / "report.html").is_file() and (out / "report.json").is_file()
    report = json.loads((out / "report.json").read_text())
    assert report["meta"]["quick"] is True and report["vispos_version"]
    assert cv2.imread(str(out / "fisheye_on.png"), cv2.IMREAD_UNCHANGED).shape == (480, 640)


def test_views_section_figures_exist_and_are_in_the_html(quick_run: tuple[int, Path]) -> None:
    _, out = quick_run
    report = json.loads((out / "report.json").read_text())
    views = next(s for s in report["sections"] if s["key"] == "views")
    assert views["wall_s"] > 0
    html = (out / "report.html").read_text()
    scenario = load_scenario()
    names = {f["path"] for f in views["figures"]}
    for cam in scenario.cameras:
        assert {f"views/{cam.name}/{n}.png" for n in ("on", "off", "diff", "annotated")} <= names
    assert {"views/onboard.png", "views/onboard_annotated.png", "views/layout.png"} <= names
    for fig in views["figures"]:
        image = cv2.imread(str(out / fig["path"]), cv2.IMREAD_UNCHANGED)
        assert image is not None and image.size > 0, fig["path"]
        assert (fig["width_px"], fig["height_px"]) == (image.shape[1], image.shape[0])
        assert fig["path"] in html
        if fig["path"].endswith(("/on.png", "/off.png", "/diff.png")):
            assert image.shape == tuple(reversed(scenario.cameras[0].resolution))
        elif fig["path"] == "views/onboard.png":
            assert image.shape == (*reversed(scenario.robots[0].camera.resolution), 3)


def test_led_table_shrinks_with_the_off_axis_angle(quick_run: tuple[int, Path]) -> None:
    _, out = quick_run
    views = next(s for s in json.loads((out / "report.json").read_text())["sections"] if s["key"] == "views")
    table = next(t for t in views["tables"] if t["caption"].startswith("LED appearance"))
    col = table["columns"].index(LED_PIXELS_COLUMN)
    angles = [row[0] for row in table["rows"]]
    pixels = [row[col] for row in table["rows"]]
    assert angles[0] == 0 and angles[-1] == 70
    assert pixels[0] > pixels[-1] > 0


def test_bad_scenario_exits_2(tmp_path: Path) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text("[scenario]\nname = 3\n")
    args = _args("--scenario", str(bad), "--out", str(tmp_path / "out"))
    assert args.func(args) == 2


def test_summary_lists_every_sections_goals(quick_run: tuple[int, Path]) -> None:
    _, out = quick_run
    report = json.loads((out / "report.json").read_text())
    keys = {s["key"] for s in report["sections"]}
    summary = report["summary"]
    assert {r["section"] for r in summary} >= {"overhead", "landmark", "planning", "validation"}
    assert {r["section"] for r in summary} <= keys
    assert all(r["met"] in (True, False, None) and r["measured"] and r["goal"] for r in summary)
    judged = [r for r in summary if r["met"] is not None]
    html = (out / "report.html").read_text()
    assert html.index("id='summary'") < html.index("<nav>")
    met = sum(r["met"] for r in judged)
    assert f"{met} of the {len(judged)} goals this run judges are met" in html
