"""A* on the inflated grid (services/planner/astar.py)."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from services.planner.astar import astar, plan
from services.planner.config import PathParams
from services.planner.occupancy import GridWindow


def test_astar_straight_and_around_wall():
    cost = np.ones((30, 30), np.float32)
    path, ok, _ = astar(cost, (15, 2), (15, 27))
    assert ok and path[0] == (15, 2) and path[-1] == (15, 27) and len(path) == 26
    cost[5:30, 15] = np.inf  # a wall with a gap at the top
    path, ok, _ = astar(cost, (15, 2), (15, 27))
    assert ok and all(np.isfinite(cost[r, c]) for r, c in path)
    assert min(r for r, _ in path) < 5  # went through the gap
    for (r0, c0), (r1, c1) in itertools.pairwise(path):
        assert max(abs(r1 - r0), abs(c1 - c0)) == 1


def test_astar_unreachable_returns_partial():
    cost = np.ones((20, 20), np.float32)
    cost[:, 10] = np.inf
    path, ok, _ = astar(cost, (5, 2), (5, 18))
    assert not ok and path[-1][1] == 9  # the closest it could get


def test_astar_no_corner_cutting():
    cost = np.ones((3, 3), np.float32)
    cost[0, 1] = cost[1, 0] = np.inf
    _path, ok, _ = astar(cost, (0, 0), (1, 1))
    assert not ok


def _win(occ: np.ndarray, res: float = 0.2) -> GridWindow:
    from services.planner.occupancy import inflate

    lethal = inflate(occ, res, 0.4)
    return GridWindow(origin=(-10.0, -10.0), resolution=res, occupied=occ, free=~occ,
                      unknown=np.zeros_like(occ), lethal=lethal)


def test_plan_around_wall_in_world_coordinates():
    occ = np.zeros((100, 100), bool)
    occ[20:80, 60:62] = True  # wall at x = 2.0 .. 2.4 m, y = -6 .. 6 m
    win = _win(occ)
    res = plan(win, (0.0, 0.0), (5.0, 0.0), PathParams())
    assert res.reached
    assert np.allclose(res.path[0], (0.0, 0.0)) and np.allclose(res.path[-1], (5.0, 0.0))
    assert np.abs(res.path[:, 1]).max() > 6.0  # around the wall's end
    rc = win.to_cell(res.path)
    assert not win.occupied[rc[:, 0], rc[:, 1]].any()


def test_plan_goal_in_obstacle_moved_and_escape_from_inflation():
    occ = np.zeros((100, 100), bool)
    occ[45:55, 70:75] = True
    win = _win(occ)
    res = plan(win, (0.0, 0.0), (4.5, 0.0), PathParams())  # goal inside the block
    assert res.reached and len(res.path) > 1 and res.goal != (4.5, 0.0)
    res = plan(win, (3.7, 0.0), (-5.0, 0.0), PathParams())  # start inside the inflation
    assert res.reached and math.isclose(res.path[-1][0], -5.0)


@pytest.mark.parametrize("start", [(-1.7, 0.1), (1.9, -5.9)])  # beside a rock; beside the wall, 6 m from the hole
def test_escape_from_inflation_never_squeezes_through_a_gap_narrower_than_the_robot(start):
    """Escape mode made every inflated cell of the window passable, so a robot that stood inside
    some inflation was planned through a 0.2 m hole in a wall (found in review)."""
    occ = np.zeros((100, 100), bool)
    occ[:, 60] = True  # a wall across the window at x = 2.1 m ...
    occ[50, 60] = False  # ... with one free cell, far narrower than the robot
    occ[50, 40] = True  # a rock at x = -1.9 m
    win = _win(occ)
    s = win.to_cell(np.array([start]))[0]
    assert win.lethal[s[0], s[1]]  # the robot stands inside the inflation
    res = plan(win, start, (5.0, 0.1), PathParams())
    rc = win.to_cell(res.path) if len(res.path) else np.zeros((0, 2), int)
    assert not (rc[:, 1] >= 60).any()  # (the goal beyond the wall is redirected to the nearest reachable cell)
    assert len(res.path) > 1 and not win.lethal[rc[-1, 0], rc[-1, 1]]  # it still leaves the inflation


def test_plan_goal_outside_window_pulled_in():
    win = _win(np.zeros((100, 100), bool))
    res = plan(win, (0.0, 0.0), (100.0, 0.0), PathParams())
    assert len(res.path) > 1 and 9.0 < res.path[-1][0] < 10.0


def test_plan_unreachable_goal_aims_at_nearest_reachable_cell_quickly():
    occ = np.zeros((100, 100), bool)
    occ[:, 60:62] = True  # a wall across the whole window
    res = plan(_win(occ), (0.0, 0.0), (5.0, 0.0), PathParams())
    assert len(res.path) > 1 and res.goal[0] < 2.0  # the goal moved to this side of the wall
    assert res.expansions < 500
