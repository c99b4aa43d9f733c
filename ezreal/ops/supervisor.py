"""Process supervisor behind `ezreal up / down / swap`.

A deploy profile (config/deploy/<profile>.json5) lists the router and the services with their
arguments; reading it checks `robot` (one key chunk: a wildcard would address every robot's
supervisor) and `router_endpoint` (PROTOCOL/HOST:PORT), and check_services parses every enabled
service's command line and loads its configuration, so `ezreal up` names a service that could not
start before starting anything. The supervisor starts each as its own OS process (router first), restarts a process
that dies with exponential backoff (reset once it has run long enough), keeps per-service logs,
and answers control queries on ezreal/<robot>/supervisor (status, swap). SIGTERM stops every child:
SIGTERM first, SIGKILL after the grace period, the router last.

Each service has a state, in status replies and supervisor.json (what `ezreal status` shows for a
role that is not alive): running, restarting (died once, restart pending), crash-looping (died twice
or more in a row before running healthy_after_s, and not yet running that long since), swapping, or
stopped (disabled, or not started).

A swap checks the new implementation before it stops anything (a name the role's parser accepts,
the profile's arguments and configuration with it: SwapRejected, nothing touched), then stops the
old one, starts the new one and waits until it reports alive (its liveliness token) within the
timeout (restart.alive_timeout_s unless the request says otherwise). If it exits or stays silent,
it is stopped and the previous implementation started again (SwapFailed, "rolled back"). Swaps run
beside the control loop, which keeps restarting the other services and answering status.
"""

from __future__ import annotations

import argparse
import functools
import json
import logging
import os
import re
import signal
import threading
import time
from pathlib import Path

import zenoh
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator

from ezreal.ops.launch import Launcher
from shared import keys
from shared.config import CONFIG_DIR, ConfigError, load_config, load_json5
from shared.runner import lease_holders
from shared.testing import session_config

DEPLOY_DIR = CONFIG_DIR / "deploy"
log = logging.getLogger("ezreal.ops.supervisor")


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
    alive_timeout_s: float = Field(30.0, gt=0)   # a swapped-in implementation must report alive by then


def robot_name(name: str) -> str:
    """`name` if it is one key chunk, else ValueError. The robot name goes into every key the stack
    uses and into the control key `swap` queries: `*` reached every robot's supervisor on the router
    (`ezreal swap memory fixed-heading --robot '*'` swapped them all), `a/b` another namespace."""
    return keys.chunk("robot", name)


# PROTOCOL/HOST:PORT, then Zenoh's optional ?metadata and #configuration; an IPv6 host in brackets.
_ENDPOINT = re.compile(r"(?P<proto>tcp|tls|quic|udp)/(?P<host>\[[0-9A-Za-z:.%]+\]|[^/\[\]:?#\s]+):(?P<port>[0-9]+)"
                       r"(?:[?#].*)?", re.S)


def parse_endpoint(endpoint: str) -> tuple[str, str, int]:
    """(protocol, host, port) of a router endpoint such as tcp/127.0.0.1:7447 or tls/[::1]:7448,
    else ValueError. Checked when the profile is read: `127.0.0.1:7447` (no protocol) used to pass
    and crash wait_for_port with an IndexError after the supervisor had been spawned."""
    m = _ENDPOINT.fullmatch(endpoint) if isinstance(endpoint, str) else None
    if m is None:
        raise ValueError(f"{endpoint!r} is not PROTOCOL/HOST:PORT with protocol tcp, tls, quic or udp "
                         f"(e.g. tcp/127.0.0.1:7447)")
    port = int(m["port"])
    if not 0 < port < 65536:
        raise ValueError(f"{endpoint!r}: port {port} is not in 1-65535")
    return m["proto"], m["host"].strip("[]"), port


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

    @field_validator("robot")
    @classmethod
    def _robot_is_a_key_chunk(cls, v: str) -> str:
        return robot_name(v)

    @field_validator("router_endpoint")
    @classmethod
    def _endpoint_has_protocol_host_and_port(cls, v: str) -> str:
        parse_endpoint(v)
        return v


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
    except ValidationError as exc:  # one line per field, named as in the profile: robot, router_endpoint
        problems = "; ".join(f"{'.'.join(str(p) for p in e['loc']) or 'profile'}: {e['msg']}" for e in exc.errors())
        raise ConfigError(f"deploy profile {path}: {problems}") from None


def run_dir(profile: DeployProfile) -> Path:
    return Path(profile.run_dir) / profile.robot


def service_argv(profile: DeployProfile, name: str, entry: ServiceEntry) -> list[str]:
    argv = ["run", entry.role, "--robot", profile.robot, "--profile", profile.zenoh_profile,
            "--connect", profile.router_endpoint, "--clock", profile.clock, *entry.args]
    if entry.impl:
        argv += ["--impl", entry.impl]
    return argv


def check_argv(argv: list[str], configs: dict | None = None) -> None:
    """Parse a service's command line as `ezreal` will and load its configuration: the UsageError or
    ConfigError it would exit with at start, here, before any process runs. `configs` caches the
    loaded configurations by (file, overrides) across the services of one profile."""
    args = _cli_parser().parse_args(argv)
    key = (getattr(args, "config", None), tuple(getattr(args, "overrides", None) or ()))
    if configs is None or key not in configs:
        cfg = load_config(key[0], key[1])
        if configs is not None:
            configs[key] = cfg


def check_services(profile: DeployProfile) -> None:
    """ConfigError naming `services.<name>` for every enabled service whose role, arguments or
    configuration would make it exit at start. Without it a missing --config or a misspelt role
    crash-looped every service and `ezreal up` only said "not alive after 120 s". Disabled services
    are not started, so not checked."""
    from ezreal.common import UsageError

    configs: dict = {}
    problems: dict[str, list[str]] = {}  # message -> the services it applies to (a bad --config: all)
    for name, entry in profile.services.items():
        if not entry.enabled:
            continue
        try:
            check_argv(service_argv(profile, name, entry), configs)
        except (UsageError, ConfigError) as exc:
            problems.setdefault(str(exc), []).append(f"services.{name}")
    if problems:
        raise ConfigError("; ".join(f"{', '.join(names)}: {msg}" for msg, names in problems.items()))


class SwapRejected(ValueError):
    """A swap refused before anything was stopped: unknown implementation, arguments that do not
    parse, a configuration that does not load, another swap in progress."""


class SwapFailed(RuntimeError):
    """The new implementation did not report alive in time; the previous one was started again."""


# Roles whose parser takes no --impl: their one implementation (the name in their alive token).
ONLY_IMPL = {"planner": "default"}
# Roles whose variant is a start-time choice, not an --impl: what `swap` says instead of offering a
# "default" that does not exist (found in review: `swap base_driver sim` answered "known: default").
FIXED_AT_START = {
    "base_driver": "its driver (--driver sim or scout) is chosen when it starts, and swapping it live would "
                   "leave the motors without a driver; restart it with `ezreal down` / `ezreal up`",
}


@functools.lru_cache(maxsize=1)
def _cli_parser():
    from ezreal.cli import build_parser

    return build_parser()


def known_impls(role: str) -> list[str] | None:
    """The implementations `ezreal run ROLE --impl` accepts; None if its parser takes no --impl."""
    run = _subparser(_cli_parser(), "run")
    role_parser = _subparser(run, role) if run is not None else None
    if role_parser is None:
        raise SwapRejected(f"no role {role!r} in this build")
    for action in role_parser._actions:
        if "--impl" in action.option_strings:
            return sorted(action.choices) if action.choices else None
    return None


def _subparser(parser, name: str):
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            return action.choices.get(name)
    return None


def check_impl(role: str, impl: str) -> None:
    """SwapRejected unless `impl` is an implementation of `role` this build can run."""
    known = known_impls(role)
    if known is None and role in FIXED_AT_START:
        raise SwapRejected(f"{role} cannot be swapped: {FIXED_AT_START[role]}")
    if known is None:
        only = ONLY_IMPL.get(role, "default")
        if impl == only:
            raise SwapRejected(f"{role} has no implementation but {only!r}: nothing to swap to")
        raise SwapRejected(f"unknown implementation {impl!r} for {role} (known: {only})")
    if impl not in known:
        raise SwapRejected(f"unknown implementation {impl!r} for {role} (known: {', '.join(known)})")


class Supervisor:
    def __init__(self, profile: DeployProfile) -> None:
        self.profile = profile
        self.dir = run_dir(profile)
        self.launcher = Launcher(self.dir / "logs")
        self.stop = threading.Event()
        self.restarts: dict[str, int] = {}
        self._next_start: dict[str, float] = {}
        self._backoff: dict[str, float] = {}
        self._failures: dict[str, int] = {}  # exits in a row that came before healthy_after_s
        self._last_exit: dict[str, int | None] = {}
        self._swapping: str | None = None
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
        """Restart what died, with backoff; the router too (services reconnect on their own). A
        service being swapped is the swap's to start and stop."""
        now = time.monotonic()
        with self._lock:
            for sp in list(self.launcher.services.values()):
                name = sp.name
                if sp.running() or name == self._swapping:
                    continue
                if name != "router" and not self.profile.services[name].enabled:
                    continue
                if name not in self._next_start:
                    ran = now - sp.started
                    base = self.profile.restart.backoff_initial_s
                    prev = self._backoff.get(name, 0.0)
                    healthy = ran >= self.profile.restart.healthy_after_s
                    delay = base if healthy or prev == 0 else min(prev * 2, self.profile.restart.backoff_max_s)
                    self._failures[name] = 1 if healthy else self._failures.get(name, 0) + 1
                    self._last_exit[name] = sp.proc.returncode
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

    def state(self, name: str) -> str:
        """running, restarting, crash-looping, swapping or stopped (see the module docstring). A
        process restarted after two or more quick deaths stays crash-looping until it has run
        healthy_after_s: a service that dies in its start-up is a live process half the time."""
        sp = self.launcher.services.get(name)
        if name == self._swapping:
            return "swapping"
        looping = self._failures.get(name, 0) >= 2
        if sp is not None and sp.running():
            proven = time.monotonic() - sp.started >= self.profile.restart.healthy_after_s
            return "crash-looping" if looping and not proven else "running"
        if name in self._next_start:
            return "crash-looping" if looping else "restarting"
        return "stopped"

    def status(self) -> dict:
        with self._lock:
            now = time.monotonic()
            services = {}
            names = [*self.launcher.services, *(n for n in self.profile.services if n not in self.launcher.services)]
            for name in names:
                sp = self.launcher.services.get(name)
                entry = self.profile.services.get(name)
                services[name] = {
                    "role": "router" if name == "router" else entry.role if entry else None,
                    "impl": entry.impl if entry else None,
                    "state": self.state(name),
                    "pid": sp.proc.pid if sp else None,
                    "running": bool(sp and sp.running()),
                    "restarts": self.restarts.get(name, 0),
                    "last_exit": self._last_exit.get(name),
                    "next_start_in_s": (round(max(0.0, self._next_start[name] - now), 1)
                                        if name in self._next_start else None),
                    "log": str(sp.log_path) if sp else None,
                }
            return {"robot": self.profile.robot, "pid": os.getpid(), "services": services}

    def _service_of(self, role: str) -> str:
        names = [n for n, e in self.profile.services.items() if e.role == role]
        if not names:
            raise SwapRejected(f"no service with role {role!r} in this deployment")
        return names[0]

    def check_swap(self, role: str, impl: str) -> str:
        """The service to swap, once `impl` passed every check that needs no process; SwapRejected
        otherwise. Nothing is stopped before this returns."""
        name = self._service_of(role)
        check_impl(role, impl)
        entry = self.profile.services[name]
        if entry.impl == impl and self.state(name) == "running":
            raise SwapRejected(f"{role} already runs {impl!r}")
        argv = service_argv(self.profile, name, entry.model_copy(update={"impl": impl}))
        from ezreal.common import UsageError

        try:
            check_argv(argv)
        except (UsageError, ConfigError) as exc:
            raise SwapRejected(f"{role} {impl}: {exc}") from None
        return name

    def swap(self, session: zenoh.Session, role: str, impl: str, timeout: float | None = None) -> dict:
        """Stop the role's current implementation, then start `impl`: never two at once. Rolls back
        (SwapFailed) if `impl` does not report alive within `timeout`."""
        timeout = timeout or self.profile.restart.alive_timeout_s
        name = self.check_swap(role, impl)
        with self._lock:
            if self._swapping is not None:
                raise SwapRejected(f"a swap of {self._swapping} is in progress")
            self._swapping = name
        try:
            entry = self.profile.services[name]
            old = entry.impl
            t0 = time.monotonic()
            self._replace(session, name, role, impl, timeout)
            ok, why = self._wait_alive(session, name, role, impl, timeout)
            if ok:
                log.info("swapped %s: %s -> %s in %.1f s", role, old, impl, time.monotonic() - t0)
                return {"role": role, "from": old, "to": impl, "gap_s": round(time.monotonic() - t0, 2)}
            log.warning("swap %s -> %s failed (%s); rolling back to %s", role, impl, why, old)
            # the old implementation ran a moment ago: it gets the profile's full time to come back
            back_s = max(timeout, self.profile.restart.alive_timeout_s)
            self._replace(session, name, role, old, back_s)
            back, why_back = self._wait_alive(session, name, role, old, back_s)
            tail = "" if back else f", which is not alive either ({why_back}); the supervisor keeps restarting it"
            raise SwapFailed(f"{role}/{impl} {why}; rolled back to {role}/{old or ONLY_IMPL.get(role, '?')}{tail}")
        finally:
            with self._lock:
                self._swapping = None
                self._next_start.pop(name, None)

    def _replace(self, session: zenoh.Session, name: str, role: str, impl: str | None, timeout: float) -> None:
        """Stop `name`, wait until its lease is free, start it again as `impl`."""
        self.launcher.stop(name, self.profile.restart.grace_s)
        deadline = time.monotonic() + timeout
        while lease_holders(session, self.profile.robot, role, timeout=0.3):
            if time.monotonic() > deadline:
                raise SwapFailed(f"{role} still holds its lease {timeout:.0f} s after its process was stopped")
        with self._lock:
            self.profile.services[name].impl = impl
            self._failures.pop(name, None)
            self._backoff.pop(name, None)
            self._start(name)

    def _wait_alive(self, session: zenoh.Session, name: str, role: str, impl: str | None, timeout: float
                    ) -> tuple[bool, str]:
        """(True, "") once `role/impl` has its liveliness token; (False, why) if the process exits
        or `timeout` passes first."""
        key = keys.alive(self.profile.robot, role, impl) if impl else keys.alive_pattern(self.profile.robot, role)
        deadline = time.monotonic() + timeout
        while True:
            sp = self.launcher.services[name]
            if any(r.ok is not None for r in session.liveliness().get(key, timeout=0.3)):
                return True, ""
            if not sp.running():
                last = sp.tail(1).strip()
                return False, f"exited with code {sp.proc.returncode} at start" + (f" ({last[:300]})" if last else "")
            if time.monotonic() > deadline:
                return False, f"did not report alive within {timeout:g} s"
            time.sleep(0.1)


def control_key(robot: str) -> str:
    """The supervisor's queryable; ValueError for a robot name that is no key chunk (a wildcard
    would address every robot's supervisor)."""
    return f"{keys.PREFIX}/{robot_name(robot)}/supervisor"


def write_status(path: Path, status: dict) -> None:
    """supervisor.json, replaced whole (a temp file, then os.replace): `ezreal up`'s stop and the
    tests read it while the loop rewrites it every 0.3 s, and a plain rewrite truncates it first, so
    a reader could meet an empty or half-written document. One writer, so one temp name."""
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(status, indent=2))
    os.replace(tmp, path)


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
                write_status(sup.dir / "supervisor.json", sup.status())
                with qlock:
                    pending, requests[:] = list(requests), []
                while pending:
                    _dispatch(sup, session, pending.pop(0))
                sup.stop.wait(0.3)
            qbl.undeclare()
    finally:
        sup.shutdown()
        write_status(sup.dir / "supervisor.json", sup.status())
        pidfile.unlink(missing_ok=True)
    return 0


def wait_for_port(endpoint: str, timeout: float = 30.0, stop: threading.Event | None = None) -> bool:
    """Until the router accepts TCP: a Zenoh client opened before that fails at once."""
    import socket

    _, host, port = parse_endpoint(endpoint)
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and not (stop is not None and stop.is_set()):
        try:
            with socket.create_connection((host, port), timeout=0.5):
                return True
        except OSError:
            time.sleep(0.1)
    return False


def _wait_router(profile: DeployProfile, sup: Supervisor, timeout: float = 30.0) -> None:
    wait_for_port(profile.router_endpoint, timeout, sup.stop)


def _dispatch(sup: Supervisor, session: zenoh.Session, q: zenoh.Query) -> None:
    """Status at once; a swap (seconds) in its own thread, so the loop keeps watching the rest."""
    try:
        req = json.loads(q.payload.to_bytes()) if q.payload is not None else {"cmd": "status"}
    except ValueError:
        req = {"cmd": None}
    if isinstance(req, dict) and req.get("cmd") == "swap":
        threading.Thread(target=_answer, args=(sup, session, q, req), name="swap", daemon=True).start()
    else:
        _answer(sup, session, q, req)


def _answer(sup: Supervisor, session: zenoh.Session, q: zenoh.Query, req: object) -> None:
    try:
        if not isinstance(req, dict):
            raise SwapRejected("a control request is a JSON object")
        if req.get("cmd") == "status":
            reply = sup.status()
        elif req.get("cmd") == "swap":
            timeout = req.get("timeout")
            reply = sup.swap(session, str(req.get("role")), str(req.get("impl")),
                             float(timeout) if isinstance(timeout, (int, float)) and timeout > 0 else None)
        else:
            raise SwapRejected(f"unknown command {req.get('cmd')!r}")
        q.reply(q.key_expr, json.dumps({"ok": True, **reply}))
    except Exception as exc:
        log.warning("control request failed: %s", exc)
        q.reply(q.key_expr, json.dumps({"ok": False, "error": str(exc), "rejected": isinstance(exc, SwapRejected),
                                        "rolled_back": isinstance(exc, SwapFailed)}))
    finally:
        q.drop()  # the querier's get() ends now, not at its timeout
