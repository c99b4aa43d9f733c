"""Lockstep determinism: the verdict on two runs of one episode, and two real runs side by side."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from ezreal.eval.determinism import compare_runs, describe


def _write(folder, steps, transitions):
    folder.mkdir(parents=True)
    (folder / "steps.json").write_text(json.dumps(steps))
    (folder / "result.json").write_text(json.dumps({"state_transitions": transitions}))


def _steps(n, yaw_at=None):
    return [{"seq": k, "t": k / 10, "x": 0.1 * k, "y": 0.0, "yaw": 0.75 + (1e-12 if k == yaw_at else 0.0)}
            for k in range(n)]


TR = [{"seq": 0, "t": 0.0, "from": None, "to": "PURSUE", "reason": "visible"},
      {"seq": 40, "t": 4.0, "from": "PURSUE", "to": "MAINTAIN", "reason": "occluded"}]


def test_identical_runs_agree_and_any_difference_is_located(tmp_path):
    _write(tmp_path / "a", _steps(50), TR)
    _write(tmp_path / "b", _steps(50), TR)
    assert compare_runs(tmp_path / "a", tmp_path / "b")["identical"]
    _write(tmp_path / "c", _steps(50, yaw_at=2), TR)  # 1e-12 rad at the second frame: not identical
    v = compare_runs(tmp_path / "a", tmp_path / "c")
    assert not v["identical"] and v["first_pose_difference"] == 2 and "step 2" in describe(v)
    _write(tmp_path / "d", _steps(51), TR[:1])
    v = compare_runs(tmp_path / "a", tmp_path / "d")
    assert not v["identical"] and v["first_pose_difference"] is None
    assert v["steps"] == [50, 51] and v["first_transition_difference"] == 1
    _write(tmp_path / "e", _steps(50), [TR[0], {**TR[1], "t": 4.1}])
    assert compare_runs(tmp_path / "a", tmp_path / "e")["first_transition_difference"] == 1


@pytest.mark.slow
@pytest.mark.timeout(600)
def test_one_episode_run_twice_side_by_side_drives_the_same_path(tmp_path):
    """Mixed seed 503 parted at its second frame before issue 21 (frame 0 raced its odometry)."""
    cmd = [sys.executable, "-m", "ezreal.cli", "bench", "nav", "--methods", "full", "--scenarios", "mixed",
           "--seeds", "1", "--seed-start", "503", "--max-sim-time", "12", "--repeat", "2", "--jobs", "2",
           "--json", "--out", str(tmp_path)]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=500)
    assert proc.returncode == 0, proc.stderr[-3000:]
    figures = json.loads(proc.stdout)
    (verdict,) = figures["repeats"]
    assert verdict["identical"], describe(verdict)
    assert verdict["steps"][0] >= 100 and verdict["transitions"][0] >= 1
    assert figures["repeats_identical"] == 1 and (tmp_path / "repeat.md").exists()
    health = json.loads((tmp_path / "episodes" / "full" / "mixed-503" / "result.json").read_text())["services_health"]
    counts = health["perception/pyramid"]["extra"]["counts"]
    assert counts["no_odom"] == 0 and counts["default_intrinsics"] == 0 and counts["lockstep_aux_timeouts"] == 0
