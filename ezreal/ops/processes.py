"""Is the process behind a pid file still ours? `ezreal down` and `up` ask before they signal.

A pid file outlives a power cut, an OOM kill or a SIGKILL, and by the next boot its pid may belong
to anything: `down` SIGKILLed such a stranger's process group and `up` refused to start "already
running" (found in review). So a pid counts only while /proc says it runs `ezreal <command>` for
this robot (and this run folder or router, where its command line names one); otherwise the file
is stale, removed and said so. Linux only (/proc), like the supervisor itself.
"""

from __future__ import annotations

import json
import os
import signal
import sys
import time
from pathlib import Path


def cmdline(pid: int) -> list[str] | None:
    """The command line of `pid`, None if there is no such process (or it is a zombie)."""
    try:
        raw = Path(f"/proc/{pid}/cmdline").read_bytes()
    except OSError:
        return None
    return raw.rstrip(b"\0").decode(errors="replace").split("\0") if raw else None


def option(argv: list[str], flag: str) -> str | None:
    """The value of `flag` (`--flag V` or `--flag=V`) in a command line read from /proc."""
    for i, a in enumerate(argv):
        if a == flag and i + 1 < len(argv):
            return argv[i + 1]
        if a.startswith(flag + "="):
            return a[len(flag) + 1:]
    return None


def not_ours(pid: int, commands: set[str], prof) -> str | None:
    """None if `pid` runs `ezreal <one of commands>` for this profile's robot (and run folder, where
    its command line names one); otherwise why not. A pid file outlives a power cut and its pid may
    by then belong to anything: `down` SIGKILLed such a stranger's process group, `up` refused to
    start. What `up` and the supervisor start always name the robot; a foreground `ezreal
    supervise --profile P` may not, and then the command is enough."""
    argv = cmdline(pid)
    if argv is None:
        return "no such process"
    cli = next((i for i, a in enumerate(argv)
                if (a == "ezreal.cli" and i > 0 and argv[i - 1] == "-m") or Path(a).name == "ezreal"), None)
    if cli is None:
        return f"not an ezreal process: {' '.join(argv)[:120]}"
    rest = argv[cli + 1:]
    command = next((a for a in rest if not a.startswith("-")), None)
    if command not in commands:
        return f"not `ezreal {'/'.join(sorted(commands))}`: {' '.join(argv)[:120]}"
    robot = option(rest, "--robot")
    if robot is not None and robot != prof.robot:
        return f"runs for robot {robot!r}"
    # a service or router of the same robot on another router (another run folder's stack)
    endpoint = option(rest, "--listen" if command == "router" else "--connect")
    if command in ("run", "router") and endpoint is not None and endpoint != prof.router_endpoint:
        return f"uses the router at {endpoint}"
    named = option(rest, "--run-dir")
    if named is not None and "supervise" in commands:
        try:
            where = Path(os.readlink(f"/proc/{pid}/cwd"))
        except OSError:
            where = Path.cwd()
        if (where / named).resolve() != Path(prof.run_dir).resolve():
            return f"runs with --run-dir {named}"
    return None


def running(pid: int) -> bool:
    """True while `pid` exists and is no zombie (a zombie still answers kill(pid, 0))."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[-1].split()[0] != "Z"
    except (OSError, IndexError):
        return False


def send(pid: int, sig: int, group: bool = False) -> None:
    """`sig` to `pid`, or to its process group when `group` and it leads one (what `up` and the
    launcher start do): never to a group `pid` merely belongs to."""
    try:
        if group and os.getpgid(pid) == pid:
            os.killpg(pid, sig)
        else:
            os.kill(pid, sig)
    except ProcessLookupError:
        pass


def wait_gone(pid: int, timeout: float) -> bool:
    """True once `pid` has exited (zombies count as exited: `up` may be their parent), False after `timeout`."""
    deadline = time.monotonic() + timeout
    while running(pid):
        if time.monotonic() >= deadline:
            return False
        time.sleep(0.1)
    return True


def our_pid(pidfile: Path, commands: set[str], prof, what: str, who: str) -> int | None:
    """The pid in `pidfile` if it is ours (not_ours); a stale file (no such process, or another
    one's) is removed, saying so on stderr, and None returned."""
    try:
        pid = int(pidfile.read_text())
    except (OSError, ValueError):
        return None
    why = not_ours(pid, commands, prof)
    if why is None:
        return pid
    pidfile.unlink(missing_ok=True)
    print(f"{who}: {pidfile} named pid {pid}, which is not the {what} of robot {prof.robot!r} ({why}): "
          f"a stale file, removed", file=sys.stderr)
    return None


def kill_leftovers(prof) -> list[str]:
    """Belt and braces: SIGKILL what supervisor.json still lists as running, but only a process that
    is still that service (`ezreal run`/`router` for this robot): after a power cut the pids in the
    file may belong to anything."""
    from ezreal.ops.supervisor import run_dir

    status_file = run_dir(prof) / "supervisor.json"
    leftovers = []
    try:
        services = json.loads(status_file.read_text()).get("services", {})
    except (OSError, ValueError, AttributeError):
        return []
    for name, s in services.items():
        pid = s.get("pid") if isinstance(s, dict) else None
        if not isinstance(pid, int) or isinstance(pid, bool) or pid <= 0:
            continue  # never started
        if running(pid) and not_ours(pid, {"run", "router"}, prof) is None:
            send(pid, signal.SIGKILL, group=True)
            leftovers.append(name)
    return leftovers
