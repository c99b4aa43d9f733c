"""Process supervisor behind `ezreal up / down / swap`.

A deploy profile (config/deploy/<profile>.json5) lists the router and the services with their
arguments. The supervisor starts each as its own OS process (router first), restarts a process
that dies with exponential backoff (reset once it has run long enough), keeps per-service logs,
and answers control queries on ezreal/<robot>/supervisor (status, swap). SIGTERM stops every child:
SIGTERM first, SIGKILL after the grace period, the router last.
"""

from __future__ import annotations

import json
import logging
import os
import signal
import threading
import time
from pathlib import Path

import zenoh
from pydantic import BaseModel, ConfigDict, Field

from ezreal.launch import Launcher
from shared import keys
from shared.config import CONFIG_DIR, ConfigError, load_json5
from shared.runner import lease_holders
from shared.testing import session_config

DEPLOY_DIR = CONFIG_DIR / "deploy"
log = logging.getLogger("ezreal.supervisor")


class ServiceEntry(BaseModel):
    model_config = ConfigDict(extra="forbid")
    role: str
    impl: str | None = None  # passed as --impl when set; swap changes it
    args: list[str] = Field(default_factory=list)
    enabled: bool = True


class RestartPolicy(BaseModel):
    model_config = ConfigDict(extra="forbid")
    backoff_initial_s: float = Field(1.0, gt=0)
    backoff_max_s: float = Field(30.0, gt=0)
    healthy_after_s: float = Field(30.0, gt=0)   # a run this long resets the backoff
    grace_s: float = Field(5.0, gt=0)            # SIGTERM -> SIGKILL


class DeployProfile(BaseModel):
    model_config = ConfigDict(extra="forbid")
    robot: str = "scout"
    zenoh_profile: str = "robot"
    router_endpoint: str = "tcp/127.0.0.1:7447"
    router_args: list[str] = Field(default_factory=list)
    run_router: bool = True
    clock: str = "wall"
    services: dict[str, ServiceEntry]
    restart: RestartPolicy = RestartPolicy()
    run_dir: str = "runs"


def load_profile(name_or_path: str, overrides: dict | None = None) -> DeployProfile:
    p = Path(name_or_path)
    path = p if p.suffix == ".json5" and p.exists() else DEPLOY_DIR / f"{name_or_path}.json5"
    if not path.exists():
        known = ", ".join(sorted(f.stem for f in DEPLOY_DIR.glob("*.json5")))
        raise ConfigError(f"deploy profile {name_or_path!r} not found (profiles: {known})")
    data = load_json5(path)
    data.update({k: v for k, v in (overrides or {}).items() if v is not None})
    try:
        return DeployProfile.model_validate(data)
    except Exception as exc:
        raise ConfigError(f"deploy profile {path}: {exc}") from None


def run_dir(profile: DeployProfile) -> Path:
    return Path(profile.run_dir) / profile.robot


def service_argv(profile: DeployProfile, name: str, entry: ServiceEntry) -> list[str]:
    argv = ["run", entry.role, "--robot", profile.robot, "--profile", profile.zenoh_profile,
            "--connect", profile.router_endpoint, "--clock", profile.clock, *entry.args]
    if entry.impl:
        argv += ["--impl", entry.impl]
    return argv


class Supervisor:
    def __init__(self, profile: DeployProfile) -> None:
        self.profile = profile
        self.dir = run_dir(profile)
        self.launcher = Launcher(self.dir / "logs")
        self.stop = threading.Event()
        self.restarts: dict[str, int] = {}
        self._next_start: dict[str, float] = {}
        self._backoff: dict[str, float] = {}
        self._lock = threading.RLock()

    # --- lifecycle ------------------------------------------------------------------------------

    def start_all(self) -> None:
        if self.profile.run_router:
            self.launcher.start("router", ["router", "--robot", self.profile.robot, "--listen",
                                           self.profile.router_endpoint, *self.profile.router_args])
        for name, entry in self.profile.services.items():
            if entry.enabled:
                self._start(name)

    def _start(self, name: str) -> None:
        entry = self.profile.services[name]
        self.launcher.start(name, service_argv(self.profile, name, entry))
        log.info("started %s (%s)", name, " ".join(service_argv(self.profile, name, entry)))

    def watch_once(self) -> None:
        """Restart what died, with backoff; the router too (services reconnect on their own)."""
        now = time.monotonic()
        with self._lock:
            for sp in list(self.launcher.services.values()):
                if sp.running():
                    continue
                name = sp.name
                if name != "router" and not self.profile.services[name].enabled:
                    continue
                if name not in self._next_start:
                    ran = now - sp.started
                    base = self.profile.restart.backoff_initial_s
                    prev = self._backoff.get(name, 0.0)
                    delay = base if ran >= self.profile.restart.healthy_after_s or prev == 0 else min(
                        prev * 2, self.profile.restart.backoff_max_s)
                    self._backoff[name] = delay
                    self._next_start[name] = now + delay
                    log.warning("%s exited with %s after %.1f s; restart in %.1f s", name, sp.proc.returncode,
                                ran, delay)
                elif now >= self._next_start[name]:
                    del self._next_start[name]
                    self.restarts[name] = self.restarts.get(name, 0) + 1
                    if name == "router":
                        self.launcher.start("router", sp.argv[3:])
                    else:
                        self._start(name)

    def shutdown(self) -> None:
        with self._lock:
            self.launcher.stop_all(self.profile.restart.grace_s)

    # --- control --------------------------------------------------------------------------------

    def status(self) -> dict:
        with self._lock:
            return {
                "robot": self.profile.robot,
                "pid": os.getpid(),
                "services": {
                    name: {"pid": sp.proc.pid, "running": sp.running(), "restarts": self.restarts.get(name, 0),
                           "impl": self.profile.services[name].impl if name in self.profile.services else None,
                           "log": str(sp.log_path)}
                    for name, sp in self.launcher.services.items()
                },
            }

    def swap(self, session: zenoh.Session, role: str, impl: str, timeout: float = 30.0) -> dict:
        """Stop the role's current implementation, then start `impl`: never two at once."""
        with self._lock:
            names = [n for n, e in self.profile.services.items() if e.role == role]
            if not names:
                raise ValueError(f"no service with role {role!r} in this deployment")
            name = names[0]
            old = self.profile.services[name].impl
            t0 = time.monotonic()
            self.launcher.stop(name, self.profile.restart.grace_s)
            deadline = time.monotonic() + timeout
            while lease_holders(session, self.profile.robot, role, timeout=0.3):
                if time.monotonic() > deadline:
                    raise TimeoutError(f"{role}/{old} still holds its lease after {timeout:.0f} s")
            self.profile.services[name].impl = impl
            self._start(name)
            while not lease_holders(session, self.profile.robot, role, timeout=0.3):
                if not self.launcher.services[name].running():
                    raise RuntimeError(f"{role}/{impl} exited at start:\n{self.launcher.services[name].tail()}")
                if time.monotonic() > deadline:
                    raise TimeoutError(f"{role}/{impl} did not come up within {timeout:.0f} s")
                time.sleep(0.1)
            return {"role": role, "from": old, "to": impl, "gap_s": round(time.monotonic() - t0, 2)}


def control_key(robot: str) -> str:
    return f"{keys.PREFIX}/{robot}/supervisor"


def supervise(profile: DeployProfile) -> int:
    """Run the supervisor in this process until SIGTERM/SIGINT. Writes <run_dir>/supervisor.pid."""
    sup = Supervisor(profile)
    sup.dir.mkdir(parents=True, exist_ok=True)
    pidfile = sup.dir / "supervisor.pid"
    pidfile.write_text(str(os.getpid()))

    def on_signal(signum: int, _frame: object) -> None:
        sup.stop.set()

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    try:
        sup.start_all()
        _wait_router(profile, sup)
        with zenoh.open(session_config("client", [], [profile.router_endpoint])) as session:
            requests: list[zenoh.Query] = []
            qlock = threading.Lock()

            def on_query(q: zenoh.Query) -> None:
                with qlock:   # hand off: a swap takes seconds and must not block the session
                    requests.append(q)

            qbl = session.declare_queryable(control_key(profile.robot), on_query)
            while not sup.stop.is_set():
                sup.watch_once()
                (sup.dir / "supervisor.json").write_text(json.dumps(sup.status(), indent=2))
                with qlock:
                    pending, requests[:] = list(requests), []
                for q in pending:
                    _answer(sup, session, q)
                sup.stop.wait(0.3)
            qbl.undeclare()
    finally:
        sup.shutdown()
        (sup.dir / "supervisor.json").write_text(json.dumps(sup.status(), indent=2))
        pidfile.unlink(missing_ok=True)
    return 0


def wait_for_port(endpoint: str, timeout: float = 30.0, stop: threading.Event | None = None) -> bool:
    """Until the router accepts TCP: a Zenoh client opened before that fails at once."""
    import socket

    host, port = endpoint.split("/", 1)[1].split("#")[0].rsplit(":", 1)
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and not (stop is not None and stop.is_set()):
        try:
            with socket.create_connection((host.strip("[]"), int(port)), timeout=0.5):
                return True
        except OSError:
            time.sleep(0.1)
    return False


def _wait_router(profile: DeployProfile, sup: Supervisor, timeout: float = 30.0) -> None:
    wait_for_port(profile.router_endpoint, timeout, sup.stop)


def _answer(sup: Supervisor, session: zenoh.Session, q: zenoh.Query) -> None:
    try:
        req = json.loads(q.payload.to_bytes()) if q.payload is not None else {"cmd": "status"}
        if req.get("cmd") == "status":
            reply = sup.status()
        elif req.get("cmd") == "swap":
            reply = sup.swap(session, str(req["role"]), str(req["impl"]))
        else:
            raise ValueError(f"unknown command {req.get('cmd')!r}")
        q.reply(q.key_expr, json.dumps({"ok": True, **reply}))
    except Exception as exc:
        log.warning("control request failed: %s", exc)
        q.reply(q.key_expr, json.dumps({"ok": False, "error": str(exc)}))
