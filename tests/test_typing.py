"""The type checker's verdict on the lower floors: ``mypy`` with the configuration of pyproject.toml
(``[tool.mypy]``: uncertainty, vision, planning) reports no error."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.slow
def test_mypy_is_clean_on_the_lower_floors() -> None:
    pytest.importorskip("mypy", reason="mypy is not installed (it comes with the 'test' extra)")
    proc = subprocess.run([sys.executable, "-m", "mypy"], cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, f"mypy exit {proc.returncode}:\n{proc.stdout}{proc.stderr}"
