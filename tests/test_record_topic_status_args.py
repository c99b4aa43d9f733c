"""Numbers given to `ezreal status`, `topic`, `record` and `replay` are range-checked by argparse:
found in review, `status --timeout -1` (or nan, inf, 1e20) ended in a traceback, `topic echo
--timeout inf` in an OverflowError, and `record --duration inf` in an OverflowError that left an
unfinished MCAP file. Each now is one line naming the option, exit code 2, before any bus or file."""

from __future__ import annotations

import subprocess
import sys

import pytest

from ezreal.argtypes import MAX_SECONDS
from ezreal.cli import build_parser, main

DEAD = ["--connect", "tcp/127.0.0.1:9", "--wait", "0.2"]  # nothing listens: a value let through fails later


def _bus(graph) -> list[str]:
    return ["--robot", "test", "--profile", "test", "--connect", graph.endpoint]


def _one_line(err: str) -> str:
    lines = [x for x in err.splitlines() if x.strip()]
    assert len(lines) == 1 and "Traceback" not in err, err
    return lines[0]


# (argv, option) pairs: the crashes of the review first, on a live router (where they crashed)
REVIEWED = [(["status", "--timeout", v], "--timeout") for v in ("-1", "nan", "inf", "1e20", "0")] + [
    (["topic", "echo", "odom", "--timeout", "inf"], "--timeout")]
# and every other time- or rate-valued option of these commands, without a router (some of these
# would have waited for ever on one: hz --duration inf)
OTHERS = [
    (["topic", "echo", "odom", "--timeout", "-1"], "--timeout"),
    (["topic", "echo", "odom", "--timeout", "nan"], "--timeout"),
    (["topic", "list", "--active", "inf"], "--active"),
    (["topic", "list", "--active", "-2"], "--active"),
    (["topic", "hz", "odom", "--window", "0"], "--window"),
    (["topic", "hz", "odom", "--duration", "inf"], "--duration"),
    (["topic", "pub", "cmd_vel", "{}", "--rate", "inf"], "--rate"),
    (["topic", "pub", "cmd_vel", "{}", "--rate", "1e-300"], "--rate"),
    (["topic", "pub", "cmd_vel", "{}", "--rate", "5", "--duration", "nan"], "--duration"),
    (["record", "--duration", "nan"], "--duration"),
    (["record", "--duration", "1e20"], "--duration"),
    (["record", "--flush", "inf"], "--flush"),
    (["replay", "x.mcap", "--answer-timeout", "inf"], "--answer-timeout"),
    (["replay", "x.mcap", "--subscriber-wait", "nan"], "--subscriber-wait"),
    (["replay", "x.mcap", "--rate", "inf"], "--rate"),
    (["topic", "echo", "odom", "--wait", "inf"], "--wait"),  # the router wait: inf waited for ever
    (["topic", "echo", "odom", "--wait", "nan"], "--wait"),
]


@pytest.mark.timeout(60)
@pytest.mark.parametrize(("argv", "option"), REVIEWED)
def test_reviewed_crashes_are_one_line_errors_naming_the_option(graph, capsys, argv, option):
    rc = main([*argv, *_bus(graph)])
    line = _one_line(capsys.readouterr().err)
    assert rc == 2 and line.startswith(f"ezreal {argv[0]}") and f"argument {option}:" in line, (rc, line)


@pytest.mark.timeout(60)
@pytest.mark.parametrize(("argv", "option"), OTHERS)
def test_out_of_range_numbers_are_one_line_errors_naming_the_option(capsys, argv, option):
    rc = main([*argv, *DEAD])
    line = _one_line(capsys.readouterr().err)
    assert rc == 2 and f"argument {option}:" in line, (rc, line)


@pytest.mark.timeout(60)
def test_record_with_an_infinite_duration_refuses_before_opening_its_file(graph, tmp_path):
    out = tmp_path / "a.mcap"
    proc = subprocess.run([sys.executable, "-m", "ezreal.cli", "record", "--out", str(out), "--duration", "inf",
                           *_bus(graph)], capture_output=True, text=True, timeout=30)
    line = _one_line(proc.stderr)
    assert proc.returncode == 2 and "argument --duration: 'inf' is not a finite number" in line, line
    assert not out.exists()


def test_sane_values_still_parse_and_zero_still_means_off():
    p = build_parser()
    assert p.parse_args(["status", "--timeout", "0.5"]).timeout == 0.5
    assert p.parse_args(["topic", "echo", "odom"]).timeout == 0.0
    assert p.parse_args(["topic", "echo", "odom", "--timeout", "0"]).timeout == 0.0
    assert p.parse_args(["topic", "list"]).active == 0.0
    assert p.parse_args(["topic", "hz", "odom", "--duration", "0"]).duration == 0.0
    pub = p.parse_args(["topic", "pub", "cmd_vel", "{}", "--rate", "0"])
    assert (pub.rate, pub.duration) == (0.0, 0.0)
    assert p.parse_args(["record", "--duration", str(MAX_SECONDS)]).duration == MAX_SECONDS
    assert p.parse_args(["replay", "x.mcap", "--subscriber-wait", "0"]).subscriber_wait == 0.0


@pytest.mark.parametrize("raw", ["inf", "nan", "-1", "1e20"])
def test_the_router_wait_from_the_environment_is_a_finite_number_of_seconds(monkeypatch, raw):
    from shared.bus import router_wait_s
    from shared.config import ConfigError

    monkeypatch.setenv("EZREAL_ROUTER_WAIT", raw)
    with pytest.raises(ConfigError, match="EZREAL_ROUTER_WAIT"):
        router_wait_s()
    monkeypatch.setenv("EZREAL_ROUTER_WAIT", "2.5")
    assert router_wait_s() == 2.5
