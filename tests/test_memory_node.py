"""The memory node over real Zenoh (in-process router + client sessions on loopback): headings in
lockstep and in bursts, the re-ID queryable (verdicts and reply_err), presence under each impl
name, restore from disk, and a corrupt window file at start-up."""

from __future__ import annotations

import math

import numpy as np
import pytest
from test_memory_support import DESC_DIM, obs, unit_desc

from services.memory.config import MemoryConfig
from services.memory.node import NODES, FixedHeadingMemoryNode, FusedMemoryNode
from shared import keys
from shared.bus import Bus
from shared.codec import decode, encode
from shared.health import HealthCounters
from shared.messages import Health, ReidReply, ReidRequest
from shared.testing import wait_for

CFG = MemoryConfig()
ROBOT = "test"


class Driver:
    """The test's side of the bus: publishes perception/target, collects memory/heading."""

    def __init__(self, graph) -> None:
        self.session = graph.session()
        self.bus = Bus(self.session, ROBOT, HealthCounters("driver", "test"))
        self.headings = self.bus.subscribe("memory/heading", depth=4096)
        self.pub = self.bus.publisher("perception/target")
        self.got: list = []

    def ready(self) -> bool:
        return self.pub.has_subscribers()

    def collect(self) -> list:
        self.got.extend(self.headings.drain())
        return self.got

    def step(self, o, timeout: float = 5.0):
        """Lockstep: publish one observation and wait for the heading that answers it."""
        self.pub.put(o)
        assert wait_for(lambda: any(h.seq == o.seq for h in self.collect()), timeout), f"no heading for {o.seq}"
        return next(h for h in self.got if h.seq == o.seq)

    def reid(self, payload: bytes | None):
        kw = {} if payload is None else {"payload": payload}
        replies = list(self.session.get(keys.reid(ROBOT), timeout=5.0, **kw))
        assert len(replies) == 1
        return replies[0]


def start(graph, tmp_path, node_cls=FusedMemoryNode):
    node = node_cls(CFG, tmp_path)
    t = graph.start(node, robot=ROBOT)
    return node, t


def test_headings_answer_every_observation_in_order(graph, tmp_path):
    drv = Driver(graph)
    node, _ = start(graph, tmp_path)
    assert wait_for(drv.ready)
    h = drv.step(obs(0, 1.0, math.radians(30)))
    assert h.source == "live" and h.impl == "fused" and math.degrees(h.bearing_world) == pytest.approx(30.0)
    for k in range(1, 60):  # a burst, no waiting: all must come back, in order
        drv.pub.put(obs(k, 1.0 + 0.1 * k, math.radians(30), visibility="occluded" if k > 30 else "visible"))
    assert wait_for(lambda: len(drv.collect()) == 60, 10.0)
    assert [x.seq for x in drv.got] == list(range(60))
    assert drv.got[-1].source == "fused" and drv.got[-1].keyframe_count >= 2
    assert node.ctx.health.extra["observations"] == 60


def test_reid_queryable_over_zenoh(graph, tmp_path):
    drv = Driver(graph)
    node, _ = start(graph, tmp_path)
    assert wait_for(drv.ready)
    stored = unit_desc(5)
    drv.step(obs(0, 1.0, 0.5, descriptor=stored))
    req = ReidRequest(embeddings=np.stack([stored, unit_desc(6), stored]), prompt_scores=[0.3, 0.3, 0.01])
    r = drv.reid(encode(req))
    assert r.ok is not None
    rep = decode(r.ok.payload.to_bytes(), ReidReply)
    assert [v.is_target for v in rep.verdicts] == [True, False, False]
    assert rep.keyframe_count == 1 and "prompt score" in rep.verdicts[2].reason

    bad = {
        "junk": b"\x00junk",
        "no payload": None,
        "wrong type": encode(obs(9, 1.0, 0.0)),
        "wrong size": encode(ReidRequest(embeddings=np.ones((1, DESC_DIM + 3), np.float32), prompt_scores=[0.5])),
    }
    for name, payload in bad.items():
        r = drv.reid(payload)
        assert r.ok is None and r.err is not None, name
        assert r.err.payload.to_bytes(), name  # the reason travels back
    assert b"size" in drv.reid(bad["wrong size"]).err.payload.to_bytes()
    assert node.ctx.health.extra["reid_errors"] == 5
    assert node.ctx.health.decode_errors == 5
    assert drv.reid(encode(req)).ok is not None  # and it still serves
    assert node.ctx.health.extra["reid_queries"] == 2


def test_fixed_heading_answers_every_candidate_not_target(graph, tmp_path):
    drv = Driver(graph)
    start(graph, tmp_path, FixedHeadingMemoryNode)
    assert wait_for(drv.ready)
    stored = unit_desc(5)
    assert drv.step(obs(0, 1.0, 0.5, descriptor=stored)).impl == "fixed-heading"
    rep = decode(drv.reid(encode(ReidRequest(embeddings=stored[None], prompt_scores=[0.9]))).ok.payload.to_bytes(),
                 ReidReply)
    assert not rep.verdicts[0].is_target


@pytest.mark.parametrize("impl", sorted(NODES))
def test_each_impl_is_present_under_its_own_name(graph, tmp_path, impl):
    s = graph.session()
    start(graph, tmp_path, NODES[impl])

    def present():
        got = [str(r.ok.key_expr) for r in s.liveliness().get(keys.alive_pattern(ROBOT, "memory"), timeout=2.0)
               if r.ok is not None]
        return got == [keys.alive(ROBOT, "memory", impl)]

    assert wait_for(present, 10.0)


def test_restart_restores_the_window(graph, tmp_path):
    drv = Driver(graph)
    _, t = start(graph, tmp_path)
    assert wait_for(drv.ready)
    for k in range(6):
        drv.step(obs(k, 1.0 + k, math.radians(10 * k), position=(2.0 * k, 0.0, 0.0)))
    before = drv.step(obs(6, 8.0, 0.0, visibility="occluded"))
    t.stop()
    assert wait_for(lambda: not drv.ready(), 5.0)
    start(graph, tmp_path)
    assert wait_for(drv.ready)
    after = drv.step(obs(7, 8.0, 0.0, visibility="occluded"))
    assert after.keyframe_count == before.keyframe_count == 6
    assert after.bearing_world == pytest.approx(before.bearing_world, abs=1e-12)
    assert after.source == "fused"


def test_corrupt_window_file_is_quarantined_and_reported(graph, tmp_path):
    (tmp_path / f"window-{ROBOT}.msgpack").write_bytes(b"\x93\xa5trash")
    drv = Driver(graph)
    start(graph, tmp_path)
    assert wait_for(drv.ready)
    assert drv.step(obs(0, 1.0, 0.2, visibility="occluded")).source == "none"
    replies = list(drv.session.get(keys.health(ROBOT, "memory", "fused"), timeout=5.0))
    health = decode(replies[0].ok.payload.to_bytes(), Health)
    assert health.extra["store_corrupt"] == 1
    quarantined = list(tmp_path.glob(f"window-{ROBOT}.msgpack.corrupt-*"))
    assert len(quarantined) == 1 and quarantined[0].read_bytes() == b"\x93\xa5trash"
    assert drv.step(obs(1, 2.0, 0.2)).source == "live"  # serving, and saving again
    assert (tmp_path / f"window-{ROBOT}.msgpack").exists()


def test_garbage_input_and_an_unwritable_state_dir_never_stop_the_service(graph, tmp_path):
    blocker = tmp_path / "not-a-dir"
    blocker.write_text("a file where the state directory should be")
    drv = Driver(graph)
    node, t = start(graph, blocker)
    assert wait_for(drv.ready)
    raw = drv.session.declare_publisher(keys.stream(ROBOT, "perception/target"))
    raw.put(b"\x93\xa5garbage")
    h = drv.step(obs(0, 1.0, 0.4))  # a keyframe: persisting it fails, the heading still comes
    assert h.source == "live" and h.keyframe_count == 1
    assert drv.step(obs(1, 2.0, 0.4, visibility="occluded")).source == "fused"
    assert node.ctx.health.decode_errors >= 1
    assert node.ctx.health.extra["store_write_errors"] >= 1
    assert t.error is None and t.thread.is_alive()


def test_a_repeated_observation_gets_the_same_heading_and_changes_nothing(graph, tmp_path):
    """Perception answers a frame the simulator re-sent with the observation it already published;
    observing it twice moved the smoothed live direction, so the heading depended on how often a
    frame was re-sent (issue 21)."""
    cfg = CFG.model_copy(update={"fusion": CFG.fusion.model_copy(update={"live_smoothing": 0.5})})
    drv = Driver(graph)
    node = FusedMemoryNode(cfg, tmp_path)
    graph.start(node, robot=ROBOT)
    assert wait_for(drv.ready)
    drv.step(obs(0, 0.0, math.radians(0)))
    first = drv.step(obs(1, 0.1, math.radians(40)))
    drv.got.clear()
    drv.pub.put(obs(1, 0.1, math.radians(40)))  # the same frame again
    assert wait_for(lambda: len(drv.collect()) == 1, 5.0)
    assert drv.got[0].bearing_world == first.bearing_world and drv.got[0].seq == 1
    assert node.ctx.health.extra["observations"] == 2 and node.ctx.health.extra["duplicate_observations"] == 1
    nxt = drv.step(obs(2, 0.2, math.radians(40)))
    # the repeat did not count as a frame: smoothing moved on from the first answer to frame 1 only
    assert math.degrees(nxt.bearing_world) == pytest.approx((40 + math.degrees(first.bearing_world)) / 2, abs=0.5)


def test_settle_queries_and_the_track_fields_over_zenoh(graph, tmp_path):
    """Issue 12: the planner asks about frame k after memory published heading k; a settle query
    decides the provisional track, the next heading shows it, and the window file follows."""
    from services.memory.config import TrackParams
    from services.memory.store import WindowStore

    cfg = MemoryConfig(tracks=TrackParams(self_verify=False))
    drv = Driver(graph)
    node = FusedMemoryNode(cfg, tmp_path)
    graph.start(node, robot=ROBOT)
    assert wait_for(drv.ready)
    true = unit_desc(5)
    fake = unit_desc(6) - float(unit_desc(6) @ true) * true
    fake = (fake / np.linalg.norm(fake)).astype(np.float32)
    store = WindowStore(tmp_path / f"window-{ROBOT}.msgpack")

    def ask(desc, before, settle=True) -> ReidReply:
        r = drv.reid(encode(ReidRequest(embeddings=desc[None], prompt_scores=[0.3], reference_before=before,
                                        settle=settle)))
        assert r.ok is not None, r.err.payload.to_bytes()
        return decode(r.ok.payload.to_bytes(), ReidReply)

    for k in range(20):  # track 1: the episode's first sighting, committed at once
        h = drv.step(obs(k, 0.1 * k, 0.4, descriptor=true, position=(0.3 * k, 0.0, 0.0)))
    assert h.track_start == 0.0 and not h.track_provisional and h.reference_bearing_world == pytest.approx(0.4)
    n = h.keyframe_count
    for k in range(20, 40):
        h = drv.step(obs(k, 0.1 * k, 0.0, visibility="occluded", position=(6.0, 0.0, 0.0)))
    assert h.track_start is None and h.source == "fused"

    h = drv.step(obs(40, 4.0, -0.6, descriptor=fake, position=(6.0, 0.0, 0.0)))  # a look-alike
    assert h.track_start == 4.0 and h.track_provisional and h.provisional_count == 1 and h.keyframe_count == n
    rep = ask(fake, h.track_start)
    assert not rep.verdicts[0].is_target and rep.dropped == 1 and rep.committed == 0 and rep.reference_count == n
    assert wait_for(lambda: store.load().state.track.status == "rejected", 5.0)  # persisted by the loop
    assert store.load().state.provisional == []
    h = drv.step(obs(41, 4.1, -0.6, descriptor=fake, position=(6.0, 0.0, 0.0)))
    assert h.track_provisional and h.provisional_count == 0 and h.keyframe_count == n

    h = drv.step(obs(60, 6.0, 0.4, descriptor=true, position=(6.0, 0.0, 0.0)))  # the target again, after a gap
    assert h.track_start == 6.0 and h.track_provisional and h.provisional_count == 1
    rep = ask(true, h.track_start)
    assert rep.verdicts[0].is_target and rep.committed == 1 and rep.keyframe_count == n + 1
    h = drv.step(obs(61, 6.1, 0.0, visibility="occluded", position=(6.0, 0.0, 0.0)))
    assert h.keyframe_count == n + 1 and h.provisional_count == 0 and h.newest_keyframe_age == pytest.approx(0.1)
    extra = node.ctx.health.extra
    assert extra["reid_settled_drop"] == 1 and extra["reid_settled_commit"] == 1 and extra["reid_queries"] == 2
    assert extra["tracks_started"] == 3 and extra["provisional_keyframes_added"] == 2
    assert len(store.load().state.keyframes) == n + 1
    plain = ask(true, None, settle=False)  # an old-style query: all committed keyframes, nothing settled
    assert plain.verdicts[0].is_target and plain.reference_count == n + 1 and (plain.committed, plain.dropped) == (0, 0)


def test_a_settle_just_before_a_clean_shutdown_is_saved(graph, tmp_path):
    """The queryable only raises a flag; the loop saved it at its next step, but teardown did not, so
    a settle in the last period before a clean shutdown was lost: after the restart the rejected
    look-alike was provisional again (found in review). A long period keeps the loop asleep."""
    from services.memory.config import NodeParams, TrackParams
    from services.memory.store import WindowStore

    cfg = MemoryConfig(tracks=TrackParams(self_verify=False), node=NodeParams(period_s=2.0))
    drv = Driver(graph)
    t = graph.start(FusedMemoryNode(cfg, tmp_path), robot=ROBOT)
    assert wait_for(drv.ready)
    true, fake = unit_desc(5), unit_desc(6)
    drv.step(obs(0, 1.0, 0.4, descriptor=true))  # the episode's first sighting: committed
    h = drv.step(obs(1, 4.0, -0.6, descriptor=fake, position=(6.0, 0.0, 0.0)))  # after a gap: provisional
    store = WindowStore(tmp_path / f"window-{ROBOT}.msgpack")
    assert h.track_provisional and store.load().state.track.status == "provisional"
    r = drv.reid(encode(ReidRequest(embeddings=fake[None], prompt_scores=[0.3], reference_before=h.track_start,
                                    settle=True, reject=True)))
    assert decode(r.ok.payload.to_bytes(), ReidReply).dropped == 1
    t.stop()  # the loop sleeps for period_s: no step runs between the settle and the shutdown
    assert not t.thread.is_alive()
    saved = store.load().state
    assert saved.track.status == "rejected" and saved.provisional == []


def test_the_settle_flag_is_raised_before_the_core_lock_is_released():
    """The flag was raised after reid_settle returned: an observe() in between saw the settle but not
    the flag, and its heading went out before the save (found in review). Raised under the core's
    lock, whoever sees the settle sees the flag."""
    from services.memory.config import TrackParams
    from services.memory.impls import FusedMemory

    core = FusedMemory(MemoryConfig(tracks=TrackParams(self_verify=False)))
    core.observe(obs(0, 1.0, 0.4, descriptor=unit_desc(5)))
    h = core.observe(obs(1, 4.0, -0.6, descriptor=unit_desc(6), position=(6.0, 0.0, 0.0))).heading
    held: list[tuple[str, bool]] = []
    req = ReidRequest(embeddings=unit_desc(6)[None], prompt_scores=[0.3], reference_before=h.track_start,
                      settle=True)
    _, settled = core.reid_settle(req, on_settled=lambda s: held.append((s, core._lock.locked())))
    assert settled == "drop" and held == [("drop", True)]
