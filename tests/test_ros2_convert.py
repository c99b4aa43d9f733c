"""Converters and the type store (services/ros2_bridge/convert.py, typestore.py): each converter alone,
RIHS01 hashes against the ones ROS 2 Jazzy publishes, and CDR bytes against vectors built by hand
from the CDR rules (not by rosbags)."""

from __future__ import annotations

import math
import struct

import numpy as np
import pytest

from services.ros2_bridge import convert as cv
from services.ros2_bridge.table import OUTBOUND, inbound
from services.ros2_bridge.typestore import NO_HASH, CdrError, TypeStore
from shared import messages as m

# What `ros2 topic info -v` prints on Jazzy (and rmw_zenoh's design doc for String), independent of rosbags.
JAZZY_HASHES = {
    "std_msgs/msg/String": "RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18",
    "geometry_msgs/msg/Twist": "RIHS01_9c45bf16fe0983d80e3cfe750d6835843d265a9a6c46bd2e609fcddde6fb8d2a",
    "geometry_msgs/msg/TwistStamped": "RIHS01_5f0fcd4f81d5d06ad9b4c4c63e3ea51b82d6ae4d0558f1d475229b1121db6f64",
    "geometry_msgs/msg/PoseStamped": "RIHS01_10f3786d7d40fd2b54367835614bff85d4ad3b5dab62bf8bca0cc232d73b4cd8",
    "nav_msgs/msg/Odometry": "RIHS01_3cc97dc7fb7502f8714462c526d369e35b603cfc34d946e3f2eda2766dfec6e0",
    "nav_msgs/msg/OccupancyGrid": "RIHS01_8d348150c12913a31ee0ec170fbf25089e4745d17035792a1ba94d6f0bc0cfc7",
    "nav_msgs/msg/Path": "RIHS01_1957a5bb3cee5da65c4e52e52b65a93df227efce4c20f8458b36e73066ca334b",
    "tf2_msgs/msg/TFMessage": "RIHS01_e369d0f05a23ae52508854b66f6aa0437f3449d652e8cbf22d5abe85d020f087",
}

TS = TypeStore("jazzy")
CTX = cv.Context()


@pytest.mark.parametrize("ros_type, want", sorted(JAZZY_HASHES.items()))
def test_jazzy_type_hashes(ros_type, want):
    assert TS.type_hash(ros_type) == want


def test_every_table_type_has_a_hash_and_humble_has_none():
    for r in (*OUTBOUND, *inbound("twist"), *inbound("twist_stamped")):
        assert TS.type_hash(r.ros_type).startswith("RIHS01_") and len(TS.type_hash(r.ros_type)) == 71
    assert TypeStore("humble").type_hash("nav_msgs/msg/Odometry") == NO_HASH
    with pytest.raises(ValueError):
        TypeStore("noetic")


def test_twist_cdr_is_the_fixed_vector():
    msg = TS.msg("geometry_msgs/msg/Twist", linear=cv.vector3(TS, 0.5, 0.0, 0.0),
                 angular=cv.vector3(TS, 0.0, 0.0, 0.25))
    want = bytes.fromhex("00010000" + "000000000000e03f" + "00" * 32 + "000000000000d03f")
    assert TS.cdr(msg, "geometry_msgs/msg/Twist") == want


def _cdr_string(out: bytearray, s: str) -> None:
    while len(out) % 4:
        out.append(0)
    raw = s.encode() + b"\x00"
    out += struct.pack("<I", len(raw)) + raw


def _cdr_doubles(out: bytearray, *vals: float) -> None:
    while len(out) % 8:
        out.append(0)
    out += struct.pack(f"<{len(vals)}d", *vals)


def test_odometry_cdr_is_the_fixed_vector():
    odom = m.Odometry(stamp=12.5, frame_id="odom", seq=3, linear=0.75, angular=-0.125,
                      pose=m.Pose(position=(1.0, -2.0, 0.0), orientation=(0.0, 0.0, math.sin(0.25), math.cos(0.25))))
    body = bytearray(struct.pack("<iI", 12, 500_000_000))     # header.stamp
    _cdr_string(body, "odom")                                  # header.frame_id
    _cdr_string(body, "base_link")                             # child_frame_id
    _cdr_doubles(body, 1.0, -2.0, 0.0, 0.0, 0.0, math.sin(0.25), math.cos(0.25), *[0.0] * 36)
    _cdr_doubles(body, 0.75, 0.0, 0.0, 0.0, 0.0, -0.125, *[0.0] * 36)
    want = b"\x00\x01\x00\x00" + bytes(body)
    got = TS.cdr(cv.odometry(TS, odom, CTX), "nav_msgs/msg/Odometry")
    assert len(want) == 724
    assert got == want


def test_stamps_split_into_sec_and_nanosec():
    t = cv.ros_time(TS, 1_700_000_000.999999999)
    assert t.nanosec < 1_000_000_000
    assert abs(cv.seconds(t) - 1_700_000_000.999999999) < 1e-6
    t = cv.ros_time(TS, 0.9999999999)
    assert (t.sec, t.nanosec) == (1, 0)


def test_odom_tf_and_camera_tf_static():
    odom = m.Odometry(stamp=2.0, frame_id="odom", pose=m.Pose(position=(3.0, 4.0, 0.0)))
    tf = cv.odom_tf(TS, odom, cv.Context(frame_prefix="scout/"))
    (t,) = tf.transforms
    assert (t.header.frame_id, t.child_frame_id) == ("scout/odom", "scout/base_link")
    assert (t.transform.translation.x, t.transform.translation.y) == (3.0, 4.0)
    info = _info()
    (s,) = cv.camera_tf_static(TS, info, CTX).transforms
    assert (s.header.frame_id, s.child_frame_id) == ("base_link", "camera_optical")
    assert (s.transform.translation.x, s.transform.translation.z) == (0.25, 0.55)
    assert s.transform.rotation.w == pytest.approx(0.5)


def _info() -> m.CameraInfo:
    # Optical frame (z forward, x right, y down) in base_link (x forward, y left, z up).
    q = (-0.5, 0.5, -0.5, 0.5)
    return m.CameraInfo(stamp=1.0, frame_id="camera_optical", width=640, height=480,
                        K=(500.0, 0.0, 320.0, 0.0, 501.0, 240.0, 0.0, 0.0, 1.0),
                        T_base_camera=m.Pose(position=(0.25, 0.0, 0.55), orientation=q))


def test_camera_info():
    ci = cv.camera_info(TS, _info(), CTX)
    assert (ci.width, ci.height, ci.distortion_model) == (640, 480, "plumb_bob")
    assert list(ci.k) == [500.0, 0.0, 320.0, 0.0, 501.0, 240.0, 0.0, 0.0, 1.0]
    assert list(ci.p) == [500.0, 0.0, 320.0, 0.0, 0.0, 501.0, 240.0, 0.0, 0.0, 0.0, 1.0, 0.0]
    assert list(ci.d) == [0.0] * 5 and list(ci.r) == [1, 0, 0, 0, 1, 0, 0, 0, 1]
    TS.cdr(ci, "sensor_msgs/msg/CameraInfo")


def test_compressed_image_passes_jpeg_through_and_encodes_rgb8():
    import cv2

    rgb = np.zeros((48, 64, 3), np.uint8)
    rgb[:, :32] = (255, 0, 0)  # left half red
    jpeg = m.Image.from_array(rgb, seq=1, stamp=3.0, jpeg_quality=90)
    ci = cv.compressed_image(TS, jpeg, CTX)
    assert ci.format == cv.JPEG_FORMAT and bytes(ci.data) == jpeg.data
    raw = m.Image.from_array(rgb, seq=1, stamp=3.0)
    ci2 = cv.compressed_image(TS, raw, CTX)
    bgr = cv2.imdecode(np.asarray(ci2.data), cv2.IMREAD_COLOR)
    assert bgr.shape == (48, 64, 3)
    assert bgr[24, 8, 2] > 200 and bgr[24, 8, 0] < 60  # still red (BGR order in the decoder)


def test_depth_is_32fc1_metres_with_inf():
    d = np.full((4, 5), 2.5, np.float32)
    d[0, 0] = np.inf
    img = cv.depth_image(TS, m.DepthImage(seq=1, stamp=1.0, frame_id="camera_optical", depth=d), CTX)
    assert (img.encoding, img.height, img.width, img.step, img.is_bigendian) == ("32FC1", 4, 5, 20, 0)
    back = np.frombuffer(bytes(img.data), "<f4").reshape(4, 5)
    assert np.isinf(back[0, 0]) and back[3, 4] == 2.5


def test_occupancy_grid_keeps_layout_and_values():
    cells = np.array([[-1, 0, 100], [0, 0, 100]], np.int8)  # 2 rows (y) x 3 cols (x)
    g = cv.occupancy_grid(TS, m.OccupancyGrid(seq=1, stamp=5.0, frame_id="odom", resolution=0.2,
                                              origin=(-10.0, -4.0), cells=cells), CTX)
    assert (g.info.width, g.info.height) == (3, 2)
    assert g.info.resolution == pytest.approx(0.2)
    assert (g.info.origin.position.x, g.info.origin.position.y) == (-10.0, -4.0)
    assert list(g.data) == [-1, 0, 100, 0, 0, 100]
    back = TS.from_cdr(TS.cdr(g, "nav_msgs/msg/OccupancyGrid"), "nav_msgs/msg/OccupancyGrid")
    assert list(back.data) == [-1, 0, 100, 0, 0, 100]


def test_path_faces_along_itself_and_empty_clears():
    s = m.PlannerState(seq=1, stamp=1.0, frame_id="odom", state="PURSUE",
                       path=np.array([[0, 0], [1, 0], [1, 1]], np.float32))
    p = cv.path(TS, s, CTX)
    assert [(q.pose.position.x, q.pose.position.y) for q in p.poses] == [(0, 0), (1, 0), (1, 1)]
    yaw = [2 * math.atan2(q.pose.orientation.z, q.pose.orientation.w) for q in p.poses]
    assert yaw == pytest.approx([0.0, math.pi / 2, math.pi / 2])
    assert cv.path(TS, s.model_copy(update={"path": None}), CTX).poses == []
    assert cv.behaviour_state(TS, s, CTX).data == "PURSUE"


def test_heading_is_an_arrow_at_the_robot():
    h = m.Heading(seq=1, stamp=1.0, frame_id="odom", source="fused", bearing_world=math.pi / 2, confidence=0.5)
    ctx = cv.Context(odom=m.Odometry(pose=m.Pose(position=(5.0, 6.0, 0.0))))
    p = cv.heading_pose(TS, h, ctx)
    assert (p.pose.position.x, p.pose.position.y) == (5.0, 6.0)
    assert 2 * math.atan2(p.pose.orientation.z, p.pose.orientation.w) == pytest.approx(math.pi / 2)
    assert cv.heading_pose(TS, h.model_copy(update={"source": "none"}), ctx) is None


def test_twist_and_twist_stamped_in():
    tw = TS.msg("geometry_msgs/msg/Twist", linear=cv.vector3(TS, 0.4, 9.0, 0.0), angular=cv.vector3(TS, 1, 1, -0.3))
    ours = cv.twist_in(TS, tw, now=2.0)
    assert (ours.linear, ours.angular, ours.source, ours.stamp) == (0.4, -0.3, "ros2_teleop", 2.0)
    st = TS.msg("geometry_msgs/msg/TwistStamped", header=cv.header(TS, 1.0, "base_link"), twist=tw)
    assert cv.twist_in(TS, st, now=2.0).linear == 0.4
    bad = TS.msg("geometry_msgs/msg/Twist", linear=cv.vector3(TS, math.nan, 0, 0), angular=cv.vector3(TS, 0, 0, 0))
    with pytest.raises(cv.InboundError) as exc:
        cv.twist_in(TS, bad, now=0.0)
    assert exc.value.kind == "non-finite"


def test_goal_in():
    assert cv.goal_in(TS, TS.msg("std_msgs/msg/String", data="  red water tower "), 1.0).prompt == "red water tower"
    for bad in ("", "   ", "x" * 201):
        with pytest.raises(cv.InboundError):
            cv.goal_in(TS, TS.msg("std_msgs/msg/String", data=bad), 1.0)


@pytest.mark.parametrize("payload, kind", [
    (b"", "bad cdr"),
    (b"\x00\x01\x00\x00", "bad cdr"),
    (b"\xff" * 52, "bad cdr"),
    (bytes.fromhex("00010000") + b"\x00" * 20, "bad cdr"),
    (bytes.fromhex("00010000") + b"\x00" * 48 + b"\x00" * 64, "bad cdr"),  # trailing bytes
    (b"\x00\x01\x00\x00" + b"\x00" * 70000, "payload too large"),
])
def test_bad_cdr_is_refused_with_a_kind(payload, kind):
    with pytest.raises(CdrError) as exc:
        TS.from_cdr(payload, "geometry_msgs/msg/Twist")
    assert exc.value.kind == kind


def test_the_shipped_rviz_config_shows_topics_the_bridge_publishes():
    """config/ros2/ezreal.rviz names real bridge topics (namespace /scout) with the table's durability."""
    from pathlib import Path

    import yaml

    from services.ros2_bridge import names

    rviz = yaml.safe_load((Path(__file__).parent.parent / "config/ros2/ezreal.rviz").read_text())
    published = {names.resolve(r.topic, "/scout"): r for r in OUTBOUND}
    shown = [d for d in rviz["Visualization Manager"]["Displays"] if "Topic" in d]
    assert len(shown) >= 6
    for d in shown:
        topic = d["Topic"]["Value"]
        assert topic in published, (d["Name"], topic, sorted(published))
        want = "Transient Local" if published[topic].qos.transient_local else "Volatile"
        assert d["Topic"]["Durability Policy"] == want, d["Name"]
    assert rviz["Visualization Manager"]["Global Options"]["Fixed Frame"] == "odom"


def test_saliency_full_scale_is_the_fusions_bound():
    assert cv.fused_full_scale(3) == (1.0, 4.0, 7.0) == cv.SALIENCY_FULL_SCALE  # 1 + 1.5*2*1, 1 + 1.5*1*4
    assert cv.fused_full_scale(3, amplify=False) == (1.0, 3.0, 4.0)
    assert cv.fused_full_scale(3, hierarchical=False) == (1.0, 1.0, 1.0)
    assert cv.fused_full_scale(2, bases=(0.5,), top_k=(2,)) == (1.0, 3.0)  # beta <= 1 when base < 1
    from services.perception.fusion import fuse_pyramid

    rng = np.random.default_rng(3)
    worst = np.zeros(3)
    for _ in range(200):  # peaked and flat maps in [0, 1]: never above the bound
        raw = [(rng.random(shape) > rng.random()).astype(float) * rng.random(shape) for shape in
               ((8, 12), (4, 6), (2, 3))]
        worst = np.maximum(worst, [f.max() for f in fuse_pyramid(raw)])
    assert np.all(worst <= cv.SALIENCY_FULL_SCALE) and worst[2] > 0.5 * cv.SALIENCY_FULL_SCALE[2]


def _saliency(coarse_fused: np.ndarray) -> m.Saliency:
    r, c = coarse_fused.shape
    lv = [m.LevelSaliency(rows=4 * r, cols=4 * c, raw=np.full((4 * r, 4 * c), 0.9, np.float32)),
          m.LevelSaliency(rows=2 * r, cols=2 * c, raw=np.zeros((2 * r, 2 * c), np.float32),
                          fused=np.full((2 * r, 2 * c), 3.9, np.float32)),
          m.LevelSaliency(rows=r, cols=c, raw=np.zeros((r, c), np.float32), fused=coarse_fused.astype(np.float32))]
    return m.Saliency(seq=4, stamp=12.25, prompt="the water tower", levels=lv)


def test_saliency_image_is_the_coarse_fused_level_on_an_absolute_scale():
    fused = np.array([[0.0, 3.5, 7.0], [7.7, -0.1, 1.75]])  # full scale 7: 0, 1/2, 1, clipped, clipped, 1/4
    img = cv.saliency_image(TS, _saliency(fused), CTX)
    assert (img.encoding, img.height, img.width, img.step, img.is_bigendian) == ("mono8", 2, 3, 3, 0)
    assert (img.header.frame_id, img.header.stamp.sec, img.header.stamp.nanosec) == ("camera_optical", 12, 250_000_000)
    assert bytes(img.data) == bytes([0, 128, 255, 255, 0, 64])
    # absolute, not per frame: a dim map stays dim (a per-frame stretch would make 1.4 white)
    dim = cv.saliency_image(TS, _saliency(np.full((2, 3), 1.4)), CTX)
    assert set(bytes(dim.data)) == {51}
    # another fusion config, another bound; a one-level pyramid shows raw scores (full scale 1)
    ctx = cv.Context(saliency_scale=cv.fused_full_scale(3, amplify=False))
    assert bytes(cv.saliency_image(TS, _saliency(fused), ctx).data)[:3] == bytes([0, 223, 255])
    one = m.Saliency(seq=1, stamp=1.0, prompt="x", levels=[m.LevelSaliency(rows=1, cols=2,
                                                                          raw=np.array([[0.5, 1.0]], np.float32))])
    assert bytes(cv.saliency_image(TS, one, CTX).data) == bytes([128, 255])
    with pytest.raises(ValueError, match="full scale"):
        cv.saliency_image(TS, _saliency(fused), cv.Context(saliency_scale=(1.0, 4.0)))
    # CDR round trip through the type store, as the bridge sends it
    back = TS.from_cdr(TS.cdr(img, "sensor_msgs/msg/Image"), "sensor_msgs/msg/Image")
    assert bytes(back.data) == bytes([0, 128, 255, 255, 0, 64]) and back.encoding == "mono8"


def test_the_bridge_command_scales_saliency_for_the_configured_fusion():
    """`ezreal bridge ros2` used the default fusion's scale whatever perception ran with: with top_k
    (3, 1) the coarse level reaches 9.25, and a fixed 7.0 would clip the brightest tiles to white."""
    from ezreal.commands.bridge import saliency_scale
    from services.ros2_bridge.convert import SALIENCY_FULL_SCALE
    from shared.config import load_config

    assert saliency_scale(load_config()) == SALIENCY_FULL_SCALE
    assert saliency_scale(load_config(overrides=["perception.fusion.top_k=[3, 1]"])) == (1.0, 5.5, 9.25)
