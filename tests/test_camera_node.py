"""The camera node on a real Zenoh graph with a scripted source: a frame that is not newer than the
last one published (a driver's buffered frame after a re-open) is dropped and counted, never sent."""

from __future__ import annotations

import threading
import time

import numpy as np

from services.camera.config import CameraConfig, NodeSettings
from services.camera.frames import CameraModel, Frame, Source
from services.camera.node import CameraNode
from shared.bus import Bus
from shared.health import HealthCounters
from shared.testing import wait_for


class Replaying(Source):
    """Frames stamped t0 + k/30, except that frame 5 repeats frame 2's stamp (an old buffer)."""

    name = "replaying"

    def __init__(self) -> None:
        self.k = 0
        self.t0 = time.time()

    def open(self) -> None:
        pass

    def read(self, timeout_s: float) -> Frame | None:
        if self.k >= 8:
            time.sleep(timeout_s)
            return None
        time.sleep(0.03)
        k = self.k
        self.k += 1
        stamp = self.t0 + (2 if k == 5 else k) / 30
        rgb = np.full((6, 8, 3), k, np.uint8)
        K = np.array([[4.0, 0.0, 4.0], [0.0, 4.0, 3.0], [0.0, 0.0, 1.0]])
        return Frame(rgb=rgb, depth=np.full((6, 8), 1.5, np.float32), model=CameraModel(8, 6, K), stamp=stamp, index=k)

    def close(self) -> None:
        pass


def test_an_old_frame_is_dropped_not_published(graph):
    cfg = CameraConfig(node=NodeSettings(stall_timeout_ms=5000))
    node = CameraNode(cfg, Replaying, impl="replaying")
    bus = Bus(graph.session(), "test", HealthCounters("t", "t"))
    got: list = []
    lock = threading.Lock()
    bus.subscribe("camera/rgb", depth=64, on_message=lambda msg: (lock.acquire(), got.append(msg), lock.release()))
    t = graph.start(node)
    try:
        assert wait_for(lambda: len(got) >= 7, 5)
        time.sleep(0.2)
    finally:
        t.stop()
        bus.close()
    assert t.error is None
    sent = [int(img.to_array()[0, 0, 0]) for img in got]
    assert sent == [0, 1, 2, 3, 4, 6, 7]  # frame 5 carried an old stamp
    assert [img.seq for img in got] == list(range(7))
    assert node.ctx.health.extra["stale_dropped"] == 1
    assert node.ctx.health.extra["frames_published"] == 7
