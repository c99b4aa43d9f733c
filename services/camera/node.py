"""The thin Zenoh node binding a camera source to the bus (role "camera", impl = the source).

In:  nothing from the bus; frames from services/camera/capture.py (the source on its own thread).
Out: camera/rgb (rgb8), camera/depth (float32 m, inf = no return; not for RGB-only sources),
     camera/info (K of the published pixels, T_base_camera of the mount) and camera/rgb_jpeg: the
     same streams, models and frame id as the simulated driver, so perception and the planner
     cannot tell the camera service from the simulator.

- seq counts published frames from 0 and never restarts, not even when the source is re-opened:
  consumers match depth and odometry to images by seq and must never see one twice.
- Latest frame only: a frame that arrives while the previous one waits is replaced (counted as
  `frames_skipped`); one whose stamp is not newer than the last published is dropped as stale
  (`stale_dropped`): after a re-open a driver may hand out an old buffered frame. A frame more
  than CLOCK_STEP_S older than the last is the host clock stepped back (NTP or chrony after boot),
  not an old buffer: it is published and counted as `clock_steps`, since dropping every frame until
  the clock caught up again blacked the camera out for as long as the step (found in review). Not
  in lockstep, where stamps are the recording's own.
- camera/info on the first frame, every node.info_period_s, and at once when the model changes
  (a re-open at another size, a new calibration fit); rgb_jpeg only while someone subscribes
  (Publisher.has_subscribers, as the simulator does), at node.jpeg_quality.
- Faults are the capture thread's (stall, read errors, open failures, with backoff); the node
  shows them in health.extra (state, stalls, open_failures, read_errors, last_error, frame_age_s)
  and publishes nothing while there is no new frame: the planner's perception-outage policy then
  holds the robot, and the base's own cmd_vel watchdog is untouched (another process).
- Lockstep (folder source, camera.folder.lockstep; services/camera/lockstep.py): the simulated
  driver's protocol. The node also subscribes cmd_vel; frame k+1 is read only after a cmd_vel with
  seq k arrived; frame k is re-sent unchanged (same seq, stamp and bytes, as the simulator re-sends)
  every lockstep_republish_s meanwhile, and given up on after lockstep_timeout_s
  (health.extra lockstep_timeouts, lockstep_resends). Its publishers block on congestion, as the
  simulator's do in lockstep: every subscriber (a recorder too) gets every frame.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable

from services.camera.capture import Capture
from services.camera.config import CameraConfig
from services.camera.extrinsics import base_camera
from services.camera.frames import CameraModel, Frame, Source
from services.camera.lockstep import Action, Gate, Pacer
from shared import messages as m
from shared.runner import Node, NodeContext

CLOCK_STEP_S = 1.0  # well above a driver's buffered frames (a few frame periods), far below an NTP step


class CameraNode(Node):
    role = "camera"
    impl = "realsense"
    follows_sim_clock = False

    def __init__(self, cfg: CameraConfig, make_source: Callable[[], Source], *, impl: str | None = None) -> None:
        self.cfg = cfg
        self.impl = impl or cfg.source
        self.make_source = make_source
        self.period_s = cfg.node.loop_period_s
        self.T_base_camera = m.Pose.from_se3(base_camera(cfg.mount))
        self._lock = threading.Lock()
        self._pending: Frame | None = None
        self._pending_at = 0.0
        self.seq = 0
        self.last_stamp = -1.0
        self.last_published = 0.0
        self._model: CameraModel | None = None
        self._next_info = 0.0
        self._opens_seen = 0
        self._fps_window: list[float] = []
        self.capture: Capture | None = None
        self.on_published: Callable[[int, float], None] | None = None  # (seq, monotonic in-time): bench
        fs = cfg.folder
        self.lockstep = cfg.source == "folder" and fs.lockstep
        self.gate = Gate() if self.lockstep else None
        self.pacer = Pacer(fs.lockstep_timeout_s, fs.lockstep_republish_s) if self.lockstep else None
        self._info: m.CameraInfo | None = None  # the newest camera/info published
        self._sent: list[tuple[str, object]] = []  # lockstep: the last frame's messages, for re-sending

    # --- lifecycle ---------------------------------------------------------------------------

    def setup(self, ctx: NodeContext) -> None:
        self.ctx = ctx
        # Lockstep delivers every frame to every subscriber (Bus.publisher's `lossless`).
        self.pub = {s: ctx.bus.publisher(s, lossless=self.lockstep)
                    for s in ("camera/rgb", "camera/rgb_jpeg", "camera/depth", "camera/info")}
        ctx.health.extra.update(source=self.cfg.source, state="opening", frames_published=0, frames_skipped=0,
                                stale_dropped=0, clock_steps=0, stalls=0, open_failures=0, read_errors=0, reopens=0,
                                last_error="", frame_age_s=None, fps=0.0)
        if self.pacer is not None:
            ctx.health.extra.update(lockstep_timeouts=0, lockstep_resends=0)
            pacer = self.pacer
            ctx.bus.subscribe("cmd_vel", depth=1,
                              on_message=lambda msg: (pacer.answer(getattr(msg, "seq", None)), ctx.bus.wake()))
        nc = self.cfg.node
        self.capture = Capture(self.make_source, self._on_frame, stall_s=nc.stall_timeout_ms / 1000.0,
                               backoff_initial_s=nc.reopen_backoff_initial_s, backoff_max_s=nc.reopen_backoff_max_s,
                               log=ctx.log, gate=self.gate)
        self.capture.start()

    def teardown(self) -> None:
        if self.capture is not None:
            self.capture.stop()

    # --- the capture thread hands frames over ----------------------------------------------

    def _on_frame(self, frame: Frame) -> None:
        with self._lock:
            if self._pending is not None:
                self.ctx.health.extra["frames_skipped"] += 1
            self._pending, self._pending_at = frame, time.monotonic()
        self.ctx.bus.wake()

    def _take(self) -> tuple[Frame | None, float]:
        with self._lock:
            frame, at, self._pending = self._pending, self._pending_at, None
            return frame, at

    # --- the loop ----------------------------------------------------------------------------

    def step(self) -> None:
        frame, arrived = self._take()
        if frame is not None:
            self._publish(frame, arrived)
        if self.pacer is not None:
            self._pace()
        self._update_health()

    def _pace(self) -> None:
        action = self.pacer.tick(time.monotonic())
        if action is Action.RESEND:
            for stream, msg in self._sent:
                self.pub[stream].put(msg)
        elif action in (Action.RELEASE, Action.TIMEOUT):
            if action is Action.TIMEOUT:
                self.ctx.log.warning("no cmd_vel for frame %d within %.1f s: going on",
                                     self.seq - 1, self.cfg.folder.lockstep_timeout_s)
            self.gate.grant()
        h = self.ctx.health.extra
        h["lockstep_timeouts"], h["lockstep_resends"] = self.pacer.timeouts, self.pacer.resends

    def _publish(self, frame: Frame, arrived: float) -> None:
        h = self.ctx.health.extra
        if frame.stamp <= self.last_stamp - CLOCK_STEP_S and self.gate is None:
            h["clock_steps"] += 1
            self.ctx.log.warning("camera frame %.1f s older than the last one: the host clock stepped back; "
                                 "publishing on the new clock", self.last_stamp - frame.stamp)
        elif frame.stamp <= self.last_stamp:
            h["stale_dropped"] += 1
            if self.gate is not None:  # nothing went out: nothing to answer
                self.gate.grant()
            return
        stats = self.capture.snapshot() if self.capture is not None else {}
        reopened = stats.get("opens", 0) != self._opens_seen
        self._opens_seen = stats.get("opens", 0)
        seq, stamp, fid = self.seq, frame.stamp, self.cfg.node.frame_id
        now = time.monotonic()
        out: list[tuple[str, object]] = []
        if reopened or not frame.model.same_as(self._model) or now >= self._next_info:
            K = frame.model
            self._info = m.CameraInfo(stamp=stamp, frame_id=fid, width=K.width, height=K.height,
                                      K=tuple(float(x) for x in K.K.ravel()), T_base_camera=self.T_base_camera)
            out.append(("camera/info", self._info))
            self._model = K
            self._next_info = now + self.cfg.node.info_period_s
        if self.pacer is not None:  # before the frame goes out: its answer may come at once
            self.pacer.sent(seq, now)
        out.append(("camera/rgb", m.Image.from_array(frame.rgb, seq=seq, stamp=stamp, frame_id=fid)))
        for stream, msg in out:
            self.pub[stream].put(msg)
        if self.on_published is not None:
            self.on_published(seq, arrived)
        if frame.depth is not None:
            out.append(("camera/depth", m.DepthImage(seq=seq, stamp=stamp, frame_id=fid, depth=frame.depth)))
            self.pub["camera/depth"].put(out[-1][1])
        if self.pub["camera/rgb_jpeg"].has_subscribers():
            self.pub["camera/rgb_jpeg"].put(m.Image.from_array(frame.rgb, seq=seq, stamp=stamp, frame_id=fid,
                                                               jpeg_quality=self.cfg.node.jpeg_quality))
        if self.pacer is not None:
            # Re-sent while unanswered, with the newest camera/info (a late joiner needs the model).
            self._sent = [("camera/info", self._info)] + [x for x in out if x[0] != "camera/info"]
        self.seq += 1
        self.last_stamp = stamp
        self.last_published = now
        h["frames_published"] += 1
        self._fps_window = [t for t in self._fps_window if now - t < 2.0] + [now]

    def _update_health(self) -> None:
        if self.capture is None:
            return
        s = self.capture.snapshot()
        h = self.ctx.health.extra
        h.update(state=s["state"], stalls=s["stalls"], open_failures=s["open_failures"],
                 read_errors=s["read_errors"], reopens=max(0, s["opens"] - 1), last_error=s["last_error"])
        now = time.monotonic()
        h["frame_age_s"] = round(now - self.last_published, 3) if self.last_published else None
        w = [t for t in self._fps_window if now - t < 2.0]
        h["fps"] = round((len(w) - 1) / (w[-1] - w[0]), 2) if len(w) >= 2 and w[-1] > w[0] else 0.0
