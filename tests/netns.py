"""Two hosts on one machine: network namespaces "robot" and "workstation" joined by a veth pair.

Why namespaces: the remote-perception path (TLS client -> robot router -> local services) only
behaves like two machines when the two ends have separate network stacks: different addresses,
their own loopback, a link that can be cut (`ip link set ... down`) and shaped (tc tbf).

Everything here stays inside the namespaces: the only addresses used are a random 10.x.y.0/30
on the veth pair, nothing is routed to the host, and `two_hosts()` deletes the namespaces (which
also destroys the veth pair and kills nothing else) and terminates the processes it started, in a
`finally`. Sessions run as subprocesses `ip netns exec NS python ...` started before anything opens a
Zenoh session in this process (never fork after a session exists).

Typical use (see tests/test_deploy_netns.py):

    with two_hosts(tmp_path) as hosts:
        router = hosts.start_router()
        ws = hosts.workstation.python(PROBE, "sub", ..., "--connect", hosts.router_endpoint)
"""

from __future__ import annotations

import contextlib
import json
import os
import random
import re
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

from shared.testing import netns_unavailable

ROOT = Path(__file__).resolve().parents[1]
PROBE = str(Path(__file__).with_name("netns_probe.py"))
ROUTER_PORT = 7448


def unavailable_reason() -> str | None:
    """Why the namespace harness cannot run here (None when it can)."""
    return netns_unavailable("ezr-probe")


def _ip(*args: str, check: bool = True) -> subprocess.CompletedProcess:
    r = subprocess.run(["ip", *args], capture_output=True, text=True)
    if check and r.returncode != 0:
        raise RuntimeError(f"ip {' '.join(args)}: {r.stderr.strip()}")
    return r


@dataclass
class Host:
    """One namespace: its name, its veth device and address."""

    role: str
    ns: str
    dev: str
    addr: str
    logs: Path
    procs: list[subprocess.Popen] = field(default_factory=list)

    def argv(self, *cmd: str) -> list[str]:
        return ["ip", "netns", "exec", self.ns, *cmd]

    def run(self, *cmd: str, check: bool = True, timeout: float = 20) -> subprocess.CompletedProcess:
        r = subprocess.run(self.argv(*cmd), capture_output=True, text=True, timeout=timeout)
        if check and r.returncode != 0:
            raise RuntimeError(f"[{self.role}] {' '.join(cmd)}: rc={r.returncode} {r.stderr.strip()[-2000:]}")
        return r

    def python(self, *args: str, name: str, env: dict[str, str] | None = None) -> subprocess.Popen:
        """Start `python ARGS` in this namespace; stdout and stderr go to logs/<name>.out/.err."""
        full_env = dict(os.environ, PYTHONPATH=str(ROOT), PYTHONUNBUFFERED="1", OMP_NUM_THREADS="1",
                        **(env or {}))
        out = open(self.logs / f"{name}.out", "wb")  # noqa: SIM115 - owned by the child
        err = open(self.logs / f"{name}.err", "wb")  # noqa: SIM115
        proc = subprocess.Popen(self.argv(sys.executable, *args), stdout=out, stderr=err, stdin=subprocess.DEVNULL,
                                cwd=ROOT, env=full_env, start_new_session=True)
        out.close()
        err.close()
        proc.name = name  # type: ignore[attr-defined]
        self.procs.append(proc)
        return proc

    def stats(self) -> dict[str, int]:
        """tx/rx byte counters of this end of the veth pair."""
        r = self.run("ip", "-s", "-j", "link", "show", self.dev)
        s = json.loads(r.stdout)[0]["stats64"]
        return {"tx_bytes": s["tx"]["bytes"], "rx_bytes": s["rx"]["bytes"]}


@dataclass
class TwoHosts:
    """What a deployment test needs: both namespaces, the router endpoint and the certificates."""

    robot: Host
    workstation: Host
    cert_dir: Path
    tmp: Path
    port: int = ROUTER_PORT
    robot_name: str = "scout"

    @property
    def router_endpoint(self) -> str:
        """The router's LAN listener as the workstation dials it."""
        return f"tls/{self.robot.addr}:{self.port}"

    @property
    def local_endpoint(self) -> str:
        """The router's loopback listener as robot-side services dial it."""
        return f"tls/127.0.0.1:{self.port}"

    def start_router(self, *extra: str, env: dict[str, str] | None = None) -> subprocess.Popen:
        """`ezreal router --profile router-remote` in the robot namespace, listening on loopback and
        the veth address; returns once it accepts TLS connections."""
        proc = self.robot.python("-m", "ezreal.cli", "router", "--profile", "router-remote", "--robot",
                                 self.robot_name, "--tls-dir", str(self.cert_dir), "--listen", self.local_endpoint,
                                 "--listen", self.router_endpoint, *extra, name="router", env=env)
        wait_for(lambda: _listening(self.robot, self.port) or proc.poll() is not None, 20, "router to listen")
        if proc.poll() is not None:
            raise RuntimeError(f"router exited rc={proc.returncode}: {self.log('router')[-3000:]}")
        return proc

    def ezreal(self, where: str, *args: str, name: str) -> subprocess.Popen:
        """`ezreal ARGS` in a namespace, wired like a deployment: on the robot the robot-remote
        profile via loopback TLS, on the workstation the workstation profile via the LAN address,
        with the certificates of this harness (the identity follows the command, e.g. its role)."""
        host, profile, connect = ((self.robot, "robot-remote", self.local_endpoint) if where == "robot"
                                  else (self.workstation, "workstation", self.router_endpoint))
        return host.python("-m", "ezreal.cli", *args, "--profile", profile, "--robot", self.robot_name,
                           "--tls-dir", str(self.cert_dir), "--connect", connect, name=name)

    def log(self, name: str) -> str:
        """stdout + stderr of a process started by name (either host)."""
        text = ""
        for suffix in (".out", ".err"):
            for host in (self.robot, self.workstation):
                p = host.logs / f"{name}{suffix}"
                if p.exists():
                    text += p.read_text(errors="replace")
        return text

    def set_link(self, up: bool) -> None:
        """Cut or restore the link (the robot's end of the veth pair, as if its Wi-Fi dropped)."""
        self.robot.run("ip", "link", "set", self.robot.dev, "up" if up else "down")

    def shape(self, rate: str = "100mbit") -> None:
        """Limit robot -> workstation to `rate` (token bucket), like a LAN or good Wi-Fi link."""
        self.robot.run("tc", "qdisc", "replace", "dev", self.robot.dev, "root", "tbf", "rate", rate,
                       "burst", "64kb", "latency", "100ms")

    def stop_all(self, grace_s: float = 3.0) -> None:
        procs = [*self.workstation.procs, *self.robot.procs]
        for p in procs:
            if p.poll() is None:
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(p.pid, signal.SIGTERM)
        deadline = time.monotonic() + grace_s
        for p in procs:
            try:
                p.wait(max(0.05, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(p.pid, signal.SIGKILL)
                p.wait()


def _listening(host: Host, port: int) -> bool:
    r = host.run("ss", "-Hltn", f"sport = :{port}", check=False)
    return bool(r.stdout.strip())


def wait_for(cond, timeout: float, what: str, period: float = 0.05) -> None:
    deadline = time.monotonic() + timeout
    while not cond():
        if time.monotonic() > deadline:
            raise TimeoutError(f"timed out after {timeout:.0f} s waiting for {what}")
        time.sleep(period)


def sweep_stale() -> list[str]:
    """Delete namespaces left by a harness whose process died without cleaning up (SIGKILL)."""
    r = _ip("netns", "list", check=False)
    removed = []
    for line in r.stdout.splitlines():
        name = line.split()[0] if line.split() else ""
        m = re.fullmatch(r"ezr-(?:robot|ws)-(\d+)", name)
        if m and int(m[1]) != os.getpid() % 100000 and not Path(f"/proc/{m[1]}").exists():
            _ip("netns", "del", name, check=False)
            removed.append(name)
    return removed


@contextlib.contextmanager
def two_hosts(tmp: Path, cert_dir: Path | None = None, port: int = ROUTER_PORT) -> Iterator[TwoHosts]:
    """Create the namespaces and the link, yield them, and remove everything afterwards.

    `cert_dir` defaults to a fresh `ezreal certs generate` output naming the robot's veth address.
    """
    sweep_stale()
    tag = f"{os.getpid() % 100000}"
    subnet = (random.randint(100, 250), random.randint(0, 63) * 4)  # a /30 inside 10.0.0.0/8
    robot_addr = f"10.{subnet[0]}.{subnet[1]}.1"
    ws_addr = f"10.{subnet[0]}.{subnet[1]}.2"
    logs = tmp / "logs"
    logs.mkdir(parents=True, exist_ok=True)
    robot = Host("robot", f"ezr-robot-{tag}", f"ezr{tag}r", robot_addr, logs)
    ws = Host("workstation", f"ezr-ws-{tag}", f"ezr{tag}w", ws_addr, logs)
    hosts: TwoHosts | None = None
    try:
        for h in (robot, ws):
            _ip("netns", "add", h.ns)
            h.run("ip", "link", "set", "lo", "up")
        # Created inside the robot namespace, so no interface ever exists in the host's namespace.
        robot.run("ip", "link", "add", robot.dev, "type", "veth", "peer", "name", ws.dev)
        robot.run("ip", "link", "set", ws.dev, "netns", ws.ns)
        for h in (robot, ws):
            h.run("ip", "addr", "add", f"{h.addr}/30", "dev", h.dev)
            h.run("ip", "link", "set", h.dev, "up")
        if cert_dir is None:
            from ezreal.commands.certs import generate

            cert_dir = tmp / "certs"
            generate(cert_dir, hosts=[robot_addr], identities=[
                "router", "planner", "base_driver", "perception", "memory", "tools", "intruder"])
        hosts = TwoHosts(robot, ws, cert_dir, tmp, port)
        yield hosts
    finally:
        if hosts is not None:
            hosts.stop_all()
        else:
            for h in (robot, ws):
                for p in h.procs:
                    with contextlib.suppress(ProcessLookupError):
                        os.killpg(p.pid, signal.SIGKILL)
        for h in (robot, ws):
            _ip("netns", "del", h.ns, check=False)
