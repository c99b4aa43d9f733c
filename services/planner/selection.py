"""Direction-guided goal selection: which frontier (or straight-ahead point) serves a heading best.

The heading is the live target bearing while the target is visible and memory's fused heading while
it is occluded (method §7, §9); the caller decides which. Frontier cost (lower wins):

    cost = w_align * |bearing - heading| / pi            alignment, 0 (dead ahead) .. w_align (behind)
         + w_distance * min(distance / distance_norm, 1)  prefer near frontiers: less detour, more views
         + w_visited * [within visited_radius of a searched spot]   do not search the same place twice

Frontiers more than `max_align_deg` off the heading are candidates only if no frontier is within it.
Defaults (1.0 / 0.15 / 1.0, norm 20 m): alignment dominates (a frontier 10 deg off at 3 m and one
dead ahead at 15 m cost about the same), and a visited frontier loses to any unvisited one within
~150 deg. Near frontiers at the edges of the camera's field of view are always there and mostly
useless, hence frontier.min_distance_m = 3 m.

The "virtual goal" (EZREAL's frontier node publishes one 0.5 m along the bearing while the target is
visible; we look further, the target being far beyond depth range) is the farthest point along the
heading, up to `virtual_goal_m`, whose straight segment from the robot crosses no lethal cell.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from services.planner.config import SelectionParams
from services.planner.frontiers import Frontier
from services.planner.occupancy import GridWindow
from shared.geometry import wrap_angle


def frontier_cost(f: Frontier, heading: float, visited: Sequence[tuple[float, float]], p: SelectionParams) -> float:
    align = abs(float(wrap_angle(f.bearing - heading)))
    cost = p.w_align * align / math.pi + p.w_distance * min(f.distance / p.distance_norm_m, 1.0)
    if any(math.hypot(f.point[0] - v[0], f.point[1] - v[1]) <= p.visited_radius_m for v in visited):
        cost += p.w_visited
    return cost


def in_cone(frontiers: Sequence[Frontier], heading: float, cone_deg: float) -> list[Frontier]:
    limit = math.radians(cone_deg)
    return [f for f in frontiers if abs(float(wrap_angle(f.bearing - heading))) <= limit]


def select_frontier(
    frontiers: Sequence[Frontier],
    heading: float,
    p: SelectionParams,
    visited: Sequence[tuple[float, float]] = (),
    cone_deg: float | None = None,
) -> Frontier | None:
    """The lowest-cost frontier; with `cone_deg`, only frontiers inside that cone count at all."""
    inside = in_cone(frontiers, heading, cone_deg if cone_deg is not None else p.max_align_deg)
    pool = inside if (inside or cone_deg is not None) else list(frontiers)
    if not pool:
        return None
    return min(pool, key=lambda f: frontier_cost(f, heading, visited, p))


def keep_previous(
    frontiers: Sequence[Frontier], best: Frontier | None, previous: tuple[float, float] | None, p: SelectionParams
) -> Frontier | None:
    """Hysteresis: stay with the frontier chosen last cycle while one is still within stick_radius_m
    of it (representative points shift a little as the map grows), so the robot does not dither
    between two similar frontiers. A new best wins once the old one is gone."""
    if previous is None or best is None or p.stick_radius_m <= 0:
        return best
    near = [f for f in frontiers if math.hypot(f.point[0] - previous[0], f.point[1] - previous[1]) <= p.stick_radius_m]
    return min(near, key=lambda f: math.hypot(f.point[0] - previous[0], f.point[1] - previous[1])) if near else best


def free_distance_along(win: GridWindow, start_xy: tuple[float, float], bearing: float, max_m: float) -> float:
    """How far one can go straight from `start_xy` along `bearing` before a lethal cell (m)."""
    step = 0.5 * win.resolution
    ts = np.arange(step, max_m + 1e-9, step)
    if ts.size == 0:
        return 0.0
    pts = np.stack([start_xy[0] + ts * math.cos(bearing), start_xy[1] + ts * math.sin(bearing)], axis=-1)
    rc = win.to_cell(pts)
    ok = win.inside(rc)
    blocked = np.zeros(ts.size, bool)
    blocked[ok] = win.lethal[rc[ok, 0], rc[ok, 1]]
    # Leaving the window counts as blocked: nothing is known there, and A* cannot plan there.
    blocked |= ~ok
    start_rc = win.to_cell(start_xy)
    if win.inside(start_rc) and win.lethal[start_rc[0], start_rc[1]]:
        # Starting inside the inflation (close to an obstacle): only the first *occupied* cell blocks.
        blocked = ~ok
        blocked[ok] = win.occupied[rc[ok, 0], rc[ok, 1]]
    hits = np.nonzero(blocked)[0]
    if hits.size == 0:
        return float(ts[-1])
    return float(ts[hits[0]] - step) if hits[0] > 0 else 0.0


def virtual_goal(
    win: GridWindow, robot_xy: tuple[float, float], bearing: float, p: SelectionParams, length_m: float | None = None
) -> tuple[float, float] | None:
    """A goal straight along `bearing` when that space is free, else None (blocked within min)."""
    want = length_m if length_m is not None else p.virtual_goal_m
    free = free_distance_along(win, robot_xy, bearing, want)
    if free < min(p.virtual_goal_min_m, want):
        return None
    return (robot_xy[0] + free * math.cos(bearing), robot_xy[1] + free * math.sin(bearing))
