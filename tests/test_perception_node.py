"""The perception node over a real in-process Zenoh graph (oracle encoder: no weights needed)."""

from __future__ import annotations

import argparse
import math

import numpy as np

from services.perception.cli import apply_arguments, build_node
from services.perception.config import load
from shared import messages as m
from shared.bus import Bus
from shared.config import load_config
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
