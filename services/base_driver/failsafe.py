"""The fail-safe contract of every base driver as one pure core: which command, if any, may drive.

`CommandGate` holds the latest velocity command and the latches that refuse motion. It has no clock
and no Zenoh: every input carries the time it happened (monotonic seconds), so the simulated driver
can replay inputs at their arrival times between physics sub-steps and the tests can drive it on a
fake clock. Both drivers use it (sim/wall.py, scout/driver.py), so they stop for the same reasons:

- no fresh cmd_vel for `cmd_timeout_s` (the watchdog; 250 ms by default);
- the commander's liveliness token vanished (`ezreal/<robot>/alive/<commander_role>/*`: the planner
  killed, crashed, or its host gone): zero at once, not a watchdog period later. Until a commander
  of that role is back, commands that name it as their `source` are refused, so a dead planner's
  last message, delivered late on another thread, cannot restart the motion; commands from anyone
  else (an operator's `ezreal topic pub`) still drive;
- `base/estop` engaged: latched until cleared;
- the bus is lost (the session has no link left to a router or peer);
- and every interruption drops the held command: motion restarts only on a command that arrives
  after it, never on a stale one.

"Lost" means seen and then gone. A driver that never saw a commander token or a link is not
stopped by their absence (a hand-driven robot has no planner); the watchdog still applies.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import StrEnum
from typing import Literal

from services.base_driver.config import FailsafeConfig


class StopCause(StrEnum):
    NONE = ""
    NO_COMMAND = "no_command"
    CMD_TIMEOUT = "cmd_timeout"
    COMMANDER_LOST = "commander_lost"
    ESTOP = "estop"
    BUS_LOST = "bus_lost"
    INTERRUPTED = "interrupted"  # the driver's own reasons (a base restart, a CAN fault, ...)


@dataclass(frozen=True)
class Verdict:
    """The command to drive toward, or None: a fail-safe stop (brake at the stop deceleration)."""

    command: tuple[float, float] | None
    cause: StopCause


EventKind = Literal["cmd", "estop", "commander", "bus"]


@dataclass(frozen=True)
class Event:
    """One input to the gate, stamped when it arrived (drivers that queue inputs replay these)."""

    t: float
    kind: EventKind
    linear: float = 0.0
    angular: float = 0.0
    source: str = ""
    flag: bool = False  # estop: engage; commander: present; bus: up
    reason: str = ""


@dataclass
class CommandGate:
    cfg: FailsafeConfig
    stops: dict[str, int] = field(default_factory=dict)  # held commands dropped, per cause

    def __post_init__(self) -> None:
        self._cmd: tuple[float, float] | None = None
        self._cmd_time = -math.inf
        self._cause = StopCause.NO_COMMAND
        self._estop = False
        self.estop_reason = ""
        self._commander_seen = False
        self._commander_present = False
        self._bus_seen = False
        self._bus_up = False

    # --- inputs -----------------------------------------------------------------------------

    def command(self, linear: float, angular: float, now: float, source: str = "") -> str | None:
        """A validated velocity command. Returns why it was refused, or None when it is held."""
        if self._estop:
            return "emergency stop latched"
        if self.bus_lost:
            return "bus lost"
        role = self.cfg.commander_role
        if role and source == role and self.commander_lost:
            return f"from the lost {role} (its liveliness token is gone)"
        self._cmd = (linear, angular)
        self._cmd_time = now
        self._cause = StopCause.NONE
        return None

    def estop(self, engage: bool, reason: str, now: float) -> bool:
        """Engage latches until an explicit clear; both drop the held command. True if this engaged it.

        A clear with nothing latched changes nothing. Found in review: it dropped the held command,
        so in the sim driver a spurious clear (an operator's heartbeat) stopped the robot, while the
        Scout driver, which clears only a latched e-stop, drove on."""
        if not engage and not self._estop:
            return False
        was = self._estop
        self._estop = engage
        self.estop_reason = reason if engage else ""
        self._drop(StopCause.ESTOP if engage else StopCause.NO_COMMAND)
        return engage and not was

    def commander(self, present: bool, now: float) -> bool:
        """The commander role's liveliness: any token of it present or not. True if this stopped a motion."""
        if present:
            self._commander_seen = True
            self._commander_present = True
            return False
        was = self._commander_present
        self._commander_present = False
        return was and self._drop(StopCause.COMMANDER_LOST)

    def bus(self, up: bool, now: float) -> bool:
        """The session's link state: any link to a router or peer. True if this stopped a motion."""
        if up:
            if self._bus_seen and not self._bus_up:
                self._drop(StopCause.BUS_LOST)  # back: motion waits for a fresh command
            self._bus_seen = True
            self._bus_up = True
            return False
        was = self._bus_up
        self._bus_up = False
        return was and self.cfg.stop_on_bus_loss and self._drop(StopCause.BUS_LOST)

    def drop(self, now: float, cause: StopCause = StopCause.INTERRUPTED) -> None:
        """The driver's own interruption (restart, fault, mode change): forget the held command."""
        self._drop(cause)

    def apply(self, ev: Event) -> None:
        """Feed one queued input."""
        if ev.kind == "cmd":
            self.command(ev.linear, ev.angular, ev.t, ev.source)
        elif ev.kind == "estop":
            self.estop(ev.flag, ev.reason, ev.t)
        elif ev.kind == "commander":
            self.commander(ev.flag, ev.t)
        elif ev.kind == "bus":
            self.bus(ev.flag, ev.t)

    # --- output -----------------------------------------------------------------------------

    def verdict(self, now: float) -> Verdict:
        """What may drive at `now`. The watchdog trips here: a command older than cmd_timeout_s is dropped."""
        if self._estop:
            return Verdict(None, StopCause.ESTOP)
        if self.bus_lost:
            return Verdict(None, StopCause.BUS_LOST)
        if self._cmd is not None and now - self._cmd_time > self.cfg.cmd_timeout_s:
            self._drop(StopCause.CMD_TIMEOUT)
        if self._cmd is None:
            return Verdict(None, self._cause)
        return Verdict(self._cmd, StopCause.NONE)

    # --- state ------------------------------------------------------------------------------

    @property
    def estop_latched(self) -> bool:
        return self._estop

    @property
    def commander_lost(self) -> bool:
        return self._commander_seen and not self._commander_present

    @property
    def bus_lost(self) -> bool:
        return self.cfg.stop_on_bus_loss and self._bus_seen and not self._bus_up

    @property
    def holding(self) -> bool:
        """A command is held (it may still be too old: verdict() decides)."""
        return self._cmd is not None

    @property
    def cause(self) -> StopCause:
        """Why the last stop happened (NONE while a command is held)."""
        return self._cause

    def faults(self) -> list[str]:
        """What base/status shows about the contract (one line per active reason)."""
        out = []
        if self._estop:
            out.append(f"estop_latched: {self.estop_reason or 'no reason given'}")
        if self.bus_lost:
            out.append("bus_lost: no link to the Zenoh router; motion waits for the link and a fresh cmd_vel")
        if self.commander_lost:
            out.append(f"commander_lost: no {self.cfg.commander_role} liveliness token; "
                       f"its commands are refused until one is back")
        return out

    def _drop(self, cause: StopCause) -> bool:
        held = self._cmd is not None
        if held:
            self.stops[cause.value] = self.stops.get(cause.value, 0) + 1
        self._cmd = None
        self._cmd_time = -math.inf
        self._cause = cause
        return held
