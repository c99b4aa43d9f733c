"""What a base driver watches on its Zenoh session besides cmd_vel: the commander and the bus.

Thin on purpose: it turns two kinds of Zenoh notification into `(present, t)` / `(up, t)` calls
and leaves every decision to the driver's pure core (failsafe.CommandGate):

- the commander's liveliness tokens (`ezreal/<robot>/alive/<commander_role>/*`, declared by the
  runner for the planner): a DELETE arrives ~5-10 ms after the holder is killed, because the router
  sees its TCP connection close (docs/base_driver.md, measured); a hung (SIGSTOPped) holder keeps
  its token until the transport lease expires, so the cmd_vel watchdog catches that one;
- the session's transports (`declare_transport_events_listener`): the last one closing means the
  router is gone; the DELETE arrives within ~5 ms of a router's kill -9. A silently cut link closes
  nothing until the lease expires; again the watchdog is what stops the robot first.

Callbacks run on Zenoh's threads and only hand off (the time is taken here, at arrival).
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable

import zenoh

from shared import keys

log = logging.getLogger("ezreal.base_driver.watch")

Notify = Callable[[bool, float], None]


class BusWatch:
    """Declares the liveliness subscriber and the transport listener; `close()` undeclares them
    (before the session closes: the driver's teardown)."""

    def __init__(self, session: zenoh.Session, robot: str, commander_role: str, on_commander: Notify,
                 on_bus: Notify, clock: Callable[[], float] = time.monotonic) -> None:
        self._clock = clock
        self._on_commander = on_commander
        self._on_bus = on_bus
        self._lock = threading.Lock()
        self._commanders: set[str] = set()
        self._transports: set[str] = set()
        self._declared: list = []
        if commander_role:
            self._declared.append(session.liveliness().declare_subscriber(
                keys.alive_pattern(robot, commander_role), self._liveliness, history=True))
        self._declared.append(session.info.declare_transport_events_listener(self._transport, history=True))

    @property
    def commanders(self) -> list[str]:
        with self._lock:
            return sorted(self._commanders)

    @property
    def links(self) -> int:
        with self._lock:
            return len(self._transports)

    def _liveliness(self, sample: zenoh.Sample) -> None:
        t = self._clock()
        key = str(sample.key_expr)
        with self._lock:
            before = bool(self._commanders)
            if sample.kind == zenoh.SampleKind.PUT:
                self._commanders.add(key)
            else:
                self._commanders.discard(key)
            after = bool(self._commanders)
        if before != after:
            log.info("commander %s %s", key, "up" if sample.kind == zenoh.SampleKind.PUT else "gone")
            self._call(self._on_commander, after, t)

    def _transport(self, event: zenoh.TransportEvent) -> None:
        t = self._clock()
        zid = str(event.transport.zid)
        with self._lock:
            before = bool(self._transports)
            if event.kind == zenoh.SampleKind.PUT:
                self._transports.add(zid)
            else:
                self._transports.discard(zid)
            after = bool(self._transports)
        if before != after:
            log.warning("bus %s (%s %s)", "up" if after else "lost", event.transport.whatami, zid)
            self._call(self._on_bus, after, t)

    @staticmethod
    def _call(fn: Notify, flag: bool, t: float) -> None:
        try:
            fn(flag, t)
        except Exception:  # a Zenoh callback thread must never die
            log.exception("fail-safe notification failed")

    def close(self) -> None:
        for d in reversed(self._declared):
            try:
                d.undeclare()
            except Exception:
                pass
        self._declared.clear()
