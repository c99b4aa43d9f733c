"""Start EZREAL services as separate OS processes and stop them again.

Each service is `python -m ezreal.cli ...` started with subprocess (never fork after a Zenoh session
exists: a forked child inherits a session that silently delivers nothing). Output goes to one log
file per service. Stopping sends SIGTERM, waits a grace period, then SIGKILLs what is left, so no
process outlives the launcher.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path


def service_env(extra: dict[str, str] | None = None) -> dict[str, str]:
    """Environment for a service process: headless GL, one thread per numeric library, so several
    services share two cores without oversubscription (and a float reduction is summed in the same
    order every run), and a fixed hash seed, so nothing that iterates a set of strings can make two
    runs of a lockstep episode differ."""
    env = dict(os.environ)
    env.setdefault("MUJOCO_GL", "egl")
    env.setdefault("PYTHONHASHSEED", "0")
    for var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS", "LP_NUM_THREADS"):
        env.setdefault(var, "1")
    env.setdefault("PYTHONUNBUFFERED", "1")
    env.update(extra or {})
    return env


@dataclass
class ServiceProcess:
    name: str
    argv: list[str]
    log_path: Path
    proc: subprocess.Popen
    started: float = field(default_factory=time.monotonic)

    def running(self) -> bool:
        return self.proc.poll() is None

    def tail(self, n: int = 20) -> str:
        try:
            return "\n".join(self.log_path.read_text(errors="replace").splitlines()[-n:])
        except OSError:
            return ""


class Launcher:
    """Owns a set of service processes; use as a context manager so they always get stopped."""

    def __init__(self, log_dir: Path, env: dict[str, str] | None = None) -> None:
        self.log_dir = Path(log_dir)
        self.log_dir.mkdir(parents=True, exist_ok=True)
        self.env = service_env(env)
        self.services: dict[str, ServiceProcess] = {}

    def start(self, name: str, ezreal_args: list[str]) -> ServiceProcess:
        if name in self.services and self.services[name].running():
            raise RuntimeError(f"service {name} already running")
        argv = [sys.executable, "-m", "ezreal.cli", *ezreal_args]
        log_path = self.log_dir / f"{name}.log"
        log = open(log_path, "ab")  # noqa: SIM115 - handed to the child, closed when it exits
        proc = subprocess.Popen(argv, stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                env=self.env, start_new_session=True)
        log.close()
        sp = ServiceProcess(name, argv, log_path, proc)
        self.services[name] = sp
        return sp

    def dead(self) -> list[ServiceProcess]:
        return [s for s in self.services.values() if not s.running()]

    def stop(self, name: str, grace_s: float = 5.0) -> int | None:
        sp = self.services.get(name)
        if sp is None:
            return None
        return _terminate([sp], grace_s)[0]

    def stop_all(self, grace_s: float = 5.0) -> None:
        # Reverse start order: the router (started first) goes last, so services close cleanly.
        _terminate(list(reversed(self.services.values())), grace_s)

    def __enter__(self) -> Launcher:
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop_all()


def _terminate(procs: list[ServiceProcess], grace_s: float) -> list[int | None]:
    for sp in procs:
        if sp.running():
            try:
                os.killpg(sp.proc.pid, signal.SIGTERM)
            except ProcessLookupError:
                pass
    deadline = time.monotonic() + grace_s
    codes: list[int | None] = []
    for sp in procs:
        try:
            codes.append(sp.proc.wait(max(0.0, deadline - time.monotonic())))
        except subprocess.TimeoutExpired:
            try:
                os.killpg(sp.proc.pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
            codes.append(sp.proc.wait())
    return codes
