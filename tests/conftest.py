"""Shared fixtures, built once per test run: the default scenario (its TOML text, with and without its
tolerances, walled in by low rims, and the loaded lab), one PyBullet testbed of the lab handed to each module in its
start state, the shipped overhead calibrations as the command line loads them, a checked text edit and the error of
an invalid scenario.

Tests marked ``slow`` (registered in pyproject.toml) are left out by ``make test-fast``; ``make test`` runs all.
"""

from __future__ import annotations

import re
from collections.abc import Callable, Iterator

import numpy as np
import pytest

from sim.scenario import Scenario, ScenarioError, default_scenario_path, load_scenario, loads_scenario
from sim.testbed import Testbed
from vision.overhead.calibration import OverheadCalibration
from vispos.files import load_calibration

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
    return lab_text[: lab_text.index(TOLERANCES_START)] + "\n"


_RIMS = (
    "[[0.0, 0.0], [8.44, 0.0], [8.44, 0.2], [0.0, 0.2]]",
    "[[8.56, 0.0], [12.0, 0.0], [12.0, 0.2], [8.56, 0.2]]",
    "[[11.8, 0.2], [12.0, 0.2], [12.0, 5.8], [11.8, 5.8]]",
    "[[0.0, 5.8], [12.0, 5.8], [12.0, 6.0], [0.0, 6.0]]",
    "[[0.0, 0.2], [0.2, 0.2], [0.2, 5.8], [0.0, 5.8]]",
    "[[8.2, 0.2], [8.44, 0.2], [8.44, 2.2], [8.2, 2.2]]",
    "[[8.56, 0.2], [8.8, 0.2], [8.8, 2.2], [8.56, 2.2]]",
)


@pytest.fixture(scope="session")
def rimmed_text(lab_text: str) -> str:
    """The default scenario with its obstacles replaced by rims 0.2 m deep and 0.3 m tall along every wall and both
    sides of the partition: no free wall is left for a landmark sheet (an obstacle stands in front of each), and no
    sheet fits on the rims' own faces (too low)."""
    text = re.sub(r"\[\[obstacles\]\]\n(?:[^\[\n].*\n)*\n", "", lab_text)
    rims = "".join(f'\n[[obstacles]]\nname = "rim_{i}"\npolygon = {p}\nheight = 0.3\n' for i, p in enumerate(_RIMS))
    return text.replace("\n[[cameras]]", rims + "\n[[cameras]]", 1)


def _rejection(text: str) -> str:
    with pytest.raises(ScenarioError) as info:
        loads_scenario(text, "lab.toml")
    message = str(info.value)
    assert "\n" not in message and message.startswith("lab.toml: "), message
    return message


@pytest.fixture(scope="session")
def rejection() -> Callable[[str], str]:
    """``rejection(text)``: the one-line error of scenario ``text`` (loaded as ``lab.toml``), which must be invalid."""
    return _rejection


@pytest.fixture(scope="session")
def edit() -> Callable[[str, str, str], str]:
    """``edit(text, old, new)``: ``text`` with the first ``old`` replaced by ``new`` (which must be there)."""
    return _edited


@pytest.fixture(scope="session")
def lab() -> Scenario:
    """The default scenario (frozen: safe to share)."""
    return load_scenario()


@pytest.fixture(scope="session")
def _lab_testbed_session(lab: Scenario) -> Iterator[tuple[Testbed, dict[str, tuple[np.ndarray, np.ndarray]]]]:
    """The one testbed of the lab, with every robot's start pose and LED state."""
    with Testbed(lab) as tb:
        start = {name: (body.pose.copy(), body.leds_on.copy()) for name, body in tb.world.robots.items()}
        yield tb, start


def _restore(tb: Testbed, start: dict[str, tuple[np.ndarray, np.ndarray]]) -> None:
    for name, (pose, leds) in start.items():
        tb.place(name, pose)
        tb.leds(name, list(leds))


@pytest.fixture(scope="module")
def lab_testbed(_lab_testbed_session: tuple[Testbed, dict[str, tuple[np.ndarray, np.ndarray]]]) -> Iterator[Testbed]:
    """The lab's testbed, every robot at its start pose with its LEDs as built, for one module (which places
    what it renders); put back so after the module."""
    tb, start = _lab_testbed_session
    _restore(tb, start)
    yield tb
    _restore(tb, start)


@pytest.fixture(scope="session")
def shipped_calibrations(lab: Scenario) -> dict[str, OverheadCalibration]:
    """Camera name -> the calibration shipped in assets/calibration/lab/, loaded as ``vispos detect leds`` loads
    it without ``--calibration``."""
    return {cam.name: load_calibration(lab, cam.name, None) for cam in lab.cameras}
