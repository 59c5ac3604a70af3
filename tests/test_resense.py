"""Re-sensing (``vision.landmark.resense``): a detection measures its own edges' per-frame noise on the image.

Ground truth is the scatter over many sensed frames of one clean render: the lines' offsets edge by edge, and
the pose, judged against the chi-square band of its frame-level NEES. Fixed seeds.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from scipy import stats

from sim.scenario import Scenario
from uncertainty.se2 import wrap_angle
from vision.landmark.config import DEFAULT_CONFIG
from vision.landmark.resense import image_rng
from vispos.studies.landmark_eval import observe_onboard, onboard_detector, render_onboard, sample_poses

SENSINGS = 30


@pytest.fixture(scope="module")
def views(lab: Scenario, lab_testbed) -> list[dict]:
    """Four views of the lab's landmarks at 1-5 m (seed 8), each sensed SENSINGS times: per frame the re-sensed
    detection's pose, cov_frame, per-edge noise as re-sensed (before the calibrated correction) and line offsets,
    and the calibrated model's cov_frame."""
    spec = lab.robot()
    detect = onboard_detector(lab, spec.name)
    model_only = dataclasses.replace(DEFAULT_CONFIG, noise_draws=0)
    rng = np.random.default_rng(8)
    out = []
    for s in sample_poses(lab, spec, 4, rng, strata=4, angle_strata=1):
        lab_testbed.place(spec.name, s.pose)
        clean = render_onboard(lab_testbed, spec.name, s.landmark)
        frames = []
        for _ in range(SENSINGS):
            image = observe_onboard(lab_testbed, spec.name, s.landmark, rng, clean=clean).image
            det = next(d for d in detect(image).detections if d.id == s.landmark)
            model = next(d for d in detect(image, config=model_only).detections if d.id == s.landmark)
            assert det.pose is not None and model.pose is not None and det.reason is None
            sheet = det.diagnostics["sheet"]
            found = [sheet["edges"][k] for k in ("inner", "outer")]
            lines = [np.full((4, 3), np.nan) if e is None else np.asarray(e["lines"]) for e in found]
            counts = [np.full(4, np.nan) if e is None else np.asarray(e["n_inliers"]) for e in found]
            corners = [np.full((4, 2), np.nan) if e is None else np.asarray(e["corners_px"]) for e in found]
            mids = [0.5 * (c + np.roll(c, -1, axis=0)) for c in corners]  # side k runs from corner k to k + 1
            frames.append(
                {
                    "pose": det.pose,
                    "cov": det.cov_frame,
                    "model_cov": model.cov_frame,
                    "noise": np.array(sheet["noise_px"], dtype=float) / np.sqrt(sheet["resense_factor"]),
                    "lines": np.concatenate(lines),
                    "mids": np.concatenate(mids),
                    "n": np.concatenate(counts).astype(float),
                    "source": sheet["noise_source"],
                }
            )
        out.append({"distance": s.distance_m, "frames": frames})
    return out


def test_the_same_image_gives_the_same_covariance(lab: Scenario, lab_testbed) -> None:
    """The draws are seeded by the image: detecting one frame twice gives the same cov_frame, another frame
    another draw."""
    spec = lab.robot()
    s = sample_poses(lab, spec, 1, np.random.default_rng(3))[0]
    lab_testbed.place(spec.name, s.pose)
    image = observe_onboard(lab_testbed, spec.name, s.landmark, np.random.default_rng(4)).image
    detect = onboard_detector(lab, spec.name)
    a, b = (next(d for d in detect(image).detections if d.id == s.landmark) for _ in range(2))
    assert a.diagnostics["sheet"]["noise_source"] == "resensed"
    assert np.array_equal(a.cov_frame, b.cov_frame)
    other = image.copy()
    other[0, 0] ^= 1
    assert image_rng(image).integers(1 << 30) != image_rng(other).integers(1 << 30)


@pytest.mark.slow
def test_resensed_edge_noise_is_the_lines_scatter(views: list[dict]) -> None:
    """Edge by edge, the re-sensed noise predicts the variance of the line's offset over the frames (the offset
    of each frame's line at the first frame's side midpoint): the mean log ratio over the edges of four views
    is within +-0.2 (30 frames: one edge's log ratio scatters by ~0.26 from sampling alone, the edges of one view
    share its render; measured +0.02 over 32 edges)."""
    logs = []
    for v in views:
        frames = v["frames"]
        ref = frames[0]["lines"]
        for k in range(8):
            a, b, _ = ref[k]
            if not all(np.isfinite(f["lines"][k, 0]) for f in frames):
                continue
            foot = frames[0]["mids"][k]
            offsets = []
            for f in frames:
                fa, fb, fc = f["lines"][k]
                sign = np.sign(fa * a + fb * b)
                offsets.append(sign * (fa * foot[0] + fb * foot[1] - fc))
            predicted = np.mean([f["noise"][k] ** 2 / f["n"][k] for f in frames])
            logs.append(np.log(np.var(offsets, ddof=1) / predicted))
    assert len(logs) >= 24
    assert abs(np.mean(logs)) < 0.2, f"mean log(measured / re-sensed) {np.mean(logs):+.3f} over {len(logs)} edges"


@pytest.mark.slow
def test_frame_level_nees_of_the_resensed_covariance(views: list[dict]) -> None:
    """The pose's scatter about its own mean at each view against the views' mean cov_frame: the pooled
    frame-level NEES is inside its 99.9 % chi-square band (4 views x 30 frames, 3 x 29 degrees of freedom
    each)."""
    total, dof = 0.0, 0
    for v in views:
        frames = v["frames"]
        assert all(f["source"] == "resensed" for f in frames)
        P = np.array([f["pose"] for f in frames])
        d = P - P.mean(axis=0)
        d[:, 2] = wrap_angle(d[:, 2])
        C = np.mean([f["cov"] for f in frames], axis=0)
        total += float(np.einsum("ni,ij,nj->", d, np.linalg.inv(C), d))
        dof += 3 * (len(P) - 1)
    lo, hi = stats.chi2.ppf([0.0005, 0.9995], dof)
    assert lo < total < hi, f"pooled frame NEES sum {total:.1f} outside [{lo:.1f}, {hi:.1f}] ({dof} dof)"
