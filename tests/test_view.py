"""`ezreal view` (issue 15 item 3): the pure message -> Rerun mapping on hand-built messages, the
absolute heat scale, and `ezreal view --from run.mcap --save run.rrd` read back with Rerun's own
`rerun rrd print`: the image, the saliency levels, the grid, the path and the state timeline, with
as many time points as messages."""

from __future__ import annotations

import re
import subprocess
import sys
from collections import Counter
from pathlib import Path

import numpy as np
import pytest

rr = pytest.importorskip("rerun")

from ezreal.cli import main  # noqa: E402
from ezreal.recording.reader import read_all  # noqa: E402
from ezreal.recording.writer import BusMcapWriter  # noqa: E402
from ezreal.view import heat  # noqa: E402
from ezreal.view.scene import STATES, Scene, times  # noqa: E402
from shared import keys  # noqa: E402
from shared import messages as m  # noqa: E402
from shared.codec import encode  # noqa: E402

POSE = m.Pose(position=(1.0, 2.0, 0.0))


def _saliency(k: int) -> m.Saliency:
    fine = np.full((4, 6), 0.13, np.float32)
    fine[1, 2] = 0.9
    return m.Saliency(seq=k, stamp=k / 10, prompt="the water tower",
                      levels=[m.LevelSaliency(rows=4, cols=6, raw=fine),
                              m.LevelSaliency(rows=2, cols=3, raw=np.full((2, 3), 0.5, np.float32),
                                              fused=np.full((2, 3), 0.4, np.float32))])


def _target(k: int, visibility: str = "visible") -> m.TargetObservation:
    return m.TargetObservation(
        seq=k, stamp=k / 10, prompt="the water tower", visibility=visibility, direction_world=(1.0, 0.0, 0.0),
        bearing_world=0.0, bearing_camera=0.0, anchor=(1, 2), anchor_pixel=(40.0, 20.0), anchor_score=0.9,
        level_stats=[], descriptor=np.zeros(4, np.float32), encoder="compact", robot_pose=POSE,
        target_boxes=np.array([[32, 16, 48, 24]], np.int32), target_box_scores=np.array([0.9], np.float32),
        image_size=(96, 48))


def _state(k: int, state: str) -> m.PlannerState:
    return m.PlannerState(seq=k, stamp=k / 10, state=state, reason=f"why {k}", frontier=(3.0, 4.0), goal=None,
                          path=np.array([[0.0, 0.0], [1.0, 1.0], [2.0, 1.5]], np.float32))


def _grid(k: int) -> m.OccupancyGrid:
    cells = np.full((10, 20), -1, np.int8)
    cells[:, :10] = 0
    cells[5, 5] = 100
    return m.OccupancyGrid(seq=k, stamp=k / 10, resolution=0.2, origin=(-1.0, -2.0), cells=cells)


def test_heat_scale_is_absolute_not_min_max():
    dull = np.full((2, 2), 0.13)
    bright = np.array([[0.13, 0.98], [0.5, 0.5]])
    # 0.13 gets the same colour on a dull frame as on a bright one: no per-image rescale
    assert (heat.heat_rgba(dull)[0, 0] == heat.heat_rgba(bright)[0, 0]).all()
    assert heat.to_index(np.array([-1.0, 0.0, 0.5, 1.0, 7.0])).tolist() == [0, 0, 128, 255, 255]
    assert (heat.heat_rgba(dull)[0, 0, :3] != heat.LUT[255]).any()
    big = heat.heat_rgba(bright, size=(8, 4))  # tiles blown up to the pixels they cover, edges kept
    assert big.shape == (4, 8, 4) and (big[:2, 4:, :3] == heat.LUT[heat.to_index(np.array(0.98))]).all()
    assert heat.colorbar().shape == (20, 256, 3) and "absolute" in heat.scale_text()


def test_scene_maps_hand_built_messages_to_entities():
    scene = Scene()
    img = m.Image.from_array(np.zeros((48, 96, 3), np.uint8), seq=0, stamp=0.0)
    calls = dict(scene.entities("camera/rgb", img))
    assert isinstance(calls["camera/image"], rr.Image) and scene.image_size == (96, 48)

    sal = dict(scene.entities("perception/saliency", _saliency(0)))
    assert {"camera/saliency/L0/raw", "camera/saliency/L1/raw", "camera/saliency/L1/fused",
            "timeline/saliency_max/L0", "timeline/saliency_max/L1"} <= set(sal)
    assert "camera/saliency/L0/fused" not in sal  # level 0 has no fused scores

    t = dict(scene.entities("perception/target", _target(0)))
    assert isinstance(t["camera/anchor"], rr.Points2D) and isinstance(t["camera/target_boxes"], rr.Boxes2D)
    assert isinstance(t["world/rays"], rr.Arrows3D) and len(scene.rays) == 1
    occluded = dict(scene.entities("perception/target", _target(1, "occluded")))
    assert isinstance(occluded["camera/target_boxes"], rr.Clear)  # no anchor box when occluded
    assert "world/rays" not in occluded and len(scene.rays) == 1

    for k in range(3):
        scene.entities("odom", m.Odometry(seq=k, stamp=k / 10, pose=m.Pose(position=(0.5 * k, 0.0, 0.0))))
    assert scene.trail == [(0.0, 0.0), (0.5, 0.0), (1.0, 0.0)] and scene.robot_xy == (1.0, 0.0)

    h = dict(scene.entities("memory/heading", m.Heading(seq=2, source="fused", bearing_world=0.3, confidence=0.7,
                                                        target_xy=(10.0, 3.0), target_range_sigma_m=1.5)))
    assert {"timeline/heading_confidence", "world/heading", "world/target_estimate"} <= set(h)
    assert isinstance(h["world/keyframes"], rr.Clear)  # no keyframes yet: last picture's rays cleared
    rays = np.array([[0.0, 0.0, 0.1, 1.0], [2.0, 1.0, 0.2, 1.0], [4.0, 1.0, -0.5, 0.0]], np.float32)
    kf = dict(scene.entities("memory/heading", m.Heading(seq=3, source="fused", keyframe_rays=rays)))["world/keyframes"]
    assert isinstance(kf, rr.Arrows3D)
    origins = kf.origins.as_arrow_array().to_pylist()
    assert len(origins) == 3 and origins[1][:2] == [2.0, 1.0]  # one ray per keyframe, from where it was taken
    colours = kf.colors.as_arrow_array().to_pylist()
    assert colours[0] == colours[1] != colours[2]  # provisional drawn apart from committed

    assert isinstance(dict(scene.entities("planner/grid", _grid(0)))["world/grid"], rr.Mesh3D)
    first = dict(scene.entities("planner/state", _state(0, "ACTIVE_SEARCH")))
    assert {"timeline/state", "log/transitions", "world/path", "world/frontier"} <= set(first)
    assert isinstance(first["world/frontiers"], rr.Clear)  # the state carried no candidates
    many = _state(0, "ACTIVE_SEARCH").model_copy(update={"frontiers": np.array([[3.0, 4.0], [5.0, -1.0]], np.float32)})
    cand = dict(scene.entities("planner/state", many))["world/frontiers"]
    assert isinstance(cand, rr.Points3D) and len(cand.positions.as_arrow_array()) == 2
    assert isinstance(first["world/goal"], rr.Clear)
    again = dict(scene.entities("planner/state", _state(1, "ACTIVE_SEARCH")))
    assert "log/transitions" not in again  # only a change of state is a transition
    assert "log/transitions" in dict(scene.entities("planner/state", _state(2, "PURSUE")))

    ev = m.EpisodeEvent(seq=0, kind="start", robot_pose=POSE, target_position=(30.0, 5.0, 0.0), target_distance=29.0,
                        target_visible_px=0, target_visible_fraction=0.0)
    gt = dict(scene.entities("episode/events", ev))
    assert {"world/ground_truth/target", "world/ground_truth/bearing", "log/episode"} <= set(gt)
    assert dict(scene.entities("cmd_vel", m.Twist(linear=0.4, seq=2))).keys() == {
        "timeline/cmd_vel/linear", "timeline/cmd_vel/angular"}
    assert scene.entities("clock", m.Clock(step=3)) == []


def test_times_follow_the_stamps_and_count_messages():
    sim = {t.timeline: (t.kind, t.value) for t in times(7, _state(3, "PURSUE"))}
    assert sim == {"message": ("sequence", 7), "frame": ("sequence", 3), "sim_time": ("duration", 0.3)}
    wall = {t.timeline: (t.kind, t.value) for t in times(0, m.Twist(stamp=1.7e9))}
    assert wall == {"message": ("sequence", 0), "wall_time": ("timestamp", 1.7e9)}


def _rrd_rows(path: Path) -> tuple[Counter, str]:
    """Rows per entity of an .rrd, by Rerun's own reader (`rerun rrd print`), and its -vv listing."""
    cli = [str(Path(sys.executable).with_name("rerun")), "rrd", "print"]
    out = subprocess.run([*cli, str(path)], capture_output=True, text=True, timeout=120, check=True).stdout
    rows: Counter = Counter()
    for n, entity in re.findall(r"^Chunk\(\S+\) with (\d+) rows \([^)]*\) - (\S+) ", out, re.M):
        rows[entity] += int(n)
    headers = subprocess.run([*cli, "-vv", str(path)], capture_output=True, text=True, timeout=120,
                             check=True).stdout
    return rows, headers


def _check_rrd(rrd: Path, mcap: Path) -> Counter:
    msgs, _ = read_all(mcap)
    n = Counter(x.stream for x in msgs)
    rows, headers = _rrd_rows(rrd)
    assert rows["/camera/image"] == n["camera/rgb"] > 0, (rows, n)
    levels = sorted(e for e in rows if re.fullmatch(r"/camera/saliency/L\d+/raw", e))
    assert levels and all(rows[e] == n["perception/saliency"] for e in levels), (levels, rows)
    assert rows["/world/grid"] == n["planner/grid"] > 0
    assert rows["/timeline/state"] == n["planner/state"] > 0
    assert rows["/world/path"] == n["planner/state"]  # a path, or its clear, per state message
    assert "index_name: sim_time" in headers and "index_name: message" in headers
    return n


def test_view_from_a_hand_written_recording_saves_an_rrd(tmp_path):
    mcap, rrd = tmp_path / "run.mcap", tmp_path / "run.rrd"
    w = BusMcapWriter(mcap, robot="test")
    t = 1_000_000_000
    for k in range(5):
        for stream, msg in (("camera/rgb", m.Image.from_array(np.full((48, 96, 3), 9 * k, np.uint8), seq=k,
                                                              stamp=k / 10)),
                            ("perception/saliency", _saliency(k)), ("perception/target", _target(k)),
                            ("planner/grid", _grid(k)), ("planner/state", _state(k, STATES[k % 3])),
                            ("clock", m.Clock(step=k, stamp=k / 10))):
            t += 1_000_000
            w.write(stream, keys.stream("test", stream), encode(msg), t, round(msg.stamp * 1e9))
    w.write("cmd_vel", keys.stream("test", "cmd_vel"), b"\x00garbage", t + 1)  # malformed: skipped, counted
    w.close({})
    assert main(["view", "--from", str(mcap), "--save", str(rrd)]) == 0
    n = _check_rrd(rrd, mcap)
    assert n["planner/state"] == 5
    # --exclude leaves the images out and keeps everything else
    light = tmp_path / "light.rrd"
    assert main(["view", "--from", str(mcap), "--exclude", "camera/rgb,perception/saliency", "--save", str(light)]) == 0
    rows, _ = _rrd_rows(light)
    assert "/camera/image" not in rows and not any(e.startswith("/camera/saliency") for e in rows)
    assert rows["/world/grid"] == 5 and rows["/timeline/state"] == 5
    only = tmp_path / "only.rrd"
    assert main(["view", "--from", str(mcap), "--only", "planner/grid", "--save", str(only)]) == 0
    static = {"/__properties", "/world", "/timeline/state/legend", "/timeline/visibility/legend"}
    assert {e for e in _rrd_rows(only)[0] if not e.startswith("/scale")} - static == {"/world/grid"}
    assert main(["view", "--from", str(mcap), "--exclude", "camera/nope", "--save", str(light)]) == 2
    # --since / --until: only that stretch of stamps is logged (k = 2, 3 of stamps k / 10), plus, once
    # at its start, the state in force there (k = 1: tests/test_view_review_faults.py)
    late = tmp_path / "late.rrd"
    assert main(["view", "--from", str(mcap), "--since", "0.2", "--until", "0.3", "--save", str(late)]) == 0
    rows, _ = _rrd_rows(late)
    assert rows["/world/grid"] == rows["/timeline/state"] == rows["/camera/image"] == 1 + 2
    assert main(["view", "--from", str(mcap), "--since", "0.5", "--until", "0.1", "--save", str(late)]) == 2


@pytest.mark.slow
@pytest.mark.timeout(600)
def test_view_of_a_recorded_lockstep_episode(graph, tmp_path):
    pytest.importorskip("mujoco")
    from ezreal.recording.episode import record_episode

    ep = record_episode(graph, tmp_path / "episode.mcap", tmp_path / "a", sim_s=1.0)
    rrd = tmp_path / "episode.rrd"
    proc = subprocess.run([sys.executable, "-m", "ezreal.cli", "view", "--from", str(ep.path), "--save", str(rrd)],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    n = _check_rrd(rrd, ep.path)
    rows, _ = _rrd_rows(rrd)
    assert n["camera/rgb"] >= ep.frames
    assert rows["/timeline/cmd_vel/linear"] == n["cmd_vel"] and rows["/timeline/visibility"] == n["perception/target"]
    # the trail in segments (world/robot/trail/<k>): one segment re-logged per odom message
    assert sum(v for e, v in rows.items() if e.startswith("/world/robot/trail/")) == n["odom"]


def test_view_without_rerun_is_one_line_naming_the_extra(monkeypatch, capsys, tmp_path):
    monkeypatch.setitem(sys.modules, "rerun", None)  # import rerun -> ImportError, as where it is not installed
    assert main(["view", "--save", str(tmp_path / "x.rrd")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "pip install 'ezreal[view]'" in err and err.startswith("ezreal view:"), err


def test_view_of_a_file_that_is_not_mcap_is_one_line(tmp_path, capsys):
    bad = tmp_path / "x.mcap"
    bad.write_bytes(b"not an mcap file at all")
    assert main(["view", "--from", str(bad), "--save", str(tmp_path / "x.rrd")]) == 2
    assert "not an MCAP file" in capsys.readouterr().err


def test_live_mode_shows_what_the_bus_carries(graph, tmp_path):
    """Live: one subscriber on ezreal/<robot>/** (loopback graph), every message logged."""
    import threading

    from ezreal.view.sink import Viewer, live, open_stream
    from shared.testing import wait_for

    rec, _ = open_stream(save=tmp_path / "live.rrd")
    viewer = Viewer(rec)
    stop = threading.Event()
    result: dict = {}
    worker = threading.Thread(target=lambda: result.update(live(graph.session(), "test", viewer, stop, 30.0)))
    pub_session = graph.session()
    pubs = {s: pub_session.declare_publisher(keys.stream("test", s)) for s in ("planner/state", "planner/grid")}
    worker.start()
    try:
        def send() -> bool:
            pubs["planner/state"].put(encode(_state(0, "PURSUE")))
            pubs["planner/grid"].put(encode(_grid(0)))
            return viewer.counts["planner/state"] >= 1
        assert wait_for(send, 15, 0.2)
    finally:
        stop.set()
        worker.join(10)
        rec.flush()
        rec.disconnect()
    assert not worker.is_alive() and result["by_stream"]["planner/state"] >= 1
    rows, _ = _rrd_rows(tmp_path / "live.rrd")
    assert rows["/timeline/state"] == result["by_stream"]["planner/state"]


def test_web_mode_hosts_a_grpc_server_on_the_asked_port():
    """`ezreal view --web` raised TypeError with rerun-sdk 0.46.1 (its GrpcServerSink takes `port`,
    not `grpc_port`): the web mode had never run."""
    from ezreal.view.sink import open_stream
    from shared.testing import free_port

    grpc_port, web_port = free_port(), free_port()
    rec, url = open_stream(web=True, web_port=web_port, grpc_port=grpc_port)
    try:
        assert url is not None and f":{grpc_port}/" in url, url
    finally:
        rec.disconnect()
