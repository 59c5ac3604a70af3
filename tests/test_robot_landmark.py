"""A landmark carried by a robot (the cooperative experiment of paper Fig. 10): rendered on the robot's
rear panel, moving with it, with ground-truth corners, and read by the landmark pipeline."""

from __future__ import annotations

import numpy as np
import pytest

from sim import testbed as tbmod
from sim.frames import onboard_pose
from sim.landmarks import inner_frame_corners_world
from uncertainty.onboard_camera import CameraMount
from vision.landmark.detect import detect_landmarks
from vision.pinhole import PinholeIntrinsics


@pytest.fixture(scope="module")
def seen(lab, lab_testbed):
    sc, tb = lab, lab_testbed
    carrier = tb.world.robots["labmate_b"]
    tb.place("labmate_b", [4.0, 3.0, 0.3])
    centre = carrier.landmark_corners().mean(axis=0)
    behind = np.array([4.0, 3.0]) - 2.2 * np.array([np.cos(0.3), np.sin(0.3)])
    tb.place("labmate", [*behind, tb.facing("labmate", behind, centre[:2])])
    image, truth = tb.onboard_frame("labmate", np.random.default_rng(3))
    R_wc, t_wc = onboard_pose(sc.robot("labmate").camera, tb.world.robots["labmate"].pose)
    K = tbmod.onboard_intrinsics(sc, "labmate")
    inner_w = inner_frame_corners_world(carrier.landmark_corners())
    inner_px = K.project((inner_w - t_wc) @ R_wc)
    return sc, image, truth, inner_px, K


def test_carried_sheet_is_in_the_ground_truth(seen):
    _, _, truth, _, _ = seen
    carried = [q for q in truth if q.id == 99]
    assert len(carried) == 1 and carried[0].visible and carried[0].pixels > 1000


def test_pipeline_reads_the_carried_landmark_at_its_corners(seen):
    sc, image, _, inner_px, K = seen
    cam = sc.robot("labmate").camera
    assert isinstance(K, PinholeIntrinsics)
    result = detect_landmarks(image, K, cam.pixel_pitch, cam.focal, CameraMount.of(cam), {})
    found = [d for d in result.detections if d.id == 99]
    assert len(found) == 1, result
    assert found[0].reason == "unknown_id"  # not a wall landmark: its pose comes from the carrier
    assert np.abs(np.asarray(found[0].corners_px) - inner_px).max() < 0.6
