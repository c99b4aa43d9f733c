"""`ezreal bench camera` runs end to end (a short run) and prints its figures as one JSON object."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

pytest.importorskip("pyrealsense2", reason="pyrealsense2 (dev extra) with libusb-1.0-0 (make sysdeps)")

REPO = Path(__file__).resolve().parent.parent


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
