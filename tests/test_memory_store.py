"""Window persistence: round trip, atomic replace, corrupt/foreign files quarantined, never raised."""

from __future__ import annotations

import math
import os

import msgpack
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from test_memory_support import obs, unit_desc

from services.memory import store as store_mod
from services.memory.config import KeyframeParams
from services.memory.keyframes import keyframe_from_observation
from services.memory.store import WindowState, WindowStore, decode_state, encode_state


def state(n: int = 3) -> WindowState:
    kfs = [keyframe_from_observation(
        obs(i, 10.0 + i, math.radians(170.0 + 5 * i), position=(i, 2.0 * i, 0.1), yaw=0.3 * i,
            r=1.3 + 0.1 * i, sigma=0.04 + 0.01 * i, descriptor=unit_desc(i)), KeyframeParams())[0]
        for i in range(n)]
    seen = (np.array([0.0, 0.6, 0.8]), 12.25)
    return WindowState(prompt="the library", episode_id="ep-3", keyframes=kfs, last_seen=seen)


def assert_same(a: WindowState, b: WindowState) -> None:
    assert (a.prompt, a.episode_id, len(a.keyframes)) == (b.prompt, b.episode_id, len(b.keyframes))
    assert np.array_equal(a.last_seen[0], b.last_seen[0]) and a.last_seen[1] == b.last_seen[1]
    for x, y in zip(a.keyframes, b.keyframes, strict=True):
        for f in ("seq", "stamp", "score", "mu", "sigma", "r", "level", "anchor", "prompt", "encoder", "frame_id"):
            assert getattr(x, f) == getattr(y, f), f
        for f in ("direction", "position", "orientation", "descriptor"):
            assert np.array_equal(getattr(x, f), getattr(y, f)), f


def test_round_trip_is_exact(tmp_path):
    s = WindowStore(tmp_path / "w.msgpack")
    assert s.load().status == "missing"
    s.save(state())
    got = s.load()
    assert got.status == "ok"
    assert_same(got.state, state())
    assert [p.name for p in tmp_path.iterdir()] == ["w.msgpack"]  # no temp file left


def test_save_replaces_atomically_and_a_failed_write_keeps_the_old_file(tmp_path, monkeypatch):
    s = WindowStore(tmp_path / "w.msgpack")
    s.save(state(2))

    def boom(*_a, **_k):
        raise OSError("disk full")

    monkeypatch.setattr(store_mod.os, "replace", boom)
    with pytest.raises(OSError):
        s.save(state(5))
    monkeypatch.undo()
    assert len(s.load().state.keyframes) == 2
    assert [p.name for p in tmp_path.iterdir()] == ["w.msgpack"]


def test_stale_temp_files_are_removed(tmp_path):
    s = WindowStore(tmp_path / "w.msgpack")
    (tmp_path / ".w.msgpack.tmp-12345").write_bytes(b"half a wind")
    assert s.remove_stale_temps() == 1 and not list(tmp_path.iterdir())


@pytest.mark.parametrize("damage", ["garbage", "truncated", "bitflip", "foreign_version", "foreign_format",
                                    "bad_keyframe", "empty"])
def test_corrupt_file_is_quarantined_not_raised(tmp_path, damage):
    path = tmp_path / "w.msgpack"
    good = encode_state(state())
    body = msgpack.unpackb(good)[2]
    data = {
        "garbage": b"\x00\xffnot a window at all",
        "truncated": good[: len(good) // 2],
        "bitflip": good[:-40] + bytes([good[-40] ^ 0x10]) + good[-39:],
        "foreign_version": msgpack.packb([store_mod.FORMAT, 99, body, 0]),
        "foreign_format": msgpack.packb(["someone.else", 1, body, 0]),
        "bad_keyframe": _with_bad_keyframe(),
        "empty": b"",
    }[damage]
    path.write_bytes(data)
    got = WindowStore(path).load()
    assert got.status == "corrupt" and got.state is None and got.reason
    assert not path.exists()
    assert got.quarantined_to is not None and got.quarantined_to.name.startswith("w.msgpack.corrupt-")
    assert got.quarantined_to.read_bytes() == data  # kept for a post-mortem
    WindowStore(path).save(state(1))  # and the next save works
    assert WindowStore(path).load().status == "ok"


def _with_bad_keyframe() -> bytes:
    import zlib

    kf = store_mod._kf_to_dict(state(1).keyframes[0])
    kf["direction"] = [0.0, 0.0, 0.0]
    body = msgpack.packb({"prompt": "", "episode_id": "", "keyframes": [kf]}, use_bin_type=True)
    return msgpack.packb([store_mod.FORMAT, store_mod.VERSION, body, zlib.crc32(body)], use_bin_type=True)


def test_decode_rejects_keyframes_out_of_time_order():
    s = state(2)
    s.keyframes.reverse()
    with pytest.raises(store_mod.CorruptStoreError, match="order"):
        decode_state(encode_state(s))


def test_unreadable_path_is_reported(tmp_path):
    d = tmp_path / "w.msgpack"
    d.mkdir()  # a directory where the file should be
    got = WindowStore(d).load()
    assert got.status == "corrupt"
    assert os.path.isdir(got.quarantined_to)


@settings(max_examples=40, deadline=None)
@given(st.lists(st.tuples(st.floats(-1e3, 1e3), st.floats(-math.pi, math.pi), st.integers(0, 64)), max_size=12),
       st.text(max_size=40), st.booleans())
def test_round_trip_property(rows, prompt, with_seen):
    kfs = []
    for i, (x, b, dim) in enumerate(sorted(rows, key=lambda r: r[0])):
        o = obs(i, x + 1e3, b, position=(x, -x, 0.5), descriptor=np.arange(dim, dtype=np.float32) - 3.0)
        kfs.append(keyframe_from_observation(o, KeyframeParams())[0])
    seen = (np.array([1.0, 0.0, 0.0]), 3.5) if with_seen else None
    s = WindowState(prompt=prompt, episode_id="e", keyframes=kfs, last_seen=seen)
    got = decode_state(encode_state(s))
    assert got.prompt == prompt and len(got.keyframes) == len(kfs) and (got.last_seen is None) == (seen is None)
    for a, b in zip(kfs, got.keyframes, strict=True):
        assert a.stamp == b.stamp and np.array_equal(a.descriptor, b.descriptor)
        assert np.array_equal(a.direction, b.direction) and np.array_equal(a.position, b.position)


def _with_provisional() -> WindowState:
    from services.memory.tracks import Track

    s = state(3)
    extra = [keyframe_from_observation(obs(10 + i, 20.0 + i, 0.2 * i, descriptor=unit_desc(40 + i)),
                                       KeyframeParams())[0] for i in range(2)]
    s.provisional = [(20.0, k) for k in extra]
    s.track = Track(start=20.0, last_stamp=21.4, last_bearing=0.25, status="provisional")
    return s


def test_provisional_keyframes_and_the_track_round_trip(tmp_path):
    s = WindowStore(tmp_path / "w.msgpack")
    s.save(_with_provisional())
    got = s.load().state
    assert_same(got, _with_provisional())
    assert got.track == _with_provisional().track
    assert [(t, k.seq) for t, k in got.provisional] == [(20.0, 10), (20.0, 11)]
    for (_, a), (_, b) in zip(got.provisional, _with_provisional().provisional, strict=True):
        assert np.array_equal(a.descriptor, b.descriptor) and a.stamp == b.stamp


def test_a_file_without_provisional_fields_still_loads(tmp_path):
    """Files written before tracks existed (the same format version) hold only the committed window."""
    import zlib

    old = state(2)
    body = msgpack.packb({"prompt": old.prompt, "episode_id": old.episode_id,
                          "keyframes": [store_mod._kf_to_dict(k) for k in old.keyframes], "last_seen": None},
                         use_bin_type=True)
    path = tmp_path / "w.msgpack"
    path.write_bytes(msgpack.packb([store_mod.FORMAT, store_mod.VERSION, body, zlib.crc32(body)], use_bin_type=True))
    got = WindowStore(path).load()
    assert got.status == "ok" and len(got.state.keyframes) == 2
    assert got.state.provisional == [] and got.state.track is None


@pytest.mark.parametrize("damage", ["status", "order", "before_track"])
def test_bad_provisional_state_is_corrupt(damage):
    import zlib

    s = _with_provisional()
    if damage == "status":
        inner = msgpack.unpackb(msgpack.unpackb(encode_state(s))[2])
        inner["track"]["status"] = "maybe"
        body = msgpack.packb(inner, use_bin_type=True)
        data = msgpack.packb([store_mod.FORMAT, store_mod.VERSION, body, zlib.crc32(body)], use_bin_type=True)
    else:
        if damage == "order":
            s.provisional.reverse()
        else:  # a keyframe older than the track it belongs to
            s.provisional[0] = (s.provisional[0][1].stamp + 5.0, s.provisional[0][1])
        data = encode_state(s)
    with pytest.raises(store_mod.CorruptStoreError):
        decode_state(data)
