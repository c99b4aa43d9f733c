"""Tracks, provisional keyframes and the frozen re-ID reference (issue 12), on the pure cores.

The story: the robot sees the target (track 1, committed), loses it, then sees something else (a
look-alike, or the anchor on an occluder). Memory used to admit that frame as a keyframe before the
planner asked about it, so the candidate was compared with itself and accepted, and every frame of
the look-alike then steered the fused heading, the re-ID reference and the fallback pose.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from test_memory_support import D_FAKE, D_TRUE, TARGET, hidden, obs, reid_req, same_heading, seen, unit_desc

from services.memory import tracks
from services.memory.config import MemoryConfig, TrackParams
from services.memory.impls import FixedHeadingMemory, FusedMemory, LatestMemory, make_core
from services.memory.store import WindowStore

CFG = MemoryConfig()


def cfg_with(**tracks_kw) -> MemoryConfig:
    return MemoryConfig(tracks=TrackParams(**tracks_kw))


def track1(core, n: int = 60) -> int:
    """6 s of the target while driving +x at 1 m/s, then 2 s occluded. Returns the next seq."""
    for k in range(n):
        core.observe(seen(k, 0.1 * k, 0.1 * k))
    for k in range(n, n + 20):
        core.observe(hidden(k, 0.1 * k, 0.1 * k))
    return n + 20


def fake_track(core, seq0: int, n: int = 30):
    """A look-alike off to the side, orthogonal descriptor, seen for n frames; returns the headings."""
    out = []
    for k in range(seq0, seq0 + n):
        out.append(core.observe(seen(k, 0.1 * k, 0.1 * k, desc=D_FAKE, target=np.array([30.0, -20.0]))).heading)
    return out


# --- the track rule ----------------------------------------------------------------------------


def test_track_rule_gap_and_bearing_jump():
    p = TrackParams()
    t = tracks.start(10.0, 0.5, "committed")
    assert tracks.breaks(None, 10.0, 0.5, p) is not None
    assert tracks.breaks(t, 10.9, 0.5 + math.radians(14.9), p) is None
    assert "gap_s" in tracks.breaks(t, 11.0, 0.5, p)  # "less than gap_s apart": 1.0 s is a new track
    assert "bearing" in tracks.breaks(t, 10.1, 0.5 + math.radians(15.5), p)
    # wrap-safe: +179 deg to -179 deg is a 2 deg step, not 358
    w = tracks.start(0.0, math.radians(179.0), "committed")
    assert tracks.breaks(w, 0.1, math.radians(-179.0), p) is None


def test_partial_and_occluded_frames_neither_extend_nor_break_a_track():
    core = FusedMemory(CFG)
    h0 = core.observe(obs(0, 0.0, 0.3)).heading
    assert h0.track_start == 0.0 and not h0.track_provisional
    hp = core.observe(obs(1, 0.4, 0.3, visibility="partial")).heading
    assert hp.track_start is None  # not visible: no current sighting
    # 0.8 s after the last VISIBLE frame (the partial one does not count): the same track
    assert core.observe(obs(2, 0.8, 0.3)).heading.track_start == 0.0
    core.observe(obs(3, 1.5, 0.3, visibility="partial"))
    core.observe(obs(4, 1.7, 0.3, visibility="partial"))
    assert core.observe(obs(5, 1.9, 0.3)).heading.track_start == 1.9  # 1.1 s since seq 2: a new track


def test_an_anchor_sliding_onto_an_occluder_without_a_gap_starts_a_new_provisional_track():
    core = FusedMemory(CFG)
    nxt = 0
    for k in range(30):
        core.observe(seen(k, 0.1 * k, 0.1 * k))
        nxt = k + 1
    h = core.observe(obs(nxt, 0.1 * nxt, math.radians(-40.0), position=(3.0, 0.0, 0.0), descriptor=D_FAKE)).heading
    assert h.track_start == pytest.approx(0.1 * nxt) and h.track_provisional and h.provisional_count == 1


# --- (a) the frozen reference ---------------------------------------------------------------------


def test_a_look_alike_seen_after_a_gap_is_rejected_although_memory_saw_its_frame():
    """The planner asks about frame k after memory observed it; the reference must not hold frame k."""
    core = FusedMemory(CFG)
    seq = track1(core)
    n_true = len(core.window)
    h = core.observe(seen(seq, 0.1 * seq, 0.1 * seq, desc=D_FAKE, target=np.array([30.0, -20.0]))).heading
    rep = core.reid(reid_req(D_FAKE, h.track_start))
    assert not rep.verdicts[0].is_target and "consistency" in rep.verdicts[0].reason
    assert rep.reference_count == n_true and rep.keyframe_count == n_true
    assert not core.reid(reid_req(D_FAKE, None)).verdicts[0].is_target  # provisional: never in the reference
    assert core.reid(reid_req(D_TRUE, h.track_start)).verdicts[0].is_target  # the real target still passes
    assert h.track_start == pytest.approx(0.1 * seq) and h.track_provisional and h.provisional_count == 1
    assert h.keyframe_count == n_true


def test_reference_before_excludes_later_committed_keyframes():
    core = FusedMemory(CFG)
    track1(core)
    stamps = [k.stamp for k in core.window]
    cut = stamps[3]
    rep = core.reid(reid_req(D_TRUE, cut))
    assert rep.reference_count == 3  # strictly before
    assert core.reid(reid_req(D_TRUE, 0.0)).reference_count == 0
    assert not core.reid(reid_req(D_TRUE, 0.0)).verdicts[0].is_target  # nothing to compare with


# --- (b) a rejected or dropped track leaves memory exactly as it was -------------------------------


@pytest.mark.parametrize("how", ["settle", "new_track"])
def test_a_rejected_track_leaves_window_heading_reference_and_fallback_unchanged(how):
    clean, dirty = FusedMemory(CFG), FusedMemory(CFG)
    seq = track1(clean)
    track1(dirty)
    window_before = [k.seq for k in dirty.window]
    hs = fake_track(dirty, seq)
    assert hs[-1].provisional_count > 1 and hs[-1].keyframe_count == len(window_before)
    assert all(h.track_provisional and h.track_start == hs[0].track_start for h in hs)
    if how == "settle":
        rep = dirty.reid(reid_req(D_FAKE, hs[0].track_start, settle=True))
        assert not rep.verdicts[0].is_target and rep.dropped == hs[-1].provisional_count and rep.committed == 0
        # the rest of that track is not admitted, and still reported as not committed
        more = dirty.observe(seen(seq + 30, 0.1 * (seq + 30), 0.1 * (seq + 30), desc=D_FAKE,
                                  target=np.array([30.0, -20.0])))
        assert not more.admitted and "rejected" in more.reason
        assert more.heading.track_provisional and more.heading.provisional_count == 0
        end = seq + 31
    else:  # the anchor jumps elsewhere (no candidate there): a new track drops the unverified one
        jump = dirty.observe(obs(seq + 30, 0.1 * (seq + 30), math.radians(120.0), position=(0.1 * (seq + 30), 0, 0),
                                 score=-1.0))
        assert jump.track_started and jump.dropped == hs[-1].provisional_count and not jump.admitted
        end = seq + 31
    assert [k.seq for k in dirty.window] == window_before
    for k in range(end, end + 30):  # occluded again: both memories answer exactly alike
        o = hidden(k, 0.1 * k, 0.1 * k)
        a, b = clean.observe(o).heading, dirty.observe(o).heading
        assert same_heading(a, b)
    assert a.reference_bearing_world is not None and a.newest_keyframe_pose is not None
    assert a.target_xy is not None  # the target estimate is unchanged too (compared above)


def test_a_new_track_drops_the_unverified_one_and_can_keep_it_instead():
    core = FusedMemory(CFG)
    seq = track1(core)
    fake_track(core, seq, 10)
    out = core.observe(seen(seq + 30, 0.1 * (seq + 30), 0.1 * (seq + 30)))  # after a 2 s gap: a new track
    assert out.track_started and out.dropped > 0
    assert out.verified == 1 and out.heading.provisional_count == 0

    keep = FusedMemory(cfg_with(drop_unverified_on_new_track=False, self_verify=False))
    seq = track1(keep)
    fakes = fake_track(keep, seq, 10)
    n_fake = fakes[-1].provisional_count
    h = keep.observe(seen(seq + 30, 0.1 * (seq + 30), 0.1 * (seq + 30))).heading
    assert h.provisional_count == n_fake + 1 and h.track_start != fakes[0].track_start
    # the older track can still be settled by its own start; the window stays in time order
    rep = keep.reid(reid_req(D_FAKE, fakes[0].track_start, settle=True, score=0.3))
    assert rep.dropped == n_fake and keep.state().provisional[0][0] == h.track_start
    rep = keep.reid(reid_req(D_TRUE, h.track_start, settle=True))
    assert rep.committed == 1 and not keep.provisional
    stamps = [k.stamp for k in keep.window]
    assert stamps == sorted(stamps)


# --- (c) an accepted settle commits; (d) self-verification -------------------------------------------


def test_an_accepted_settle_commits_the_provisional_track():
    core = FusedMemory(cfg_with(self_verify=False))
    seq = track1(core)
    n0 = len(core.window)
    hs = [core.observe(seen(k, 0.1 * k, 0.1 * k)).heading for k in range(seq, seq + 20)]  # the target again
    assert hs[-1].track_provisional and hs[-1].provisional_count >= 2 and hs[-1].keyframe_count == n0
    n_prov = hs[-1].provisional_count
    rep = core.reid(reid_req(D_TRUE, hs[0].track_start, settle=True))
    assert rep.verdicts[0].is_target and rep.committed == n_prov and rep.dropped == 0
    assert rep.reference_count == n0 and rep.keyframe_count == n0 + n_prov
    h = core.observe(seen(seq + 20, 0.1 * (seq + 20), 0.1 * (seq + 20))).heading
    assert not h.track_provisional and h.provisional_count == 0 and h.keyframe_count >= n0 + n_prov
    assert h.track_start == hs[0].track_start
    # settling again (or a committed track) changes nothing
    again = core.reid(reid_req(D_FAKE, hs[0].track_start, settle=True))
    assert (again.committed, again.dropped) == (0, 0) and len(core.window) == h.keyframe_count
    # a settle naming no track settles nothing
    assert core.reid_settle(reid_req(D_TRUE, 3.33, settle=True))[1] is None


def test_the_first_track_of_an_episode_is_committed_and_a_reject_cannot_undo_it():
    core = FusedMemory(CFG)
    h = core.observe(seen(0, 0.0, 0.0)).heading
    assert not h.track_provisional and h.keyframe_count == 1 and h.provisional_count == 0
    rep, settled = core.reid_settle(reid_req(D_TRUE, h.track_start, settle=True))
    assert not rep.verdicts[0].is_target and settled is None and len(core.window) == 1  # nothing before it


def test_self_verification_commits_a_true_re_sighting_only():
    core = FusedMemory(CFG)
    seq = track1(core)
    n0 = len(core.window)
    out = core.observe(seen(seq, 0.1 * seq, 0.1 * seq))
    assert out.track_started and out.admitted and out.verified == 1 and not out.provisional
    h = out.heading
    assert h.track_start == pytest.approx(0.1 * seq) and not h.track_provisional
    assert h.keyframe_count == n0 + 1 and h.provisional_count == 0
    # the planner's query on that frame compares it with what came before it, not with itself
    rep = core.reid(reid_req(D_TRUE, h.track_start))
    assert rep.reference_count == n0 and rep.verdicts[0].consistency < 0.9999
    off = FusedMemory(cfg_with(self_verify=False))
    seq = track1(off)
    assert off.observe(seen(seq, 0.1 * seq, 0.1 * seq)).heading.track_provisional


def test_fixed_heading_trusts_every_track_and_never_settles():
    core = FixedHeadingMemory(CFG)
    seq = track1(core)
    n0 = len(core.window)
    h = fake_track(core, seq, 10)[-1]
    assert not h.track_provisional and h.provisional_count == 0 and h.keyframe_count > n0
    assert h.target_xy is None
    rep, settled = core.reid_settle(reid_req(D_FAKE, h.track_start, settle=True))
    assert not rep.verdicts[0].is_target and settled is None and (rep.committed, rep.dropped) == (0, 0)


# --- heading fields ------------------------------------------------------------------------------


def test_reference_bearing_and_target_estimate_come_from_committed_keyframes_also_while_visible():
    core = FusedMemory(CFG)
    seq = track1(core)
    hid = core.observe(hidden(seq, 0.1 * seq, 0.1 * seq)).heading
    assert hid.reference_bearing_world == pytest.approx(hid.bearing_world, abs=1e-12)  # occluded: the same fusion
    x = 0.1 * seq
    truth = float(np.linalg.norm(TARGET - np.array([x, 0.0])))
    assert np.linalg.norm(np.array(hid.target_xy) - TARGET) < 0.5
    # 5 m of baseline at 19 m: the rays nearly parallel, so the aim term dominates the sigma
    assert hid.target_range_m == pytest.approx(truth, abs=0.5) and 0 < hid.target_range_sigma_m < 100
    fake = fake_track(core, seq + 1, 1)[0]
    assert fake.source == "live" and fake.bearing_world < 0  # steering at what is seen...
    assert fake.reference_bearing_world == pytest.approx(hid.reference_bearing_world, abs=math.radians(1))
    assert fake.target_xy == hid.target_xy  # ...while the reference is what was established before
    latest = LatestMemory(CFG)
    track1(latest)
    h = latest.observe(hidden(seq, 0.1 * seq, 0.1 * seq)).heading
    assert h.reference_bearing_world == pytest.approx(latest.window.newest.bearing)


# --- (e) restart ---------------------------------------------------------------------------------


def test_restart_keeps_committed_and_provisional_state(tmp_path):
    store = WindowStore(tmp_path / "w.msgpack")
    a = FusedMemory(cfg_with(self_verify=False))
    seq = track1(a)
    hs = fake_track(a, seq, 15)
    store.save(a.state())  # what the node wrote before the kill -9
    loaded = store.load()
    assert loaded.status == "ok"
    b = make_core("fused", a.cfg, loaded.state)
    assert [k.seq for k in b.window] == [k.seq for k in a.window]
    assert [k.seq for k in b.provisional] == [k.seq for k in a.provisional] and b.provisional
    assert b.track == a.track and b.track.status == "provisional"
    nxt = seq + 15
    for k in range(nxt, nxt + 5):  # the same track goes on in both
        o = seen(k, 0.1 * k, 0.1 * k, desc=D_FAKE, target=np.array([30.0, -20.0]))
        ha, hb = a.observe(o).heading, b.observe(o).heading
        assert same_heading(ha, hb) and hb.track_start == hs[0].track_start and hb.track_provisional
    ra = a.reid(reid_req(D_FAKE, hs[0].track_start, settle=True))
    rb = b.reid(reid_req(D_FAKE, hs[0].track_start, settle=True))
    assert ra == rb and rb.dropped > 0
    o = hidden(nxt + 5, 0.1 * (nxt + 5), 0.1 * (nxt + 5))
    assert same_heading(a.observe(o).heading, b.observe(o).heading)


def test_a_settle_with_reject_drops_the_track_even_when_its_descriptor_matches():
    """The planner rejects an arrival on its own evidence (bearing, geometry): memory must drop the
    sighting although its descriptor would re-identify."""
    core = FusedMemory(cfg_with(self_verify=False))
    seq = track1(core)
    n0 = len(core.window)
    hs = [core.observe(seen(k, 0.1 * k, 0.1 * k)).heading for k in range(seq, seq + 20)]
    assert hs[-1].track_provisional and hs[-1].provisional_count >= 2
    req = reid_req(D_TRUE, hs[0].track_start, settle=True).model_copy(update={"reject": True})
    rep = core.reid(req)
    assert rep.verdicts[0].is_target  # the descriptors agree...
    assert rep.committed == 0 and rep.dropped == hs[-1].provisional_count and len(core.window) == n0  # ...dropped


@pytest.mark.parametrize("how", ["not_target", "reject"])
def test_a_rejected_track_stays_rejected_when_a_later_settle_would_accept_it(how):
    """Rejected is final, like committed. A settle after a rejection (the planner names the same
    track on every frame it sees the candidate in ACTIVE_SEARCH / FALLBACK) used to commit it, and
    every later frame of the look-alike then entered the window (found in review)."""
    core = FusedMemory(cfg_with(self_verify=False))
    seq = track1(core)
    before = [k.seq for k in core.window]
    other = np.array([30.0, -20.0])
    hs = [core.observe(seen(k, 0.1 * k, 0.1 * k, target=other)).heading for k in range(seq, seq + 5)]
    first = reid_req(D_TRUE, hs[0].track_start, settle=True, score=0.01 if how == "not_target" else 1.0)
    if how == "reject":
        first = first.model_copy(update={"reject": True})
    rep = core.reid(first)
    assert rep.dropped > 0 and core.track.status == "rejected"
    again = core.reid(reid_req(D_TRUE, hs[0].track_start, settle=True))
    assert again.verdicts[0].is_target  # the descriptors agree this time...
    assert again.committed == 0 and core.track.status == "rejected"  # ...and the track stays rejected
    for k in range(seq + 5, seq + 25):
        assert not core.observe(seen(k, 0.1 * k, 0.1 * k, target=other)).admitted
    assert [k.seq for k in core.window] == before


def test_after_an_encoder_swap_a_new_sighting_is_trusted_as_the_first_of_its_encoder():
    """`ezreal swap perception` mid-episode: the window holds only the old encoder's descriptors,
    which a new encoder's cannot be compared with. Every new track was provisional and could never
    be verified, so the window, heading and fallback pose froze on the pre-swap sightings (found in
    review). With nothing of its own encoder to verify against, the track is trusted as the
    episode's first sighting is, and re-ID then scores against the new encoder's keyframes."""
    core = FusedMemory(MemoryConfig())
    seq = track1(core)
    n0 = len(core.window)
    new = unit_desc(5, 64)  # the swapped-in encoder: another size and another space
    hs = [core.observe(seen(k, 0.1 * k, 0.1 * k).model_copy(update={"encoder": "hf:clip", "descriptor": new})).heading
          for k in range(seq, seq + 40)]
    assert not hs[-1].track_provisional and hs[-1].provisional_count == 0
    assert len(core.window) > n0 and core.window.newest.encoder == "hf:clip"
    assert core.reid(reid_req(new, None)).verdicts[0].is_target  # scored against its own encoder's keyframes


def test_self_verification_uses_its_stricter_per_encoder_threshold():
    """A sighting memory commits alone becomes everyone's reference: it needs more than a settle."""
    d = (D_TRUE + 0.6 * D_FAKE).astype(np.float32)  # consistency ~0.86 with the target's descriptor
    lenient = FusedMemory(cfg_with())
    strict = FusedMemory(cfg_with(self_verify_min_consistency={"test-encoder": 0.95}))
    for core in (lenient, strict):
        seq = track1(core)
        core.observe(seen(seq, 0.1 * seq, 0.1 * seq, desc=d))
    assert not lenient.observe(seen(81, 8.1, 8.1, desc=d)).heading.track_provisional
    assert strict.observe(seen(81, 8.1, 8.1, desc=d)).heading.track_provisional


# --- found in review: stamps going back within a track; a settle naming a nearby track -------------


def test_a_candidate_stamped_before_its_track_is_refused_so_the_window_survives_a_restart(tmp_path):
    """The track rule tolerates stamps going back (up to time_reset_tolerance_s); a provisional
    keyframe stamped before its track's start was admitted and saved, and the store's load then
    quarantined the whole file as corrupt: the committed window was lost on restart (found in review)."""
    core = make_core("fused", CFG)
    core.observe(obs(0, 8.0, 0.0))  # the committed keyframe
    assert core.observe(obs(1, 10.0, 0.0, score=-0.1)).track_started  # a new track, no keyframe
    out = core.observe(obs(2, 9.5, 0.0, position=(2.0, 0.0, 0.0), descriptor=unit_desc(5)))  # 0.5 s back
    assert not out.admitted and "before its track's start" in out.reason and out.reset is None
    store = WindowStore(tmp_path / "w.msgpack")
    store.save(core.state())
    loaded = store.load()
    assert loaded.status == "ok", loaded.reason
    assert [k.stamp for k in loaded.state.keyframes] == [8.0] and loaded.state.provisional == []


@pytest.mark.parametrize("drop_unverified", [True, False])
def test_a_late_settle_names_the_nearest_track_not_the_current_one(drop_unverified):
    """With a settle tolerance wider than the time between two tracks, the current track was matched
    first: a late settle for track A (dropped, or still provisional) decided track B, which began
    0.1 s after it (found in review). The nearest start within the tolerance is the one named."""
    cfg = cfg_with(settle_tolerance_s=0.5, self_verify=False, drop_unverified_on_new_track=drop_unverified)
    core = make_core("fused", cfg)
    core.observe(obs(0, 5.0, 0.0))  # committed reference keyframe
    core.observe(obs(1, 10.0, 0.0, descriptor=unit_desc(1)))  # track A, provisional
    core.observe(obs(2, 10.1, math.radians(40), descriptor=unit_desc(9), position=(2.0, 0.0, 0.0)))  # track B
    assert core.track.start == 10.1 and core.track.status == "provisional"
    b_keyframes = [k.seq for s, k in core.state().provisional if s == 10.1]
    accept = reid_req(unit_desc(1), 10.0, settle=True)
    if drop_unverified:  # A is gone: settling it changes nothing, B stays provisional
        rep, settled = core.reid_settle(accept)
        assert rep.verdicts[0].is_target and settled is None
        assert [k.stamp for k in core.window] == [5.0]
    else:  # A is still provisional: a rejecting settle drops A, not B
        rep, settled = core.reid_settle(accept.model_copy(update={"reject": True}))
        assert settled == "drop" and rep.dropped == 1
    assert core.track.start == 10.1 and core.track.status == "provisional"
    assert [k.seq for s, k in core.state().provisional] == b_keyframes
    # a settle naming B itself still decides B (the normal path: the exact track_start)
    rep, settled = core.reid_settle(reid_req(unit_desc(9), 10.1, settle=True).model_copy(update={"reject": True}))
    assert settled == "drop" and core.track.status == "rejected"

