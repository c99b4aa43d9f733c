"""The role's implementations on one scripted sequence (pure cores, no Zenoh): fused, latest,
fixed-heading; resets, partial visibility, the empty memory, restore, the target-point option."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from pydantic import ValidationError
from test_memory_support import obs, same_heading, scripted_sequence, unit_desc, visible_weighted_mean

from services.memory.config import FusionParams, KeyframeParams, MemoryConfig, TargetPointParams
from services.memory.impls import IMPLS, FixedHeadingMemory, FusedMemory, LatestMemory, make_core
from shared.codec import decode, encode
from shared.geometry import angle_diff
from shared.messages import Heading, PlannerState, ReidRequest

CFG = MemoryConfig()
SEQ = scripted_sequence()
N_VIS = sum(o.visibility == "visible" for o in SEQ)


def run(core):
    return [core.observe(o).heading for o in SEQ]


def deg(a: float, b: float) -> float:
    return abs(math.degrees(angle_diff(a, b)))


def test_every_observation_is_answered_with_its_seq_and_impl():
    for name, cls in IMPLS.items():
        hs = run(cls(CFG))
        assert [h.seq for h in hs] == [o.seq for o in SEQ]
        assert all(h.impl == name and h.stamp == o.stamp for h, o in zip(hs, SEQ, strict=True))
        for h, o in zip(hs[:N_VIS], SEQ[:N_VIS], strict=True):  # visible: live pass-through
            assert h.source == "live" and h.bearing_world == pytest.approx(o.bearing_world)
            assert h.confidence == CFG.fusion.live_confidence


def test_fused_holds_the_weighted_mean_of_the_last_visible_bearings():
    core = FusedMemory(CFG)
    hs = run(core)
    occluded = hs[N_VIS:]
    assert all(h.source == "fused" for h in occluded)
    expected = visible_weighted_mean(SEQ, SEQ[-1].stamp, CFG.fusion.half_life_s)
    worst = max(deg(h.bearing_world, expected) for h in occluded)
    assert worst < 5.0
    # the expected mean straddles +-180 deg: a naive mean of the angles would point the other way
    assert abs(math.degrees(expected)) > 175.0
    assert max(deg(h.bearing_world, occluded[0].bearing_world) for h in occluded) < 1e-9  # holds still
    conf = [h.confidence for h in occluded]
    assert all(b < a for a, b in itertools.pairwise(conf)) and 0 < conf[-1] < conf[0] <= 1
    last = core.window.newest
    assert occluded[-1].keyframe_count == len(core.window) > 3
    assert occluded[-1].newest_keyframe_age == pytest.approx(SEQ[-1].stamp - last.stamp)
    assert occluded[-1].newest_keyframe_pose.position == pytest.approx(tuple(last.position))


def test_latest_is_the_newest_keyframe_direction_only():
    core = LatestMemory(CFG)
    hs = run(core)
    newest = core.window.newest
    for h in hs[N_VIS:]:
        assert h.source == "fused"
        assert h.bearing_world == pytest.approx(newest.bearing, abs=1e-12)


def test_fixed_heading_keeps_the_last_observed_direction():
    hs = run(FixedHeadingMemory(CFG))
    last_seen = SEQ[N_VIS - 1].bearing_world
    for h in hs[N_VIS:]:
        assert h.source == "fused" and h.bearing_world == pytest.approx(last_seen, abs=1e-12)
    latest = run(LatestMemory(CFG))[-1].bearing_world
    fused = run(FusedMemory(CFG))[-1].bearing_world
    # the three differ on this sequence, so each assertion above tests its own rule
    assert deg(last_seen, latest) > 0.1 and deg(latest, fused) > 0.1 and deg(last_seen, fused) > 0.1


def test_reid_by_impl():
    req = ReidRequest(embeddings=np.stack([unit_desc(1), unit_desc(77), unit_desc(1)]),
                      prompt_scores=[0.3, 0.3, 0.01])
    for cls in (FusedMemory, LatestMemory):
        core = cls(CFG)
        run(core)
        rep = core.reid(req)
        assert [v.is_target for v in rep.verdicts] == [True, False, False]
        assert "prompt score" in rep.verdicts[2].reason
        assert rep.keyframe_count == len(core.window)
    core = FixedHeadingMemory(CFG)
    run(core)
    rep = core.reid(req)
    assert [v.is_target for v in rep.verdicts] == [False, False, False]
    assert "no re-identification" in rep.verdicts[0].reason


def test_restored_core_continues_exactly_like_the_original():
    for cls in IMPLS.values():
        a = cls(CFG)
        cut = N_VIS + 20
        for o in SEQ[:cut]:
            a.observe(o)
        b = make_core(cls.name, CFG, a.state())  # what a restart from the persisted window gets
        for o in SEQ[cut:]:
            ha, hb = a.observe(o).heading, b.observe(o).heading
            assert same_heading(ha, hb)


def test_empty_memory_heads_along_the_robot_with_zero_confidence():
    h = FusedMemory(CFG).observe(obs(0, 0.0, 1.0, visibility="occluded", yaw=math.radians(60))).heading
    assert h.source == "none" and h.confidence == 0.0 and h.keyframe_count == 0
    assert math.degrees(h.bearing_world) == pytest.approx(60.0)
    assert h.newest_keyframe_age is None and h.newest_keyframe_pose is None


def test_partial_visibility_policy():
    no_seed = MemoryConfig(keyframes=KeyframeParams(partial_seed=False))
    h = FusedMemory(no_seed).observe(obs(0, 0.0, math.radians(40), visibility="partial")).heading
    assert h.source == "live" and h.confidence == no_seed.fusion.partial_live_confidence  # memory empty
    h = FusedMemory(CFG).observe(obs(0, 0.0, math.radians(40), visibility="partial")).heading
    assert h.source == "fused" and h.keyframe_count == 1  # the default: the partial sighting seeded memory
    assert math.degrees(h.bearing_world) == pytest.approx(40.0)
    core = FusedMemory(CFG)
    core.observe(obs(1, 1.0, math.radians(10)))
    h = core.observe(obs(2, 2.0, math.radians(40), visibility="partial")).heading
    assert h.source == "fused" and math.degrees(h.bearing_world) == pytest.approx(10.0)
    live = FusedMemory(MemoryConfig(fusion=FusionParams(partial_policy="live")))
    live.observe(obs(1, 1.0, math.radians(10)))
    h = live.observe(obs(2, 2.0, math.radians(40), visibility="partial")).heading
    assert h.source == "live" and math.degrees(h.bearing_world) == pytest.approx(40.0)


def test_window_resets_on_new_prompt_new_episode_and_clock_going_back():
    core = FusedMemory(CFG)
    core.observe(obs(0, 10.0, 0.3))
    out = core.observe(obs(1, 11.0, 0.3, prompt="the library"))
    assert out.reset and "prompt" in out.reset and len(core.window) == 1  # the new target's own frame
    out = core.observe(obs(2, 3.0, 0.3, prompt="the library"))
    assert out.reset and "clock" in out.reset and len(core.window) == 1
    assert core.set_goal("the library", "ep-1") is None and core.episode_id == "ep-1"
    assert "episode" in core.set_goal("the library", "ep-2") and len(core.window) == 0
    fixed = FixedHeadingMemory(CFG)
    fixed.observe(obs(0, 10.0, 0.3))
    fixed.set_goal("elsewhere", "")
    assert fixed.observe(obs(1, 11.0, 0.3, visibility="occluded", prompt="elsewhere")).heading.source == "none"


def test_live_smoothing_is_applied_only_while_visible():
    core = FusedMemory(MemoryConfig(fusion=FusionParams(live_smoothing=0.5)))
    core.observe(obs(0, 0.0, 0.0))
    h = core.observe(obs(1, 0.1, math.radians(90))).heading
    assert math.degrees(h.bearing_world) == pytest.approx(45.0)


def test_target_point_option_aims_from_where_the_robot_is_now():
    target = np.array([20.0, 20.0])
    tp = TargetPointParams(enabled=True)
    on = FusedMemory(MemoryConfig(fusion=FusionParams(target_point=tp)))
    off = FusedMemory(CFG)
    for k in range(12):  # drive +x past a target 20 m to the side, seeing it
        pos = (2.0 * k, 0.0, 0.0)
        b = math.atan2(target[1] - pos[1], target[0] - pos[0])
        for core in (on, off):
            core.observe(obs(k, float(k), b, position=pos))
    here = (30.0, 0.0, 0.0)
    o = obs(99, 12.0, 0.0, visibility="occluded", position=here)
    truth = math.atan2(target[1] - here[1], target[0] - here[0])
    assert deg(on.observe(o).heading.bearing_world, truth) < 0.5
    assert deg(off.observe(o).heading.bearing_world, truth) > 10.0  # fused rays point back past it


def test_saliency_weighting_shrugs_off_a_weak_mis_anchored_last_sighting():
    """Why fusion beats "latest": the newest keyframe can be a wrong anchor (a look-alike tile) that
    barely passed the visibility rule; its low r * sigma keeps it from steering the fused heading."""
    fused, latest = FusedMemory(CFG), LatestMemory(CFG)
    for k in range(6):
        o = obs(k, float(k), math.radians(20.0 + (k % 2)), r=1.8, sigma=0.08, position=(1.2 * k, 0.0, 0.0))
        fused.observe(o), latest.observe(o)
    bad = obs(6, 6.0, math.radians(75.0), r=1.06, sigma=0.02, position=(7.2, 0.0, 0.0))  # weak and wrong
    fused.observe(bad), latest.observe(bad)
    assert len(fused.window) == 7
    hidden = obs(7, 7.0, 0.0, visibility="occluded")
    assert deg(fused.observe(hidden).heading.bearing_world, math.radians(20.5)) < 4.0
    assert deg(latest.observe(hidden).heading.bearing_world, math.radians(75.0)) < 1e-9


def test_target_point_rejects_rays_that_do_not_meet():
    from services.memory.triangulate import triangulate

    tp = TargetPointParams(enabled=True)
    pos = np.array([[2.0 * k, 0.0, 0.0] for k in range(8)])
    target = np.array([20.0, 20.0])
    good = np.array([[*(target - p[:2]) / np.linalg.norm(target - p[:2]), 0.0] for p in pos])
    w = np.full(len(pos), 1.0 / len(pos))
    assert np.linalg.norm(triangulate(pos, good, w, tp) - target) < 1e-6
    bad = good.copy()
    bad[3] = [math.cos(-1.0), math.sin(-1.0), 0.0]  # one mis-anchored sighting
    assert triangulate(pos, bad, w, tp) is None  # residual too large: keep the fused direction
    assert triangulate(pos[:1].repeat(3, 0), good[:3], w[:3], tp) is None  # no baseline


def test_a_hot_swap_inherits_the_window_of_the_previous_impl():
    fused = FusedMemory(CFG)
    for o in SEQ[:N_VIS]:
        fused.observe(o)
    state = fused.state()
    hidden = SEQ[N_VIS]
    latest = make_core("latest", CFG, state).observe(hidden).heading
    fixed = make_core("fixed-heading", CFG, state).observe(hidden).heading
    assert latest.keyframe_count == fixed.keyframe_count == len(fused.window)
    newest = fused.window.newest.bearing
    assert latest.bearing_world == pytest.approx(newest) and fixed.bearing_world == pytest.approx(newest)


def test_every_heading_carries_every_keyframes_ray():
    """Heading.keyframe_rays (for the viewer, issue 15): one row per committed keyframe, from where it
    was taken, at the bearing it saw; provisional keyframes flagged 0."""
    core = FusedMemory(CFG)
    h = run(core)[-1]
    kfs = core.window.keyframes()
    assert h.keyframe_rays.shape == (len(kfs), 4) and len(kfs) > 3
    for row, k in zip(h.keyframe_rays, kfs, strict=True):
        assert row[:2] == pytest.approx(k.position[:2], abs=1e-4)
        assert row[2] == pytest.approx(math.atan2(k.direction[1], k.direction[0]), abs=1e-5)
        assert row[3] == 1.0
    assert np.array_equal(decode(encode(h), Heading).keyframe_rays, h.keyframe_rays)  # survives the wire


def test_keyframe_rays_of_the_wrong_shape_are_rejected():
    with pytest.raises(ValidationError, match="keyframe_rays"):
        Heading(seq=0, source="none", keyframe_rays=np.zeros((2, 3), np.float32))
    with pytest.raises(ValidationError, match="frontiers"):
        PlannerState(seq=0, state="IDLE", frontiers=np.zeros((3, 3), np.float32))
    with pytest.raises(ValidationError, match="frontiers"):
        PlannerState(seq=0, state="IDLE", frontiers=np.zeros((2000, 2), np.float32))


def test_a_keyframe_beyond_float32_leaves_the_heading_valid():
    """Found by the bus fuzz test: a keyframe taken at an odometry of 1e300 m overflowed its
    float32 ray row (inf), and every later heading then failed validation. The row is left out."""
    core = FusedMemory(CFG)
    core.observe(obs(0, 0.0, 0.1, position=(1e300, 0.0, 0.0)))
    h = core.observe(obs(1, 2.5, 0.1, position=(3.0, 0.0, 0.0))).heading
    assert len(core.window) == 2 and h.keyframe_rays.shape == (1, 4)
    assert np.isfinite(h.keyframe_rays).all() and h.keyframe_rays[0, 0] == 3.0
