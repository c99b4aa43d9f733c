"""`ezreal bench latency`: the join of bus observations into per-frame hops, and a tiny wall-clock run."""

from __future__ import annotations

import json

import pytest

from ezreal.cli import main
from ezreal.eval.latency_join import HOPS, Event, join, summarise


def test_join_times_each_frame_to_the_first_command_after_its_heading():
    ev = [
        Event("target", 10.050, seq=1, stamp=10.000, latency_ms=30.0),   # captured 10.000, out 10.050
        Event("cmd", 10.055, seq=0),                                     # before heading 1: not its answer
        Event("heading", 10.060, seq=1),
        Event("cmd", 10.100, seq=1),                                     # answers frame 1
        Event("cmd", 10.120, seq=2),                                     # nothing waiting
        Event("target", 10.150, seq=2, stamp=10.100, latency_ms=20.0),
        Event("heading", 10.155, seq=2),
        Event("target", 10.250, seq=3, stamp=10.200, latency_ms=20.0),
        Event("heading", 10.260, seq=3),                                 # frame 2 superseded: no cmd between
        Event("cmd", 10.300, seq=3),
        Event("heading", 10.400, seq=9),                                 # no target seen for it
        Event("target", 10.450, seq=4, stamp=10.400),                    # never got a heading
        Event("target", 10.451, seq=4, stamp=10.400),                    # re-sent
        Event("heading", 10.520, seq=5),                                 # stamped before its own target
        Event("target", 10.530, seq=5, stamp=10.480, latency_ms=10.0),
        Event("cmd", 10.560, seq=5),
    ]
    frames, counts = join(ev)
    assert [f.seq for f in frames] == [1, 3, 5]
    f1 = frames[0]
    assert f1.total_ms == pytest.approx(100.0) and f1.perception_ms == 30.0
    assert f1.to_perception_ms == pytest.approx(20.0) and f1.memory_ms == pytest.approx(10.0)
    assert f1.planner_ms == pytest.approx(40.0)
    assert frames[1].total_ms == pytest.approx(100.0) and frames[1].planner_ms == pytest.approx(40.0)
    f5 = frames[2]
    assert f5.memory_ms == 0.0 and f5.to_perception_ms == pytest.approx(30.0) and f5.total_ms == pytest.approx(80.0)
    assert f5.to_perception_ms + f5.perception_ms + f5.memory_ms + f5.planner_ms == pytest.approx(f5.total_ms)
    assert counts == {"targets": 5, "headings_without_target": 1, "duplicate_messages": 1, "superseded": 1,
                      "reordered": 1, "targets_without_heading": 1, "headings_without_command": 0}
    s = summarise(frames)
    assert s["frames"] == 3 and s["total_ms"]["p50"] == pytest.approx(100.0)
    assert set(s["hops"]) == set(HOPS)


@pytest.mark.timeout(400)
def test_tiny_wall_clock_run_reports_hops_that_add_up(tmp_path, capsys):
    assert main(["bench", "latency", "--json", "--frames", "8", "--warmup", "3", "--timeout", "120",
                 "--out", str(tmp_path), "--compare-set", "planner.node.control_rate_hz=20"]) == 0
    both = json.loads(capsys.readouterr().out)
    assert set(both) == {"compact", "compact +planner.node.control_rate_hz=20"}
    other = both["compact +planner.node.control_rate_hz=20"]  # the same stack again, with the override
    assert other["complete"] and other["planner_control_rate_hz"] == 20.0
    assert other["overrides"] == ["planner.node.control_rate_hz=20"]
    r = both["compact"]
    assert r["complete"] and r["frames"] == 8 and r["camera_hz"] == 10.0 and r["goal_p99_ms"] == 120.0
    for stat in (r["total_ms"], *r["hops"].values()):
        assert set(stat) == {"p50", "p99", "max", "mean"}
    t = r["total_ms"]
    assert 0 < t["p50"] <= t["p99"] <= t["max"] < 5000
    assert sum(h["mean"] for h in r["hops"].values()) == pytest.approx(t["mean"], abs=1e-6)
    assert r["hops"]["perception_ms"]["mean"] > 0 and r["meets_goal"] == (t["p99"] <= 120.0)
    assert r["perception_health"]["counts"]["frames"] >= 8 and r["planner_control_rate_hz"] == 10.0


def test_bad_arguments_fail_in_one_line(capsys):
    assert main(["bench", "latency", "--frames", "0"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "--frames" in err
    assert main(["bench", "latency", "--encoders", "compact", "--impl", "dense"]) == 2
    assert "perception.impl" in capsys.readouterr().err
    assert main(["bench", "latency", "--scenario", "moon"]) == 2
    assert "--scenario" in capsys.readouterr().err
    assert main(["bench", "latency", "--compare-set", "planner.node.no_such_key=1"]) == 2
    assert "planner.node.no_such_key" in capsys.readouterr().err
