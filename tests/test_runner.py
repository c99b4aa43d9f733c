"""The service runner: presence, health, role exclusivity, crash behaviour."""

from __future__ import annotations

import subprocess
import sys
import threading
import time

import pytest

from shared import keys
from shared.codec import decode
from shared.messages import Health
from shared.runner import Node, NodeContext, RoleTaken, run_in_session
from shared.testing import wait_for


class Echo(Node):
    role = "echoer"
    impl = "a"
    period_s = 0.01

    def setup(self, ctx: NodeContext) -> None:
        self.ctx = ctx
        self.inbox = ctx.bus.subscribe("cmd_vel", depth=8)
        self.pub = ctx.bus.publisher("base/status")
        self.steps = 0

    def step(self) -> None:
        self.steps += 1
        from shared.messages import BaseStatus

        for _ in self.inbox.drain():
            self.pub.put(BaseStatus(driver="echo"))


class EchoB(Echo):
    impl = "b"


def _alive(session, robot="test"):
    return sorted(str(r.ok.key_expr) for r in session.liveliness().get(keys.alive_pattern(robot), timeout=1.0)
                  if r.ok is not None)


def test_presence_and_health(graph):
    t = graph.start(Echo())
    probe = graph.session()
    assert wait_for(lambda: _alive(probe) == ["ezreal/test/alive/echoer/a"])
    replies = [r.ok for r in probe.get(keys.health("test", "echoer", "a"), timeout=2.0) if r.ok is not None]
    h = decode(replies[0].payload.to_bytes(), Health)
    assert h.role == "echoer" and h.impl == "a" and h.uptime_s >= 0
    t.stop()
    assert wait_for(lambda: _alive(probe) == [])


def test_second_implementation_of_a_role_is_refused(graph):
    first = graph.start(Echo())
    probe = graph.session()
    assert wait_for(lambda: _alive(probe) == ["ezreal/test/alive/echoer/a"])
    stop = threading.Event()
    with pytest.raises(RoleTaken, match="echoer/a"):
        run_in_session(EchoB(), graph.session(), "test", stop)
    assert _alive(probe) == ["ezreal/test/alive/echoer/a"]
    first.stop()
    assert wait_for(lambda: _alive(probe) == [])
    second = graph.start(EchoB())  # once the first is gone the role is free again
    assert wait_for(lambda: _alive(probe) == ["ezreal/test/alive/echoer/b"])
    second.stop()


def test_simultaneous_claims_leave_exactly_one(graph):
    errors: list[BaseException] = []
    stops = [threading.Event(), threading.Event()]

    def run(node, stop):
        try:
            run_in_session(node, graph.session(), "test", stop)
        except RoleTaken as exc:
            errors.append(exc)

    nodes = (Echo(), EchoB())
    threads = [threading.Thread(target=run, args=(n, s), daemon=True) for n, s in zip(nodes, stops, strict=True)]
    for t in threads:
        t.start()
    probe = graph.session()
    assert wait_for(lambda: len(errors) == 1, timeout=5)
    # The survivor declares its presence only after its own second look at the lease, which can
    # finish after the loser has already backed off: wait for it rather than sampling once.
    assert wait_for(lambda: len(_alive(probe)) == 1, timeout=5)
    time.sleep(0.5)
    assert len(errors) == 1 and len(_alive(probe)) == 1
    for s in stops:
        s.set()
    for t in threads:
        t.join(5)


CRASHER = """
import sys, zenoh
from shared.runner import Node, serve
class Crash(Node):
    role = "crasher"
    def setup(self, ctx):
        ctx.bus.subscribe("cmd_vel")          # a callback subscriber: the exit-hang trigger
    def step(self):
        raise RuntimeError("boom")
sys.exit(serve(Crash(), robot="test", profile="test", zenoh_overrides={"connect": [sys.argv[1]]}))
"""


def test_crashing_service_exits_instead_of_hanging(graph):
    t0 = time.monotonic()
    proc = subprocess.run([sys.executable, "-c", CRASHER, graph.endpoint], capture_output=True, text=True,
                          timeout=60)
    assert proc.returncode == 1
    assert "crashed" in proc.stderr
    assert time.monotonic() - t0 < 30


NO_ROUTER = """
import sys
from shared.runner import Node, serve
class Idle(Node):
    role = "idler"
    def setup(self, ctx):
        if sys.argv[2] == "config":
            from shared.config import ConfigError
            raise ConfigError("config field idler.x: not a number")
    def step(self):
        pass
sys.exit(serve(Idle(), robot="test", profile="test", zenoh_overrides={"connect": [sys.argv[1]]}, wait_s=0.5))
"""


def test_a_service_without_a_router_exits_2_in_one_line():
    """`ezreal run planner` with no router died in 1.3 s with a Zenoh traceback (issue 13)."""
    from shared.testing import free_port

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    proc = subprocess.run([sys.executable, "-c", NO_ROUTER, endpoint, "-"], capture_output=True, text=True,
                          timeout=60)
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert proc.returncode == 2 and len(lines) == 1, proc.stderr
    assert "idler/default cannot start: no Zenoh router at" in lines[0] and "Traceback" not in proc.stderr


def test_a_configuration_error_in_setup_exits_2_in_one_line(graph):
    proc = subprocess.run([sys.executable, "-c", NO_ROUTER, graph.endpoint, "config"], capture_output=True,
                          text=True, timeout=60)
    errors = [ln for ln in proc.stderr.splitlines() if " E " in ln]
    assert proc.returncode == 2 and "Traceback" not in proc.stderr, proc.stderr
    assert len(errors) == 1 and "config field idler.x: not a number" in errors[0]
