"""Issue 15's must-show: a short lockstep episode is recorded; its camera, depth, camera model,
odometry, clock and goal, replayed in lockstep into a fresh live perception + memory + planner,
give the same perception/target and cmd_vel sequences (same encoder, same config: the loop is
deterministic in lockstep, so any difference is the recording or the replay changing something)."""

from __future__ import annotations

import threading

import pytest

from ezreal.recording.episode import LOCKSTEP_INPUTS, SERVICES, alive, record_episode, start_services
from ezreal.recording.player import Player
from ezreal.recording.reader import read_all
from ezreal.recording.recorder import Recorder
from ezreal.recording.schedule import lockstep_plan, select
from shared import messages as m
from shared.codec import decode
from shared.config import load_config
from shared.testing import wait_for

pytest.importorskip("mujoco")

ROBOT = "test"
SIM_S = 1.5  # 16 frames at 10 Hz: short, yet perception, memory and planner all answer every one


def _outputs(path) -> tuple[dict[int, dict], dict[int, bytes]]:
    """perception/target and cmd_vel by frame seq. A service that answers a frame the driver re-sent
    sends the same answer again: kept once, after checking it is the same."""
    msgs, _ = read_all(path)
    targets: dict[int, dict] = {}
    cmds: dict[int, bytes] = {}
    for x in msgs:
        if x.stream == "perception/target":
            t = decode(x.data, m.TargetObservation).model_dump(mode="json", exclude={"latency_ms"})  # wall time
            assert targets.setdefault(t["seq"], t) == t
        elif x.stream == "cmd_vel":
            k = decode(x.data, m.Twist).seq
            if k is None:  # the planner's stop on shutdown, not an answer to a frame
                continue
            assert cmds.setdefault(k, x.data) == x.data
    return targets, cmds


@pytest.mark.slow
@pytest.mark.timeout(600)
def test_a_recorded_lockstep_episode_replayed_gives_the_same_targets_and_commands(graph, tmp_path):
    cfg = load_config()
    # 1. the episode, recorded: simulated driver in lockstep + the three services
    ep = record_episode(graph, tmp_path / "episode.mcap", tmp_path / "a", robot=ROBOT, sim_s=SIM_S, cfg=cfg)
    assert ep.recorder["dropped"] == 0 and not ep.recorder["malformed"]
    assert ep.driver_health["lockstep_timeouts"] == 0
    targets_a, cmds_a = _outputs(ep.path)
    last = ep.frames - 1
    assert sorted(targets_a) == list(range(last + 1)) and sorted(cmds_a) == list(range(last + 1))
    assert any(decode(c, m.Twist).linear > 0 for c in cmds_a.values())  # it drove

    # 2. the same inputs from the file, in lockstep, into fresh services
    recorded, _ = read_all(ep.path)
    plan = lockstep_plan(select(recorded, only=LOCKSTEP_INPUTS))
    assert [f.seq for f in plan.frames] == list(range(last + 1)), [f.seq for f in plan.frames]
    assert "goal" in {x.stream for x in plan.prelude}, [x.stream for x in plan.prelude]
    b_path = tmp_path / "replayed.mcap"
    rec_b = Recorder(graph.session(), ROBOT, b_path, streams={"perception/target", "cmd_vel"})
    start_services(graph, ROBOT, tmp_path / "b", cfg)
    probe = graph.session()
    assert wait_for(lambda: alive(probe, ROBOT) >= set(SERVICES), 120, 0.2)
    player = Player(graph.session(), ROBOT)
    try:
        assert not player.wait_subscribers(set(LOCKSTEP_INPUTS), 30)
        player.play_lockstep(plan, threading.Event(), timeout_s=60.0)
    finally:
        player.close()
    assert player.stats.timeouts == 0 and player.stats.answered == last + 1
    assert wait_for(lambda: rec_b.writer.counts.get("cmd_vel", 0) >= last + 1, 30, 0.2), rec_b.stats()
    rec_b.stop()
    targets_b, cmds_b = _outputs(b_path)
    assert sorted(targets_b) == sorted(targets_a)
    for k, ta in targets_a.items():
        assert targets_b[k] == ta, f"perception/target {k} differs"
    assert cmds_b == cmds_a  # byte for byte, every frame
