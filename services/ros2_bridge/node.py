"""The ROS 2 bridge's thin Zenoh node: generated from table.py, every decision in the pure modules.

Out: each enabled route subscribes our stream (frames latest-only, the rest every message in order),
converts (convert.py), serializes CDR (typestore.py) and puts it on the rmw_zenoh key with the
33-byte attachment (rmw.py); its MP token is declared beside the publisher, and the node's NN token
first, so `ros2 node list / topic list` and RViz see the bridge for exactly as long as it publishes.
A route that reads the robot's pose (heading: its arrow stands at the robot) gets odom subscribed
even with the odom and tf routes off, read into Context.odom and republished nowhere.
TRANSIENT_LOCAL routes (map, tf_static) use zenoh-ext's AdvancedPublisher with a cache of the QoS
depth and publisher detection, which is what rmw_zenoh's TRANSIENT_LOCAL subscriptions query for a
late joiner; it needs timestamping on the session (`ezreal bridge ros2` turns it on). Without it the
route falls back to a plain publisher and health says so (extra ros2.transient_local).

In (only what is enabled): a subscriber on the rmw_zenoh key of the ROS topic hands each raw sample
to the loop; the loop checks the attachment (missing, wrong size, a repeated or older sequence number
of the same publisher), decodes the CDR, converts, and for cmd_vel asks the teleop gate (teleop.py):
forwarded as our cmd_vel with source "ros2_teleop", or refused and counted by reason. A malformed
sample is counted in health decode_errors (stream "ros2/<route>", by reason) and dropped; nothing a
ROS node sends can stop the bridge.
"""

from __future__ import annotations

import threading
import time
from collections import deque
from dataclasses import dataclass, field
from typing import Any, ClassVar

import zenoh
import zenoh.ext

from services.ros2_bridge import names, rmw
from services.ros2_bridge.config import Ros2BridgeConfig
from services.ros2_bridge.convert import TELEOP_SOURCE, Context, InboundError
from services.ros2_bridge.table import OUTBOUND, Inbound, Outbound, inbound
from services.ros2_bridge.teleop import TeleopGate
from services.ros2_bridge.typestore import CdrError, TypeStore
from shared import keys
from shared import messages as m
from shared.log import RateLimitedLog
from shared.runner import Node, NodeContext, RoleTaken, claim_role

TELEOP_LEASE_ROLE = "teleop"
MAX_PENDING = 256          # raw inbound samples waiting for the loop; older ones are dropped
MAX_PUBLISHERS_TRACKED = 64
POSE_STREAM = "odom"       # the stream whose newest message is Context.odom (routes with reads_odom)


@dataclass
class _Out:
    route: Outbound
    fq: str
    key: str
    gid: bytes
    pub: Any
    cached: bool
    seq: int = 0
    last_change: Any = None


@dataclass
class _In:
    route: Inbound
    fq: str
    key: str
    pending: deque = field(default_factory=lambda: deque(maxlen=MAX_PENDING))


def _zenoh_reliability(qos: rmw.RosQoS) -> zenoh.Reliability:
    return zenoh.Reliability.RELIABLE if qos.reliability != rmw.Reliability.BEST_EFFORT else \
        zenoh.Reliability.BEST_EFFORT


class Ros2BridgeNode(Node):
    role: ClassVar[str] = "ros2_bridge"
    impl: ClassVar[str] = "rmw_zenoh"

    def __init__(self, cfg: Ros2BridgeConfig, *, saliency_scale: tuple[float, ...] | None = None) -> None:
        """`saliency_scale`: the saliency image's full scale per level (convert.fused_full_scale of
        the perception config in use); None = perception.fusion's defaults."""
        self.cfg = cfg
        self.saliency_scale = saliency_scale
        self.period_s = cfg.period_s
        self._declared: list[Any] = []
        self._lock = threading.Lock()

    # --- setup ------------------------------------------------------------------------------------

    def setup(self, ctx: NodeContext) -> None:
        self.ctx = ctx
        self._rlog = RateLimitedLog(ctx.log)
        cfg = self.cfg
        session = ctx.bus.session
        self.ts = TypeStore(cfg.distro)
        self.namespace = cfg.resolved_namespace(ctx.robot)
        if not cfg.namespace and names.ros_token(ctx.robot) != ctx.robot:
            ctx.log.info("robot name %r is not a ROS name; ROS 2 namespace %s (set ros2_bridge.namespace to "
                         "choose another)", ctx.robot, self.namespace)
        self.identity = rmw.NodeIdentity(domain=cfg.domain, zid=str(session.info.zid()),
                                         namespace=self.namespace, name=cfg.node_name)
        self.conv = Context(frame_prefix=cfg.frame_prefix, jpeg_quality=cfg.jpeg_quality)
        if self.saliency_scale is not None:
            self.conv.saliency_scale = tuple(self.saliency_scale)
        self._eid = 0
        self.stats: dict[str, Any] = {
            "domain": cfg.domain, "distro": cfg.distro, "namespace": self.namespace, "node": cfg.node_name,
            "published": {}, "convert_errors": {}, "transient_local": {}, "received": {}, "teleop": {},
        }
        ctx.health.extra["ros2"] = self.stats
        self._declare(session.liveliness().declare_token(rmw.node_token(self.identity)))

        self.outs: dict[str, list[_Out]] = {}
        for route in OUTBOUND:
            if not cfg.routes.get(route.name, True):
                continue
            if route.name == "image" and cfg.image_stream != route.stream:
                route = Outbound(**{**route.__dict__, "stream": cfg.image_stream})
            self.outs.setdefault(route.stream, []).append(self._publisher(route))
        for name in [r.route.name for rs in self.outs.values() for r in rs]:
            self.stats["published"][name] = 0
            self.stats["convert_errors"][name] = 0
        self.inboxes = {}
        if any(o.route.reads_odom for rs in self.outs.values() for o in rs) and POSE_STREAM not in self.outs:
            # The pose only, republished nowhere: with routes odom and tf off the heading arrow would
            # otherwise stand at the odom origin. Latest-only: only the newest pose is read.
            self.inboxes[POSE_STREAM] = ctx.bus.subscribe(POSE_STREAM, depth=1)
        # The pose stream first: a step then applies a pose before the routes that read it.
        for stream, routes in sorted(self.outs.items(), key=lambda kv: kv[0] != POSE_STREAM):
            latest = all(o.route.latest_only for o in routes)
            self.inboxes[stream] = ctx.bus.subscribe(stream, depth=1 if latest else 64)

        self.gate = TeleopGate(cfg.teleop.enabled, cfg.teleop.max_linear, cfg.teleop.max_angular)
        self.ins: list[_In] = []
        self.pub_cmd = self.pub_goal = None
        self._last_forward = -1e9
        self._last_seq: dict[bytes, int] = {}
        for route in inbound(cfg.teleop.type):
            enabled = cfg.teleop.enabled if route.name == "cmd_vel" else cfg.goal.enabled
            if route.name == "cmd_vel":
                # Declared even when disabled: the refusals are counted, so a user whose joystick
                # does nothing sees why in `ezreal status`.
                route = Inbound(**{**route.__dict__, "topic": cfg.teleop.topic})
            elif not enabled:
                continue
            else:
                route = Inbound(**{**route.__dict__, "topic": cfg.goal.topic})
            self.ins.append(self._subscriber(route))
        if cfg.teleop.enabled:
            self.pub_cmd = ctx.bus.publisher("cmd_vel")
            try:
                self._declare(claim_role(session, ctx.robot, TELEOP_LEASE_ROLE, "ros2"))
            except RoleTaken as exc:
                self.gate.lease_refused = str(exc)
                ctx.log.error("teleop refused: %s", exc)
            self._declare(session.liveliness().declare_subscriber(
                keys.alive_pattern(ctx.robot, "planner"), self._on_planner, history=True))
        if cfg.goal.enabled:
            self.pub_goal = ctx.bus.publisher("goal")
        self.stats["teleop"] = self.gate.snapshot()
        ctx.log.info("ROS 2 bridge: domain %d, %s, namespace %s, %d topics out, %d in", cfg.domain, cfg.distro,
                     self.namespace, sum(len(v) for v in self.outs.values()), len(self.ins))

    def _declare(self, entity: Any) -> Any:
        self._declared.append(entity)
        return entity

    def _next_eid(self) -> int:
        self._eid += 1
        return self._eid

    def _publisher(self, route: Outbound) -> _Out:
        session = self.ctx.bus.session
        fq = names.resolve(route.topic, self.namespace)
        dds, h = names.dds_type(route.ros_type), self.ts.type_hash(route.ros_type)
        key = rmw.topic_key(self.cfg.domain, fq, dds, h)
        token = rmw.entity_token(self.identity, self._next_eid(), "MP", fq, dds, h, route.qos)
        opts = dict(reliability=_zenoh_reliability(route.qos), congestion_control=zenoh.CongestionControl.DROP)
        pub, cached = None, False
        if route.qos.transient_local:
            try:
                pub = zenoh.ext.declare_advanced_publisher(
                    session, key, cache=zenoh.ext.CacheConfig(max_samples=route.qos.depth),
                    publisher_detection=True, **opts)
                cached = True
                self.stats["transient_local"][route.name] = "cached"
            except Exception as exc:  # no timestamping on this session: a plain, volatile publisher
                self.stats["transient_local"][route.name] = f"unavailable: {str(exc)[:120]}"
                self.ctx.log.warning("%s: no TRANSIENT_LOCAL cache (%s); late joiners wait for the next one",
                                     fq, str(exc)[:120])
        if pub is None:
            pub = session.declare_publisher(key, **opts)
        self._declare(pub)
        self._declare(session.liveliness().declare_token(token))
        return _Out(route, fq, key, rmw.gid(token), pub, cached)

    def _subscriber(self, route: Inbound) -> _In:
        session = self.ctx.bus.session
        fq = names.resolve(route.topic, self.namespace)
        dds, h = names.dds_type(route.ros_type), self.ts.type_hash(route.ros_type)
        entry = _In(route, fq, rmw.topic_key(self.cfg.domain, fq, dds, h))
        self.ctx.bus.count_errors_of(f"ros2/{route.name}")
        self.stats["received"][route.name] = 0

        def on_sample(sample: zenoh.Sample) -> None:
            att = sample.attachment
            entry.pending.append((sample.payload.to_bytes(), None if att is None else att.to_bytes()))
            self.ctx.bus.wake()

        self._declare(session.declare_subscriber(entry.key, on_sample))
        self._declare(session.liveliness().declare_token(
            rmw.entity_token(self.identity, self._next_eid(), "MS", fq, dds, h, route.qos)))
        return entry

    def _on_planner(self, sample: zenoh.Sample) -> None:
        with self._lock:
            self.gate.planner(str(sample.key_expr), sample.kind == zenoh.SampleKind.PUT)
        self.ctx.bus.wake()

    # --- loop -------------------------------------------------------------------------------------

    def step(self) -> None:
        for stream, inbox in self.inboxes.items():
            routes = self.outs.get(stream, [])  # none: odometry read only for the pose (setup)
            msgs = inbox.drain() if not all(o.route.latest_only for o in routes) else [inbox.take()]
            for msg in msgs:
                if msg is None:
                    continue
                if stream == POSE_STREAM:
                    self.conv.odom = msg
                for out in routes:
                    self._publish(out, msg)
        for entry in self.ins:
            while entry.pending:
                payload, att = entry.pending.popleft()
                self._inbound(entry, payload, att)
        with self._lock:
            self.stats["teleop"] = self.gate.snapshot()

    def _publish(self, out: _Out, msg: Any) -> None:
        name = out.route.name
        try:
            if out.route.change_key is not None:
                k = out.route.change_key(msg)
                if k == out.last_change:
                    return
                out.last_change = k
            ros = out.route.convert(self.ts, msg, self.conv)
            if ros is None:
                return
            data = self.ts.cdr(ros, out.route.ros_type)
        except Exception as exc:  # one bad message must not stop the route
            self.stats["convert_errors"][name] += 1
            self._rlog.warning(name, "cannot convert %s for %s: %r", out.route.stream, out.fq, exc)
            return
        out.seq += 1
        out.pub.put(data, attachment=rmw.attachment(out.seq, time.time_ns(), out.gid))
        self.stats["published"][name] += 1
        self.ctx.health.sent(f"ros2/{name}")  # `ezreal status` OUT and per-topic rates

    def _reject(self, entry: _In, kind: str, reason: str) -> None:
        self.ctx.bus.reject(f"ros2/{entry.route.name}", kind, f"{entry.fq}: {reason}")

    def _inbound(self, entry: _In, payload: bytes, att: bytes | None) -> None:
        try:
            a = rmw.parse_attachment(att)
        except rmw.AttachmentError as exc:
            return self._reject(entry, exc.kind, exc.reason)
        last = self._last_seq.get(a.gid)
        if last is not None and a.seq <= last:
            return self._reject(entry, "sequence", f"sequence number {a.seq} after {last} from the same publisher")
        if len(self._last_seq) >= MAX_PUBLISHERS_TRACKED and a.gid not in self._last_seq:
            self._last_seq.clear()
        self._last_seq[a.gid] = a.seq
        try:
            ros = self.ts.from_cdr(payload, entry.route.ros_type)
            ours = entry.route.convert(self.ts, ros, self.ctx.clock.now())
        except (CdrError, InboundError) as exc:
            return self._reject(entry, exc.kind, exc.reason)
        self.stats["received"][entry.route.name] += 1
        self.ctx.health.received(f"ros2/{entry.route.name}")
        if entry.route.name == "goal" and self.pub_goal is not None:
            self.pub_goal.put(ours)
            return
        if entry.route.name == "cmd_vel":
            with self._lock:
                d = self.gate.offer(ours.linear, ours.angular)
            if d.command is None:
                self._rlog.info(f"teleop:{d.reason}", "ROS 2 cmd_vel on %s refused: %s", entry.fq, d.reason)
                return
            if self.pub_cmd is not None:
                self.pub_cmd.put(ours.model_copy(update={"linear": d.command[0], "angular": d.command[1]}))
                self._last_forward = time.monotonic()
        return None

    def teardown(self) -> None:
        """A teleop that drove in the last second leaves the base a zero command, not its last one."""
        try:
            if self.pub_cmd is not None and time.monotonic() - self._last_forward < 1.0 \
                    and not self.gate.planner_holds_drive:
                self.pub_cmd.put(m.Twist(stamp=self.ctx.clock.now(), frame_id="base_link", source=TELEOP_SOURCE))
        except Exception:
            pass
        for d in reversed(self._declared):
            try:
                d.undeclare()
            except Exception:
                pass
        self._declared.clear()
