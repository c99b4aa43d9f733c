"""The folder source on a real Zenoh graph: simulator-snapshot folders and a recording played through
the camera node bit for bit, and a folder that vanishes (the unplugged camera) and comes back."""

from __future__ import annotations

import itertools
import json
import threading
import time
from pathlib import Path

import cv2
import numpy as np
import pytest

from services.camera.config import CameraConfig, FolderSettings, NodeSettings
from services.camera.frames import SourceError
from services.camera.node import CameraNode
from services.camera.sources.folder import FolderSource, scan
from shared.bus import Bus
from shared.health import HealthCounters
from shared.testing import wait_for

W, H = 80, 60
K = [[70.0, 0.0, 40.0], [0.0, 70.0, 30.0], [0.0, 0.0, 1.0]]


def _frame(k: int) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(k)
    rgb = rng.integers(0, 256, (H, W, 3), dtype=np.uint8)
    rgb[0, 0] = (k, 1, 2)
    depth = rng.uniform(0.3, 40.0, (H, W)).astype(np.float32)
    depth[:10] = np.inf  # sky
    return rgb, depth


def write_snapshots(root: Path, n: int) -> dict[int, tuple[np.ndarray, np.ndarray]]:
    """n folders as `ezreal sim snapshot` writes them (rgb.png, depth.npy, truth.json's camera)."""
    frames = {}
    for k in range(n):
        d = root / f"{k:04d}"
        d.mkdir(parents=True)
        rgb, depth = _frame(k)
        cv2.imwrite(str(d / "rgb.png"), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
        np.save(d / "depth.npy", depth)
        (d / "truth.json").write_text(json.dumps({"camera": {"width": W, "height": H, "K": K}}))
        frames[k] = (rgb, depth)
    return frames


class Rec:
    def __init__(self, bus: Bus) -> None:
        self.lock = threading.Lock()
        self.msgs: dict[str, list] = {"camera/rgb": [], "camera/depth": [], "camera/info": []}
        for s, lst in self.msgs.items():
            bus.subscribe(s, depth=256, on_message=lambda msg, lst=lst: self._add(lst, msg))

    def _add(self, lst: list, msg) -> None:
        with self.lock:
            lst.append(msg)

    def n(self, stream: str) -> int:
        with self.lock:
            return len(self.msgs[stream])


def test_snapshot_folders_play_bit_for_bit_at_the_rate(graph, tmp_path):
    frames = write_snapshots(tmp_path / "snaps", 6)
    cfg = CameraConfig(source="folder", folder=FolderSettings(path=str(tmp_path / "snaps"), rate_hz=20.0, loop=False))
    node = CameraNode(cfg, lambda: FolderSource(cfg.folder))
    bus = Bus(graph.session(), "test", HealthCounters("t", "t"))
    rec = Rec(bus)
    t = graph.start(node)
    try:
        def done() -> bool:
            h = node.ctx.health.extra if hasattr(node, "ctx") else {}
            published = h.get("frames_published", 0)
            return published + h.get("frames_skipped", 0) >= 6 and rec.n("camera/depth") >= published > 0

        assert wait_for(done, 10)
    finally:
        t.stop()
        bus.close()
    assert t.error is None
    imgs, depths = rec.msgs["camera/rgb"], rec.msgs["camera/depth"]
    assert [m.seq for m in imgs] == list(range(len(imgs))) and [m.seq for m in depths] == [m.seq for m in imgs]
    played = [int(img.to_array()[0, 0, 0]) for img in imgs]
    assert played[0] == 0 and played[-1] == 5 and all(b > a for a, b in itertools.pairwise(played))
    for img, dep in zip(imgs, depths, strict=True):
        rgb, depth = frames[int(img.to_array()[0, 0, 0])]
        assert np.array_equal(img.to_array(), rgb)
        assert dep.depth.tobytes() == depth.tobytes()
        assert dep.stamp == img.stamp
    info = rec.msgs["camera/info"][0]
    assert tuple(float(x) for row in K for x in row) == info.K and (info.width, info.height) == (W, H)
    assert imgs[-1].stamp - imgs[0].stamp == pytest.approx(5 / 20.0, rel=0.25)
    assert len(imgs) + node.ctx.health.extra["frames_skipped"] == 6  # latest-only: a skip is counted


def test_recording_layout_with_16_bit_millimetre_depth(tmp_path):
    rec = tmp_path / "rec"
    rec.mkdir()
    (rec / "camera.json").write_text(json.dumps({"width": W, "height": H, "K": [x for row in K for x in row]}))
    rgb, _ = _frame(3)
    mm = np.full((H, W), 1500, np.uint16)
    mm[0, 0] = 0
    cv2.imwrite(str(rec / "000001.png"), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
    cv2.imwrite(str(rec / "000001.depth.png"), mm)
    cv2.imwrite(str(rec / "000002.jpg"), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))  # rgb only
    assert [(p.name, d.name if d else None) for p, d, _ in scan(rec)] == [("000001.png", "000001.depth.png"),
                                                                          ("000002.jpg", None)]
    src = FolderSource(FolderSettings(path=str(rec), rate_hz=100.0))
    src.open()
    f1, f2 = src.read(1.0), src.read(1.0)
    assert np.array_equal(f1.rgb, rgb) and np.isinf(f1.depth[0, 0])
    assert f1.depth[1, 1] == np.float32(1500) * np.float32(0.001)
    assert f2.depth is None and f2.rgb.shape == (H, W, 3)
    (rec / "camera.json").write_text(json.dumps({"width": W, "height": H}))
    with pytest.raises(SourceError, match="no 'K'"):
        FolderSource(FolderSettings(path=str(rec))).open()


def test_a_vanished_folder_stops_frames_is_counted_and_recovers(graph, tmp_path):
    write_snapshots(tmp_path / "snaps", 4)
    cfg = CameraConfig(source="folder", folder=FolderSettings(path=str(tmp_path / "snaps"), rate_hz=30.0),
                       node=NodeSettings(stall_timeout_ms=200, reopen_backoff_initial_s=0.05, reopen_backoff_max_s=0.2))
    node = CameraNode(cfg, lambda: FolderSource(cfg.folder))
    bus = Bus(graph.session(), "test", HealthCounters("t", "t"))
    rec = Rec(bus)
    t = graph.start(node)
    try:
        assert wait_for(lambda: rec.n("camera/rgb") >= 8, 10)
        (tmp_path / "snaps").rename(tmp_path / "gone")  # the camera is unplugged
        assert wait_for(lambda: node.ctx.health.extra["open_failures"] >= 2, 5)
        time.sleep(0.1)
        n = rec.n("camera/rgb")
        time.sleep(0.5)
        assert rec.n("camera/rgb") == n  # nothing published while it is gone, no old frame re-sent
        h = node.ctx.health.extra
        assert h["read_errors"] >= 1 and h["state"] == "opening" and "does not exist" in h["last_error"]
        assert h["frame_age_s"] >= 0.5
        (tmp_path / "gone").rename(tmp_path / "snaps")  # plugged back in
        assert wait_for(lambda: rec.n("camera/rgb") >= n + 5, 5)
        assert h["reopens"] >= 1 and h["state"] == "streaming"
    finally:
        t.stop()
        bus.close()
    assert t.error is None
    seqs = [m.seq for m in rec.msgs["camera/rgb"]]
    assert seqs == list(range(len(seqs)))  # seq goes on across the re-open, never restarts
    stamps = [m.stamp for m in rec.msgs["camera/rgb"]]
    assert all(b > a for a, b in itertools.pairwise(stamps))
    assert len(rec.msgs["camera/info"]) >= 2  # camera/info again on the first frame after the re-open
