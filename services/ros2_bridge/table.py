"""The bridge's one table: which of our streams becomes which ROS 2 topic, of which type, with which
QoS and through which converter, and which ROS 2 topics come in. The node is generated from it:
adding a mapping is one row here and one converter in convert.py.

Topic names follow rcl resolution: relative names ('odom') go under the bridge's namespace
(`/scout/odom`), absolute ones ('/tf') stay global, as RViz and tf2 expect.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from services.ros2_bridge import convert as cv
from services.ros2_bridge.rmw import Durability, Reliability, RosQoS

RELIABLE_10 = RosQoS(Reliability.RELIABLE, Durability.VOLATILE, depth=10)
TF = RosQoS(Reliability.RELIABLE, Durability.VOLATILE, depth=100)
# TRANSIENT_LOCAL, depth 1: a late joiner (RViz opened after the bridge) gets the last sample.
LATCHED = RosQoS(Reliability.RELIABLE, Durability.TRANSIENT_LOCAL, depth=1)
SENSOR = RosQoS(Reliability.BEST_EFFORT, Durability.VOLATILE, depth=5)


@dataclass(frozen=True)
class Outbound:
    name: str                      # the route's switch: ros2_bridge.routes.<name>
    stream: str                    # our stream
    topic: str                     # ROS 2 topic (relative: under the namespace)
    ros_type: str
    qos: RosQoS
    convert: Callable[..., Any]    # (TypeStore, our message, Context) -> ROS message | None
    latest_only: bool = False      # frames: only the newest is worth sending; the rest: every one
    change_key: Callable[[Any], Any] | None = None  # publish only when this key of the input changes
    # Its converter reads Context.odom (the robot's newest pose): the node then subscribes odom even
    # with the odom and tf routes off (a robot whose own driver already publishes them).
    reads_odom: bool = False


@dataclass(frozen=True)
class Inbound:
    name: str
    topic: str
    ros_type: str
    qos: RosQoS
    convert: Callable[..., Any]    # (TypeStore, ROS message, now) -> our message
    stream: str


def _camera_mount(info: Any) -> Any:
    return (info.frame_id, info.T_base_camera.position, info.T_base_camera.orientation)


OUTBOUND: tuple[Outbound, ...] = (
    Outbound("odom", "odom", "odom", "nav_msgs/msg/Odometry", RELIABLE_10, cv.odometry),
    Outbound("tf", "odom", "/tf", "tf2_msgs/msg/TFMessage", TF, cv.odom_tf),
    Outbound("tf_static", "camera/info", "/tf_static", "tf2_msgs/msg/TFMessage", LATCHED, cv.camera_tf_static,
             change_key=_camera_mount),
    Outbound("camera_info", "camera/info", "camera/camera_info", "sensor_msgs/msg/CameraInfo", RELIABLE_10,
             cv.camera_info),
    Outbound("image", "camera/rgb_jpeg", "camera/image_raw/compressed", "sensor_msgs/msg/CompressedImage", SENSOR,
             cv.compressed_image, latest_only=True),
    Outbound("depth", "camera/depth", "camera/depth/image_raw", "sensor_msgs/msg/Image", SENSOR, cv.depth_image,
             latest_only=True),
    Outbound("map", "planner/grid", "map", "nav_msgs/msg/OccupancyGrid", LATCHED, cv.occupancy_grid,
             latest_only=True),
    Outbound("path", "planner/state", "planner/path", "nav_msgs/msg/Path", RELIABLE_10, cv.path),
    Outbound("state", "planner/state", "planner/state", "std_msgs/msg/String", RELIABLE_10, cv.behaviour_state),
    Outbound("heading", "memory/heading", "memory/heading", "geometry_msgs/msg/PoseStamped", RELIABLE_10,
             cv.heading_pose, reads_odom=True),
    Outbound("saliency", "perception/saliency", "perception/saliency", "sensor_msgs/msg/Image", SENSOR,
             cv.saliency_image, latest_only=True),
    Outbound("clock", "clock", "/clock", "rosgraph_msgs/msg/Clock", RELIABLE_10, cv.clock),
)

CMD_VEL_TYPES = {"twist": "geometry_msgs/msg/Twist", "twist_stamped": "geometry_msgs/msg/TwistStamped"}


def inbound(cmd_vel_type: str = "twist") -> tuple[Inbound, ...]:
    return (
        Inbound("cmd_vel", "cmd_vel", CMD_VEL_TYPES[cmd_vel_type], RELIABLE_10, cv.twist_in, "cmd_vel"),
        Inbound("goal", "goal", "std_msgs/msg/String", RELIABLE_10, cv.goal_in, "goal"),
    )


ROUTE_NAMES = tuple(r.name for r in OUTBOUND)
