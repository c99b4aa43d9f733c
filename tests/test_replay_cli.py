"""`ezreal replay --lockstep` and the player's lockstep loop, on a loopback router: faults found in
review, each with a test that fails on the old code.

- A lockstep replay without --only replayed the answer stream too: the player's own cmd_vel
  subscriber heard the recorded Twist(seq=k) it had just published and took it for the live answer,
  so every frame counted as answered at full speed (and recorded commands reached any live base).
- A camera seq restart (a second episode in one file) did not forget the first episode's answers:
  its frames went out without waiting for the live system.
"""

from __future__ import annotations

import subprocess
import sys
import threading
from pathlib import Path

import numpy as np
import pytest

from ezreal.recording.player import Player
from ezreal.recording.reader import Recorded
from ezreal.recording.schedule import lockstep_plan, timed_plan
from ezreal.recording.writer import BusMcapWriter
from shared import keys
from shared import messages as m
from shared.codec import decode, encode
from shared.testing import wait_for

ROBOT = "test"


def _image(k: int) -> bytes:
    return encode(m.Image.from_array(np.full((4, 6, 3), k, np.uint8), seq=k, stamp=k / 10))


def _twist(k: int, linear: float = 0.9) -> bytes:
    return encode(m.Twist(seq=k, linear=linear, stamp=k / 10, source="recorded"))


def _recording(path: Path, seqs: list[int]) -> Path:
    """A lockstep episode as `ezreal demo --record` writes one: each camera frame, then its answer."""
    w = BusMcapWriter(path, robot=ROBOT)
    t = 1_000_000_000
    for k in seqs:
        for stream, data in (("camera/rgb", _image(k)), ("cmd_vel", _twist(k))):
            w.write(stream, keys.stream(ROBOT, stream), data, t)
            t += 50_000_000
    w.close()
    return path


def _replay(path: Path, endpoint: str, *extra: str, timeout: float = 60) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "ezreal.cli", "replay", str(path), "--lockstep", "--robot", ROBOT, "--profile", "test",
         "--connect", endpoint, "--subscriber-wait", "0", *extra],
        capture_output=True, text=True, timeout=timeout)


class _Answerer:
    """A live system that answers each camera frame with a cmd_vel of its seq (linear 0.1, unlike the
    recorded 0.9), at most `per_seq` times per seq; and a probe of every cmd_vel on the bus."""

    def __init__(self, graph, *, per_seq: int = 1_000_000) -> None:
        self.session = graph.session()
        self.pub = self.session.declare_publisher(keys.stream(ROBOT, "cmd_vel"))
        self.answered: dict[int, int] = {}
        self.heard: list[m.Twist] = []
        self.lock = threading.Lock()
        self.per_seq = per_seq
        self.subs = [self.session.declare_subscriber(keys.stream(ROBOT, "camera/rgb"), self._on_frame),
                     self.session.declare_subscriber(keys.stream(ROBOT, "cmd_vel"), self._on_cmd)]

    def _on_frame(self, sample) -> None:
        seq = decode(sample.payload.to_bytes(), m.Image).seq
        with self.lock:
            n = self.answered.get(seq, 0)
            if n >= self.per_seq:
                return
            self.answered[seq] = n + 1
        self.pub.put(_twist(seq, linear=0.1))

    def _on_cmd(self, sample) -> None:
        with self.lock:
            self.heard.append(decode(sample.payload.to_bytes(), m.Twist))

    def close(self) -> None:
        for s in self.subs:
            s.undeclare()
        self.pub.undeclare()


@pytest.mark.timeout(120)
def test_lockstep_without_only_does_not_replay_the_answer_stream_nor_count_it(graph, tmp_path):
    path = _recording(tmp_path / "ep.mcap", [1, 2, 3])
    # nothing answers: every frame must wait for its answer and time out
    proc = _replay(path, graph.endpoint, "--answer-timeout", "0.5")
    assert "0 answered, 3 timeouts" in proc.stderr and proc.returncode == 1, proc.stderr
    # a live system answers: each frame answered by it, and no recorded command reaches the bus
    live = _Answerer(graph)
    try:
        proc = _replay(path, graph.endpoint, "--answer-timeout", "10")
        assert proc.returncode == 0 and "3 answered, 0 timeouts" in proc.stderr, proc.stderr
        assert wait_for(lambda: len(live.heard) >= 3, 5)
        with live.lock:
            assert sorted(t.seq for t in live.heard) == [1, 2, 3]
            assert {t.linear for t in live.heard} == {0.1}, "a recorded cmd_vel was replayed"
    finally:
        live.close()


def test_lockstep_refuses_the_answer_stream_in_only(tmp_path, capsys):
    """Named on purpose, it would be the same loss of lockstep: a usage error before any bus."""
    path = _recording(tmp_path / "ep.mcap", [1])
    from ezreal.cli import main

    for extra, answer in ((["--only", "camera/rgb,cmd_vel"], "cmd_vel"),
                          (["--only", "camera/rgb,odom", "--answer-stream", "odom"], "odom")):
        rc = main(["replay", str(path), "--lockstep", *extra, "--connect", "tcp/127.0.0.1:9", "--wait", "0.2"])
        err = capsys.readouterr().err
        assert rc == 2 and "Traceback" not in err, (extra, err)
        assert f"--only {answer}" in err and "answer stream" in err, (extra, err)


@pytest.mark.timeout(120)
def test_the_player_does_not_take_its_own_publications_for_answers(graph, tmp_path):
    """Even when a plan carries the answer stream (a caller that built one by hand), the player's own
    publications never count as the live answer."""
    msgs = [Recorded(s, d, t, t) for t, (s, d) in enumerate(
        x for k in (1, 2) for x in (("camera/rgb", _image(k)), ("cmd_vel", _twist(k))))]
    plan = lockstep_plan(msgs)
    assert [x.stream for f in plan.frames for x in f.messages] == ["camera/rgb", "cmd_vel"] * 2
    player = Player(graph.session(), ROBOT)
    try:
        player.play_lockstep(plan, threading.Event(), timeout_s=0.5)
    finally:
        player.close()
    assert (player.stats.answered, player.stats.timeouts) == (0, 2)


@pytest.mark.timeout(120)
def test_a_seq_restart_waits_for_answers_again(graph):
    """Two episodes in one file (seq 0, 1, then 0, 1 again): a live system that answers each seq
    only once answers the first episode; the second one's frames must wait (and time out) instead of
    going out on the first episode's answers."""
    msgs = [Recorded("camera/rgb", _image(k), t, t) for t, k in enumerate([0, 1, 0, 1])]
    plan = lockstep_plan(msgs)
    assert [f.seq for f in plan.frames] == [0, 1, 0, 1]
    live = _Answerer(graph, per_seq=1)
    player = Player(graph.session(), ROBOT)
    try:
        assert not player.wait_subscribers({"camera/rgb"}, 10)
        player.play_lockstep(plan, threading.Event(), timeout_s=0.5, resend_s=10.0)
    finally:
        player.close()
        live.close()
    assert (player.stats.answered, player.stats.timeouts) == (2, 2)


@pytest.mark.timeout(60)
def test_a_very_slow_timed_replay_waits_instead_of_overflowing(graph):
    """`--rate 1e-12` is a finite positive factor; a one-second gap is then 1e12 s, more than
    threading's waits take (OverflowError): the player waits in slices until stopped."""
    msgs = [Recorded("camera/rgb", _image(k), k * 1_000_000_000, 0) for k in range(2)]
    player = Player(graph.session(), ROBOT)
    stop = threading.Event()
    threading.Timer(0.3, stop.set).start()
    try:
        player.play_timed(timed_plan(msgs, rate=1e-12), stop)
    finally:
        player.close()
    assert player.stats.published == 1
