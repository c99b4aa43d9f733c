"""Occupancy grid from synthetic depth (services/planner/occupancy.py)."""

from __future__ import annotations

import time

import numpy as np
import pytest

from services.planner.config import GridParams
from services.planner.occupancy import FREE, OCCUPIED, UNKNOWN, OccupancyMap, inflate
from services.planner.synthetic import render_depth
from shared.geometry import SE2, CameraIntrinsics, camera_pose_in_base

K = CameraIntrinsics.from_vfov(320, 240, 60)
T_BC = camera_pose_in_base((0.0, 0.0, 0.55))


def observe(m: OccupancyMap, boxes, pose: SE2 | None = None, frames: int = 1, far: float = np.inf) -> None:
    T_wb = (pose or SE2()).to_se3()
    depth = render_depth(K, T_wb.compose(T_BC), boxes, far=far)
    for _ in range(frames):
        m.integrate_depth(depth, K, T_BC, T_wb)


def cell(m: OccupancyMap, x: float, y: float) -> int:
    win = m.window((0.0, 0.0), 60.0)
    r, c = win.to_cell((x, y))
    return int(win.to_int8()[r, c])


@pytest.fixture
def grid() -> OccupancyMap:
    return OccupancyMap(GridParams(size_m=100.0))


def test_wall_at_5m_occupied_free_before_unknown_behind(grid):
    observe(grid, [(5.0, -3.0, 0.0, 5.4, 3.0, 3.0)])
    for x in (1.0, 2.0, 3.0, 4.0, 4.6):
        assert cell(grid, x, 0.0) == FREE, x
    assert cell(grid, 5.1, 0.0) == OCCUPIED
    assert cell(grid, 5.1, 1.5) == OCCUPIED
    for x in (6.0, 8.0, 12.0):
        assert cell(grid, x, 0.0) == UNKNOWN, x
    assert cell(grid, -3.0, 0.0) == UNKNOWN  # behind the camera


def test_height_band(grid):
    low = (3.0, -1.0, 0.0, 3.4, 1.0, 0.1)  # a kerb: below the band, ground
    overhead = (6.0, -1.0, 2.5, 6.4, 1.0, 3.5)  # a sign above the band
    observe(grid, [low, overhead])
    assert cell(grid, 3.1, 0.0) == FREE
    assert cell(grid, 6.1, 0.0) == FREE


def test_beyond_range_is_free_up_to_max_ray(grid):
    observe(grid, [], far=np.inf)  # open ground to the horizon, sky = inf
    assert cell(grid, 15.0, 0.0) == FREE
    assert cell(grid, 19.5, 0.0) == FREE
    assert cell(grid, 22.0, 0.0) == UNKNOWN


def test_memory_between_frames_and_pose(grid):
    wall = [(5.0, -3.0, 0.0, 5.4, 3.0, 3.0)]
    observe(grid, wall)
    # Turn around: the wall is behind the camera now, and stays in the map.
    observe(grid, wall, pose=SE2(0.0, 0.0, np.pi))
    assert cell(grid, 5.1, 0.0) == OCCUPIED
    assert cell(grid, -4.0, 0.0) == FREE
    # A translated pose maps the same wall to the same cells.
    observe(grid, wall, pose=SE2(1.0, 0.5, 0.0))
    assert cell(grid, 5.1, 0.0) == OCCUPIED


def test_log_odds_clamped_and_cleared_by_misses(grid):
    observe(grid, [(5.0, -3.0, 0.0, 5.4, 3.0, 3.0)], frames=50)
    assert grid.logodds.max() <= grid.p.l_max + 1e-6 and grid.logodds.min() >= grid.p.l_min - 1e-6
    for _ in range(30):  # the wall is gone: misses clear it
        observe(grid, [])
    assert cell(grid, 5.1, 0.0) == FREE


def test_inflation_by_robot_radius(grid):
    observe(grid, [(5.0, -3.0, 0.0, 5.4, 3.0, 3.0)])
    win = grid.window((0.0, 0.0), 30.0)
    r, c = win.to_cell((4.9, 0.0))  # the cell in front of the wall's first cell: 0.2 m < 0.35 m
    assert win.lethal[r, c] and not win.occupied[r, c]
    r, c = win.to_cell((4.7, 0.0))  # two cells (0.4 m) away: outside the 0.35 m radius
    assert not win.lethal[r, c]


def test_inflate_is_euclidean():
    occ = np.zeros((21, 21), bool)
    occ[10, 10] = True
    lethal = inflate(occ, 0.2, 0.35)
    assert lethal[10, 11] and lethal[11, 11] and not lethal[10, 12]  # 0.2 and 0.28 m in, 0.4 m out
    assert inflate(occ, 0.2, 0.4)[10, 12]


def test_window_clipped_at_map_edge(grid):
    grid.ensure_origin((0.0, 0.0))
    win = grid.window((49.0, 49.0), 20.0)
    assert win.shape[0] < 100 and win.shape[1] < 100
    win = grid.window((500.0, 500.0), 20.0)  # far outside: an empty unknown window, not an error
    assert win.unknown.all()


def test_update_cost_flat_in_explored_area():
    """The update touches only the sensor footprint: a 400 m x 400 m explored map costs the same."""
    depth_K = CameraIntrinsics.from_vfov(640, 480, 60)
    T_wb = SE2().to_se3()
    depth = render_depth(depth_K, T_wb.compose(T_BC), [(8.0, -3.0, 0.0, 8.4, 3.0, 3.0)])

    def timed(m: OccupancyMap) -> float:
        m.integrate_depth(depth, depth_K, T_BC, T_wb)  # warm-up (ray cache)
        t = time.perf_counter()
        for _ in range(5):
            m.integrate_depth(depth, depth_K, T_BC, T_wb)
        return (time.perf_counter() - t) / 5

    small = OccupancyMap(GridParams(size_m=60.0))
    big = OccupancyMap(GridParams(size_m=420.0))
    big.ensure_origin((0.0, 0.0))
    big.known[:] = True
    big.logodds[:] = big.p.l_miss
    assert timed(big) < 3 * timed(small) + 0.005
