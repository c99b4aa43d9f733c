"""One decoded bus message -> the Rerun log calls it becomes, and the times to log them at.

Pure: no file, no bus, no recording stream. `Scene.entities(stream, msg)` returns
[(entity path, archetype)], `times(index, msg)` the timelines; the caller (sink.py) sets the times
and logs. A Scene keeps across messages only what one message cannot say alone: the robot's trail
(odom), the rays of the visible sightings, the camera image size (to lay the saliency tiles over
the pixels they score), the last behaviour state (to log transitions) and the last robot position.

Entity tree (one Rerun space each for the camera, the world and the timelines):
  camera/image, camera/saliency/L<i>/raw|fused, camera/anchor, camera/target_boxes
      the camera picture with every level's saliency on the absolute heat scale (heat.py);
  scale/colorbar, scale/legend                  that scale, stated (static);
  depth/image                                   the depth frame (metres);
  status/perception                             prompt, visibility, anchor score (text);
  world/...                                     top-down in the REP-103 world frame (x forward,
      y left, z up; the services' `odom` frame, which is the world in simulation): grid, frontiers
      (every candidate), frontier (the chosen one), goal, path, robot/trail/<k> (the trail in
      segments of TRAIL_SEGMENT points), robot/pose, heading,
      keyframes (memory's keyframe rays: committed purple, provisional grey), rays (every visible
      sighting), target_estimate, observation;
  world/ground_truth/...                        simulation only (episode/events): true target,
      true robot pose, true bearing, in its own entity so the eye sees where perception is wrong;
  timeline/...                                  behaviour state, visibility, heading confidence,
      cmd_vel, per-level best score, true visible fraction (rr.Scalars);
  log/transitions, log/goal, log/episode        text events (rr.TextLog).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, get_args

import numpy as np
import rerun as rr

from ezreal.view import heat
from shared import messages as m

STATES: tuple[str, ...] = get_args(m.BehaviourState)
VISIBILITY_CODE = {"occluded": 0.0, "partial": 1.0, "visible": 2.0}
WALL_CLOCK_FROM_S = 1e9  # a stamp at or after this is Unix time (the robot); before it, sim time (lockstep)
TRAIL_MAX = 20000        # odom points kept for the trail: hours at 10 Hz, bounded memory live
TRAIL_SEGMENT = 64       # odom points per trail entity: what one odom message re-logs at most
RAYS_MAX = 2000
RAY_LENGTH_M = 30.0
HEADING_LENGTH_M = 5.0

Call = tuple[str, Any]


@dataclass(frozen=True)
class Time:
    """One timeline value: kind is "sequence", "duration" (s) or "timestamp" (Unix s)."""

    timeline: str
    kind: str
    value: float | int


FROM_MESSAGE = -1  # times(frame=...): take the frame from the message's own seq


def message_seq(msg: m.Message) -> int | None:
    """The camera frame a message names itself (its seq, or clock's step); None where it has none."""
    seq = getattr(msg, "seq", None)
    if seq is None:
        seq = getattr(msg, "step", None)
    return seq if isinstance(seq, int) and not isinstance(seq, bool) else None


def times(index: int, msg: m.Message, frame: int | None = FROM_MESSAGE) -> list[Time]:
    """Where message number `index` (0-based, in arrival / file order) goes on the timelines:
    `message` (one step per message: as many time points as messages), `frame` (the camera frame it
    derives from, where it has one: its own seq unless the caller placed it, see sink.FrameClock)
    and its own stamp: `sim_time` for simulated seconds (lockstep), `wall_time` for Unix time. Two
    stamp timelines, not one, because Rerun keeps one kind per timeline and a stack can mix both (a
    sim episode beside a wall-clock recorder)."""
    out = [Time("message", "sequence", index)]
    seq = message_seq(msg) if frame == FROM_MESSAGE else frame
    if seq is not None:
        out.append(Time("frame", "sequence", seq))
    if msg.stamp >= WALL_CLOCK_FROM_S:
        out.append(Time("wall_time", "timestamp", float(msg.stamp)))
    else:
        out.append(Time("sim_time", "duration", float(msg.stamp)))
    return out


def _xyz(xy: tuple[float, float] | np.ndarray, z: float = 0.0) -> list[float]:
    return [float(xy[0]), float(xy[1]), z]


def _yaw(pose: m.Pose) -> float:
    x, y, z, w = pose.orientation
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def _ray(bearing: float, length: float) -> list[float]:
    return [length * math.cos(bearing), length * math.sin(bearing), 0.0]


GRID_COLOURS = {-1: (128, 128, 128), 0: (235, 235, 235), 100: (20, 20, 20)}


def grid_texture(cells: np.ndarray) -> np.ndarray:
    """(rows, cols, 3) uint8: unknown grey, free light, occupied dark (any value > 50 occupied)."""
    rgb = np.empty((*cells.shape, 3), np.uint8)
    rgb[...] = GRID_COLOURS[-1]
    rgb[cells == 0] = GRID_COLOURS[0]
    rgb[cells > 50] = GRID_COLOURS[100]
    return rgb


def grid_mesh(grid: m.OccupancyGrid) -> rr.Mesh3D:
    """The grid as one textured quad on z = 0 of the world frame. Cell [row, col] covers
    x in origin_x + col*res, y in origin_y + row*res (services/planner/occupancy.py), so texture
    row r (texcoord v = r/rows) lies at y = origin_y + r*res: no flip, the picture is the map."""
    rows, cols = grid.cells.shape
    x0, y0 = grid.origin
    x1, y1 = x0 + cols * grid.resolution, y0 + rows * grid.resolution
    return rr.Mesh3D(vertex_positions=[[x0, y0, 0.0], [x1, y0, 0.0], [x1, y1, 0.0], [x0, y1, 0.0]],
                     triangle_indices=[[0, 1, 2], [0, 2, 3]],
                     vertex_texcoords=[[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]],
                     albedo_texture=grid_texture(grid.cells))


@dataclass
class Scene:
    """What the picture remembers between messages (see the module docstring)."""

    image_size: tuple[int, int] | None = None  # (width, height) of the camera image
    robot_xy: tuple[float, float] | None = None
    trail: list[tuple[float, float]] = field(default_factory=list)  # the last TRAIL_MAX (+ a segment) points
    trail_count: int = 0  # odom points ever added: which trail segment the next one belongs to
    rays: list[tuple[float, float, float]] = field(default_factory=list)  # (x, y, bearing) of visible sightings
    state: str | None = None
    prompt: str | None = None

    @staticmethod
    def static() -> list[Call]:
        """Logged once, timeless: the world frame's axes and the saliency scale with its legend."""
        return [
            ("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP),
            ("scale/colorbar", rr.Image(heat.colorbar())),
            ("scale/legend", rr.TextDocument(heat.scale_text())),
            ("timeline/state/legend", rr.TextDocument(
                "behaviour state codes: " + ", ".join(f"{i} {s}" for i, s in enumerate(STATES)))),
            ("timeline/visibility/legend", rr.TextDocument(
                "visibility codes: " + ", ".join(f"{int(v)} {k}" for k, v in VISIBILITY_CODE.items()))),
        ]

    def entities(self, stream: str, msg: m.Message) -> list[Call]:
        """The log calls of one message of `stream`; [] for a stream the picture does not show."""
        handler = _HANDLERS.get(stream)
        return handler(self, msg) if handler else []

    # --- camera -------------------------------------------------------------------------------

    def _image(self, msg: m.Image) -> list[Call]:
        self.image_size = (msg.width, msg.height)
        if msg.encoding == "jpeg":  # the viewer decodes it: no decode and re-encode here
            return [("camera/image", rr.EncodedImage(contents=msg.data, media_type="image/jpeg"))]
        return [("camera/image", rr.Image(msg.to_array()))]

    def _info(self, msg: m.CameraInfo) -> list[Call]:
        self.image_size = (msg.width, msg.height)
        return []

    def _depth(self, msg: m.DepthImage) -> list[Call]:
        d = np.where(np.isfinite(msg.depth), msg.depth, 0.0).astype(np.float32)  # inf: no return -> 0
        return [("depth/image", rr.DepthImage(d, meter=1.0))]

    def _saliency(self, msg: m.Saliency) -> list[Call]:
        out: list[Call] = []
        for i, level in enumerate(msg.levels):
            out.append((f"camera/saliency/L{i}/raw", rr.Image(heat.heat_rgba(level.raw, self.image_size),
                                                              draw_order=10.0 + i)))
            if level.fused is not None:
                out.append((f"camera/saliency/L{i}/fused", rr.Image(heat.heat_rgba(level.fused, self.image_size),
                                                                    draw_order=20.0 + i)))
            out.append((f"timeline/saliency_max/L{i}", rr.Scalars(float(np.max(level.raw)))))
        return out

    def _target(self, msg: m.TargetObservation) -> list[Call]:
        visible = msg.visibility != "occluded"
        colour = {"visible": (0, 255, 0), "partial": (255, 200, 0), "occluded": (160, 160, 160)}[msg.visibility]
        out: list[Call] = [
            ("camera/anchor", rr.Points2D([msg.anchor_pixel], radii=6.0, colors=[colour],
                                          labels=[f"{msg.visibility} {msg.anchor_score:.2f}"], draw_order=30.0)),
            ("status/perception", rr.TextDocument(
                f"prompt: {msg.prompt}\nvisibility: {msg.visibility}\nanchor {tuple(msg.anchor)} score "
                f"{msg.anchor_score:.3f} (heat scale {heat.SCALE[0]:g}..{heat.SCALE[1]:g})\n"
                f"bearing (world) {math.degrees(msg.bearing_world):.1f} deg\nencoder: {msg.encoder}")),
            ("timeline/visibility", rr.Scalars(VISIBILITY_CODE[msg.visibility])),
        ]
        # the target's own pixels only where it is seen: no box on an occluded frame
        boxes = msg.target_boxes if visible else np.zeros((0, 4), np.int32)
        out.append(("camera/target_boxes", rr.Boxes2D(array=boxes.astype(np.float32), array_format=rr.Box2DFormat.XYXY,
                                                      colors=[colour], draw_order=31.0) if len(boxes)
                    else rr.Clear(recursive=False)))
        p = msg.robot_pose.position
        origin = [p[0], p[1], 0.0]
        out.append(("world/observation", rr.Arrows3D(origins=[origin], vectors=[_ray(msg.bearing_world, RAY_LENGTH_M)],
                                                     colors=[colour], labels=[msg.visibility])))
        if visible:
            self.rays.append((p[0], p[1], msg.bearing_world))
            del self.rays[:-RAYS_MAX]
            out.append(("world/rays", rr.Arrows3D(origins=[[x, y, 0.0] for x, y, _ in self.rays],
                                                  vectors=[_ray(b, RAY_LENGTH_M) for *_, b in self.rays],
                                                  colors=[(0, 180, 0, 90)], radii=0.03)))
        return out

    # --- base ---------------------------------------------------------------------------------

    def _odom(self, msg: m.Odometry) -> list[Call]:
        p = msg.pose.position
        self.robot_xy = (p[0], p[1])
        return [*self._trail_segment(self.robot_xy),
                ("world/robot/pose", rr.Arrows3D(origins=[_xyz(p)], vectors=[_ray(_yaw(msg.pose), 1.0)],
                                                 colors=[(0, 120, 255)], labels=["robot"]))]

    def _trail_segment(self, xy: tuple[float, float]) -> list[Call]:
        """The trail, incrementally: only the open segment (at most TRAIL_SEGMENT + 1 points, joined
        to the one before by its last point) is re-logged, on world/robot/trail/<k>; older segments
        stay on screen as they were logged, and the one that falls out of the last TRAIL_MAX points
        is cleared. Found in review: the whole trail (up to TRAIL_MAX points) was re-logged on
        every odometry message, quadratic in the episode's length."""
        k, i = divmod(self.trail_count, TRAIL_SEGMENT)
        self.trail_count += 1
        self.trail.append(xy)
        if len(self.trail) > TRAIL_MAX + TRAIL_SEGMENT:  # trimmed a segment at a time: amortised O(1)
            del self.trail[:len(self.trail) - TRAIL_MAX]
        points = self.trail[-(i + 2):] if k > 0 else self.trail[-(i + 1):]
        out: list[Call] = [(f"world/robot/trail/{k}", rr.LineStrips3D([[_xyz(q) for q in points]],
                                                                      colors=[(0, 120, 255)], radii=0.05))]
        old = k - TRAIL_MAX // TRAIL_SEGMENT
        if i == 0 and old >= 0:
            out.append((f"world/robot/trail/{old}", rr.Clear(recursive=False)))
        return out

    def _cmd(self, msg: m.Twist) -> list[Call]:
        return [("timeline/cmd_vel/linear", rr.Scalars(msg.linear)),
                ("timeline/cmd_vel/angular", rr.Scalars(msg.angular))]

    # --- memory -------------------------------------------------------------------------------

    def _heading(self, msg: m.Heading) -> list[Call]:
        out: list[Call] = [("timeline/heading_confidence", rr.Scalars(msg.confidence)),
                           ("world/heading", self._heading_arrow(msg))]
        out.append(("world/keyframes", keyframe_rays(msg.keyframe_rays)))
        if msg.target_xy is not None:
            sigma = msg.target_range_sigma_m or 0.5
            out.append(("world/target_estimate", rr.Points3D([_xyz(msg.target_xy)], radii=[max(0.3, sigma)],
                                                             colors=[(255, 0, 255, 120)], labels=["target estimate"])))
        else:
            out.append(("world/target_estimate", rr.Clear(recursive=False)))
        return out

    def _heading_arrow(self, msg: m.Heading) -> Any:
        """The fused heading from the robot, or a Clear when there is none to draw. Found in review:
        a heading of source "none" (memory has no target) logged nothing, so the last arrow stayed
        on screen as if memory still pointed somewhere."""
        if self.robot_xy is None or msg.source == "none":
            return rr.Clear(recursive=False)
        return rr.Arrows3D(origins=[_xyz(self.robot_xy, 0.1)], vectors=[_ray(msg.bearing_world, HEADING_LENGTH_M)],
                           colors=[(255, 0, 255)], radii=0.08,
                           labels=[f"{msg.source} heading, confidence {msg.confidence:.2f}, "
                                   f"{msg.keyframe_count} keyframes"])

    # --- planner ------------------------------------------------------------------------------

    def _grid(self, msg: m.OccupancyGrid) -> list[Call]:
        return [("world/grid", grid_mesh(msg))]

    def _state(self, msg: m.PlannerState) -> list[Call]:
        out: list[Call] = [("timeline/state", rr.Scalars(float(STATES.index(msg.state))))]
        if msg.state != self.state:
            out.append(("log/transitions", rr.TextLog(
                f"{self.state or '-'} -> {msg.state}: {msg.reason}" if msg.reason else f"{self.state or '-'} -> "
                f"{msg.state}", level=rr.TextLogLevel.INFO)))
            self.state = msg.state
        for name, xy, colour in (("frontier", msg.frontier, (255, 140, 0)), ("goal", msg.goal, (255, 0, 0))):
            out.append((f"world/{name}", rr.Points3D([_xyz(xy, 0.2)], radii=[0.4], colors=[colour], labels=[name])
                        if xy is not None else rr.Clear(recursive=False)))
        out.append(("world/frontiers", rr.Points3D([_xyz(q, 0.1) for q in msg.frontiers], radii=0.2,
                                                   colors=[(255, 200, 120)])
                    if len(msg.frontiers) else rr.Clear(recursive=False)))
        path = msg.path
        out.append(("world/path", rr.LineStrips3D([[_xyz(q, 0.05) for q in path]], colors=[(255, 60, 60)], radii=0.06)
                    if path is not None and len(path) >= 2 else rr.Clear(recursive=False)))
        return out

    # --- task and ground truth ----------------------------------------------------------------

    def _goal(self, msg: m.Goal) -> list[Call]:
        self.prompt = msg.prompt
        return [("log/goal", rr.TextLog(f"goal {msg.episode_id or '-'}: {msg.prompt!r}", level=rr.TextLogLevel.INFO))]

    def _episode(self, msg: m.EpisodeEvent) -> list[Call]:
        p = msg.robot_pose.position
        t = msg.target_position
        out: list[Call] = [
            ("world/ground_truth/target", rr.Points3D([[t[0], t[1], 0.0]], radii=[0.6], colors=[(0, 200, 200)],
                                                      labels=["true target"])),
            ("world/ground_truth/robot", rr.Points3D([_xyz(p)], radii=[0.25], colors=[(0, 200, 200)])),
            ("world/ground_truth/bearing", rr.Arrows3D(origins=[_xyz(p)], vectors=[[t[0] - p[0], t[1] - p[1], 0.0]],
                                                       colors=[(0, 200, 200, 120)], radii=0.03,
                                                       labels=[f"true bearing, {msg.target_distance:.1f} m"])),
            ("timeline/ground_truth/visible_fraction", rr.Scalars(msg.target_visible_fraction)),
        ]
        if msg.kind != "step" or msg.collision:
            what = "collision" if msg.kind == "step" else msg.kind
            out.append(("log/episode", rr.TextLog(
                f"episode {what}: {msg.scenario} seed {msg.seed}, {msg.collisions} collisions"
                f"{', ' + msg.reason if msg.reason else ''}",
                level=rr.TextLogLevel.WARN if msg.collision else rr.TextLogLevel.INFO)))
        return out


def keyframe_rays(rays: np.ndarray) -> Any:
    """memory's keyframes as rays from where each was taken: committed purple, provisional grey."""
    if not len(rays):
        return rr.Clear(recursive=False)
    return rr.Arrows3D(origins=[[x, y, 0.05] for x, y, _, _ in rays],
                       vectors=[_ray(float(b), RAY_LENGTH_M) for _, _, b, _ in rays],
                       colors=[(170, 0, 255, 160) if c >= 0.5 else (150, 150, 150, 160) for *_, c in rays],
                       radii=0.04)


_HANDLERS = {
    "camera/rgb": Scene._image, "camera/info": Scene._info, "camera/depth": Scene._depth,
    "perception/saliency": Scene._saliency, "perception/target": Scene._target,
    "odom": Scene._odom, "cmd_vel": Scene._cmd, "memory/heading": Scene._heading,
    "planner/grid": Scene._grid, "planner/state": Scene._state, "goal": Scene._goal, "episode/events": Scene._episode,
}
SHOWN_STREAMS = frozenset(_HANDLERS)
