"""The rmw_zenoh wire conventions as pure functions: data keys, the attachment, liveliness tokens.

Everything a ROS 2 node on rmw_zenoh needs to see before it will talk to us (rmw_zenoh docs/design.md
and rmw_zenoh_cpp/src/detail/liveliness_utils.cpp, attachment_helpers.cpp, qos.cpp, read for the
format):

- data key   `<domain>/<fully qualified name without its leading '/'>/<dds type>/<type hash>`;
- attachment exactly 33 bytes: int64 LE sequence number, int64 LE source timestamp (ns since the
  epoch), 0x10 (the GID's length) and the 16-byte GID; a ROS subscription drops a sample without it;
- tokens     `@ros2_lv/<domain>/<zid>/<nid>/<nid>/NN/<enclave>/<ns>/<node>` for a node and
  `@ros2_lv/<domain>/<zid>/<nid>/<eid>/MP|MS/<enclave>/<ns>/<node>/<topic>/<dds type>/<hash>/<qos>`
  for a publisher or subscription, names mangled ('/' -> '%'), QoS in rmw_zenoh's compact form
  where a field equal to rmw_zenoh's default is left empty.

No Zenoh here: the node declares what these functions build, and the tests compare them with the
examples of rmw_zenoh's design document character for character.
"""

from __future__ import annotations

import hashlib
import struct
from dataclasses import dataclass
from enum import IntEnum

from services.ros2_bridge import names

ADMIN_SPACE = "@ros2_lv"
ATTACHMENT_SIZE = 33
GID_SIZE = 16
_ATTACHMENT = struct.Struct("<qqB16s")


class Reliability(IntEnum):
    """rmw_qos_reliability_policy_e values (what the token carries)."""

    SYSTEM_DEFAULT = 0
    RELIABLE = 1
    BEST_EFFORT = 2


class Durability(IntEnum):
    """rmw_qos_durability_policy_e values."""

    SYSTEM_DEFAULT = 0
    TRANSIENT_LOCAL = 1
    VOLATILE = 2


class History(IntEnum):
    SYSTEM_DEFAULT = 0
    KEEP_LAST = 1
    KEEP_ALL = 2


@dataclass(frozen=True)
class RosQoS:
    """The QoS a topic is offered with. Deadline, lifespan and liveliness stay at rmw_zenoh's defaults
    (infinite, automatic): rmw_zenoh implements none of them."""

    reliability: Reliability = Reliability.RELIABLE
    durability: Durability = Durability.VOLATILE
    history: History = History.KEEP_LAST
    depth: int = 10

    @property
    def transient_local(self) -> bool:
        return self.durability == Durability.TRANSIENT_LOCAL


# rmw_zenoh's default profile (qos.cpp): what a token leaves out.
RMW_ZENOH_DEFAULT = RosQoS(Reliability.RELIABLE, Durability.VOLATILE, History.KEEP_LAST, 42)


def qos_keyexpr(qos: RosQoS) -> str:
    """The compact QoS chunk: `<rel>:<dur>:<hist>,<depth>:<deadline s>,<ns>:<lifespan s>,<ns>:<liv>,<s>,<ns>`,
    each field empty where it equals rmw_zenoh's default (e.g. `::,10:,:,:,,` for reliable, volatile,
    keep-last 10)."""
    d = RMW_ZENOH_DEFAULT

    def field(value: int, default: int) -> str:
        return "" if value == default else str(int(value))

    return (f"{field(qos.reliability, d.reliability)}:{field(qos.durability, d.durability)}:"
            f"{field(qos.history, d.history)},{field(qos.depth, d.depth)}:,:,:,,")


def topic_key(domain: int, fq_name: str, dds_type: str, type_hash: str) -> str:
    """`0/scout/odom/nav_msgs::msg::dds_::Odometry_/RIHS01_…`: where a ROS 2 node puts and expects data."""
    return f"{int(domain)}/{names.strip_slashes(fq_name)}/{dds_type}/{type_hash}"


def gid(token: str) -> bytes:
    """A 16-byte entity GID derived from the entity's token, so it is stable for the entity's life and
    differs between entities. rmw_zenoh uses XXH3-128 of the same string; a ROS subscriber only shows
    the GID (message info, `ros2 topic info -v` computes its own from the token), so BLAKE2b-128,
    which the standard library has, serves the same purpose."""
    return hashlib.blake2b(token.encode(), digest_size=GID_SIZE).digest()


def attachment(seq: int, source_timestamp_ns: int, gid_bytes: bytes) -> bytes:
    """The 33-byte attachment every rmw_zenoh sample carries."""
    if len(gid_bytes) != GID_SIZE:
        raise ValueError(f"GID is {len(gid_bytes)} bytes, must be {GID_SIZE}")
    return _ATTACHMENT.pack(int(seq), int(source_timestamp_ns), GID_SIZE, gid_bytes)


class AttachmentError(ValueError):
    """A sample whose attachment rmw_zenoh would not accept; `kind` is the counted category."""

    def __init__(self, reason: str, kind: str) -> None:
        super().__init__(reason)
        self.reason = reason
        self.kind = kind


@dataclass(frozen=True)
class Attachment:
    seq: int
    source_timestamp_ns: int
    gid: bytes


def parse_attachment(data: bytes | None) -> Attachment:
    """The attachment of an incoming sample, or AttachmentError: missing, of the wrong size, or with
    a GID length other than 16 (what rmw_zenoh's deserializer would choke on)."""
    if data is None:
        raise AttachmentError("sample has no attachment (rmw_zenoh requires one)", "attachment missing")
    if len(data) != ATTACHMENT_SIZE:
        raise AttachmentError(f"attachment is {len(data)} bytes, rmw_zenoh's is {ATTACHMENT_SIZE}",
                              "attachment size")
    seq, ts, n, g = _ATTACHMENT.unpack(data)
    if n != GID_SIZE:
        raise AttachmentError(f"attachment GID length byte is {n}, expected {GID_SIZE}", "attachment gid")
    return Attachment(seq, ts, g)


@dataclass(frozen=True)
class NodeIdentity:
    """Who the bridge is in the ROS graph: domain, its Zenoh session id, node id, namespace, name."""

    domain: int
    zid: str
    namespace: str = "/"
    name: str = "ezreal_bridge"
    enclave: str = "/"
    nid: int = 0

    def _head(self, eid: int, kind: str) -> str:
        return (f"{ADMIN_SPACE}/{int(self.domain)}/{self.zid}/{self.nid}/{eid}/{kind}/"
                f"{names.mangle(self.enclave)}/{names.mangle(names.namespace(self.namespace))}/"
                f"{names.node_name(self.name)}")


def node_token(node: NodeIdentity) -> str:
    """The NN token: `ros2 node list` shows the bridge while it exists."""
    return node._head(node.nid, "NN")


def entity_token(node: NodeIdentity, eid: int, kind: str, fq_name: str, dds_type: str, type_hash: str,
                 qos: RosQoS) -> str:
    """An MP (publisher) or MS (subscription) token: what `ros2 topic list` and RViz's pickers see."""
    if kind not in ("MP", "MS"):
        raise ValueError(f"entity kind {kind!r} must be MP or MS")
    return (f"{node._head(eid, kind)}/{names.mangle(fq_name)}/{names.mangle(dds_type)}/"
            f"{names.mangle(type_hash)}/{qos_keyexpr(qos)}")


def graph_pattern(domain: int) -> str:
    """Every token of a domain (`@ros2_lv` is a verbatim chunk: only an explicit prefix matches it)."""
    return f"{ADMIN_SPACE}/{int(domain)}/**"
