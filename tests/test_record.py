"""`ezreal record` / `ezreal replay` (issue 15): MCAP files written and read back byte for byte, a
recorder killed with SIGKILL leaves a readable file, and record -> replay -> record is bit-exact."""

from __future__ import annotations

import io
import json
import signal
import subprocess
import sys
import threading
import time

import msgpack
import numpy as np
import pytest

from ezreal.recording.reader import iter_recorded, read_all, summarize
from ezreal.recording.recorder import Recorder
from ezreal.recording.schedule import lockstep_plan, select, timed_plan
from ezreal.recording.writer import BusMcapWriter
from shared import keys
from shared import messages as m
from shared.codec import encode
from shared.testing import wait_for


def _odom(k: int, stamp: float) -> bytes:
    return encode(m.Odometry(seq=k, stamp=stamp, frame_id="odom", pose=m.Pose(position=(0.1 * k, 0.0, 0.0))))


def _image(k: int) -> bytes:
    return encode(m.Image.from_array(np.full((8, 12, 3), k, np.uint8), seq=k, stamp=k / 10))


def test_writer_and_reader_round_trip_bytes_schemas_and_times(tmp_path):
    path = tmp_path / "a.mcap"
    w = BusMcapWriter(path, robot="test", chunk_bytes=200)
    sent = []
    for k in range(20):
        for stream, data in (("camera/rgb", _image(k)), ("odom", _odom(k, k / 10))):
            w.write(stream, keys.stream("test", stream), data, 1_000_000_000 + k * 100_000_000, k * 100_000_000)
            sent.append((stream, data))
    w.write("cmd_vel", "ezreal/test/cmd_vel", b"\x00garbage", 3_000_000_000)  # recorded as it was
    sent.append(("cmd_vel", b"\x00garbage"))
    w.close({"malformed": {"not msgpack": 1}})
    msgs, scan = read_all(path)
    assert [(x.stream, x.data) for x in msgs] == sent
    assert scan.complete and scan.stop is None and w.chunks > 5
    assert msgs[1].log_time_ns == 1_000_000_000 and msgs[3].publish_time_ns == 100_000_000
    assert msgs[-1].publish_time_ns == 3_000_000_000  # no stamp: the receive time
    rgb = next(c for c in scan.channels.values() if c.topic == "camera/rgb")
    assert rgb.message_encoding == "msgpack" and rgb.metadata["schema_version"] == "1"
    schema = json.loads(scan.schemas[rgb.schema_id].data)
    assert scan.schemas[rgb.schema_id].encoding == "jsonschema" and "data" in schema["properties"]
    assert schema["x-ezreal-schema-version"] == 1
    info = summarize(path)
    counts = {c["stream"]: c["count"] for c in info["channels"]}
    assert counts == {"camera/rgb": 20, "odom": 20, "cmd_vel": 1}
    odom = next(c for c in info["channels"] if c["stream"] == "odom")
    assert odom["rate_hz"] == pytest.approx(10.0) and info["recorder"]["malformed"] == {"not msgpack": 1}
    # mcap's own seeking reader uses the summary and index of a finished file
    from mcap.reader import make_reader

    with open(path, "rb") as f:
        reader = make_reader(f)
        assert reader.get_summary().statistics.message_count == 41
        assert [msg.data for _, _, msg in reader.iter_messages(topics=["odom"])] == [d for s, d in sent if s == "odom"]


def test_lockstep_plan_cuts_frames_at_images_and_leaves_out_resent_frames():
    def rec(stream, data, t):
        from ezreal.recording.reader import Recorded

        return Recorded(stream, data, t, t)

    goal = encode(m.Goal(prompt="the tower"))
    msgs = [rec("goal", goal, 0), rec("camera/rgb", _image(0), 1), rec("odom", _odom(0, 0), 2),
            rec("camera/rgb", _image(0), 3), rec("odom", _odom(0, 0), 4),  # re-sent while waiting
            rec("camera/rgb", _image(1), 5), rec("odom", _odom(1, 0.1), 6), rec("cmd_vel", b"x", 7)]
    plan = lockstep_plan(select(msgs, exclude=["cmd_vel"]))
    assert [x.stream for x in plan.prelude] == ["goal"]
    assert [(f.seq, [x.log_time_ns for x in f.messages]) for f in plan.frames] == [(0, [1, 2]), (1, [5, 6])]
    assert plan.resent_left_out == 2
    # odom and clock travel at a higher priority than images: clock 1 may come before image 1
    clock = [encode(m.Clock(stamp=k / 10, step=k)) for k in range(2)]
    early = [rec("camera/rgb", _image(0), 1), rec("clock", clock[0], 2), rec("clock", clock[1], 3),
             rec("camera/info", b"i", 4), rec("camera/rgb", _image(1), 5)]
    plan = lockstep_plan(early)
    assert [[x.log_time_ns for x in f.messages] for f in plan.frames] == [[1, 2, 4], [5, 3]]
    timed = timed_plan(msgs, rate=2.0)
    assert [p.at_s for p in timed][:3] == [0.0, 0.5e-9, 1e-9]


def _ezreal(*args: str) -> list[str]:
    return [sys.executable, "-m", "ezreal.cli", *args]


@pytest.mark.timeout(120)
def test_a_recorder_killed_with_sigkill_leaves_a_readable_file_with_every_chunk(graph, tmp_path):
    from mcap.records import Footer, Message
    from mcap.stream_reader import StreamReader

    path = tmp_path / "killed.mcap"
    proc = subprocess.Popen(_ezreal("record", "--robot", "test", "--profile", "test", "--connect", graph.endpoint,
                                    "--out", str(path), "--flush", "0.2", "--wait", "30"),
                            stderr=subprocess.PIPE, text=True)
    try:
        assert "recording" in proc.stderr.readline()
        s = graph.session()
        pub = s.declare_publisher(keys.stream("test", "odom"))
        assert wait_for(lambda: pub.matching_status.matching, 20)
        for k in range(60):
            pub.put(_odom(k, k * 0.01))
            time.sleep(0.01)
        time.sleep(1.0)  # > 2 flush periods: every message is in a chunk on disk
        before = path.read_bytes()
        proc.send_signal(signal.SIGKILL)
        proc.wait(10)
    finally:
        proc.kill()
        proc.stderr.close()

    def messages(data: bytes) -> tuple[list[bytes], bool, bool]:
        got, footer, cut = [], False, False
        try:
            for r in StreamReader(io.BytesIO(data), skip_magic=False).records:
                if isinstance(r, Message):
                    got.append(r.data)
                footer |= isinstance(r, Footer)
        except Exception:
            cut = True
        return got, footer, cut

    after = path.read_bytes()
    assert after.startswith(before)
    got, footer, _ = messages(after)
    assert not footer  # killed: no summary, no footer
    assert got == [_odom(k, k * 0.01) for k in range(60)]
    assert messages(before)[0] == got  # every chunk written before the kill reads back whole
    info = summarize(path)  # and ours says so
    assert not info["complete"] and info["messages"] == 60


def _publish_mixed(session, n: int) -> list[tuple[str, bytes]]:
    pubs = {s: session.declare_publisher(keys.stream("test", s)) for s in ("camera/rgb", "odom", "cmd_vel", "goal")}
    assert wait_for(lambda: all(p.matching_status.matching for p in pubs.values()), 20)
    sent = []
    for k in range(n):
        for s, data in (("camera/rgb", _image(k)), ("odom", _odom(k, k / 10)),
                        ("cmd_vel", encode(m.Twist(linear=0.1 * (k % 5), seq=k)))):
            pubs[s].put(data)
            sent.append((s, data))
        if k == 3:
            bad = msgpack.packb(["Goal", 1, "no fields"])  # malformed: recorded and counted, never fatal
            pubs["goal"].put(bad)
            sent.append(("goal", bad))
        time.sleep(0.01)
    return sent


@pytest.mark.timeout(120)
def test_record_replay_record_is_bit_exact(graph, tmp_path):
    from ezreal.recording.player import Player

    a_path, b_path = tmp_path / "a.mcap", tmp_path / "b.mcap"
    rec_a = Recorder(graph.session(), "test", a_path)
    sent = _publish_mixed(graph.session(), 15)
    assert wait_for(lambda: rec_a.written == len(sent), 10)
    stats_a = rec_a.stop()
    assert stats_a["malformed"] == {"bad envelope": 1} and stats_a["dropped"] == 0
    a, scan_a = read_all(a_path)
    assert scan_a.complete and sorted(x.data for x in a) == sorted(d for _, d in sent)
    for s in ("camera/rgb", "odom", "cmd_vel"):  # one key: the bus's order
        assert [x.data for x in a if x.stream == s] == [d for t, d in sent if t == s]

    rec_b = Recorder(graph.session(), "test", b_path)
    player = Player(graph.session(), "test")
    try:
        assert not player.wait_subscribers({x.stream for x in a}, 20)
        player.play_timed(timed_plan(a, rate=2.0), threading.Event())
        assert wait_for(lambda: rec_b.written == len(a), 10)
    finally:
        player.close()
        rec_b.stop()
    b = list(iter_recorded(b_path))
    assert [(x.stream, x.data) for x in b] == [(x.stream, x.data) for x in a]
    gaps_a = np.diff([x.log_time_ns for x in a]) / 1e9
    gaps_b = np.diff([x.log_time_ns for x in b]) / 1e9
    assert abs(gaps_b.sum() - gaps_a.sum() / 2) < 0.25  # rate 2: half the time


def test_recording_an_unknown_file_is_a_one_line_error(tmp_path, capsys):
    from ezreal.cli import main

    bad = tmp_path / "x.mcap"
    bad.write_bytes(b"not mcap at all")
    assert main(["record", "info", str(bad)]) == 2
    assert "not an MCAP file" in capsys.readouterr().err
