"""The service runner: one loop, one session, one liveliness token, clean exit on anything.

A service is a `Node`: it declares its inputs and outputs in `setup()`, does one unit of work in
`step()`, and the runner calls `step()` whenever an input arrived or `period_s` elapsed. The runner
owns everything that must be right every time and is easy to get wrong:

- the session is opened with a context manager, so a crash still closes it (Zenoh's callback threads
  are non-daemon: a process that skips close() hangs at exit instead of dying);
- SIGINT/SIGTERM set a stop event; the loop ends and the session closes;
- the presence token ezreal/<robot>/alive/<role>/<impl> lives exactly as long as the node is ready
  (declared after setup(), so its subscribers exist when anyone sees it);
- a health queryable answers `ezreal status`;
- nothing forks after the session is open (services are started as separate processes by spawn);
- a user error ends the process with one log line and exit code 2, not a traceback: no router within
  the wait (`--wait`), a listener that cannot bind, a ConfigError raised in setup() (an encoder
  that cannot be loaded). A crash (any other exception) keeps its traceback and exit code 1.

`run_in_session()` runs a node on a session someone else owns: the in-process test fixture runs
several nodes as real Zenoh peers inside one pytest process this way.
"""

from __future__ import annotations

import json
import logging
import os
import signal
import threading
import time
from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from typing import Any, ClassVar

import zenoh

from shared import keys
from shared.bus import Bus, BusUnavailable, open_session, zenoh_config
from shared.clock import Clock, SimClock, WallClock
from shared.codec import encode
from shared.config import ConfigError
from shared.health import HealthCounters
from shared.log import setup_logging
from shared.messages import Clock as ClockMsg

MAX_CONSECUTIVE_STEP_ERRORS = 10
LEASE_SETTLE_S = 0.3
EXIT_USAGE = 2       # a user error: bad configuration, no router (one log line, no traceback)
EXIT_ROLE_TAKEN = 4


class RoleTaken(RuntimeError):
    """Another implementation already serves this role: two would publish on the same keys."""


@dataclass
class NodeContext:
    bus: Bus
    clock: Clock
    health: HealthCounters
    log: logging.Logger
    robot: str
    stop: threading.Event
    extra: dict[str, Any] = field(default_factory=dict)


class Node(ABC):
    """Base of every service. Subclasses set `role` and `impl` and implement setup/step."""

    role: ClassVar[str]
    impl: ClassVar[str] = "default"
    period_s: float = 0.1
    # Sim-clock consumers need the clock stream; the simulated driver publishes it instead.
    follows_sim_clock: ClassVar[bool] = True
    # At most one implementation per role may run (hot-swap stops one before starting the other).
    exclusive: ClassVar[bool] = True

    ctx: NodeContext

    @abstractmethod
    def setup(self, ctx: NodeContext) -> None:
        """Declare publishers and inboxes (ctx.bus); keep ctx."""

    @abstractmethod
    def step(self) -> None:
        """One unit of work; must return quickly (it runs on the node's loop thread)."""

    def teardown(self) -> None:
        """Last chance to publish (e.g. a zero velocity) before the session closes."""


def make_node_clock(kind: str, bus: Bus, follow: bool) -> Clock:
    if kind == "wall":
        return WallClock()
    clock = SimClock()
    if follow:
        bus.subscribe("clock", on_message=lambda m: clock.set(m.stamp) if isinstance(m, ClockMsg) else None)
    return clock


def lease_holders(session: zenoh.Session, robot: str, role: str, timeout: float = 0.5) -> list[dict]:
    """Who currently holds the role's lease (each holder answers the lease queryable)."""
    holders = []
    for reply in session.get(keys.lease(robot, role), timeout=timeout):
        if reply.ok is not None:
            try:
                holders.append(json.loads(reply.ok.payload.to_bytes()))
            except ValueError:
                continue
    return holders


def claim_role(session: zenoh.Session, robot: str, role: str, impl: str) -> zenoh.Queryable:
    """Take the role's lease or raise RoleTaken. Two services starting at once both declare, then
    the later claimant (by start time, then session id) backs off, so exactly one survives."""
    mine = {"impl": impl, "pid": os.getpid(), "zid": str(session.info.zid()), "since": time.time()}
    others = lease_holders(session, robot, role)
    if others:
        h = others[0]
        raise RoleTaken(f"role {role} is already served by {role}/{h.get('impl')} (pid {h.get('pid')}); "
                        f"stop it first or use `ezreal swap {role} {impl}`")
    payload = json.dumps(mine)
    queryable = session.declare_queryable(keys.lease(robot, role), lambda q: q.reply(q.key_expr, payload))
    time.sleep(LEASE_SETTLE_S)
    rivals = [h for h in lease_holders(session, robot, role) if h.get("zid") != mine["zid"]]
    earlier = [h for h in rivals if (h.get("since", 0), h.get("zid", "")) < (mine["since"], mine["zid"])]
    if earlier:
        queryable.undeclare()
        h = earlier[0]
        raise RoleTaken(f"role {role} was claimed first by {role}/{h.get('impl')} (pid {h.get('pid')})")
    return queryable


def run_in_session(
    node: Node,
    session: zenoh.Session,
    robot: str,
    stop: threading.Event,
    clock_kind: str = "wall",
    log: logging.Logger | None = None,
) -> None:
    """Run `node` until `stop` is set. Raises what the node raises, after cleaning up."""
    log = log or logging.getLogger(f"ezreal.{node.role}")
    health = HealthCounters(node.role, node.impl)
    bus = Bus(session, robot, health)
    clock = make_node_clock(clock_kind, bus, node.follows_sim_clock)
    ctx = NodeContext(bus=bus, clock=clock, health=health, log=log, robot=robot, stop=stop)

    def answer_health(query: zenoh.Query) -> None:
        try:
            query.reply(query.key_expr, encode(health.snapshot(clock.now())))
        except Exception as exc:  # never let a status poll hurt the node
            log.debug("health reply failed: %r", exc)

    lease = claim_role(session, robot, node.role, node.impl) if node.exclusive else None
    queryable = session.declare_queryable(keys.health(robot, node.role, node.impl), answer_health)
    token = None
    errors = 0
    try:
        node.setup(ctx)
        # Presence means ready: the token goes out after setup() declared the node's subscribers,
        # on the same session, so whoever sees it (the episode runner, then publishing the goal)
        # reaches those subscribers. Declared before, a goal sent on sight could be lost, and
        # whether the first frame found the goal depended on timing.
        token = session.liveliness().declare_token(keys.alive(robot, node.role, node.impl))
        log.info("%s/%s up (robot %s, %s clock)", node.role, node.impl, robot, clock.kind)
        last = time.monotonic()
        while not stop.is_set():
            try:
                node.step()
                errors = 0
            except Exception:
                errors += 1
                health.step_errors += 1
                log.exception("step failed (%d in a row)", errors)
                if errors >= MAX_CONSECUTIVE_STEP_ERRORS:
                    raise
            now = time.monotonic()
            health.loop(now - last)
            last = now
            bus.wait(node.period_s)
    finally:
        try:
            node.teardown()
        except Exception:
            log.exception("teardown failed")
        bus.close()
        for d in (queryable, token, lease):
            try:
                if d is not None:
                    d.undeclare()
            except Exception:
                pass


def install_stop_signals(stop: threading.Event) -> None:
    def handler(signum: int, _frame: object) -> None:
        stop.set()

    signal.signal(signal.SIGTERM, handler)
    signal.signal(signal.SIGINT, handler)


def serve(
    node: Node,
    *,
    robot: str = "scout",
    profile: str = "robot",
    zenoh_overrides: dict[str, Any] | None = None,
    clock_kind: str = "wall",
    wait_s: float | None = None,
) -> int:
    """Run a node as the main thing of this process. Returns the process exit code. `wait_s`: how
    long to wait for the router (None: EZREAL_ROUTER_WAIT or shared.bus.ROUTER_WAIT_S)."""
    log = setup_logging(f"ezreal.{node.role}")
    stop = threading.Event()
    install_stop_signals(stop)
    conf = zenoh_config(profile, **(zenoh_overrides or {}))
    try:
        with open_session(conf, wait_s) as session:
            run_in_session(node, session, robot, stop, clock_kind, log)
    except RoleTaken as exc:
        log.error("refusing to start: %s", exc)
        return EXIT_ROLE_TAKEN
    except (BusUnavailable, ConfigError) as exc:
        log.error("%s/%s cannot start: %s", node.role, node.impl, exc)
        return EXIT_USAGE
    except Exception:
        log.exception("%s/%s crashed", node.role, node.impl)
        return 1
    log.info("%s/%s stopped", node.role, node.impl)
    return 0
