"""`ezreal demo --record`: the episode's every stream in a finished MCAP file beside result.json."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest


@pytest.mark.slow
@pytest.mark.timeout(400)
def test_demo_record_writes_a_finished_recording_of_every_stream(tmp_path):
    run = [sys.executable, "-m", "ezreal.cli"]
    proc = subprocess.run([*run, "demo", "--max-sim-time", "1", "--out", str(tmp_path), "--record"],
                          capture_output=True, text=True, timeout=380)
    assert proc.returncode == 0, proc.stderr[-3000:]
    info = subprocess.run([*run, "record", "info", str(tmp_path / "run.mcap"), "--json"], capture_output=True,
                          text=True, timeout=60)
    assert info.returncode == 0, info.stderr
    s = json.loads(info.stdout)
    counts = {c["stream"]: c["count"] for c in s["channels"]}
    frames = json.loads((tmp_path / "result.json").read_text())["sim_time_s"] * 10 + 1
    assert s["complete"] and s["recorder"]["dropped"] == 0 and not s["recorder"]["malformed"]
    for stream in ("camera/rgb", "camera/depth", "odom", "clock", "perception/target", "memory/heading", "cmd_vel"):
        assert counts[stream] >= frames - 1, (stream, counts)
    assert {"camera/info", "goal", "planner/state", "planner/grid"} <= set(counts)
