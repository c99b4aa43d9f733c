"""A cheap look inside a recorded payload: is it our envelope, of the stream's type and version,
and what is its stamp?

The recorder keeps the bytes exactly as they were on the bus whatever this says (a recording of a
bug must show the bug); the look only gives the MCAP publish time (the publisher's own `stamp`:
wall time on the robot, sim time in lockstep) and, for a payload that is not a message of its
stream, a short reason the recorder counts. Full pydantic validation is left out on purpose: it
would cost the recorder several milliseconds per image, and the services validate anyway.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import msgpack

from shared.codec import MAX_PAYLOAD_BYTES
from shared.streams import STREAMS


@dataclass(frozen=True)
class Look:
    stamp_ns: int | None  # the payload's stamp in ns, None where it has none
    seq: int | None       # the camera frame it belongs to (fields.seq, or clock's step), None where none
    problem: str | None   # why it is not a message of its stream, None when it looks like one


def look(stream: str, data: bytes) -> Look:
    """What a payload of `stream` says about itself, never raising."""
    if len(data) > MAX_PAYLOAD_BYTES:
        return Look(None, None, "payload too large")
    try:
        obj = msgpack.unpackb(data, raw=False, strict_map_key=False)
    except Exception:  # msgpack raises several unrelated types for bad input
        return Look(None, None, "not msgpack")
    if not (isinstance(obj, list) and len(obj) == 3 and isinstance(obj[0], str) and isinstance(obj[2], dict)):
        return Look(None, None, "bad envelope")
    name, version, fields = obj
    stamp = fields.get("stamp")
    ok = isinstance(stamp, (int, float)) and not isinstance(stamp, bool) and math.isfinite(stamp) \
        and 0 <= stamp < 9e9  # MCAP times are uint64 ns
    stamp_ns = round(stamp * 1e9) if ok else None
    seq = fields.get("seq", fields.get("step"))
    seq = seq if isinstance(seq, int) and not isinstance(seq, bool) else None
    spec = STREAMS.get(stream)
    if spec is None:
        return Look(stamp_ns, seq, "unknown stream")
    if name != spec.model.__name__:
        return Look(stamp_ns, seq, "wrong type")
    if version != getattr(spec.model, "SCHEMA_VERSION", 1):
        return Look(stamp_ns, seq, "schema version")
    return Look(stamp_ns, seq, None)


class SeqLess:
    """Tells a frame number from a seq left at its default: which streams never number their messages.

    Found in review: the Scout driver publishes odometry without setting seq, so every sample says
    seq 0 (the model's default) and was placed on camera frame 0 (all of them, in the view's `frame`
    timeline and in a lockstep plan's frame 0). A stream whose seq is 0 again with another stamp,
    and never anything else, does not number its messages: from then on its seq 0 means "none"
    (None), and the caller places the message by its stamp or arrival instead. A simulator
    re-sending frame 0 repeats its stamp too, and a numbered stream starting over (a second
    episode) has carried other seqs before: both keep their 0.
    """

    def __init__(self) -> None:
        self._first_zero: dict[str, float] = {}  # stream -> stamp of its first seq 0
        self._numbered: set[str] = set()         # streams that carried a seq other than 0
        self._seqless: set[str] = set()

    def seq(self, stream: str, seq: int | None, stamp: float | None) -> int | None:
        """`seq` as a frame number, or None where the stream leaves it at its default."""
        if seq is None or seq != 0:
            if seq is not None:
                self._numbered.add(stream)
            return seq
        if stream in self._seqless:
            return None
        first = self._first_zero.setdefault(stream, stamp)
        if stamp != first and stream not in self._numbered:
            self._seqless.add(stream)
            return None
        return 0
