"""Faults a review found in `ezreal up / down / swap / supervise` and the deploy profile.

Everything here runs in-process against the command functions: no simulator and no stack is
started. Processes the tests spawn (stand-ins for a stranger holding a recycled pid, a supervisor,
a recorder) run in their own session and are killed in `finally`.
"""

from __future__ import annotations

import argparse
import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from ezreal.cli import ArgumentError, build_parser
from ezreal.common import UsageError
from shared.config import ConfigError

pytestmark = pytest.mark.timeout(60)


def _parse(*argv: str) -> argparse.Namespace:
    return build_parser("up").parse_args(list(argv))


def _alive(proc: subprocess.Popen) -> bool:
    return proc.poll() is None


def _spawn(*argv: str) -> subprocess.Popen:
    """A process in a session of its own (like `setsid`), so killpg reaches it and nothing else."""
    return subprocess.Popen(list(argv), stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL, start_new_session=True)


def _kill(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        try:
            os.killpg(proc.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
    proc.wait(10)


@pytest.fixture
def stranger() -> Iterator[subprocess.Popen]:
    """An unrelated process: what a recycled pid in a pid file points at after a power cut."""
    proc = _spawn("sleep", "300")
    try:
        yield proc
    finally:
        _kill(proc)


# --- 1. --robot is one key chunk everywhere ---------------------------------------------------------

@pytest.mark.parametrize("argv", [
    ("swap", "memory", "fixed-heading", "--robot", "*"),
    ("up", "--robot", "*"),
    ("supervise", "--robot", "a/b"),
    ("down", "--robot", "**"),
])
def test_a_wildcard_robot_is_refused_by_the_parser(argv):
    """`ezreal swap memory fixed-heading --robot '*'` swapped memory on every robot on the router."""
    with pytest.raises(ArgumentError, match="--robot"):
        _parse(*argv)


def test_the_profile_and_the_control_key_refuse_a_wildcard_robot():
    from ezreal.ops.supervisor import control_key, load_profile

    for bad in ("*", "**", "a/b", "scout\n", ""):
        with pytest.raises(ConfigError, match="robot"):
            load_profile("sim", {"robot": bad})
        with pytest.raises(ValueError, match="robot"):
            control_key(bad)
    assert load_profile("sim", {"robot": "scout-2"}).robot == "scout-2"
    assert control_key("scout-2") == "ezreal/scout-2/supervisor"


# --- 2. a stale pid file never gets a stranger killed -----------------------------------------------

def _down_args(run_dir: Path, robot: str = "scout") -> argparse.Namespace:
    return _parse("down", "--profile", "sim", "--robot", robot, "--run-dir", str(run_dir), "--timeout", "1")


def test_down_leaves_a_stranger_behind_a_stale_supervisor_pid_alone(tmp_path, stranger, capsys):
    """After a power cut supervisor.pid named an unrelated process: `down` SIGTERMed and SIGKILLed it."""
    from ezreal.commands.up import _down

    d = tmp_path / "scout"
    d.mkdir()
    (d / "supervisor.pid").write_text(str(stranger.pid))
    assert _down(_down_args(tmp_path)) == 0
    time.sleep(0.2)
    assert _alive(stranger), "ezreal down killed a process that is not its supervisor"
    assert not (d / "supervisor.pid").exists()
    out = capsys.readouterr()
    assert "stale" in out.out + out.err and str(stranger.pid) in out.out + out.err


def test_down_leaves_strangers_behind_recorder_pid_and_status_file_alone(tmp_path, stranger):
    import json

    from ezreal.commands.up import _down

    d = tmp_path / "scout"
    d.mkdir()
    (d / "recorder.pid").write_text(str(stranger.pid))
    (d / "supervisor.json").write_text(json.dumps({"services": {"memory": {"pid": stranger.pid}}}))
    assert _down(_down_args(tmp_path)) == 0
    time.sleep(0.2)
    assert _alive(stranger)
    assert not (d / "recorder.pid").exists()


def test_up_does_not_take_a_stale_pid_file_for_a_running_supervisor(tmp_path, stranger):
    from ezreal.commands.up import _profile, _supervisor_pid

    prof = _profile(_parse("up", "--run-dir", str(tmp_path)))
    (tmp_path / "scout").mkdir()
    (tmp_path / "scout" / "supervisor.pid").write_text(str(stranger.pid))
    assert _supervisor_pid(prof) is None
    assert not (tmp_path / "scout" / "supervisor.pid").exists()
    assert _alive(stranger)


def _fake_supervisor(run_dir: Path, robot: str) -> subprocess.Popen:
    """A process whose command line is that of the supervisor `ezreal up` starts."""
    return _spawn(sys.executable, "-c", "import time; time.sleep(300)", "-m", "ezreal.cli", "supervise",
                  "--profile", "sim", "--robot", robot, "--run-dir", str(run_dir))


def test_down_still_stops_its_own_supervisor_and_not_another_robots(tmp_path, capsys):
    from ezreal.commands.up import _down

    d = tmp_path / "scout"
    d.mkdir()
    ours = _fake_supervisor(tmp_path, "scout")
    other = _fake_supervisor(tmp_path, "rover")
    try:
        (d / "supervisor.pid").write_text(str(other.pid))  # pid file names another robot's supervisor
        assert _down(_down_args(tmp_path)) == 0
        time.sleep(0.2)
        assert _alive(other)
        (d / "supervisor.pid").write_text(str(ours.pid))
        capsys.readouterr()
        assert _down(_down_args(tmp_path)) == 0
        assert ours.wait(10) == -signal.SIGTERM
        assert "stopped" in capsys.readouterr().out
    finally:
        _kill(ours)
        _kill(other)


# --- 3. --timeout is a positive, finite number of seconds -------------------------------------------

@pytest.mark.parametrize("value", ["-1", "0", "nan", "inf", "1e20", "soon"])
@pytest.mark.parametrize("command", [("swap", "memory", "fixed-heading"), ("up",), ("down",)])
def test_a_timeout_that_is_no_positive_finite_number_is_refused(command, value):
    """`ezreal swap ... --timeout -1` ended in a traceback (ValueError: negative timeout)."""
    with pytest.raises(ArgumentError, match="--timeout"):
        _parse(*command, f"--timeout={value}")


def test_a_positive_timeout_is_taken():
    assert _parse("swap", "memory", "latest", "--timeout", "0.3").timeout == 0.3
    assert _parse("down", "--timeout", "2").timeout == 2.0


# --- 4. up --record: refuses a folder, waits for a recorder that records ---------------------------

def _no_spawn(monkeypatch) -> None:
    from ezreal.commands import up

    def boom(*a, **kw):
        raise AssertionError(f"ezreal up started a process: {a[0] if a else kw}")

    monkeypatch.setattr(up.subprocess, "Popen", boom)


def test_up_refuses_a_folder_to_record_into_before_starting_anything(tmp_path, monkeypatch):
    from ezreal.commands.up import _up

    _no_spawn(monkeypatch)
    folder = tmp_path / "recordings"
    folder.mkdir()
    with pytest.raises(UsageError, match="folder"):
        _up(_parse("up", "--run-dir", str(tmp_path / "runs"), "--record", str(folder)))
    assert not (tmp_path / "runs").exists()


def _fake_python(tmp_path: Path, body: str) -> str:
    """A stand-in for sys.executable: the recorder `up` starts is `<python> -m ezreal.cli record ...`."""
    exe = tmp_path / "fake-python"
    exe.write_text("#!/bin/sh\n" + body)
    exe.chmod(0o755)
    return str(exe)


def test_a_recorder_that_exits_fails_up_with_its_log_even_beside_an_old_recording(tmp_path, monkeypatch, capsys):
    """An old recording satisfied the wait at once, and "recording to ..." was printed for a recorder
    that had already exited."""
    from ezreal.commands.up import _profile, _start_recorder

    prof = _profile(_parse("up", "--run-dir", str(tmp_path)))
    d = tmp_path / "scout"
    d.mkdir()
    out = tmp_path / "old.mcap"
    out.write_bytes(b"an old recording")
    monkeypatch.setattr(sys, "executable", _fake_python(tmp_path, "echo 'record: the disk is full' >&2; exit 2\n"))
    ok = _start_recorder(prof, d, out)
    monkeypatch.undo()
    printed = capsys.readouterr()
    assert "recording to" not in printed.out
    assert not ok
    assert "the disk is full" in printed.err and "exited" in printed.err
    assert not (d / "recorder.pid").exists()


def test_a_recorder_is_reported_once_it_says_it_records(tmp_path, monkeypatch, capsys):
    from ezreal.commands.up import _profile, _start_recorder

    prof = _profile(_parse("up", "--run-dir", str(tmp_path)))
    d = tmp_path / "scout"
    d.mkdir()
    out = tmp_path / "new.mcap"
    # what `ezreal record` prints once it has opened the file and subscribed, then it keeps running
    script = ('while [ $# -gt 0 ]; do [ "$1" = --out ] && out=$2; shift; done\n'
              'echo "recording ezreal/scout/** to $out" >&2\nexec sleep 300\n')
    monkeypatch.setattr(sys, "executable", _fake_python(tmp_path, script))
    try:
        t0 = time.monotonic()
        ok = _start_recorder(prof, d, out)
        took = time.monotonic() - t0
    finally:
        monkeypatch.undo()
        try:
            os.killpg(int((d / "recorder.pid").read_text()), signal.SIGKILL)
        except (OSError, ValueError):
            pass
    assert ok and took < 10
    assert f"recording to {out}" in capsys.readouterr().out


# --- 5. up checks --config and every service's arguments before it starts the stack ----------------

def test_up_names_a_missing_config_file_before_starting_anything(tmp_path, monkeypatch):
    """A missing --config crash-looped every service; up only said "not alive after 120 s"."""
    from ezreal.commands.up import _up

    _no_spawn(monkeypatch)
    with pytest.raises(ConfigError, match=r"services\.\w+: .*nosuch\.json5 does not exist"):
        _up(_parse("up", "--run-dir", str(tmp_path / "runs"), "--config", str(tmp_path / "nosuch.json5")))
    assert not (tmp_path / "runs").exists()


def test_up_names_a_misspelt_role_or_argument_before_starting_anything(tmp_path, monkeypatch):
    import json

    from ezreal.commands.up import _up

    _no_spawn(monkeypatch)
    for services, match in (
            ({"planner": {"role": "plannr"}}, r"services\.planner: .*invalid choice: 'plannr'"),
            ({"memory": {"role": "memory", "args": ["--frobnicate"]}},
             r"services\.memory: .*unrecognized arguments: --frobnicate"),
            ({"memory": {"role": "memory", "args": ["--set", "memory.nosuch=1"]}},
             r"services\.memory: .*config field memory\.nosuch: unknown key")):
        profile = tmp_path / "bad.json5"
        profile.write_text(json.dumps({"services": services, "run_dir": str(tmp_path / "runs")}))
        with pytest.raises(ConfigError, match=match):
            _up(_parse("up", "--profile", str(profile)))
    assert not (tmp_path / "runs").exists()


def test_a_disabled_service_is_not_checked():
    from ezreal.ops.supervisor import check_services, load_profile

    prof = load_profile("sim")
    check_services(prof)
    prof.services["planner"].role = "plannr"
    prof.services["planner"].enabled = False
    check_services(prof)


# --- 6. the router endpoint has a protocol and an integer port -------------------------------------

@pytest.mark.parametrize("endpoint", ["127.0.0.1:7447", "tcp/127.0.0.1", "tcp/127.0.0.1:port", "ws/1.2.3.4:80",
                                      "tcp/:7447", "tcp/127.0.0.1:99999"])
def test_a_router_endpoint_without_protocol_or_port_is_refused(endpoint):
    """`127.0.0.1:7447` passed and crashed wait_for_port (IndexError) after the supervisor was spawned."""
    from ezreal.ops.supervisor import load_profile

    with pytest.raises(ConfigError, match="router_endpoint"):
        load_profile("sim", {"router_endpoint": endpoint})
    with pytest.raises(ArgumentError, match="--router-endpoint"):
        _parse("up", "--router-endpoint", endpoint)


@pytest.mark.parametrize("endpoint", ["tcp/127.0.0.1:7447", "tls/[::1]:7448", "quic/ezreal-robot:7448",
                                      "tcp/192.168.1.10:7448#iface=eth0"])
def test_router_endpoints_of_every_protocol_are_taken(endpoint):
    from ezreal.ops.supervisor import load_profile

    assert load_profile("sim", {"router_endpoint": endpoint}).router_endpoint == endpoint
    assert _parse("swap", "memory", "latest", "--router-endpoint", endpoint).router_endpoint == endpoint


def test_up_checks_the_services_once_and_supervise_alone_still_checks(tmp_path, monkeypatch):
    """Found in review: `up` checked every service, then the `supervise` it started checked them all
    again (about 3 s of parsing configurations, twice per start). `up` now tells it they are checked;
    a `supervise` run by hand still checks."""
    from ezreal.commands import up
    from ezreal.ops import supervisor

    calls: list[str] = []
    monkeypatch.setattr(supervisor, "check_services", lambda prof: calls.append(prof.robot))
    monkeypatch.setattr(supervisor, "supervise", lambda prof: 0)
    monkeypatch.setattr("shared.log.setup_logging", lambda name: None)  # the test's logging stays as it is
    started: list[list[str]] = []

    class Started(Exception):
        pass

    def popen(argv, **kw):
        started.append(list(argv))
        raise Started

    monkeypatch.setattr(up.subprocess, "Popen", popen)
    with pytest.raises(Started):
        up._up(_parse("up", "--run-dir", str(tmp_path / "runs")))
    assert len(calls) == 1
    supervise_argv = started[0][started[0].index("supervise"):]
    assert up._supervise(_parse(*supervise_argv)) == 0
    assert len(calls) == 1  # the supervisor `up` started did not check again
    assert up._supervise(_parse("supervise", "--run-dir", str(tmp_path / "runs"))) == 0
    assert len(calls) == 2  # by hand: checked
