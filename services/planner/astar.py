"""Path planning on the inflated grid: weighted A*, 8-connected, with a cost for obstacle proximity.

Why this shape:
- Planning runs on a window around the robot, max-pooled by `downsample` (the config's 1: the map's
  0.2 m cells over the 50 m window, 250^2 nodes; 2 gives 0.4 m cells and 125^2 nodes, for a slower
  machine), so a pure-Python A* stays within the cycle budget. Max-pooling the
  lethal mask is conservative: a coarse cell is blocked if any fine cell is.
- Cell cost = 1 + proximity_weight * (1 - d / margin) within `proximity_margin_m` of the inflated
  obstacles (keeps paths off walls) + `unknown_cost` in never-seen cells. Unknown is traversable:
  the goals (frontiers, points along a far target's bearing) border or lie in unknown space, and
  outdoors most of it is open ground.
- A robot that already stands inside the inflation (it happens after a turn near a wall) may leave
  through inflated-but-unoccupied cells at a high cost instead of having no path at all.
- `heuristic_weight` > 1 (weighted A*) trades optimality for fewer expansions; `max_expansions` caps
  the worst case, returning the partial path to the node closest to the goal. A goal that cannot be
  reached at all is replaced, before the search, by the reachable cell nearest to it (connected
  components), so that case costs one short search instead of a flood of the whole window.
"""

from __future__ import annotations

import heapq
import math
from dataclasses import dataclass

import cv2
import numpy as np

from services.planner.config import PathParams
from services.planner.occupancy import GridWindow

SQRT2 = math.sqrt(2.0)
_N8 = ((-1, 0, 1.0), (1, 0, 1.0), (0, -1, 1.0), (0, 1, 1.0),
       (-1, -1, SQRT2), (-1, 1, SQRT2), (1, -1, SQRT2), (1, 1, SQRT2))


def astar(
    cost: np.ndarray,
    start: tuple[int, int],
    goal: tuple[int, int],
    heuristic_weight: float = 1.0,
    max_expansions: int = 1_000_000,
) -> tuple[list[tuple[int, int]], bool, int]:
    """Cheapest 8-connected path over `cost` (>= 1 per cell, inf = blocked).

    Returns (cells from start to goal, reached, expansions). When the goal cannot be reached (or the
    expansion cap hits) the path leads to the expanded cell nearest the goal and reached is False.
    Diagonal moves may not cut the corner of a blocked cell.
    """
    H, W = cost.shape
    flat = cost.ravel().tolist()
    inf = math.inf
    s = start[0] * W + start[1]
    g = goal[0] * W + goal[1]
    gr, gc = goal
    gscore = [inf] * (H * W)
    came = [-1] * (H * W)
    closed = bytearray(H * W)
    gscore[s] = 0.0
    w = heuristic_weight

    def h(r: int, c: int) -> float:
        dr, dc = abs(r - gr), abs(c - gc)
        return w * (dr + dc + (SQRT2 - 2.0) * min(dr, dc))

    heap = [(h(*start), 0.0, s)]
    best, best_h = s, h(*start)
    expansions = 0
    reached = False
    while heap:
        _f, gs, cur = heapq.heappop(heap)
        if closed[cur]:
            continue
        closed[cur] = 1
        r, c = divmod(cur, W)
        hc = h(r, c)
        if hc < best_h:
            best, best_h = cur, hc
        if cur == g:
            reached = True
            break
        expansions += 1
        if expansions > max_expansions:
            break
        for dr, dc, step in _N8:
            nr, nc = r + dr, c + dc
            if nr < 0 or nr >= H or nc < 0 or nc >= W:
                continue
            ni = nr * W + nc
            if closed[ni]:
                continue
            cc = flat[ni]
            if cc == inf:
                continue
            if dr and dc and (flat[r * W + nc] == inf or flat[nr * W + c] == inf):
                continue
            ng = gs + step * cc
            if ng < gscore[ni]:
                gscore[ni] = ng
                came[ni] = cur
                heapq.heappush(heap, (ng + h(nr, nc), ng, ni))
    end = g if reached else best
    path = []
    while end != -1:
        path.append(divmod(end, W))
        end = came[end]
    path.reverse()
    return path, reached, expansions


@dataclass
class PlanResult:
    path: np.ndarray  # (N, 2) world points from the robot to the (possibly moved) goal
    reached: bool  # the path ends at the goal (not a partial path)
    expansions: int
    goal: tuple[float, float]  # the goal actually planned to (moved off obstacles / into the window)


def _pool(mask: np.ndarray, k: int, how: str) -> np.ndarray:
    if k == 1:
        return mask
    H, W = mask.shape
    h, w = H // k, W // k
    blocks = mask[: h * k, : w * k].reshape(h, k, w, k)
    return blocks.any(axis=(1, 3)) if how == "any" else blocks.mean(axis=(1, 3)) > 0.5


def cost_map(win: GridWindow, p: PathParams, escape_from: tuple[int, int] | None = None) -> tuple[np.ndarray, float]:
    """Per-cell traversal cost at the planning resolution (inf = blocked) and that resolution.

    escape_from: the robot's cell when it stands inside the inflation. Then the inflated, unoccupied
    cells connected to it within escape_radius_m cost escape_cost, so the robot can leave the zone
    it is in. Only those: the whole window's inflation passable let a path through a gap narrower
    than the robot (found in review)."""
    k = p.downsample
    res = win.resolution * k
    lethal = _pool(win.lethal, k, "any")
    unknown = _pool(win.unknown, k, "mean")
    cost = np.ones(lethal.shape, np.float32)
    if p.proximity_margin_m > 0 and p.proximity_weight > 0 and lethal.any():
        dist = cv2.distanceTransform((~lethal).astype(np.uint8), cv2.DIST_L2, 5) * res
        cost += p.proximity_weight * np.clip(1.0 - dist / p.proximity_margin_m, 0.0, 1.0)
    cost += p.unknown_cost * unknown
    if escape_from is not None:
        occupied = _pool(win.occupied, k, "any")
        zone = lethal & ~occupied
        zone[escape_from] = True
        _, labels = cv2.connectedComponents(zone.astype(np.uint8), connectivity=8)
        rr, cc = np.ogrid[:zone.shape[0], :zone.shape[1]]
        near = (rr - escape_from[0]) ** 2 + (cc - escape_from[1]) ** 2 <= (p.escape_radius_m / res) ** 2
        own = (labels == labels[escape_from]) & near  # the start is in it: in the zone, at distance 0
        cost[lethal & ~own] = np.inf
        cost[own] = p.escape_cost
        cost[occupied & ~own] = np.inf
    else:
        cost[lethal] = np.inf
    return cost, res


def _nearest_open(cost: np.ndarray, rc: tuple[int, int], radius: int) -> tuple[int, int] | None:
    r, c = rc
    H, W = cost.shape
    r0, r1, c0, c1 = max(0, r - radius), min(H, r + radius + 1), max(0, c - radius), min(W, c + radius + 1)
    sub = np.isfinite(cost[r0:r1, c0:c1])
    if not sub.any():
        return None
    rr, cc = np.nonzero(sub)
    i = int(np.argmin((rr + r0 - r) ** 2 + (cc + c0 - c) ** 2))
    return int(rr[i] + r0), int(cc[i] + c0)


def plan(win: GridWindow, start_xy: tuple[float, float], goal_xy: tuple[float, float], p: PathParams) -> PlanResult:
    """Plan from the robot to a goal in world coordinates over the window."""
    k = p.downsample
    res = win.resolution * k
    H, W = win.shape[0] // k, win.shape[1] // k

    def to_rc(xy: tuple[float, float]) -> tuple[int, int]:
        return (math.floor((xy[1] - win.origin[1]) / res), math.floor((xy[0] - win.origin[0]) / res))

    def to_xy(rc: tuple[int, int]) -> tuple[float, float]:
        return (win.origin[0] + (rc[1] + 0.5) * res, win.origin[1] + (rc[0] + 0.5) * res)

    s = to_rc(start_xy)
    empty = PlanResult(np.zeros((0, 2)), False, 0, goal_xy)
    if not (0 <= s[0] < H and 0 <= s[1] < W):
        return empty
    cost, _ = cost_map(win, p)
    escape = not math.isfinite(float(cost[s]))
    if escape:
        cost, _ = cost_map(win, p, escape_from=s)
    # Goal: pulled into the window along the line from the robot, then moved off blocked cells.
    gx, gy = goal_xy
    lo_x, hi_x = win.origin[0] + 0.5 * res, win.origin[0] + (W - 0.5) * res
    lo_y, hi_y = win.origin[1] + 0.5 * res, win.origin[1] + (H - 0.5) * res
    if not (lo_x <= gx <= hi_x and lo_y <= gy <= hi_y):
        dx, dy = gx - start_xy[0], gy - start_xy[1]
        t = 1.0
        for d, o, lo, hi in ((dx, start_xy[0], lo_x, hi_x), (dy, start_xy[1], lo_y, hi_y)):
            if d > 0:
                t = min(t, (hi - o) / d)
            elif d < 0:
                t = min(t, (lo - o) / d)
        gx, gy = start_xy[0] + max(t, 0.0) * dx, start_xy[1] + max(t, 0.0) * dy
    g = to_rc((gx, gy))
    g = (min(max(g[0], 0), H - 1), min(max(g[1], 0), W - 1))
    if not math.isfinite(float(cost[g])):
        moved = _nearest_open(cost, g, radius=max(1, round(p.goal_search_radius_m / res)))
        if moved is None:
            return empty
        g = moved
    # An unreachable goal would make A* expand everything it can reach (tens of ms in Python): check
    # connectivity first (cv2, ~0.1 ms) and aim at the reachable cell nearest the goal instead.
    _n, labels = cv2.connectedComponents(np.isfinite(cost).astype(np.uint8), connectivity=8)
    if labels[g] != labels[s]:
        rr, cc = np.nonzero(labels == labels[s])
        i = int(np.argmin((rr - g[0]) ** 2 + (cc - g[1]) ** 2))
        g = (int(rr[i]), int(cc[i]))
    cells, reached, expansions = astar(cost, s, g, p.heuristic_weight, p.max_expansions)
    pts = np.array([to_xy(rc) for rc in cells], dtype=float).reshape(-1, 2)
    if len(pts):
        pts[0] = start_xy
    if reached and len(pts) > 1 and to_rc(goal_xy) == g:
        pts[-1] = goal_xy
    return PlanResult(pts, reached, expansions, to_xy(g) if to_rc(goal_xy) != g else (float(goal_xy[0]),
                                                                                      float(goal_xy[1])))
