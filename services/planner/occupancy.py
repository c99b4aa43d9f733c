"""Occupancy grid from depth + odometry: log-odds ray casting, obstacle height band, inflation.

Why this shape:
- One big preallocated map (default 500 m x 500 m at 0.2 m: 2500^2 cells, 25 MB of float32 log-odds
  plus a 6 MB `known` mask) centred on the first pose. It covers the paper's 200 m x 170 m world from
  any start, and each update touches only the cells in the sensor footprint, so its cost does not
  grow with the explored area. Everything downstream (inflation, frontiers, A*) works on a window
  around the robot (`window()`), never on the whole map.
- Depth is reduced to a 2-D "scan": subsampled pixels are back-projected to the world, binned by
  azimuth around the camera, and each azimuth bin clears free space up to its nearest obstacle. That
  is a few hundred short rays per frame instead of one per pixel, which keeps the update at a few ms.
- Height band (VLFM's obstacle map): a point between min and max height above the ground is an
  obstacle; a point below is ground (free, and the ray to it is free); a point above the band says
  only that the ray is free while it stays inside the band. Depth beyond the max ray (or inf) is free
  space up to that range.
- A bin never clears cells beyond its nearest obstacle: a ray passing over a low obstacle does not
  prove the ground behind it is free (conservative; unknown is still traversable for A*).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from services.planner.config import GridParams
from shared.geometry import SE3, CameraIntrinsics

UNKNOWN, FREE, OCCUPIED = -1, 0, 100


@dataclass
class GridWindow:
    """A rectangular piece of the map around the robot, with its classification.

    Arrays are indexed [row, col] = [y, x]; cell (0, 0)'s lower-left corner is at `origin` (world m).
    """

    origin: tuple[float, float]
    resolution: float
    occupied: np.ndarray  # bool: log-odds above the occupancy threshold
    free: np.ndarray  # bool: observed and not occupied
    unknown: np.ndarray  # bool: never observed
    lethal: np.ndarray  # bool: occupied, inflated by the robot radius

    @property
    def shape(self) -> tuple[int, int]:
        return self.occupied.shape  # type: ignore[return-value]

    def to_cell(self, xy: np.ndarray | tuple[float, float]) -> np.ndarray:
        """World (..., 2) -> integer (..., 2) [row, col]; may fall outside the window."""
        p = np.asarray(xy, dtype=float)
        col = np.floor((p[..., 0] - self.origin[0]) / self.resolution)
        row = np.floor((p[..., 1] - self.origin[1]) / self.resolution)
        return np.stack([row, col], axis=-1).astype(np.int64)

    def to_world(self, rc: np.ndarray) -> np.ndarray:
        """Integer (..., 2) [row, col] -> world (..., 2) cell centres."""
        rc = np.asarray(rc, dtype=float)
        x = self.origin[0] + (rc[..., 1] + 0.5) * self.resolution
        y = self.origin[1] + (rc[..., 0] + 0.5) * self.resolution
        return np.stack([x, y], axis=-1)

    def inside(self, rc: np.ndarray) -> np.ndarray:
        rc = np.asarray(rc)
        return (rc[..., 0] >= 0) & (rc[..., 0] < self.shape[0]) & (rc[..., 1] >= 0) & (rc[..., 1] < self.shape[1])

    def to_int8(self) -> np.ndarray:
        """-1 unknown / 0 free / 100 occupied: the planner/grid wire form."""
        out = np.full(self.shape, UNKNOWN, np.int8)
        out[self.free] = FREE
        out[self.occupied] = OCCUPIED
        return out


def inflate(occupied: np.ndarray, resolution: float, radius_m: float) -> np.ndarray:
    """Cells whose centre lies within `radius_m` of an occupied cell's centre (Euclidean).

    A distance transform rather than a disk kernel of ceil(radius / resolution) cells: with 0.2 m
    cells a 0.35 m radius is one cell orthogonally and one diagonally, not two, which keeps the
    simulator's 1.6 m gateways open for a 0.58 m robot (the kernel closed them)."""
    if not occupied.any():
        return occupied.copy()
    dist = cv2.distanceTransform((~occupied).astype(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
    return dist * resolution <= radius_m + 1e-6


class OccupancyMap:
    """The robot's persistent occupancy map in the odom frame."""

    def __init__(self, p: GridParams) -> None:
        self.p = p
        self.res = p.resolution_m
        self.n = math.ceil(p.size_m / p.resolution_m)
        # np.full writes every page now (~10 ms once), so exploring new ground never pays page faults
        # inside a control cycle (np.zeros maps pages lazily, on first write).
        self.logodds = np.full((self.n, self.n), 0.0, np.float32)
        self.known = np.full((self.n, self.n), False)
        self.origin: tuple[float, float] | None = None
        self._ray_cache: dict[tuple, np.ndarray] = {}
        self.updates = 0

    # --- frame ------------------------------------------------------------------------------

    def reset(self) -> None:
        self.logodds.fill(0.0)
        self.known.fill(False)
        self.origin = None
        self.updates = 0

    def ensure_origin(self, center_xy: tuple[float, float]) -> None:
        """Centre the map on the first pose seen (the odom frame's origin need not be the start)."""
        if self.origin is None:
            half = self.n * self.res / 2.0
            self.origin = (float(center_xy[0]) - half, float(center_xy[1]) - half)

    def _linear(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """World coordinates -> (flat index, inside-map mask)."""
        assert self.origin is not None
        col = np.floor((x - self.origin[0]) / self.res).astype(np.int64)
        row = np.floor((y - self.origin[1]) / self.res).astype(np.int64)
        ok = (col >= 0) & (col < self.n) & (row >= 0) & (row < self.n)
        return row * self.n + col, ok

    # --- update -----------------------------------------------------------------------------

    def _rays(self, K: CameraIntrinsics, shape: tuple[int, int]) -> tuple[np.ndarray, tuple[slice, slice]]:
        """Optical-frame rays with z = 1 for the subsampled pixels (cached per camera)."""
        s = self.p.pixel_stride
        key = (K.width, K.height, K.fx, K.fy, K.cx, K.cy, shape, s)
        sl = (slice(s // 2, shape[0], s), slice(s // 2, shape[1], s))
        rays = self._ray_cache.get(key)
        if rays is None:
            # Depth and CameraInfo may differ in size (a downscaled depth): scale pixel coordinates.
            sx, sy = K.width / shape[1], K.height / shape[0]
            vv, uu = np.mgrid[sl[0], sl[1]]
            u = (uu.astype(np.float64) + 0.5) * sx
            v = (vv.astype(np.float64) + 0.5) * sy
            rays = np.stack([(u - K.cx) / K.fx, (v - K.cy) / K.fy, np.ones_like(u)], axis=-1).reshape(-1, 3)
            self._ray_cache = {key: rays}
        return rays, sl

    def integrate_depth(self, depth: np.ndarray, K: CameraIntrinsics, T_base_cam: SE3, T_world_base: SE3) -> None:
        """Fuse one depth image (metres along the optical axis, inf = no return) into the map."""
        p = self.p
        self.ensure_origin((T_world_base.t[0], T_world_base.t[1]))
        rays, sl = self._rays(K, depth.shape)
        d = depth[sl].reshape(-1).astype(np.float64)
        T_wc = T_world_base.compose(T_base_cam)
        dirs = rays @ T_wc.R.T  # world direction per unit optical depth
        cam = T_wc.t
        ground_z = T_world_base.t[2] - p.base_link_height_m
        hc = cam[2] - ground_z

        norm = np.linalg.norm(dirs, axis=1)
        norm_h = np.hypot(dirs[:, 0], dirs[:, 1])
        rng = d * norm  # Euclidean range along each ray (inf stays inf)
        valid = (rng > p.min_ray_m) & (norm_h > 1e-6)
        hit = valid & np.isfinite(rng) & (rng <= p.max_ray_m)
        t_end = np.where(hit, d, p.max_ray_m / norm)  # truncated rays end at the max range
        h_end = hc + t_end * dirs[:, 2]
        horiz = t_end * norm_h

        # Free length along the ground plane: up to the endpoint, but a rising ray only while it
        # stays below the top of the obstacle band.
        free_len = horiz.copy()
        rising = dirs[:, 2] > 1e-9
        exit_t = np.where(rising, (p.max_obstacle_height_m - hc) / np.where(rising, dirs[:, 2], 1.0), np.inf)
        free_len = np.minimum(free_len, np.maximum(exit_t, 0.0) * norm_h)
        obstacle = hit & (h_end >= p.min_obstacle_height_m) & (h_end <= p.max_obstacle_height_m)

        az = np.arctan2(dirs[:, 1], dirs[:, 0])
        step = math.radians(p.azimuth_step_deg)
        nbins = math.ceil(2 * math.pi / step)
        b = np.clip(((az + math.pi) / step).astype(np.int64), 0, nbins - 1)
        bin_free = np.zeros(nbins)
        np.maximum.at(bin_free, b[valid], free_len[valid])
        bin_obs = np.full(nbins, np.inf)
        np.minimum.at(bin_obs, b[obstacle], horiz[obstacle])
        bin_free = np.minimum(bin_free, bin_obs - 0.5 * self.res)
        used = np.nonzero(bin_free > 0)[0]

        # Miss cells: sample each used bin's centre ray at half a cell.
        miss_idx = np.empty(0, np.int64)
        if used.size:
            ts = np.arange(0.0, float(bin_free[used].max()), 0.5 * self.res)
            ang = (used + 0.5) * step - math.pi
            tt = np.broadcast_to(ts, (used.size, ts.size))
            keep = tt < bin_free[used, None]
            xs = (cam[0] + np.cos(ang)[:, None] * tt)[keep]
            ys = (cam[1] + np.sin(ang)[:, None] * tt)[keep]
            idx, ok = self._linear(xs, ys)
            miss_idx = idx[ok]
        # Footprint: the robot stands on free ground the camera cannot see.
        r = p.footprint_free_radius_m
        if r > 0:
            g = np.arange(-r, r + 1e-9, self.res)
            gx, gy = np.meshgrid(g, g)
            m = gx**2 + gy**2 <= r * r
            idx, ok = self._linear(T_world_base.t[0] + gx[m], T_world_base.t[1] + gy[m])
            miss_idx = np.concatenate([miss_idx, idx[ok]])

        hit_idx, ok = self._linear(cam[0] + dirs[obstacle, 0] * d[obstacle], cam[1] + dirs[obstacle, 1] * d[obstacle])
        hit_idx = np.unique(hit_idx[ok])
        miss_idx = np.unique(miss_idx)
        if hit_idx.size:
            miss_idx = miss_idx[~np.isin(miss_idx, hit_idx, assume_unique=True)]
        self._apply(miss_idx, p.l_miss)
        self._apply(hit_idx, p.l_hit)
        self.updates += 1

    def _apply(self, idx: np.ndarray, delta: float) -> None:
        if idx.size == 0:
            return
        flat = self.logodds.reshape(-1)
        flat[idx] = np.clip(flat[idx] + delta, self.p.l_min, self.p.l_max)
        self.known.reshape(-1)[idx] = True

    # --- queries ----------------------------------------------------------------------------

    def window(self, center_xy: tuple[float, float], size_m: float | None = None) -> GridWindow:
        """The classified, inflated map around `center_xy` (clipped at the map's edge)."""
        self.ensure_origin(center_xy)
        assert self.origin is not None
        half = round((size_m or self.p.window_m) / self.res / 2.0)
        c = math.floor((center_xy[0] - self.origin[0]) / self.res)
        r = math.floor((center_xy[1] - self.origin[1]) / self.res)
        r0, r1 = max(0, r - half), min(self.n, r + half)
        c0, c1 = max(0, c - half), min(self.n, c + half)
        if r1 <= r0 or c1 <= c0:  # robot left the map: an empty, all-unknown window around it
            r0, r1, c0, c1 = 0, 1, 0, 1
        lo = self.logodds[r0:r1, c0:c1]
        known = self.known[r0:r1, c0:c1]
        occ = known & (lo >= self.p.l_occ)
        lethal = inflate(occ, self.res, self.p.robot_radius_m)
        origin = (self.origin[0] + c0 * self.res, self.origin[1] + r0 * self.res)
        return GridWindow(origin=origin, resolution=self.res, occupied=occ, free=known & ~occ,
                          unknown=~known, lethal=lethal)

    def explored_cells(self) -> int:
        return int(self.known.sum())
