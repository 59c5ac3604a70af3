"""The vispos pytest plugin: fixtures for a user's own tests on rendered frames, and golden-set parametrisation.

Enabled when vispos is installed (entry point ``pytest11``: ``vispos = "vispos.studies.golden.pytest_plugin"``;
``pytest -p no:vispos`` turns it off). Nothing heavy is imported until a fixture is used: PyBullet only when a
test asks for the testbed.

Fixtures:

* ``vispos_scenario`` (session): the scenario, the embedded lab or ``pytest --vispos-scenario FILE``;
* ``vispos_testbed`` (session): one :class:`sim.testbed.Testbed` of it, built once per run;
* ``rendered_pair``: ``rendered_pair(camera, pose, seed, roi=None, robot=None)`` -> the sensed LEDs-on /
  LEDs-off :class:`sim.testbed.OverheadPair` (``on``, ``off``, ``leds`` ground truth) of ``robot`` (default: the
  scenario's first) at ``pose`` [x, y, theta];
* ``rendered_onboard``: ``rendered_onboard(pose, seed, robot=None)`` -> (RGB image, the landmark sheets'
  ground truth) of the robot's on-board camera.

Both factories start from the testbed's start state (every robot at its start pose, LEDs as built) and draw the
sensor effects from ``seed`` as ``vispos render ... --seed`` does (:mod:`vispos.studies.golden.frames`): the same
call gives the same pixels, in any order.

Golden sets: decorate a test taking a ``golden_frame`` argument with :func:`golden_set` (``@golden_set(
"golden/lab")``); it runs once per frame of the set (ids are the frames' ids), each a
:class:`vispos.studies.golden.golden_set.GoldenFrame`.
"""

from __future__ import annotations

import inspect
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any

import pytest

__all__ = ["golden_set"]


def pytest_addoption(parser: pytest.Parser) -> None:
    """``--vispos-scenario FILE``: the scenario of the ``vispos_*`` fixtures."""
    parser.addoption(
        "--vispos-scenario",
        default=None,
        metavar="FILE",
        help="vispos: scenario TOML of the vispos_scenario fixture (default: the embedded lab)",
    )


@pytest.fixture(scope="session")
def vispos_scenario(request: pytest.FixtureRequest) -> Any:
    """The scenario (``--vispos-scenario FILE``, default the embedded lab): a frozen :class:`sim.scenario.Scenario`."""
    from sim.scenario import load_scenario

    return load_scenario(request.config.getoption("--vispos-scenario"))


@pytest.fixture(scope="session")
def vispos_testbed(vispos_scenario: Any) -> Iterator[Any]:
    """One PyBullet testbed of ``vispos_scenario`` for the whole run."""
    from sim.testbed import Testbed

    with Testbed(vispos_scenario) as testbed:
        yield testbed


@pytest.fixture(scope="session")
def _vispos_start(vispos_testbed: Any) -> Any:
    from vispos.studies.golden.frames import start_state

    return start_state(vispos_testbed)


@pytest.fixture
def rendered_pair(vispos_testbed: Any, _vispos_start: Any) -> Callable[..., Any]:
    """``rendered_pair(camera, pose, seed, roi=None, robot=None)``: a sensed overhead LED pair with its truth."""
    from vispos.studies.golden.frames import render_pair

    def render(
        camera: str, pose: Sequence[float], seed: int, roi: Sequence[int] | None = None, robot: str | None = None
    ) -> Any:
        name = vispos_testbed.scenario.robot(robot).name
        return render_pair(vispos_testbed, _vispos_start, camera, name, pose, seed, roi)

    return render


@pytest.fixture
def rendered_onboard(vispos_testbed: Any, _vispos_start: Any) -> Callable[..., Any]:
    """``rendered_onboard(pose, seed, robot=None)``: a sensed on-board RGB view and the landmarks' truth."""
    from vispos.studies.golden.frames import render_view

    def render(pose: Sequence[float], seed: int, robot: str | None = None) -> Any:
        name = vispos_testbed.scenario.robot(robot).name
        return render_view(vispos_testbed, _vispos_start, name, pose, seed)

    return render


def golden_set(path: str | Path, only: Sequence[str] | None = None) -> pytest.MarkDecorator:
    """``pytest.mark.parametrize`` of a test's ``golden_frame`` argument over the frames of the golden set in
    ``path`` (relative to the calling test file's folder; ``only``: glob patterns of frame ids), one
    :class:`~vispos.studies.golden.golden_set.GoldenFrame` each, with the frames' ids as test ids."""
    from vispos.studies.golden.golden_set import load_frames

    folder = Path(path)
    if not folder.is_absolute():
        caller = inspect.currentframe()
        caller = caller.f_back if caller is not None else None
        where = caller.f_code.co_filename if caller is not None else "."
        folder = Path(where).resolve().parent / folder
    frames = load_frames(folder, only)
    return pytest.mark.parametrize("golden_frame", frames, ids=[f.id for f in frames])
