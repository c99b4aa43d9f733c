"""Faults found in review of `ezreal record` (ezreal/recording/), each pinned by a test that failed
before its fix: the recorder closing its file under the writer thread, and seq-less Scout odometry
put on frame 0 of a lockstep plan."""

from __future__ import annotations

import time

import numpy as np
import pytest

from ezreal.recording.reader import Recorded, read_all
from ezreal.recording.recorder import Recorder
from ezreal.recording.schedule import lockstep_plan
from shared import keys
from shared import messages as m
from shared.codec import encode
from shared.testing import wait_for

SLOW_WRITE_S = 0.3


def _odom(k: int) -> bytes:
    return encode(m.Odometry(seq=k, stamp=k / 10, pose=m.Pose(position=(0.1 * k, 0.0, 0.0))))


@pytest.mark.timeout(60)
def test_stop_past_its_timeout_never_closes_the_file_under_a_write(graph, tmp_path):
    """A writer slower than stop()'s timeout (a slow disk): the file used to be closed while the
    writer thread was mid-write, the queue's rest vanished uncounted (received != written +
    dropped) and the thread wrote after close. Now what is queued is a counted drop, the write in
    progress ends first, then the file is finished."""
    path = tmp_path / "slow.mcap"
    rec = Recorder(graph.session(), "test", path)
    real_write = rec.writer.write

    def slow_write(*args, **kwargs) -> None:
        time.sleep(SLOW_WRITE_S)
        real_write(*args, **kwargs)

    rec.writer.write = slow_write  # type: ignore[method-assign]
    pub = graph.session().declare_publisher(keys.stream("test", "odom"))
    try:
        assert wait_for(lambda: pub.matching_status.matching, 20)
        for k in range(10):
            pub.put(_odom(k))
        assert wait_for(lambda: rec.received == 10, 20)
    finally:
        stats = rec.stop(timeout=0.5)  # 10 writes of 0.3 s: cut after 0.5 s
        pub.undeclare()
    assert stats["write_error"] is None, stats
    assert stats["received"] == stats["written"] + stats["dropped"], stats  # nothing lost uncounted
    assert stats["dropped"] > 0 and not rec._thread.is_alive()
    msgs, scan = read_all(path)
    assert scan.complete and len(msgs) == stats["written"]  # finished after the last write, not before


@pytest.mark.timeout(60)
def test_stop_within_its_timeout_drains_every_queued_message(graph, tmp_path):
    """The ordinary stop: every received message is in the finished file (the drain before close)."""
    path = tmp_path / "drain.mcap"
    rec = Recorder(graph.session(), "test", path)
    real_write = rec.writer.write
    rec.writer.write = lambda *a, **k: (time.sleep(0.02), real_write(*a, **k))  # type: ignore[method-assign]
    pub = graph.session().declare_publisher(keys.stream("test", "odom"))
    try:
        assert wait_for(lambda: pub.matching_status.matching, 20)
        for k in range(20):
            pub.put(_odom(k))
        assert wait_for(lambda: rec.received == 20, 20)
    finally:
        stats = rec.stop(timeout=30)
        pub.undeclare()
    assert stats["written"] == 20 and stats["dropped"] == 0 and stats["write_error"] is None
    assert [x.data for x in read_all(path)[0]] == [_odom(k) for k in range(20)]


def test_lockstep_plan_places_seq_less_scout_odometry_where_it_arrived():
    """The Scout driver leaves Odometry.seq at its default 0: every sample joined frame 0 of the plan
    (and went out with it). A stream that keeps saying 0 with new stamps has no seq: its messages
    join the frame they arrived in, like camera/info."""
    def rec(stream: str, data: bytes, t: int) -> Recorded:
        return Recorded(stream, data, t, t)

    def image(k: int) -> bytes:
        return encode(m.Image.from_array(np.full((4, 6, 3), k, np.uint8), seq=k, stamp=k / 10))

    def scout_odom(stamp: float) -> bytes:  # as services/base_driver/scout/node.py builds it: no seq
        return encode(m.Odometry(stamp=stamp, pose=m.Pose(position=(stamp, 0.0, 0.0))))

    msgs = [rec("camera/rgb", image(0), 1), rec("odom", scout_odom(0.01), 2),
            rec("camera/rgb", image(1), 3), rec("odom", scout_odom(0.11), 4), rec("odom", scout_odom(0.15), 5),
            rec("camera/rgb", image(2), 6), rec("odom", scout_odom(0.21), 7)]
    plan = lockstep_plan(msgs)
    assert [[x.log_time_ns for x in f.messages] for f in plan.frames] == [[1, 2], [3, 4, 5], [6, 7]]
    # a simulator's numbered odometry still joins its frame by seq, and a re-sent frame 0 stays frame 0
    sim = [rec("camera/rgb", image(0), 1), rec("odom", _odom(0), 2), rec("camera/rgb", image(1), 3),
           rec("odom", _odom(1), 4)]
    assert [[x.log_time_ns for x in f.messages] for f in lockstep_plan(sim).frames] == [[1, 2], [3, 4]]
