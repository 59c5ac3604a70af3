"""The HTML report in a real browser (headless Chromium): every image loads, nothing is wider than the page at a
laptop's and a phone's width, and the summary table is there. Skipped, saying so, where no Chromium is installed
(`.ci/run` installs Debian's `chromium` where it can)."""

from __future__ import annotations

import json
import re
import shutil
import subprocess
from pathlib import Path

import cv2
import numpy as np
import pytest

from vispos.report.html import Claim, Figure, Report, Section, Table

BROWSER = next((b for b in ("chromium", "chromium-browser", "google-chrome") if shutil.which(b)), None)
pytestmark = pytest.mark.skipif(BROWSER is None, reason="no Chromium installed (apt-get install chromium)")

CHECK = """<script>
window.addEventListener('load', () => {
  const root = document.documentElement;
  const images = [...document.images];
  const out = {
    images: images.length,
    broken: images.filter(i => !(i.complete && i.naturalWidth > 0)).map(i => i.getAttribute('src')),
    page_width: root.clientWidth,
    scroll_width: root.scrollWidth,
    summary_rows: document.querySelectorAll('#summary ~ .scroll table tr').length,
  };
  const pre = document.createElement('pre');
  pre.id = 'checks';
  pre.textContent = JSON.stringify(out);
  document.body.appendChild(pre);
});
</script>"""


def _report(tmp_path: Path) -> Path:
    """A report with what strains a layout: a figure 3 000 px wide, a tall one, a table of 30 columns, long
    captions and claims; its images written beside it."""
    report = Report("browser check", "lab.toml", {"seed": 1})
    wide = Table("wide", [f"column {k}" for k in range(30)], [[float(k) for k in range(30)]] * 3)
    a = Section(
        "a",
        "Section A",
        ["A paragraph " * 40],
        figures=[Figure("wide.png", "a figure three thousand pixels wide " * 5), Figure("tall.png", "tall")],
        tables=[wide],
    )
    a.claims += [
        Claim("a long claim " * 8, "0.5 cm", "<= 1 cm", True),
        Claim("y", "3 ms", "<= 1 ms", False),
        Claim("z", "12 %", "-", None),
    ]
    report.add_section(a)
    cv2.imwrite(str(tmp_path / "wide.png"), np.full((300, 3000), 200, np.uint8))
    cv2.imwrite(str(tmp_path / "tall.png"), np.full((900, 300), 100, np.uint8))
    return report.write(tmp_path)


def _checks(page: Path, width: int) -> dict:
    """The page's checks as Chromium sees it at a window ``width`` px wide."""
    checked = page.with_name(f"checked_{width}.html")
    checked.write_text(page.read_text().replace("</body>", CHECK + "</body>"))
    assert BROWSER is not None
    run = subprocess.run(
        [
            BROWSER,
            "--headless",
            "--no-sandbox",
            "--disable-gpu",
            "--allow-file-access-from-files",
            f"--window-size={width},900",
            "--virtual-time-budget=10000",
            "--dump-dom",
            checked.as_uri(),
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    found = re.search(r'<pre id="checks">(.*?)</pre>', run.stdout, re.S)
    assert found, f"no checks in the page Chromium dumped (exit {run.returncode}): {run.stderr[-2000:]}"
    return json.loads(found.group(1).replace("&quot;", '"'))


@pytest.mark.parametrize("width", [1280, 420])
def test_the_report_fits_the_page_and_its_images_load(tmp_path: Path, width: int) -> None:
    checks = _checks(_report(tmp_path), width)
    assert checks["images"] == 2 and checks["broken"] == [], checks
    assert checks["scroll_width"] <= checks["page_width"], checks
    assert checks["summary_rows"] == 4, checks  # the header and one row per claim
