"""The simulated driver on the bus: the same streams as the real base plus camera, clock and truth.

Publishes per camera frame k: camera/rgb, camera/depth (and camera/segmentation with
--publish-segmentation) with seq=k, odom (seq k, frame "odom" = the world), clock (step k) and
episode/events (ground truth; "start" on k=0, "end" when --max-sim-time is reached); camera/info on
k=0 and every info_period_s of sim time; base/status every status_period_s; goal (with
--goal-prompt) every goal_period_s. Consumes cmd_vel.

Lockstep (--lockstep): after frame k the world waits for a cmd_vel with seq == k (older ones are
ignored), applies it for one camera period and renders frame k+1, so an episode depends on its seed
only. Waiting is a state of this node, not a blocking call: step() returns at once and the runner's
bus wake-up brings it back when a command arrives. While waiting, frame k is re-sent every
lockstep_republish_s (a consumer that joined late still gets it); after lockstep_timeout_s the node
applies zero velocity, counts health.extra["lockstep_timeouts"] and moves on.
Wall clock (default): frames at camera_hz in real time under the latest cmd_vel; no cmd_vel for
cmd_timeout_s means zero velocity, as the real base's watchdog does.

The Simulator (and its GL context) is created in the first step(), i.e. on the node loop thread
that renders every later frame.
"""

from __future__ import annotations

import argparse
import math
import random
import time

from services.base_driver.sim.config import SimConfig, load_sim_config
from services.base_driver.sim.scenarios import SCENARIOS
from services.base_driver.sim.targets import CLASS_NAMES, TARGET_KINDS
from shared import messages as m
from shared.runner import Node, NodeContext


def add_arguments(group: argparse._ArgumentGroup) -> None:
    group.add_argument("--seed", type=int, default=0, help="world seed: the same seed gives the same world (default 0)")
    group.add_argument("--scenario", choices=SCENARIOS, default="open",
                       help="occlusion along the approach: open (none), short (~3 s), long (~8 s), mixed "
                            "(default %(default)s)")
    group.add_argument("--target", choices=sorted(TARGET_KINDS), default=None,
                       help="target kind (default: drawn from the seed)")
    group.add_argument("--lockstep", action="store_true",
                       help="advance one camera period only when the cmd_vel for the last frame arrived "
                            "(seq == frame); stamps are then sim time")
    group.add_argument("--camera-hz", type=float, default=None,
                       help="camera frames per sim second (default: sim.node.camera_hz)")
    group.add_argument("--publish-segmentation", action="store_true",
                       help="also publish camera/segmentation (ground-truth class per pixel)")
    group.add_argument("--max-sim-time", type=float, default=None, metavar="S",
                       help="end the episode (event 'end', process exits) after S sim seconds "
                            "(default: sim.node.max_sim_time_s, 0 = never)")
    group.add_argument("--goal-prompt", default=None, metavar="TEXT",
                       help="publish goal TEXT (with the target kind) every sim second; 'auto' picks one of "
                            "the target kind's prompts from the seed")


class SimDriverNode(Node):
    role = "base_driver"
    impl = "sim"
    follows_sim_clock = False

    def __init__(self, cfg: SimConfig, *, seed: int, scenario: str, target: str | None, lockstep: bool,
                 publish_segmentation: bool, max_sim_time: float, goal_prompt: str | None) -> None:
        self.cfg = cfg
        self.seed, self.scenario, self.target = seed, scenario, target
        self.lockstep = lockstep
        self.publish_segmentation = publish_segmentation
        self.max_sim_time = max_sim_time
        self.goal_prompt = goal_prompt
        self.period_s = cfg.node.loop_period_s
        self.sim = None
        self.k = 0
        self._ended = False

    # --- lifecycle --------------------------------------------------------------------------

    def setup(self, ctx: NodeContext) -> None:
        self.ctx = ctx
        b = ctx.bus
        self.pub = {s: b.publisher(s) for s in ("camera/rgb", "camera/rgb_jpeg", "camera/depth", "camera/info",
                                                 "odom", "clock", "episode/events", "base/status")}
        if self.publish_segmentation:
            self.pub["camera/segmentation"] = b.publisher("camera/segmentation")
        if self.goal_prompt:
            self.pub["goal"] = b.publisher("goal")
        self.cmds = b.subscribe("cmd_vel", depth=256)
        ctx.health.extra["lockstep_timeouts"] = 0
        ctx.health.extra["stale_cmds"] = 0

    def _start(self) -> None:
        from services.base_driver.sim.simulator import Simulator
        from services.base_driver.sim.worlds import generate_world

        t0 = time.monotonic()
        try:
            spec = generate_world(self.seed, self.scenario, self.target, self.cfg)
            self.sim = Simulator(spec, self.cfg)
        except (RuntimeError, ValueError) as exc:
            # Deterministic: retrying the same seed cannot help. Exit (non-zero) instead.
            self.ctx.log.error("cannot build the world: %s", exc)
            raise SystemExit(f"base_driver/sim: {exc}") from exc
        if self.goal_prompt == "auto":
            prompts = TARGET_KINDS[spec.target_kind].prompts
            self.goal_prompt = random.Random(f"ezreal-goal/{self.seed}").choice(prompts)
        self.ctx.log.info("world seed %d scenario %s: %s %.1f m away, occlusion %s (built in %.1f s)",
                          self.seed, self.scenario, spec.target_kind, spec.start_distance_m,
                          spec.occlusion_intervals, time.monotonic() - t0)
        self.ctx.health.extra.update(seed=self.seed, scenario=self.scenario, target_kind=spec.target_kind,
                                     occlusion_intervals=spec.occlusion_intervals)
        self.cmd = (0.0, 0.0)
        self.cmd_wall = -math.inf
        self.next_info = self.next_status = self.next_goal = 0.0
        self._publish_frame()

    def step(self) -> None:
        if self._ended:
            return
        if self.sim is None:
            self._start()
            return
        if self.lockstep:
            self._step_lockstep()
        else:
            self._step_wall()

    def teardown(self) -> None:
        if self.sim is not None:
            self.sim.close()

    # --- stepping ---------------------------------------------------------------------------

    @property
    def dt(self) -> float:
        return 1.0 / self.cfg.node.camera_hz

    def _step_lockstep(self) -> None:
        got = None
        for cmd in self.cmds.drain():
            if cmd.seq == self.k:
                got = cmd
            elif cmd.seq is None or cmd.seq < self.k:
                self.ctx.health.extra["stale_cmds"] += 1
        now = time.monotonic()
        if got is None:
            if now - self.frame_wall >= self.cfg.node.lockstep_timeout_s:
                self.ctx.health.extra["lockstep_timeouts"] += 1
                self.ctx.log.warning("no cmd_vel for frame %d within %.1f s: applying zero velocity",
                                     self.k, self.cfg.node.lockstep_timeout_s)
                got = m.Twist(linear=0.0, angular=0.0, seq=self.k)
            elif now - self.last_send >= self.cfg.node.lockstep_republish_s:
                self._send_frame()
                return
            else:
                return
        self.cmd = (got.linear, got.angular)
        self.sim.step(got.linear, got.angular, self.dt)
        self.k += 1
        self._publish_frame()

    def _step_wall(self) -> None:
        cmds = self.cmds.drain()
        if cmds:
            self.cmd = (cmds[-1].linear, cmds[-1].angular)
            self.cmd_wall = time.monotonic()
        now = time.monotonic()
        if now < self.frame_wall + self.dt:
            return
        fresh = now - self.cmd_wall <= self.cfg.node.cmd_timeout_s
        v, w = self.cmd if fresh else (0.0, 0.0)
        if not fresh:
            self.cmd = (0.0, 0.0)
        self.sim.step(v, w, self.dt)
        self.k += 1
        self._publish_frame(self.frame_wall + self.dt if now - self.frame_wall < 2 * self.dt else now)

    # --- publishing -------------------------------------------------------------------------

    def _stamp(self) -> float:
        """Sim time in lockstep (or when the runner was given the sim clock), else the node clock."""
        if self.lockstep or self.ctx.clock.kind == "sim":
            return self.sim.time
        return self.ctx.clock.now()

    def _publish_frame(self, frame_wall: float | None = None) -> None:
        sim, nc = self.sim, self.cfg.node
        seg = self.publish_segmentation or nc.truth_pixels
        frame = sim.render(segmentation=seg)
        truth = sim.truth(frame.labels)
        stamp = self._stamp()
        pose = m.Pose.from_se3(frame.pose)
        v, w = sim.velocity()
        k = self.k
        end = self.max_sim_time > 0 and sim.time >= self.max_sim_time - 1e-9
        kind = "start" if k == 0 else ("end" if end else "step")
        self._out = [
            ("camera/rgb", m.Image.from_array(frame.rgb, seq=k, stamp=stamp)),
            ("camera/depth", m.DepthImage(seq=k, stamp=stamp, frame_id="camera_optical", depth=frame.depth)),
        ]
        if self.pub["camera/rgb_jpeg"].has_subscribers():  # the remote link: JPEG only when asked for
            self._out.append(("camera/rgb_jpeg", m.Image.from_array(
                frame.rgb, seq=k, stamp=stamp, jpeg_quality=self.cfg.node.jpeg_quality)))
        if self.publish_segmentation:
            self._out.append(("camera/segmentation", m.Segmentation(
                seq=k, stamp=stamp, frame_id="camera_optical", labels=frame.labels, classes=CLASS_NAMES)))
        self._out += [
            ("odom", m.Odometry(seq=k, stamp=stamp, frame_id="odom", pose=pose, linear=v, angular=w)),
            ("clock", m.Clock(stamp=sim.time, step=k, lockstep=self.lockstep)),
            ("episode/events", m.EpisodeEvent(
                seq=k, stamp=stamp, frame_id="odom", kind=kind, scenario=self.scenario, seed=self.seed,
                robot_pose=pose, target_position=truth.target_position, target_distance=truth.target_distance,
                target_visible_px=truth.target_visible_px or 0,
                target_visible_fraction=truth.target_visible_fraction, collision=truth.collision,
                collisions=truth.collisions, reason="max sim time reached" if end else "")),
        ]
        self._periodic(stamp)
        self._send_frame()
        self.ctx.health.extra.update(frame=k, sim_time=sim.time, collisions=truth.collisions,
                                     target_distance=round(truth.target_distance, 2))
        self.frame_wall = frame_wall if frame_wall is not None else time.monotonic()
        if end:
            self._ended = True
            self.ctx.log.info("episode end at sim time %.2f s (frame %d)", sim.time, k)
            if nc.exit_on_end:
                self.ctx.stop.set()

    def _send_frame(self) -> None:
        for stream, msg in self._out:
            self.pub[stream].put(msg)
        self.last_send = time.monotonic()

    def _periodic(self, stamp: float) -> None:
        """camera/info, base/status and goal on sim-time periods (and all of them on frame 0)."""
        t, nc, sim = self.sim.time, self.cfg.node, self.sim
        if t >= self.next_info - 1e-9:
            self.next_info = t + nc.info_period_s
            K = sim.intrinsics
            self._out.append(("camera/info", m.CameraInfo(
                stamp=stamp, frame_id="camera_optical", width=K.width, height=K.height,
                K=tuple(float(x) for x in K.K.ravel()), T_base_camera=m.Pose.from_se3(sim.T_base_camera))))
        if t >= self.next_status - 1e-9:
            self.next_status = t + nc.status_period_s
            self._out.append(("base/status", m.BaseStatus(
                stamp=stamp, frame_id="base_link", driver="sim", battery_voltage=nc.battery_voltage,
                control_mode="lockstep" if self.lockstep else "wall", commanded_linear=self.cmd[0],
                commanded_angular=self.cmd[1], faults=["collision"] if sim.collision else [])))
        if self.goal_prompt and t >= self.next_goal - 1e-9:
            self.next_goal = t + nc.goal_period_s
            self._out.append(("goal", m.Goal(stamp=stamp, prompt=self.goal_prompt,
                                             episode_id=f"seed{self.seed}-{self.scenario}",
                                             target_kind=sim.spec.target_kind)))


def build_node(args: argparse.Namespace, cfg: dict) -> Node:
    sim_cfg = load_sim_config(cfg)
    if args.camera_hz is not None:
        sim_cfg.node.camera_hz = float(args.camera_hz)
    max_t = sim_cfg.node.max_sim_time_s if args.max_sim_time is None else float(args.max_sim_time)
    return SimDriverNode(sim_cfg, seed=args.seed, scenario=args.scenario, target=args.target,
                         lockstep=args.lockstep, publish_segmentation=args.publish_segmentation,
                         max_sim_time=max_t, goal_prompt=args.goal_prompt)
