"""`ezreal up / down / swap / supervise`: run the whole stack as supervised processes.

up        start the supervisor in the background (router + services from a deploy profile,
          config/deploy/<profile>.json5), wait until every service is alive, print the status.
          Every enabled service's role, arguments and configuration (--config) are checked first:
          one that could not start fails `up` at once, naming services.<name>.
down      stop the supervisor: it SIGTERMs every service (SIGKILL after the grace period). A pid
          file whose process is not this robot's `ezreal supervise` / `ezreal record` (a stale
          file, e.g. after a power cut) is removed, and nothing is signalled.
swap      replace the running implementation of a role (e.g. `ezreal swap memory fixed-heading`)
          while the rest keep running; the old one is stopped before the new one starts. An unknown
          implementation is refused before anything stops (exit 2); one that does not report alive
          within --timeout is stopped and the old one started again (exit 1). Returns once done.
supervise run the supervisor in the foreground (what `up` starts).
"""

from __future__ import annotations

import argparse
import json
import signal
import subprocess
import sys
import time
from pathlib import Path

from ezreal.argtypes import seconds
from ezreal.common import UsageError, add_wait_argument, key_chunk
from ezreal.ops.launch import service_env
from ezreal.ops.processes import kill_leftovers, our_pid, send, wait_gone


def _endpoint(value: str) -> str:
    """argparse type of --router-endpoint: PROTOCOL/HOST:PORT (the deploy profile checks the same),
    so `127.0.0.1:7447` fails here instead of crashing after the supervisor was spawned."""
    from ezreal.ops.supervisor import parse_endpoint

    try:
        parse_endpoint(value)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None
    return value


ROBOT_HELP = "override the profile's robot name (letters, digits, '_' or '-')"


def register(sub: argparse._SubParsersAction) -> None:
    for name, func, helptext in (("up", _up, "start router + services under a supervisor (background)"),
                                 ("supervise", _supervise, "run the supervisor in the foreground")):
        p = sub.add_parser(name, help=helptext, description=__doc__,
                           formatter_class=argparse.RawDescriptionHelpFormatter)
        p.add_argument("--profile", default="sim",
                       help="deploy profile: config/deploy/<profile>.json5 or a .json5 path (default %(default)s)")
        p.add_argument("--config", default=None, metavar="FILE",
                       help="service configuration file passed to every service (see --config of ezreal run)")
        p.add_argument("--robot", default=None, type=key_chunk, help=ROBOT_HELP)
        p.add_argument("--router-endpoint", default=None, type=_endpoint, metavar="PROTO/HOST:PORT",
                       help="override the profile's router endpoint, e.g. tcp/127.0.0.1:7447")
        p.add_argument("--run-dir", default=None, help="override the folder for pid file, status and logs")
        p.add_argument("--prompt", default=None, metavar="TEXT",
                       help="simulated profiles: the goal prompt the simulator publishes (default: one of the "
                            "world's own target kind's prompts, so the goal always names what is there)")
        p.add_argument("--target", default=None, metavar="KIND",
                       help="simulated profiles: the world's target kind (water_tower, library, radio_mast, "
                            "statue; default: drawn from the seed)")
        if name == "up":
            p.add_argument("--timeout", type=seconds, default=120.0,
                           help="seconds to wait for every service to be alive (default %(default)s)")
            p.add_argument("--record", type=Path, default=None, metavar="FILE",
                           help="also record every stream into this MCAP file (an `ezreal record` process, "
                                "started with the router, stopped and finished by `ezreal down`; `up` "
                                "fails if it does not start recording)")
        else:  # `up` has run check_services before it starts the supervisor: once is enough
            p.add_argument("--checked", action="store_true", help=argparse.SUPPRESS)
        p.set_defaults(func=func)

    p = sub.add_parser("down", help="stop the supervisor and every service it started")
    p.add_argument("--profile", default="sim", help="deploy profile used with `up` (default %(default)s)")
    p.add_argument("--robot", default=None, type=key_chunk, help=ROBOT_HELP)
    p.add_argument("--run-dir", default=None, help="override the run folder")
    p.add_argument("--timeout", type=seconds, default=20.0, help="seconds before SIGKILL (default %(default)s)")
    p.set_defaults(func=_down)

    p = sub.add_parser("swap", help="hot-swap the implementation of a role, e.g. memory fixed-heading")
    p.add_argument("role", choices=["perception", "memory", "planner", "base_driver"], help="role to swap")
    p.add_argument("impl", help="implementation to run instead (e.g. fixed-heading, latest, fused, whole-image)")
    p.add_argument("--profile", default="sim", help="deploy profile used with `up` (default %(default)s)")
    p.add_argument("--robot", default=None, type=key_chunk, help=ROBOT_HELP)
    p.add_argument("--router-endpoint", default=None, type=_endpoint, metavar="PROTO/HOST:PORT",
                   help="override the profile's router endpoint")
    p.add_argument("--timeout", type=seconds, default=None, metavar="S",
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


def _supervisor_pid(prof, who: str = "ezreal up") -> int | None:
    from ezreal.ops.supervisor import run_dir

    return our_pid(run_dir(prof) / "supervisor.pid", {"supervise"}, prof, "supervisor", who)


def _supervise(args: argparse.Namespace) -> int:
    from ezreal.ops.supervisor import check_services, supervise
    from shared.log import setup_logging

    prof = _profile(args)
    if not args.checked:
        check_services(prof)  # a service that cannot start is named now, not crash-looped
    setup_logging("ezreal.ops.supervisor")
    return supervise(prof)


def _up(args: argparse.Namespace) -> int:
    from ezreal.commands.status import collect
    from ezreal.ops.supervisor import check_services, run_dir
    from shared.testing import session_config

    prof = _profile(args)
    if args.record is not None and args.record.is_dir():
        raise UsageError(f"--record {args.record}: is a folder, give a file name")
    check_services(prof)  # a missing --config or a misspelt role: named now, before anything starts
    if (pid := _supervisor_pid(prof)) is not None:
        print(f"ezreal up: a supervisor for robot {prof.robot!r} is already running (pid {pid}); "
              f"use `ezreal down` first", file=sys.stderr)
        return 1
    d = run_dir(prof)
    d.mkdir(parents=True, exist_ok=True)
    argv = [sys.executable, "-m", "ezreal.cli", "supervise", "--profile", args.profile, "--robot", prof.robot,
            "--router-endpoint", prof.router_endpoint, "--run-dir", prof.run_dir, "--checked"]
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
    if args.record is not None and not _start_recorder(prof, d, args.record):
        print(f"ezreal up: not recording; the supervisor (pid {proc.pid}) runs on without it: "
              f"`ezreal down` stops it", file=sys.stderr)
        return 1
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


def _file_state(path: Path) -> tuple[int, int, int] | None:
    """(inode, mtime, size) of `path`: a change since the recorder started means it began the file."""
    try:
        st = path.stat()
    except OSError:
        return None
    return st.st_ino, st.st_mtime_ns, st.st_size


def _start_recorder(prof, d: Path, out: Path, timeout: float = 40.0) -> bool:
    """`ezreal record` beside the supervisor (its own session and process group), before the
    services start, so the recording begins with their first message; its pid goes to the run
    folder for `down`. True once it records: its log says "recording ... to <out>" (printed once
    the file is begun and the subscriber declared), or the file changed since it started. An
    existing file is no sign (an old recording satisfied the old check at once). False, with the
    log's tail on stderr, if it exits or stays silent for `timeout` s (it waits up to 30 s for the
    router itself); then it is stopped."""
    out = out.resolve()
    log_path = d / "recorder.log"
    argv = [sys.executable, "-m", "ezreal.cli", "record", "--robot", prof.robot, "--profile", "test",
            "--connect", prof.router_endpoint, "--out", str(out), "--wait", "30"]
    before = _file_state(out)
    with open(log_path, "ab") as logf:
        offset = logf.tell()
        proc = subprocess.Popen(argv, stdout=logf, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                env=service_env(), start_new_session=True)
    (d / "recorder.pid").write_text(str(proc.pid))

    def said() -> str:
        try:
            with open(log_path, "rb") as f:
                f.seek(offset)
                return f.read().decode(errors="replace")
        except OSError:
            return ""

    def recording() -> bool:
        return any(line.startswith("recording ") and line.endswith(f" to {out}") for line in said().splitlines())

    def begun() -> bool:
        now = _file_state(out)
        return now is not None and now != before and now[2] > 0

    deadline = time.monotonic() + timeout
    ready = False
    while not ready and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.1)
        ready = recording() or begun()
    if ready and not recording():
        time.sleep(0.3)  # the file is begun; its subscriber is declared right after
    if proc.poll() is None and not ready:
        send(proc.pid, signal.SIGKILL, group=True)
        proc.wait()
        why = f"did not start recording within {timeout:.0f} s"
    else:
        why = f"exited with code {proc.returncode}"
    if proc.poll() is not None:
        tail = "\n".join("  " + line for line in said().splitlines()[-10:]) or "  (empty)"
        print(f"ezreal up: the recorder {why}; {log_path}:\n{tail}", file=sys.stderr)
        (d / "recorder.pid").unlink(missing_ok=True)
        return False
    print(f"recording to {out} (pid {proc.pid}; log {log_path})")
    return True


def _stop_recorder(prof, d: Path, timeout: float) -> None:
    """SIGTERM the recorder `up --record` started and wait for it: it writes the file's summary.
    Only if recorder.pid still names our recorder (a stale file is removed, _our_pid)."""
    pidfile = d / "recorder.pid"
    pid = our_pid(pidfile, {"record"}, prof, "recorder", "ezreal down")
    if pid is None:
        return
    send(pid, signal.SIGTERM)
    if not wait_gone(pid, timeout):
        send(pid, signal.SIGKILL, group=True)
    pidfile.unlink(missing_ok=True)


def _down(args: argparse.Namespace) -> int:
    from ezreal.ops.supervisor import run_dir

    prof = _profile(args)
    _stop_recorder(prof, run_dir(prof), args.timeout)
    pid = _supervisor_pid(prof, "ezreal down")
    if pid is None:
        leftovers = kill_leftovers(prof)  # the supervisor died (SIGKILL, OOM) and left its services
        print(f"ezreal down: no supervisor running for robot {prof.robot!r}"
              + (f" (killed leftovers: {', '.join(leftovers)})" if leftovers else ""))
        return 0
    send(pid, signal.SIGTERM)
    if not wait_gone(pid, args.timeout):
        send(pid, signal.SIGKILL, group=True)
    leftovers = kill_leftovers(prof)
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
