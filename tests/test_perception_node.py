"""The perception node over a real in-process Zenoh graph (oracle encoder: no weights needed)."""

from __future__ import annotations

import argparse
import math
import time

import numpy as np
import pytest

from services.perception.cli import apply_arguments, build_node
from services.perception.config import load
from shared import messages as m
from shared.bus import Bus
from shared.config import ConfigError, load_config
from shared.geometry import SE3, CameraIntrinsics, camera_pose_in_base, quat_from_yaw
from shared.health import HealthCounters
from shared.testing import wait_for

CLASSES = ["sky", "ground", "building", "billboard", "vegetation", "distractor", "robot",
           "water_tower", "library", "radio_mast", "statue"]


def _args(**kw):
    base = dict(encoder="oracle", impl=None, refined_direction=None, no_amplification=False, no_fusion=False)
    base.update(kw)
    return argparse.Namespace(**base)


def test_node_publishes_a_target_for_the_images_seq(graph):
    node = build_node(_args(), load_config())
    assert node.role == "perception" and node.impl == "pyramid"
    t = graph.start(node)
    bus = Bus(graph.session(), "test", HealthCounters("t", "x"))
    targets = bus.subscribe("perception/target", depth=8)
    saliency = bus.subscribe("perception/saliency", depth=8)
    pubs = {s: bus.publisher(s) for s in ("camera/rgb", "camera/info", "camera/depth", "camera/segmentation",
                                          "odom", "goal")}
    assert wait_for(lambda: all(p.has_subscribers() for p in pubs.values()), 15)

    W, H = 640, 480
    K = CameraIntrinsics.from_vfov(W, H, 60.0)
    T_bc = camera_pose_in_base((0.25, 0.0, 0.55))
    pubs["camera/info"].put(m.CameraInfo(width=W, height=H, K=tuple(K.K.ravel()), T_base_camera=m.Pose.from_se3(T_bc)))
    rgb = np.zeros((H, W, 3), np.uint8)
    # a frame before any goal: counted, no output
    pubs["camera/rgb"].put(m.Image.from_array(rgb, seq=1, stamp=0.1))
    assert wait_for(lambda: node.__dict__.get("counts", {}).get("frames_without_goal", 0) >= 1, 10)

    pubs["goal"].put(m.Goal(prompt="a red water tower", target_kind="water_tower"))
    labels = np.zeros((H, W), np.uint8)
    labels[120:200, 60:100] = 7  # the water tower, in the left third of the upper half
    depth = np.full((H, W), np.inf, np.float32)
    depth[120:200, 60:100] = 12.0
    pose = SE3(np.array([1.0, 2.0, 0.0]), quat_from_yaw(0.5))
    seq = 5
    pubs["odom"].put(m.Odometry(seq=seq, stamp=0.5, frame_id="odom", pose=m.Pose.from_se3(pose)))
    pubs["camera/segmentation"].put(m.Segmentation(seq=seq, stamp=0.5, labels=labels, classes=CLASSES))
    pubs["camera/depth"].put(m.DepthImage(seq=seq, stamp=0.5, depth=depth))
    assert wait_for(lambda: all(b.get(seq) is not None for b in (node.seg, node.odom, node.depth)), 10)
    pubs["camera/rgb"].put(m.Image.from_array(rgb, seq=seq, stamp=0.5))

    assert wait_for(lambda: targets.latest() is not None, 15), t.error
    obs: m.TargetObservation = targets.latest()
    assert obs.seq == seq and obs.visibility == "visible" and obs.encoder == "oracle"
    assert obs.anchor == (0, 0)
    assert obs.robot_pose.position == (1.0, 2.0, 0.0)
    assert obs.bearing_camera > 0  # left of the optical axis
    assert math.isclose(obs.bearing_world, 0.5 + obs.bearing_camera, abs_tol=0.02)
    assert obs.depth_at_anchor is not None and abs(obs.depth_at_anchor - 12.0) < 1e-3
    assert len(obs.level_stats) == 3 and obs.descriptor.size > 0
    assert wait_for(lambda: saliency.latest() is not None, 5)
    sal = saliency.latest()
    assert sal.seq == seq and [(lv.rows, lv.cols) for lv in sal.levels] == [(8, 12), (4, 6), (2, 3)]
    assert node.counts["odom_fallback"] == 0 and node.counts["no_seg_for_seq"] == 0
    assert node.ctx.health.latency_ms > 0

    # an image whose segmentation never comes: still exactly one observation, "occluded", counted
    pubs["camera/rgb"].put(m.Image.from_array(rgb, seq=9, stamp=0.9))
    assert wait_for(lambda: targets.latest().seq == 9, 15)
    assert targets.latest().visibility == "occluded"
    assert node.counts["no_seg_for_seq"] == 1 and node.counts["failed_frames"] == 1
    bus.close()


def test_cli_flags_map_to_config():
    pc = apply_arguments(load(load_config()), _args(encoder="compact", impl="whole-image", refined_direction=True,
                                                    no_amplification=True, no_fusion=True))
    assert pc.encoder == "compact" and pc.impl == "whole-image" and pc.direction.refined
    assert not pc.fusion.amplification and not pc.fusion.hierarchical


def test_direction_flags_choose_the_rule_and_no_flag_keeps_the_config():
    """The refined direction is the shipped default; --centre-direction must be able to turn it off
    (with a store_true flag only, the paper's rule could no longer be selected from the command line)."""
    from services.perception.cli import add_pipeline_arguments

    parser = argparse.ArgumentParser()
    add_pipeline_arguments(parser)
    pc = load(load_config())
    assert pc.direction.refined
    assert apply_arguments(pc, parser.parse_args([])).direction.refined
    assert not apply_arguments(pc, parser.parse_args(["--centre-direction"])).direction.refined
    off = load(load_config(overrides=["perception.direction.refined=false"]))
    assert apply_arguments(off, parser.parse_args(["--refined-direction"])).direction.refined
    with pytest.raises(SystemExit):
        parser.parse_args(["--refined-direction", "--centre-direction"])


def test_lockstep_waits_for_the_frames_own_odom_and_camera_model_and_answers_resent_frames_from_cache(graph):
    """Frame 0 used to be processed at once when its odometry and camera/info were still in flight
    (nothing of their kind had arrived yet): identity pose and default intrinsics, a different first
    keyframe from one run to the next (issue 21)."""
    node = build_node(_args(), load_config())
    graph.start(node, clock_kind="sim")
    bus = Bus(graph.session(), "test", HealthCounters("t", "x"))
    targets = bus.subscribe("perception/target", depth=8)
    pubs = {s: bus.publisher(s) for s in ("camera/rgb", "camera/info", "camera/depth", "camera/segmentation",
                                          "odom", "goal")}
    try:
        assert wait_for(lambda: all(p.has_subscribers() for p in pubs.values()), 15)
        pubs["goal"].put(m.Goal(prompt="a red water tower", target_kind="water_tower"))
        assert wait_for(lambda: node.ctx.health.extra.get("goal") == "a red water tower", 10)
        W, H = 640, 480
        K = CameraIntrinsics.from_vfov(W, H, 50.0)
        labels = np.zeros((H, W), np.uint8)
        labels[120:200, 60:100] = 7
        rgb = np.zeros((H, W, 3), np.uint8)
        pubs["camera/segmentation"].put(m.Segmentation(seq=0, stamp=0.0, labels=labels, classes=CLASSES))
        pubs["camera/depth"].put(m.DepthImage(seq=0, stamp=0.0, depth=np.full((H, W), 9.0, np.float32)))
        pubs["camera/rgb"].put(m.Image.from_array(rgb, seq=0, stamp=0.0))
        # odometry and the camera model come late: the frame must wait for them
        assert not wait_for(lambda: targets.latest() is not None, 0.5)
        pose = SE3(np.array([3.0, -4.0, 0.0]), quat_from_yaw(1.2))
        pubs["odom"].put(m.Odometry(seq=0, stamp=0.0, frame_id="odom", pose=m.Pose.from_se3(pose)))
        assert not wait_for(lambda: targets.latest() is not None, 0.3)
        T_bc = camera_pose_in_base((0.25, 0.0, 0.55))
        pubs["camera/info"].put(m.CameraInfo(width=W, height=H, K=tuple(K.K.ravel()),
                                             T_base_camera=m.Pose.from_se3(T_bc)))
        # camera/rgb drops on congestion: re-send it as the simulator does, until the answer comes
        assert wait_for(lambda: targets.latest() is not None or bool(
            pubs["camera/rgb"].put(m.Image.from_array(rgb, seq=0, stamp=0.0))), 20, interval=1.0)
        obs = targets.latest()
        assert obs.seq == 0 and obs.robot_pose.position == (3.0, -4.0, 0.0)
        assert node.counts["no_odom"] == 0 and node.counts["default_intrinsics"] == 0
        assert node.counts["lockstep_aux_timeouts"] == 0
        # the simulator re-sends frame 0 while it waits for its command: the same answer, not recomputed
        targets.drain()
        resent = node.counts["resent_frames"]
        assert wait_for(lambda: node.counts["resent_frames"] > resent or bool(
            pubs["camera/rgb"].put(m.Image.from_array(rgb, seq=0, stamp=0.0))), 20, interval=1.0)
        assert wait_for(lambda: targets.latest() is not None, 5)
        again = targets.latest()
        assert again.seq == 0 and again.latency_ms == obs.latency_ms and node.counts["frames"] == 1
        assert again.target_boxes.shape == (16, 4) and again.image_size == (W, H)
    finally:
        bus.close()


def test_jpeg_frames_that_do_not_decode_are_counted_not_fatal(graph):
    """`ff d8` + 64 random bytes at 100 Hz ended perception within a second ("step failed 10 in a
    row", issue 13). Now: each is a decode error under its reason, and the next good frame is answered."""
    import zenoh

    from shared import keys
    from shared.codec import pack

    node = build_node(_args(), load_config())
    t = graph.start(node)
    bus = Bus(graph.session(), "test", HealthCounters("t", "x"))
    targets = bus.subscribe("perception/target", depth=8)
    pubs = {s: bus.publisher(s) for s in ("camera/rgb", "camera/info", "camera/segmentation", "goal")}
    raw = bus.session.declare_publisher(keys.stream("test", "camera/rgb"),
                                        congestion_control=zenoh.CongestionControl.BLOCK)
    try:
        assert wait_for(lambda: all(p.has_subscribers() for p in pubs.values()), 15)
        W, H = 64, 48
        K = CameraIntrinsics.from_vfov(W, H, 60.0)
        pubs["camera/info"].put(m.CameraInfo(width=W, height=H, K=tuple(K.K.ravel()),
                                             T_base_camera=m.Pose.from_se3(camera_pose_in_base((0.25, 0.0, 0.55)))))
        pubs["goal"].put(m.Goal(prompt="a red water tower", target_kind="water_tower"))
        assert wait_for(lambda: node.ctx.health.extra.get("goal"), 10)
        rgb = np.random.default_rng(0).integers(0, 255, (H, W, 3), dtype=np.uint8)
        good = m.Image.from_array(rgb, seq=1, stamp=0.1, jpeg_quality=80)
        rng = np.random.default_rng(1)
        for i in range(20):  # the reported payload: rejected by the codec (no frame header)
            raw.put(pack("Image", 1, {**good.model_dump(), "seq": i, "data": b"\xff\xd8" + rng.bytes(64)}))
        reason = node.ctx.health.errors_by_reason
        assert wait_for(lambda: reason.get("camera/rgb: field <root>: jpeg_header") == 20, 10), dict(reason)
        cut = good.model_copy(update={"seq": 30, "data": good.data[: len(good.data) // 3]})
        for i in range(12):  # a valid header over data that does not decode: the node's own check
            pubs["camera/rgb"].put(cut.model_copy(update={"seq": 30 + i}))
            assert wait_for(lambda n=i: reason.get("camera/rgb: jpeg_decode") == n + 1, 10), dict(reason)
        assert node.counts["rejected_frames"] == 12 and node.counts["frames"] == 0
        assert node.ctx.health.step_errors == 0 and t.error is None and t.thread.is_alive()
        assert node.ctx.bus.errors_by_stream["camera/rgb"] == 32
        labels = np.zeros((H, W), np.uint8)
        labels[8:20, 4:12] = 7
        pubs["camera/segmentation"].put(m.Segmentation(seq=50, stamp=0.5, labels=labels, classes=CLASSES))
        time.sleep(0.1)
        pubs["camera/rgb"].put(good.model_copy(update={"seq": 50, "stamp": 0.5}))
        assert wait_for(lambda: any(o.seq == 50 for o in targets.drain()), 15)
    finally:
        bus.close()


def test_a_goal_the_encoder_cannot_ground_is_answered_occluded_and_reported_until_one_it_can(graph):
    """A closed-vocabulary encoder asked for "a purple elephant" used to score the words it had
    ("a") and report a made-up target. Now every frame is answered 'occluded' (the planner still
    gets its observation), counted, and the reason is in health until a groundable goal arrives."""
    node = build_node(_args(encoder="compact"), load_config(overrides=["perception.node.use_depth=false"]))
    t = graph.start(node)
    bus = Bus(graph.session(), "test", HealthCounters("t", "x"))
    targets = bus.subscribe("perception/target", depth=8)
    pubs = {s: bus.publisher(s) for s in ("camera/rgb", "camera/info", "goal")}
    try:
        assert wait_for(lambda: all(p.has_subscribers() for p in pubs.values()), 15)
        W, H = 160, 120
        K = CameraIntrinsics.from_vfov(W, H, 60.0)
        pubs["camera/info"].put(m.CameraInfo(width=W, height=H, K=tuple(K.K.ravel()),
                                             T_base_camera=m.Pose.from_se3(camera_pose_in_base((0.25, 0.0, 0.55)))))
        rgb = np.random.default_rng(0).integers(0, 255, (H, W, 3), dtype=np.uint8)
        pubs["goal"].put(m.Goal(prompt="a purple elephant"))
        assert wait_for(lambda: node.ctx.health.extra.get("goal") == "a purple elephant", 10)
        for seq in (1, 2):
            pubs["camera/rgb"].put(m.Image.from_array(rgb, seq=seq, stamp=0.1 * seq))
            assert wait_for(lambda s=seq: any(o.seq == s for o in targets.drain()), 15), t.error
            assert targets.latest().visibility == "occluded"
        assert node.counts["ungroundable_frames"] == 2 and node.counts["failed_frames"] == 0
        err = node.ctx.health.extra["goal_error"]
        assert "'purple'" in err and "a red water tower" in err
        pubs["goal"].put(m.Goal(prompt="a statue"))
        assert wait_for(lambda: node.ctx.health.extra.get("goal") == "a statue", 10)
        pubs["camera/rgb"].put(m.Image.from_array(rgb, seq=3, stamp=0.3))
        assert wait_for(lambda: any(o.seq == 3 for o in targets.drain()), 15), t.error
        assert "goal_error" not in node.ctx.health.extra and node.counts["ungroundable_frames"] == 2
        assert node.ctx.health.step_errors == 0 and t.thread.is_alive()
    finally:
        bus.close()


def _scout_odom(stamp: float, x: float) -> m.Odometry:
    """Odometry as the Scout driver publishes it: no seq (0), stamped with the host's wall clock."""
    return m.Odometry(stamp=stamp, frame_id="odom", pose=m.Pose.from_se3(SE3(np.array([x, 0.0, 0.0]),
                                                                             quat_from_yaw(0.0))))


def test_live_frames_take_the_odometry_stamped_nearest_them_not_the_newest(graph):
    """Found in review: live, odometry was matched to a frame by seq, but the Scout driver publishes
    it without one (seq 0), so every frame waited node.aux_wait_ms and then took the newest sample,
    ~200 ms after its exposure (11 deg of bearing at 1 rad/s). Now the sample stamped nearest the
    frame is its pose; the node waits only while none is stamped at or after the frame, and one
    farther than node.odom_match_tolerance_s falls back to the newest, counted."""
    cfg = load_config(overrides=["perception.node.use_depth=false", "perception.node.aux_wait_ms=2000"])
    node = build_node(_args(), cfg)
    assert node.pc.node.odom_match_tolerance_s == 0.1
    t = graph.start(node)
    bus = Bus(graph.session(), "test", HealthCounters("t", "x"))
    targets = bus.subscribe("perception/target", depth=8)
    pubs = {s: bus.publisher(s) for s in ("camera/rgb", "camera/info", "camera/segmentation", "odom", "goal")}
    W, H = 64, 48
    K = CameraIntrinsics.from_vfov(W, H, 60.0)
    rgb = np.zeros((H, W, 3), np.uint8)
    labels = np.zeros((H, W), np.uint8)

    def send(seq: int, stamp: float) -> None:
        pubs["camera/segmentation"].put(m.Segmentation(seq=seq, stamp=stamp, labels=labels, classes=CLASSES))
        assert wait_for(lambda: node.seg.get(seq) is not None, 10)
        pubs["camera/rgb"].put(m.Image.from_array(rgb, seq=seq, stamp=stamp))

    def answer(seq: int) -> m.TargetObservation:
        got: list[m.TargetObservation] = []
        assert wait_for(lambda: got.extend(targets.drain()) or any(o.seq == seq for o in got), 15), t.error
        return next(o for o in got if o.seq == seq)

    try:
        assert wait_for(lambda: all(p.has_subscribers() for p in pubs.values()), 15)
        pubs["camera/info"].put(m.CameraInfo(width=W, height=H, K=tuple(K.K.ravel()),
                                             T_base_camera=m.Pose.from_se3(camera_pose_in_base((0.25, 0.0, 0.55)))))
        pubs["goal"].put(m.Goal(prompt="a red water tower", target_kind="water_tower"))
        assert wait_for(lambda: node.ctx.health.extra.get("goal"), 10)
        s0 = 1.7e9
        for i in range(21):  # 50 Hz for 0.4 s, x = the sample's index
            pubs["odom"].put(_scout_odom(s0 + 0.02 * i, float(i)))
            time.sleep(0.005)
        assert wait_for(lambda: node.odom.newest is not None and node.odom.newest.pose.position[0] == 20.0, 10)
        # a frame exposed between samples 10 and 11, nearer 10: its pose, not the newest (20)
        send(7, s0 + 0.207)
        obs = answer(7)
        assert obs.robot_pose.position[0] == 10.0, obs.robot_pose
        assert node.counts["odom_fallback"] == 0 and node.counts["no_odom"] == 0
        # a frame newer than every sample waits for one stamped after it, and takes the nearer
        send(8, s0 + 0.5)
        time.sleep(0.05)
        pubs["odom"].put(_scout_odom(s0 + 0.505, 50.0))
        pubs["odom"].put(_scout_odom(s0 + 0.525, 51.0))
        obs = answer(8)
        assert obs.robot_pose.position[0] == 50.0, obs.robot_pose
        assert node.counts["odom_fallback"] == 0
        # no sample within odom_match_tolerance_s: the newest, counted
        send(9, s0 + 5.0)
        obs = answer(9)
        assert obs.robot_pose.position[0] == 51.0 and node.counts["odom_fallback"] == 1
        assert node.ctx.health.step_errors == 0
    finally:
        bus.close()


def test_odom_match_tolerance_is_validated():
    for bad in ("0", "-0.1", "2.0"):
        with pytest.raises(ConfigError, match="odom_match_tolerance_s"):
            load(load_config(overrides=[f"perception.node.odom_match_tolerance_s={bad}"]))
    pc = load(load_config(overrides=["perception.node.odom_match_tolerance_s=0.05"]))
    assert pc.node.odom_match_tolerance_s == 0.05


def test_integer_depth_and_out_of_range_labels_are_counted_as_malformed(graph):
    """Found in review: a 16UC1 depth image (mm) was taken as float32 metres (1000x) and a label
    of 257 wrapped to class 1. Both are now malformed messages, counted under their reason on their
    stream by the node's bus, never matched to a frame."""
    import zenoh

    from shared import keys
    from shared.codec import pack

    node = build_node(_args(), load_config())
    t = graph.start(node)
    bus = Bus(graph.session(), "test", HealthCounters("t", "x"))
    raw = {s: bus.session.declare_publisher(keys.stream("test", s), congestion_control=zenoh.CongestionControl.BLOCK)
           for s in ("camera/depth", "camera/segmentation")}
    probe = bus.publisher("goal")
    try:
        assert wait_for(lambda: probe.has_subscribers() and node.__dict__.get("counts") is not None, 30)
        mm = np.full((48, 64), 1500, np.uint16)
        labels = np.zeros((48, 64), np.int32)
        labels[0, 0] = 257
        reason = node.ctx.health.errors_by_reason
        for _ in range(50):  # until both subscribers are matched: each payload counted once it is heard
            raw["camera/depth"].put(pack("DepthImage", 1, {"stamp": 0.5, "frame_id": "cam", "seq": 5, "depth": mm}))
            raw["camera/segmentation"].put(pack("Segmentation", 1, {"stamp": 0.5, "frame_id": "cam", "seq": 5,
                                                                     "labels": labels, "classes": CLASSES}))
            if wait_for(lambda: reason.get("camera/depth: field depth: array_dtype", 0) >= 1
                        and reason.get("camera/segmentation: field labels: array_range", 0) >= 1, 0.2):
                break
        assert reason.get("camera/depth: field depth: array_dtype", 0) >= 1, dict(reason)
        assert reason.get("camera/segmentation: field labels: array_range", 0) >= 1, dict(reason)
        assert node.depth.get(5) is None and node.seg.get(5) is None
        assert node.ctx.bus.errors_by_stream["camera/depth"] >= 1
        assert node.ctx.health.step_errors == 0 and t.error is None
    finally:
        bus.close()
