"""Direction-guided frontier selection and the virtual goal (services/planner/selection.py)."""

from __future__ import annotations

import math

import numpy as np

from services.planner.config import SelectionParams
from services.planner.frontiers import Frontier
from services.planner.occupancy import GridWindow
from services.planner.selection import free_distance_along, keep_previous, select_frontier, virtual_goal

P = SelectionParams()


def fr(bearing_deg: float, dist: float) -> Frontier:
    b = math.radians(bearing_deg)
    pt = (dist * math.cos(b), dist * math.sin(b))
    return Frontier(point=pt, centroid=pt, size=20, distance=dist, bearing=b)


def test_picks_frontier_aligned_with_heading():
    cands = [fr(90, 5), fr(-5, 10), fr(170, 3), fr(45, 8)]
    assert select_frontier(cands, 0.0, P) is cands[1]
    assert select_frontier(cands, math.radians(80), P) is cands[0]
    assert select_frontier(cands, math.pi, P) is cands[2]


def test_distance_breaks_ties_and_visited_penalised():
    near, far = fr(10, 4), fr(10, 18)
    assert select_frontier([far, near], 0.0, P) is near
    assert select_frontier([far, near], 0.0, P, visited=[near.point]) is far


def test_cone_and_fallback_outside_max_align():
    behind = [fr(150, 5)]
    assert select_frontier(behind, 0.0, P) is behind[0]  # nothing inside max_align: best of the rest
    assert select_frontier(behind, 0.0, P, cone_deg=60) is None


def test_heading_wraps():
    cands = [fr(175, 5), fr(0, 5)]
    assert select_frontier(cands, math.radians(-178), P) is cands[0]


def _win(lethal: np.ndarray) -> GridWindow:
    z = np.zeros_like(lethal)
    return GridWindow(origin=(-10.0, -10.0), resolution=0.2, occupied=lethal.copy(), free=~lethal, unknown=z,
                      lethal=lethal)


def test_virtual_goal_free_and_blocked():
    lethal = np.zeros((100, 100), bool)
    win = _win(lethal)
    g = virtual_goal(win, (0.0, 0.0), 0.0, P)
    assert g is not None and math.isclose(g[0], P.virtual_goal_m, abs_tol=0.11) and abs(g[1]) < 1e-9
    lethal[:, 60:62] = True  # a wall 2 m ahead (x = 2.0 .. 2.4)
    win = _win(lethal)
    assert 1.5 <= free_distance_along(win, (0.0, 0.0), 0.0, 5.0) < 2.0
    g = virtual_goal(win, (0.0, 0.0), 0.0, P)
    assert g is not None and g[0] < 2.0
    lethal[:, 52:54] = True  # now 0.4 m ahead: blocked
    assert virtual_goal(_win(lethal), (0.0, 0.0), 0.0, P) is None
    assert virtual_goal(_win(lethal), (0.0, 0.0), math.pi / 2, P) is not None


def test_keep_previous_hysteresis():
    old, new = fr(20, 8), fr(-18, 8)
    moved = Frontier(point=(old.point[0] + 0.5, old.point[1]), centroid=old.centroid, size=20, distance=8.4,
                     bearing=old.bearing)
    assert keep_previous([moved, new], new, old.point, P) is moved  # the old one (shifted) is still there
    assert keep_previous([new], new, old.point, P) is new  # gone: take the new best
    assert keep_previous([moved, new], new, None, P) is new
