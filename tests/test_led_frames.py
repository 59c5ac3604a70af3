"""LED frames of the default scenario: the LEDs-on minus LEDs-off difference shows exactly the visible
LEDs, at their true image positions (paper eq. 1-2), in the clean layers and in the sensed pair.

Robot ``labmate`` under ``cam_west`` (equisolid, supersample 2) near the optical axis, ~45 deg and
~65 deg off it, and next to the ``pillar`` (3 m tall, above the camera) at a pose, found from the
scenario geometry, where the camera's line of sight to exactly one LED runs through the pillar.
"""

from __future__ import annotations

import cv2
import numpy as np
import pybullet as p
import pytest

from sim import testbed
from sim.frames import rot_z
from sim.render import Layers

pytestmark = pytest.mark.slow

ROBOT = "labmate"
CAMERA = "cam_west"
POSES = {  # LEDs at (deg off the optical axis)
    "near_axis": (2.75, 3.1, 0.4),  # 6-13
    "deg45": (0.8, 1.2, 0.7),  # 40-49
    "deg65": (8.0, 3.2, -0.7),  # 63-66
}
CLEAN_THRESHOLD = 1e-3  # on the clean difference (reflectance + emission units, LEDs add ~4)
CLEAN_TOL_PX = 0.3  # measured max 0.11 px (65 deg)
# Sensed threshold (grey levels). Away from the LEDs the on - off difference is noise plus the pair's
# illumination change: per-frame noise sigma <= sqrt(0.08 * 89 + 1.5^2) = 3.1 grey levels on white (exposure
# 0.35), so 4.3 for the difference, and 5 % of the illumination changes an 89-level white by ~4.5; the largest
# background |difference| over the whole frame is measured at 16-19 (four seeds, three poses). A lit LED's
# core reaches radiance 4 x exposure 0.35 x 255 = 357 levels before the 0.6 px blur, and its peak difference
# is >= 199 up to 45 deg, 91-101 at 65 deg. 42 sits clear of both (2.2x the worst background, 1/2.2 of the
# weakest LED peak).
SENSED_THRESHOLD = 42
SENSED_TOL_PX = 0.5  # measured max 0.20 px over four seeds (0.10 px with SEED)
SEED = 20240611


@pytest.fixture(scope="module")
def bed(lab_testbed):
    return lab_testbed


def components(image: np.ndarray, threshold: float) -> list[tuple[float, float, float]]:
    """Connected components (8-neighbours) of ``image > threshold``: (u, v, peak), centroid weighted by
    the image value over the component."""
    n, labels, _, _ = cv2.connectedComponentsWithStats((image > threshold).astype(np.uint8), connectivity=8)
    out = []
    for k in range(1, n):
        i, j = np.nonzero(labels == k)
        w = image[i, j].astype(np.float64)
        out.append(((w * j).sum() / w.sum(), (w * i).sum() / w.sum(), float(w.max())))
    return out


def clean_layers(tb: testbed.Testbed, pose) -> tuple[np.ndarray, tuple, Layers]:
    """(on - off of reflectance + emission, ground truth and layers of the LEDs-on frame) for ``ROBOT``
    at ``pose``."""
    fe = tb.fisheye(CAMERA)
    tb.place(ROBOT, np.asarray(pose, dtype=float))
    tb.leds(ROBOT, True)
    on = tb.overhead_clean(fe)
    truth = tuple(t for t in tb.led_truth(fe, on) if t.robot == ROBOT)
    tb.leds(ROBOT, False)
    off = tb.overhead_clean(fe)
    return (on.reflectance + on.emission) - (off.reflectance + off.emission), truth, on


def clean_difference(tb: testbed.Testbed, pose) -> tuple[np.ndarray, tuple]:
    diff, truth, _ = clean_layers(tb, pose)
    return diff, truth


def assert_blobs_are_the_visible_leds(blobs, truth, tol: float) -> float:
    """One blob per visible LED within ``tol`` px of its true (u, v), no other blob; returns the
    largest centroid error."""
    visible = [t for t in truth if t.visible]
    assert len(blobs) == len(visible), (blobs, visible)
    uv = np.array([b[:2] for b in blobs]).reshape(-1, 2)
    worst = 0.0
    used = set()
    for t in visible:
        d = np.hypot(uv[:, 0] - t.u, uv[:, 1] - t.v)
        k = int(np.argmin(d))
        assert d[k] < tol, f"LED {t.index} at ({t.u:.2f}, {t.v:.2f}): nearest blob {d[k]:.3f} px away"
        assert k not in used
        used.add(k)
        worst = max(worst, float(d[k]))
    return worst


@pytest.mark.parametrize("name", list(POSES))
def test_clean_difference_is_nonzero_exactly_at_visible_leds(bed, name):
    diff, truth = clean_difference(bed, POSES[name])
    assert len(truth) == 4 and all(t.visible for t in truth)
    # switching LEDs on only adds light
    assert diff.min() > -1e-6
    blobs = components(diff, CLEAN_THRESHOLD)
    worst = assert_blobs_are_the_visible_leds(blobs, truth, CLEAN_TOL_PX)
    # away from the LEDs (farther than 3 px from any pixel above the threshold) nothing changed at all
    near_leds = cv2.dilate((diff > CLEAN_THRESHOLD).astype(np.uint8), np.ones((7, 7), np.uint8)) > 0
    assert np.count_nonzero(diff[~near_leds]) == 0
    # measured: max centroid error 0.078 px (near axis), 0.061 px (45 deg), 0.106 px (65 deg)
    assert worst < CLEAN_TOL_PX


@pytest.mark.parametrize("name", list(POSES))
def test_sensed_pair_difference_shows_the_visible_leds(bed, name):
    fe = bed.fisheye(CAMERA)
    bed.place(ROBOT, np.asarray(POSES[name], dtype=float))
    pair = bed.overhead_pair(fe, ROBOT, np.random.default_rng(SEED))
    assert pair.on.dtype == np.uint8 and pair.on.shape == (480, 640)
    diff = pair.on.astype(np.int16) - pair.off.astype(np.int16)
    truth = [t for t in pair.leds if t.robot == ROBOT]
    blobs = components(diff, SENSED_THRESHOLD)
    worst = assert_blobs_are_the_visible_leds(blobs, truth, SENSED_TOL_PX)
    # measured (SEED): max centroid error 0.037 px (near axis), 0.073 px (45 deg), 0.104 px (65 deg);
    # background |diff| <= 17, LED peaks >= 101 grey levels
    assert worst < SENSED_TOL_PX
    assert min(b[2] for b in blobs) > 2 * SENSED_THRESHOLD
    lit = np.zeros(diff.shape, dtype=bool)
    for t in truth:
        lit[max(round(t.v) - 4, 0) : round(t.v) + 5, max(round(t.u) - 4, 0) : round(t.u) + 5] = True
    assert np.abs(diff[~lit]).max() < 0.75 * SENSED_THRESHOLD


# ------------------------------------------------------------------ occlusion by the pillar
def _segment_meets_box(a: np.ndarray, b: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> bool:
    """Whether the 2-D segment a-b meets the axis-aligned box [lo, hi] (Liang-Barsky clipping)."""
    t0, t1 = 0.0, 1.0
    d = b - a
    for k in range(2):
        if abs(d[k]) < 1e-12:
            if not lo[k] <= a[k] <= hi[k]:
                return False
            continue
        ta, tb = (lo[k] - a[k]) / d[k], (hi[k] - a[k]) / d[k]
        t0, t1 = max(t0, min(ta, tb)), min(t1, max(ta, tb))
        if t0 > t1:
            return False
    return True


def pillar_occlusion_pose(tb: testbed.Testbed, margin: float = 0.1) -> tuple[np.ndarray, int]:
    """The first pose (scan over x, y, heading) beside the pillar where the camera's line of sight to
    exactly one LED passes through the pillar at least ``margin`` inside its sides and the other three
    pass at least ``margin`` outside. The pillar (3.0 m) is taller than the camera (2.95 m), so a line
    of sight that crosses its footprint is blocked."""
    scenario = tb.scenario
    pillar = next(o for o in scenario.obstacles if o.name == "pillar")
    assert pillar.height > scenario.camera(CAMERA).position[2]
    corners = np.array(pillar.polygon)
    lo, hi = corners.min(axis=0), corners.max(axis=0)
    cam = np.asarray(scenario.camera(CAMERA).position[:2])
    spec = scenario.robot(ROBOT)
    length, width = spec.footprint
    gx, gy = np.meshgrid(np.linspace(-length / 2, length / 2, 9), np.linspace(-width / 2, width / 2, 7))
    body = np.column_stack([gx.ravel(), gy.ravel()])
    leds = spec.leds.positions()[:, :2]
    for x in np.arange(6.7, 8.2, 0.05):
        for y in np.arange(3.3, 5.2, 0.05):
            for heading in np.radians(np.arange(0.0, 180.0, 30.0)):
                R = rot_z(heading)[:2, :2]
                footprint = body @ R.T + (x, y)
                if np.any(np.all((footprint > lo - 0.05) & (footprint < hi + 0.05), axis=1)):
                    continue  # the robot would stand in the pillar
                xy = leds @ R.T + (x, y)
                hidden = [_segment_meets_box(cam, q, lo + margin, hi - margin) for q in xy]
                clear = [not _segment_meets_box(cam, q, lo - margin, hi + margin) for q in xy]
                if sum(hidden) == 1 and sum(clear) == 3:
                    return np.array([x, y, heading]), hidden.index(True)
    raise AssertionError("no pose hides exactly one LED behind the pillar")


def test_led_hidden_by_the_pillar_is_not_visible_and_leaves_no_blob(bed):
    pose, hidden = pillar_occlusion_pose(bed)
    diff, truth, on = clean_layers(bed, pose)
    by_index = {t.index: t for t in truth}
    assert not by_index[hidden].visible and by_index[hidden].pixels == 0.0
    assert all(by_index[i].visible for i in range(4) if i != hidden)
    # the hidden LED projects inside the image (it is occluded, not out of view) onto the pillar
    h = by_index[hidden]
    assert np.isfinite(h.u) and 0 <= h.u < 640 and 0 <= h.v < 480
    ss = on.supersample
    seen = int(on.seg[round((h.v + 0.5) * ss - 0.5), round((h.u + 0.5) * ss - 0.5)]) & ((1 << 24) - 1)
    pillar_index = [o.name for o in bed.scenario.obstacles].index("pillar")
    mesh = p.getVisualShapeData(seen, physicsClientId=bed.world.client)[0][4].decode()
    assert mesh.endswith(f"obstacle_{pillar_index}.obj"), mesh
    blobs = components(diff, CLEAN_THRESHOLD)
    assert_blobs_are_the_visible_leds(blobs, truth, CLEAN_TOL_PX)
    near = diff[round(h.v) - 3 : round(h.v) + 4, round(h.u) - 3 : round(h.u) + 4]
    assert np.abs(near).max() < 1e-6
    # the sensed pair agrees
    fe = bed.fisheye(CAMERA)
    pair = bed.overhead_pair(fe, ROBOT, np.random.default_rng(SEED + 1))
    sensed = pair.on.astype(np.int16) - pair.off.astype(np.int16)
    sensed_blobs = components(sensed, SENSED_THRESHOLD)
    assert_blobs_are_the_visible_leds(sensed_blobs, [t for t in pair.leds if t.robot == ROBOT], SENSED_TOL_PX)
    assert sensed[round(h.v) - 3 : round(h.v) + 4, round(h.u) - 3 : round(h.u) + 4].max() < SENSED_THRESHOLD
