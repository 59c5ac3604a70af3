"""Atomic writes: old files survive a failure, new files get the umask's permissions (not mkstemp's 0600)."""

from __future__ import annotations

import os
import stat
from collections.abc import Iterator
from pathlib import Path

import pytest
from matplotlib.figure import Figure as MplFigure

from vision.atomic import file_mode, staged_file, write_files_atomically
from vispos.report.campaign import _save
from vispos.report.html import Report, Section


@pytest.fixture(params=[0o022, 0o077, 0o002])
def umask(request: pytest.FixtureRequest) -> Iterator[int]:
    old = os.umask(request.param)
    try:
        yield request.param
    finally:
        os.umask(old)


def _mode(path: Path) -> int:
    return stat.S_IMODE(path.stat().st_mode)


def test_new_files_follow_the_umask(tmp_path: Path, umask: int) -> None:
    expected = 0o666 & ~umask
    assert file_mode() == expected
    write_files_atomically([(tmp_path / "a.json", b"{}"), (tmp_path / "b.png", b"x")])
    with staged_file(tmp_path / "sub" / "c.pdf") as tmp:
        Path(tmp).write_bytes(b"%PDF")
    for name in ("a.json", "b.png", "sub/c.pdf"):
        assert _mode(tmp_path / name) == expected, name
    assert (tmp_path / "sub" / "c.pdf").read_bytes() == b"%PDF"


def test_report_and_validation_figures_are_readable_by_others(tmp_path: Path) -> None:
    old = os.umask(0o022)
    try:
        report = Report("t", "lab.toml")
        report.add_section(Section("s", "S"))
        html = report.write(tmp_path)
        fig = MplFigure(figsize=(2, 2))
        fig.subplots().plot([0, 1], [0, 1])
        png = _save(fig, tmp_path / "validation" / "x.png")
    finally:
        os.umask(old)
    for path in (html, tmp_path / "report.json", png):
        assert _mode(path) == 0o644, path
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_staged_file_keeps_the_old_file_on_failure(tmp_path: Path) -> None:
    target = tmp_path / "a.pdf"
    target.write_text("old")
    with pytest.raises(RuntimeError), staged_file(target) as tmp:
        Path(tmp).write_text("half")
        raise RuntimeError("writer failed")
    assert target.read_text() == "old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.pdf"]
