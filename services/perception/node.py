"""The thin Zenoh node binding the pure pipeline to the bus (role "perception").

In:  camera/rgb (latest only; node.rgb_stream = "camera/rgb_jpeg" on a remote host), camera/info, goal,
     odom, camera/depth (unless node.use_depth is false), camera/segmentation (oracle).
Out: perception/saliency (every level, raw and fused) and perception/target (TargetObservation).

- Latest frame only: the image inbox is read with take(), so a slow encoder skips stale frames
  instead of working through a queue of them.
- Depth and segmentation are matched to the image by seq (the camera and the simulator publish
  them with the image's seq), kept in small dicts by seq. Odometry is matched by seq in lockstep
  (the simulator's odom k of frame k); live, by stamp: the sample nearest the image's stamp (both
  are host wall time), since the Scout driver publishes odometry without a seq (found in review:
  every live frame waited node.aux_wait_ms, then took the newest, ~200 ms after its exposure).
  Live, the node waits up to node.aux_wait_ms for a missing one (depth or segmentation of a kind
  that has arrived before; odometry while none is stamped at or after the image), then goes
  without (depth) or falls back to the newest odometry (none within
  node.odom_match_tolerance_s of the image), and counts it (no_depth_for_seq, odom_fallback).
- Lockstep (--clock sim): a frame is processed only once everything it depends on is in: its own
  odom, depth (with node.use_depth) and segmentation (oracle), and camera/info, whether or not one
  of them has ever arrived (frame 0 raced its odometry and camera model before, issue 21). The wait
  is bounded by node.lockstep_aux_wait_ms, counted (lockstep_aux_timeouts, lockstep_missing). A
  frame the simulator re-sends while it waits for its command is answered with the observation
  already computed for it (resent_frames), never computed twice.
- Every image that arrives while a goal is set gets exactly one perception/target (lockstep: the
  simulator waits for the planner, which waits for perception). A frame that cannot be processed
  yields an "occluded" observation, logged and counted, never silence. A goal whose prompt the
  encoder cannot ground (a closed vocabulary: "a purple elephant" to the compact encoder) is one of
  them: its frames count as ungroundable_frames, and the reason, with the prompts the encoder knows,
  is in health.extra.goal_error (shown by `ezreal status`) until a goal it can ground arrives. With
  no goal yet the frame is only counted.
- Encoder weights load lazily in setup(), with torch/OpenCV threads from the config.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections import OrderedDict, deque
from typing import Any

import numpy as np

from services.perception.config import PerceptionConfig
from services.perception.encoders import make_encoder
from services.perception.encoders.base import FrameAux, UngroundablePrompt
from services.perception.pipeline import Options, Pipeline, Result, depth_at
from shared import messages as m
from shared.geometry import SE3, CameraIntrinsics, camera_pose_in_base, world_ray, yaw_of
from shared.log import RateLimitedLog
from shared.runner import Node, NodeContext

log = logging.getLogger("ezreal.perception")


class _BySeq:
    """Thread-safe seq -> message dict of bounded size (subscriber threads write, the loop reads)."""

    def __init__(self, size: int) -> None:
        self._d: OrderedDict[int, Any] = OrderedDict()
        self._size = size
        self._lock = threading.Lock()
        self.newest: Any = None

    def put(self, msg: Any) -> None:
        with self._lock:
            self._d[int(msg.seq)] = msg
            self._d.move_to_end(int(msg.seq))
            while len(self._d) > self._size:
                self._d.popitem(last=False)
            self.newest = msg

    def get(self, seq: int) -> Any:
        with self._lock:
            return self._d.get(seq)


# Odometry samples kept to match a live frame by stamp: ~5 s of a 50 Hz base, so a frame that waited
# in its inbox behind a slow encoder still finds the instant it was exposed at.
ODOM_HISTORY = 256


class _Odometry(_BySeq):
    """Odometry by seq (lockstep: the simulator's odom k of frame k) and, for a live frame, by stamp.

    Found in review: the Scout driver publishes Odometry without a seq (all 0), so matching a live
    frame by seq waited node.aux_wait_ms and took the newest, ~200 ms after the exposure. Image and
    odometry stamps are both the host's wall clock, so the sample stamped nearest the image is the
    pose it was taken from. Kept in arrival order and searched linearly: a few hundred samples, and a
    stamp out of order (another clock, a corrupt sender) cannot stick in the buffer for good."""

    def __init__(self, size: int, history: int = ODOM_HISTORY) -> None:
        super().__init__(size)
        self._recent: deque[Any] = deque(maxlen=history)

    def put(self, msg: Any) -> None:
        super().put(msg)
        with self._lock:
            self._recent.append(msg)

    def settled(self, stamp: float) -> Any:
        """The sample nearest `stamp` once one stamped at or after it is in (no later sample can
        then come nearer), else None."""
        with self._lock:
            if not any(o.stamp >= stamp for o in reversed(self._recent)):
                return None
        near = self.nearest(stamp)
        return near[0] if near is not None else None

    def nearest(self, stamp: float) -> tuple[Any, float] | None:
        """(the sample stamped nearest `stamp`, |its stamp - stamp|), or None before any arrived."""
        with self._lock:
            if not self._recent:
                return None
            best = min(self._recent, key=lambda o: abs(o.stamp - stamp))
        return best, abs(best.stamp - stamp)


class PerceptionNode(Node):
    role = "perception"
    impl = "pyramid"
    period_s = 0.05
    _info_seen: Any = None  # the camera/info message last checked (camera_model_problem)
    _info_good: m.CameraInfo | None = None  # the newest one that passed

    def __init__(self, pc: PerceptionConfig, encoder_name: str | None = None, impl: str | None = None) -> None:
        self.pc = pc
        self.encoder_name = encoder_name or pc.encoder
        self.impl = impl or pc.impl
        self.options = Options.from_config(pc, self.encoder_name, impl=self.impl)
        self.pipeline: Pipeline | None = None

    # --- setup ---------------------------------------------------------------------------------
    def setup(self, ctx: NodeContext) -> None:
        self.ctx = ctx
        import cv2
        import torch

        torch.set_num_threads(self.pc.torch_threads)
        cv2.setNumThreads(self.pc.torch_threads)
        if ctx.clock.kind == "sim":  # lockstep: the same frame gives the same scores, run after run
            torch.use_deterministic_algorithms(True, warn_only=True)
        self.pipeline = Pipeline(make_encoder(self.encoder_name, self.pc), self.options)
        bus = ctx.bus
        n = self.pc.node.seq_buffer
        self.odom, self.depth, self.seg = _Odometry(n), _BySeq(n), _BySeq(n)
        self.rgb = bus.subscribe(self.pc.node.rgb_stream, depth=1)
        self.info = bus.subscribe("camera/info", depth=1)
        self.goal = bus.subscribe("goal", depth=1)
        bus.subscribe("odom", depth=1, on_message=self.odom.put)
        if self.pc.node.use_depth:  # else depth_at_anchor stays None and nothing waits for depth
            bus.subscribe("camera/depth", depth=1, on_message=self.depth.put)
        self.needs_seg = self.encoder_name == "oracle"
        if self.needs_seg:
            bus.subscribe("camera/segmentation", depth=1, on_message=self.seg.put)
        self.pub_target = bus.publisher("perception/target")
        self.pub_saliency = bus.publisher("perception/saliency") if self.pc.node.publish_saliency else None
        self.lockstep = ctx.clock.kind == "sim"
        self.counts = {"frames": 0, "frames_without_goal": 0, "odom_fallback": 0, "no_odom": 0,
                       "no_depth_for_seq": 0, "no_seg_for_seq": 0, "failed_frames": 0, "default_intrinsics": 0,
                       "lockstep_aux_timeouts": 0, "resent_frames": 0, "ungroundable_frames": 0,
                       **dict.fromkeys(("rejected_frames", *_REJECTED.values(), "failed_saliency"), 0)}
        self.lockstep_missing: dict[str, int] = {}
        self._answer: tuple[tuple, list[tuple[Any, Any]]] | None = None  # (frame key, what went out)
        self._rlog = RateLimitedLog(ctx.log)
        ctx.health.extra.update(encoder=self.encoder_name, impl=self.impl, counts=self.counts,
                                lockstep_missing=self.lockstep_missing)

    # --- step ----------------------------------------------------------------------------------
    def step(self) -> None:
        goal: m.Goal | None = self.goal.latest()
        if goal is not None:  # the episode runner starts the simulator once every service holds it
            self.ctx.health.extra["goal"] = goal.episode_id or goal.prompt
        img = self.rgb.take()
        if img is None:
            return
        t0 = time.perf_counter()
        if goal is None:
            self.counts["frames_without_goal"] += 1
            return
        seq = int(img.seq)
        if self._resent(img, goal):
            return
        rgb = self._decode(img)
        if rgb is None:  # rejected and counted as a decode error: no frame to answer
            return
        self.counts["frames"] += 1
        odom, depth, seg = self._wait_aux(seq, float(img.stamp))
        camera = self._frame_camera(rgb)
        if camera is None:
            return
        K, T_base_cam = camera
        depth = self._fits(depth, "camera/depth", rgb, exact=False)
        seg = self._fits(seg, "camera/segmentation", rgb, exact=True)
        T_world_base, frame_id = self._pose(odom)
        aux = FrameAux(labels=seg.labels if seg is not None else None,
                       classes=list(seg.classes) if seg is not None else [], target_kind=goal.target_kind)
        try:
            res = self.pipeline.run(rgb, goal.prompt, K, aux)
        except UngroundablePrompt as exc:
            self._ungroundable(img, goal, (K, T_base_cam, T_world_base, frame_id, t0), exc)
            return
        except Exception as exc:
            self._fail(img, goal, (K, T_base_cam, T_world_base, frame_id, t0), "pipeline", "perception failed", exc)
            return
        try:
            d, bearing_world = self._world(K, T_base_cam, T_world_base, res.anchor_pixel)
            dep = None
            if depth is not None:
                dep = self._depth(depth.depth, res, rgb.shape[1], rgb.shape[0])
            latency = (time.perf_counter() - t0) * 1e3
            obs = self._observation(img, goal, res, d, bearing_world, T_world_base, frame_id, dep, latency)
        except Exception as exc:  # e.g. a non-finite statistic: never go silent in lockstep
            self._fail(img, goal, (K, T_base_cam, T_world_base, frame_id, t0), "message", "bad observation", exc)
            return
        self.ctx.health.extra.pop("goal_error", None)
        out: list[tuple[Any, Any]] = [(self.pub_target, obs)]
        if self.pub_saliency is not None:
            try:
                out.append((self.pub_saliency, saliency_message(res, seq, img.stamp, goal.prompt)))
            except Exception as exc:  # the scores are for display: the target still goes out
                self.counts["failed_saliency"] += 1
                self._rlog.warning("saliency", "frame %d: no saliency message (%r)", seq, exc)
        self._publish(img, goal, out)
        self.ctx.health.latency(latency)
        self.ctx.health.extra["last_timing_ms"] = {k: round(v, 2) for k, v in res.timing.items()}

    # --- what a frame is checked against before it is processed ---------------------------------
    def _decode(self, img: m.Image) -> np.ndarray | None:
        """The frame's pixels, or None after counting it as a decode error of the image stream: a
        JPEG whose data does not decode is as malformed as bytes that are not msgpack."""
        try:
            return img.to_array()
        except m.ImageDecodeError as exc:
            self._reject(self.pc.node.rgb_stream, exc.kind, f"frame {img.seq}: {exc.reason}")
        except Exception as exc:
            self._reject(self.pc.node.rgb_stream, type(exc).__name__, f"frame {img.seq}: {exc!r}")
        return None

    def _reject(self, stream: str, kind: str, detail: str) -> None:
        """Count a message this node cannot use: node counts (rejected_frames, rejected_depth, ...)
        and the bus's decode errors, so `ezreal status` shows it beside malformed payloads."""
        key = _REJECTED.get(stream, "rejected_frames")
        self.counts[key] = self.counts.get(key, 0) + 1
        self.ctx.bus.reject(stream, kind, detail)

    def _checked_info(self) -> m.CameraInfo | None:
        """The newest camera model that makes sense on its own (checked once per message: a bad one
        is counted once, on camera/info, and the last good one stays in use)."""
        info = self.info.latest()
        if info is None or info is self._info_seen:
            return self._info_good
        self._info_seen = info
        problem = camera_model_problem(info)
        if problem is None:
            self._info_good = info
        else:
            self._reject("camera/info", f"camera model: {problem[0]}", problem[1])
        return self._info_good

    def _frame_camera(self, rgb: np.ndarray) -> tuple[CameraIntrinsics, SE3] | None:
        """K and the camera pose for this frame, or None (counted) when the frame's shape cannot be
        the camera model's: a resized stream keeps the aspect ratio, another camera does not."""
        h, w = rgb.shape[:2]
        info = self._checked_info()
        if info is not None and not _same_aspect((info.width, info.height), (w, h)):
            self._reject(self.pc.node.rgb_stream, "size: not the camera model's aspect",
                         f"frame {w}x{h} does not fit the camera model's {info.width}x{info.height}")
            return None
        return self._camera(w, h, info)

    def _fits(self, aux: Any, stream: str, rgb: np.ndarray, *, exact: bool) -> Any:
        """`aux` (the frame's depth or segmentation) if its shape fits the frame, else None after
        counting it on its stream: a depth of another aspect would be read at the wrong pixels."""
        if aux is None:
            return None
        shape = aux.depth.shape if stream == "camera/depth" else aux.labels.shape
        h, w = rgb.shape[:2]
        if (shape == (h, w)) if exact else _same_aspect((shape[1], shape[0]), (w, h)):
            return aux
        self._reject(stream, "size: does not fit the frame", f"{stream} {shape[1]}x{shape[0]} for a {w}x{h} frame")
        return None

    def _fail(self, img: m.Image, goal: m.Goal, where: tuple, key: str, what: str, exc: Exception) -> None:
        """A frame that cannot be processed: counted, and answered 'occluded' (a lockstep planner
        waits for it); if not even that can be built, counted and logged, never raised."""
        self.counts["failed_frames"] += 1
        self._rlog.warning(key, "frame %d: %s (%r); publishing 'occluded'", img.seq, what, exc)
        try:
            blind = self._blind(img, goal, *where)
        except Exception as exc2:
            self._rlog.warning("blind", "frame %d: no 'occluded' observation either (%r)", img.seq, exc2)
            return
        self._publish(img, goal, [(self.pub_target, blind)])

    def _ungroundable(self, img: m.Image, goal: m.Goal, where: tuple, exc: UngroundablePrompt) -> None:
        """A goal the encoder cannot ground: every frame answered 'occluded' (nothing of it can be
        seen), counted, the reason kept in health for `ezreal status` and logged once per goal."""
        self.counts["ungroundable_frames"] += 1
        if self.ctx.health.extra.get("goal_error") != str(exc):
            self.ctx.log.error("goal %r rejected: %s", goal.prompt, exc)
        self.ctx.health.extra["goal_error"] = str(exc)
        try:
            blind = self._blind(img, goal, *where)
        except Exception as exc2:
            self._rlog.warning("blind", "frame %d: no 'occluded' observation either (%r)", img.seq, exc2)
            return
        self._publish(img, goal, [(self.pub_target, blind)])

    def _observation(self, img: m.Image, goal: m.Goal, res: Result, d: np.ndarray, bearing_world: float,
                     T_world_base: SE3, frame_id: str, dep: float | None, latency: float) -> m.TargetObservation:
        seq = int(img.seq)
        return m.TargetObservation(
            stamp=img.stamp, frame_id=frame_id, seq=seq, prompt=goal.prompt, visibility=res.visibility,
            direction_world=tuple(float(c) for c in d), bearing_world=bearing_world,
            bearing_camera=res.bearing_camera, anchor=res.anchor,
            anchor_pixel=tuple(float(c) for c in res.anchor_pixel), anchor_score=res.anchor_score,
            level_stats=[m.LevelStats(level=s.level, mu=s.mu, sigma=s.sigma, r=s.r, max=s.max, passed=s.passed)
                         for s in res.stats],
            descriptor=res.descriptor, encoder=self.pipeline.encoder.name, robot_pose=m.Pose.from_se3(T_world_base),
            latency_ms=latency, depth_at_anchor=dep, fills_view=res.fills_view,
            target_boxes=np.asarray(res.target_boxes, dtype=np.int32), target_box_scores=res.target_box_scores,
            image_size=(int(img.width), int(img.height)),
        )

    # --- helpers -------------------------------------------------------------------------------
    @staticmethod
    def _frame_key(img: m.Image, goal: m.Goal) -> tuple:
        return int(img.seq), float(img.stamp), goal.episode_id or goal.prompt

    def _publish(self, img: m.Image, goal: m.Goal, out: list[tuple[Any, Any]]) -> None:
        for pub, msg in out:
            pub.put(msg)
        self._answer = (self._frame_key(img, goal), out)

    def _resent(self, img: m.Image, goal: m.Goal) -> bool:
        """Lockstep: the simulator re-sends frame k while it waits for command k. Answer it with what
        went out for it (the planner may have lost it); computing it again would cost a frame's work
        and hand memory a second observation of the same instant."""
        if not self.lockstep or self._answer is None:
            return False
        key, out = self._answer
        if self._frame_key(img, goal) != key:
            return False
        self.counts["resent_frames"] += 1
        for pub, msg in out:
            pub.put(msg)
        return True

    def _missing(self, seq: int, odom: Any, depth: Any, seg: Any) -> list[str]:
        """What frame seq still lacks. Lockstep: everything it depends on, arrived before or not.
        Live: only kinds that have arrived before (a camera without depth is not waited for); odom
        is None there while no sample is stamped at or after the frame (_lookup)."""
        if self.lockstep:
            return [name for name, absent in (
                ("odom", odom is None), ("depth", self.pc.node.use_depth and depth is None),
                ("segmentation", self.needs_seg and seg is None), ("camera_info", self.info.latest() is None),
            ) if absent]
        return [name for name, absent in (
            ("odom", odom is None and self.odom.newest is not None),
            ("depth", depth is None and self.depth.newest is not None),
            ("segmentation", self.needs_seg and seg is None),
        ) if absent]

    def _lookup(self, seq: int, stamp: float) -> tuple[Any, Any, Any]:
        """Frame seq's odometry, depth and segmentation as far as they are in. Lockstep: all by seq.
        Live: odometry only once a sample stamped at or after the frame's `stamp` is in (until then
        a nearer one may still come; _live_odom makes the final choice)."""
        odom = self.odom.get(seq) if self.lockstep else self.odom.settled(stamp)
        return odom, self.depth.get(seq), self.seg.get(seq)

    def _wait_aux(self, seq: int, stamp: float) -> tuple[Any, Any, Any]:
        # In lockstep nothing runs against the wall clock: wait as long as it takes (bounded), since a
        # frame processed without its own depth/odom would make the episode depend on machine load.
        wait_ms = self.pc.node.lockstep_aux_wait_ms if self.lockstep else self.pc.node.aux_wait_ms
        deadline = time.monotonic() + wait_ms / 1e3
        while True:
            odom, depth, seg = self._lookup(seq, stamp)
            missing = self._missing(seq, odom, depth, seg)
            if not missing or self.ctx.stop.is_set():
                break
            if time.monotonic() >= deadline:
                if self.lockstep:
                    self.counts["lockstep_aux_timeouts"] += 1
                    for name in missing:
                        self.lockstep_missing[name] = self.lockstep_missing.get(name, 0) + 1
                    self._rlog.warning("lockstep", "frame %d: still no %s after %.0f ms; processing without",
                                       seq, ", ".join(missing), wait_ms)
                break
            time.sleep(0.002)
        if not self.lockstep:
            odom = self._live_odom(stamp)
        elif odom is None:
            odom = self.odom.newest
            self.counts["odom_fallback" if odom is not None else "no_odom"] += 1
        if depth is None and self.depth.newest is not None:
            self.counts["no_depth_for_seq"] += 1
        if seg is None and self.needs_seg:
            self.counts["no_seg_for_seq"] += 1
        return odom, depth, seg

    def _live_odom(self, stamp: float) -> m.Odometry | None:
        """Live: the odometry sample stamped nearest the frame's `stamp`. None within
        node.odom_match_tolerance_s: the newest, counted odom_fallback (the base stopped publishing,
        or its clock is not the camera's); none at all: None, counted no_odom."""
        near = self.odom.nearest(stamp)
        if near is None:
            self.counts["no_odom"] += 1
            return None
        msg, gap = near
        if gap <= self.pc.node.odom_match_tolerance_s:
            return msg
        self.counts["odom_fallback"] += 1
        return self.odom.newest

    def _camera(self, width: int, height: int, info: m.CameraInfo | None) -> tuple[CameraIntrinsics, SE3]:
        if info is not None:
            K = CameraIntrinsics.from_matrix(np.asarray(info.K), info.width, info.height)
            if (info.width, info.height) != (width, height):  # same camera, resized stream
                sx, sy = width / info.width, height / info.height
                K = CameraIntrinsics(width, height, K.fx * sx, K.fy * sy, K.cx * sx, K.cy * sy)
            return K, info.T_base_camera.to_se3()
        self.counts["default_intrinsics"] += 1
        return (CameraIntrinsics.from_vfov(width, height, self.pc.direction.default_vfov_deg),
                camera_pose_in_base((0.0, 0.0, 0.0)))

    def _pose(self, odom: m.Odometry | None) -> tuple[SE3, str]:
        if odom is None:
            return SE3.identity(), "odom"
        return odom.pose.to_se3(), odom.frame_id or "odom"

    @staticmethod
    def _world(K: CameraIntrinsics, T_base_cam: SE3, T_world_base: SE3, pixel: tuple[float, float]
               ) -> tuple[np.ndarray, float]:
        d = world_ray(K, T_base_cam, T_world_base, pixel[0], pixel[1])
        return d, yaw_of(d)

    def _depth(self, depth: np.ndarray, res: Result, width: int, height: int) -> float | None:
        box = np.asarray(res.best_fine_box, dtype=np.float64)
        if depth.shape != (height, width):
            sx, sy = depth.shape[1] / width, depth.shape[0] / height
            box = np.round(box * np.array([sx, sy, sx, sy]))
        dc = self.pc.depth
        return depth_at(depth, box.astype(int), dc.max_m, dc.percentile, dc.min_valid_fraction)

    def _blind(self, img: m.Image, goal: m.Goal, K: CameraIntrinsics, T_base_cam: SE3, T_world_base: SE3,
               frame_id: str, t0: float) -> m.TargetObservation:
        u, v = K.width / 2.0, K.height / 2.0
        d, bw = self._world(K, T_base_cam, T_world_base, (u, v))
        return m.TargetObservation(
            stamp=img.stamp, frame_id=frame_id, seq=img.seq, prompt=goal.prompt, visibility="occluded",
            direction_world=tuple(float(c) for c in d), bearing_world=bw, bearing_camera=0.0, anchor=(0, 0),
            anchor_pixel=(u, v), anchor_score=0.0, level_stats=[], descriptor=np.zeros(0, np.float32),
            encoder=self.encoder_name, robot_pose=m.Pose.from_se3(T_world_base),
            latency_ms=(time.perf_counter() - t0) * 1e3,
        )


# The node count of each auxiliary stream's unusable messages (frames themselves: rejected_frames).
_REJECTED = {"camera/depth": "rejected_depth", "camera/segmentation": "rejected_segmentation",
             "camera/info": "rejected_camera_info"}
# A frame, a depth image or a camera model of the same camera may differ in resolution (a resized
# stream) but not in aspect ratio by more than this (relative): past it they are not the same view.
ASPECT_TOLERANCE = 0.05
# Camera models whose field of view lies outside this range (deg) are not cameras, just numbers that
# turn every ray into inf/NaN further on.
FOV_RANGE_DEG = (1.0, 179.0)


def _same_aspect(a: tuple[int, int], b: tuple[int, int]) -> bool:
    ra, rb = a[0] / a[1], b[0] / b[1]
    return abs(ra - rb) <= ASPECT_TOLERANCE * rb


def camera_model_problem(info: m.CameraInfo) -> tuple[str, str] | None:
    """(kind, detail) of what makes a camera model unusable, or None: the principal point must lie
    in the image and both fields of view in FOV_RANGE_DEG (the wire format only checks f > 0)."""
    fx, cx, fy, cy = info.K[0], info.K[2], info.K[4], info.K[5]
    if not (0.0 <= cx <= info.width and 0.0 <= cy <= info.height):
        return "principal point outside the image", f"cx={cx:.4g} cy={cy:.4g} for {info.width}x{info.height}"
    lo, hi = (math.radians(a) for a in FOV_RANGE_DEG)
    for name, f, side in (("horizontal", fx, info.width), ("vertical", fy, info.height)):
        fov = 2.0 * math.atan2(side / 2.0, f)
        if not lo <= fov <= hi:
            return "field of view out of range", f"{name} field of view {math.degrees(fov):.4g} deg (f={f:.4g})"
    return None


def saliency_message(res: Result, seq: int, stamp: float, prompt: str) -> m.Saliency:
    levels = []
    for i, ((r, c), raw, fused) in enumerate(zip(res.levels, res.raw, res.fused, strict=True)):
        levels.append(m.LevelSaliency(rows=r, cols=c, raw=raw.astype(np.float32),
                                      fused=None if i == 0 else fused.astype(np.float32)))
    return m.Saliency(stamp=stamp, seq=seq, prompt=prompt, levels=levels)
