"""The whole stack, closed loop: router + four services as processes over real Zenoh, lockstep."""

from __future__ import annotations

import json

import pytest

from ezreal.eval.episode import SCORING_VERSION, log_from_files, rescored
from ezreal.eval.episode_runner import EpisodeSpec, run_episode


@pytest.mark.slow
@pytest.mark.timeout(900)
def test_open_episode_arrives(tmp_path):
    spec = EpisodeSpec(seed=1, scenario="open", max_sim_time_s=200.0)
    result = run_episode(spec, tmp_path)
    assert (tmp_path / "result.json").exists()
    saved = json.loads((tmp_path / "result.json").read_text())
    assert saved["success"] is True, (saved["final_distance_m"], saved["end_reason"])
    assert saved["final_distance_m"] <= 5.0
    assert result["final_state"] == "ARRIVED"
    assert result["path_length_m"] > 30.0
    # the services' counters come with the result: this one ran as designed, no lockstep timeout
    health = saved["services_health"]
    assert {"perception/pyramid", "memory/fused", "planner/default"} <= set(health)
    assert health["planner/default"]["extra"]["lockstep_timeouts"] == 0
    assert health["perception/pyramid"]["extra"]["counts"]["frames_without_goal"] == 0  # goal before frame 0
    # the folder holds the whole log: scoring it again from its files gives what the run gave
    log = log_from_files(json.loads((tmp_path / "steps.json").read_text()),
                         json.loads((tmp_path / "trace.json").read_text()), saved)
    assert len(log.perception) >= len(log.steps) > 100
    again = rescored({**saved, "scoring_version": None}, log)
    assert (again["invisibility_events"], again["scoring_version"]) == (saved["invisibility_events"], SCORING_VERSION)


@pytest.mark.slow
@pytest.mark.timeout(900)
def test_arrives_when_perception_sends_no_depth(tmp_path):
    """Remote perception subscribes no camera/depth (a frame is 1.2 MB on the link) and sends no
    depth_at_anchor: the planner reads the target's depth from its own depth frame, in the boxes of
    the target's fine tiles, and still arrives (before issue 12 it pursued and never declared)."""
    spec = EpisodeSpec(seed=1, scenario="open", max_sim_time_s=200.0, overrides=["perception.node.use_depth=false"])
    result = run_episode(spec, tmp_path)
    assert result["success"] is True and result["final_state"] == "ARRIVED", result["end_reason"]
    health = result["services_health"]
    assert health["planner/default"]["extra"]["target_depth_own"] > 100


def test_a_rerun_in_the_same_folder_starts_without_the_stopped_runs_memory(tmp_path, monkeypatch):
    """A bench run stopped mid-episode left memory_state/ behind; memory restores a window on start
    for the same robot and goal, so the resumed episode began with the stopped run's keyframes (two
    ablation records of 2026-12-24 had 20 and 12). The episode's folder is emptied before anything
    starts."""
    import ezreal.eval.episode_runner as er

    state = tmp_path / "memory_state"
    state.mkdir()
    (state / "window-sim.msgpack").write_bytes(b"the stopped run's window")
    (tmp_path / "logs").mkdir()
    (tmp_path / "logs" / "memory.log").write_text("restored 20 keyframe(s)\n")
    (tmp_path / "result.json").write_text("{}")
    seen = {}

    class Stop(Exception):
        pass

    class NoLaunch:
        def __init__(self, log_dir):
            seen["state"] = sorted(p.name for p in tmp_path.rglob("*"))
            raise Stop

    monkeypatch.setattr(er, "Launcher", NoLaunch)
    with pytest.raises(Stop):
        er.run_episode(EpisodeSpec(seed=1, scenario="open"), tmp_path)
    assert seen["state"] == []
