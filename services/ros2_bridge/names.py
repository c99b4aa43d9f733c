"""ROS 2 names as rmw_zenoh writes them: resolution against a namespace, mangling, DDS type names.

Pure string functions, because every key and liveliness token the bridge declares is built from them
and a one-character slip (a leading '/', a '%' too many) makes a topic invisible to ROS tools without
any error on either side.
"""

from __future__ import annotations

import re

# A ROS name token: letters, digits and '_', not starting with a digit (design.ros2.org topic names).
# Always fullmatch: "$" also matches before a final newline, so "odom\n" would pass as a token.
_TOKEN = re.compile(r"[A-Za-z_][A-Za-z0-9_]*")


class RosNameError(ValueError):
    """A topic, namespace or node name ROS 2 would refuse."""


def _check_tokens(kind: str, name: str, parts: list[str]) -> None:
    for part in parts:
        if not _TOKEN.fullmatch(part):
            raise RosNameError(f"{kind} {name!r}: {part!r} is not a ROS name token (letters, digits, '_')")


def namespace(ns: str) -> str:
    """'scout', '/scout/', '/' -> '/scout', '/scout', '/' (absolute, no trailing slash)."""
    parts = [p for p in ns.strip().split("/") if p]
    _check_tokens("namespace", ns, parts)
    return "/" + "/".join(parts)


def ros_token(name: str) -> str:
    """A ROS name token for `name` (a robot name): itself when ROS accepts it, else derived from it.

    EZREAL names may hold '-' and start with a digit (shared/keys), ROS tokens may not, and the
    default namespace is the robot's name: without this, `scout-2` stopped the bridge at start
    over a namespace nobody set. Each run of characters ROS refuses becomes one '_' and '_' runs
    collapse (ROS names reserve '__'); leading and trailing '_' so made are dropped, because ROS
    tools hide every topic with a token starting with '_' (`ros2 topic list` would show nothing);
    a leading digit gets an 'r' ('3dog' -> 'r3dog'). Two robots can derive the same token
    ('scout-2', 'scout_2'): give one of them `ros2_bridge.namespace`."""
    if _TOKEN.fullmatch(name):
        return name
    token = re.sub(r"_{2,}", "_", re.sub(r"[^A-Za-z0-9_]+", "_", name)).strip("_")
    if not token:
        return "robot"
    return "r" + token if token[0].isdigit() else token


def node_name(name: str) -> str:
    if not _TOKEN.fullmatch(name):
        raise RosNameError(f"node name {name!r} must be letters, digits and '_'")
    return name


def resolve(topic: str, ns: str) -> str:
    """The fully qualified name: an absolute topic ('/tf') stays as it is, a relative one ('odom')
    goes under the namespace ('/scout/odom'), as rcl resolves names."""
    parts = [p for p in topic.split("/") if p]
    if not parts:
        raise RosNameError(f"topic {topic!r} names nothing")
    _check_tokens("topic", topic, parts)
    if topic.startswith("/"):
        return "/" + "/".join(parts)
    base = namespace(ns)
    return (base.rstrip("/") + "/" + "/".join(parts)) if base != "/" else "/" + "/".join(parts)


def strip_slashes(name: str) -> str:
    """'/scout/odom' -> 'scout/odom': the topic part of an rmw_zenoh data key."""
    return name.strip("/")


def mangle(name: str) -> str:
    """'/' -> '%' (liveliness tokens carry names as single key chunks); '/' alone becomes '%'."""
    return name.replace("/", "%")


def demangle(chunk: str) -> str:
    return chunk.replace("%", "/")


def dds_type(ros_type: str) -> str:
    """'nav_msgs/msg/Odometry' -> 'nav_msgs::msg::dds_::Odometry_', the name rmw_zenoh puts in keys."""
    parts = ros_type.split("/")
    if len(parts) != 3 or parts[1] not in ("msg", "srv", "action") or not all(parts):
        raise RosNameError(f"type {ros_type!r} is not package/msg/Name")
    return f"{parts[0]}::{parts[1]}::dds_::{parts[2]}_"


def ros_type(dds: str) -> str:
    """Inverse of dds_type: 'std_msgs::msg::dds_::String_' -> 'std_msgs/msg/String'."""
    parts = dds.split("::")
    if len(parts) != 4 or parts[2] != "dds_" or not parts[3].endswith("_") or len(parts[3]) < 2:
        raise RosNameError(f"{dds!r} is not a DDS type name pkg::msg::dds_::Name_")
    return f"{parts[0]}/{parts[1]}/{parts[3][:-1]}"
