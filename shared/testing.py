"""Helpers for tests and benchmarks that need a real Zenoh graph on loopback.

`LocalGraph` opens an in-process router on a free loopback port and hands out client sessions
connected to it, all closed in `close()`; `NodeThread` runs a service node on its own session in a
thread, as the real process would, so integration tests exercise the same code paths over real Zenoh.
"""

from __future__ import annotations

import json
import os
import shutil
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable

import zenoh

from shared.runner import Node, run_in_session


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def session_config(mode: str, listen: list[str], connect: list[str]) -> zenoh.Config:
    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps(mode))
    conf.insert_json5("listen/endpoints", json.dumps(listen))
    conf.insert_json5("connect/endpoints", json.dumps(connect))
    conf.insert_json5("scouting/multicast/enabled", "false")
    return conf


class LocalGraph:
    """A router plus client sessions on 127.0.0.1; use as a context manager."""

    def __init__(self, port: int | None = None) -> None:
        self.port = port or free_port()
        self.endpoint = f"tcp/127.0.0.1:{self.port}"
        self.router = zenoh.open(session_config("router", [self.endpoint], []))
        self._sessions: list[zenoh.Session] = []
        self._threads: list[NodeThread] = []

    def session(self) -> zenoh.Session:
        s = zenoh.open(session_config("client", [], [self.endpoint]))
        self._sessions.append(s)
        return s

    def start(self, node: Node, robot: str = "test", clock_kind: str = "wall") -> NodeThread:
        t = NodeThread(node, self.session(), robot, clock_kind)
        t.start()
        self._threads.append(t)
        return t

    def close(self) -> None:
        for t in self._threads:
            t.stop()
        for s in self._sessions:
            try:
                s.close()
            except Exception:
                pass
        self.router.close()

    def __enter__(self) -> LocalGraph:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class NodeThread:
    """A node running in a thread on its own session, stopped (and joined) by stop()."""

    def __init__(self, node: Node, session: zenoh.Session, robot: str, clock_kind: str = "wall") -> None:
        self.node = node
        self.stop_event = threading.Event()
        self.error: BaseException | None = None

        def target() -> None:
            try:
                run_in_session(node, session, robot, self.stop_event, clock_kind)
            except BaseException as exc:  # surfaced to the test through .error
                self.error = exc

        self.thread = threading.Thread(target=target, name=f"node-{node.role}", daemon=True)

    def start(self) -> None:
        self.thread.start()

    def stop(self, timeout: float = 10.0) -> None:
        self.stop_event.set()
        self.thread.join(timeout)


def wait_for(predicate: Callable[[], bool], timeout: float = 10.0, interval: float = 0.02) -> bool:
    """Poll until predicate() is true; the alternative to sleeping a guessed amount in tests."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(interval)
    return predicate()


def netns_unavailable(prefix: str = "ezr-probe") -> str | None:
    """Why network namespaces (`ip netns`, the two-host harness and the fail-safe bench's cut
    link) cannot be made here, or None when they can: tried, not guessed (a container may be root
    and still be refused)."""
    if not sys.platform.startswith("linux"):
        return "network namespaces need Linux"
    if os.geteuid() != 0:
        return "needs root to create network namespaces (ip netns)"
    if shutil.which("ip") is None:
        return "iproute2 `ip` is not installed"
    probe = f"{prefix}-{os.getpid()}"
    r = subprocess.run(["ip", "netns", "add", probe], capture_output=True, text=True)
    if r.returncode != 0:
        return f"`ip netns add` failed: {r.stderr.strip()}"
    subprocess.run(["ip", "netns", "del", probe], capture_output=True)
    return None
