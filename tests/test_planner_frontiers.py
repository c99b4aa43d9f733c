"""Frontier extraction on synthetic grids (services/planner/frontiers.py)."""

from __future__ import annotations

import numpy as np

from services.planner.config import FrontierParams
from services.planner.frontiers import Frontier, as_points, extract, frontier_mask
from services.planner.occupancy import GridWindow, inflate


def window(free: np.ndarray, occupied: np.ndarray | None = None, res: float = 0.2) -> GridWindow:
    occ = np.zeros_like(free) if occupied is None else occupied
    lethal = inflate(occ, res, 0.4)
    return GridWindow(origin=(-10.0, -10.0), resolution=res, occupied=occ, free=free & ~occ,
                      unknown=~(free | occ), lethal=lethal)


P = FrontierParams(min_distance_m=0.0, max_distance_m=100.0, split_angle_deg=360.0)


def test_free_square_has_frontier_on_its_border():
    free = np.zeros((100, 100), bool)
    free[30:70, 30:70] = True  # 8 m x 8 m of free space around the robot at (0, 0)
    win = window(free)
    mask = frontier_mask(win, P)
    assert mask[30, 50] and mask[69, 50] and mask[50, 30] and mask[50, 69]
    assert not mask[50, 50]
    fr = extract(win, (0.0, 0.0), P)
    assert len(fr) == 1 and fr[0].size == mask.sum()
    r, c = win.to_cell(fr[0].point)
    assert mask[r, c]  # the representative point is a frontier (free, non-lethal) cell


def test_split_by_bearing_and_min_size():
    free = np.zeros((100, 100), bool)
    free[30:70, 30:70] = True
    win = window(free)
    fr = extract(win, (0.0, 0.0), P.model_copy(update={"split_angle_deg": 45.0}))
    assert len(fr) == 8
    assert extract(win, (0.0, 0.0), P.model_copy(update={"split_angle_deg": 45.0, "min_cluster_cells": 100})) == []


def test_small_clusters_dropped_and_distance_sorted():
    free = np.zeros((100, 100), bool)
    free[45:55, 45:90] = True  # a corridor to the east (robot at its west end)
    free[20, 20] = True  # a lone free cell: a 1-cell frontier
    win = window(free)
    fr = extract(win, (0.0, 0.0), P.model_copy(update={"min_cluster_cells": 3, "require_reachable": False,
                                                        "split_angle_deg": 30.0}))
    assert all(f.size >= 3 for f in fr)
    assert [f.distance for f in fr] == sorted(f.distance for f in fr)


def test_unreachable_frontier_behind_wall_excluded():
    free = np.zeros((100, 100), bool)
    free[40:60, 40:60] = True  # the robot's room
    free[40:60, 75:95] = True  # another room, not connected
    occ = np.zeros_like(free)
    occ[38:62, 61:63] = True
    win = window(free, occ)
    fr = extract(win, (0.0, 0.0), P)
    assert fr and all(f.point[0] < 3.0 for f in fr)
    fr_all = extract(win, (0.0, 0.0), P.model_copy(update={"require_reachable": False}))
    assert any(f.point[0] > 4.0 for f in fr_all)


def test_no_frontier_when_all_known():
    free = np.ones((50, 50), bool)
    assert extract(window(free), (0.0, 0.0), P) == []


def test_as_points_keeps_the_nearest_in_order_and_drops_what_float32_cannot_hold():
    def f(x: float, y: float) -> Frontier:
        return Frontier(point=(x, y), centroid=(x, y), size=5, distance=float(np.hypot(x, y)), bearing=0.0)

    fs = [f(9.0, 0.0), f(1.0, 1.0), f(0.0, -4.0), f(1e300, 0.0)]
    pts = as_points(fs, 3)
    assert pts.dtype == np.float32 and pts.tolist() == [[1.0, 1.0], [0.0, -4.0], [9.0, 0.0]]
    assert as_points(fs, 0).shape == (0, 2)
    assert as_points(fs, 10).shape == (3, 2)  # the one at 1e300 m does not fit the wire's float32
