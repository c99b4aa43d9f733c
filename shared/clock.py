"""Where services get the time: the wall clock on the robot, simulated time in lockstep.

Services call `clock.now()` and never time.time() directly, so the same code runs live and in a
benchmark whose result must depend on its seed only, not on how fast the machine is.
"""

from __future__ import annotations

import threading
import time
from typing import Protocol


class Clock(Protocol):
    kind: str

    def now(self) -> float:
        """Seconds. Wall clock: Unix time. Sim clock: simulated seconds since the episode began."""
        ...


class WallClock:
    kind = "wall"

    def now(self) -> float:
        return time.time()


class SimClock:
    """Simulated time, advanced by whoever owns the simulation (the `clock` stream, or a test)."""

    kind = "sim"

    def __init__(self, start: float = 0.0) -> None:
        self._t = start
        self._lock = threading.Lock()
        self._ticked = threading.Condition(self._lock)

    def now(self) -> float:
        with self._lock:
            return self._t

    def set(self, t: float) -> None:
        """Monotonic: a late or duplicated clock message never moves time backwards."""
        with self._ticked:
            if t > self._t:
                self._t = t
                self._ticked.notify_all()

    def wait_until(self, t: float, timeout: float | None = None) -> bool:
        with self._ticked:
            return self._ticked.wait_for(lambda: self._t >= t, timeout)


def make_clock(kind: str) -> WallClock | SimClock:
    if kind == "wall":
        return WallClock()
    if kind == "sim":
        return SimClock()
    raise ValueError(f"clock kind {kind!r} must be 'wall' or 'sim'")
