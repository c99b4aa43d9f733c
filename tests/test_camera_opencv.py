"""The opencv source: a video file written by cv2.VideoWriter (lossless FFV1) read back through
cv2.VideoCapture by the camera node on a real Zenoh graph, raw and undistorted with a calibration."""

from __future__ import annotations

import itertools
import threading
from pathlib import Path

import cv2
import numpy as np
import pytest

from services.camera.calibration import Undistorter, load_calibration
from services.camera.config import CameraConfig, NodeSettings, OpenCVSettings
from services.camera.frames import SourceError
from services.camera.node import CameraNode
from services.camera.sources.opencv import OpenCVSource, parse_device
from shared.bus import Bus
from shared.health import HealthCounters
from shared.testing import wait_for

W, H, N = 96, 72, 12


def _frames() -> list[np.ndarray]:
    """RGB frames, each unique (pixel [0, 0] red channel carries its index)."""
    out = []
    for k in range(N):
        rgb = np.random.default_rng(100 + k).integers(0, 256, (H, W, 3), dtype=np.uint8)
        rgb[0, 0] = (k, 200, 50)
        out.append(rgb)
    return out


def _write_video(path: Path, frames: list[np.ndarray], fps: float = 30.0) -> None:
    w = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"FFV1"), fps, (W, H))
    assert w.isOpened(), "this OpenCV build cannot write FFV1"
    for rgb in frames:
        w.write(cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
    w.release()


def _run(graph, cfg: CameraConfig, device: str, want: int) -> tuple[list, list, CameraNode]:
    node = CameraNode(cfg, lambda: OpenCVSource(cfg.opencv, device))
    bus = Bus(graph.session(), "test", HealthCounters("t", "t"))
    images, infos, depths = [], [], []
    lock = threading.Lock()

    def add(lst: list):
        return lambda msg: (lock.acquire(), lst.append(msg), lock.release())

    bus.subscribe("camera/rgb", depth=64, on_message=add(images))
    bus.subscribe("camera/info", depth=8, on_message=add(infos))
    bus.subscribe("camera/depth", depth=8, on_message=add(depths))
    t = graph.start(node)
    try:
        assert wait_for(lambda: len(images) >= want, 10), f"{len(images)} frames of {want}"
    finally:
        t.stop()
        bus.close()
    assert t.error is None
    assert depths == []  # an RGB-only source publishes no depth
    return images, infos, node


def test_video_file_frames_come_out_bit_for_bit(graph, tmp_path):
    frames = _frames()
    _write_video(tmp_path / "clip.mkv", frames)
    cfg = CameraConfig(source="opencv", opencv=OpenCVSettings(hfov_deg=90.0), node=NodeSettings(stall_timeout_ms=1000))
    images, infos, node = _run(graph, cfg, str(tmp_path / "clip.mkv"), N)
    assert [img.seq for img in images] == list(range(len(images)))
    # the first play of the file (at its end the source re-opens and plays it again)
    idx = [int(img.to_array()[0, 0, 0]) for img in images]
    first = idx[: next((i for i in range(1, len(idx)) if idx[i] <= idx[i - 1]), len(idx))]
    for img in images[: len(first)]:
        rgb = img.to_array()
        assert np.array_equal(rgb, frames[int(rgb[0, 0, 0])])
    assert first[0] == 0 and all(b > a for a, b in itertools.pairwise(first))  # in order, none twice
    # latest-only: a frame the loop had not published when the next came is skipped, and counted
    assert len(first) >= N - 3 and node.ctx.health.extra["frames_skipped"] >= N - len(first)
    info = infos[0]
    assert (info.width, info.height) == (W, H)
    assert pytest.approx((W / 2, 0.0, W / 2, 0.0, W / 2, H / 2, 0.0, 0.0, 1.0), abs=1e-12) == info.K  # 90 deg pinhole
    # the file is paced at its own 30 fps, not read as fast as possible
    span = images[len(first) - 1].stamp - images[0].stamp
    assert span == pytest.approx(first[-1] / 30, rel=0.3)


def test_calibrated_video_is_undistorted_with_the_new_camera_matrix(graph, tmp_path):
    frames = _frames()
    _write_video(tmp_path / "clip.avi", frames)
    K = np.array([[80.0, 0.0, 47.5], [0.0, 80.0, 35.5], [0.0, 0.0, 1.0]])
    D = np.array([[-0.25, 0.07, 0.0, 0.0, 0.0]])
    fs = cv2.FileStorage(str(tmp_path / "cal.yaml"), cv2.FILE_STORAGE_WRITE)
    fs.write("image_width", W)
    fs.write("image_height", H)
    fs.write("camera_matrix", K)
    fs.write("distortion_coefficients", D)
    fs.release()
    cfg = CameraConfig(source="opencv", opencv=OpenCVSettings(calibration=str(tmp_path / "cal.yaml")),
                       node=NodeSettings(stall_timeout_ms=1000))
    images, infos, _ = _run(graph, cfg, str(tmp_path / "clip.avi"), 4)
    und = Undistorter(load_calibration(tmp_path / "cal.yaml"))
    assert tuple(float(x) for x in und.K.ravel()) == infos[0].K
    first = images[0].to_array()
    bgr = cv2.cvtColor(frames[0], cv2.COLOR_RGB2BGR)
    assert np.array_equal(first, cv2.cvtColor(und(bgr), cv2.COLOR_BGR2RGB))


def test_end_of_file_ends_the_source_and_loop_starts_again(tmp_path):
    frames = _frames()[:3]
    _write_video(tmp_path / "short.mkv", frames)
    src = OpenCVSource(OpenCVSettings(fps=300.0), str(tmp_path / "short.mkv"))
    src.open()
    try:
        got = [src.read(1.0) for _ in range(3)]
        assert all(f is not None for f in got) and not src.ended()
        assert src.read(1.0) is None and src.ended()  # not a fault: Capture stops (test_camera_review_faults)
    finally:
        src.close()
    src = OpenCVSource(OpenCVSettings(fps=300.0, loop=True), str(tmp_path / "short.mkv"))
    src.open()
    try:
        idx = [int(src.read(1.0).rgb[0, 0, 0]) for _ in range(5)]
        assert idx == [0, 1, 2, 0, 1]
    finally:
        src.close()


def test_missing_device_or_file_is_a_clear_error():
    assert parse_device("2") == 2 and parse_device("/dev/video3") == "/dev/video3"
    with pytest.raises(SourceError, match="no camera at /dev/video97") as exc:
        OpenCVSource(OpenCVSettings(), "/dev/video97").open()
    assert exc.value.kind == "no_device"
    with pytest.raises(SourceError, match="no such video file"):
        OpenCVSource(OpenCVSettings(), "/nonexistent/clip.mkv").open()
    with pytest.raises(SourceError, match="empty"):
        OpenCVSource(OpenCVSettings(), " ")
