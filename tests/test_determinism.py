"""Determinism of the testbed (docs/conventions.md): the same seed gives byte-identical sensed frames, overhead
pair and on-board frame, in separate Testbed instances (and in a fresh process); a different seed gives
different frames; clean renders are identical across instances.

Robot ``labmate`` stands in the east part of the lab, seen by ``cam_east`` (Kannala-Brandt lens,
tilted mount, off-centre principal point) about 50 deg off axis, and turned so that its on-board
camera looks at landmark 17 on the south wall.
"""

from __future__ import annotations

import hashlib
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from sim import testbed
from sim.scenario import load_scenario

pytestmark = pytest.mark.slow

ROBOT = "labmate"
CAMERA = "cam_east"
POSITION = np.array([9.9, 2.3])
LANDMARK = 17
SEED = 4242
REPO = Path(__file__).resolve().parents[1]


def prepare(tb: testbed.Testbed) -> None:
    lm = tb.scenario.landmark(LANDMARK)
    heading = tb.facing(ROBOT, POSITION, np.asarray(lm.position[:2]))
    tb.place(ROBOT, np.array([*POSITION, heading]))


def frames(tb: testbed.Testbed, seed: int, onboard_first: bool = True) -> dict[str, np.ndarray]:
    """The sensed overhead pair and on-board frame, each from its own generator seeded with ``seed``."""
    out: dict[str, np.ndarray] = {}

    def onboard() -> None:
        out["onboard"], _ = tb.onboard_frame(ROBOT, np.random.default_rng(seed))

    def overhead() -> None:
        pair = tb.overhead_pair(tb.fisheye(CAMERA), ROBOT, np.random.default_rng(seed))
        out["on"], out["off"] = pair.on, pair.off

    for step in (onboard, overhead) if onboard_first else (overhead, onboard):
        step()
    return out


def digest(arrays: dict[str, np.ndarray]) -> dict[str, str]:
    return {
        k: hashlib.sha256(np.ascontiguousarray(v).tobytes() + str(v.shape).encode() + v.dtype.str.encode()).hexdigest()
        for k, v in sorted(arrays.items())
    }


@pytest.fixture(scope="module")
def beds():
    with testbed.Testbed(load_scenario()) as a, testbed.Testbed(load_scenario()) as b:
        prepare(a)
        prepare(b)
        assert a.world.client != b.world.client
        yield a, b


@pytest.fixture(scope="module")
def seeded(beds):
    """Frames of instance a (on-board first) and b (overhead first, so no state carries over between
    the cameras' renders), both with SEED."""
    a, b = beds
    return frames(a, SEED, onboard_first=True), frames(b, SEED, onboard_first=False)


def test_frames_show_the_scene(beds, seeded):
    a, _ = beds
    fa, _ = seeded
    assert fa["onboard"].dtype == np.uint8 and fa["onboard"].shape == (480, 640, 3)
    assert fa["on"].dtype == np.uint8 and fa["on"].shape == (480, 640)
    # the landmark is in the on-board view and the LEDs in the overhead view
    layers = a.onboard_clean(ROBOT)
    assert next(q for q in a.landmark_truth(ROBOT, layers) if q.id == LANDMARK).visible
    pair = a.overhead_pair(a.fisheye(CAMERA), ROBOT, np.random.default_rng(SEED))
    assert sum(t.visible for t in pair.leds if t.robot == ROBOT) == 4
    assert (fa["on"].astype(int) - fa["off"].astype(int)).max() > 150


def test_same_seed_gives_byte_identical_frames(beds, seeded):
    fa, fb = seeded
    assert set(fa) == set(fb) == {"onboard", "on", "off"}
    for key in fa:
        assert fa[key].dtype == fb[key].dtype and fa[key].shape == fb[key].shape
        assert fa[key].tobytes() == fb[key].tobytes(), key
    # and again in the same instance, after other renders
    a, _ = beds
    again = frames(a, SEED)
    assert digest(again) == digest(fa)


def test_different_seed_gives_different_frames(beds, seeded):
    a, _ = beds
    fa, _ = seeded
    other = frames(a, SEED + 1)
    for key in fa:
        differing = np.count_nonzero(other[key] != fa[key])
        assert differing > 0.3 * fa[key].size, (key, differing)  # the noise differs at most pixels


def test_clean_renders_are_identical_across_instances(beds):
    a, b = beds
    for tb in (a, b):
        tb.leds(ROBOT, True)
    try:
        ca, cb = a.onboard_clean(ROBOT), b.onboard_clean(ROBOT)
        oa, ob = a.overhead_clean(a.fisheye(CAMERA)), b.overhead_clean(b.fisheye(CAMERA))
    finally:
        for tb in (a, b):
            tb.leds(ROBOT, False)
    for la, lb in ((ca, cb), (oa, ob)):
        assert np.array_equal(la.reflectance, lb.reflectance)
        assert np.array_equal(la.emission, lb.emission)
        assert np.array_equal(la.seg, lb.seg)
        assert la.supersample == lb.supersample
    assert oa.emission.max() > 1.0  # the LEDs were on
    assert a.led_truth(a.fisheye(CAMERA), oa) == b.led_truth(b.fisheye(CAMERA), ob)
    assert all(
        np.array_equal(qa.corners_px, qb.corners_px, equal_nan=True) and qa.visible == qb.visible
        for qa, qb in zip(a.landmark_truth(ROBOT, ca), b.landmark_truth(ROBOT, cb), strict=True)
    )


_CHILD = """
import json, sys
sys.path.insert(0, {repo!r})
import tests.test_determinism as t
from sim import testbed
from sim.scenario import load_scenario
with testbed.Testbed(load_scenario()) as tb:
    t.prepare(tb)
    print(json.dumps(t.digest(t.frames(tb, t.SEED))))
"""


def test_fresh_process_gives_the_same_frames(seeded):
    """A worker process (as a Monte Carlo campaign would use) renders the same bytes."""
    fa, _ = seeded
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")]))
    run = subprocess.run(
        [sys.executable, "-c", _CHILD.format(repo=str(REPO))],
        capture_output=True,
        text=True,
        env=env,
        cwd=REPO,
        timeout=300,
        check=False,
    )
    assert run.returncode == 0, run.stderr
    assert json.loads(run.stdout.strip().splitlines()[-1]) == digest(fa)
