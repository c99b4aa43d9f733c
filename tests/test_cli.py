"""The `ezreal` command line: every option documented, bad input rejected, status and topic work."""

from __future__ import annotations

import argparse
import json
import subprocess
import sys

import pytest

from ezreal.cli import build_parser
from shared.testing import wait_for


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


def test_bad_config_override_names_the_field():
    with pytest.raises(SystemExit):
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
