"""The camera service's lockstep mode (camera.folder.lockstep): the pacer's decisions, the capture
gate, the config rules, the recorded stamps, and the node on a real Zenoh graph holding frame k+1
until a cmd_vel with seq k arrives (re-sending frame k meanwhile, giving up after the timeout)."""

from __future__ import annotations

import threading

import numpy as np
import pytest

from services.camera.config import CameraConfig, FolderSettings, NodeSettings, load_camera_config
from services.camera.frames import CameraModel, SourceError
from services.camera.lockstep import Action, Gate, Pacer
from services.camera.node import CameraNode
from services.camera.sources.folder import FolderSource, write_frame, write_model
from shared import messages as m
from shared.bus import Bus
from shared.config import ConfigError, load_config
from shared.health import HealthCounters
from shared.testing import wait_for

W, H = 8, 6
MODEL = CameraModel(W, H, np.array([[5.0, 0.0, 4.0], [0.0, 5.0, 3.0], [0.0, 0.0, 1.0]]))
STAMPS = (100.0, 100.1, 100.2)


def _folder(tmp_path, stamps=STAMPS):
    folder = tmp_path / "frames"
    write_model(folder, MODEL)
    for k, t in enumerate(stamps):
        write_frame(folder, f"{k:04d}", np.full((H, W, 3), k, np.uint8), np.full((H, W), 1.0 + k, np.float32), t)
    return folder


def test_pacer_waits_resends_releases_and_times_out():
    p = Pacer(timeout_s=2.0, republish_s=0.5)
    assert p.tick(0.0) is Action.WAIT  # nothing published yet
    p.sent(0, now=10.0)
    assert p.tick(10.4) is Action.WAIT
    assert p.tick(10.5) is Action.RESEND and p.tick(10.6) is Action.WAIT
    p.answer(None)  # a stop that answers no frame
    assert p.tick(10.7) is Action.WAIT
    p.answer(0)
    assert p.tick(10.8) is Action.RELEASE and p.tick(10.9) is Action.WAIT
    p.sent(1, now=11.0)
    p.answer(0)  # an old answer again
    assert p.tick(12.9) is Action.RESEND  # the first tick since 11.0: one re-send, not four
    assert p.tick(13.0) is Action.TIMEOUT and p.tick(13.1) is Action.WAIT
    assert (p.timeouts, p.resends) == (1, 2)


def test_gate_starts_granted_and_gives_one_permit_per_grant():
    g = Gate()
    assert g.take(0.0) and not g.take(0.01)
    g.grant()
    g.grant()
    assert g.take(0.0) and not g.take(0.01)


def test_lockstep_config_rules_name_the_field():
    assert not load_camera_config(load_config()).folder.lockstep
    with pytest.raises(ConfigError, match=r"camera\.folder.*loop=false"):
        load_camera_config(load_config(None, ["camera.folder.lockstep=true"]))
    with pytest.raises(ConfigError, match=r"camera\.folder"):
        load_camera_config(load_config(None, ["camera.folder.lockstep=true", "camera.folder.loop=false",
                                              "camera.folder.lockstep_republish_s=30"]))
    ok = load_camera_config(load_config(None, ["camera.folder.lockstep=true", "camera.folder.loop=false"]))
    assert ok.folder.lockstep and ok.folder.lockstep_timeout_s == 20.0


def test_recorded_stamps_are_used_in_lockstep_only(tmp_path):
    folder = _folder(tmp_path)
    src = FolderSource(FolderSettings(lockstep=True, loop=False, rate_hz=1000.0), folder)
    src.open()
    assert [src.read(1.0).stamp for _ in STAMPS] == list(STAMPS)
    src = FolderSource(FolderSettings(rate_hz=1000.0), folder, now=lambda: 5.0)
    src.open()
    assert src.read(1.0).stamp == 5.0  # paced playback: host time, the sidecar ignored
    (folder / "0000.json").write_text('{"stamp": "soon"}')
    src = FolderSource(FolderSettings(lockstep=True, loop=False), folder)
    src.open()
    with pytest.raises(SourceError, match="stamp"):
        src.read(1.0)


def test_node_holds_the_next_frame_until_its_answer(graph, tmp_path):
    folder = _folder(tmp_path)
    cfg = CameraConfig(source="folder", node=NodeSettings(stall_timeout_ms=5000),
                       folder=FolderSettings(path=str(folder), lockstep=True, loop=False, rate_hz=100.0,
                                             lockstep_republish_s=0.3, lockstep_timeout_s=1.5))
    node = CameraNode(cfg, lambda: FolderSource(cfg.folder))
    bus = Bus(graph.session(), "test", HealthCounters("t", "t"))
    got: list[m.Image] = []
    infos: list[m.CameraInfo] = []
    lock = threading.Lock()
    bus.subscribe("camera/rgb", depth=64, on_message=lambda msg: (lock.acquire(), got.append(msg), lock.release()))
    bus.subscribe("camera/info", depth=64, on_message=lambda msg: (lock.acquire(), infos.append(msg), lock.release()))
    cmd = bus.publisher("cmd_vel")
    t = graph.start(node)

    def seqs() -> list[int]:
        with lock:
            return [img.seq for img in got]

    try:
        assert wait_for(lambda: len(seqs()) >= 3, 5)  # frame 0, then re-sent (0.3 s), not frame 1
        assert set(seqs()) == {0}
        assert got[0].model_dump() == got[1].model_dump() and len(infos) >= 3  # same frame, model with it
        cmd.put(m.Twist(linear=0.1, angular=0.0, seq=0))
        assert wait_for(lambda: 1 in seqs(), 5)
        assert wait_for(lambda: 2 in seqs(), 5)  # no answer for 1: given up after 1.5 s
        assert node.ctx.health.extra["lockstep_timeouts"] >= 1
    finally:
        t.stop()
        bus.close()
    assert t.error is None
    with lock:
        firsts = {img.seq: img for img in reversed(got)}
    assert [firsts[k].stamp for k in range(3)] == list(STAMPS)
    assert [int(firsts[k].to_array()[0, 0, 0]) for k in range(3)] == [0, 1, 2]
    assert node.ctx.health.extra["lockstep_resends"] >= 2
