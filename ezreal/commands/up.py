"""`ezreal up / down / swap / supervise`: run the whole stack as supervised processes.

up        start the supervisor in the background (router + services from a deploy profile,
          config/deploy/<profile>.json5), wait until every service is alive, print the status.
down      stop the supervisor: it SIGTERMs every service (SIGKILL after the grace period).
swap      replace the running implementation of a role (e.g. `ezreal swap memory fixed-heading`)
          while the rest keep running; the old one is stopped before the new one starts. An unknown
          implementation is refused before anything stops (exit 2); one that does not report alive
          within --timeout is stopped and the old one started again (exit 1). Returns once done.
supervise run the supervisor in the foreground (what `up` starts).
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

from ezreal.common import UsageError, add_wait_argument
from ezreal.ops.launch import service_env


def register(sub: argparse._SubParsersAction) -> None:
    for name, func, helptext in (("up", _up, "start router + services under a supervisor (background)"),
                                 ("supervise", _supervise, "run the supervisor in the foreground")):
        p = sub.add_parser(name, help=helptext, description=__doc__,
                           formatter_class=argparse.RawDescriptionHelpFormatter)
        p.add_argument("--profile", default="sim",
                       help="deploy profile: config/deploy/<profile>.json5 or a .json5 path (default %(default)s)")
        p.add_argument("--config", default=None, metavar="FILE",
                       help="service configuration file passed to every service (see --config of ezreal run)")
        p.add_argument("--robot", default=None, help="override the profile's robot name")
        p.add_argument("--router-endpoint", default=None, help="override the profile's router endpoint")
        p.add_argument("--run-dir", default=None, help="override the folder for pid file, status and logs")
        p.add_argument("--prompt", default=None, metavar="TEXT",
                       help="simulated profiles: the goal prompt the simulator publishes (default: one of the "
                            "world's own target kind's prompts, so the goal always names what is there)")
        p.add_argument("--target", default=None, metavar="KIND",
                       help="simulated profiles: the world's target kind (water_tower, library, radio_mast, "
                            "statue; default: drawn from the seed)")
        if name == "up":
            p.add_argument("--timeout", type=float, default=120.0,
                           help="seconds to wait for every service to be alive (default %(default)s)")
            p.add_argument("--record", type=Path, default=None, metavar="FILE",
                           help="also record every stream into this MCAP file (an `ezreal record` process, "
                                "started with the router, stopped and finished by `ezreal down`)")
        p.set_defaults(func=func)

    p = sub.add_parser("down", help="stop the supervisor and every service it started")
    p.add_argument("--profile", default="sim", help="deploy profile used with `up` (default %(default)s)")
    p.add_argument("--robot", default=None, help="override the profile's robot name")
    p.add_argument("--run-dir", default=None, help="override the run folder")
    p.add_argument("--timeout", type=float, default=20.0, help="seconds before SIGKILL (default %(default)s)")
    p.set_defaults(func=_down)

    p = sub.add_parser("swap", help="hot-swap the implementation of a role, e.g. memory fixed-heading")
    p.add_argument("role", choices=["perception", "memory", "planner", "base_driver"], help="role to swap")
    p.add_argument("impl", help="implementation to run instead (e.g. fixed-heading, latest, fused, whole-image)")
    p.add_argument("--profile", default="sim", help="deploy profile used with `up` (default %(default)s)")
    p.add_argument("--robot", default=None, help="override the profile's robot name")
    p.add_argument("--router-endpoint", default=None, help="override the profile's router endpoint")
    p.add_argument("--timeout", type=float, default=None, metavar="S",
                   help="seconds the new implementation has to report alive before the old one is restored "
                        "(default: the profile's restart.alive_timeout_s, 30)")
    add_wait_argument(p)
    p.set_defaults(func=_swap)


def _profile(args: argparse.Namespace):
    from ezreal.ops.supervisor import load_profile

    prof = load_profile(args.profile, {"robot": args.robot, "router_endpoint": getattr(args, "router_endpoint", None),
                                       "run_dir": getattr(args, "run_dir", None)})
    if getattr(args, "config", None):
        for entry in prof.services.values():
            entry.args = ["--config", str(Path(args.config).resolve()), *entry.args]
    _choose_goal(prof, getattr(args, "prompt", None), getattr(args, "target", None))
    return prof


def _choose_goal(prof, prompt: str | None, target: str | None) -> None:
    """--prompt / --target reach the simulated driver (the one that publishes the goal). Without
    --prompt the profile's own choice stands ("auto": a prompt of the world's target kind)."""
    if prompt is None and target is None:
        return
    from services.base_driver.sim.targets import TARGET_KINDS
    from shared.config import ConfigError

    if target is not None and target not in TARGET_KINDS:
        raise ConfigError(f"--target {target!r}: not a target kind (known: {', '.join(sorted(TARGET_KINDS))})")
    if prompt is not None and not prompt.strip():
        raise ConfigError("--prompt: an empty prompt names nothing")
    sims = [e for e in prof.services.values() if _arg(e.args, "--driver") == "sim"]
    if not sims:
        raise ConfigError("--prompt/--target: this profile runs no simulated driver (the robot's goal comes "
                          "from an operator: `ezreal topic pub goal ...`)")
    for entry in sims:
        if prompt is not None:
            entry.args = _set_arg(entry.args, "--goal-prompt", prompt)
        if target is not None:
            entry.args = _set_arg(entry.args, "--target", target)


def _arg(args: list[str], flag: str) -> str | None:
    return args[args.index(flag) + 1] if flag in args[:-1] else None


def _set_arg(args: list[str], flag: str, value: str) -> list[str]:
    if flag in args[:-1]:
        i = args.index(flag)
        return [*args[:i + 1], value, *args[i + 2:]]
    return [*args, flag, value]


def _supervisor_pid(prof) -> int | None:
    from ezreal.ops.supervisor import run_dir

    pidfile = run_dir(prof) / "supervisor.pid"
    try:
        pid = int(pidfile.read_text())
        os.kill(pid, 0)
        return pid
    except (OSError, ValueError):
        return None


def _supervise(args: argparse.Namespace) -> int:
    from ezreal.ops.supervisor import supervise
    from shared.log import setup_logging

    setup_logging("ezreal.ops.supervisor")
    return supervise(_profile(args))


def _up(args: argparse.Namespace) -> int:
    from ezreal.commands.status import collect
    from ezreal.ops.supervisor import run_dir
    from shared.testing import session_config

    prof = _profile(args)
    if (pid := _supervisor_pid(prof)) is not None:
        print(f"ezreal up: a supervisor for robot {prof.robot!r} is already running (pid {pid}); "
              f"use `ezreal down` first", file=sys.stderr)
        return 1
    d = run_dir(prof)
    d.mkdir(parents=True, exist_ok=True)
    argv = [sys.executable, "-m", "ezreal.cli", "supervise", "--profile", args.profile, "--robot", prof.robot,
            "--router-endpoint", prof.router_endpoint, "--run-dir", prof.run_dir]
    if args.config:
        argv += ["--config", args.config]
    argv += [a for flag in ("prompt", "target") if getattr(args, flag) for a in (f"--{flag}", getattr(args, flag))]
    with open(d / "supervisor.log", "ab") as logf:
        proc = subprocess.Popen(argv, stdout=logf, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                env=service_env(), start_new_session=True)
    import zenoh

    from ezreal.ops.supervisor import wait_for_port

    want = {e.role for e in prof.services.values() if e.enabled} | ({"router"} if prof.run_router else set())
    deadline = time.monotonic() + args.timeout
    services: list[dict] = []
    if not wait_for_port(prof.router_endpoint, args.timeout):
        print(f"ezreal up: router at {prof.router_endpoint} not reachable; see {d / 'supervisor.log'}",
              file=sys.stderr)
        return 1
    if args.record is not None:
        _start_recorder(prof, d, args.record)
    with zenoh.open(session_config("client", [], [prof.router_endpoint])) as session:
        while time.monotonic() < deadline:
            if proc.poll() is not None:
                print(f"ezreal up: supervisor exited with {proc.returncode}; see {d / 'supervisor.log'}",
                      file=sys.stderr)
                return 1
            services = collect(session, prof.robot, 1.0)
            if want <= {s["role"] for s in services}:
                break
            time.sleep(0.5)
    missing = want - {s["role"] for s in services}
    print(f"supervisor pid {proc.pid}; logs in {d / 'logs'}")
    for s in services:
        h = s.get("health") or {}
        print(f"  {s['role']:<12} {s['impl']:<14} pid {h.get('pid', '?')}")
    if missing:
        print(f"ezreal up: not alive after {args.timeout:.0f} s: {', '.join(sorted(missing))}", file=sys.stderr)
        return 1
    return 0


def _start_recorder(prof, d: Path, out: Path) -> None:
    """`ezreal record` beside the supervisor (its own session and process group), before the
    services start, so the recording begins with their first message; its pid goes to the run
    folder for `down`."""
    argv = [sys.executable, "-m", "ezreal.cli", "record", "--robot", prof.robot, "--profile", "test",
            "--connect", prof.router_endpoint, "--out", str(out.resolve()), "--wait", "30"]
    with open(d / "recorder.log", "ab") as logf:
        proc = subprocess.Popen(argv, stdout=logf, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                env=service_env(), start_new_session=True)
    (d / "recorder.pid").write_text(str(proc.pid))
    deadline = time.monotonic() + 30.0
    while not (out.exists() and out.stat().st_size > 0) and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.1)
    print(f"recording to {out} (pid {proc.pid}; log {d / 'recorder.log'})")


def _stop_recorder(d: Path, timeout: float) -> None:
    """SIGTERM the recorder `up --record` started and wait for it: it writes the file's summary."""
    pidfile = d / "recorder.pid"
    try:
        pid = int(pidfile.read_text())
    except (OSError, ValueError):
        return
    try:
        os.kill(pid, signal.SIGTERM)
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            os.kill(pid, 0)
            time.sleep(0.1)
        os.killpg(pid, signal.SIGKILL)
    except OSError:  # gone: finished its file and exited
        pass
    pidfile.unlink(missing_ok=True)


def _down(args: argparse.Namespace) -> int:
    from ezreal.ops.supervisor import run_dir

    prof = _profile(args)
    _stop_recorder(run_dir(prof), args.timeout)
    pid = _supervisor_pid(prof)
    if pid is None:
        print(f"ezreal down: no supervisor running for robot {prof.robot!r}")
        return 0
    os.kill(pid, signal.SIGTERM)
    deadline = time.monotonic() + args.timeout
    while time.monotonic() < deadline:
        try:
            os.kill(pid, 0)
        except OSError:
            break
        time.sleep(0.1)
    else:
        os.killpg(pid, signal.SIGKILL)
    # Belt and braces: anything the status file still lists as ours and alive gets SIGKILL.
    status_file = run_dir(prof) / "supervisor.json"
    leftovers = []
    if status_file.exists():
        for name, s in json.loads(status_file.read_text()).get("services", {}).items():
            if not isinstance(s.get("pid"), int):
                continue  # never started
            try:
                os.kill(s["pid"], 0)
                os.killpg(s["pid"], signal.SIGKILL)
                leftovers.append(name)
            except OSError:
                pass
    print("stopped" + (f" (killed leftovers: {', '.join(leftovers)})" if leftovers else ""))
    return 0


def _swap(args: argparse.Namespace) -> int:
    """Ask the supervisor; it validates again (with the profile's arguments) before it stops
    anything. Exit 0 swapped, 1 rolled back or no supervisor, 2 refused."""
    import zenoh

    from ezreal.ops.supervisor import SwapRejected, check_impl, control_key
    from shared.bus import open_session
    from shared.testing import session_config

    try:
        check_impl(args.role, args.impl)
    except SwapRejected as exc:
        raise UsageError(str(exc)) from None
    prof = _profile(args)
    alive_s = args.timeout or prof.restart.alive_timeout_s
    # stop the old (grace), start the new (alive_s); on failure the same again for the old one
    budget = 2 * (alive_s + prof.restart.grace_s) + 15.0
    request = json.dumps({"cmd": "swap", "role": args.role, "impl": args.impl, "timeout": alive_s})
    reply = None
    with open_session(session_config("client", [], [prof.router_endpoint]), args.wait) as session:
        for r in session.get(control_key(prof.robot), payload=request, timeout=budget,
                             consolidation=zenoh.ConsolidationMode.NONE):
            if r.ok is not None:
                reply = json.loads(r.ok.payload.to_bytes())
                break
    if reply is None:
        print(f"ezreal swap: no supervisor answered for robot {prof.robot!r} (is `ezreal up` running?)",
              file=sys.stderr)
        return 1
    if not reply.get("ok"):
        print(f"ezreal swap: {reply.get('error')}", file=sys.stderr)
        return 2 if reply.get("rejected") else 1
    print(f"swapped {reply['role']}: {reply['from']} -> {reply['to']} (gap {reply['gap_s']} s)")
    return 0
