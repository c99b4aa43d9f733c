"""Issue 15's must-show: a short lockstep episode is recorded; its camera, depth, camera model,
odometry, clock and goal, replayed in lockstep into a fresh live perception + memory + planner,
give the same perception/target and cmd_vel sequences (same encoder, same config: the loop is
deterministic in lockstep, so any difference is the recording or the replay changing something)."""

from __future__ import annotations

import argparse

import pytest

from ezreal.recording.player import Player
from ezreal.recording.reader import read_all
from ezreal.recording.recorder import Recorder
from ezreal.recording.schedule import lockstep_plan, select
from shared import keys
from shared import messages as m
from shared.codec import decode, encode
from shared.config import load_config
from shared.testing import wait_for

pytest.importorskip("mujoco")

ROBOT = "test"
SIM_S = 1.5  # 16 frames at 10 Hz: short, yet perception, memory and planner all answer every one
INPUTS = ["camera/rgb", "camera/depth", "camera/info", "odom", "clock", "goal"]


def _node(module, argv: list[str], cfg: dict):
    p = argparse.ArgumentParser()
    module.add_arguments(p)
    return module.build_node(p.parse_args(argv), cfg)


def _services(tmp, cfg):
    from services.memory import cli as memory_cli
    from services.perception import cli as perception_cli
    from services.planner import cli as planner_cli

    return [_node(perception_cli, ["--encoder", "compact"], cfg),
            _node(memory_cli, ["--state-dir", str(tmp)], cfg),
            _node(planner_cli, ["--max-time", "60"], cfg)]


def _alive(session) -> set[str]:
    return {keys.parse_alive(str(r.ok.key_expr))[1] for r in session.liveliness().get(keys.alive_pattern(ROBOT),
                                                                                    timeout=0.5) if r.ok}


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
    from services.base_driver import cli as driver_cli

    cfg = load_config()
    probe = graph.session()
    a_path, b_path = tmp_path / "episode.mcap", tmp_path / "replayed.mcap"

    # 1. the episode, recorded: simulated driver in lockstep + the three services
    rec = Recorder(graph.session(), ROBOT, a_path)
    threads = [graph.start(n, robot=ROBOT, clock_kind="sim") for n in _services(tmp_path / "mem_a", cfg)]
    assert wait_for(lambda: _alive(probe) >= {"perception", "memory", "planner"}, 120, 0.2)
    goal = m.Goal(prompt="the water tower", episode_id="replay-test", target_kind="water_tower")
    goal_pub = probe.declare_publisher(keys.stream(ROBOT, "goal"))
    holding = [t.node for t in threads]
    assert wait_for(lambda: goal_pub.put(encode(goal)) or all(
        n.ctx.health.extra.get("goal") == goal.episode_id for n in holding), 30, 0.2)
    driver = _node(driver_cli, ["--driver", "sim", "--seed", "1", "--scenario", "open", "--target", "water_tower",
                                "--lockstep", "--max-sim-time", str(SIM_S)], cfg)
    drv = graph.start(driver, robot=ROBOT, clock_kind="sim")
    assert wait_for(lambda: driver._ended, 300, 0.2), f"driver at frame {driver.k}"
    last = driver.k
    assert wait_for(lambda: _answered(rec, last), 60, 0.2)
    drv.stop()
    for t in threads:
        t.stop()
    stats = rec.stop()
    assert stats["dropped"] == 0 and not stats["malformed"]
    targets_a, cmds_a = _outputs(a_path)
    assert len(cmds_a) >= last + 1 and len(targets_a) >= last + 1
    assert driver.ctx.health.extra["lockstep_timeouts"] == 0

    # 2. the same inputs from the file, in lockstep, into fresh services
    recorded, _ = read_all(a_path)
    plan = lockstep_plan(select(recorded, only=INPUTS))
    assert len(plan.frames) == last + 1 and [x.stream for x in plan.prelude] == ["goal"] * len(plan.prelude)
    rec_b = Recorder(graph.session(), ROBOT, b_path, streams={"perception/target", "cmd_vel"})
    for n in _services(tmp_path / "mem_b", cfg):
        graph.start(n, robot=ROBOT, clock_kind="sim")
    assert wait_for(lambda: _alive(probe) >= {"perception", "memory", "planner"}, 120, 0.2)
    player = Player(graph.session(), ROBOT)
    try:
        assert not player.wait_subscribers(set(INPUTS), 30)
        import threading

        player.play_lockstep(plan, threading.Event(), timeout_s=60.0)
    finally:
        player.close()
    assert player.stats.timeouts == 0 and player.stats.answered == last + 1
    assert wait_for(lambda: rec_b.writer.counts.get("cmd_vel", 0) >= last + 1, 30, 0.2), rec_b.stats()
    rec_b.stop()
    targets_b, cmds_b = _outputs(b_path)
    assert sorted(targets_a) == list(range(last + 1)) and sorted(targets_b) == sorted(targets_a)
    for k, ta in targets_a.items():
        assert targets_b[k] == ta, f"perception/target {k} differs"
    assert sorted(cmds_a) == list(range(last + 1))
    assert cmds_b == cmds_a  # byte for byte, every frame
    assert any(decode(c, m.Twist).linear > 0 for c in cmds_a.values())  # it drove


def _answered(rec: Recorder, seq: int) -> bool:
    return rec.writer.counts.get("cmd_vel", 0) >= seq + 1
