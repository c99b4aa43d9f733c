"""Who may drive from ROS 2: the teleop gate, a pure core with no clock and no Zenoh.

A ROS 2 teleop (teleop_twist_keyboard, a joystick, Nav2) and our planner must never both drive:
the base keeps the newest cmd_vel from anyone (services/base_driver/failsafe.py), so two publishers
would interleave. The planner always wins: autonomy is what the robot is for, and the planner is
the only commander the base watches. The rule is therefore one of presence:

- teleop is off unless enabled (config ros2_bridge.teleop.enabled): a ROS graph on the same router
  must not be able to move the robot by accident;
- while any planner liveliness token exists (`ezreal/<robot>/alive/planner/*`: the planner holds
  the drive whenever it runs, even idle, because it then publishes zero commands) every ROS command
  is refused, and forwarding resumes only for commands that arrive after the last token vanished;
- the bridge's own lease (`ezreal/<robot>/lease/teleop`, claimed like a role) makes sure at most one
  bridge forwards teleop for a robot;
- speeds are clamped to teleop.max_linear / max_angular, and a command older than the base's
  watchdog is never replayed: the gate forwards at arrival, so a ROS teleop that stops publishing
  stops the robot through the base's own cmd_vel watchdog.
"""

from __future__ import annotations

from dataclasses import dataclass, field


@dataclass(frozen=True)
class Decision:
    """The (linear, angular) to forward, or None with the reason it was refused."""

    command: tuple[float, float] | None
    reason: str = ""


@dataclass
class TeleopGate:
    enabled: bool
    max_linear: float
    max_angular: float
    refused: dict[str, int] = field(default_factory=dict)
    forwarded: int = 0
    clamped: int = 0

    def __post_init__(self) -> None:
        self._planners: set[str] = set()
        self.lease_refused = ""  # why the teleop lease could not be had ("" = held or not needed)

    def planner(self, key: str, present: bool) -> None:
        """A planner liveliness token appeared (present) or vanished."""
        if present:
            self._planners.add(key)
        else:
            self._planners.discard(key)

    @property
    def planner_holds_drive(self) -> bool:
        return bool(self._planners)

    def offer(self, linear: float, angular: float) -> Decision:
        """A ROS velocity command, just arrived: forward it (clamped) or say why not."""
        if not self.enabled:
            return self._refuse("teleop disabled")
        if self.lease_refused:
            return self._refuse("teleop lease held elsewhere")
        if self._planners:
            return self._refuse("planner holds the drive")
        v = max(-self.max_linear, min(self.max_linear, linear))
        w = max(-self.max_angular, min(self.max_angular, angular))
        if (v, w) != (linear, angular):
            self.clamped += 1
        self.forwarded += 1
        return Decision((v, w))

    def _refuse(self, reason: str) -> Decision:
        self.refused[reason] = self.refused.get(reason, 0) + 1
        return Decision(None, reason)

    def snapshot(self) -> dict:
        """What health shows about teleop."""
        return {"enabled": self.enabled, "planner_holds_drive": self.planner_holds_drive,
                "planners": sorted(self._planners), "forwarded": self.forwarded, "clamped": self.clamped,
                "refused": dict(self.refused),
                "lease": self.lease_refused or ("held" if self.enabled else "not needed")}
