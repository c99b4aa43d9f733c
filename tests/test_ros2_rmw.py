"""rmw_zenoh conventions (services/ros2_bridge/names.py, rmw.py): known answers from rmw_zenoh's design
document (docs/design.md, the demo_nodes_cpp examples), character for character."""

from __future__ import annotations

import struct

import pytest

from services.ros2_bridge import names, rmw
from services.ros2_bridge.table import LATCHED, RELIABLE_10, SENSOR

STRING_HASH = "RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18"


def test_topic_keys_match_the_design_doc():
    dds = names.dds_type("std_msgs/msg/String")
    assert dds == "std_msgs::msg::dds_::String_"
    assert rmw.topic_key(0, names.resolve("chatter", "/"), dds, STRING_HASH) == \
        f"0/chatter/std_msgs::msg::dds_::String_/{STRING_HASH}"
    assert rmw.topic_key(0, names.resolve("chatter", "/robot1"), dds, STRING_HASH) == \
        f"0/robot1/chatter/std_msgs::msg::dds_::String_/{STRING_HASH}"


def test_node_and_publisher_tokens_match_the_design_doc():
    listener = rmw.NodeIdentity(domain=2, zid="aac3178e146ba6f1fc6e6a4085e77f21", namespace="/", name="listener")
    assert rmw.node_token(listener) == "@ros2_lv/2/aac3178e146ba6f1fc6e6a4085e77f21/0/0/NN/%/%/listener"
    talker = rmw.NodeIdentity(domain=2, zid="8b20917502ee955ac4476e0266340d5c", namespace="/", name="talker")
    tok = rmw.entity_token(talker, 10, "MP", "/chatter", "std_msgs::msg::dds_::String_", STRING_HASH,
                           rmw.RosQoS(depth=7))
    assert tok == ("@ros2_lv/2/8b20917502ee955ac4476e0266340d5c/0/10/MP/%/%/talker/%chatter/"
                   f"std_msgs::msg::dds_::String_/{STRING_HASH}/::,7:,:,:,,")
    sub = rmw.entity_token(listener, 10, "MS", "/chatter", "std_msgs::msg::dds_::String_", STRING_HASH,
                           rmw.RosQoS(depth=10))
    assert sub.endswith(f"/0/10/MS/%/%/listener/%chatter/std_msgs::msg::dds_::String_/{STRING_HASH}/::,10:,:,:,,")


def test_namespaced_tokens_mangle_every_slash():
    node = rmw.NodeIdentity(domain=0, zid="ab", namespace="/scout", name="ezreal_bridge")
    assert rmw.node_token(node) == "@ros2_lv/0/ab/0/0/NN/%/%scout/ezreal_bridge"
    tok = rmw.entity_token(node, 3, "MP", names.resolve("odom", "/scout"), "nav_msgs::msg::dds_::Odometry_", "H",
                           RELIABLE_10)
    assert tok == ("@ros2_lv/0/ab/0/3/MP/%/%scout/ezreal_bridge/%scout%odom/"
                   "nav_msgs::msg::dds_::Odometry_/H/::,10:,:,:,,")


def test_qos_chunks():
    # TRANSIENT_LOCAL depth 1 is what a static_transform_publisher's /tf_static token carries.
    assert rmw.qos_keyexpr(LATCHED) == ":1:,1:,:,:,,"
    assert rmw.qos_keyexpr(SENSOR) == "2::,5:,:,:,,"
    assert rmw.qos_keyexpr(rmw.RMW_ZENOH_DEFAULT) == "::,:,:,:,,"


def test_name_resolution():
    assert names.resolve("odom", "/scout") == "/scout/odom"
    assert names.resolve("/tf", "/scout") == "/tf"
    assert names.resolve("camera/image_raw/compressed", "/") == "/camera/image_raw/compressed"
    assert names.namespace("scout/") == "/scout"
    assert names.ros_type("nav_msgs::msg::dds_::Odometry_") == "nav_msgs/msg/Odometry"
    for bad in ("", "/", "9odom", "od-om"):
        with pytest.raises(names.RosNameError):
            names.resolve(bad, "/")
    with pytest.raises(names.RosNameError):
        names.dds_type("Odometry")


def test_attachment_is_33_bytes_seq_time_len_gid():
    gid = bytes(range(16))
    a = rmw.attachment(7, 1_700_000_000_123_456_789, gid)
    assert len(a) == 33
    assert a[:8] == (7).to_bytes(8, "little")
    assert a[8:16] == (1_700_000_000_123_456_789).to_bytes(8, "little")
    assert a[16] == 0x10 and a[17:] == gid
    parsed = rmw.parse_attachment(a)
    assert (parsed.seq, parsed.source_timestamp_ns, parsed.gid) == (7, 1_700_000_000_123_456_789, gid)


@pytest.mark.parametrize("data, kind", [
    (None, "attachment missing"),
    (b"", "attachment size"),
    (b"\x00" * 32, "attachment size"),
    (struct.pack("<qqB16s", 1, 2, 8, b"\x00" * 16), "attachment gid"),
])
def test_bad_attachments_are_refused_with_a_kind(data, kind):
    with pytest.raises(rmw.AttachmentError) as exc:
        rmw.parse_attachment(data)
    assert exc.value.kind == kind


def test_gid_is_stable_and_distinct_per_token():
    assert rmw.gid("a") == rmw.gid("a") and len(rmw.gid("a")) == 16
    assert rmw.gid("a") != rmw.gid("b")
    with pytest.raises(ValueError):
        rmw.attachment(1, 1, b"short")
