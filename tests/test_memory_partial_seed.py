"""The partial seed (keyframes.partial_seed, issue 12's long-11): a target seen early only "partially"
leaves memory a heading and a re-ID reference, so the first later sighting is verified, not trusted.

On by default (config/defaults/memory.json5); off, a partial sighting makes no keyframe, as before.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from test_memory_support import D_FAKE, TARGET, hidden, obs, reid_req, seen

from services.memory.config import KeyframeParams, MemoryConfig
from services.memory.impls import IMPLS, FusedMemory, make_core
from services.memory.store import WindowStore

SEED_CFG = MemoryConfig()
NO_SEED_CFG = MemoryConfig(keyframes=KeyframeParams(partial_seed=False))
LOOK_ALIKE = np.array([30.0, -20.0])


def _partial(seq: int, t: float, x: float = 0.0):
    return seen(seq, t, x, visibility="partial")


def test_the_seed_is_on_by_default():
    assert SEED_CFG.keyframes.partial_seed


def test_without_the_option_a_partial_sighting_leaves_memory_empty():
    core = FusedMemory(NO_SEED_CFG)
    out = core.observe(_partial(0, 0.0))
    assert not out.admitted and "visibility is partial" in out.reason and len(core.window) == 0
    # and the first visible sighting, here a look-alike, is then trusted without a reference
    out = core.observe(seen(1, 5.0, 0.0, desc=D_FAKE, target=LOOK_ALIKE))
    assert out.admitted and core.track.status == "committed"


def test_a_partial_sighting_seeds_an_empty_memory_with_a_committed_keyframe():
    core = FusedMemory(SEED_CFG)
    first = _partial(0, 0.0)
    out = core.observe(first)
    assert out.admitted and out.dirty and "partial seed" in out.reason and not out.provisional
    assert len(core.window) == 1 and core.track is None and not core.provisional
    assert core.window.newest.seq == 0
    # once it is hidden, memory steers toward the seed, no longer along the robot's own axis
    h = core.observe(hidden(1, 0.1, 0.0)).heading
    assert h.source == "fused" and h.keyframe_count == 1
    assert h.bearing_world == pytest.approx(first.bearing_world, abs=1e-9)


def test_only_an_empty_memory_is_seeded():
    core = FusedMemory(SEED_CFG)
    core.observe(_partial(0, 0.0))
    out = core.observe(_partial(1, 3.0, 2.0))  # moved 2 m, 3 s later: the gate would admit it
    assert not out.admitted and len(core.window) == 1
    busy = FusedMemory(SEED_CFG)
    busy.observe(seen(0, 0.0, 0.0))  # a visible sighting came first
    n = len(busy.window)
    assert not busy.observe(_partial(1, 3.0, 2.0)).admitted and len(busy.window) == n


def test_a_look_alike_after_the_seed_is_provisional_and_rejected_against_it():
    """long-11 in miniature: the statue partially at 6.5 s, a false positive turned toward later."""
    core = FusedMemory(SEED_CFG)
    core.observe(_partial(0, 0.0))
    before = (len(core.window), core.window.newest.seq)
    h = core.observe(seen(1, 20.0, 0.0, desc=D_FAKE, target=LOOK_ALIKE)).heading
    assert h.track_provisional and h.keyframe_count == 1
    rep = core.reid(reid_req(D_FAKE, h.track_start, settle=True))
    assert not rep.verdicts[0].is_target and rep.dropped == 1
    assert (len(core.window), core.window.newest.seq) == before
    # the real target, seen again later, re-identifies against the seed (memory self-verifies it)
    out = core.observe(seen(2, 40.0, 1.0))
    assert out.track_started and out.verified == 1 and "self-verified" in out.reason
    assert len(core.window) == 2 and core.track.status == "committed"


def test_every_impl_seeds_the_same_keyframe():
    for name in IMPLS:
        core = make_core(name, SEED_CFG)
        assert core.observe(_partial(0, 0.0)).admitted, name
        assert [k.seq for k in core.window] == [0], name


def test_a_partial_below_min_anchor_score_does_not_seed():
    cfg = MemoryConfig(keyframes=KeyframeParams(min_anchor_score=0.5))
    core = FusedMemory(cfg)
    out = core.observe(obs(0, 0.0, math.atan2(TARGET[1], TARGET[0]), visibility="partial", score=0.3))
    assert not out.admitted and "min_anchor_score" in out.reason and len(core.window) == 0


def test_the_seed_survives_a_restart(tmp_path):
    store = WindowStore(tmp_path / "w.msgpack")
    a = FusedMemory(SEED_CFG)
    a.observe(_partial(0, 0.0))
    store.save(a.state())
    loaded = store.load()
    assert loaded.status == "ok"
    b = make_core("fused", SEED_CFG, loaded.state)
    assert [k.seq for k in b.window] == [0]
    o = seen(1, 20.0, 0.0, desc=D_FAKE, target=LOOK_ALIKE)
    assert a.observe(o).heading.track_provisional and b.observe(o).heading.track_provisional
