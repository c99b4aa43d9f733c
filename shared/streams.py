"""The stream catalogue: which model travels on which stream, with which QoS.

QoS follows the design brief: bulky perception streams drop on congestion and are read latest-only,
so a slow consumer never stalls a session; commands and state transitions block and go at high
priority, so they are never silently lost.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum

from pydantic import BaseModel

from shared import messages as m


class QoS(Enum):
    STREAM = "stream"      # drop on congestion, data priority, latest-only receivers
    CONTROL = "control"    # block on congestion, interactive-high priority, express
    STATE = "state"        # block on congestion, data priority (low-rate, must arrive)


@dataclass(frozen=True)
class Stream:
    name: str
    model: type[BaseModel]
    qos: QoS
    doc: str


_CATALOGUE = [
    Stream("camera/rgb", m.Image, QoS.STREAM, "RGB frames from the robot camera"),
    Stream("camera/rgb_jpeg", m.Image, QoS.STREAM, "JPEG copy of camera/rgb for consumers across a network"),
    Stream("camera/depth", m.DepthImage, QoS.STREAM, "metric depth aligned with camera/rgb"),
    Stream("camera/segmentation", m.Segmentation, QoS.STREAM, "sim ground-truth class per pixel"),
    Stream("camera/info", m.CameraInfo, QoS.STATE, "intrinsics K and camera extrinsics"),
    Stream("odom", m.Odometry, QoS.CONTROL, "base_link pose in odom, body velocity"),
    Stream("cmd_vel", m.Twist, QoS.CONTROL, "velocity command to the base (m/s, rad/s)"),
    Stream("goal", m.Goal, QoS.STATE, "text prompt naming the target"),
    Stream("perception/saliency", m.Saliency, QoS.STREAM, "tile scores of every pyramid level"),
    Stream("perception/target", m.TargetObservation, QoS.CONTROL, "target direction and visibility"),
    Stream("memory/heading", m.Heading, QoS.CONTROL, "fused heading toward the target"),
    Stream("planner/grid", m.OccupancyGrid, QoS.STREAM, "occupancy grid window around the robot"),
    Stream("planner/state", m.PlannerState, QoS.STATE, "behaviour state, frontier and path"),
    Stream("base/status", m.BaseStatus, QoS.STATE, "battery, mode, faults of the base"),
    Stream("base/estop", m.EmergencyStop, QoS.CONTROL, "latch or clear the emergency stop"),
    Stream("clock", m.Clock, QoS.CONTROL, "simulated time (lockstep)"),
    Stream("episode/events", m.EpisodeEvent, QoS.STATE, "simulator ground truth for evaluation"),
]

STREAMS: dict[str, Stream] = {s.name: s for s in _CATALOGUE}


def get(name: str) -> Stream:
    try:
        return STREAMS[name]
    except KeyError:
        raise KeyError(f"unknown stream {name!r}; known: {', '.join(sorted(STREAMS))}") from None
