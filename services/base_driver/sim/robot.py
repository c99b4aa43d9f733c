"""Kinematic skid-steer base: commanded (v, w) -> limited (v, w) -> planar pose.

Why kinematic: a wheeled MuJoCo model needs a small physics step to stay stable (research note:
velocity actuators blew up at kv=5) and its slip makes an episode depend on integrator details;
integrating the commanded twist under the Scout-Mini's speed and acceleration limits is exact,
deterministic and costs microseconds, and it is what the planner assumes of the real base anyway.
Contact comes from MuJoCo's collision detection (simulator.py): a sub-step whose new pose would
touch an obstacle is refused, so the robot stops at walls instead of passing through them.

Commanded speed changes ramp at the accel limits both ways (what lockstep episodes were tuned and
recorded with); a fail-safe stop brakes at the stop deceleration of base_driver.failsafe instead,
the model the Scout emulator uses too (services/base_driver/motion.py).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from services.base_driver.motion import ramp
from services.base_driver.sim.config import RobotConfig
from shared.geometry import SE2, wrap_angle


def _toward(current: float, target: float, max_step: float) -> float:
    return current + max(-max_step, min(max_step, target - current))


@dataclass
class KinematicBase:
    cfg: RobotConfig
    pose: SE2
    linear: float = 0.0
    angular: float = 0.0

    def limited(self, v_cmd: float, w_cmd: float, dt: float,
                decel: tuple[float, float] | None = None) -> tuple[float, float]:
        """The velocity reachable within dt from the current one: speed clamp, then accel clamp.
        Non-finite commands count as zero (the real driver rejects them too). With `decel` (linear,
        angular: a fail-safe stop) slowing down is limited by it instead of the accel limits."""
        c = self.cfg
        v_cmd = v_cmd if math.isfinite(v_cmd) else 0.0
        w_cmd = w_cmd if math.isfinite(w_cmd) else 0.0
        v_cmd = max(-c.max_linear_mps, min(c.max_linear_mps, v_cmd))
        w_cmd = max(-c.max_angular_rps, min(c.max_angular_rps, w_cmd))
        if decel is not None:
            return (ramp(self.linear, v_cmd, c.max_linear_accel_mps2, decel[0], dt),
                    ramp(self.angular, w_cmd, c.max_angular_accel_rps2, decel[1], dt))
        return (_toward(self.linear, v_cmd, c.max_linear_accel_mps2 * dt),
                _toward(self.angular, w_cmd, c.max_angular_accel_rps2 * dt))

    def integrate(self, v: float, w: float, dt: float) -> SE2:
        """Pose after dt at constant (v, w): exact arc (midpoint heading is exact for arcs)."""
        p = self.pose
        th = p.yaw + 0.5 * w * dt
        chord = 2.0 * v / w * math.sin(0.5 * w * dt) if abs(w) > 1e-9 else v * dt
        return SE2(p.x + chord * math.cos(th), p.y + chord * math.sin(th), float(wrap_angle(p.yaw + w * dt)))
