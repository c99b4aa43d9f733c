"""Target direction (method §3): from the anchor tile to a world-frame unit vector and its bearing.

    anchor = argmax over coarse tiles of s3'
    p      = the anchor's centre pixel (u, v), homogeneous
    d      = R_wc * normalize(K^-1 p),   R_wc = R_world_base(odometry) * R_base_camera(extrinsics)

implemented once in shared.geometry.world_ray. The bearing the planner uses is the yaw of d in the
world frame. This is the full pinhole model: it uses the row, the principal point and any camera
tilt, unlike the released code's linear-in-column shortcut ((j + 0.5) / cols - 0.5) * hFOV.

Extension (on by default, `direction.refined`; `--centre-direction` is the paper's rule): the refined pixel is the
saliency-weighted centroid of the fine tiles under the anchor: their centres weighted by their raw
fine scores minus the block's minimum (so a uniform floor, e.g. CLIP's ~0.2 cosine everywhere, does
not drag the centroid back to the tile centre; uniform weights if the block is flat). Same compute,
but a 4x finer bearing resolution.
"""

from __future__ import annotations

import math

import numpy as np

from shared.geometry import R_BASE_OPTICAL, SE3, CameraIntrinsics, world_ray, yaw_of


def anchor_tile(s_coarse: np.ndarray) -> tuple[int, int]:
    """(row, col) of the highest fused coarse score (first one on ties, row-major)."""
    r, c = np.unravel_index(int(np.argmax(s_coarse)), s_coarse.shape)
    return int(r), int(c)


def box_centre(box: np.ndarray) -> tuple[float, float]:
    """Centre pixel of a tile (x0, y0, x1, y1; exclusive ends) in continuous pixel coordinates."""
    x0, y0, x1, y1 = (float(v) for v in box)
    return (x0 + x1) / 2.0, (y0 + y1) / 2.0


def refined_pixel(fine_boxes: np.ndarray, fine_scores: np.ndarray) -> tuple[float, float]:
    """Saliency-weighted centroid (weights = score - min) of fine tiles (boxes (..., 4), scores (...))."""
    b = np.asarray(fine_boxes, dtype=np.float64).reshape(-1, 4)
    s = np.asarray(fine_scores, dtype=np.float64).ravel()
    w = s - s.min() if s.size else s
    if not np.isfinite(w).all() or w.sum() <= 0:
        w = np.ones_like(w)
    cu = (b[:, 0] + b[:, 2]) / 2.0
    cv = (b[:, 1] + b[:, 3]) / 2.0
    return float((w * cu).sum() / w.sum()), float((w * cv).sum() / w.sum())


def bearing_camera(K: CameraIntrinsics, u: float, v: float) -> float:
    """Bearing of pixel (u, v) in the camera's own level frame (rad, positive to the left)."""
    ray = R_BASE_OPTICAL @ K.pixel_to_ray(u, v)
    return math.atan2(float(ray[1]), float(ray[0]))


def world_direction(K: CameraIntrinsics, T_base_cam: SE3, T_world_base: SE3, u: float, v: float
                    ) -> tuple[np.ndarray, float]:
    """d = R_wc normalize(K^-1 p~) and its world bearing (yaw)."""
    d = world_ray(K, T_base_cam, T_world_base, u, v)
    return d, yaw_of(d)
