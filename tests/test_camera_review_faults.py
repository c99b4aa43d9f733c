"""Camera faults found in review (2026-12-25), each once fatal or silently wrong on a robot: an
unexpected exception type ending the capture thread, a slow recording counted as a stall and
replayed from frame 0, `loop: false` playing again, a host clock stepped back blacking the camera
out, RealSense exposure sent in the wrong unit, a fisheye calibration read as a pinhole one."""

from __future__ import annotations

import threading
import time
from pathlib import Path
from types import SimpleNamespace

import cv2
import numpy as np
import pytest

from services.camera.calibration import load_calibration
from services.camera.capture import Capture
from services.camera.config import CameraConfig, FolderSettings, NodeSettings, OpenCVSettings, load_camera_config
from services.camera.frames import CameraModel, Frame, Source, SourceError
from services.camera.node import CameraNode
from services.camera.sources.folder import FolderSource, read_depth, write_frame, write_model
from services.camera.sources.opencv import OpenCVSource
from services.camera.sources.realsense import RealSenseSource
from shared.bus import Bus
from shared.config import ConfigError
from shared.health import HealthCounters
from shared.testing import wait_for

W, H = 16, 12
K = np.array([[16.0, 0.0, 8.0], [0.0, 16.0, 6.0], [0.0, 0.0, 1.0]])


def _rgb(k: int) -> np.ndarray:
    rgb = np.full((H, W, 3), 40, np.uint8)
    rgb[0, 0] = (k, 1, 2)
    return rgb


def _folder(root: Path, n: int) -> Path:
    write_model(root, CameraModel(W, H, K))
    for k in range(n):
        write_frame(root, f"f{k}", _rgb(k), np.full((H, W), 2.0, np.float32))
    return root


def _capture(make, got: list, **kw) -> Capture:
    args = {"stall_s": 0.1, "backoff_initial_s": 0.05, "backoff_max_s": 0.2, "first_frame_s": 0.3} | kw
    return Capture(make, lambda f: got.append(int(f.rgb[0, 0, 0])), **args)


class _Flaky(Source):
    """Frames k = 0, 1, ...; read number `bad` raises a plain EOFError (not a SourceError)."""

    name = "flaky"

    def __init__(self, state: dict) -> None:
        self.s = state

    def open(self) -> None:
        self.s["opens"] += 1
        if self.s["opens"] == 1 and self.s.get("open_raises"):
            raise ValueError("a bug in the SDK wrapper")

    def read(self, timeout_s: float) -> Frame | None:
        time.sleep(0.01)
        self.s["reads"] += 1
        if self.s["reads"] == self.s["bad"]:
            raise EOFError("No data left in file")
        k = self.s["k"] = self.s["k"] + 1
        return Frame(rgb=_rgb(k % 256), depth=None, model=CameraModel(W, H, K), stamp=time.time(), index=k)

    def close(self) -> None:
        pass


@pytest.mark.timeout(20)
@pytest.mark.parametrize("open_raises", [False, True])
def test_an_exception_that_is_not_a_source_error_is_a_counted_fault_not_the_end_of_capture(open_raises):
    state = {"opens": 0, "reads": 0, "k": 0, "bad": 3, "open_raises": open_raises}
    got: list[int] = []
    cap = _capture(lambda: _Flaky(state), got)
    cap.start()
    try:
        assert wait_for(lambda: len(got) >= 6, 5), cap.snapshot()
        snap = cap.snapshot()
        assert cap._thread.is_alive() and snap["state"] == "streaming"
        assert snap["read_errors"] == 1 and snap["last_error"].startswith("EOFError")
        assert snap["open_failures"] == (1 if open_raises else 0)
    finally:
        cap.stop()


@pytest.mark.timeout(20)
def test_a_folder_played_slower_than_the_stall_limit_plays_in_order(tmp_path):
    """4 frames/s is a 250 ms wait between frames, over the 100 ms stall limit: before, every wait
    was a stall, the re-open started at frame 0, and frame 0 was all that ever came out."""
    folder = _folder(tmp_path, 3)
    got: list[int] = []
    cap = _capture(lambda: FolderSource(FolderSettings(path=str(folder), rate_hz=4.0, loop=True)), got)
    cap.start()
    try:
        assert wait_for(lambda: len(got) >= 5, 5), (got, cap.snapshot())
    finally:
        cap.stop()
    assert got[:5] == [0, 1, 2, 0, 1]
    assert cap.snapshot()["stalls"] == 0 and cap.snapshot()["opens"] == 1


@pytest.mark.timeout(20)
def test_a_folder_without_loop_ends_after_its_last_frame(tmp_path):
    folder = _folder(tmp_path, 3)
    got: list[int] = []
    cap = _capture(lambda: FolderSource(FolderSettings(path=str(folder), rate_hz=50.0, loop=False)), got)
    cap.start()
    try:
        assert wait_for(lambda: cap.snapshot()["state"] == "ended", 5), (got, cap.snapshot())
        time.sleep(0.5)  # several stall limits: nothing is re-opened, nothing played again
    finally:
        cap.stop()
    snap = cap.snapshot()
    assert got == [0, 1, 2]
    assert (snap["state"], snap["opens"], snap["stalls"], snap["read_errors"]) == ("ended", 1, 0, 0)


@pytest.mark.timeout(20)
def test_a_video_file_without_loop_ends_after_its_last_frame(tmp_path):
    path = tmp_path / "three.mkv"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"FFV1"), 30.0, (W, H))
    assert writer.isOpened(), "this OpenCV build cannot write FFV1"
    for k in range(3):
        writer.write(cv2.cvtColor(_rgb(k), cv2.COLOR_RGB2BGR))
    writer.release()
    got: list[int] = []
    cap = _capture(lambda: OpenCVSource(OpenCVSettings(fps=50.0, loop=False), str(path)), got)
    cap.start()
    try:
        assert wait_for(lambda: cap.snapshot()["state"] == "ended", 5), (got, cap.snapshot())
        time.sleep(0.5)
    finally:
        cap.stop()
    assert got == [0, 1, 2] and cap.snapshot()["opens"] == 1 and cap.snapshot()["read_errors"] == 0


def test_a_cut_depth_file_is_a_source_error_naming_it(tmp_path):
    path = tmp_path / "f0.depth.npy"
    np.save(path, np.ones((H, W), np.float32))
    for cut in (b"", path.read_bytes()[:20]):
        path.write_bytes(cut)
        with pytest.raises(SourceError, match=r"f0\.depth\.npy") as err:
            read_depth(path, (H, W))
        assert err.value.kind == "bad_config"


class _ClockStep(Source):
    """Frames 30 per second on the host clock, which steps back 60 s after frame 3 (NTP)."""

    name = "clockstep"

    def __init__(self) -> None:
        self.k = 0
        self.t0 = time.time()

    def open(self) -> None:
        pass

    def read(self, timeout_s: float) -> Frame | None:
        if self.k >= 10:
            time.sleep(timeout_s)
            return None
        time.sleep(0.03)
        k = self.k
        self.k += 1
        stamp = self.t0 + k / 30 - (60.0 if k >= 4 else 0.0)
        return Frame(rgb=_rgb(k), depth=None, model=CameraModel(W, H, K), stamp=stamp, index=k)

    def close(self) -> None:
        pass


@pytest.mark.timeout(30)
def test_a_host_clock_stepped_back_does_not_black_the_camera_out(graph):
    node = CameraNode(CameraConfig(node=NodeSettings(stall_timeout_ms=5000)), _ClockStep, impl="clockstep")
    bus = Bus(graph.session(), "test", HealthCounters("t", "t"))
    got: list = []
    lock = threading.Lock()
    bus.subscribe("camera/rgb", depth=64, on_message=lambda msg: (lock.acquire(), got.append(msg), lock.release()))
    t = graph.start(node)
    try:
        assert wait_for(lambda: len(got) >= 10, 5), node.ctx.health.extra
    finally:
        t.stop()
        bus.close()
    assert t.error is None
    assert [int(img.to_array()[0, 0, 0]) for img in got] == list(range(10))
    assert node.ctx.health.extra["clock_steps"] == 1 and node.ctx.health.extra["stale_dropped"] == 0


class _Sensor:
    """The colour sensor's exposure option as a D4xx has it: UVC units of 100 µs, 1..10000."""

    def __init__(self, rs) -> None:
        self.rs = rs
        self.options: dict = {}

    def supports(self, option) -> bool:
        return option in (self.rs.option.enable_auto_exposure, self.rs.option.exposure)

    def get_option_range(self, option):
        return SimpleNamespace(min=1.0, max=10000.0, step=1.0, default=166.0)

    def set_option(self, option, value: float) -> None:
        self.options[option] = value


def test_realsense_exposure_in_microseconds_is_sent_in_100_microsecond_units():
    rs = pytest.importorskip("pyrealsense2")
    cfg = load_camera_config({"camera": {"realsense": {"exposure": 33000}}})  # 33 ms
    sensor = _Sensor(rs)
    RealSenseSource(cfg.realsense, rs=rs)._set_exposure(sensor)
    assert sensor.options == {rs.option.enable_auto_exposure: 0.0, rs.option.exposure: 330.0}
    with pytest.raises(ConfigError, match="exposure"):
        load_camera_config({"camera": {"realsense": {"exposure": 2_000_000}}})
    low = load_camera_config({"camera": {"realsense": {"exposure": 20}}})  # 0.2 units: the sensor's least, 1
    RealSenseSource(low.realsense, rs=rs)._set_exposure(sensor)
    assert sensor.options[rs.option.exposure] == 1.0


def _ros_yaml(tmp_path: Path, model: str | None, d: list[float], rows_k: int = 3) -> Path:
    p = tmp_path / "cam.yaml"
    model_line = f"distortion_model: {model}\n" if model else ""
    k = "[40.0, 0.0, 32.0, 0.0, 41.0, 24.0, 0.0, 0.0, 1.0]"
    p.write_text("image_width: 64\nimage_height: 48\n"
                 f"camera_matrix:\n  rows: {rows_k}\n  cols: 3\n  data: {k}\n"
                 + model_line + f"distortion_coefficients:\n  rows: 1\n  cols: {len(d)}\n  data: {d}\n")
    return p


def test_a_ros_fisheye_calibration_is_refused_not_read_as_a_pinhole_lens(tmp_path):
    with pytest.raises(SourceError, match="equidistant") as err:
        load_calibration(_ros_yaml(tmp_path, "equidistant", [-0.01, 0.05, -0.04, 0.01]))
    assert err.value.kind == "bad_config"
    cal = load_calibration(_ros_yaml(tmp_path, "plumb_bob", [0.1, 0.0, 0.0, 0.0, 0.0]))
    assert cal.dist.tolist() == [0.1, 0.0, 0.0, 0.0, 0.0]
    assert load_calibration(_ros_yaml(tmp_path, "rational_polynomial", [0.1] + [0.0] * 7)).dist.size == 8


def test_a_ros_matrix_whose_rows_do_not_divide_its_data_is_a_source_error(tmp_path):
    with pytest.raises(SourceError, match="rows: 2 for 9 values") as err:
        load_calibration(_ros_yaml(tmp_path, "plumb_bob", [0.1, 0.0, 0.0, 0.0, 0.0], rows_k=2))
    assert err.value.kind == "bad_config"


@pytest.mark.timeout(20)
def test_a_corrupt_frame_is_skipped_and_the_recording_still_ends(tmp_path):
    """Found in review: every re-open after a read error started again at frame 0, so a recording
    with one corrupt frame (2 of 5) played frames 0 and 1 for ever and `loop: false` never ended.
    Through source_factory, as the camera node builds its sources."""
    from services.camera.sources import source_factory

    folder = _folder(tmp_path, 5)
    (folder / "f2.png").write_bytes(b"not a png")
    cfg = CameraConfig(source="folder", folder=FolderSettings(path=str(folder), rate_hz=50.0, loop=False))
    got: list[int] = []
    cap = _capture(source_factory(cfg), got)
    cap.start()
    try:
        assert wait_for(lambda: cap.snapshot()["state"] == "ended", 8), (got, cap.snapshot())
    finally:
        cap.stop()
    snap = cap.snapshot()
    assert got == [0, 1, 3, 4]
    assert (snap["read_errors"], snap["opens"]) == (1, 2)


def test_a_changed_folder_plays_again_from_its_first_frame(tmp_path):
    """The bookmark holds only for the same frame files: a folder refilled while the camera was
    away is a new recording."""
    from services.camera.sources.folder import FolderBookmark

    folder = _folder(tmp_path, 3)
    bookmark = FolderBookmark()
    settings = FolderSettings(path=str(folder), rate_hz=1000.0, loop=False)
    first = FolderSource(settings, bookmark=bookmark)
    first.open()
    assert first.read(0.1).index == 0 and first.read(0.1).index == 1
    again = FolderSource(settings, bookmark=bookmark)
    again.open()
    assert again.read(0.1).index == 2  # same files: resumes
    write_frame(folder, "f3", _rgb(3))
    changed = FolderSource(settings, bookmark=bookmark)
    changed.open()
    assert changed.read(0.1).index == 0


def test_a_folder_away_and_back_resumes_at_the_frame_that_was_due(tmp_path):
    """An unplugged folder loses no frame: the one due while it was away is played when it is back
    (a frame that is there but unreadable is skipped instead)."""
    from services.camera.sources.folder import FolderBookmark

    folder = _folder(tmp_path / "rec", 4)
    bookmark = FolderBookmark()
    settings = FolderSettings(path=str(folder), rate_hz=1000.0, loop=False)
    src = FolderSource(settings, bookmark=bookmark)
    src.open()
    assert src.read(0.1).index == 0
    folder.rename(tmp_path / "away")
    with pytest.raises(SourceError):
        src.read(0.1)
    (tmp_path / "away").rename(folder)
    back = FolderSource(settings, bookmark=bookmark)
    back.open()
    assert back.read(0.1).index == 1
