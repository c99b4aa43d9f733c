"""The ROS 2 message definitions of one distribution: type hashes and CDR, from `rosbags`.

rosbags carries the standard message definitions of each distribution and computes their REP-2016
RIHS01 hashes, so nothing is hand-written. The hash is part of every rmw_zenoh key: a bridge built
for the wrong distribution publishes on keys a ROS node of another one never subscribes, which is
why the distribution is a setting. Humble predates type hashes; rmw_zenoh's Humble backport writes
`TypeHashNotSupported` in their place.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cache
from typing import Any

from rosbags.typesys import Stores, get_typestore

from services.ros2_bridge import names

DISTROS = {"humble": Stores.ROS2_HUMBLE, "jazzy": Stores.ROS2_JAZZY, "kilted": Stores.ROS2_KILTED}
NO_HASH = "TypeHashNotSupported"
# Incoming payloads above this are refused before CDR decoding (a Twist is 52 bytes, a prompt < 300).
MAX_INBOUND_BYTES = 64 * 1024


class CdrError(ValueError):
    """A payload that is not valid CDR of the expected type; `kind` is the counted category."""

    def __init__(self, reason: str, kind: str = "bad cdr") -> None:
        super().__init__(reason)
        self.reason = reason
        self.kind = kind


@dataclass
class TypeStore:
    """One distribution's types. `msg(type, **fields)` builds a message; `cdr` / `from_cdr` convert."""

    distro: str
    _store: Any = field(repr=False, default=None)

    def __post_init__(self) -> None:
        if self.distro not in DISTROS:
            raise ValueError(f"distro {self.distro!r}: known {', '.join(DISTROS)}")
        self._store = _store(self.distro)

    def type_hash(self, ros_type: str) -> str:
        if self.distro == "humble":
            return NO_HASH
        return self._store.hash_rihs01(ros_type)

    def cls(self, ros_type: str) -> Any:
        try:
            return self._store.types[ros_type]
        except KeyError:
            raise ValueError(f"{ros_type} is not a {self.distro} type") from None

    def msg(self, ros_type: str, **fields: Any) -> Any:
        return self.cls(ros_type)(**fields)

    def cdr(self, message: Any, ros_type: str) -> bytes:
        """Little-endian CDR with its 4-byte encapsulation header (00 01 00 00), as rmw_zenoh sends."""
        return bytes(self._store.serialize_cdr(message, ros_type))

    def from_cdr(self, data: bytes, ros_type: str, limit: int = MAX_INBOUND_BYTES) -> Any:
        """A message, or CdrError with the reason: oversized, a wrong header, too short, trailing bytes."""
        if len(data) > limit:
            raise CdrError(f"payload is {len(data)} bytes, limit {limit}", "payload too large")
        try:
            # rosbags checks the encapsulation header, every length, and that the payload ends where
            # the message does (up to CDR's final padding): trailing bytes are a size mismatch.
            return self._store.deserialize_cdr(data, ros_type)
        except Exception as exc:  # rosbags raises SerdeError, struct.error, UnicodeDecodeError, ...
            raise CdrError(f"not {ros_type} CDR: {str(exc)[:160]}") from None

    def dds(self, ros_type: str) -> str:
        return names.dds_type(ros_type)


@cache
def _store(distro: str) -> Any:
    return get_typestore(DISTROS[distro])
