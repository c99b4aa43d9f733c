"""The camera service's pure cores: clock mapping, depth units, calibration files, config, mount, and
the capture thread's stall / re-open / backoff logic against scripted sources."""

from __future__ import annotations

import threading
import time
from pathlib import Path

import cv2
import numpy as np
import pytest

from services.camera.calibration import Undistorter, ideal_pinhole, load_calibration
from services.camera.capture import Capture
from services.camera.clock import DeviceClockMap
from services.camera.config import CameraConfig, Mount, load_camera_config
from services.camera.depth import to_metres
from services.camera.extrinsics import base_camera
from services.camera.frames import CameraModel, Frame, Source, SourceError
from shared.config import ConfigError, load_config
from shared.testing import wait_for

# --- clock -----------------------------------------------------------------------------------


def test_clock_map_takes_the_fastest_frame_and_never_stamps_in_the_future():
    cm = DeviceClockMap(window_s=10.0)
    offset = 1000.0
    rng = np.random.default_rng(0)
    stamps = []
    for k in range(100):
        dev = 5.0 + k / 30
        latency = 0.004 + rng.uniform(0, 0.02) if k != 40 else 0.001  # one frame comes through fast
        host = dev + offset + latency
        stamp = cm.update(dev, host)
        assert stamp <= host
        stamps.append(stamp - (dev + offset))
    assert stamps[-1] == pytest.approx(0.001, abs=1e-9)   # the true exposure time to the best latency
    assert max(stamps) <= 0.0241


def test_clock_map_follows_drift_and_restarts_on_a_device_reset():
    cm = DeviceClockMap(window_s=2.0)
    for k in range(300):  # 100 ppm drift over 10 s: the window follows it
        dev = k / 30
        cm.update(dev, 1000.0 + dev * (1 + 1e-4) + 0.005)
    assert cm.offset == pytest.approx(1000.0 + (299 / 30) * 1e-4 + 0.005, abs=3e-4)
    cm.update(0.0, 1000.0 + 10.5)  # device clock back to zero: re-plugged
    assert cm.resets == 1
    assert cm.offset == pytest.approx(1010.5)


# --- depth -----------------------------------------------------------------------------------


def test_depth_units_to_metres_bit_for_bit_with_holes_and_range_as_inf():
    raw = np.array([[0, 1, 1000], [20000, 65535, 7]], np.uint16)
    d = to_metres(raw, 0.001, max_m=20.0)
    assert d.dtype == np.float32
    expected = raw.astype(np.float32) * np.float32(0.001)
    assert np.isinf(d[0, 0]) and np.isinf(d[1, 1])            # no return; beyond max_depth_m
    assert d[0, 1] == expected[0, 1] and d[0, 2] == expected[0, 2] and d[1, 2] == expected[1, 2]
    assert d[1, 0] == expected[1, 0]                          # exactly 20 m is kept
    with pytest.raises(ValueError, match="scale"):
        to_metres(raw, 0.0)


# --- calibration -----------------------------------------------------------------------------


def _calibrate_like_opencv(path: Path, K: np.ndarray, D: np.ndarray, size: tuple[int, int]) -> None:
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_WRITE)
    fs.write("image_width", size[0])
    fs.write("image_height", size[1])
    fs.write("camera_matrix", K)
    fs.write("distortion_coefficients", D)
    fs.release()


@pytest.mark.parametrize("ext", [".yaml", ".json"])
def test_calibration_file_as_opencv_writes_it(tmp_path, ext):
    K = np.array([[500.0, 0.0, 319.5], [0.0, 502.0, 239.5], [0.0, 0.0, 1.0]])
    D = np.array([[-0.2, 0.05, 0.001, -0.002, 0.0]])
    _calibrate_like_opencv(tmp_path / f"cal{ext}", K, D, (640, 480))
    cal = load_calibration(tmp_path / f"cal{ext}")
    assert (cal.width, cal.height) == (640, 480)
    assert np.array_equal(cal.K, K) and np.array_equal(cal.dist, D.ravel())
    half = cal.scaled_to(320, 240)
    assert half.K[0, 0] == 250.0 and half.K[1, 2] == pytest.approx(119.75)
    with pytest.raises(SourceError, match="aspect"):
        cal.scaled_to(640, 360)


def test_calibration_ros_layout_and_errors_name_the_field(tmp_path):
    ros = tmp_path / "ros.yaml"
    ros.write_text("%YAML:1.0\n---\nimage_width: 64\nimage_height: 48\n"
                   "camera_matrix:\n  rows: 3\n  cols: 3\n  data: [40.0, 0.0, 32.0, 0.0, 41.0, 24.0, 0.0, 0.0, 1.0]\n"
                   "distortion_coefficients:\n  rows: 1\n  cols: 5\n  data: [0.1, 0.0, 0.0, 0.0, 0.0]\n")
    cal = load_calibration(ros)
    assert cal.K[1, 1] == 41.0 and cal.dist[0] == pytest.approx(0.1)
    bad = tmp_path / "bad.yaml"
    bad.write_text("%YAML:1.0\n---\nimage_width: 64\nimage_height: 48\n"
                   "camera_matrix:\n  rows: 3\n  cols: 3\n  data: [40.0, 0.0, 32.0, 0.0, 41.0, 24.0, 0.0, 0.0, 1.0]\n")
    with pytest.raises(SourceError, match="no distortion coefficients"):
        load_calibration(bad)
    with pytest.raises(SourceError, match="does not exist"):
        load_calibration(tmp_path / "nope.yaml")


def test_undistorter_maps_to_the_pinhole_of_get_optimal_new_camera_matrix(tmp_path):
    K = np.array([[60.0, 0.0, 31.5], [0.0, 60.0, 23.5], [0.0, 0.0, 1.0]])
    D = np.array([-0.3, 0.1, 0.0, 0.0, 0.0])
    _calibrate_like_opencv(tmp_path / "c.yaml", K, D, (64, 48))
    cal = load_calibration(tmp_path / "c.yaml")
    und = Undistorter(cal, alpha=0.0)
    newK, _ = cv2.getOptimalNewCameraMatrix(K, D, (64, 48), 0.0, (64, 48))
    assert np.array_equal(und.K, newK)
    img = np.random.default_rng(1).integers(0, 255, (48, 64, 3), np.uint8)
    mx, my = cv2.initUndistortRectifyMap(K, D, None, newK, (64, 48), cv2.CV_16SC2)
    assert np.array_equal(und(img), cv2.remap(img, mx, my, cv2.INTER_LINEAR))
    assert ideal_pinhole(640, 480, 90.0)[0, 0] == pytest.approx(320.0)


# --- config, mount ---------------------------------------------------------------------------


def test_config_defaults_validate_and_bad_values_name_the_field():
    cc = load_camera_config(load_config())
    assert cc == CameraConfig()  # config/defaults/camera.json5 holds exactly the model's defaults
    with pytest.raises(ConfigError, match=r"camera\.nosuch"):
        load_config(None, ["camera.nosuch=1"])
    with pytest.raises(ConfigError, match=r"camera\.realsense\.fps"):
        load_camera_config(load_config(None, ["camera.realsense.fps=0"]))
    with pytest.raises(ConfigError, match=r"camera\.node\.reopen_backoff_max_s|camera\.node"):
        load_camera_config(load_config(None, ["camera.node.reopen_backoff_max_s=0.1"]))
    assert load_camera_config(load_config(None, ["camera.realsense.serial=123456"])).realsense.serial == "123456"


def test_default_mount_is_the_simulators_camera():
    from services.base_driver.sim.config import load_sim_config
    from services.base_driver.sim.mjcf import camera_extrinsics

    sim = camera_extrinsics(load_sim_config(load_config()))
    ours = base_camera(Mount())
    assert np.array_equal(ours.t, sim.t) and np.allclose(ours.q, sim.q, atol=1e-15)
    tilted = base_camera(Mount(pitch_deg=10.0))
    assert tilted.R[2, 2] < 0  # optical z (forward) points below the horizon when pitched down


# --- capture thread --------------------------------------------------------------------------


class Scripted(Source):
    """A source that delivers frames while `alive` is set, fails to open while `pluggable` is clear."""

    name = "scripted"

    def __init__(self, shared: dict) -> None:
        self.s = shared

    def open(self) -> None:
        self.s["opens"] += 1
        if not self.s["plugged"].is_set():
            raise SourceError("no device", "no_device")

    def read(self, timeout_s: float) -> Frame | None:
        if not self.s["plugged"].is_set() and self.s["raise_when_unplugged"]:
            raise SourceError("unplugged", "io")
        if not self.s["alive"].is_set() or not self.s["plugged"].is_set():
            time.sleep(timeout_s)
            return None
        time.sleep(0.01)
        self.s["k"] += 1
        rgb = np.full((4, 4, 3), self.s["k"] % 256, np.uint8)
        return Frame(rgb=rgb, depth=None, model=CameraModel(4, 4, np.eye(3)), stamp=time.time(), index=self.s["k"])

    def close(self) -> None:
        self.s["closes"] += 1


def _scripted(raise_when_unplugged: bool = False) -> dict:
    s = {"opens": 0, "closes": 0, "k": 0, "alive": threading.Event(), "plugged": threading.Event(),
         "raise_when_unplugged": raise_when_unplugged}
    s["alive"].set()
    s["plugged"].set()
    return s


def test_capture_stall_closes_and_reopens_then_recovers():
    s = _scripted()
    frames: list[Frame] = []
    cap = Capture(lambda: Scripted(s), frames.append, stall_s=0.1, backoff_initial_s=0.05, backoff_max_s=0.2,
                  first_frame_s=0.1)
    cap.start()
    try:
        assert wait_for(lambda: len(frames) >= 3, 5)
        s["alive"].clear()  # a stalled device: reads return nothing
        assert wait_for(lambda: cap.snapshot()["stalls"] >= 1, 5)
        assert s["closes"] >= 1 and cap.snapshot()["last_error"].startswith("no frame for")
        n = len(frames)
        s["alive"].set()
        assert wait_for(lambda: len(frames) > n + 2, 5)
        assert cap.snapshot()["opens"] >= 2 and cap.snapshot()["state"] == "streaming"
    finally:
        cap.stop()
    assert cap.snapshot()["state"] == "stopped"


def test_capture_backs_off_while_unplugged_and_comes_back():
    s = _scripted(raise_when_unplugged=True)
    frames: list[Frame] = []
    cap = Capture(lambda: Scripted(s), frames.append, stall_s=0.1, backoff_initial_s=0.05, backoff_max_s=0.4)
    cap.start()
    try:
        assert wait_for(lambda: len(frames) >= 2, 5)
        s["plugged"].clear()
        assert wait_for(lambda: cap.snapshot()["open_failures"] >= 3, 5)
        st = cap.snapshot()
        assert st["read_errors"] == 1 and st["last_error_kind"] == "no_device" and st["state"] == "opening"
        # backoff doubles: 0.05, 0.1, 0.2, 0.4, 0.4 ... -> in 1 s no more than ~6 attempts, not hundreds
        before = s["opens"]
        time.sleep(1.0)
        assert s["opens"] - before <= 5
        n = len(frames)
        s["plugged"].set()
        assert wait_for(lambda: len(frames) > n + 2, 5)
    finally:
        cap.stop()


def test_capture_drops_a_bad_frame_instead_of_handing_it_on():
    class Bad(Source):
        def open(self) -> None:
            pass

        def read(self, timeout_s: float) -> Frame | None:
            time.sleep(0.01)
            return Frame(rgb=np.zeros((4, 5, 3), np.uint8), depth=None, model=CameraModel(4, 4, np.eye(3)),
                         stamp=time.time(), index=0)

        def close(self) -> None:
            pass

    frames: list[Frame] = []
    cap = Capture(Bad, frames.append, stall_s=0.5, backoff_initial_s=0.05, backoff_max_s=0.1)
    cap.start()
    try:
        assert wait_for(lambda: cap.snapshot()["read_errors"] >= 2, 5)
        assert frames == [] and "rgb is uint8 (4, 5, 3)" in cap.snapshot()["last_error"]
    finally:
        cap.stop()


def test_a_read_that_never_returns_shows_as_hung_then_recovers():
    release = threading.Event()

    class Blocking(Source):
        def __init__(self) -> None:
            self.k = 0

        def open(self) -> None:
            pass

        def read(self, timeout_s: float) -> Frame | None:
            self.k += 1
            if self.k == 3:
                release.wait(10)  # a driver stuck in the kernel: ignores the timeout
            time.sleep(0.01)
            return Frame(rgb=np.zeros((4, 4, 3), np.uint8), depth=None, model=CameraModel(4, 4, np.eye(3)),
                         stamp=time.time(), index=self.k)

        def close(self) -> None:
            pass

    frames: list[Frame] = []
    cap = Capture(Blocking, frames.append, stall_s=0.1, backoff_initial_s=0.05, backoff_max_s=0.1, first_frame_s=0.1)
    cap.start()
    try:
        assert wait_for(lambda: cap.snapshot()["state"] == "hung", 5)
        n = len(frames)
        assert n == 2
        release.set()
        assert wait_for(lambda: len(frames) > n and cap.snapshot()["state"] == "streaming", 5)
    finally:
        release.set()
        cap.stop()
