"""The vispos pytest plugin (entry point pytest11): its fixtures render the golden set's frames again pixel for pixel,
``golden_set`` parametrises a test over a recorded set, the README's example passes in an empty folder, and loading
the plugin imports nothing heavy."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from vispos.studies.golden.golden_set import GoldenFrame, load_frames
from vispos.studies.golden.pytest_plugin import golden_set

ROOT = Path(__file__).resolve().parents[1]
GOLDEN = ROOT / "tests" / "golden" / "lab"


def _frame(frame_id: str) -> GoldenFrame:
    return next(f for f in load_frames(GOLDEN) if f.id == frame_id)


def test_loading_the_plugin_imports_nothing_heavy() -> None:
    probe = (
        "import sys\nimport vispos.studies.golden.pytest_plugin\n"
        "print(','.join(m for m in ('pybullet', 'cv2', 'matplotlib', 'numpy') if m in sys.modules))\n"
    )
    done = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, check=True)
    assert done.stdout.strip() == ""


@pytest.mark.slow
def test_rendered_pair_is_the_golden_frame(rendered_pair: Callable[..., Any], vispos_scenario: Any) -> None:
    """``rendered_pair`` at a golden frame's recipe gives its stored pixels, also after another render."""
    frame = _frame("overhead-cam_west-20-40deg-0")
    stored = frame.images()
    r = _frame_recipe(frame)
    rendered_pair("cam_east", [6.0, 3.0, 0.0], 1)  # another robot state and seed first: no carry-over
    pair = rendered_pair(r["camera"], r["pose"], r["seed"], roi=r["roi"])
    assert np.array_equal(pair.on, stored["on"]) and np.array_equal(pair.off, stored["off"])
    assert vispos_scenario.robots[0].name == r["robot"]


@pytest.mark.slow
def test_rendered_onboard_is_the_golden_frame(rendered_onboard: Callable[..., Any]) -> None:
    frame = _frame("onboard-3-4m-00-30deg-0")
    r = _frame_recipe(frame)
    image, landmarks = rendered_onboard(r["pose"], r["seed"])
    assert np.array_equal(image, frame.images()["frame"])
    assert frame.truth["landmark"] in [q.id for q in landmarks if q.visible]


def _frame_recipe(frame: GoldenFrame) -> dict:
    from vispos.studies.golden.manifest import read_manifest

    return next(f for f in read_manifest(frame.folder)["frames"] if f["id"] == frame.id)["recipe"]["render"]


@golden_set("golden/lab")
def test_golden_set_parametrises_over_the_frames(golden_frame: GoldenFrame) -> None:
    """One test per frame of the set: our pipelines on the stored frame give the recorded output; the located
    frames are within 10 cm and 0.1 rad of the truth."""
    out = golden_frame.run()
    assert golden_frame.moved(out) == []
    acc = golden_frame.accuracy(out)
    if not golden_frame.truth["refuse"]:
        assert acc["fix"] and acc["position_error_m"] < 0.1 and acc["heading_error_rad"] < 0.1


def test_golden_set_selects_and_names_frames() -> None:
    mark = golden_set("golden/lab", only=["onboard-*"])
    assert mark.args[0] == "golden_frame"
    frames = mark.args[1]
    assert len(frames) == 9 and all(f.kind == "onboard" for f in frames)
    assert mark.kwargs["ids"] == [f.id for f in frames]


def _readme_example() -> str:
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    found = re.search(r"<!-- example test: the pytest plugin -->\s*```python\n(.*?)```", text, re.S)
    assert found, "the README's example test is missing"
    return found.group(1)


@pytest.mark.slow
def test_the_readme_example_passes_in_an_empty_folder(tmp_path: Path) -> None:
    """The README's example test, alone in an empty folder, under plain ``pytest`` of this environment."""
    example = _readme_example()
    assert len(example.strip().splitlines()) <= 12
    (tmp_path / "test_example.py").write_text(example, encoding="utf-8")
    pytest_bin = Path(sys.executable).with_name("pytest")
    cmd = [str(pytest_bin)] if pytest_bin.exists() else [sys.executable, "-m", "pytest"]
    env = {k: v for k, v in os.environ.items() if k != "PYTEST_ADDOPTS"}
    done = subprocess.run([*cmd, "-q", "-p", "no:cacheprovider"], cwd=tmp_path, capture_output=True, text=True, env=env)
    assert done.returncode == 0, done.stdout + done.stderr
    assert "1 passed" in done.stdout
