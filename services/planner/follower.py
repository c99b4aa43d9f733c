"""Path follower: pure pursuit -> (v, w) for a skid-steer base, within speed and acceleration limits.

Why this shape:
- Pure pursuit steers toward a point `lookahead_m` along the path: curvature k = 2 sin(a) / L, w = v k.
  It smooths the staircase of an 8-connected grid path without a separate smoother.
- A skid-steer base turns in place, so a large heading error (> `turn_in_place_deg`) stops forward
  motion and rotates; hysteresis (back to driving below `turn_exit_deg`) stops the chatter a single
  threshold would make.
- Speed limits clip |v| and |w| (scaling v to keep the curvature when w saturates); acceleration
  limits clip the change from the previous command by a*dt, dt taken from the caller's clock so a
  lockstep simulation gets the same commands on any machine.
"""

from __future__ import annotations

import math

import numpy as np

from services.planner.config import FollowerParams
from shared.geometry import SE2, wrap_angle


def clip(x: float, lo: float, hi: float) -> float:
    return lo if x < lo else hi if x > hi else x


class Follower:
    """Stateful only in the previous command (acceleration limits) and the turn-in-place mode."""

    def __init__(self, p: FollowerParams) -> None:
        self.p = p
        self.v = 0.0
        self.w = 0.0
        self.turning = False

    def reset(self) -> None:
        self.v = self.w = 0.0
        self.turning = False

    def limit(self, v: float, w: float, dt: float) -> tuple[float, float]:
        """Apply speed then acceleration limits relative to the last command; remember the result."""
        p = self.p
        v = clip(v, -p.max_linear, p.max_linear)
        w = clip(w, -p.max_angular, p.max_angular)
        dt = max(0.0, dt)
        dv, dw = p.max_linear_accel * dt, p.max_angular_accel * dt
        v = clip(v, self.v - dv, self.v + dv)
        w = clip(w, self.w - dw, self.w + dw)
        self.v, self.w = v, w
        return v, w

    def stop(self, dt: float) -> tuple[float, float]:
        """Decelerate to zero within the acceleration limits."""
        return self.limit(0.0, 0.0, dt)

    def rotate_toward(self, pose: SE2, yaw: float, dt: float) -> tuple[float, float]:
        """Turn in place to `yaw` (scan, look-around)."""
        err = float(wrap_angle(yaw - pose.yaw))
        w = self._turn_rate(err)
        return self.limit(0.0, w, dt)

    def _turn_rate(self, err: float) -> float:
        p = self.p
        w = p.angular_gain * err
        if abs(w) < p.min_turn_speed and abs(err) > math.radians(1.0):
            w = math.copysign(p.min_turn_speed, err)
        return clip(w, -p.max_angular, p.max_angular)

    def follow(self, path: np.ndarray, pose: SE2, dt: float) -> tuple[float, float, bool]:
        """(v, w, goal_reached) for a world path (N, 2) whose last point is the goal."""
        p = self.p
        if path is None or len(path) == 0:
            v, w = self.stop(dt)
            return v, w, False
        pos = np.array([pose.x, pose.y])
        goal = path[-1]
        d_goal = float(np.hypot(*(goal - pos)))
        if d_goal < p.goal_tolerance_m:
            v, w = self.stop(dt)
            self.turning = False
            return v, w, True
        d = np.hypot(path[:, 0] - pos[0], path[:, 1] - pos[1])
        i0 = int(np.argmin(d))
        ahead = np.nonzero(d[i0:] >= p.lookahead_m)[0]
        target = path[i0 + ahead[0]] if ahead.size else goal
        dx, dy = float(target[0] - pos[0]), float(target[1] - pos[1])
        L = max(math.hypot(dx, dy), 1e-6)
        alpha = float(wrap_angle(math.atan2(dy, dx) - pose.yaw))
        if self.turning:
            self.turning = abs(alpha) > math.radians(p.turn_exit_deg)
        else:
            self.turning = abs(alpha) > math.radians(p.turn_in_place_deg)
        if self.turning:
            v, w = self.limit(0.0, self._turn_rate(alpha), dt)
            return v, w, False
        v = p.max_linear * max(0.0, math.cos(alpha))
        if p.slowdown_radius_m > 0:
            v = min(v, p.max_linear * max(p.min_slowdown_fraction, d_goal / p.slowdown_radius_m))
        kappa = 2.0 * math.sin(alpha) / L
        w = v * kappa
        if abs(w) > p.max_angular:
            w = math.copysign(p.max_angular, w)
            v = p.max_angular / abs(kappa)
        v, w = self.limit(v, w, dt)
        return v, w, False
