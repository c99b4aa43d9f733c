"""One speed-change model for every base: how fast speed may rise, how fast it falls, and a stop.

Why one module: the simulated base (sim/robot.py), the emulated Scout-Mini (scout/emulator.py) and
the Scout driver's brake check (scout/driver.py) must agree on how a fail-safe stop unfolds, or the
figures measured on one say nothing about the other. The model is the simplest that matches a
geared DC drive under a current limit: speed moves toward the target at a constant rate, one rate
when speeding up (`accel`) and another when slowing down (`decel`); a reversal brakes through zero
first. A fail-safe stop is the same ramp toward zero at the stop deceleration of
`base_driver.failsafe` (`stop_decel_mps2`, `stop_angular_decel_rps2`), so from speed v0 the base is
at rest after v0 / decel seconds and v0^2 / (2 decel) metres.
"""

from __future__ import annotations

import math


def ramp(current: float, target: float, accel: float, decel: float, dt: float) -> float:
    """Move toward target by at most accel*dt when speeding up, decel*dt when slowing down; a change
    of sign brakes to zero at the decel rate first."""
    if current == target:
        return target
    if target * current < 0.0:
        step = decel * dt
        return 0.0 if abs(current) <= step else current - math.copysign(step, current)
    step = (decel if abs(target) < abs(current) else accel) * dt
    if abs(target - current) <= step:
        return target
    return current + math.copysign(step, target - current)


def braking_time(speed: float, decel: float) -> float:
    """Seconds from |speed| to rest at a constant deceleration."""
    return abs(speed) / decel


def braking_distance(speed: float, decel: float) -> float:
    """Metres covered from |speed| to rest at a constant deceleration."""
    return speed * speed / (2.0 * decel)


def stop_envelope(speed0: float, elapsed: float, decel: float) -> float:
    """The largest |speed| a base that braked from |speed0| at `decel` may still have after `elapsed`
    seconds (never below zero; before the stop began, |speed0|)."""
    return max(0.0, abs(speed0) - decel * max(0.0, elapsed))
