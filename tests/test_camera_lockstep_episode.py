"""Issue 14, build item 6: the camera service fed by the simulator's renderings through the `folder`
source drives the same episode as the simulator's own camera (same decisions on the same frames).

A short lockstep episode is recorded with the simulated driver; its camera frames (rgb, depth, the
recorded stamps) are written into a folder in the camera service's format. The camera service plays
that folder in lockstep (camera.folder.lockstep: frame k+1 only after the cmd_vel answering frame k),
the recorded odometry and clock of frame k follow each camera/rgb k it publishes (as the simulator
sends them), and fresh perception + memory + planner must give the recording's perception/target
(except its wall-time latency) and cmd_vel, byte for byte, for every frame: lockstep makes the loop
deterministic, so a difference is the camera service publishing something the simulator did not.
"""

from __future__ import annotations

import queue
import threading

import numpy as np
import pytest

from ezreal.recording.envelope import look
from ezreal.recording.episode import LOCKSTEP_INPUTS, SERVICES, alive, record_episode, start_services
from ezreal.recording.player import Player
from ezreal.recording.reader import Recorded, read_all
from ezreal.recording.recorder import Recorder
from ezreal.recording.schedule import lockstep_plan, select
from services.camera.config import FolderSettings, load_camera_config
from services.camera.frames import CameraModel
from services.camera.node import CameraNode
from services.camera.sources import make_source
from services.camera.sources.folder import write_frame, write_model
from shared import keys
from shared import messages as m
from shared.codec import decode
from shared.config import load_config
from shared.testing import wait_for

pytest.importorskip("mujoco")

ROBOT = "test"
SIM_S = 1.5  # 16 frames at 10 Hz, as the recorded-replay test (tests/test_replay_lockstep.py)
CAMERA = ("camera/rgb", "camera/depth", "camera/info")


def _by_seq(msgs: list[Recorded], stream: str) -> dict[int, bytes]:
    """A stream's payloads by seq; a frame the driver re-sent is the same bytes again (checked)."""
    out: dict[int, bytes] = {}
    for x in msgs:
        if x.stream == stream:
            seq = look(stream, x.data).seq
            if seq is None:  # the planner's stop on shutdown answers no frame
                continue
            assert out.setdefault(seq, x.data) == x.data, f"{stream} {seq} re-sent with other bytes"
    return out


def _targets(msgs: list[Recorded]) -> dict[int, dict]:
    return {k: decode(v, m.TargetObservation).model_dump(mode="json", exclude={"latency_ms"})  # wall time
            for k, v in _by_seq(msgs, "perception/target").items()}


def _infos(msgs: list[Recorded]) -> list[dict]:
    return [decode(x.data, m.CameraInfo).model_dump(mode="json", exclude={"stamp"})
            for x in msgs if x.stream == "camera/info"]


def _write_folder(msgs: list[Recorded], folder) -> int:
    """The recorded camera frames as the folder source's recording layout; the number of frames."""
    rgb, depth = _by_seq(msgs, "camera/rgb"), _by_seq(msgs, "camera/depth")
    info = decode(next(x.data for x in msgs if x.stream == "camera/info"), m.CameraInfo)
    write_model(folder, CameraModel(info.width, info.height, np.asarray(info.K).reshape(3, 3)))
    for k in sorted(rgb):
        img = decode(rgb[k], m.Image)
        write_frame(folder, f"{k:06d}", img.to_array(), decode(depth[k], m.DepthImage).depth, stamp=img.stamp)
    return len(rgb)


@pytest.mark.slow
@pytest.mark.timeout(600)
def test_the_camera_service_in_lockstep_on_the_simulators_frames_drives_the_same_episode(graph, tmp_path):
    cfg = load_config()
    # 1. the episode with the simulator's own camera, recorded
    ep = record_episode(graph, tmp_path / "episode.mcap", tmp_path / "a", robot=ROBOT, sim_s=SIM_S, cfg=cfg)
    assert ep.driver_health["lockstep_timeouts"] == 0 and ep.recorder["dropped"] == 0
    recorded, _ = read_all(ep.path)
    cmds_a, targets_a = _by_seq(recorded, "cmd_vel"), _targets(recorded)
    n = ep.frames
    assert sorted(cmds_a) == list(range(n)) and sorted(targets_a) == list(range(n))
    assert any(decode(c, m.Twist).linear > 0 for c in cmds_a.values())  # it drove

    # 2. its frames as a folder; everything else the services need (odom, clock, goal) from the file
    folder = tmp_path / "frames"
    assert sorted(_by_seq(recorded, "camera/rgb")) == list(range(n)), "camera frames missing from the recording"
    assert _write_folder(recorded, folder) == n
    plan = lockstep_plan(select(recorded, only=LOCKSTEP_INPUTS))
    prelude = [x for x in plan.prelude if x.stream not in CAMERA]
    rest = {f.seq: [x for x in f.messages if x.stream not in CAMERA] for f in plan.frames}
    assert sorted(rest) == list(range(n)) and all({"odom", "clock"} <= {x.stream for x in rest[k]} for k in rest)
    assert "goal" in {x.stream for x in prelude}

    # 3. fresh services; the goal; then the camera service in lockstep on the folder
    b_path = tmp_path / "camera_service.mcap"
    rec_b = Recorder(graph.session(), ROBOT, b_path, streams={"perception/target", "cmd_vel", *CAMERA})
    threads = start_services(graph, ROBOT, tmp_path / "b", cfg)
    probe = graph.session()
    player = Player(graph.session(), ROBOT)
    seen: queue.Queue[int | None] = queue.Queue()
    rgb_sub = probe.declare_subscriber(keys.stream(ROBOT, "camera/rgb"),
                                       lambda s: seen.put(look("camera/rgb", s.payload.to_bytes()).seq))

    def follow() -> None:
        """Odometry and clock of frame k right after the camera's frame k, as the simulator sends
        them (and again when the camera re-sends it)."""
        while (k := seen.get()) is not None:
            for x in rest.get(k, []):
                player.put(x)

    follower = threading.Thread(target=follow, daemon=True)
    follower.start()
    cam_cfg = load_camera_config(cfg)
    cam_cfg = cam_cfg.model_copy(update={"source": "folder", "folder": FolderSettings(
        path=str(folder), lockstep=True, loop=False, rate_hz=50.0)})
    camera = CameraNode(cam_cfg, lambda: make_source(cam_cfg))
    try:
        assert wait_for(lambda: alive(probe, ROBOT) >= set(SERVICES), 120, 0.2)
        goal_id = decode(next(x.data for x in prelude if x.stream == "goal"), m.Goal).episode_id
        assert wait_for(lambda: [player.put(x) for x in prelude] and all(
            t.node.ctx.health.extra.get("goal") == goal_id for t in threads), 30, 0.2), "goal not taken"
        cam = graph.start(camera, robot=ROBOT)
        assert wait_for(lambda: rec_b.writer.counts.get("cmd_vel", 0) >= n, 120, 0.2), rec_b.stats()
        h = dict(camera.ctx.health.extra)
        cam.stop()
        assert cam.error is None
    finally:
        seen.put(None)
        rgb_sub.undeclare()
        player.close()
        for t in reversed(threads):
            t.stop()
        rec_b.stop()
    assert h["lockstep_timeouts"] == 0 and h["frames_published"] >= n, h

    # 4. the camera service published the simulator's frames: same bytes, same seq, same stamps
    got, _ = read_all(b_path)
    for stream in ("camera/rgb", "camera/depth"):
        b = _by_seq(got, stream)
        assert sorted(b)[:n] == list(range(n)), (stream, sorted(b))
        for k in range(n):
            assert b[k] == _by_seq(recorded, stream)[k], f"{stream} {k} differs"
    assert _infos(got)[0] == _infos(recorded)[0]  # same K, frame and T_base_camera (the mount)

    # 5. ... and the services decided the same on every frame
    targets_b = _targets(got)
    for k in range(n):
        assert targets_b[k] == targets_a[k], f"perception/target {k} differs"
    cmds_b = _by_seq(got, "cmd_vel")
    assert {k: cmds_b[k] for k in range(n)} == cmds_a  # byte for byte, every frame
