"""Frontiers: free cells on the boundary with unknown space, clustered, one representative point each.

Why this shape:
- A frontier cell is a free, non-lethal cell with at least `min_unknown_neighbors` unknown cells in
  its 3x3 neighbourhood (the EZREAL frontier node's rule). Requiring it to be reachable (in the robot's
  connected free component) keeps goals behind walls out.
- Clusters are 8-connected components (cv2). Outdoors the depth range makes one long arc at the edge
  of the seen area; a single centroid for it would sit far from the heading we want. So each component
  is split further by bearing from the robot into `split_angle_deg` sectors (ApexNav splits large
  frontiers too, by PCA); sectors smaller than `min_cluster_cells` are dropped.
- The representative point is the cluster cell nearest the cluster centroid: it is a free, non-lethal
  cell by construction, whereas the centroid of a curved frontier may lie in unknown or obstacle space.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from services.planner.config import FrontierParams
from services.planner.occupancy import GridWindow

_NEIGHBOURS = np.ones((3, 3), np.float32)


@dataclass(frozen=True)
class Frontier:
    point: tuple[float, float]  # representative cell centre (world m)
    centroid: tuple[float, float]
    size: int  # cells
    distance: float  # from the robot (m)
    bearing: float  # world bearing from the robot (rad)


def frontier_mask(win: GridWindow, p: FrontierParams) -> np.ndarray:
    unknown = win.unknown.astype(np.float32)
    n_unknown = cv2.filter2D(unknown, -1, _NEIGHBOURS, borderType=cv2.BORDER_CONSTANT)
    return win.free & ~win.lethal & (n_unknown >= p.min_unknown_neighbors - 0.5)


def reachable_mask(win: GridWindow, robot_rc: np.ndarray) -> np.ndarray | None:
    """Cells connected to the robot through free, non-lethal space; None if the robot is not in it."""
    passable = (win.free & ~win.lethal).astype(np.uint8)
    r, c = int(robot_rc[0]), int(robot_rc[1])
    if not (0 <= r < passable.shape[0] and 0 <= c < passable.shape[1]) or not passable[r, c]:
        return None
    _n, labels = cv2.connectedComponents(passable, connectivity=8)
    return labels == labels[r, c]


def extract(win: GridWindow, robot_xy: tuple[float, float], p: FrontierParams) -> list[Frontier]:
    """Frontier clusters in the window, nearest first."""
    mask = frontier_mask(win, p)
    if p.require_reachable:
        reach = reachable_mask(win, win.to_cell(robot_xy))
        if reach is not None:
            mask &= reach
    if not mask.any():
        return []
    _n, labels = cv2.connectedComponents(mask.astype(np.uint8), connectivity=8)
    rows, cols = np.nonzero(mask)
    comp = labels[rows, cols].astype(np.int64)
    xy = win.to_world(np.stack([rows, cols], axis=-1))
    dx, dy = xy[:, 0] - robot_xy[0], xy[:, 1] - robot_xy[1]
    dist = np.hypot(dx, dy)
    sector = np.floor((np.arctan2(dy, dx) + math.pi) / math.radians(p.split_angle_deg)).astype(np.int64)
    key = comp * 100000 + sector
    uniq, inv, counts = np.unique(key, return_inverse=True, return_counts=True)
    cx = np.bincount(inv, weights=xy[:, 0]) / counts
    cy = np.bincount(inv, weights=xy[:, 1]) / counts
    d_centroid = np.hypot(xy[:, 0] - cx[inv], xy[:, 1] - cy[inv])
    order = np.lexsort((d_centroid, inv))
    first = order[np.r_[0, np.nonzero(np.diff(inv[order]))[0] + 1]]  # nearest-to-centroid per cluster
    out: list[Frontier] = []
    for k, i in zip(range(uniq.size), first, strict=True):
        if counts[k] < p.min_cluster_cells:
            continue
        if not p.min_distance_m <= dist[i] <= p.max_distance_m:
            continue
        out.append(Frontier(point=(float(xy[i, 0]), float(xy[i, 1])), centroid=(float(cx[k]), float(cy[k])),
                            size=int(counts[k]), distance=float(dist[i]),
                            bearing=float(math.atan2(dy[i], dx[i]))))
    out.sort(key=lambda f: f.distance)
    return out


def as_points(frontiers: list[Frontier], limit: int) -> np.ndarray:
    """The `limit` nearest frontiers' points as an (N, 2) float32 array, nearest first.

    For planner/state (PlannerState.frontiers): the viewer shows what the chosen frontier was chosen
    from, and the nearest ones are where the choice is made.
    """
    near = sorted(frontiers, key=lambda f: f.distance)[:limit]
    with np.errstate(over="ignore"):
        pts = np.array([f.point for f in near], np.float64).reshape(-1, 2).astype(np.float32)
    return pts[np.isfinite(pts).all(axis=1)]
