"""Shared fixtures: the default scenario's TOML text, with and without its tolerances, and a checked text edit."""

from __future__ import annotations

from collections.abc import Callable

import pytest

from sim.scenario import default_scenario_path

TOLERANCES_START = "\n# How a lab built from this drawing"
"""Where the default scenario's [tolerances] tables (its last) begin."""


def _edited(text: str, old: str, new: str) -> str:
    assert old in text, f"test edit does not apply: {old!r}"
    return text.replace(old, new, 1)


@pytest.fixture(scope="session")
def lab_text() -> str:
    """The default scenario file's text."""
    return default_scenario_path().read_text(encoding="utf-8")


@pytest.fixture(scope="session")
def design_text(lab_text: str) -> str:
    """The default scenario without its [tolerances]: an exact design."""
    assert TOLERANCES_START in lab_text
    return lab_text[:lab_text.index(TOLERANCES_START)] + "\n"


@pytest.fixture(scope="session")
def edit() -> Callable[[str, str, str], str]:
    """``edit(text, old, new)``: ``text`` with the first ``old`` replaced by ``new`` (which must be there)."""
    return _edited
