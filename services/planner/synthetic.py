"""Synthetic depth for tests and the benchmark: a flat ground plus axis-aligned boxes, pinhole camera.

Not a simulator: just enough geometry (ray/plane and ray/box intersections, vectorised over pixels)
to feed the occupancy grid the depth a real camera would see, without MuJoCo.
"""

from __future__ import annotations

import numpy as np

from shared.geometry import SE3, CameraIntrinsics


def render_depth(
    K: CameraIntrinsics,
    T_world_cam: SE3,
    boxes: list[tuple[float, float, float, float, float, float]] = (),  # type: ignore[assignment]
    ground_z: float = 0.0,
    far: float = np.inf,
) -> np.ndarray:
    """(H, W) float32 depth along the optical axis; inf where a ray hits nothing within `far`.

    boxes: (xmin, ymin, zmin, xmax, ymax, zmax) in the world frame.
    """
    vv, uu = np.mgrid[0 : K.height, 0 : K.width].astype(np.float32)
    rays = np.stack([(uu + 0.5 - K.cx) / K.fx, (vv + 0.5 - K.cy) / K.fy, np.ones(uu.shape, np.float32)], axis=-1)
    dirs = rays.reshape(-1, 3) @ T_world_cam.R.T.astype(np.float32)  # per unit depth
    o = T_world_cam.t.astype(np.float32)
    dx, dy, dz = (np.ascontiguousarray(dirs[:, i]) for i in range(3))
    t = np.full(dirs.shape[0], np.inf, np.float32)
    down = dz < -1e-9
    t[down] = (ground_z - o[2]) / dz[down]
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = [1.0 / dx, 1.0 / dy, 1.0 / dz]
        for b in boxes:
            tmin = np.zeros_like(t)  # slab method; a ray starting inside a box is not a hit
            tmax = np.full_like(t, np.inf)
            for i, d in enumerate((dx, dy, dz)):
                t1 = (b[i] - o[i]) * inv[i]
                t2 = (b[i + 3] - o[i]) * inv[i]
                lo, hi = np.minimum(t1, t2), np.maximum(t1, t2)
                parallel = d == 0  # inside the slab or never: o within [lo, hi] on this axis
                inside = (b[i] <= o[i] <= b[i + 3])
                lo[parallel] = -np.inf if inside else np.inf
                hi[parallel] = np.inf if inside else -np.inf
                np.maximum(tmin, lo, out=tmin)
                np.minimum(tmax, hi, out=tmax)
            hit = (tmax >= tmin) & (tmin > 0) & (tmin < t)
            t[hit] = tmin[hit]
    t[t > far] = np.inf
    return t.reshape(K.height, K.width).astype(np.float32)
