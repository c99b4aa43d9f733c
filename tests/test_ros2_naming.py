"""ROS names the bridge derives or accepts (services/ros2_bridge/names.py, config.py): a robot
name ROS would refuse gets a namespace derived from it, an invalid namespace the user set is an
error naming `ros2_bridge.namespace`, and a frame prefix tf2 would refuse is an error at start."""

from __future__ import annotations

import pytest

from services.ros2_bridge import names
from services.ros2_bridge.config import Ros2BridgeConfig, ros2_bridge_config
from shared import keys
from shared.config import ConfigError

pytestmark = pytest.mark.timeout(10)


@pytest.mark.parametrize(("robot", "token"), [
    ("scout", "scout"),
    ("_scout", "_scout"),       # already a valid token: kept as it is
    ("scout-2", "scout_2"),
    ("scout--2", "scout_2"),    # no '__': ROS reserves repeated underscores
    ("a-_b", "a_b"),
    ("3dog", "r3dog"),          # a token must not start with a digit
    ("-scout", "scout"),        # nor with '_' from a '-': ROS tools hide such topics
    ("-3dog", "r3dog"),
    ("scout-", "scout"),
    ("---", "robot"),
])
def test_ros_token_from_any_robot_name_keys_accepts(robot, token):
    keys.stream(robot, "odom")  # a name EZREAL accepts
    assert names.ros_token(robot) == token
    assert names.namespace(token) == "/" + token  # and one ROS accepts


@pytest.mark.parametrize(("robot", "namespace"), [("scout-2", "/scout_2"), ("3dog", "/r3dog"), ("scout", "/scout")])
def test_default_namespace_is_derived_from_the_robot(robot, namespace):
    assert Ros2BridgeConfig().resolved_namespace(robot) == namespace


def test_an_explicit_namespace_wins_and_is_not_rewritten():
    cfg = ros2_bridge_config({"ros2_bridge": {"namespace": "/fleet/scout_2"}})
    assert cfg.resolved_namespace("scout-2") == "/fleet/scout_2"


@pytest.mark.parametrize("ns", ["scout-2", "/fleet/3dog", "a b"])
def test_an_explicit_invalid_namespace_is_an_error_naming_the_field(ns):
    with pytest.raises(ConfigError, match=r"ros2_bridge\.namespace"):
        ros2_bridge_config({"ros2_bridge": {"namespace": ns}})


@pytest.mark.parametrize("prefix", ["/scout/", "/", "//scout/"])
def test_a_frame_prefix_with_a_leading_slash_is_refused(prefix):
    """tf2 refuses frame ids that start with '/': every transform would be dropped by listeners."""
    with pytest.raises(ConfigError, match=r"ros2_bridge\.frame_prefix.*'/'"):
        ros2_bridge_config({"ros2_bridge": {"frame_prefix": prefix}})


@pytest.mark.parametrize("prefix", ["", "scout/", "scout_", "fleet/scout/"])
def test_frame_prefixes_tf2_accepts_still_pass(prefix):
    assert ros2_bridge_config({"ros2_bridge": {"frame_prefix": prefix}}).frame_prefix == prefix


@pytest.mark.parametrize("bad", ["odom\n", "a\nb"])
def test_a_name_with_a_newline_is_not_a_token(bad):
    """`$` also matches before a final newline: a token check must match the whole string."""
    with pytest.raises(names.RosNameError):
        names.resolve(bad, "/scout")
    with pytest.raises(names.RosNameError):
        names.node_name(bad)
