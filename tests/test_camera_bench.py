"""`ezreal bench camera` runs end to end (a short run) and prints its figures as one JSON object."""

from __future__ import annotations

import importlib.util
import json
import subprocess
import sys
from pathlib import Path

import pytest

from ezreal.bench.camera import sdk_latencies_ms


def test_sdk_latency_pairs_frames_by_their_own_seq_when_one_was_lost():
    """Fails on the code before (seq = rank among received frames): frame 1 lost on the way to the
    bench shifted every later frame onto the next frame's hand-off, a negative latency in CI."""
    injected = [0.0, 1 / 30, 2 / 30, 3 / 30]
    handed = {seq: injected[seq] + 0.002 for seq in range(4)}  # 2 ms in the SDK and source
    received = {0: (0.010, 0), 2: (2 / 30 + 0.010, 2), 3: (3 / 30 + 0.010, 3)}  # frame 1 never arrived
    assert sdk_latencies_ms(received, handed, injected, warmup=0) == pytest.approx([2.0, 2.0, 2.0])


needs_realsense = pytest.mark.skipif(importlib.util.find_spec("pyrealsense2") is None,
                                     reason="pyrealsense2 (dev extra) with libusb-1.0-0 (make sysdeps)")

REPO = Path(__file__).resolve().parent.parent


@needs_realsense
@pytest.mark.timeout(180)
def test_bench_camera_reports_latency_and_cpu_per_frame():
    r = subprocess.run([sys.executable, "-m", "ezreal.cli", "bench", "camera", "--frames", "30", "--warmup", "10",
                        "--width", "320", "--height", "240", "--json"], capture_output=True, text=True, timeout=150,
                       cwd=REPO)
    assert r.returncode == 0, r.stderr
    rep = json.loads(r.stdout)
    assert rep["resolution"] == "320x240" and rep["frames_injected"] == 30
    assert rep["frames_received"] >= 25
    assert 0 < rep["sdk_source_ms_p50"] <= rep["latency_ms_p50"] < 200
    assert rep["latency_ms_p50"] <= rep["latency_ms_p95"] <= rep["latency_ms_max"]
    assert 0 < rep["cpu_ms_per_frame"] < 1000 / 30  # the camera process keeps up with 30 fps
