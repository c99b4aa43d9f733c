"""Triangulation of the keyframe rays: an optional steering aid (off) and the published target estimate.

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
direction. Distant targets (> 50 m) with a few metres of baseline are ill-conditioned, which is why
steering at the point (fusion.target_point, triangulate()) is off by default.

The target estimate (estimate(), config target_estimate, on by default) is the same point with an
uncertainty, published with every heading so that a planner can tell how far the target is and how
well that is known. Each bearing theta_i has error sigma_theta, i.e. a perpendicular error
r_i sigma_theta at the distance r_i = |x - p_i| of ray i's origin from x. First-order propagation
through the normal equations gives the (sandwich) covariance of x:

    A = sum_i w_i P_i
    C = A^-1 ( sum_i w_i^2 r_i^2 sigma_theta^2 P_i ) A^-1

and the 1-sigma range uncertainty from the robot at position p is sqrt(v^T C v), v = (x - p) / |x - p|.
C does not change when the weights are scaled, and it grows with r_i^2 and with 1 / (crossing angle)^2,
which is what makes a far target seen over a short baseline uncertain.

Bearing noise is not the only error: a ray points at the part of the target that scored best, and on
a building that part slides along the facade as the view changes (issue 12, short-14: a library
reached, 3.9 m ahead, "triangulated" at 49.9 +- 14.9 m, and the real arrival rejected). That miss is
metres at the target, whatever the range (1-sigma s_a), and it does not average out over rays (it
slides one way during an approach), so it enters with each ray's weight w_i, not w_i^2:

    C = A^-1 ( sum_i w_i^2 r_i^2 sigma_theta^2 P_i ) A^-1  +  s_a^2 A^-1          (aim_sigma_m = s_a)

The second term is small where the rays cross at a wide angle (3 m adds 8 m to the range sigma of
rays crossing at +-27 deg) and large where they are nearly parallel, which is where a slide moves
the crossing far along the rays.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from services.memory.config import TargetEstimateParams, TargetPointParams


@dataclass(frozen=True, eq=False)
class _Solution:
    x: np.ndarray  # (2,) the crossing point
    p: np.ndarray  # (K, 2) ray origins of the rays with weight > 0
    u: np.ndarray  # (K, 2) their unit planar directions
    w: np.ndarray  # (K,) their weights, sum 1
    P: np.ndarray  # (K, 2, 2) projectors I - u u^T
    A: np.ndarray  # (2, 2) sum_i w_i P_i


def _solve(positions: np.ndarray, directions: np.ndarray, weights: np.ndarray, min_baseline_m: float,
           min_conditioning: float, max_range_m: float, max_residual_deg: float) -> _Solution | None:
    """The least-squares crossing and the module's well-posedness checks, shared by both uses."""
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
    baseline = float(np.linalg.norm(p[:, None, :] - p[None, :, :], axis=2).max())
    if baseline < min_baseline_m:
        return None
    P = np.eye(2)[None] - u[:, :, None] * u[:, None, :]
    A = (w[:, None, None] * P).sum(axis=0)
    b = (w[:, None, None] * P @ p[:, :, None]).sum(axis=0)[:, 0]
    if float(np.linalg.eigvalsh(A)[0]) < min_conditioning:
        return None
    x = np.linalg.solve(A, b)
    in_front = ((x[None] - p) * u).sum(axis=1) > 0
    if float(w[in_front].sum()) < 0.9:
        return None
    if float(np.linalg.norm(x - p[-1])) > max_range_m:
        return None
    to_x = x[None] - p
    cos = (to_x * u).sum(axis=1) / np.maximum(np.linalg.norm(to_x, axis=1), 1e-9)
    residual = float(w @ np.arccos(np.clip(cos, -1.0, 1.0)))
    if math.degrees(residual) > max_residual_deg:
        return None
    return _Solution(x, p, u, w, P, A)


def triangulate(
    positions: np.ndarray, directions: np.ndarray, weights: np.ndarray, params: TargetPointParams
) -> np.ndarray | None:
    """The x-y target point, or None when the rays do not pin it down."""
    sol = _solve(positions, directions, weights, params.min_baseline_m, params.min_conditioning,
                 params.max_range_m, params.max_residual_deg)
    return None if sol is None else sol.x


@dataclass(frozen=True, eq=False)
class TargetEstimate:
    """The crossing point with its covariance (module equation C)."""

    xy: np.ndarray  # (2,)
    covariance: np.ndarray  # (2, 2)

    def range_from(self, robot_xy: np.ndarray) -> tuple[float, float]:
        """(range, 1-sigma range) from a robot position: |x - p| and sqrt(v^T C v), v = (x - p) / |x - p|.
        On top of the point (no direction) the sigma is that of the worst direction, sqrt(max eig C)."""
        d = self.xy - np.asarray(robot_xy, dtype=float).reshape(-1)[:2]
        rng = float(np.linalg.norm(d))
        if rng < 1e-9:
            return rng, math.sqrt(max(float(np.linalg.eigvalsh(self.covariance)[-1]), 0.0))
        v = d / rng
        return rng, math.sqrt(max(float(v @ self.covariance @ v), 0.0))


def estimate(positions: np.ndarray, directions: np.ndarray, weights: np.ndarray,
             params: TargetEstimateParams) -> TargetEstimate | None:
    """The crossing point and its covariance, or None when not well posed (the same checks as
    triangulate(), with params' own thresholds)."""
    sol = _solve(positions, directions, weights, params.min_baseline_m, params.min_conditioning,
                 params.max_range_m, params.max_residual_deg)
    if sol is None:
        return None
    r2 = ((sol.x[None] - sol.p) ** 2).sum(axis=1)  # r_i^2: squared distance from ray i's origin to x
    s2 = params.bearing_sigma_rad ** 2
    B = ((sol.w ** 2 * r2 * s2)[:, None, None] * sol.P).sum(axis=0)
    A_inv = np.linalg.inv(sol.A)
    C = A_inv @ B @ A_inv + params.aim_sigma_m ** 2 * A_inv
    return TargetEstimate(sol.x, 0.5 * (C + C.T))


def direction_to_point(robot_position: np.ndarray, point_xy: np.ndarray, min_distance_m: float = 0.5) -> (
        np.ndarray | None):
    """Horizontal unit vector from the robot to the point; None when the robot is on top of it."""
    v = np.asarray(point_xy, dtype=float) - np.asarray(robot_position, dtype=float)[:2]
    n = float(np.linalg.norm(v))
    if n < min_distance_m:
        return None
    return np.array([v[0] / n, v[1] / n, 0.0])
