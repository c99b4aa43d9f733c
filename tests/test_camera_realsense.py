"""The realsense source on librealsense's own code path, without hardware: rs.software_device frames
through the SDK's sensors, syncer and rs.align, then the camera node on a real Zenoh graph.

Needs pyrealsense2 (the dev extra) and Debian's libusb-1.0-0 (make sysdeps); skipped, saying so,
where the wheel cannot load.
"""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest

from services.camera.config import CameraConfig, Filters, Mount, NodeSettings, RealSenseSettings
from services.camera.extrinsics import base_camera
from shared.bus import Bus
from shared.health import HealthCounters
from shared.testing import wait_for

rs = pytest.importorskip("pyrealsense2", reason="pyrealsense2 (dev extra) with libusb-1.0-0 (make sysdeps)")

from services.camera.frames import SourceError  # noqa: E402
from services.camera.node import CameraNode  # noqa: E402
from services.camera.sources.realsense import RealSenseSource, find_device, list_devices  # noqa: E402
from services.camera.testing import EXACT_DEPTH_UNITS, Intrinsics, SoftwareD4xx, exact  # noqa: E402

W, H = 64, 48


def _frame(k: int) -> tuple[np.ndarray, np.ndarray]:
    """A z16 ramp (with holes) and random colour, both unique to k (rgb[0, 0] carries k)."""
    z = ((np.arange(W * H, dtype=np.uint32).reshape(H, W) * 37 + 1000 * k) % 30000).astype(np.uint16)
    z[5, 7] = 0  # no return
    rgb = np.random.default_rng(k).integers(0, 256, (H, W, 3), dtype=np.uint8)
    rgb[0, 0] = (k, 255 - k, 7)
    return z, rgb


class Feeder:
    """Injects frames at `hz` on a thread, remembering what it sent and when (wall clock)."""

    def __init__(self, cam: SoftwareD4xx, n: int, hz: float = 30.0) -> None:
        self.cam, self.n, self.hz = cam, n, hz
        self.sent: dict[int, tuple[np.ndarray, np.ndarray, float]] = {}
        self.thread = threading.Thread(target=self._run, daemon=True)

    def _run(self) -> None:
        for k in range(self.n):
            z, rgb = _frame(k)
            self.sent[k] = (z, rgb, time.time())
            self.cam.inject(z, rgb)
            time.sleep(1.0 / self.hz)


def _expected_metres(z: np.ndarray, units: float) -> np.ndarray:
    d = z.astype(np.float32) * np.float32(units)
    d[z == 0] = np.inf
    return d


def test_no_device_is_a_clean_source_error_and_an_empty_list():
    devices = list_devices(rs)
    if devices:
        pytest.skip("a RealSense is attached to this machine")
    with pytest.raises(SourceError, match="no RealSense device") as exc:
        find_device(rs, None)
    assert exc.value.kind == "no_device"


def test_software_device_published_streams_match_injected_frames_bit_for_bit(graph):
    intr = exact(W, H)
    cam = SoftwareD4xx(intr, intr, depth_units=EXACT_DEPTH_UNITS, serial="842412345678")
    settings = RealSenseSettings(width=W, height=H, fps=30, max_depth_m=60.0)
    mount = Mount(position_m=(0.2, 0.01, 0.5), pitch_deg=5.0)
    cfg = CameraConfig(source="realsense", mount=mount, realsense=settings, node=NodeSettings(stall_timeout_ms=2000))
    node = CameraNode(cfg, lambda: RealSenseSource(settings, device=cam.dev, rs=rs))

    bus = Bus(graph.session(), "test", HealthCounters("t", "t"))
    got: dict[str, list] = {"camera/rgb": [], "camera/depth": [], "camera/info": []}
    lock = threading.Lock()
    for s in got:
        bus.subscribe(s, depth=64, on_message=lambda msg, s=s: (lock.acquire(), got[s].append(msg), lock.release()))
    t = graph.start(node)
    try:
        assert wait_for(lambda: node.capture is not None and node.capture.snapshot()["state"] == "streaming", 10)
        feeder = Feeder(cam, 15)
        feeder.thread.start()
        feeder.thread.join(5)
        assert wait_for(lambda: len(got["camera/depth"]) >= 10, 5), {k: len(v) for k, v in got.items()}
        time.sleep(0.3)
    finally:
        t.stop()
        bus.close()
    assert t.error is None
    with lock:
        images = {msg.seq: msg for msg in got["camera/rgb"]}
        depths = {msg.seq: msg for msg in got["camera/depth"]}
        infos = list(got["camera/info"])
    assert sorted(images) == list(range(len(images)))  # seq from 0, none skipped or repeated
    for seq, img in images.items():
        rgb = img.to_array()
        k = int(rgb[0, 0, 0])
        z, sent_rgb, sent_at = feeder.sent[k]
        assert img.encoding == "rgb8" and np.array_equal(rgb, sent_rgb), f"seq {seq}: colour differs from frame {k}"
        d = depths[seq]
        assert d.stamp == img.stamp and d.frame_id == img.frame_id == "camera_optical"
        assert d.depth.dtype == np.float32
        assert np.array_equal(d.depth, _expected_metres(z, EXACT_DEPTH_UNITS)), f"seq {seq}: depth differs"
        # the device clock mapped onto the host's: the stamp is the injection time, within transport latency
        assert sent_at - 0.005 <= img.stamp <= sent_at + 0.1, (img.stamp - sent_at)
    info = infos[0]
    assert (info.width, info.height) == (W, H)
    assert (64.0, 0.0, float(W // 2), 0.0, 64.0, float(H // 2), 0.0, 0.0, 1.0) == info.K
    T = base_camera(mount)
    assert info.T_base_camera.position == tuple(float(c) for c in T.t)
    assert info.T_base_camera.orientation == tuple(float(c) for c in T.q)
    h = node.ctx.health.extra
    assert h["frames_published"] == len(images) and h["stalls"] == 0 and h["open_failures"] == 0


def test_depth_is_aligned_to_colour_with_the_devices_calibration():
    """Depth and colour with different intrinsics: the published depth is in colour pixels (a plane
    at 2 m stays 2 m where the depth camera saw it), K is the colour camera's, bit for bit."""
    depth_i = Intrinsics(W, H, 40.0, 40.0, 31.5, 23.5)   # wider field of view than colour
    color_i = Intrinsics(W, H, 51.3, 51.7, 32.25, 23.8)
    cam = SoftwareD4xx(depth_i, color_i, depth_units=0.001)
    src = RealSenseSource(RealSenseSettings(width=W, height=H, fps=30), device=cam.dev, rs=rs)
    src.open()
    try:
        frames = []
        for k in range(8):
            z = np.full((H, W), 2000, np.uint16)
            z[:, : W // 2] = 0  # the left half of the depth image saw nothing
            cam.inject(z, _frame(k)[1])
            time.sleep(1 / 30)
            f = src.read(0.05)
            if f is not None:
                frames.append(f)
        assert frames, "no aligned frameset came out of the syncer"
        f = frames[-1]
        assert np.array_equal(f.model.K, color_i.K())
        assert f.depth.shape == (H, W)
        right = f.depth[:, W // 2 + 6:]
        assert np.all(right[np.isfinite(right)] == np.float32(2000) * np.float32(0.001))
        assert np.isfinite(right).mean() > 0.95
        # colour has a narrower view: the depth camera's left half (no return) covers less than half of it
        assert np.isinf(f.depth[:, : W // 2 - 6]).all()
    finally:
        src.close()


def test_depth_filters_run_on_the_frameset_and_keep_colour_resolution():
    intr = exact(W, H)
    cam = SoftwareD4xx(intr, intr, depth_units=EXACT_DEPTH_UNITS)
    settings = RealSenseSettings(width=W, height=H, fps=30, filters=Filters(decimation=2, spatial=True, temporal=True))
    src = RealSenseSource(settings, device=cam.dev, rs=rs)
    src.open()
    try:
        got = None
        for k in range(10):
            cam.inject(np.full((H, W), 3000, np.uint16), _frame(k)[1])
            time.sleep(1 / 30)
            got = src.read(0.05) or got
        assert got is not None
        assert got.depth.shape == (H, W) and got.rgb.shape == (H, W, 3)
        assert src.describe()["filters"] == ["decimation_filter", "spatial_filter", "temporal_filter"]
        finite = got.depth[np.isfinite(got.depth)]
        assert finite.size > 0.5 * got.depth.size
        assert np.allclose(finite, 3000 * EXACT_DEPTH_UNITS, atol=0.02)
    finally:
        src.close()


def test_a_mode_the_device_lacks_is_refused_naming_it():
    intr = exact(W, H)
    cam = SoftwareD4xx(intr, intr)
    src = RealSenseSource(RealSenseSettings(width=1280, height=720, fps=30), device=cam.dev, rs=rs)
    with pytest.raises(SourceError, match=r"no depth z16 1280x720 @30 mode") as exc:
        src.open()
    assert exc.value.kind == "bad_config"
    src.close()


def test_a_stalled_device_is_counted_reopened_and_streams_again(graph):
    intr = exact(W, H)
    cam = SoftwareD4xx(intr, intr, depth_units=EXACT_DEPTH_UNITS)
    settings = RealSenseSettings(width=W, height=H, fps=30, max_depth_m=60.0)
    cfg = CameraConfig(realsense=settings, node=NodeSettings(stall_timeout_ms=300, reopen_backoff_initial_s=0.05,
                                                             reopen_backoff_max_s=0.2))
    node = CameraNode(cfg, lambda: RealSenseSource(settings, device=cam.dev, rs=rs))
    bus = Bus(graph.session(), "test", HealthCounters("t", "t"))
    images: list = []
    lock = threading.Lock()
    bus.subscribe("camera/rgb", depth=256, on_message=lambda msg: (lock.acquire(), images.append(msg), lock.release()))
    t = graph.start(node)

    def count() -> int:
        with lock:
            return len(images)

    try:
        assert wait_for(lambda: node.capture is not None and node.capture.snapshot()["state"] == "streaming", 10)
        first = Feeder(cam, 10)
        first.thread.start()
        first.thread.join(5)
        assert wait_for(lambda: count() >= 5, 5)
        # the device goes silent: a stall, the sensors closed and opened again
        assert wait_for(lambda: node.ctx.health.extra["stalls"] >= 1 and node.ctx.health.extra["reopens"] >= 1, 5)
        n = count()
        second = Feeder(cam, 20)
        second.sent = {}
        second.thread.start()
        second.thread.join(5)
        assert wait_for(lambda: count() >= n + 10, 5), (n, count(), node.ctx.health.extra)
    finally:
        t.stop()
        bus.close()
    assert t.error is None
    seqs = [img.seq for img in images]
    assert seqs == list(range(len(seqs)))
    assert node.ctx.health.extra["state"] in ("streaming", "stopped")


def test_list_and_find_describe_a_device_with_its_serial_and_modes():
    intr = exact(W, H)
    cam = SoftwareD4xx(intr, intr, serial="923322071234")

    class Ctx:  # a context holding the software device, as rs.context holds a plugged-in one
        def query_devices(self):
            return [cam.dev]

    (dev,) = list_devices(rs, Ctx())
    assert dev["serial"] == "923322071234" and dev["name"] == "EZREAL software D4xx"
    assert [s["name"] for s in dev["sensors"]] == ["Depth", "Color"]
    assert dev["sensors"][0]["modes"] == [f"Depth {W}x{H} z16 @30"]
    assert dev["sensors"][1]["modes"] == [f"Color {W}x{H} rgb8 @30"]
    assert find_device(rs, "923322071234", Ctx()) is not None
    with pytest.raises(SourceError, match="no RealSense device with serial 1 \\(found: 923322071234\\)"):
        find_device(rs, "1", Ctx())
