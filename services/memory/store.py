"""Persistence of the keyframe window: a restart (even kill -9) loses at most the frame in flight.

Format (own and versioned, so a file from another build is recognised, not misread): the file is one
msgpack array `[FORMAT, VERSION, body, crc32(body)]`, where `body` is the msgpack bytes of
`{"prompt", "episode_id", "keyframes": [...], "last_seen": [x, y, z, stamp] | nil,
"provisional": [{"track_start", "keyframe"}, ...], "track": {"start", "last_stamp", "last_bearing",
"status"} | nil}` and every keyframe is a map of plain numbers, lists and, for the descriptor,
little-endian float32 bytes. The CRC catches torn or bit-flipped files that would still parse.

`keyframes` are the committed keyframes only; provisional ones (of a track re-ID has not accepted,
services/memory/tracks.py) are persisted beside them, each with the start of its track, and so is
the current track, so a restart continues a provisional track exactly where it was: still
provisional, still to be settled by the same reference_before. The two fields were added within
version 1: a file without them (an older build's) loads with no provisional keyframes and no track,
and an older build reading a newer file sees the committed window only, which is what it trusted.

Writing is atomic: write a temp file in the same directory, flush, fsync, os.replace() over the old
file, fsync the directory. A reader therefore sees the old window or the new one, never half of one.

Loading never raises. A missing file is a fresh start; a file that is corrupt, from another format
or from another version is moved aside as `<name>.corrupt-<UTC timestamp>` (kept for a post-mortem,
out of the way of the next save) and reported in the result, which the node logs and counts.
The quarantine timestamp is wall time on purpose: it names a file across restarts, where simulated
time starts again at 0.
"""

from __future__ import annotations

import datetime as dt
import itertools
import math
import os
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import msgpack
import numpy as np

from services.memory.keyframes import Keyframe
from services.memory.tracks import STATUSES, Track

FORMAT = "ezreal.memory.window"
VERSION = 1
MAX_FILE_BYTES = 256 * 1024 * 1024


class CorruptStoreError(ValueError):
    """The file exists but is not a window this build can read."""


@dataclass
class WindowState:
    """What survives a restart: the target the window belongs to and its keyframes, oldest first."""

    prompt: str = ""
    episode_id: str = ""
    keyframes: list[Keyframe] = field(default_factory=list)
    # The fixed-heading baseline's "last observed direction" (unit (3,), stamp); None for the others.
    last_seen: tuple[np.ndarray, float] | None = None
    # Provisional keyframes, oldest first, each with the start stamp of the track it belongs to.
    provisional: list[tuple[float, Keyframe]] = field(default_factory=list)
    # The current track (the last run of visible observations), or None.
    track: Track | None = None


@dataclass
class LoadResult:
    status: Literal["missing", "ok", "corrupt"]
    state: WindowState | None = None
    reason: str = ""
    quarantined_to: Path | None = None


def _kf_to_dict(k: Keyframe) -> dict[str, Any]:
    return {
        "seq": int(k.seq),
        "stamp": float(k.stamp),
        "direction": [float(c) for c in k.direction],
        "position": [float(c) for c in k.position],
        "orientation": [float(c) for c in k.orientation],
        "descriptor": np.asarray(k.descriptor, dtype="<f4").tobytes(),
        "score": float(k.score),
        "mu": float(k.mu),
        "sigma": float(k.sigma),
        "r": float(k.r),
        "level": int(k.level),
        "anchor": [int(k.anchor[0]), int(k.anchor[1])],
        "prompt": k.prompt,
        "encoder": k.encoder,
        "frame_id": k.frame_id,
    }


def _floats(d: dict, key: str, n: int) -> list[float]:
    v = d[key]
    if not isinstance(v, list) or len(v) != n or not all(isinstance(c, (int, float)) for c in v):
        raise CorruptStoreError(f"keyframe field {key} is not {n} numbers")
    if not all(math.isfinite(c) for c in v):
        raise CorruptStoreError(f"keyframe field {key} is not finite")
    return [float(c) for c in v]


def _number(d: dict, key: str, kind: type = float) -> Any:
    v = d[key]
    if isinstance(v, bool) or not isinstance(v, (int, float)) or (kind is int and not isinstance(v, int)):
        raise CorruptStoreError(f"keyframe field {key} is not a number")
    if not math.isfinite(v):
        raise CorruptStoreError(f"keyframe field {key} is not finite")
    return kind(v)


def _kf_from_dict(d: Any) -> Keyframe:
    if not isinstance(d, dict):
        raise CorruptStoreError("keyframe is not a map")
    try:
        desc = d["descriptor"]
        if not isinstance(desc, bytes) or len(desc) % 4:
            raise CorruptStoreError("keyframe descriptor is not float32 bytes")
        descriptor = np.frombuffer(desc, dtype="<f4").astype(np.float32)
        if not np.isfinite(descriptor).all():
            raise CorruptStoreError("keyframe descriptor is not finite")
        anchor = d["anchor"]
        if not (isinstance(anchor, list) and len(anchor) == 2 and all(isinstance(a, int) for a in anchor)):
            raise CorruptStoreError("keyframe anchor is not two ints")
        for key in ("prompt", "encoder", "frame_id"):
            if not isinstance(d[key], str):
                raise CorruptStoreError(f"keyframe field {key} is not a string")
        return Keyframe(
            seq=_number(d, "seq", int), stamp=_number(d, "stamp"),
            direction=np.array(_floats(d, "direction", 3)), position=np.array(_floats(d, "position", 3)),
            orientation=np.array(_floats(d, "orientation", 4)), descriptor=descriptor,
            score=_number(d, "score"), mu=_number(d, "mu"), sigma=_number(d, "sigma"), r=_number(d, "r"),
            level=_number(d, "level", int), anchor=(anchor[0], anchor[1]),
            prompt=d["prompt"], encoder=d["encoder"], frame_id=d["frame_id"],
        )
    except KeyError as exc:
        raise CorruptStoreError(f"keyframe lacks field {exc}") from None
    except ValueError as exc:  # Keyframe's own checks (zero direction, ...)
        if isinstance(exc, CorruptStoreError):
            raise
        raise CorruptStoreError(f"keyframe rejected: {exc}") from None


def encode_state(state: WindowState) -> bytes:
    seen = None
    if state.last_seen is not None:
        seen = [float(c) for c in state.last_seen[0]] + [float(state.last_seen[1])]
    track = None
    if state.track is not None:
        t = state.track
        track = {"start": float(t.start), "last_stamp": float(t.last_stamp), "last_bearing": float(t.last_bearing),
                 "status": t.status}
    body = msgpack.packb(
        {"prompt": state.prompt, "episode_id": state.episode_id,
         "keyframes": [_kf_to_dict(k) for k in state.keyframes], "last_seen": seen,
         "provisional": [{"track_start": float(s), "keyframe": _kf_to_dict(k)} for s, k in state.provisional],
         "track": track},
        use_bin_type=True,
    )
    return msgpack.packb([FORMAT, VERSION, body, zlib.crc32(body)], use_bin_type=True)


def decode_state(data: bytes) -> WindowState:
    """Bytes -> WindowState, or CorruptStoreError with a short reason."""
    try:
        outer = msgpack.unpackb(data, raw=False)
    except Exception as exc:
        raise CorruptStoreError(f"not msgpack: {type(exc).__name__}") from None
    if not (isinstance(outer, list) and len(outer) == 4):
        raise CorruptStoreError("envelope is not [format, version, body, crc]")
    fmt, version, body, crc = outer
    if fmt != FORMAT:
        raise CorruptStoreError(f"foreign format {fmt!r}")
    if version != VERSION:
        raise CorruptStoreError(f"version {version!r}, this build reads {VERSION}")
    if not isinstance(body, bytes) or not isinstance(crc, int) or zlib.crc32(body) != crc:
        raise CorruptStoreError("checksum mismatch")
    try:
        inner = msgpack.unpackb(body, raw=False)
    except Exception as exc:
        raise CorruptStoreError(f"body not msgpack: {type(exc).__name__}") from None
    if not isinstance(inner, dict) or not isinstance(inner.get("keyframes"), list):
        raise CorruptStoreError("body lacks a keyframe list")
    prompt, episode = inner.get("prompt", ""), inner.get("episode_id", "")
    if not isinstance(prompt, str) or not isinstance(episode, str):
        raise CorruptStoreError("prompt/episode_id are not strings")
    kfs = [_kf_from_dict(d) for d in inner["keyframes"]]
    if any(b.stamp < a.stamp for a, b in itertools.pairwise(kfs)):
        raise CorruptStoreError("keyframes are not in time order")
    seen = inner.get("last_seen")
    last_seen = None
    if seen is not None:
        v = _floats({"last_seen": seen}, "last_seen", 4)
        d = np.array(v[:3])
        if not 0.5 < float(np.linalg.norm(d)) < 1.5:
            raise CorruptStoreError("last_seen is not a unit direction")
        last_seen = (d / np.linalg.norm(d), v[3])
    provisional = _provisional_from(inner.get("provisional", []))
    return WindowState(prompt=prompt, episode_id=episode, keyframes=kfs, last_seen=last_seen,
                       provisional=provisional, track=_track_from(inner.get("track")))


def _provisional_from(rows: Any) -> list[tuple[float, Keyframe]]:
    if not isinstance(rows, list):
        raise CorruptStoreError("provisional keyframes are not a list")
    out = []
    for row in rows:
        if not isinstance(row, dict) or "keyframe" not in row or "track_start" not in row:
            raise CorruptStoreError("provisional keyframe is not {track_start, keyframe}")
        start, kf = _number(row, "track_start"), _kf_from_dict(row["keyframe"])
        if kf.stamp < start:
            raise CorruptStoreError("provisional keyframe older than its track")
        out.append((start, kf))
    if any(b[1].stamp < a[1].stamp for a, b in itertools.pairwise(out)):
        raise CorruptStoreError("provisional keyframes are not in time order")
    return out


def _track_from(d: Any) -> Track | None:
    if d is None:
        return None
    if not isinstance(d, dict):
        raise CorruptStoreError("track is not a map")
    try:
        status = d["status"]
        if status not in STATUSES:
            raise CorruptStoreError(f"track status {status!r} unknown")
        return Track(start=_number(d, "start"), last_stamp=_number(d, "last_stamp"),
                     last_bearing=_number(d, "last_bearing"), status=status)
    except KeyError as exc:
        raise CorruptStoreError(f"track lacks field {exc}") from None


class WindowStore:
    """One window file; `save` is atomic, `load` never raises."""

    def __init__(self, path: str | Path, *, fsync: bool = True) -> None:
        self.path = Path(path)
        self.fsync = fsync

    def _tmp_prefix(self) -> str:
        return f".{self.path.name}.tmp-"

    def remove_stale_temps(self) -> int:
        """Temp files a kill -9 left behind mid-write; they never replaced the real file."""
        n = 0
        if self.path.parent.is_dir():
            for p in self.path.parent.glob(self._tmp_prefix() + "*"):
                try:
                    p.unlink()
                    n += 1
                except OSError:
                    pass
        return n

    def save(self, state: WindowState) -> None:
        """Atomic replace. Raises OSError (disk full, read-only): the caller logs and counts it."""
        data = encode_state(state)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        tmp = self.path.with_name(f"{self._tmp_prefix()}{os.getpid()}")
        try:
            with open(tmp, "wb") as f:
                f.write(data)
                f.flush()
                if self.fsync:
                    os.fsync(f.fileno())
            os.replace(tmp, self.path)
        except BaseException:
            try:
                tmp.unlink()
            except OSError:
                pass
            raise
        if self.fsync:
            self._fsync_dir()

    def _fsync_dir(self) -> None:
        try:
            fd = os.open(self.path.parent, os.O_RDONLY)
        except OSError:
            return
        try:
            os.fsync(fd)
        except OSError:
            pass  # some filesystems refuse fsync on directories; the rename is still atomic
        finally:
            os.close(fd)

    def load(self) -> LoadResult:
        try:
            size = self.path.stat().st_size
        except FileNotFoundError:
            return LoadResult("missing")
        except OSError as exc:
            return LoadResult("corrupt", reason=f"cannot stat: {exc}")
        try:
            if size > MAX_FILE_BYTES:
                raise CorruptStoreError(f"file is {size} bytes, limit {MAX_FILE_BYTES}")
            state = decode_state(self.path.read_bytes())
            return LoadResult("ok", state=state)
        except (CorruptStoreError, OSError) as exc:
            reason = str(exc)
        return LoadResult("corrupt", reason=reason, quarantined_to=self.quarantine())

    def quarantine(self) -> Path | None:
        """Move the file aside as <name>.corrupt-<UTC timestamp>; None if it could not be moved."""
        stamp = dt.datetime.now(dt.UTC).strftime("%Y%m%dT%H%M%S.%fZ")
        target = self.path.with_name(f"{self.path.name}.corrupt-{stamp}")
        try:
            os.replace(self.path, target)
        except OSError:
            return None
        return target
