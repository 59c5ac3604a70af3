"""Two LEDs a few pixels apart (far off axis, where the fish-eye squeezes the robot's rectangle radially): each
LED's soft centroid (vision.overhead.leds.cluster_centres) counts only its own share of the light in its window, so
neither centre is pulled towards the other, the LED rectangle is found and the fix is right within its covariance.

Rendered pairs of the default scenario (sensor effects on, fixed seeds) through the region of interest a noisy prior
predicts, as ``vispos reproduce`` renders them (vispos.studies.overhead_eval.observe_pair), located with the shipped
calibrations and the scenario's systematics; the truth is the renderer's (the true lens).
"""

from __future__ import annotations

import numpy as np
import pytest

from sim.systematics import overhead_systematics
from uncertainty.se2 import wrap_angle
from vision.overhead import leds as L  # noqa: N812
from vispos.studies.overhead_eval import observe_pair

pytestmark = pytest.mark.slow

ROBOT = "labmate"
CASES = [
    # (camera, pose, seed): 68-69 deg off axis, the two short sides of the rectangle 3.6-4.5 px long; before the
    # light was split, each of these pairs was refused (`no_pattern`, `ambiguous` on cam_east): the centres of each
    # short side pulled towards each other
    ("cam_west", (9.21914, 2.510898, 1.595114), 0),
    ("cam_west", (9.21914, 2.510898, 1.595114), 2),
    ("cam_west", (9.032208, 3.7862, 1.839786), 5),
    ("cam_east", (0.543275, 1.590247, 1.911976), 1),
]
CENTRE_TOL_PX = 0.35
"""Largest error allowed of a matched LED centre against the LED's true image (measured after the split: 0.05-0.28 px
on these pairs)."""
D2_MAX = 16.0
"""Largest squared Mahalanobis distance of the fix to the truth (chi-square of 3 degrees of freedom above it:
0.1 %)."""


@pytest.mark.parametrize(("camera", "pose", "seed"), CASES)
def test_close_leds_are_located_within_their_covariance(lab, lab_testbed, shipped_calibrations, camera, pose, seed):
    spec = lab.robot(ROBOT)
    calib = shipped_calibrations[camera]
    truth = np.asarray(pose, dtype=float)
    obs = observe_pair(
        lab_testbed,
        lab_testbed.fisheye(camera),
        calib,
        spec,
        truth,
        np.random.default_rng(seed),
        systematics=overhead_systematics(lab, camera, spec.name),
    )
    leds = {t.index: np.array([t.u, t.v]) for t in obs.pair.leds if t.robot == spec.name and t.visible}
    gaps = [np.hypot(*(leds[i] - leds[j])) for i in leds for j in leds if i < j]
    assert len(leds) == 4 and min(gaps) < 4.0  # the case is what it says
    res = obs.result
    assert res.ok, (res.reason, res.diagnostics)
    for k, centre in enumerate(res.centres_px):
        if centre is not None:
            assert np.hypot(*(np.asarray(centre) - leds[k])) < CENTRE_TOL_PX, (k, centre, leds[k])
    e = res.pose - truth
    e[2] = wrap_angle(e[2])
    assert float(e @ np.linalg.solve(res.cov, e)) < D2_MAX


def _blob(shape: tuple[int, int], centre: tuple[float, float], peak: float, sigma: float) -> np.ndarray:
    vv, uu = np.mgrid[: shape[0], : shape[1]]
    return peak * np.exp(-((uu - centre[0]) ** 2 + (vv - centre[1]) ** 2) / (2.0 * sigma**2))


def test_the_soft_centroid_splits_the_light_of_two_close_blobs():
    """Two blurred point images 3.5 px apart in a difference image: each soft centre lies within 0.06 px of its
    blob (a window holding both put the brighter one's 0.71 px towards the other); an isolated blob's centre is the one
    the window alone gives."""
    a, b = (10.3, 12.2), (13.6, 13.4)
    diff = (_blob((25, 25), a, 150.0, 0.7) + _blob((25, 25), b, 120.0, 0.7)).astype(np.float32)
    clusters = L.label_clusters(L.threshold(diff, 60.0), diff)
    assert len(clusters) == 2
    centres = L.cluster_centres(clusters, "soft", diff, 10.0, 2)
    order = np.argsort(centres[:, 0])
    assert np.hypot(*(centres[order[0]] - a)) < 0.06 and np.hypot(*(centres[order[1]] - b)) < 0.06
    # far apart, nothing is split: the same centre as a window of one blob
    alone = _blob((25, 25), a, 150.0, 0.7).astype(np.float32)
    far = alone + _blob((25, 25), (20.0, 20.0), 120.0, 0.7).astype(np.float32)
    one = L.label_clusters(L.threshold(alone, 60.0), alone)
    two = L.label_clusters(L.threshold(far, 60.0), far)
    c_one = L.cluster_centres(one, "soft", alone, 10.0, 2)
    c_two = L.cluster_centres(two, "soft", far, 10.0, 2)
    assert np.array_equal(c_two[np.argmin(c_two[:, 0])], c_one[0])
