"""A second Zenoh session that behaves as one rmw_zenoh ROS 2 context (a node such as RViz or
teleop_twist_keyboard), for the bridge's tests and benchmark.

Written from rmw_zenoh's documented conventions, on purpose without services/ros2_bridge's key and
token helpers: a slip in those must show up as a peer that cannot find or read the bridge, not be
mirrored here. Like rmw_zenoh it is a peer connected to the router and listening on loopback, with
timestamping on; it learns the graph from `@ros2_lv/<domain>/**` liveliness tokens (history
included, as a late-starting `ros2 topic list` does), derives a topic's data key from the
publisher's MP token (so it subscribes on the type and hash the bridge announced), drops samples
without the 33-byte attachment exactly as an rmw_zenoh subscription does, and decodes CDR with
rosbags. Its own publications carry the attachment and an MP token.
"""

from __future__ import annotations

import json
import struct
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import zenoh
import zenoh.ext
from rosbags.typesys import Stores, get_typestore


@dataclass
class Endpoint:
    """One MP/MS token, split into its fields."""

    kind: str
    namespace: str
    node: str
    topic: str
    dds_type: str
    type_hash: str
    qos: str

    @property
    def ros_type(self) -> str:
        pkg, sub, _dds, name = self.dds_type.split("::")
        return f"{pkg}/{sub}/{name[:-1]}"

    @property
    def transient_local(self) -> bool:
        return self.qos.split(":")[1] == "1"


@dataclass
class Received:
    messages: list = field(default_factory=list)      # (decoded message, seq, source ns, arrival ns)
    dropped_no_attachment: int = 0
    lock: threading.Lock = field(default_factory=threading.Lock)


class Ros2Peer:
    def __init__(self, endpoint: str, domain: int = 0, name: str = "rviz2", namespace: str = "/",
                 tls: Callable[[zenoh.Config], None] | None = None) -> None:
        """`tls` (a function completing the config with certificates) makes it a client of a TLS
        router, as a ROS 2 node holding the `ros2` certificate would be under router-remote."""
        conf = zenoh.Config()
        listen = [] if tls is not None else ["tcp/127.0.0.1:0"]
        for k, v in (("mode", "client" if tls is not None else "peer"), ("connect/endpoints", [endpoint]),
                     ("listen/endpoints", listen), ("scouting/multicast/enabled", False),
                     ("timestamping/enabled", True)):
            conf.insert_json5(k, json.dumps(v))
        if tls is not None:
            tls(conf)
        self.session = zenoh.open(conf)
        self.domain = domain
        self.zid = str(self.session.info.zid())
        self.name = name
        self.ns = "%" if namespace == "/" else namespace.replace("/", "%")
        self.store = get_typestore(Stores.ROS2_JAZZY)
        self._graph: set[str] = set()
        self._glock = threading.Lock()
        self._declared: list[Any] = []
        self._eid = 0
        self._graph_sub = self.session.liveliness().declare_subscriber(
            f"@ros2_lv/{domain}/**", self._on_token, history=True)
        self._declare(self.session.liveliness().declare_token(
            f"@ros2_lv/{domain}/{self.zid}/0/0/NN/%/{self.ns}/{name}"))

    def _declare(self, x: Any) -> Any:
        self._declared.append(x)
        return x

    def _on_token(self, sample: zenoh.Sample) -> None:
        with self._glock:
            if sample.kind == zenoh.SampleKind.PUT:
                self._graph.add(str(sample.key_expr))
            else:
                self._graph.discard(str(sample.key_expr))

    # --- graph ------------------------------------------------------------------------------------

    def tokens(self) -> list[str]:
        with self._glock:
            return sorted(self._graph)

    def endpoints(self, kind: str = "MP") -> list[Endpoint]:
        out = []
        for tok in self.tokens():
            p = tok.split("/")
            if len(p) == 13 and p[5] == kind:
                out.append(Endpoint(kind, p[7].replace("%", "/"), p[8], p[9].replace("%", "/"), p[10], p[11], p[12]))
        return out

    def nodes(self) -> list[str]:
        """`ros2 node list`: /<ns>/<name> of every NN token."""
        out = []
        for tok in self.tokens():
            p = tok.split("/")
            if len(p) == 9 and p[5] == "NN":
                ns = p[7].replace("%", "/")
                out.append(f"{ns.rstrip('/')}/{p[8]}")
        return sorted(out)

    def topic_list(self) -> dict[str, str]:
        """`ros2 topic list -t`: topic -> type of every publisher."""
        return {e.topic: e.ros_type for e in self.endpoints("MP")}

    def find(self, topic: str, timeout: float = 10.0) -> Endpoint:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            for e in self.endpoints("MP"):
                if e.topic == topic:
                    return e
            time.sleep(0.02)
        raise TimeoutError(f"no publisher of {topic} in the graph: {self.topic_list()}")

    # --- subscribe / publish ----------------------------------------------------------------------

    def subscribe(self, topic: str, timeout: float = 10.0, depth: int = 10) -> Received:
        """A subscription of `topic` at the type and hash its publisher announced."""
        e = self.find(topic, timeout)
        key = f"{self.domain}/{topic.strip('/')}/{e.dds_type}/{e.type_hash}"
        box = Received()

        def cb(sample: zenoh.Sample) -> None:
            arrival = time.time_ns()  # before decoding: a latency figure measures the wire and the bridge
            att = sample.attachment
            if att is None or len(att.to_bytes()) != 33:
                with box.lock:
                    box.dropped_no_attachment += 1
                return
            seq, src_ns, _n, _gid = struct.unpack("<qqB16s", att.to_bytes())
            msg = self.store.deserialize_cdr(sample.payload.to_bytes(), e.ros_type)
            with box.lock:
                box.messages.append((msg, seq, src_ns, arrival))

        if e.transient_local:  # rmw_zenoh: an AdvancedSubscriber asking late publishers for history
            sub = zenoh.ext.declare_advanced_subscriber(
                self.session, key, cb, history=zenoh.ext.HistoryConfig(detect_late_publishers=True, max_samples=depth),
                subscriber_detection=True)
        else:
            sub = self.session.declare_subscriber(key, cb)
        self._declare(sub)
        self._eid += 1
        self._declare(self.session.liveliness().declare_token(
            f"@ros2_lv/{self.domain}/{self.zid}/0/{self._eid + 10}/MS/%/{self.ns}/{self.name}/"
            f"{topic.replace('/', '%')}/{e.dds_type}/{e.type_hash}/::,{depth}:,:,:,,"))
        return box

    def publisher(self, topic: str, ros_type: str) -> Publisher:
        pkg, sub, name = ros_type.split("/")
        dds = f"{pkg}::{sub}::dds_::{name}_"
        h = self.store.hash_rihs01(ros_type)
        self._eid += 1
        token = (f"@ros2_lv/{self.domain}/{self.zid}/0/{self._eid + 10}/MP/%/{self.ns}/{self.name}/"
                 f"{topic.replace('/', '%')}/{dds}/{h}/::,10:,:,:,,")
        self._declare(self.session.liveliness().declare_token(token))
        pub = self._declare(self.session.declare_publisher(f"{self.domain}/{topic.strip('/')}/{dds}/{h}"))
        return Publisher(self, pub, ros_type, gid=(self._eid * 0x1111).to_bytes(16, "little"))

    def close(self) -> None:
        for d in reversed(self._declared):  # an AdvancedSubscriber must go before the session
            try:
                d.undeclare()
            except Exception:
                pass
        try:
            self._graph_sub.undeclare()
        except Exception:
            pass
        self.session.close()


@dataclass
class Publisher:
    peer: Ros2Peer
    pub: Any
    ros_type: str
    gid: bytes
    seq: int = 0

    def put(self, msg: Any, attachment: bool = True, payload: bytes | None = None) -> None:
        data = payload if payload is not None else bytes(self.peer.store.serialize_cdr(msg, self.ros_type))
        if not attachment:
            self.pub.put(data)
            return
        self.seq += 1
        self.pub.put(data, attachment=struct.pack("<qqB16s", self.seq, time.time_ns(), 16, self.gid))

    def twist(self, linear: float, angular: float, **kw: Any) -> None:
        V = self.peer.store.types["geometry_msgs/msg/Vector3"]
        T = self.peer.store.types["geometry_msgs/msg/Twist"]
        self.put(T(linear=V(x=linear, y=0.0, z=0.0), angular=V(x=0.0, y=0.0, z=angular)), **kw)
