"""The wall-clock simulated driver's decisions: queued inputs in, physics sub-steps out (no Zenoh).

Why sub-steps on the wall clock: rendering a camera frame takes tens of milliseconds, and the old
loop stepped the world once per camera period (100 ms) under whatever command it held then, so a
stop took effect up to a frame late and the world ran slower than real time whenever rendering
lagged. Here the base advances in physics_dt sub-steps that follow the monotonic clock, and every
input (cmd_vel, e-stop, the commander's liveliness, the bus) is applied at the first sub-step
boundary at or after the moment it arrived, even when the node loop was busy rendering at that
moment. So the simulated base reacts within one sub-step (20 ms) of an input, exactly like the
Scout driver's 50 Hz loop, and wall time and sim time advance together.

A stall longer than `max_catchup_s` (a suspended process) is not replayed: the clock jumps and the
skipped time is counted.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

from services.base_driver.failsafe import CommandGate, Event, StopCause


@dataclass(frozen=True)
class SubStep:
    """One physics sub-step: from t for dt seconds toward (linear, angular); stop: brake at the stop
    deceleration (the gate refused motion, for `cause`)."""

    t: float
    dt: float
    linear: float
    angular: float
    stop: bool
    cause: StopCause


class WallDrive:
    def __init__(self, gate: CommandGate, physics_dt: float, max_catchup_s: float) -> None:
        self.gate = gate
        self.h = physics_dt
        self.max_catchup_s = max_catchup_s
        self.t: float | None = None  # start of the next sub-step
        self.skipped_s = 0.0
        self._pending: list[Event] = []

    def start(self, now: float) -> None:
        self.t = now

    def advance(self, now: float, events: Iterable[Event] = ()) -> list[SubStep]:
        """Every whole sub-step up to `now`, with the inputs applied in time order."""
        self._pending.extend(events)
        self._pending.sort(key=lambda e: e.t)
        if self.t is None:
            self.t = now
        if now - self.t > self.max_catchup_s:
            self.skipped_s += now - self.t - self.h
            self.t = now - self.h
        out: list[SubStep] = []
        while self.t + self.h <= now + 1e-9:
            i = 0
            while i < len(self._pending) and self._pending[i].t <= self.t:
                self.gate.apply(self._pending[i])
                i += 1
            del self._pending[:i]
            v = self.gate.verdict(self.t)
            lin, ang = v.command if v.command is not None else (0.0, 0.0)
            out.append(SubStep(self.t, self.h, lin, ang, v.command is None, v.cause))
            self.t += self.h
        return out
