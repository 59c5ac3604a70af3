"""Tests for planning.path: the generalized-Voronoi geometric path."""

import math
from types import SimpleNamespace

import numpy as np
import pytest

from planning.path import FreeSpace, PathError, find_path, straight_path

BOX = ((4.5, 0.7), (5.5, 0.7), (5.5, 1.3), (4.5, 1.3))


def corridor(*polys, names=None):
    return FreeSpace((10.0, 2.0), tuple(np.array(p) for p in polys), names or tuple(f"p{i}" for i in range(len(polys))))


def test_corridor_path_around_an_obstacle():
    space = corridor(BOX)
    radius, step = 0.3, 0.1
    path = find_path(space, (0.6, 1.0), (9.4, 1.0, 0.0), radius, step)
    np.testing.assert_allclose(path.points[0], [0.6, 1.0], atol=1e-12)
    np.testing.assert_allclose(path.points[-1], [9.4, 1.0], atol=1e-12)
    # clearance >= radius at every sample and along every driven chord (exact, against the true edges)
    assert np.all(space.clearance(path.points) >= radius)
    assert path.clearance >= radius
    assert np.all(space.segment_clearance(path.points[:-1], path.points[1:]) >= radius)
    # it goes around the box: where it passes the box it is above or below it by at least the radius
    over = (path.points[:, 0] > 4.5) & (path.points[:, 0] < 5.5)
    assert over.any()
    y = path.points[over, 1]
    assert np.all(y >= 1.3 + radius) or np.all(y <= 0.7 - radius)
    # samples uniformly spaced in arc length, every <= step; chords at most that long
    ds = np.diff(path.s)
    assert np.allclose(ds, ds[0], rtol=0, atol=1e-12) and ds[0] <= step + 1e-12
    assert path.length == pytest.approx(ds[0] * (len(path) - 1))
    chords = np.linalg.norm(np.diff(path.points, axis=0), axis=1)
    assert np.all(chords <= ds[0] + 1e-12) and np.all(chords >= 0.8 * ds[0])
    # headings are the bearings of the chords (the last repeats the arriving one)
    bear = np.arctan2(np.diff(path.points[:, 1]), np.diff(path.points[:, 0]))
    np.testing.assert_allclose(path.headings[:-1], bear)
    assert path.headings[-1] == bear[-1]
    # shorter than going around the whole corridor, longer than the straight line
    assert 8.8 < path.length < 12.0


def test_unreachable_goal_fails_clearly():
    wall = ((6.0, 0.0), (6.2, 0.0), (6.2, 2.0), (6.0, 2.0))
    with pytest.raises(PathError, match="not reachable"):
        find_path(corridor(BOX, wall), (0.6, 1.0), (9.4, 1.0), 0.3, 0.1)
    # a gap narrower than the robot
    narrow = ((6.0, 0.0), (6.2, 0.0), (6.2, 1.5), (6.0, 1.5))
    with pytest.raises(PathError, match="not reachable"):
        find_path(corridor(narrow), (0.6, 1.0), (9.4, 1.0), 0.3, 0.1)
    # and it passes when the robot is small enough
    p = find_path(corridor(narrow), (0.6, 1.0), (9.4, 1.0), 0.2, 0.1)
    assert p.clearance >= 0.2


def test_bad_endpoints_fail_clearly():
    space = corridor(BOX)
    with pytest.raises(PathError, match="not in free space"):
        find_path(space, (5.0, 1.0), (9.4, 1.0), 0.3, 0.1)
    with pytest.raises(PathError, match="clearance"):
        find_path(space, (0.1, 1.0), (9.4, 1.0), 0.3, 0.1)
    with pytest.raises(PathError, match="not in free space"):
        find_path(space, (0.6, 1.0), (10.5, 1.0), 0.3, 0.1)


def test_free_space_from_duck_typed_room_and_walls():
    room = SimpleNamespace(
        size=(6.0, 4.0), walls=(SimpleNamespace(name="w", start=(3.0, 0.0), end=(3.0, 2.8), thickness=0.1),)
    )
    obstacles = (SimpleNamespace(name="crate", polygon=((1.0, 2.8), (1.6, 2.8), (1.6, 3.4), (1.0, 3.4))),)
    space = FreeSpace.from_room(room, obstacles)
    assert space.names == ("wall:w", "obstacle:crate")
    assert not space.inside_free([[3.0, 1.0]])[0] and space.inside_free([[3.2, 1.0]])[0]
    path = find_path(space, (1.0, 1.0), (5.0, 1.0), 0.35, 0.1)
    assert path.clearance >= 0.35
    assert path.points[:, 1].max() > 2.8 + 0.35  # around the end of the wall


def test_lab_scenario_path():
    from sim.scenario import load_scenario

    sc = load_scenario(None)
    space = FreeSpace.from_room(sc.room, sc.obstacles)
    radius = 0.5 * math.hypot(*sc.robot().footprint)
    path = find_path(space, sc.mission.start, sc.mission.goal, radius, 0.1)
    assert path.clearance >= radius
    np.testing.assert_allclose(path.points[-1], sc.mission.goal[:2])


def test_straight_path():
    p = straight_path((0, 0), (1.0, 0.0), 0.3)
    assert len(p) == 5 and np.allclose(np.diff(p.s), 0.25)
    assert np.all(p.headings == 0.0)
