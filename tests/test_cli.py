"""The `ezreal` command line: every option documented, bad input rejected in one line (exit code 2,
never a traceback), no router waited for a bounded time and then named, status and topic work."""

from __future__ import annotations

import argparse
import json
import re
import subprocess
import sys

import pytest

from ezreal.cli import ArgumentError, build_parser, main
from shared.testing import free_port, wait_for


def _walk(parser: argparse.ArgumentParser, path: str = "ezreal"):
    yield path, parser
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                yield from _walk(sub, f"{path} {name}")


def test_every_option_has_help():
    missing = []
    for path, parser in _walk(build_parser()):
        for action in parser._actions:
            if isinstance(action, (argparse._HelpAction, argparse._SubParsersAction)):
                continue
            if not action.help:
                missing.append(f"{path} {'/'.join(action.option_strings) or action.dest}")
    assert not missing, f"options without help: {missing}"


def _ezreal(*args: str, timeout: float = 60) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "ezreal.cli", *args], capture_output=True, text=True,
                          timeout=timeout)


def test_topic_pub_rejects_invalid_fields():
    proc = _ezreal("topic", "pub", "cmd_vel", '{"linear": "fast"}', "--connect", "tcp/127.0.0.1:9")
    assert proc.returncode == 2 and "field linear" in proc.stderr
    proc = _ezreal("topic", "pub", "cmd_vel", "{not json", "--connect", "tcp/127.0.0.1:9")
    assert proc.returncode == 2 and "not JSON" in proc.stderr


def test_unknown_stream_fails_fast():
    proc = _ezreal("topic", "echo", "camera/nope")
    assert proc.returncode == 2 and "unknown stream" in proc.stderr


def test_a_missing_argument_is_an_error_naming_the_command():
    with pytest.raises(ArgumentError, match=r"ezreal topic hz: the following arguments are required: stream"):
        build_parser().parse_args(["topic", "hz"])


def test_status_lists_alive_services_and_pub_reaches_echo(graph):
    from test_runner import Echo

    graph.start(Echo())
    endpoint = graph.endpoint
    probe = graph.session()
    assert wait_for(lambda: any(r.ok for r in probe.liveliness().get("ezreal/test/alive/**", timeout=0.5)))
    proc = _ezreal("status", "--json", "--robot", "test", "--profile", "test", "--connect", endpoint)
    assert proc.returncode == 0, proc.stderr
    services = json.loads(proc.stdout)["services"]
    assert [(s["role"], s["impl"]) for s in services] == [("echoer", "a")]
    assert services[0]["health"]["pid"] > 0

    bus = ["--robot", "test", "--profile", "test", "--connect", endpoint]
    echo = subprocess.Popen([sys.executable, "-m", "ezreal.cli", "topic", "echo", "cmd_vel", "--json",
                             "--count", "1", "--timeout", "30", *bus],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        pub = _ezreal("topic", "pub", "cmd_vel", '{"linear": 0.25, "angular": -0.1}', "--rate", "10",
                      "--duration", "1.5", "--wait", "10", *bus)
        assert pub.returncode == 0, pub.stderr
        out, _ = echo.communicate(timeout=30)
    finally:
        echo.kill()
    msg = json.loads(out.splitlines()[0])
    assert msg["linear"] == 0.25 and msg["angular"] == -0.1


def _one_line_error(stderr: str) -> str:
    lines = [ln for ln in stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and "Traceback" not in stderr, stderr
    return lines[0]


def test_version(capsys):
    assert main(["--version"]) == 0
    assert re.match(r"ezreal \d+\.\d+\.\d+ \(eclipse-zenoh \d", capsys.readouterr().out)
    with pytest.raises(SystemExit) as exc:  # through the parser too
        build_parser().parse_args(["--version"])
    assert exc.value.code == 0


@pytest.mark.timeout(300)
def test_every_command_that_needs_a_router_waits_then_fails_in_one_line():
    """No router at the endpoint: each command waits --wait seconds, then one line naming the
    endpoint and how to start a router, exit code 2 (it used to be a Zenoh traceback, issue 13)."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    bus = ["--connect", endpoint, "--wait", "0.5"]
    commands = [
        ["status", *bus], ["status", "--role", "planner", *bus], ["topic", "echo", "odom", "--count", "1", *bus],
        ["topic", "hz", "odom", "--duration", "1", *bus], ["topic", "list", "--active", "1", *bus],
        ["topic", "pub", "cmd_vel", '{"linear": 0.5, "angular": 0.0}', *bus],
        ["run", "memory", "--state-dir", "/tmp/ezreal-test-no-router", *bus], ["run", "planner", *bus],
        ["swap", "memory", "latest", "--router-endpoint", endpoint, "--wait", "0.5"],
        ["bridge", "ros2", *bus],
    ]
    procs = []
    for i in range(0, len(commands), 3):  # three at a time: two shared cores
        batch = [(c, subprocess.Popen(["nice", "-n", "10", sys.executable, "-m", "ezreal.cli", *c], text=True,
                                      stdout=subprocess.PIPE, stderr=subprocess.PIPE)) for c in commands[i:i + 3]]
        for cmd, proc in batch:
            out, err = proc.communicate(timeout=120)
            procs.append((cmd, proc.returncode, out, err))
    for cmd, rc, _out, err in procs:
        assert rc == 2, (cmd, rc, err)
        line = _one_line_error(err)
        assert f"no Zenoh router at {endpoint} after 0.5 s" in line and "`ezreal router`" in line, (cmd, line)


def _bad_arguments(tmp_path) -> list[tuple[list[str], str]]:
    img = tmp_path / "x.png"
    img.write_bytes(b"not an image")
    return [
        (["nosuch"], "invalid choice"),
        (["topic", "hz"], "required: stream"),
        (["topic", "echo", "camera/nope"], "unknown stream"),
        (["topic", "pub", "cmd_vel", "{not json"], "not JSON"),
        (["topic", "pub", "cmd_vel", '{"linear": "fast"}'], "field linear"),
        (["status", "--robot", "a/b"], "must be letters"),
        (["status", "--wait", "soon"], "is not a number"),
        (["swap", "memory", "nosuch"], "'nosuch' for memory (known: fixed-heading, fused, latest)"),
        (["swap", "planner", "fused"], "unknown implementation 'fused' for planner (known: default)"),
        (["swap", "base_driver", "sim"], "base_driver cannot be swapped: its driver (--driver sim or scout)"),
        (["swap", "memory", "latest", "--profile", "nosuch"], "deploy profile 'nosuch' not found"),
        (["run", "memory", "--set", "nosection.key=3"], "unknown config section 'nosection'"),
        (["run", "memory", "--set", "planner.max_speed=0.8"], "config field planner.max_speed: unknown key"),
        (["run", "memory", "--set", "memory"], "section.key=value"),
        (["run", "perception", "--encoder", "nosuch"], "unknown encoder 'nosuch'"),
        (["run", "perception", "--encoder", "hf:/missing"], "no folder /missing"),
        (["perceive", str(img), "--prompt", "   "], "--prompt: a blank value"),
        (["perceive", str(img), "--encoder", "nosuch"], "unknown encoder 'nosuch'"),
        (["perceive", str(img), "--encoder", "hf:/missing"], "no folder /missing"),
        (["perceive", str(img), "--prompt", "a tower"], "cannot read image"),
        (["demo", "--prompt", " "], "--prompt: a blank value"),
        (["demo", "--encoder", "hf:/missing"], "no folder /missing"),
        (["demo", "--target", "tower"], "not a target kind"),
        (["sim", "snapshot", "--out", str(tmp_path / "s"), "--target", "tower"], "unknown target 'tower'"),
        (["sim", "world", "--target", "tower"], "unknown target 'tower'"),
        (["sim", "world", "--set", "sim.world.nope=1"], "config field sim.world.nope: unknown key"),
        # found in review: the flag was assigned past validation (0 divided by zero at the first
        # frame), and Infinity passed the bounds, switching a limit off
        (["run", "base_driver", "--driver", "sim", "--camera-hz", "0"],
         "sim.node.camera_hz: Input should be greater than 0 (given by --camera-hz)"),
        (["run", "base_driver", "--driver", "sim", "--max-sim-time", "nan"], "sim.node.max_sim_time_s"),
        (["run", "base_driver", "--driver", "sim", "--set", "sim.robot.max_linear_mps=Infinity"],
         "config field sim.robot.max_linear_mps: Input should be a finite number"),
        (["up", "--profile", "nosuch"], "deploy profile 'nosuch' not found"),
        (["up", "--target", "tower"], "--target 'tower'"),
        (["router", "--profile", "nosuch"], "zenoh profile 'nosuch'"),
        (["certs", "generate"], "required: --out"),
        (["record", "--streams", "camera/nope"], "unknown stream 'camera/nope'"),
        (["record", "--duration", "0"], "'0' must be > 0"),
        (["record", "info", str(tmp_path / "none.mcap")], "no such file"),
        (["record", "info", str(img)], "not an MCAP file"),
        (["replay", str(tmp_path / "none.mcap")], "no such file"),
        (["replay", str(img), "--loop", "--lockstep"], "--loop and --lockstep do not go together"),
        (["replay", str(img), "--rate", "-1"], "'-1' must be > 0"),
        (["replay", str(img), "--exclude", "odom,nope"], "unknown stream 'nope'"),
        (["view", "--from", str(tmp_path / "none.mcap")], "no such file"),
        (["view", "--save", str(tmp_path / "run.txt")], "ending in .rrd"),
        (["view", "--from", str(img), "--duration", "3"], "--duration is for the live bus"),
        (["bridge", "ros2", "--domain", "233"], "ros2_bridge.domain: Input should be less than or equal to 232"),
        (["bridge", "ros2", "--distro", "noetic"], "invalid choice: 'noetic'"),
        (["bridge", "ros2", "--namespace", "/9bad"], "'9bad' is not a ROS name token"),
        (["bridge", "ros2", "--set", "ros2_bridge.teleop.enabeld=true"], "ros2_bridge.teleop.enabeld: unknown key"),
        (["bridge", "ros2", "--set", "ros2_bridge.routes.mapp=false"], "ros2_bridge.routes.mapp: unknown key"),
        (["bridge", "ros2", "--set", "ros2_bridge.teleop.max_linear=9"], "ros2_bridge.teleop.max_linear"),
        # found in review: numbers these took with plain float() ran on (a check for ever, a share of
        # 2 of the frames) or failed later with a traceback; each is now the shared argparse type
        (["camera", "check", "--duration", "inf"], "--duration: 'inf' is not a finite number"),
        (["bench", "latency", "--timeout", "-5"], "--timeout: '-5' must be >= 0 (0: automatic)"),
        (["bench", "nav", "--max-sim-time", "nan"], "--max-sim-time: 'nan' is not a finite number"),
        (["bench", "latency", "--camera-hz", "0"], "--camera-hz: '0' must be > 0"),
        (["demo", "--max-sim-time", "nan"], "--max-sim-time: 'nan' is not a finite number"),
        (["view", "--since", "inf"], "--since: 'inf' is not a finite number"),
        (["sim", "snapshot", "--out", str(tmp_path / "s"), "--distance", "-3"], "--distance: '-3' must be > 0"),
        (["sim", "replay", "--episode", str(tmp_path), "--t", "-1"], "--t: '-1' must be >= 0"),
        (["perception", "train", "--far-share", "1.5"], "--far-share: '1.5' must be between 0 and 1"),
        (["perception", "calibrate-reid", "--max-far", "-0.1"], "--max-far: '-0.1' must be between 0 and 1"),
        (["bench", "range", "--min-visible-fraction", "2"], "--min-visible-fraction: '2' must be between 0 and 1"),
        (["bench", "range", "--lighting", "-1"], "--lighting: '-1' must be >= 0"),
        (["bench", "twins", "--twin-rms", "-0.5"], "--twin-rms: '-0.5' must be >= 0"),
        (["bench", "failsafe", "--speed", "inf"], "--speed: 'inf' is not a finite number"),
        (["bench", "record", "--phase-s", "0"], "--phase-s: '0' must be > 0"),
        (["bench", "ros2", "--phase-s", "1e9"], "--phase-s: '1e9' must be at most 1e+06 seconds"),
    ]


def test_bad_arguments_are_one_line_errors_with_exit_code_2(tmp_path, capsys):
    for argv, expect in _bad_arguments(tmp_path):
        rc = main(argv)
        captured = capsys.readouterr()
        assert rc == 2, (argv, rc, captured.err)
        line = _one_line_error(captured.err)
        assert expect in line and line.startswith("ezreal"), (argv, line)


def test_run_with_a_bad_argument_exits_2_in_one_line_as_a_process(tmp_path):
    """The same through a real process: what the supervisor and compose see."""
    proc = _ezreal("run", "perception", "--encoder", "hf:/missing")
    assert proc.returncode == 2 and "no folder /missing" in _one_line_error(proc.stderr)


def _help_texts(parser: argparse.ArgumentParser):
    for path, p in _walk(parser):
        yield path, p.description or ""
        yield path, p.epilog or ""
        for action in p._actions:
            yield path, action.help or ""
            if isinstance(action, argparse._SubParsersAction):
                for choice in action._choices_actions:
                    yield path, choice.help or ""


def test_every_set_example_in_the_help_names_a_real_key():
    """`--set planner.max_speed=0.8` was the example of every --help and names no key (issue 13)."""
    from shared.config import ConfigError, load_config

    examples = {(path, m) for path, text in _help_texts(build_parser())
                for m in re.findall(r"--set[ =]([A-Za-z_][\w.\-]*=[^\s,;)]+)", text)}
    assert examples, "no --set example found in any help text"
    for path, example in sorted(examples):
        try:
            load_config(overrides=[example])
        except ConfigError as exc:
            pytest.fail(f"`{path} --help` shows --set {example}: {exc}")
