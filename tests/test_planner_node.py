"""The planner node over a real in-process Zenoh graph: lockstep answers, stale odom, re-ID query."""

from __future__ import annotations

import time

import numpy as np
import pytest

from services.planner.config import PlannerConfig
from services.planner.node import PlannerNode
from shared import keys
from shared import messages as m
from shared.bus import Bus
from shared.codec import decode, encode
from shared.geometry import SE2, CameraIntrinsics, camera_pose_in_base
from shared.health import HealthCounters
from shared.testing import wait_for

K = CameraIntrinsics.from_vfov(64, 48, 60)
T_BC = camera_pose_in_base((0.0, 0.0, 0.55))


def config(**node) -> PlannerConfig:
    base = PlannerConfig()
    return base.model_copy(update={"node": base.node.model_copy(update=node)})


def target(seq: int, stamp: float, vis: str = "visible", bearing: float = 0.0) -> m.TargetObservation:
    return m.TargetObservation(
        seq=seq, stamp=stamp, prompt="water tower", visibility=vis, direction_world=(1.0, 0.0, 0.0),
        bearing_world=bearing, bearing_camera=0.0, anchor=(0, 1), anchor_pixel=(32.0, 24.0), anchor_score=0.3,
        level_stats=[], descriptor=np.ones(8, np.float32) / np.sqrt(8), encoder="test",
        robot_pose=m.Pose())


class Driver:
    """Plays the simulated driver, perception and memory for the planner under test."""

    def __init__(self, graph) -> None:
        self.bus = Bus(graph.session(), "test", HealthCounters("driver", "test"))
        self.pubs = {s: self.bus.publisher(s) for s in ("camera/info", "clock", "odom", "camera/depth",
                                                          "perception/target", "memory/heading")}
        self.cmds = self.bus.subscribe("cmd_vel", depth=64)
        self.states = self.bus.subscribe("planner/state", depth=64)
        self.grids = self.bus.subscribe("planner/grid", depth=8)

    def connected(self) -> bool:
        return all(p.has_subscribers() for s, p in self.pubs.items() if s != "clock")

    def info(self) -> None:
        self.pubs["camera/info"].put(m.CameraInfo(width=K.width, height=K.height, K=tuple(K.K.ravel()),
                                                  T_base_camera=m.Pose.from_se3(T_BC)))

    def frame(self, k: int, stamp: float, *, pose: SE2 | None = None, perception: bool = True,
              odom_stamp: float | None = None, depth: np.ndarray | None = None,
              obs: m.TargetObservation | None = None, heading: m.Heading | None = None) -> None:
        self._last = (k, stamp, dict(pose=pose, perception=perception, odom_stamp=odom_stamp, depth=depth, obs=obs,
                                     heading=heading))
        pose = pose or SE2()
        self.pubs["clock"].put(m.Clock(stamp=stamp, step=k))
        self.pubs["odom"].put(m.Odometry(seq=k, stamp=stamp if odom_stamp is None else odom_stamp,
                                         frame_id="odom", pose=m.Pose.from_se3(pose.to_se3())))
        if depth is None:
            depth = np.full((K.height, K.width), np.inf, np.float32)
            depth[K.height // 2 + 2:, :] = 3.0
        self.pubs["camera/depth"].put(m.DepthImage(seq=k, stamp=stamp, depth=depth))
        if perception:
            self.pubs["perception/target"].put(obs if obs is not None else target(k, stamp))
            self.pubs["memory/heading"].put(heading if heading is not None else
                                            m.Heading(seq=k, stamp=stamp, source="live", bearing_world=0.0))

    def wait_cmd(self, seq: int, timeout: float = 10.0, resend_s: float | None = None) -> list[m.Twist]:
        """Wait for cmd_vel `seq`. With resend_s, re-send the last frame every resend_s seconds while
        waiting, like the simulated driver (camera/depth drops on congestion: a loaded machine may
        lose a frame; the planner answers a re-sent frame it already answered with the same command)."""
        got: list[m.Twist] = []
        last = [time.monotonic()]

        def ready() -> bool:
            got.extend(self.cmds.drain())
            if any(c.seq == seq for c in got):
                return True
            if resend_s is not None and time.monotonic() - last[0] >= resend_s:
                last[0] = time.monotonic()
                k, stamp, kw = self._last
                self.frame(k, stamp, **kw)
            return False

        assert wait_for(ready, timeout), f"no cmd_vel for seq {seq}; got {[c.seq for c in got]}"
        return got


def wall_clock_planner(graph, **node) -> tuple[PlannerNode, Driver]:
    """A planner on the wall clock with these node settings, and its connected driver (camera info sent)."""
    planner = PlannerNode(config(**node))
    graph.start(planner, robot="test", clock_kind="wall")
    d = Driver(graph)
    assert wait_for(d.connected)
    d.info()
    time.sleep(0.2)
    return planner, d


def lockstep_planner(graph, **node) -> tuple[PlannerNode, Driver]:
    """A planner in lockstep (sim clock) with these node settings, and its connected driver (camera info sent)."""
    planner = PlannerNode(config(**node))
    graph.start(planner, robot="test", clock_kind="sim")
    d = Driver(graph)
    assert wait_for(d.connected)
    d.info()
    time.sleep(0.2)
    return planner, d


def test_lockstep_one_command_per_frame(graph):
    node, d = lockstep_planner(graph)
    seen: list[int] = []
    for k in range(1, 6):
        d.frame(k, 0.1 * k)
        cmds = d.wait_cmd(k, resend_s=1.0)
        assert all(c.source == "planner" for c in cmds)
        seen += [c.seq for c in cmds]
    time.sleep(0.3)
    seen += [c.seq for c in d.cmds.drain()]
    # exactly one cycle per frame, answered in order; a frame re-sent while its answer was on the
    # way (a loaded machine) is answered again with the same command, never a new cycle
    assert list(dict.fromkeys(seen)) == [1, 2, 3, 4, 5] and seen == sorted(seen)
    assert node.stats["cycles"] == 5 and len(seen) - 5 <= node.stats["resent_commands"]
    assert node.stats["lockstep_timeouts"] == 0
    assert node.core.fsm.state == "PURSUE"
    assert wait_for(lambda: d.states.latest() is not None)
    st = d.states.latest()
    assert st.state == "PURSUE" and st.seq >= 1
    assert wait_for(lambda: d.grids.latest() is not None)
    g = d.grids.latest()
    assert g.cells.dtype == np.int8 and set(np.unique(g.cells)) <= {-1, 0, 100}
    assert (g.cells == 0).any()  # the floor in front was seen free


def test_the_state_carries_every_frontier_it_chose_from(graph):
    """PlannerState.frontiers (issue 15, for the viewer): the candidates, nearest first, capped."""
    cfg = config(publish_frontiers=3)  # the floor seen free reaches 3 m: frontiers from 0.5 m on count
    node = PlannerNode(cfg.model_copy(update={"frontier": cfg.frontier.model_copy(update={"min_distance_m": 0.5})}))
    graph.start(node, robot="test", clock_kind="sim")
    d = Driver(graph)
    assert wait_for(d.connected)
    d.info()
    time.sleep(0.2)
    for k in range(1, 5):  # 1 s apart: every cycle publishes its state (state_rate_hz 2)
        d.frame(k, 1.0 * k)
        d.wait_cmd(k, resend_s=1.0)
    assert wait_for(lambda: (s := d.states.latest()) is not None and s.seq == 4)
    st = d.states.latest()
    assert st.frontiers.shape == (3, 2), st.frontiers
    dist = np.hypot(*st.frontiers.T)  # the robot stands at the origin
    assert (np.diff(dist) >= -1e-3).all() and dist.max() < 20.0


def test_lockstep_answers_after_input_timeout(graph):
    node = PlannerNode(config(lockstep_input_timeout_s=0.3))
    graph.start(node, robot="test", clock_kind="sim")
    d = Driver(graph)
    assert wait_for(d.connected)
    d.info()
    time.sleep(0.2)
    t0 = time.monotonic()
    d.frame(1, 0.1, perception=False)  # perception and memory silent
    cmds = d.wait_cmd(1)
    assert time.monotonic() - t0 >= 0.25
    assert [c.seq for c in cmds] == [1]
    assert node.stats["lockstep_timeouts"] == 1
    assert node.stats["lockstep_missing"] == {"target": 1, "heading": 1}
    assert cmds[0].linear == 0.0 and cmds[0].angular == 0.0  # nothing to pursue yet
    # The driver re-sends frame 1 (it republishes while waiting): the same answer again, not a new cycle.
    d.frame(1, 0.1, perception=False)
    again = d.wait_cmd(1)
    assert [c.seq for c in again] == [1] and again[0] == cmds[0]
    assert node.stats["resent_commands"] == 1 and node.stats["cycles"] == 1


def test_lockstep_stale_odom_gives_zero(graph):
    node = PlannerNode(config(lockstep_input_timeout_s=0.5))
    graph.start(node, robot="test", clock_kind="sim")
    d = Driver(graph)
    assert wait_for(d.connected)
    # Before any camera/info the frame waits (info is a lockstep input), then is answered at the
    # input timeout: no obstacle map yet, so no motion.
    d.frame(1, 0.05)
    cmd = next(c for c in d.wait_cmd(1) if c.seq == 1)
    assert cmd.linear == 0.0 and cmd.angular == 0.0 and node.stats["no_camera_info"] == 1
    d.info()
    time.sleep(0.2)
    for k in range(1, 4):
        d.frame(k, 0.1 * k)
        d.wait_cmd(k)
    d.frame(4, 5.0, odom_stamp=0.4)  # odom 4.6 s older than the frame
    cmd = next(c for c in d.wait_cmd(4) if c.seq == 4)
    assert cmd.linear == 0.0 and cmd.angular == 0.0
    assert node.stats["stale_odom_stops"] == 1
    # The driver restarts: seq 0 again. The node notices and answers the new frames.
    d.frame(0, 0.05)
    d.wait_cmd(0)
    assert node.stats["seq_restarts"] == 1


def test_a_restarted_episode_publishes_its_grid_again_at_once(graph):
    """The grid and state rate clocks run on the stamps in lockstep, which start again at 0 with a
    new episode: the old episode's last grid time held planner/grid back for as long as that episode
    had lasted (found in review)."""
    node, d = lockstep_planner(graph)
    for k in range(1, 4):
        d.frame(k, 100.0 * k)  # an episode 300 s long
        d.wait_cmd(k, resend_s=1.0)
    assert wait_for(lambda: any(g.stamp >= 300.0 for g in d.grids.drain()))
    for k, stamp in enumerate([0.05, 1.1, 2.2]):  # the driver restarts: seq and sim time from 0
        d.frame(k, stamp)
        d.wait_cmd(k, resend_s=1.0)
    assert node.stats["seq_restarts"] == 1
    assert wait_for(lambda: any(g.stamp < 3.0 for g in d.grids.drain()), 5.0)


def test_wall_clock_stale_odom_zero_then_drives(graph):
    node, d = wall_clock_planner(graph, control_rate_hz=20.0)
    now = time.time()
    d.frame(1, now, odom_stamp=now - 10.0)
    assert wait_for(lambda: node.stats["stale_odom_stops"] > 0)
    d.cmds.drain()
    moving = []

    def drives() -> bool:
        t = time.time()
        d.frame(2, t)
        moving.extend(c for c in d.cmds.drain() if c.linear > 0 or c.angular != 0)
        return bool(moving)

    assert wait_for(drives, 10.0, interval=0.05)
    assert all(abs(c.linear) <= 1.0 and abs(c.angular) <= 1.0 for c in moving)


@pytest.mark.parametrize("verdict", [True, False, None])
def test_reid_query(graph, verdict):
    node = PlannerNode(config(reid_timeout_s=0.5))
    graph.start(node, robot="test", clock_kind="sim")
    assert wait_for(lambda: hasattr(node, "pub_cmd"))
    memory = graph.session()
    queryable = None
    if verdict is not None:
        def answer(q):
            req = decode(q.payload.to_bytes(), m.ReidRequest)
            assert req.embeddings.shape == (1, 8)
            rep = m.ReidReply(verdicts=[m.ReidVerdict(consistency=0.9, prompt_score=0.3, is_target=verdict)],
                              keyframe_count=3, reference_count=3)
            q.reply(q.key_expr, encode(rep))

        queryable = memory.declare_queryable(keys.reid("test"), answer)
        time.sleep(0.3)
    assert node._reid(target(1, 0.1)) is verdict
    assert node.stats["reid_queries"] == 1
    if queryable is not None:
        queryable.undeclare()


def fake_reid_memory(graph, verdict: bool, asked: list):
    """memory's re-ID queryable as the planner sees it: records each request, answers one verdict
    against a non-empty committed reference (so the verdict counts)."""
    def answer(q):
        asked.append(decode(q.payload.to_bytes(), m.ReidRequest))
        q.reply(q.key_expr, encode(m.ReidReply(
            verdicts=[m.ReidVerdict(consistency=0.9, prompt_score=0.3, is_target=verdict)], keyframe_count=2,
            reference_count=2)))

    return graph.session().declare_queryable(keys.reid("test"), answer)


@pytest.mark.parametrize("verdict", [True, False])
def test_active_search_reacquires_only_on_reid(graph, verdict):
    """In ACTIVE_SEARCH a visible frame is sent to memory; only a positive verdict resumes PURSUE."""
    from services.planner.fsm import FsmInput, HeadingView, TargetView

    node = PlannerNode(config(reid_timeout_s=1.0))
    f = node.core.fsm  # drive the pure FSM into ACTIVE_SEARCH before the node starts
    f.update(FsmInput(now=0.0, pose=SE2(), target=TargetView("occluded", 0.0), heading=HeadingView(0.0)))
    f.commit_goal((5.0, 0.0), 0.0, SE2())
    f.update(FsmInput(now=0.05, pose=SE2(4.0, 0.0), target=TargetView("occluded", 0.0), heading=HeadingView(0.0)))
    assert f.state == "ACTIVE_SEARCH"
    asked: list[m.ReidRequest] = []
    queryable = fake_reid_memory(graph, verdict, asked)
    graph.start(node, robot="test", clock_kind="sim")
    d = Driver(graph)
    assert wait_for(d.connected)
    d.info()
    time.sleep(0.3)
    d.frame(1, 0.1, pose=SE2(4.0, 0.0))
    d.wait_cmd(1)
    assert len(asked) == 1 and asked[0].prompt_scores == [pytest.approx(0.3)]
    assert node.core.fsm.state == ("PURSUE" if verdict else "ACTIVE_SEARCH")
    assert node.stats["reid_rejected"] == (0 if verdict else 1)
    queryable.undeclare()


def test_stale_perception_is_not_visible_then_stops_then_resumes(graph):
    """A cut perception link (remote host): the old target loses its authority (MAINTAIN on the
    fused heading), a persistent loss stops the robot, and fresh targets bring it back."""
    node = PlannerNode(config(lockstep_input_timeout_s=0.2, perception_lost_stop_s=1.0, target_max_seq_lag=2,
                              target_timeout_s=0.25))
    graph.start(node, robot="test", clock_kind="sim")
    d = Driver(graph)
    assert wait_for(d.connected)
    d.info()
    time.sleep(0.2)
    k = 0
    for _ in range(5):  # perception alive: pursuing
        k += 1
        d.frame(k, 0.1 * k)
        d.wait_cmd(k)
    assert node.core.fsm.state == "PURSUE"
    heading_pub = d.pubs["memory/heading"]
    for _ in range(6):  # link cut: no targets; memory still answers with its fused heading
        k += 1
        d.frame(k, 0.1 * k, perception=False)
        heading_pub.put(m.Heading(seq=k, stamp=0.1 * k, source="fused", bearing_world=0.0, confidence=0.8))
        d.wait_cmd(k)
    assert node.stats["stale_targets"] > 0
    assert node.core.fsm.state != "PURSUE"  # the stale sighting no longer counts as visible
    stops_before = node.stats["perception_lost_stops"]
    cmds = []
    for _ in range(8):  # the loss persists past perception_lost_stop_s (sim time): hold still
        k += 1
        d.frame(k, 0.1 * k, perception=False)
        heading_pub.put(m.Heading(seq=k, stamp=0.1 * k, source="fused", bearing_world=0.0, confidence=0.8))
        cmds = d.wait_cmd(k)
    assert node.stats["perception_lost_stops"] > stops_before
    last = [c for c in cmds if c.seq == k][-1]
    assert last.linear == 0.0 and last.angular == 0.0
    for _ in range(3):  # the link is back
        k += 1
        d.frame(k, 0.1 * k)
        cmds = d.wait_cmd(k)
    assert node.core.fsm.state == "PURSUE"
    assert [c for c in cmds if c.seq == k][-1].linear > 0.0


BOXES = np.array([[240, 120, 440, 300], [280, 120, 360, 300]], np.int32)  # in a 640 x 480 image
# ... which land on columns 24-44 and 28-36, rows 12-30 of the 64 x 48 depth frame


def remote_target(seq: int, stamp: float, depth_at_anchor: float | None = None) -> m.TargetObservation:
    """perception/target as a remote perception host sends it: the target's fine tiles, no depth."""
    return target(seq, stamp).model_copy(update=dict(
        target_boxes=BOXES, target_box_scores=np.array([0.9, 0.8], np.float32), image_size=(640, 480),
        depth_at_anchor=depth_at_anchor))


def depth_frame(target_m: float, wall_m: float | None = None) -> np.ndarray:
    """The planner's own depth: floor below the horizon, the target where the boxes are; with
    wall_m, 60 % of the tiles (left columns) is an arch's wall with the target seen through it."""
    d = np.full((K.height, K.width), np.inf, np.float32)
    d[K.height // 2 + 8:, :] = 2.0
    d[12:30, 24:44] = target_m
    if wall_m is not None:
        d[12:30, 24:36] = wall_m
    return d


@pytest.mark.parametrize("case", ["remote", "arch", "off-bearing"])
def test_arrival_depth_from_own_frame_and_reid_reference(graph, case):
    """remote: perception sends tiles but no depth_at_anchor; the planner reads the target's depth in
    its own frame and arrives, asking re-ID with the track's start as reference and settle. arch: the
    tiles hold an arch's wall (60 %) with the library 42 m behind it, and perception read the wall;
    the planner reads the library and does not arrive."""
    node = PlannerNode(config(lockstep_input_timeout_s=5.0))
    asked: list[m.ReidRequest] = []
    queryable = fake_reid_memory(graph, True, asked)
    graph.start(node, robot="test", clock_kind="sim")
    d = Driver(graph)
    assert wait_for(d.connected)
    d.info()
    time.sleep(0.3)
    walls = list(np.linspace(20.0, 1.8, 20)) if case == "arch" else [*np.linspace(20.0, 3.0, 18), 3.0]
    k = 0
    for k, dist in enumerate(walls, start=1):
        stamp = 0.5 * k
        if case == "arch":
            depth, obs = depth_frame(float(dist) + 42.0, wall_m=float(dist)), remote_target(k, stamp, float(dist))
        else:
            depth, obs = depth_frame(float(dist)), remote_target(k, stamp)
        # memory's committed sighting: from 30 m back, along +x (off-bearing: 20 m to the left of the
        # line the robot drives, so the candidate at x = 20 lies 20 m beside it)
        ray_y = 20.0 if case == "off-bearing" else 0.0
        heading = m.Heading(seq=k, stamp=stamp, source="live", bearing_world=0.0, reference_bearing_world=0.0,
                            track_start=0.5, track_provisional=True,
                            keyframe_rays=np.array([[-30.0, ray_y, 0.0, 1.0]], np.float32))
        d.frame(k, stamp, pose=SE2(20.0 - float(dist), 0.0), depth=depth, obs=obs, heading=heading)
        d.wait_cmd(k, resend_s=1.0)
        if node.core.fsm.state in ("ARRIVED", "MAINTAIN"):
            break
    fsm = node.core.fsm
    queryable.undeclare()
    if case == "remote":
        assert fsm.state == "ARRIVED", [(t.src, t.dst, t.reason) for t in fsm.transitions]
        assert "target depth 3.0" in fsm.reason and "within the sighting rays' cone (1 ray, 0 behind)" in fsm.reason
        assert asked and all(r.reference_before == pytest.approx(0.5) and r.settle for r in asked)
    elif case == "off-bearing":  # rejected by the planner itself: memory is told to drop the sighting
        assert fsm.state == "MAINTAIN" and "arrival rejected (bearing)" in fsm.reason
        assert wait_for(lambda: len(asked) == 1, 5.0)
        assert asked[0].reject and asked[0].settle and asked[0].reference_before == pytest.approx(0.5)
        assert node.stats["arrival_rejected_by"]["bearing"] == 1
    else:
        assert fsm.state == "PURSUE", [(t.src, t.dst, t.reason) for t in fsm.transitions]
        assert not asked  # never an arrival candidate: nothing to re-identify
    assert node.stats["target_depth_own"] == k  # every frame's target depth came from the planner's own frame


def test_a_reid_answer_with_nothing_to_compare_is_no_verdict(graph):
    """Memory answers not-target when nothing was committed before the track (reference_count 0):
    that is "no reference", not "a look-alike", and must not reject an arrival."""
    node = PlannerNode(config(reid_timeout_s=0.5))
    graph.start(node, robot="test", clock_kind="sim")
    assert wait_for(lambda: hasattr(node, "pub_cmd"))
    memory = graph.session()

    def answer(q):
        q.reply(q.key_expr, encode(m.ReidReply(verdicts=[m.ReidVerdict(
            consistency=0.0, prompt_score=0.3, is_target=False, reason="no keyframe descriptors")],
            keyframe_count=0, reference_count=0)))

    queryable = memory.declare_queryable(keys.reid("test"), answer)
    try:
        time.sleep(0.3)
        assert node._reid(target(1, 0.1)) is None
        assert node.stats["reid_no_reference"] == 1 and node.stats["reid_rejected"] == 0
    finally:
        queryable.undeclare()


# --- perception outage policy (services/planner/outage.py) -------------------------------------

def test_outage_policy_counts_frames_and_seconds_from_the_last_fresh_output():
    from services.planner import outage
    from services.planner.config import OutageParams

    p = OutageParams()
    assert (p.crawl_after_frames, p.crawl_speed_mps, p.hold_after_s) == (5, 0.3, 2.0)
    s = outage.OutageState()
    modes = []
    for k in range(1, 40):
        alive = k <= 10 or k >= 35
        s, v = outage.assess(s, 0.1 * k, k, k if alive else 10, alive, p, stop_s=5.0)
        modes.append(v.mode)
    assert modes[:10] == ["normal"] * 10
    assert modes[10:14] == ["normal"] * 4            # frames 11-14: 1-4 frames without a fresh output
    assert set(modes[14:30]) == {"crawl"}            # frame 15 (5 frames) .. 2.0 s after frame 10
    assert set(modes[30:34]) == {"hold"}             # more than 2.0 s: hold still
    assert modes[34:] == ["normal"] * 5              # perception back
    # an old output re-used is not fresh output, however fresh its stamp looks
    s = outage.OutageState()
    for k in range(1, 12):
        s, v = outage.assess(s, 0.1 * k, k, 1, True, p, stop_s=5.0)
    assert v.mode == "crawl" and v.lost_frames == 10
    # the older node.perception_lost_stop_s still bounds the hold
    s = outage.OutageState()
    s, _ = outage.assess(s, 0.0, 0, 0, True, p, stop_s=1.0)
    s, v = outage.assess(s, 1.1, 11, 0, False, p, stop_s=1.0)
    assert v.mode == "hold"
    assert outage.crawl(1.0, 0.4, 0.3) == pytest.approx((0.3, 0.12))  # curvature kept
    assert outage.crawl(0.0, 0.8, 0.3) == (0.0, 0.8) and outage.crawl(-1.0, 0.0, 0.3) == (-0.3, 0.0)


def test_perception_outage_crawls_then_holds_then_resumes(graph):
    """Perception dead (its process gone): after 5 frames without a fresh output the planner caps the
    speed at the crawl (0.3 m/s) on memory's heading, after 2 s of sim time it holds still, and a
    fresh output brings full speed back. The old planner drove on at full speed for 5 s."""
    node = PlannerNode(config(lockstep_input_timeout_s=0.2, target_max_seq_lag=2, target_timeout_s=0.25))
    graph.start(node, robot="test", clock_kind="sim")
    d = Driver(graph)
    assert wait_for(d.connected)
    d.info()
    time.sleep(0.2)
    speed: dict[int, float] = {}
    x = [0.0]  # the robot moves as commanded (standing still at speed is the stuck monitor's case)

    def answer(k: int, perception: bool) -> None:
        x[0] += 0.1 * speed.get(k - 1, 0.0)
        d.frame(k, 0.1 * k, perception=perception, pose=SE2(x[0], 0.0, 0.0))
        if not perception:  # memory still answers with its fused heading
            d.pubs["memory/heading"].put(m.Heading(seq=k, stamp=0.1 * k, source="fused", bearing_world=0.0,
                                                   confidence=0.8))
        speed[k] = [c for c in d.wait_cmd(k, resend_s=1.0) if c.seq == k][-1].linear

    for k in range(1, 11):  # perception alive: pursuing, speeding up at the follower's 1 m/s^2
        answer(k, True)
    assert speed[10] > 0.6 and node.core.fsm.state == "PURSUE"
    for k in range(11, 34):  # perception silent from frame 11 on
        answer(k, False)
    assert all(speed[k] <= 0.3 + 1e-9 for k in range(15, 31)), speed  # 5 frames on: the crawl
    assert any(speed[k] > 0.0 for k in range(15, 31))  # ... still moving, on the stored heading
    assert all(speed[k] == 0.0 for k in range(31, 34)), speed  # > 2.0 s since frame 10: hold
    assert node.stats["perception_crawl_cycles"] >= 16 and node.stats["perception_lost_stops"] >= 3
    for k in range(34, 46):  # perception back: full speed again, ramped from standstill
        answer(k, True)
    assert speed[45] > 0.3
    assert all(speed[k] - speed[k - 1] <= 0.1 + 1e-9 for k in range(34, 46)), speed


def test_wall_clock_camera_loss_stops_within_its_timeout_and_drives_again(graph):
    """The camera unplugged (issue 14): odometry still fresh, no depth frame any more. Before, the
    planner kept driving on its last frame until the perception outage policy held it (2.4 s to a
    zero command, measured end to end); now no depth frame for camera_lost_stop_s is a zero command."""
    node, d = wall_clock_planner(graph, control_rate_hz=50.0, camera_lost_stop_s=0.25)
    moving: list[m.Twist] = []
    k = [1]

    def drives() -> bool:
        d.frame(k[0], time.time())
        k[0] += 1
        moving.extend(c for c in d.cmds.drain() if c.linear > 0)
        return bool(moving)

    assert wait_for(drives, 10.0, interval=0.05)
    d.cmds.drain()
    lost_at = time.monotonic()
    stopped_at: list[float] = []
    seen: list[m.Twist] = []

    def stopped() -> bool:  # odometry keeps coming, frames do not
        d.pubs["odom"].put(m.Odometry(seq=k[0], stamp=time.time(), frame_id="odom", pose=m.Pose()))
        seen.extend(d.cmds.drain())
        if len(seen) >= 3 and all(c.linear == 0.0 and c.angular == 0.0 for c in seen[-3:]):
            stopped_at.append(time.monotonic())
            return True
        return False

    assert wait_for(stopped, 5.0, interval=0.02)
    assert stopped_at[0] - lost_at < 0.25 + 0.25, stopped_at[0] - lost_at  # the timeout + a few cycles
    assert node.stats["camera_lost_stops"] > 0
    moving.clear()
    assert wait_for(drives, 10.0, interval=0.05)  # frames are back: it drives again


@pytest.mark.parametrize("require_depth", [True, False])
def test_wall_clock_no_depth_frame_yet_is_a_zero_command_unless_rgb_only(graph, require_depth):
    """Found in review (fails on the code before): the camera-loss rule armed itself on the first
    depth frame, so with a depth source dead from start-up (odometry, camera/info, target and heading
    fresh) the planner drove at full speed on an all-unknown map. Now no depth frame yet is a zero
    command (no_depth_stops), and the first frame lets it drive; an RGB-only camera
    (require_depth=false) still drives without one, as documented."""
    node, d = wall_clock_planner(graph, control_rate_hz=50.0, require_depth=require_depth)
    seen: list[m.Twist] = []
    k = [1]

    def no_depth(n: int) -> bool:  # everything but camera/depth
        now = time.time()
        d.pubs["odom"].put(m.Odometry(seq=k[0], stamp=now, frame_id="odom", pose=m.Pose()))
        d.pubs["perception/target"].put(target(k[0], now))
        d.pubs["memory/heading"].put(m.Heading(seq=k[0], stamp=now, source="live", bearing_world=0.0))
        k[0] += 1
        seen.extend(d.cmds.drain())
        return len(seen) >= n

    assert wait_for(lambda: no_depth(20), 10.0, interval=0.05)
    if not require_depth:
        assert any(c.linear > 0 for c in seen) and node.stats.get("no_depth_stops", 0) == 0
        return
    assert all(c.linear == 0.0 and c.angular == 0.0 for c in seen), [(c.linear, c.angular) for c in seen]
    assert node.stats["no_depth_stops"] > 0 and node.stats["camera_lost_stops"] == 0

    def drives() -> bool:  # depth frames from here on
        d.frame(k[0], time.time())
        k[0] += 1
        return any(c.linear > 0 for c in d.cmds.drain())

    assert wait_for(drives, 10.0, interval=0.05)


@pytest.mark.parametrize("react", [True, False])
def test_wall_clock_new_heading_is_answered_without_waiting_for_the_tick(graph, react):
    """Issue 17: the planner hop was the wait for the next control tick (p99 135 ms at 10 Hz). With
    cycle_on_heading a new heading starts a cycle at once (half a period after the last one, the
    cap); without it, at a 0.1 Hz control rate, the answer waits for the tick 10 s after the
    previous cycle."""
    node, d = wall_clock_planner(graph, control_rate_hz=0.1, cycle_on_heading=react)
    d.frame(1, time.time())
    d.wait_cmd(1, timeout=25.0)  # the first cycle (or the tick after the first heading)
    d.cmds.drain()
    time.sleep(5.2)  # past the cap: a heading within half a period of the last cycle waits for the tick
    now = time.time()
    # depth 2 first, as on the robot (heading k comes after perception and memory handled frame k);
    # a heading that overtook its depth frame would be answered with frame 1's seq
    d.frame(2, now, perception=False)
    assert wait_for(lambda: node._latest["depth"] is not None and node._latest["depth"].seq == 2)
    sent = time.monotonic()
    d.pubs["perception/target"].put(target(2, now))
    d.pubs["memory/heading"].put(m.Heading(seq=2, stamp=now, source="live", bearing_world=0.0))
    answered = wait_for(lambda: any(c.seq == 2 for c in d.cmds.drain()), 2.0, interval=0.01)
    assert answered is react, f"answer within 2 s: {answered} (cycle_on_heading={react})"
    # Answered by a cycle the heading began (the tick was 4.8 s away), whatever path that cycle took.
    # Not stats["cycles"]: a cycle sends its command before it counts itself, and a hold (the target
    # not in yet) sends one without counting, so CI saw the answer 12 ms after the heading with the
    # count unmoved, and a first command with a count of 0.
    assert (node._last_heading_cycle >= sent) is react


def test_wall_clock_heading_just_after_a_tick_is_answered_at_once(graph):
    """Fails on the code before: the half-period spacing was counted from ANY cycle, so a heading
    arriving just after a control tick (a frame a little late) waited half a period for its answer.
    Counted from the last heading-begun cycle, it is answered at once."""
    node, d = wall_clock_planner(graph, control_rate_hz=0.5)  # ticks ~1.9 s apart, spacing 1 s
    d.frame(1, time.time())
    d.wait_cmd(1, timeout=15.0)
    answered_at = node._last_cycle
    assert wait_for(lambda: node._last_cycle > answered_at, 5.0, interval=0.005)  # the next tick
    now = time.time()
    d.frame(2, now, perception=False)
    assert wait_for(lambda: node._latest["depth"] is not None and node._latest["depth"].seq == 2)
    d.cmds.drain()
    sent = time.monotonic()
    d.pubs["perception/target"].put(target(2, now))
    d.pubs["memory/heading"].put(m.Heading(seq=2, stamp=now, source="live", bearing_world=0.0))
    assert wait_for(lambda: any(c.seq == 2 for c in d.cmds.drain()), 3.0, interval=0.01)
    waited = time.monotonic() - sent
    assert waited < 0.6, f"answered {waited:.2f} s after the heading (the spacing is 1 s)"


def test_wall_clock_headings_faster_than_the_control_rate_cycle_at_most_twice_per_period(graph):
    """The cap: headings at 20x the control rate (a 30 Hz camera, a 1.5 Hz planner) give at most
    two cycles per control period, not one per heading."""
    node, d = wall_clock_planner(graph, control_rate_hz=1.5)
    d.frame(0, time.time())
    d.wait_cmd(0, timeout=15.0)
    before, t0 = node.stats["cycles"], time.monotonic()
    for k in range(1, 61):  # 60 headings over ~2 s
        d.frame(k, time.time())
        time.sleep(1 / 30)
    elapsed = time.monotonic() - t0
    cycles = node.stats["cycles"] - before
    assert 2 <= cycles <= 2 * 1.5 * elapsed + 2, (cycles, elapsed)


def test_the_first_command_after_a_hold_ramps_from_standstill(graph):
    """Found in review: a zero command sent without a cycle (here stale odometry) reset the
    follower's speed but not its clock, so the next cycle's dt ran from the last cycle before the
    hold (capped at 1 s) and the first command after it could jump by a whole second's
    acceleration. It now ramps over the time since the hold."""
    node, d = lockstep_planner(graph)
    for k in range(1, 11):
        d.frame(k, 0.1 * k)
        d.wait_cmd(k, resend_s=1.0)
    d.frame(11, 3.0, odom_stamp=0.5)  # odometry 2.5 s old: a hold
    held = next(c for c in d.wait_cmd(11, resend_s=1.0) if c.seq == 11)
    assert held.linear == 0.0 and node.stats["stale_odom_stops"] == 1
    d.frame(12, 3.1)
    cmd = next(c for c in d.wait_cmd(12, resend_s=1.0) if c.seq == 12)
    step = node.cfg.follower.max_linear_accel * 0.1
    assert 0.0 < cmd.linear <= step + 1e-9, cmd.linear
