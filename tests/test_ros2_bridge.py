"""The must-show of issue 16, over real Zenoh on loopback: a second session acting as an rmw_zenoh
ROS 2 node (tests/ros2_peer.py) discovers the bridge through `@ros2_lv` tokens, receives samples on
the rmw_zenoh keys and decodes them with rosbags into the values we published (a TRANSIENT_LOCAL
map and tf_static included, for a late joiner); a cmd_vel it publishes reaches our cmd_vel only
with teleop enabled and never while a planner token exists; malformed samples are counted, never
fatal. At the end, setup/step on a mocked context (no network): which streams the node subscribes
for which routes (odometry for the heading arrow with the odom and tf routes off) and the namespace
it derives from a robot name ROS refuses."""

from __future__ import annotations

import inspect
import json
import logging
import math
import threading
from unittest.mock import MagicMock

import numpy as np
import pytest
import zenoh

from services.ros2_bridge.config import Ros2BridgeConfig
from services.ros2_bridge.node import Ros2BridgeNode
from services.ros2_bridge.peer import Ros2Peer
from services.ros2_bridge.table import OUTBOUND, ROUTE_NAMES
from shared import keys
from shared import messages as m
from shared.bus import Bus, Inbox
from shared.codec import decode
from shared.health import HealthCounters
from shared.runner import NodeContext
from shared.streams import get as get_stream
from shared.testing import NodeThread, session_config, wait_for

pytestmark = pytest.mark.timeout(60)
ROBOT = "test"


def start_bridge(graph, cfg: Ros2BridgeConfig) -> tuple[Ros2BridgeNode, NodeThread, zenoh.Session]:
    conf = session_config("client", [], [graph.endpoint])
    conf.insert_json5("timestamping/enabled", "true")  # as `ezreal bridge ros2` does
    session = zenoh.open(conf)
    node = Ros2BridgeNode(cfg)
    t = NodeThread(node, session, ROBOT)
    t.start()
    assert wait_for(lambda: "ros2" in node.ctx.health.extra if hasattr(node, "ctx") else False, 10), t.error
    assert wait_for(lambda: bool(node.stats.get("teleop")), 10)
    return node, t, session


def stop(t: NodeThread | None, session: zenoh.Session | None, *peers: Ros2Peer | None) -> None:
    for p in peers:
        if p is not None:
            p.close()
    if t is not None:
        t.stop()
    if session is not None:
        session.close()


def test_a_ros2_node_discovers_and_decodes_what_we_publish(graph):
    t = session = peer = None
    try:
        node, t, session = start_bridge(graph, Ros2BridgeConfig())
        bus = Bus(graph.session(), ROBOT, HealthCounters("test", "pub"))
        pubs = {s: bus.publisher(s) for s in ("odom", "camera/rgb_jpeg", "camera/depth", "planner/state",
                                              "memory/heading", "planner/grid", "camera/info",
                                              "perception/saliency")}
        # Published before any ROS node exists: only a TRANSIENT_LOCAL cache can give them to it.
        grid = np.array([[-1, 0, 100, 0], [0, 0, 0, 100], [100, -1, -1, 0]], np.int8)
        assert wait_for(lambda: pubs["planner/grid"].has_subscribers(), 10)
        pubs["planner/grid"].put(m.OccupancyGrid(stamp=7.0, frame_id="odom", seq=1, resolution=0.25,
                                                 origin=(-1.5, 2.0), cells=grid))
        q = (-0.5, 0.5, -0.5, 0.5)
        pubs["camera/info"].put(m.CameraInfo(stamp=7.0, frame_id="camera_optical", width=64, height=48,
                                             K=(50.0, 0, 32.0, 0, 50.0, 24.0, 0, 0, 1.0),
                                             T_base_camera=m.Pose(position=(0.25, 0.0, 0.55), orientation=q)))
        assert wait_for(lambda: node.stats["published"]["map"] == 1 and node.stats["published"]["tf_static"] == 1)

        peer = Ros2Peer(graph.endpoint, name="rviz2")
        assert wait_for(lambda: "/test/ezreal_bridge" in peer.nodes(), 10), peer.tokens()
        listed = peer.topic_list()
        assert wait_for(lambda: len(peer.topic_list()) >= 12, 10)
        listed = peer.topic_list()
        for topic, ros_type in {"/test/odom": "nav_msgs/msg/Odometry", "/tf": "tf2_msgs/msg/TFMessage",
                                "/tf_static": "tf2_msgs/msg/TFMessage", "/test/map": "nav_msgs/msg/OccupancyGrid",
                                "/test/camera/image_raw/compressed": "sensor_msgs/msg/CompressedImage",
                                "/test/camera/camera_info": "sensor_msgs/msg/CameraInfo",
                                "/test/camera/depth/image_raw": "sensor_msgs/msg/Image",
                                "/test/planner/path": "nav_msgs/msg/Path", "/test/planner/state": "std_msgs/msg/String",
                                "/test/memory/heading": "geometry_msgs/msg/PoseStamped",
                                "/test/perception/saliency": "sensor_msgs/msg/Image",
                                "/clock": "rosgraph_msgs/msg/Clock"}.items():
            assert listed.get(topic) == ros_type, (topic, listed)
        assert peer.find("/test/map").qos == ":1:,1:,:,:,,"
        # The bridge subscribes ROS cmd_vel (refusing it until teleop is enabled): an MS token.
        assert [e.topic for e in peer.endpoints("MS")] == ["/test/cmd_vel"]

        rx = {topic: peer.subscribe(topic) for topic in ("/test/odom", "/tf", "/test/camera/image_raw/compressed",
                                                          "/test/camera/depth/image_raw", "/test/planner/path",
                                                          "/test/planner/state", "/test/memory/heading",
                                                          "/test/perception/saliency")}
        rx_map = peer.subscribe("/test/map", depth=1)
        rx_static = peer.subscribe("/tf_static", depth=1)
        assert wait_for(lambda: len(rx_map.messages) == 1 and len(rx_static.messages) == 1, 10), \
            "late joiner got no TRANSIENT_LOCAL history"
        gmsg = rx_map.messages[0][0]
        assert (gmsg.info.width, gmsg.info.height, gmsg.info.origin.position.x) == (4, 3, -1.5)
        assert np.array_equal(np.asarray(gmsg.data).reshape(3, 4), grid)
        (st,) = rx_static.messages[0][0].transforms
        assert (st.child_frame_id, st.transform.translation.z, st.transform.rotation.x) == \
            ("camera_optical", 0.55, -0.5)

        assert wait_for(lambda: pubs["odom"].has_subscribers(), 10)
        for i in range(5):
            pubs["odom"].put(m.Odometry(stamp=100.0 + 0.02 * i, frame_id="odom", seq=i, linear=0.5, angular=0.1 * i,
                                        pose=m.Pose(position=(float(i), -1.0, 0.0),
                                                    orientation=(0.0, 0.0, math.sin(0.1), math.cos(0.1)))))
        # The heading arrow stands at the newest odometry: let all of it through first.
        assert wait_for(lambda: len(rx["/test/odom"].messages) == 5, 10)
        rgb = (np.arange(48 * 64 * 3) % 251).astype(np.uint8).reshape(48, 64, 3)
        jpeg = m.Image.from_array(rgb, seq=9, stamp=101.0, jpeg_quality=80)
        pubs["camera/rgb_jpeg"].put(jpeg)
        depth = np.linspace(0.5, 20.0, 48 * 64, dtype=np.float32).reshape(48, 64)
        depth[0, 0] = np.inf
        pubs["camera/depth"].put(m.DepthImage(stamp=101.0, frame_id="camera_optical", seq=9, depth=depth))
        pubs["planner/state"].put(m.PlannerState(stamp=101.5, frame_id="odom", seq=9, state="ACTIVE_SEARCH",
                                                 path=np.array([[0, 0], [2, 0], [2, 3]], np.float32)))
        pubs["memory/heading"].put(m.Heading(stamp=101.5, frame_id="odom", seq=9, source="fused",
                                             bearing_world=0.75, confidence=0.9))
        coarse = np.array([[0.0, 3.5, 7.0], [1.75, 0.0, 0.0]], np.float32)  # full scale 7 (fusion defaults)
        pubs["perception/saliency"].put(m.Saliency(stamp=101.0, seq=9, prompt="the water tower", levels=[
            m.LevelSaliency(rows=4, cols=6, raw=np.full((4, 6), 0.5, np.float32)),
            m.LevelSaliency(rows=2, cols=3, raw=np.zeros((2, 3), np.float32), fused=coarse)]))

        assert wait_for(lambda: all(rx[k].messages for k in rx) and len(rx["/test/odom"].messages) == 5, 10), \
            {k: len(v.messages) for k, v in rx.items()}
        odoms = [o for o, *_ in rx["/test/odom"].messages]
        assert [o.pose.pose.position.x for o in odoms] == [0.0, 1.0, 2.0, 3.0, 4.0]
        o = odoms[3]
        assert (o.header.stamp.sec, o.header.stamp.nanosec) == (100, 60_000_000)
        assert (o.header.frame_id, o.child_frame_id) == ("odom", "base_link")
        assert o.twist.twist.linear.x == 0.5 and o.twist.twist.angular.z == pytest.approx(0.3)
        assert o.pose.pose.orientation.z == pytest.approx(math.sin(0.1))
        seqs = [s for _, s, *_ in rx["/test/odom"].messages]
        assert seqs == sorted(seqs) and len(set(seqs)) == 5
        (tf,) = rx["/tf"].messages[-1][0].transforms
        assert (tf.header.frame_id, tf.child_frame_id, tf.transform.translation.x) == ("odom", "base_link", 4.0)
        ci = rx["/test/camera/image_raw/compressed"].messages[0][0]
        assert bytes(ci.data) == jpeg.data and ci.header.frame_id == "camera_optical"
        di = rx["/test/camera/depth/image_raw"].messages[0][0]
        back = np.frombuffer(bytes(di.data), "<f4").reshape(di.height, di.width)
        assert di.encoding == "32FC1" and np.isinf(back[0, 0]) and np.array_equal(back[1:], depth[1:])
        p = rx["/test/planner/path"].messages[0][0]
        assert [(q.pose.position.x, q.pose.position.y) for q in p.poses] == [(0, 0), (2, 0), (2, 3)]
        assert rx["/test/planner/state"].messages[0][0].data == "ACTIVE_SEARCH"
        sal = rx["/test/perception/saliency"].messages[0][0]  # two levels: the coarse one's bound is 4
        assert (sal.encoding, sal.height, sal.width, sal.header.frame_id) == ("mono8", 2, 3, "camera_optical")
        assert np.asarray(sal.data).reshape(2, 3).tolist() == [[0, 223, 255], [112, 0, 0]]
        h = rx["/test/memory/heading"].messages[0][0]
        assert h.pose.position.x == 4.0 and 2 * math.atan2(h.pose.orientation.z, h.pose.orientation.w) == \
            pytest.approx(0.75)
        assert all(v.dropped_no_attachment == 0 for v in (*rx.values(), rx_map, rx_static))
        # The bridge leaves the graph with its session: its tokens go.
        t.stop()
        t = None
        assert wait_for(lambda: "/test/ezreal_bridge" not in peer.nodes() and not peer.topic_list(), 10)
    finally:
        stop(t, session, peer)


def _base(graph) -> tuple[list[m.Twist], zenoh.Session]:
    """What the base driver would receive on cmd_vel."""
    s = graph.session()
    got: list[m.Twist] = []
    s.declare_subscriber(keys.stream(ROBOT, "cmd_vel"), lambda smp: got.append(decode(smp.payload.to_bytes(), m.Twist)))
    return got, s


def test_ros2_cmd_vel_drives_only_when_enabled_and_never_under_the_planner(graph):
    t = session = peer = None
    t2 = session2 = None
    try:
        got, other = _base(graph)
        # 1. teleop off (the default): the bridge receives and refuses.
        node, t, session = start_bridge(graph, Ros2BridgeConfig())
        peer = Ros2Peer(graph.endpoint, name="teleop_twist_keyboard", namespace="/")
        pub = peer.publisher("/test/cmd_vel", "geometry_msgs/msg/Twist")
        assert wait_for(lambda: pub.pub.matching_status.matching, 10)
        for _ in range(5):
            pub.twist(0.4, 0.2)
        assert wait_for(lambda: node.stats["teleop"]["refused"].get("teleop disabled", 0) == 5, 10), node.stats
        assert got == []
        t.stop()
        session.close()
        t = session = None

        # 2. teleop on, no planner: forwarded with its own source, clamped to teleop.max_linear.
        cfg = Ros2BridgeConfig.model_validate({"teleop": {"enabled": True, "max_linear": 0.5}})
        node, t2, session2 = start_bridge(graph, cfg)
        assert node.stats["teleop"]["lease"] == "held"
        assert wait_for(lambda: pub.pub.matching_status.matching, 10)
        pub.twist(0.3, -0.2)
        pub.twist(2.0, 0.0)
        assert wait_for(lambda: len(got) == 2, 10), node.stats
        assert [(c.linear, c.angular, c.source) for c in got] == [(0.3, -0.2, "ros2_teleop"), (0.5, 0.0, "ros2_teleop")]

        # 3. a planner appears (its runner's liveliness token): it holds the drive, nothing passes.
        token = other.liveliness().declare_token(keys.alive(ROBOT, "planner", "default"))
        assert wait_for(lambda: node.stats["teleop"]["planner_holds_drive"], 10)
        for _ in range(5):
            pub.twist(0.3, 0.0)
        assert wait_for(lambda: node.stats["teleop"]["refused"].get("planner holds the drive", 0) == 5, 10)
        assert len(got) == 2

        # 4. the planner gone: teleop drives again, with commands sent after it left.
        token.undeclare()
        assert wait_for(lambda: not node.stats["teleop"]["planner_holds_drive"], 10)
        pub.twist(0.1, 0.0)
        assert wait_for(lambda: len(got) == 3, 10) and got[-1].linear == 0.1

        # 5. malformed samples are refused with a reason and counted; the bridge keeps forwarding.
        errors = node.ctx.health.errors_by_reason
        pub.twist(0.2, 0.0, attachment=False)
        pub.put(None, payload=b"\x00\x01\x00\x00garbage")
        pub.pub.put(bytes(peer.store.serialize_cdr(
            peer.store.types["geometry_msgs/msg/Twist"](
                linear=peer.store.types["geometry_msgs/msg/Vector3"](x=0.2, y=0.0, z=0.0),
                angular=peer.store.types["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0)),
            "geometry_msgs/msg/Twist")), attachment=b"\x01" * 12)
        pub.seq -= 1  # a replayed sequence number
        pub.twist(0.2, 0.0)
        assert wait_for(lambda: sum(v for k, v in errors.items() if k.startswith("ros2/cmd_vel")) == 4, 10), errors
        assert {k.split(": ")[1] for k in errors if k.startswith("ros2/cmd_vel")} == \
            {"attachment missing", "bad cdr", "attachment size", "sequence"}
        pub.twist(0.15, 0.0)
        assert wait_for(lambda: len(got) == 4, 10) and got[-1].linear == 0.15
        assert t2.error is None and t2.thread.is_alive()
        health = json.loads(json.dumps(node.ctx.health.snapshot(0.0).extra, default=str))
        assert health["ros2"]["teleop"]["forwarded"] == 4

        # 6. a bridge stopping right after it drove leaves the base a zero command, not its last one.
        t2.stop()
        assert wait_for(lambda: len(got) == 5, 10)
        assert (got[-1].linear, got[-1].angular, got[-1].source) == (0.0, 0.0, "ros2_teleop")
    finally:
        stop(t, session, peer)
        stop(t2, session2)


def test_a_second_bridge_does_not_get_the_teleop_lease(graph):
    t1 = s1 = t2 = s2 = None
    try:
        cfg = Ros2BridgeConfig.model_validate({"teleop": {"enabled": True}})
        n1, t1, s1 = start_bridge(graph, cfg)
        # The role lease of ros2_bridge is exclusive too: the rival runs as another impl of the
        # bridge class, so only the teleop lease can stop it.
        class Rival(Ros2BridgeNode):
            impl = "rival"
            role = "ros2_bridge_b"
        n2 = Rival(cfg)
        conf = session_config("client", [], [graph.endpoint])
        conf.insert_json5("timestamping/enabled", "true")
        s2 = zenoh.open(conf)
        t2 = NodeThread(n2, s2, ROBOT)
        t2.start()
        assert wait_for(lambda: bool(getattr(n2, "stats", {}).get("teleop")), 10), t2.error
        assert n1.stats["teleop"]["lease"] == "held"
        assert "already served by teleop/ros2" in n2.stats["teleop"]["lease"]
        assert n2.gate.offer(0.1, 0.0).reason == "teleop lease held elsewhere"
    finally:
        stop(t2, s2)
        stop(t1, s1)


def test_a_ros2_goal_becomes_our_goal_only_when_enabled(graph):
    t = session = peer = None
    try:
        s = graph.session()
        goals: list[m.Goal] = []
        s.declare_subscriber(keys.stream(ROBOT, "goal"),
                             lambda smp: goals.append(decode(smp.payload.to_bytes(), m.Goal)))
        node, t, session = start_bridge(graph, Ros2BridgeConfig.model_validate({"goal": {"enabled": True}}))
        peer = Ros2Peer(graph.endpoint, name="operator")
        assert wait_for(lambda: "/test/goal" in [e.topic for e in peer.endpoints("MS")], 10)
        pub = peer.publisher("/test/goal", "std_msgs/msg/String")
        assert wait_for(lambda: pub.pub.matching_status.matching, 10)
        String = peer.store.types["std_msgs/msg/String"]
        pub.put(String(data="   "))
        pub.put(String(data=" red water tower "))
        assert wait_for(lambda: len(goals) == 1, 10)
        assert goals[0].prompt == "red water tower"
        assert wait_for(lambda: node.ctx.health.errors_by_reason.get("ros2/goal: blank prompt") == 1, 10)
    finally:
        stop(t, session, peer)


# --- setup/step on a mocked context (no network) -------------------------------------------------


class _FakeBus:
    """What Ros2BridgeNode.setup/step touch on ctx.bus, without a network: real inboxes (so take and
    drain behave as in a run), a mocked session that hands out a new recording publisher per key,
    and `feed`, which delivers a message the way the subscriber callback would, and only to a
    stream the node actually subscribed (a stream it did not subscribe is lost, as on a real bus)."""

    def __init__(self, robot: str) -> None:
        self.robot = robot
        self.health = HealthCounters("ros2_bridge", "rmw_zenoh")
        self.session = MagicMock()
        self.session.info.zid.return_value = "0123456789abcdef0123456789abcdef"
        self.session.declare_publisher.side_effect = lambda *a, **k: MagicMock()
        self.inboxes: dict[str, Inbox] = {}

    def subscribe(self, stream: str, *, depth: int = 1, on_message: object = None) -> Inbox:
        inbox: Inbox = Inbox(self, get_stream(stream), depth)  # type: ignore[arg-type]
        self.inboxes[stream] = inbox
        return inbox

    def feed(self, stream: str, msg: object) -> None:
        if stream in self.inboxes:
            self.inboxes[stream]._push(msg)

    def publisher(self, stream: str, *, lossless: bool = False) -> MagicMock:
        return MagicMock()

    def count_errors_of(self, stream: str) -> None:
        pass

    def reject(self, stream: str, kind: str, detail: str = "") -> None:
        pass

    def wake(self) -> None:
        pass


def _setup_offline(cfg: Ros2BridgeConfig, robot: str = ROBOT,
                   log: logging.Logger | None = None) -> tuple[Ros2BridgeNode, _FakeBus]:
    bus = _FakeBus(robot)
    ctx = NodeContext(bus=bus, clock=MagicMock(), health=bus.health,  # type: ignore[arg-type]
                      log=log or logging.getLogger("test.ros2_bridge"), robot=robot, stop=threading.Event())
    node = Ros2BridgeNode(cfg)
    node.setup(ctx)
    return node, bus


def _only(*routes: str) -> Ros2BridgeConfig:
    return Ros2BridgeConfig.model_validate({"routes": {r: r in routes for r in ROUTE_NAMES}})


def _odom(x: float, y: float, seq: int = 0) -> m.Odometry:
    return m.Odometry(stamp=10.0 + seq, frame_id="odom", seq=seq, pose=m.Pose(position=(x, y, 0.0)))


def _heading_sent(node: Ros2BridgeNode) -> list:
    (out,) = node.outs["memory/heading"]
    return [node.ts.from_cdr(c.args[0], "geometry_msgs/msg/PoseStamped") for c in out.pub.put.call_args_list]


@pytest.mark.timeout(20)
def test_heading_arrow_stands_at_the_robot_with_odom_and_tf_routes_off():
    """The robot's own ROS driver publishes odom and /tf (routes.odom and routes.tf off): the
    heading arrow still needs the pose, so the bridge reads odometry without republishing it."""
    node, bus = _setup_offline(_only("heading"))
    try:
        bus.feed("odom", _odom(3.0, -2.0, seq=1))
        bus.feed("memory/heading", m.Heading(stamp=11.5, frame_id="odom", seq=1, source="fused", bearing_world=0.5))
        node.step()
        (h,) = _heading_sent(node)
        assert (h.pose.position.x, h.pose.position.y) == (3.0, -2.0)
        assert 2 * math.atan2(h.pose.orientation.z, h.pose.orientation.w) == pytest.approx(0.5)
        # Read, not republished: no odom or tf topic, nothing counted for them.
        assert "odom" not in node.stats["published"] and "tf" not in node.stats["published"]
        assert [r.route.name for rs in node.outs.values() for r in rs] == ["heading"]
        # The newest pose wins, also when several arrived between two steps.
        bus.feed("odom", _odom(4.0, 1.0, seq=2))
        bus.feed("odom", _odom(5.0, 1.5, seq=3))
        bus.feed("memory/heading", m.Heading(stamp=13.5, frame_id="odom", seq=2, source="live", bearing_world=0.0))
        node.step()
        assert (_heading_sent(node)[-1].pose.position.x, _heading_sent(node)[-1].pose.position.y) == (5.0, 1.5)
    finally:
        node.teardown()


def test_every_converter_that_reads_the_pose_is_marked_in_the_table():
    """reads_odom is what makes the node subscribe odom for a route: a converter reading ctx.odom
    without it would place its output at the odom origin whenever the odom and tf routes are off."""
    for route in OUTBOUND:
        assert ("ctx.odom" in inspect.getsource(route.convert)) == route.reads_odom, route.name


@pytest.mark.timeout(20)
def test_no_route_reading_the_pose_means_no_odometry_subscription():
    node, bus = _setup_offline(_only("state", "path"))
    try:
        assert set(bus.inboxes) == {"planner/state"}
    finally:
        node.teardown()


@pytest.mark.timeout(20)
def test_odom_route_on_still_publishes_every_odometry_and_places_the_arrow():
    node, bus = _setup_offline(_only("odom", "heading"))
    try:
        for i in range(3):
            bus.feed("odom", _odom(float(i), 0.0, seq=i))
        bus.feed("memory/heading", m.Heading(stamp=20.0, frame_id="odom", seq=1, source="fused", bearing_world=0.1))
        node.step()
        assert node.stats["published"]["odom"] == 3
        assert _heading_sent(node)[-1].pose.position.x == 2.0
    finally:
        node.teardown()


@pytest.mark.timeout(20)
@pytest.mark.parametrize(("robot", "namespace"), [("scout-2", "/scout_2"), ("3dog", "/r3dog"), ("scout", "/scout")])
def test_a_robot_name_ros_refuses_gets_a_derived_namespace_not_a_crash(robot, namespace, caplog):
    """keys accepts '-' and a leading digit in robot names, ROS does not: with the default namespace
    the bridge derives one (and says which) instead of failing in setup over a field nobody set."""
    log = logging.getLogger("test.ros2_bridge.ns")
    with caplog.at_level(logging.INFO, logger=log.name):
        node, _ = _setup_offline(_only("heading"), robot=robot, log=log)
    try:
        assert node.namespace == namespace
        assert node.outs["memory/heading"][0].fq == f"{namespace}/memory/heading"
        assert namespace in caplog.text
        if robot != namespace[1:]:
            assert "ros2_bridge.namespace" in caplog.text  # how to choose another one
    finally:
        node.teardown()
