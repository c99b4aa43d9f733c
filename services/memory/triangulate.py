"""Optional extension to §6 (off by default): steer at a triangulated target point.

The paper fuses directions. A world direction is the bearing from where the robot stood then; once
the robot has moved sideways, the same bearing from here misses the target. When the keyframes were
taken from positions far enough apart, their rays nearly meet at the target: the weighted
least-squares point x minimising sum_i w_i |P_i (x - p_i)|^2, with P_i = I - u_i u_i^T the projector
orthogonal to ray i (planar, x-y), solves

    (sum_i w_i P_i) x = sum_i w_i P_i p_i.

It is used only when it is well posed: the robot positions span >= min_baseline_m, the smallest
eigenvalue of sum_i w_i P_i (weights sum to 1, eigenvalues in [0, 1]) is >= min_conditioning (the
rays cross at a real angle), at least 90 % of the weight sees x in front of its ray, x is within
max_range_m, and the rays agree with x: the weighted mean angle between each ray and the direction
from its origin to x is <= max_residual_deg (one mis-anchored sighting drags a least-squares point
far off, while a weighted mean of directions shrugs it off). Otherwise the caller keeps the fused
direction. Distant targets (> 50 m) with a few
metres of baseline are ill-conditioned, which is why this is off by default.
"""

from __future__ import annotations

import math

import numpy as np

from services.memory.config import TargetPointParams


def triangulate(
    positions: np.ndarray, directions: np.ndarray, weights: np.ndarray, params: TargetPointParams
) -> np.ndarray | None:
    """The x-y target point, or None when the rays do not pin it down."""
    keep = np.asarray(weights, dtype=float) > 0
    p = np.asarray(positions, dtype=float).reshape(-1, 3)[keep, :2]
    u = np.asarray(directions, dtype=float).reshape(-1, 3)[keep, :2]
    w = np.asarray(weights, dtype=float)[keep]
    if p.shape[0] < 2:
        return None
    norms = np.linalg.norm(u, axis=1)
    if (norms < 1e-6).any():
        return None  # a ray pointing straight up or down has no bearing
    u = u / norms[:, None]
    w = w / w.sum()
    baseline = max(float(np.linalg.norm(a - b)) for a in p for b in p)
    if baseline < params.min_baseline_m:
        return None
    P = np.eye(2)[None] - u[:, :, None] * u[:, None, :]
    A = (w[:, None, None] * P).sum(axis=0)
    b = (w[:, None, None] * P @ p[:, :, None]).sum(axis=0)[:, 0]
    if float(np.linalg.eigvalsh(A)[0]) < params.min_conditioning:
        return None
    x = np.linalg.solve(A, b)
    in_front = ((x[None] - p) * u).sum(axis=1) > 0
    if float(w[in_front].sum()) < 0.9:
        return None
    if float(np.linalg.norm(x - p[-1])) > params.max_range_m:
        return None
    to_x = x[None] - p
    cos = (to_x * u).sum(axis=1) / np.maximum(np.linalg.norm(to_x, axis=1), 1e-9)
    residual = float(w @ np.arccos(np.clip(cos, -1.0, 1.0)))
    if math.degrees(residual) > params.max_residual_deg:
        return None
    return x


def direction_to_point(robot_position: np.ndarray, point_xy: np.ndarray, min_distance_m: float = 0.5) -> (
        np.ndarray | None):
    """Horizontal unit vector from the robot to the point; None when the robot is on top of it."""
    v = np.asarray(point_xy, dtype=float) - np.asarray(robot_position, dtype=float)[:2]
    n = float(np.linalg.norm(v))
    if n < min_distance_m:
        return None
    return np.array([v[0] / n, v[1] / n, 0.0])
