"""`ezreal bench ros2` runs end to end (a short phase) and every phase's messages get through the
bridge process to the stand-in ROS 2 node, with the figures it promises."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest


@pytest.mark.slow
@pytest.mark.timeout(180)
def test_bench_ros2_prints_latency_and_cpu_for_every_phase():
    proc = subprocess.run([sys.executable, "-m", "ezreal.cli", "bench", "ros2", "--phase-s", "1.5", "--json"],
                          capture_output=True, text=True, timeout=170)
    assert proc.returncode == 0, proc.stderr[-2000:]
    f = json.loads(proc.stdout)
    assert set(f["phases"]) == {"odom", "image", "depth"}
    for kind, p in f["phases"].items():
        assert p["sent"] > 0 and p["bridged"] >= 0.9 * p["sent"], (kind, p)
        assert p["added_ms"]["p50"] is not None and p["bridge_cpu_ms_per_msg"] >= 0.0, (kind, p)
    assert f["phases"]["odom"]["rate_hz"] == 50.0 and f["phases"]["image"]["rate_hz"] == 10.0
