"""The ROS 2 bridge under router-remote's TLS + ACL (issue 16): the real router CLI, every session
presenting one certificate, a ROS 2 node (`ros2` certificate) that finds the bridge through the
`@ros2_lv` tokens and reads odometry and the TRANSIENT_LOCAL map from it (the `@adv` cache keys are
verbatim chunks the ACL must spell out); the bridge cannot put our cmd_vel without the `ros2_teleop`
certificate, a ROS 2 node cannot reach ezreal/** at all, and the teleop bridge drives."""

from __future__ import annotations

import contextlib
import json
import time

import numpy as np
import pytest
import zenoh
from test_deploy_acl import ROBOT, client, key, secure_router

from ezreal.commands.bridge import tls_identity
from ezreal.commands.certs import generate
from ezreal.ops import tls
from services.ros2_bridge.config import Ros2BridgeConfig
from services.ros2_bridge.node import Ros2BridgeNode
from services.ros2_bridge.peer import Ros2Peer
from shared import messages as m
from shared.bus import Bus
from shared.codec import decode, encode
from shared.health import HealthCounters
from shared.testing import NodeThread, wait_for

pytestmark = pytest.mark.timeout(120)
IDENTITIES = ["router", "base_driver", "planner", "ros2_bridge", "ros2_teleop", "ros2"]


def timestamped_client(endpoint: str, certs, identity: str) -> zenoh.Session:
    """A TLS client with Zenoh timestamping, as `ezreal bridge ros2` opens its session."""
    conf = zenoh.Config()
    for k, v in {"mode": "client", "connect/endpoints": [endpoint], "listen/endpoints": [],
                 "scouting/multicast/enabled": False, "timestamping/enabled": True}.items():
        conf.insert_json5(k, json.dumps(v))
    tls.apply(conf, tls.tls_settings(certs, identity))
    return zenoh.open(conf)


def test_the_bridge_and_a_ros2_node_under_the_remote_acl(tmp_path):
    certs = tmp_path / "certs"
    generate(certs, identities=IDENTITIES)
    log = tmp_path / "router.log"
    opened: list[zenoh.Session] = []
    threads: list[NodeThread] = []
    peers: list[Ros2Peer] = []
    try:
        with secure_router(certs, log) as endpoint:
            def open_as(identity: str) -> zenoh.Session:
                s = client(endpoint, certs, identity)
                opened.append(s)
                return s

            def ros2_node(name: str) -> Ros2Peer:
                p = Ros2Peer(endpoint, name=name, tls=lambda conf: tls.apply(conf, tls.tls_settings(certs, "ros2")))
                peers.append(p)
                return p

            base = Bus(open_as("base_driver"), ROBOT, HealthCounters("base_driver", "test"))
            planner = Bus(open_as("planner"), ROBOT, HealthCounters("planner", "test"))
            cmds: list[m.Twist] = []
            base.session.declare_subscriber(key("cmd_vel"), lambda s: cmds.append(decode(s.payload.to_bytes(),
                                                                                           m.Twist)))

            # 1. the bridge without teleop (certificate ros2_bridge), with timestamping for the map cache
            bsession = timestamped_client(endpoint, certs, tls_identity(False))
            opened.append(bsession)
            node = Ros2BridgeNode(Ros2BridgeConfig())
            t = NodeThread(node, bsession, ROBOT)
            threads.append(t)
            t.start()
            assert wait_for(lambda: bool(getattr(node, "stats", {}).get("teleop")), 15), t.error
            grid_pub = planner.publisher("planner/grid")
            assert wait_for(grid_pub.has_subscribers, 10)
            grid = np.array([[-1, 0, 100], [0, 0, 0]], np.int8)
            grid_pub.put(m.OccupancyGrid(stamp=3.0, frame_id="odom", seq=1, resolution=0.5, origin=(0.0, 0.0),
                                         cells=grid))
            assert wait_for(lambda: node.stats["published"]["map"] == 1, 10)
            assert node.stats.get("transient_local", {}).get("map") == "cached", node.stats.get("transient_local")

            rviz = ros2_node("rviz2")  # a late joiner: the grid went out before it existed
            assert wait_for(lambda: f"/{ROBOT}/ezreal_bridge" in rviz.nodes(), 10), rviz.tokens()
            rx_map = rviz.subscribe(f"/{ROBOT}/map", depth=1)
            assert wait_for(lambda: len(rx_map.messages) == 1, 10), "no TRANSIENT_LOCAL history through the ACL"
            assert np.array_equal(np.asarray(rx_map.messages[0][0].data).reshape(2, 3), grid)
            rx_odom = rviz.subscribe(f"/{ROBOT}/odom")
            odom_pub = base.publisher("odom")
            assert wait_for(odom_pub.has_subscribers, 10)
            for i in range(3):
                odom_pub.put(m.Odometry(stamp=10.0 + i, frame_id="odom", seq=i, pose=m.Pose(position=(i, 0.0, 0.0))))
            assert wait_for(lambda: len(rx_odom.messages) == 3, 10)
            assert [msg.pose.pose.position.x for msg, *_ in rx_odom.messages] == [0.0, 1.0, 2.0]

            # A ROS 2 teleop reaches the bridge (which refuses: teleop off) but never ezreal/** itself.
            keyboard = ros2_node("teleop_twist_keyboard")
            pub = keyboard.publisher(f"/{ROBOT}/cmd_vel", "geometry_msgs/msg/Twist")
            assert wait_for(lambda: pub.pub.matching_status.matching, 10)
            for _ in range(3):
                pub.twist(0.4, 0.0)
            assert wait_for(lambda: node.stats["teleop"]["refused"].get("teleop disabled", 0) == 3, 10), node.stats
            keyboard.session.put(key("cmd_vel"), encode(m.Twist(linear=0.4, source="ros2")))
            bsession.put(key("cmd_vel"), encode(m.Twist(linear=0.4, source="bridge")))
            time.sleep(0.5)
            assert cmds == []
            t.stop()
            bsession.close()
            opened.remove(bsession)

            # 2. the bridge with teleop holds the ros2_teleop certificate: ROS 2 cmd_vel drives.
            tsession = timestamped_client(endpoint, certs, tls_identity(True))
            opened.append(tsession)
            tnode = Ros2BridgeNode(Ros2BridgeConfig.model_validate({"teleop": {"enabled": True}}))
            t2 = NodeThread(tnode, tsession, ROBOT)
            threads.append(t2)
            t2.start()
            assert wait_for(lambda: bool(getattr(tnode, "stats", {}).get("teleop")), 15), t2.error
            assert tnode.stats["teleop"]["lease"] == "held"
            assert wait_for(lambda: pub.pub.matching_status.matching, 10)
            pub.twist(0.3, -0.2)
            assert wait_for(lambda: len(cmds) == 1, 10), tnode.stats
            assert (cmds[0].linear, cmds[0].angular, cmds[0].source) == (0.3, -0.2, "ros2_teleop")
            time.sleep(0.3)
        router_log = log.read_text(errors="replace")
    finally:
        for p in peers:
            with contextlib.suppress(Exception):
                p.close()
        for th in threads:
            th.stop()
        for s in reversed(opened):
            with contextlib.suppress(Exception):
                s.close()

    for line in (f"DENIED Put (ingress) on ezreal/{ROBOT}/cmd_vel from cn=ros2",
                 f"DENIED Put (ingress) on ezreal/{ROBOT}/cmd_vel from cn=ros2_bridge"):
        assert line in router_log, f"{line!r} not in router log:\n{router_log[-4000:]}"
    # Everything else the bridge and the ROS 2 nodes did passed: their only refusals are those puts.
    denied = [ln for ln in router_log.splitlines() if "DENIED" in ln and "cn=ros2" in ln]
    assert all("ezreal/acltest/cmd_vel" in ln for ln in denied), denied
