"""Pure converters between EZREAL's messages and ROS 2 messages (rosbags dataclasses).

One small function per mapping, each tested on its own. Outbound ones take our validated message
(and the `Context` a few need: the newest odometry for the heading arrow, the frame prefix) and return
the ROS message, or None when there is nothing to say (a heading with no source). Inbound ones take
a decoded ROS message and return our model, or raise InboundError with the reason, which the node
counts. Frames and units follow REP-103/105 already on our side (odom, base_link, camera_optical;
metres, radians; depth in metres with +inf for no return, as REP-117 wants), so the conversion is a
change of container, never of meaning; stamps are our stamps.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import cv2
import numpy as np
from pydantic import ValidationError

from services.ros2_bridge.typestore import TypeStore
from shared import messages as m

# image_transport's compressed format string: the image was rgb8, the JPEG holds its colours.
JPEG_FORMAT = "rgb8; jpeg compressed bgr8"


def fused_full_scale(levels: int, bases: Sequence[float] = (1.5, 1.5), top_k: Sequence[int] = (2, 1),
                     amplify: bool = True, hierarchical: bool = True) -> tuple[float, ...]:
    """The largest score perception's fusion (services/perception/fusion.py) can give each level,
    finest first, from tile scores in [0, 1]: level i's fused score is its own score (<= 1) plus
    beta (<= max(base, 1): sigma is clipped to 1) times its top_k children (each <= level i-1's
    bound). A fixed bound per configuration, never a per-frame maximum: so the same score is the
    same grey in every frame, and a frame with no target stays dark instead of stretched bright."""
    out = [1.0]
    for i in range(1, levels):
        if not hierarchical:
            out.append(1.0)
            continue
        beta = max(float(bases[i - 1]), 1.0) if amplify else 1.0
        out.append(1.0 + beta * int(top_k[i - 1]) * out[-1])
    return tuple(out)


# perception.fusion's defaults (config/defaults/perception.json5) over its three levels: (1, 4, 7).
SALIENCY_FULL_SCALE = fused_full_scale(3)


class InboundError(ValueError):
    """A ROS message that cannot become one of ours (a blank prompt, a non-finite velocity)."""

    def __init__(self, reason: str, kind: str) -> None:
        super().__init__(reason)
        self.reason = reason
        self.kind = kind


@dataclass
class Context:
    """What converters may read besides their message: the frame prefix (two robots in one RViz),
    the JPEG quality for raw frames, the newest odometry (kept by the node) and the saliency maps'
    full scale (perception's fusion settings)."""

    frame_prefix: str = ""
    jpeg_quality: int = 80
    odom: m.Odometry | None = None
    saliency_scale: tuple[float, ...] = SALIENCY_FULL_SCALE  # per level, finest first: fused_full_scale
    extra: dict[str, Any] = field(default_factory=dict)

    def frame(self, frame_id: str) -> str:
        return f"{self.frame_prefix}{frame_id}" if frame_id else frame_id


# --- building blocks -----------------------------------------------------------------------------


def ros_time(ts: TypeStore, stamp: float) -> Any:
    """Seconds -> builtin_interfaces/Time (sec, nanosec), nanosec always < 1e9."""
    ns = round(float(stamp) * 1e9)
    sec, nsec = divmod(ns, 1_000_000_000)
    return ts.msg("builtin_interfaces/msg/Time", sec=int(sec), nanosec=int(nsec))


def seconds(t: Any) -> float:
    return float(t.sec) + float(t.nanosec) * 1e-9


def header(ts: TypeStore, stamp: float, frame_id: str) -> Any:
    return ts.msg("std_msgs/msg/Header", stamp=ros_time(ts, stamp), frame_id=frame_id)


def vector3(ts: TypeStore, x: float, y: float, z: float) -> Any:
    return ts.msg("geometry_msgs/msg/Vector3", x=float(x), y=float(y), z=float(z))


def quaternion(ts: TypeStore, q: tuple[float, float, float, float]) -> Any:
    return ts.msg("geometry_msgs/msg/Quaternion", x=float(q[0]), y=float(q[1]), z=float(q[2]), w=float(q[3]))


def yaw_quaternion(yaw: float) -> tuple[float, float, float, float]:
    return (0.0, 0.0, math.sin(yaw / 2.0), math.cos(yaw / 2.0))


def pose(ts: TypeStore, p: m.Pose) -> Any:
    pt = ts.msg("geometry_msgs/msg/Point", x=float(p.position[0]), y=float(p.position[1]), z=float(p.position[2]))
    return ts.msg("geometry_msgs/msg/Pose", position=pt, orientation=quaternion(ts, p.orientation))


def pose_xy_yaw(ts: TypeStore, x: float, y: float, yaw: float) -> Any:
    pt = ts.msg("geometry_msgs/msg/Point", x=float(x), y=float(y), z=0.0)
    return ts.msg("geometry_msgs/msg/Pose", position=pt, orientation=quaternion(ts, yaw_quaternion(yaw)))


def transform(ts: TypeStore, stamp: float, parent: str, child: str, p: m.Pose) -> Any:
    tf = ts.msg("geometry_msgs/msg/Transform", translation=vector3(ts, *p.position),
                rotation=quaternion(ts, p.orientation))
    return ts.msg("geometry_msgs/msg/TransformStamped", header=header(ts, stamp, parent), child_frame_id=child,
                  transform=tf)


# --- outbound: ours -> ROS -----------------------------------------------------------------------


def odometry(ts: TypeStore, o: m.Odometry, ctx: Context) -> Any:
    """odom -> nav_msgs/Odometry: pose of base_link in odom, body-frame twist (vx, wz); covariances
    zero (unknown), as most wheel-odometry drivers leave them."""
    zeros = np.zeros(36, np.float64)
    twist = ts.msg("geometry_msgs/msg/Twist", linear=vector3(ts, o.linear, 0.0, 0.0),
                   angular=vector3(ts, 0.0, 0.0, o.angular))
    return ts.msg(
        "nav_msgs/msg/Odometry",
        header=header(ts, o.stamp, ctx.frame(o.frame_id or "odom")),
        child_frame_id=ctx.frame("base_link"),
        pose=ts.msg("geometry_msgs/msg/PoseWithCovariance", pose=pose(ts, o.pose), covariance=zeros),
        twist=ts.msg("geometry_msgs/msg/TwistWithCovariance", twist=twist, covariance=zeros.copy()),
    )


def odom_tf(ts: TypeStore, o: m.Odometry, ctx: Context) -> Any:
    """odom -> tf: the odom -> base_link transform RViz needs to place everything else."""
    t = transform(ts, o.stamp, ctx.frame(o.frame_id or "odom"), ctx.frame("base_link"), o.pose)
    return ts.msg("tf2_msgs/msg/TFMessage", transforms=[t])


def camera_tf_static(ts: TypeStore, info: m.CameraInfo, ctx: Context) -> Any:
    """camera/info -> tf_static: base_link -> the camera's optical frame, from T_base_camera."""
    t = transform(ts, info.stamp, ctx.frame("base_link"), ctx.frame(info.frame_id or "camera_optical"),
                  info.T_base_camera)
    return ts.msg("tf2_msgs/msg/TFMessage", transforms=[t])


def camera_info(ts: TypeStore, info: m.CameraInfo, ctx: Context) -> Any:
    """camera/info -> sensor_msgs/CameraInfo: our frames are undistorted pinhole images, so D is zero,
    R the identity and P = [K | 0]."""
    K = np.asarray(info.K, np.float64)
    P = np.zeros((3, 4), np.float64)
    P[:, :3] = K.reshape(3, 3)
    roi = ts.msg("sensor_msgs/msg/RegionOfInterest", x_offset=0, y_offset=0, height=0, width=0, do_rectify=False)
    return ts.msg(
        "sensor_msgs/msg/CameraInfo",
        header=header(ts, info.stamp, ctx.frame(info.frame_id or "camera_optical")),
        height=info.height, width=info.width, distortion_model="plumb_bob",
        d=np.zeros(5, np.float64), k=K.copy(), r=np.eye(3, dtype=np.float64).ravel(), p=P.ravel(),
        binning_x=0, binning_y=0, roi=roi,
    )


def jpeg_bytes(img: m.Image, quality: int) -> bytes:
    """The frame as JPEG: passed through when it already is one, encoded from rgb8 otherwise."""
    if img.encoding == "jpeg":
        return img.data
    rgb = img.to_array()
    ok, buf = cv2.imencode(".jpg", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    if not ok:
        raise ValueError("JPEG encoding failed")
    return buf.tobytes()


def compressed_image(ts: TypeStore, img: m.Image, ctx: Context) -> Any:
    """camera/rgb(_jpeg) -> sensor_msgs/CompressedImage (image_transport's `compressed`)."""
    data = np.frombuffer(jpeg_bytes(img, ctx.jpeg_quality), np.uint8)
    return ts.msg("sensor_msgs/msg/CompressedImage",
                  header=header(ts, img.stamp, ctx.frame(img.frame_id or "camera_optical")),
                  format=JPEG_FORMAT, data=data)


def depth_image(ts: TypeStore, d: m.DepthImage, ctx: Context) -> Any:
    """camera/depth -> sensor_msgs/Image 32FC1 (REP-118: metres, +inf where nothing returned)."""
    arr = np.ascontiguousarray(d.depth, dtype="<f4")
    h, w = arr.shape
    return ts.msg("sensor_msgs/msg/Image", header=header(ts, d.stamp, ctx.frame(d.frame_id or "camera_optical")),
                  height=h, width=w, encoding="32FC1", is_bigendian=0, step=4 * w,
                  data=np.frombuffer(arr.tobytes(), np.uint8))


def saliency_grey(s: m.Saliency, scale: Sequence[float]) -> np.ndarray:
    """The coarsest level's fused scores as uint8, 255 = that level's full scale (clipped to 0..255).

    Why the coarsest fused level: it is the map the robot acts on (the anchor tile, hence the
    heading, and the "visible" test come from it) and it already folds the finer levels in through
    the fusion. One pixel per tile: the tiles are the measurement, a viewer scales them up. A level
    without fused scores (a pyramid of one level) shows its raw scores, whose full scale is 1."""
    i = len(s.levels) - 1
    lv = s.levels[i]
    if lv.fused is None:
        scores, full = lv.raw, 1.0
    elif i < len(scale):
        scores, full = lv.fused, float(scale[i])
    else:
        raise ValueError(f"saliency has {len(s.levels)} levels, the full scale covers {len(scale)}")
    return np.rint(np.clip(np.asarray(scores, np.float64) / full, 0.0, 1.0) * 255.0).astype(np.uint8)


def saliency_image(ts: TypeStore, s: m.Saliency, ctx: Context) -> Any:
    """perception/saliency -> sensor_msgs/Image mono8 (saliency_grey), in the camera's optical frame
    (the tile grid covers the camera image; its pixels are tiles, so camera_info's K does not apply).
    mono8 rather than 32FC1: RViz2's Image display and rqt_image_view show mono8 as it is, whereas a
    float image is stretched to each frame's own min..max by default, which would undo the absolute
    scale."""
    grey = np.ascontiguousarray(saliency_grey(s, ctx.saliency_scale))
    h, w = grey.shape
    return ts.msg("sensor_msgs/msg/Image", header=header(ts, s.stamp, ctx.frame(s.frame_id or "camera_optical")),
                  height=h, width=w, encoding="mono8", is_bigendian=0, step=w, data=grey.ravel())


def occupancy_grid(ts: TypeStore, g: m.OccupancyGrid, ctx: Context) -> Any:
    """planner/grid -> nav_msgs/OccupancyGrid. Same layout on both sides: row-major, row = y,
    cell (0, 0)'s corner at origin; values -1 unknown, 0 free, 100 occupied."""
    rows, cols = g.cells.shape
    info = ts.msg("nav_msgs/msg/MapMetaData", map_load_time=ros_time(ts, g.stamp), resolution=float(g.resolution),
                  width=cols, height=rows, origin=pose_xy_yaw(ts, g.origin[0], g.origin[1], 0.0))
    return ts.msg("nav_msgs/msg/OccupancyGrid", header=header(ts, g.stamp, ctx.frame(g.frame_id or "odom")),
                  info=info, data=np.ascontiguousarray(g.cells, np.int8).ravel())


def path(ts: TypeStore, s: m.PlannerState, ctx: Context) -> Any:
    """planner/state's path -> nav_msgs/Path, each pose facing the next point (an empty Path when the
    planner has none, so RViz clears the old one)."""
    frame = ctx.frame(s.frame_id or "odom")
    pts = np.zeros((0, 2)) if s.path is None else np.asarray(s.path, np.float64).reshape(-1, 2)
    poses = []
    for i, (x, y) in enumerate(pts):
        j = min(i + 1, len(pts) - 1)
        k = j - 1 if j == i else i
        yaw = math.atan2(pts[j, 1] - pts[k, 1], pts[j, 0] - pts[k, 0]) if len(pts) > 1 else 0.0
        poses.append(ts.msg("geometry_msgs/msg/PoseStamped", header=header(ts, s.stamp, frame),
                            pose=pose_xy_yaw(ts, x, y, yaw)))
    return ts.msg("nav_msgs/msg/Path", header=header(ts, s.stamp, frame), poses=poses)


def behaviour_state(ts: TypeStore, s: m.PlannerState, ctx: Context) -> Any:
    """planner/state -> std_msgs/String: the behaviour state's name (PURSUE, ACTIVE_SEARCH, ...)."""
    return ts.msg("std_msgs/msg/String", data=s.state)


def heading_pose(ts: TypeStore, h: m.Heading, ctx: Context) -> Any | None:
    """memory/heading -> geometry_msgs/PoseStamped in odom: an arrow at the robot (newest odometry)
    pointing along the fused bearing. None while memory has no heading (source none)."""
    if h.source == "none":
        return None
    x, y = (ctx.odom.pose.position[0], ctx.odom.pose.position[1]) if ctx.odom is not None else (0.0, 0.0)
    return ts.msg("geometry_msgs/msg/PoseStamped", header=header(ts, h.stamp, ctx.frame(h.frame_id or "odom")),
                  pose=pose_xy_yaw(ts, x, y, h.bearing_world))


def clock(ts: TypeStore, c: m.Clock, ctx: Context) -> Any:
    """clock -> rosgraph_msgs/Clock, so ROS nodes with use_sim_time follow a lockstep simulation."""
    return ts.msg("rosgraph_msgs/msg/Clock", clock=ros_time(ts, c.stamp))


# --- inbound: ROS -> ours ------------------------------------------------------------------------

TELEOP_SOURCE = "ros2_teleop"


def twist_in(ts: TypeStore, msg: Any, now: float) -> m.Twist:
    """geometry_msgs/Twist or TwistStamped -> our cmd_vel: forward speed linear.x and yaw rate
    angular.z (a differential base ignores the other four), unclamped: the teleop gate clamps."""
    tw = msg.twist if hasattr(msg, "twist") else msg
    v, w = float(tw.linear.x), float(tw.angular.z)
    if not (math.isfinite(v) and math.isfinite(w)):
        raise InboundError(f"non-finite velocity ({v}, {w})", "non-finite")
    try:
        return m.Twist(stamp=now, frame_id="base_link", linear=max(-m.MAX_LINEAR, min(m.MAX_LINEAR, v)),
                       angular=max(-m.MAX_ANGULAR, min(m.MAX_ANGULAR, w)), source=TELEOP_SOURCE)
    except ValidationError as exc:
        raise InboundError(str(exc.errors()[0]["msg"]), "invalid twist") from None


def goal_in(ts: TypeStore, msg: Any, now: float) -> m.Goal:
    """std_msgs/String -> goal: the prompt naming the target ('red water tower')."""
    prompt = str(msg.data).strip()
    if not prompt:
        raise InboundError("blank prompt", "blank prompt")
    try:
        return m.Goal(stamp=now, prompt=prompt)
    except ValidationError as exc:
        raise InboundError(str(exc.errors()[0]["msg"]), "invalid goal") from None
