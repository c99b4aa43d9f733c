"""Faults found in review of `ezreal view` (ezreal/view/, ezreal/commands/view.py), each pinned by a
test that failed before its fix. Most run the Viewer on a FakeRec: a recording stream that keeps
every log call with the times in force (sticky, as Rerun's set_time is), so "what the view shows at
time t" is a latest-at query over its rows."""

from __future__ import annotations

import signal
import socket
import threading
import time
from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np
import pytest

rr = pytest.importorskip("rerun")

from ezreal.cli import main  # noqa: E402
from ezreal.recording.writer import BusMcapWriter  # noqa: E402
from ezreal.view.scene import Scene  # noqa: E402
from shared import keys  # noqa: E402
from shared import messages as m  # noqa: E402
from shared.codec import encode  # noqa: E402
from shared.testing import free_port, wait_for  # noqa: E402

MB = 1024 * 1024


class FakeRec:
    """The part of rr.RecordingStream the Viewer calls; rows are (entity, archetype, times or None)."""

    def __init__(self) -> None:
        self.now: dict[str, float | int] = {}
        self.rows: list[tuple[str, Any, dict | None]] = []

    def set_time(self, timeline: str, **kind_value: float | int) -> None:
        (value,) = kind_value.values()
        self.now[timeline] = value

    def reset_time(self) -> None:
        self.now = {}

    def log(self, entity: str, archetype: Any, static: bool = False) -> None:
        self.rows.append((entity, archetype, None if static else dict(self.now)))


def _content(archetype: Any) -> list:
    return [(str(b.component_descriptor()), b.as_arrow_array().to_pylist()) for b in archetype.as_component_batches()]


def _view_at(rec: FakeRec, t: float, timeline: str = "sim_time") -> dict[str, list]:
    """What the view shows at `t`: per entity its latest row at or before t (for log/ text events,
    every row up to t), as component contents."""
    seen: dict[str, list] = {}
    for entity, arch, when in rec.rows:
        if when is None or when.get(timeline, float("inf")) > t:
            continue
        if entity.startswith("log/"):
            seen.setdefault(entity, []).append(_content(arch))
        else:
            seen[entity] = [_content(arch)]
    return seen


def _feed(viewer: Any, items: list[tuple[str, m.Message]]) -> None:
    for stream, msg in items:
        viewer.feed(stream, encode(msg))
    getattr(viewer, "finish", lambda: None)()  # the end of the source (a Viewer before the fix had none)


def _odom(k: int, stamp: float | None = None) -> m.Odometry:
    return m.Odometry(seq=k, stamp=k / 10 if stamp is None else stamp, pose=m.Pose(position=(0.5 * k, 0.1 * k, 0.0)))


def _target(k: int, visibility: str) -> m.TargetObservation:
    return m.TargetObservation(
        seq=k, stamp=k / 10, prompt="the water tower", visibility=visibility, direction_world=(1.0, 0.0, 0.0),
        bearing_world=0.1 * k, bearing_camera=0.0, anchor=(1, 2), anchor_pixel=(40.0, 20.0), anchor_score=0.9,
        level_stats=[], descriptor=np.zeros(4, np.float32), encoder="compact",
        robot_pose=m.Pose(position=(0.5 * k, 0.0, 0.0)), target_boxes=np.array([[32, 16, 48, 24]], np.int32),
        target_box_scores=np.array([0.9], np.float32), image_size=(96, 48))


def _trail_points(calls: list) -> int:
    return sum(len(strip) for entity, arch in calls if entity.startswith("world/robot/trail")
               and isinstance(arch, rr.LineStrips3D) for strip in arch.strips.as_arrow_array().to_pylist())


def _mcap(path: Path, n: int = 5) -> Path:
    w = BusMcapWriter(path, robot="test")
    for k in range(n):
        w.write("odom", keys.stream("test", "odom"), encode(_odom(k)), 1_000_000_000 + k, round(k / 10 * 1e9))
    w.close({})
    return path


# --- 2: the trail ------------------------------------------------------------------------------

def test_trail_points_logged_grow_linearly_with_odometry_messages():
    """The whole trail was re-logged per odometry message: 1000 messages logged 500500 points."""
    def logged(n: int) -> int:
        scene = Scene()
        return sum(_trail_points(scene.entities("odom", _odom(k))) for k in range(n))

    half, full = logged(500), logged(1000)
    assert full <= 70 * 1000, full            # a bounded number of points per message
    assert full / half < 2.2, (half, full)    # linear: twice the messages, twice the points


def test_the_incremental_trail_still_draws_every_point_in_order(monkeypatch):
    from ezreal.view import scene as scene_mod
    from ezreal.view.sink import Viewer

    rec = FakeRec()
    _feed(Viewer(rec), [("odom", _odom(k)) for k in range(150)])
    shown = _view_at(rec, 1e9)
    segments = sorted((e for e in shown if e.startswith("world/robot/trail/")), key=lambda e: int(e.rsplit("/", 1)[1]))
    points: list = []
    for e in segments:
        strip = dict(shown[e][0])["LineStrips3D:strips"][0]
        points += strip[1:] if points else strip  # each segment starts at the last point of the one before
        assert not points[:-len(strip)] or points[-len(strip)] == strip[0]
    assert [p[:2] for p in points] == [[0.5 * k, pytest.approx(0.1 * k)] for k in range(150)]
    # past TRAIL_MAX points the oldest segment is cleared: the trail on screen stays bounded
    monkeypatch.setattr(scene_mod, "TRAIL_MAX", 128)
    rec = FakeRec()
    _feed(Viewer(rec), [("odom", _odom(k)) for k in range(64 * 4 + 1)])
    shown = _view_at(rec, 1e9)
    assert dict(shown["world/robot/trail/0"][0]) == {"Clear:is_recursive": [False]}
    assert "LineStrips3D:strips" in dict(shown["world/robot/trail/3"][0])


# --- 3: sink set-up errors ---------------------------------------------------------------------

def _one_line_error(capsys: pytest.CaptureFixture) -> str:
    err = capsys.readouterr().err.strip()
    lines = [x for x in err.splitlines() if x.startswith("ezreal view:")]
    assert len(lines) == 1 and "Traceback" not in err, err
    return lines[0]


def test_a_save_folder_that_does_not_exist_is_one_line(tmp_path, capsys):
    mcap = _mcap(tmp_path / "run.mcap")
    assert main(["view", "--from", str(mcap), "--save", str(tmp_path / "nope" / "x.rrd")]) == 2
    assert "--save" in _one_line_error(capsys)
    (tmp_path / "afile").write_text("")
    assert main(["view", "--from", str(mcap), "--save", str(tmp_path / "afile" / "x.rrd")]) == 2
    assert "--save" in _one_line_error(capsys)


def test_a_save_folder_that_is_not_writable_is_one_line(tmp_path, capsys, monkeypatch):
    """Root may write anywhere: the test stands in os.access's answer for a read-only folder."""
    import os

    mcap = _mcap(tmp_path / "run.mcap")
    real = os.access
    monkeypatch.setattr(os, "access", lambda p, mode, **k: False if Path(p) == tmp_path / "ro" else real(p, mode, **k))
    (tmp_path / "ro").mkdir()
    assert main(["view", "--from", str(mcap), "--save", str(tmp_path / "ro" / "x.rrd")]) == 2
    assert "--save" in (line := _one_line_error(capsys)) and "not writable" in line


def test_rerun_refusing_the_file_is_a_sink_error_naming_save(tmp_path):
    """Past the command's own checks (a folder gone in between): Rerun's RuntimeError names --save."""
    from ezreal.view.sink import SinkError, open_stream

    (tmp_path / "afile").write_text("")
    with pytest.raises(SinkError, match="--save"):
        open_stream(save=tmp_path / "afile" / "x.rrd")


def test_an_out_of_range_port_is_argparse_one_line(tmp_path, capsys):
    mcap = _mcap(tmp_path / "run.mcap")
    assert main(["view", "--from", str(mcap), "--web", "--web-port", "70000"]) == 2
    assert "--web-port" in _one_line_error(capsys)


@pytest.mark.timeout(60)
def test_ports_in_use_are_one_line_naming_the_flag(tmp_path, capsys):
    mcap = _mcap(tmp_path / "run.mcap")
    with socket.socket() as busy:
        busy.bind(("0.0.0.0", 0))
        busy.listen()
        port = busy.getsockname()[1]
        assert main(["view", "--from", str(mcap), "--web", "--grpc-port", str(port)]) == 2
        line = _one_line_error(capsys)
        assert f"--grpc-port {port}" in line and "in use" in line, line
        assert main(["view", "--from", str(mcap), "--web", "--grpc-port", str(free_port()),
                     "--web-port", str(port)]) == 2
        line = _one_line_error(capsys)
        assert f"--web-port {port}" in line and "in use" in line, line


def test_no_viewer_to_spawn_is_one_line(tmp_path, capsys, monkeypatch):
    with socket.socket() as probe:
        if probe.connect_ex(("127.0.0.1", 9876)) == 0:
            pytest.skip("something listens on Rerun's port 9876: spawn() would connect to it")
    mcap = _mcap(tmp_path / "run.mcap")
    monkeypatch.setenv("PATH", str(tmp_path))  # no `rerun` executable to spawn
    assert main(["view", "--from", str(mcap)]) == 2
    assert "Rerun viewer" in _one_line_error(capsys)


# --- 4: Ctrl-C during --from -----------------------------------------------------------------------

@pytest.mark.timeout(120)
def test_ctrl_c_stops_a_conversion_promptly_and_exits_130(tmp_path, monkeypatch):
    from ezreal.view import sink

    mcap, rrd = _mcap(tmp_path / "run.mcap", 300), tmp_path / "run.rrd"
    fed: list[str] = []
    real_feed = sink.Viewer.feed

    def feed(self: Any, stream: str, data: bytes) -> None:
        fed.append(stream)
        if len(fed) == 5:
            signal.raise_signal(signal.SIGINT)  # Ctrl-C, in the middle of the conversion
        real_feed(self, stream, data)

    monkeypatch.setattr(sink.Viewer, "feed", feed)
    before = signal.getsignal(signal.SIGINT)
    try:
        rc = main(["view", "--from", str(mcap), "--save", str(rrd)])
    finally:
        after = signal.getsignal(signal.SIGINT)
        signal.signal(signal.SIGINT, before)
    assert rc == 130 and len(fed) <= 6, (rc, len(fed))
    assert after is before  # the command's handlers were put back
    assert rrd.stat().st_size > 0  # the output was flushed and closed


# --- 5: the heading arrow --------------------------------------------------------------------------

def test_a_heading_without_a_target_clears_the_arrow():
    scene = Scene()
    scene.entities("odom", _odom(1))
    shown = dict(scene.entities("memory/heading", m.Heading(seq=1, source="fused", bearing_world=0.3, confidence=0.7)))
    assert isinstance(shown["world/heading"], rr.Arrows3D)
    gone = dict(scene.entities("memory/heading", m.Heading(seq=2, source="none")))
    assert isinstance(gone["world/heading"], rr.Clear)


# --- 6: --since ------------------------------------------------------------------------------------

def _episode() -> list[tuple[str, m.Message]]:
    rays = np.array([[0.0, 0.0, 0.1, 1.0], [1.0, 0.0, 0.2, 0.0]], np.float32)
    out: list[tuple[str, m.Message]] = [
        ("goal", m.Goal(prompt="the water tower", episode_id="e1")),
        ("planner/grid", m.OccupancyGrid(seq=0, stamp=0.0, resolution=0.5, origin=(-1.0, -1.0),
                                         cells=np.zeros((4, 4), np.int8))),
        ("planner/state", m.PlannerState(seq=0, stamp=0.0, state="ACTIVE_SEARCH", reason="start")),
    ]
    for k in range(10):
        out.append(("odom", _odom(k)))
        out.append(("perception/target", _target(k, "visible" if k < 3 else "occluded")))
        if k < 4:
            out.append(("memory/heading", m.Heading(seq=k, stamp=k / 10, source="fused", bearing_world=0.2,
                                                    confidence=0.8, keyframe_rays=rays, target_xy=(9.0, 1.0))))
        if k == 3:
            out.append(("planner/state", m.PlannerState(seq=k, stamp=k / 10, state="PURSUE", reason="seen",
                                                        goal=(9.0, 1.0))))
    return out


def test_since_shows_at_its_start_what_a_full_view_shows_there():
    """Sightings' rays (visible only before the window), the goal, the transitions and the grid
    were missing from a --since view: the state in force at the window's start was never logged."""
    from ezreal.view.sink import Viewer

    since = 0.45
    full, late = FakeRec(), FakeRec()
    _feed(Viewer(full), _episode())
    viewer = Viewer(late, since=since)
    _feed(viewer, _episode())
    want, got = _view_at(full, since), _view_at(late, since)
    assert {"world/rays", "world/grid", "log/goal", "log/transitions", "world/keyframes"} <= set(want)
    assert got == want
    assert all(when["sim_time"] >= since for _, _, when in late.rows if when and "sim_time" in when)
    assert viewer.stats()["restored"] > 0
    assert _view_at(full, 0.9) == _view_at(late, 0.9)  # and the window itself is the same


# --- 7: the live queue -----------------------------------------------------------------------------

class _SlowViewer:
    """Blocks on its first image until released, as a viewer busy with a large frame would."""

    def __init__(self) -> None:
        self.release = threading.Event()
        self.counts: Counter = Counter()

    def feed(self, stream: str, data: bytes) -> None:
        if stream == "camera/rgb" and not self.counts[stream]:
            self.release.wait(30)
        self.counts[stream] += 1

    def finish(self) -> None:
        pass

    def stats(self) -> dict:
        return {"logged": sum(self.counts.values()), "by_stream": dict(self.counts)}


@pytest.mark.timeout(120)
def test_a_burst_of_images_is_bounded_in_bytes_and_small_messages_all_arrive(graph, monkeypatch):
    """The live queue was bounded by count only (1000 messages: a gigabyte of images). Bounded by
    bytes now, dropping the oldest images, while odometry in the same burst all gets through."""
    import zenoh

    from ezreal.view import sink
    from ezreal.view.sink import live

    monkeypatch.setattr(sink, "LIVE_QUEUE_BYTES", 4 * MB, raising=False)
    viewer, stop, result = _SlowViewer(), threading.Event(), {}
    worker = threading.Thread(target=lambda: result.update(live(graph.session(), "test", viewer, stop, 60.0)))
    pub_session = graph.session()
    pubs = {s: pub_session.declare_publisher(keys.stream("test", s), congestion_control=zenoh.CongestionControl.BLOCK)
            for s in ("camera/rgb", "odom", "clock")}
    seen = Counter()
    counter = graph.session().declare_subscriber(keys.all_streams("test"),
                                                 lambda s: seen.update([str(s.key_expr).rsplit("/", 1)[-1]]))
    worker.start()
    try:
        assert wait_for(lambda: pubs["clock"].put(b"probe") or viewer.counts["clock"] > 0, 20, 0.1)
        image = bytes(1 * MB)
        for k in range(30):
            pubs["camera/rgb"].put(image)
            pubs["odom"].put(encode(_odom(k)))
        assert wait_for(lambda: seen["rgb"] == 30 and seen["odom"] == 30, 30)
        time.sleep(0.5)  # the viewer's own subscriber has them too
        viewer.release.set()
        assert wait_for(lambda: viewer.counts["odom"] == 30, 30), viewer.counts
    finally:
        viewer.release.set()
        stop.set()
        worker.join(20)
        counter.undeclare()
    assert not worker.is_alive()
    assert result["dropped"].get("camera/rgb", 0) >= 20, result
    assert "odom" not in result["dropped"] and viewer.counts["camera/rgb"] + result["dropped"]["camera/rgb"] == 30
    assert result["queue_peak_bytes"] <= 4 * MB + 64 * 1024, result


def test_live_queue_keeps_arrival_order_and_drops_the_oldest_of_each_lane():
    from ezreal.view.sink import LiveQueue

    q = LiveQueue(max_bytes=3 * 100 + 10, max_small=2, small_bytes=100)  # 3 images and the small ones
    for i in range(6):
        q.put("camera/rgb", bytes([i]) * 100)
        q.put("odom", bytes([i]))
    got = []
    while (item := q.get()) is not None:
        got.append((item[0], item[1][0]))
    assert got == [("camera/rgb", 3), ("camera/rgb", 4), ("odom", 4), ("camera/rgb", 5), ("odom", 5)]
    assert q.dropped == {"camera/rgb": 3, "odom": 4} and q.bytes == 0


# --- 8: seq-less odometry on the frame timeline ------------------------------------------------------

def test_seq_less_scout_odometry_is_placed_by_its_stamp_not_on_frame_0():
    """Scout odometry leaves seq at 0: every sample was logged at frame 0."""
    from ezreal.view.sink import Viewer

    rec = FakeRec()
    items: list[tuple[str, m.Message]] = []
    for k in range(4):
        items.append(("camera/rgb", m.Image.from_array(np.zeros((4, 6, 3), np.uint8), seq=k, stamp=k / 10)))
        # as services/base_driver/scout/node.py builds it: no seq
        items.append(("odom", m.Odometry(stamp=k / 10 + 0.05, pose=m.Pose(position=(float(k), 0.0, 0.0)))))
    items.append(("cmd_vel", m.Twist(stamp=0.27, linear=0.3)))  # seq None: by its stamp too
    _feed(Viewer(rec), items)
    frames = {e: [w.get("frame") for x, _, w in rec.rows if x == e and w] for e in ("world/robot/pose",
                                                                                  "timeline/cmd_vel/linear")}
    assert frames["world/robot/pose"] == [0, 1, 2, 3], frames
    assert frames["timeline/cmd_vel/linear"] == [2], frames
