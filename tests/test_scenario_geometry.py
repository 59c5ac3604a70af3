"""The floor-plan geometry (sim.scenario.geometry) on cases with known answers, and the one footprint that the
loader and the placement of robots share."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sim.placement import footprint
from sim.scenario import load_scenario
from sim.scenario.geometry import (
    counter_clockwise,
    footprint_corners,
    point_in_polygon,
    polygon_problem,
    polygons_overlap,
    segments_intersect,
    signed_area,
)

SQUARE = [(0.0, 0.0), (1.0, 0.0), (1.0, 1.0), (0.0, 1.0)]


@pytest.mark.parametrize(
    ("a", "b", "c", "d", "hit"),
    [
        ((0, 0), (1, 1), (0, 1), (1, 0), True),  # crossing
        ((0, 0), (1, 0), (1, 0), (2, 0), True),  # touching end to end
        ((0, 0), (1, 0), (0.5, 0), (0.5, 1), True),  # T
        ((0, 0), (1, 0), (0, 1), (1, 1), False),  # parallel
        ((0, 0), (1, 0), (2, 0), (3, 0), False),  # collinear, apart
    ],
)
def test_segments(a, b, c, d, hit) -> None:
    assert segments_intersect(a, b, c, d) is hit
    assert segments_intersect(c, d, a, b) is hit


def test_polygons() -> None:
    assert signed_area(SQUARE) == 1.0 and signed_area(SQUARE[::-1]) == -1.0
    assert counter_clockwise(SQUARE[::-1])[0] == SQUARE[::-1][0] and signed_area(counter_clockwise(SQUARE[::-1])) > 0
    assert polygon_problem(SQUARE) is None
    assert "intersect" in polygon_problem([(0.0, 0.0), (1.0, 1.0), (1.0, 0.0), (0.0, 1.0)])  # a bow tie
    assert "coincide" in polygon_problem([(0.0, 0.0), (0.0, 0.0), (1.0, 0.0), (0.0, 1.0)])
    assert "overlap" in polygon_problem([(0.0, 0.0), (1.0, 0.0), (2.0, 0.0)])  # folds back on itself
    assert point_in_polygon((0.5, 0.5), SQUARE) and not point_in_polygon((1.5, 0.5), SQUARE)
    inner = [(0.4, 0.4), (0.6, 0.4), (0.6, 0.6), (0.4, 0.6)]
    far = [(2.0, 2.0), (3.0, 2.0), (3.0, 3.0)]
    assert polygons_overlap(SQUARE, inner) and polygons_overlap(inner, SQUARE)  # one inside the other
    assert polygons_overlap(SQUARE, [(1.0, 0.5), (2.0, 0.5), (2.0, 1.5)])  # touching
    assert not polygons_overlap(SQUARE, far)


def test_footprint_is_one_rectangle_everywhere() -> None:
    pose = (2.0, 1.0, math.radians(30.0))
    corners = footprint_corners((0.8, 0.4), pose)
    c, s = math.cos(pose[2]), math.sin(pose[2])
    forward, left = np.array([c, s]), np.array([-s, c])
    expected = [
        np.array(pose[:2]) + 0.4 * forward + 0.2 * left,
        np.array(pose[:2]) + 0.4 * forward - 0.2 * left,
        np.array(pose[:2]) - 0.4 * forward - 0.2 * left,
        np.array(pose[:2]) - 0.4 * forward + 0.2 * left,
    ]
    np.testing.assert_allclose(corners, expected, atol=1e-12)
    grown = footprint_corners((0.8, 0.4), pose, 0.05)
    np.testing.assert_allclose(np.linalg.norm(grown[0] - grown[1]), 0.5, atol=1e-12)
    robot = load_scenario().robot()
    np.testing.assert_array_equal(
        footprint(robot, np.array(pose), 0.05), footprint_corners(robot.footprint, pose, 0.05)
    )
