"""Does a close candidate lie where the earlier sightings pointed? The parallax-aware bearing test.

Arrival rule 3 (fsm.py) once compared the candidate's bearing from the robot with memory's fused
reference bearing. That bearing was taken from far away, so near the target it is no longer the
direction to it: a robot 4 m from a wall that drove in 3 m to the side of the line it saw the target
along sees the target 37 deg off the reference, and the test rejected more real arrivals than false
ones (issue 12: 11 wrong, 7 right). Each sighting is a ray from where it was taken; the target is
somewhere on every one of them. So the test belongs at the rays' origins, not at the robot:

    C      = robot_xy + depth * (cos b, sin b)          the candidate point (b: its bearing)
    v_i    = C - p_i                                    from keyframe i's position p_i
    a_i    = v_i . u_i,   l_i = |v_i x u_i|             along and across its ray (unit u_i)
    e_i    = l_i - a_i tan(alpha)    if a_i > 0         lateral excess beyond the ray's noise cone
           = |v_i|                    otherwise         a candidate behind where the target was seen ahead
    E      = median_i e_i                               over rays at least min_range_m from C

The candidate agrees with memory when E <= the target's allowed half-extent (a big target's wall is
reached metres beside the ray that pointed at its middle). A candidate straight ahead on the rays
(an occluder on the line of sight) agrees too: bearings cannot tell it from the target, that is the
triangulated range's job (rule 4). Rays taken closer than min_range_m to the candidate are left out:
from there a metre beside the ray is a large angle, and the candidate may be what they saw.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class RayAgreement:
    rays: int  # committed rays that had a say (at least min_range_m from the candidate)
    excess_m: float  # E: median lateral offset beyond the noise cone (m)
    behind: int  # rays whose origin the candidate lies behind


def candidate_point(robot_xy: tuple[float, float], bearing: float, depth: float) -> tuple[float, float]:
    """C of the module equation."""
    return robot_xy[0] + depth * math.cos(bearing), robot_xy[1] + depth * math.sin(bearing)


def ray_agreement(rays: np.ndarray, candidate_xy: tuple[float, float], *, noise_deg: float,
                  min_range_m: float) -> RayAgreement | None:
    """E of the module equation over `rays` (K x 3: x, y, bearing_world), or None when no ray is
    far enough from the candidate to have a say."""
    rays = np.asarray(rays, dtype=float).reshape(-1, 3)
    if rays.shape[0] == 0:
        return None
    v = np.asarray(candidate_xy, dtype=float)[None, :] - rays[:, :2]
    dist = np.hypot(v[:, 0], v[:, 1])
    keep = np.isfinite(dist) & (dist >= min_range_m)
    if not keep.any():
        return None
    v, dist, theta = v[keep], dist[keep], rays[keep, 2]
    u = np.stack([np.cos(theta), np.sin(theta)], axis=1)
    along = (v * u).sum(axis=1)
    across = np.abs(v[:, 0] * u[:, 1] - v[:, 1] * u[:, 0])
    ahead = along > 0.0
    excess = np.where(ahead, across - along * math.tan(math.radians(noise_deg)), dist)
    return RayAgreement(int(keep.sum()), float(np.median(excess)), int((~ahead).sum()))
