"""`ezreal bench failsafe`, CI-sized: two kill -9 trials of the commander against the Scout driver and
its emulator, real processes on loopback, and the JSON the bench prints."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent


@pytest.mark.timeout(180)
def test_failsafe_bench_json_small_run():
    r = subprocess.run([sys.executable, "-m", "ezreal.cli", "bench", "failsafe", "--json", "--trials", "2",
                        "--faults", "kill_commander", "--drivers", "scout", "--topology", "local"],
                       cwd=REPO, capture_output=True, text=True, timeout=170)
    assert r.returncode == 0, r.stderr[-3000:]
    f = json.loads(r.stdout)
    assert f["trials"] == 2 and f["topology"] == "local" and f["speed_mps"] == 1.0
    assert f["cmd_timeout_ms"] == 250.0 and f["stop_decel_mps2"] == 2.5 and f["model_braking_ms"] == 400.0
    assert list(f["faults"]) == ["kill_commander"] and list(f["results"]) == ["scout"]
    res = f["results"]["scout"]["kill_commander"]
    assert res["n"] == 2 and res["missed"] == 0 and len(f["raw"]["scout"]["kill_commander"]) == 2
    assert set(res["zero_ms"]) == {"p50", "max"} and set(res["still_ms"]) == {"p50", "max"}
    assert res["v0_mps_min"] >= 0.97
    # the liveliness path, not the watchdog: the zero command comes well before 250 ms ...
    assert res["zero_ms"]["max"] < f["cmd_timeout_ms"]
    # ... and the base then brakes as the model says (v0 / stop_decel = 400 ms)
    assert 0.9 <= res["braking_over_model"]["p50"] <= 1.15
    assert res["still_ms"]["max"] >= res["zero_ms"]["max"]
    g = res["goal"]
    assert g["zero_ms"] == 300.0 and g["still_ms"] == 600.0 and isinstance(g["met"], bool)
    assert f["goals_met"] == g["met"]
