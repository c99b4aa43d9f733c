"""The simulated driver on the bus: the same streams as the real base plus camera, clock and truth.

Publishes per camera frame k: camera/rgb, camera/depth (and camera/segmentation with
--publish-segmentation) with seq=k, odom (seq k, frame "odom" = the world), clock (step k) and
episode/events (ground truth; "start" on k=0, "end" when --max-sim-time is reached); camera/info on
k=0 and every info_period_s of sim time; base/status every status_period_s; goal (with
--goal-prompt) every goal_period_s. Consumes cmd_vel.

Lockstep (--lockstep): after frame k the world waits for a cmd_vel with seq == k, applies it for one
camera period and renders frame k+1, so an episode depends on its seed only. Other cmd_vel are
dropped and counted: older ones and ones without a seq in health.extra["stale_cmds"], ones for a
frame not published yet (seq > k) in health.extra["future_cmds"]. Waiting is a state of this node,
not a blocking call: step() returns at once and the runner's bus wake-up brings it back when a
command arrives. While waiting, frame k is re-sent every lockstep_republish_s (a consumer that
joined late still gets it); after lockstep_timeout_s the node applies zero velocity, counts
health.extra["lockstep_timeouts"] and moves on. Every publisher then blocks on congestion instead of
dropping: the re-send serves the loop's own consumer, while a recorder a frame was dropped for would
never see it again.
Wall clock (default): the base follows the monotonic clock in physics sub-steps (sim/wall.py) and
frames go out at camera_hz. It keeps the fail-safe contract of every base driver
(base_driver.failsafe, services/base_driver/failsafe.py): no cmd_vel for cmd_timeout_s (250 ms),
the commander's liveliness token gone, base/estop engaged or the bus lost -> a stop, braking at the
stop deceleration, applied within one sub-step of the input's arrival. Lockstep is exempt from the
wall-clock parts (the world waits for its command anyway) and keeps its behaviour; only an engaged
base/estop stops it (zero command for every frame while latched).

The Simulator (and its GL context) is created in the first step(), i.e. on the node loop thread
that renders every later frame. The node counts as started (self.sim set) only once frame 0 went
out: a step() that failed on the first frame retries it with the same world.
"""

from __future__ import annotations

import argparse
import random
import threading
import time
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

from pydantic import ValidationError

from services.base_driver.config import FailsafeConfig, load_failsafe_config
from services.base_driver.failsafe import CommandGate, Event, StopCause
from services.base_driver.sim.config import NodeConfig, SimConfig, load_sim_config
from services.base_driver.sim.scenarios import SCENARIOS
from services.base_driver.sim.targets import CLASS_NAMES, TARGET_KINDS
from services.base_driver.sim.wall import SubStep, WallDrive
from services.base_driver.watch import BusWatch
from shared import messages as m
from shared.config import ConfigError, config_error
from shared.log import RateLimitedLog
from shared.runner import Node, NodeContext

if TYPE_CHECKING:
    from services.base_driver.sim.simulator import Simulator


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
                 publish_segmentation: bool, max_sim_time: float, goal_prompt: str | None,
                 failsafe: FailsafeConfig | None = None) -> None:
        self.cfg = cfg
        self.failsafe = failsafe or FailsafeConfig()
        self.gate = CommandGate(self.failsafe)
        self.drive = WallDrive(self.gate, cfg.robot.physics_dt_s, cfg.node.max_catchup_s)
        self.watch: BusWatch | None = None
        self._events: list[Event] = []
        self._events_lock = threading.Lock()
        self.stop_cause = StopCause.NO_COMMAND
        # Called after every wall-clock physics sub-step with the sub-step and the base's (v, w):
        # the fail-safe bench's probe measures stops through it (services/base_driver/failsafe_probe.py).
        self.on_substep: Callable[[SubStep, tuple[float, float]], None] | None = None
        self.seed, self.scenario, self.target = seed, scenario, target
        self.lockstep = lockstep
        self.publish_segmentation = publish_segmentation
        self.max_sim_time = max_sim_time
        self.goal_prompt = goal_prompt
        self.period_s = cfg.node.loop_period_s
        self.sim = None
        # Built but frame 0 not yet sent (see _start).
        self._built: Simulator | None = None
        self.k = 0
        self._ended = False

    # --- lifecycle --------------------------------------------------------------------------

    def setup(self, ctx: NodeContext) -> None:
        self.ctx = ctx
        b = ctx.bus
        # Lockstep delivers every frame to every subscriber (Bus.publisher's `lossless`).
        self.pub = {s: b.publisher(s, lossless=self.lockstep)
                    for s in ("camera/rgb", "camera/rgb_jpeg", "camera/depth", "camera/info",
                              "odom", "clock", "episode/events", "base/status")}
        if self.publish_segmentation:
            self.pub["camera/segmentation"] = b.publisher("camera/segmentation", lossless=self.lockstep)
        if self.goal_prompt:
            self.pub["goal"] = b.publisher("goal")
        if self.lockstep:
            self.cmds = b.subscribe("cmd_vel", depth=256)
        else:  # the wall-clock base takes every command at its arrival time, through the event queue
            b.subscribe("cmd_vel", depth=1, on_message=self._on_cmd)
            self.watch = BusWatch(b.session, ctx.robot, self.failsafe.commander_role,
                                  on_commander=lambda up, t: self._push(Event(t, "commander", flag=up)),
                                  on_bus=lambda up, t: self._push(Event(t, "bus", flag=up)))
        b.subscribe("base/estop", depth=1, on_message=self._on_estop)
        ctx.health.extra["lockstep_timeouts"] = 0
        ctx.health.extra["stale_cmds"] = 0
        ctx.health.extra["future_cmds"] = 0
        self._rlog = RateLimitedLog(ctx.log)

    # --- inputs (Zenoh threads: stamp and hand off) -----------------------------------------

    def _push(self, ev: Event) -> None:
        with self._events_lock:
            self._events.append(ev)
        self.ctx.bus.wake()

    def _take_events(self) -> list[Event]:
        with self._events_lock:
            out, self._events = self._events, []
        return out

    def _on_cmd(self, msg: Any) -> None:
        if isinstance(msg, m.Twist):
            self._push(Event(time.monotonic(), "cmd", linear=msg.linear, angular=msg.angular, source=msg.source))

    def _on_estop(self, msg: Any) -> None:
        if isinstance(msg, m.EmergencyStop):
            self._push(Event(time.monotonic(), "estop", flag=msg.engage, reason=msg.reason))

    def _start(self) -> None:
        """Build the world (once) and send frame 0; self.sim is set only when that went out.

        Found in review: self.sim was set before the first frame was published, so when that
        publish raised (a goal prompt the Goal message refuses), every later step() took the node
        for started and died on AttributeError 'frame_wall' until the runner gave up. Now a failed
        first frame leaves the node unstarted, and the next step() sends frame 0 again from the
        same Simulator (building the world takes seconds and is deterministic)."""
        if self._built is None:
            self._built = self._build()
        self.cmd = (0.0, 0.0)
        self.next_info = self.next_status = self.next_goal = 0.0
        self.k = 0
        self.sim = self._built
        try:
            self._publish_frame()
        except BaseException:
            self.sim = None
            raise
        self._built = None
        self.drive.start(self.frame_wall)
        self.next_frame = self.frame_wall + self.dt

    def _build(self) -> Simulator:
        from services.base_driver.sim.simulator import Simulator
        from services.base_driver.sim.worlds import generate_world

        t0 = time.monotonic()
        try:
            spec = generate_world(self.seed, self.scenario, self.target, self.cfg)
            sim = Simulator(spec, self.cfg)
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
        return sim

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
        if self.watch is not None:
            self.watch.close()
        if self.sim is not None:
            self.sim.close()
        if self._built is not None:  # built, frame 0 never went out
            self._built.close()
            self._built = None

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
            else:
                # Found in review: a cmd_vel for a frame not published yet (seq > k) was dropped
                # without a trace. Still dropped (it cannot answer frame k), now counted and logged.
                self.ctx.health.extra["future_cmds"] += 1
                self._rlog.warning("future_cmd", "cmd_vel seq %d answers a frame not published yet "
                                   "(waiting for %d): dropped", cmd.seq, self.k)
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
        for ev in self._take_events():  # lockstep takes only base/estop from the queue
            self.gate.apply(ev)
        if self.gate.estop_latched:
            self.cmd, self.stop_cause = (0.0, 0.0), StopCause.ESTOP
            self.sim.step(0.0, 0.0, self.dt, self.failsafe.stop_decel)
        else:
            self.cmd = (got.linear, got.angular)
            self.sim.step(got.linear, got.angular, self.dt)
        self.k += 1
        self._publish_frame()

    def _step_wall(self) -> None:
        for s in self.drive.advance(time.monotonic(), self._take_events()):
            self.sim.step(s.linear, s.angular, s.dt, self.failsafe.stop_decel if s.stop else None)
            self.cmd, self.stop_cause = (s.linear, s.angular), s.cause
            if self.on_substep is not None:
                self.on_substep(s, self.sim.velocity())
        t = self.drive.t
        if t is None or t < self.next_frame - 1e-9:
            return
        self.k += 1
        self._publish_frame()
        self.next_frame += self.dt
        if self.next_frame <= t:  # rendering fell behind: skip frames, never burst
            self.next_frame = t + self.dt
        h = self.ctx.health.extra
        h["failsafe_stops"] = dict(self.gate.stops)
        h["stop_cause"] = self.stop_cause.value
        h["skipped_s"] = round(self.drive.skipped_s, 3)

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
                commanded_angular=self.cmd[1], estop=self.gate.estop_latched,
                faults=(["collision"] if sim.collision else []) + self.gate.faults())))
        if self.goal_prompt and t >= self.next_goal - 1e-9:
            self.next_goal = t + nc.goal_period_s
            self._out.append(("goal", m.Goal(stamp=stamp, prompt=self.goal_prompt,
                                             episode_id=f"seed{self.seed}-{self.scenario}",
                                             target_kind=sim.spec.target_kind)))


def check_goal_prompt(prompt: str | None) -> None:
    """Refuse a --goal-prompt the Goal message cannot carry, naming the flag (ConfigError).

    Found in review: a prompt over Goal.prompt's max_length was accepted here and failed only when
    frame 0 built its goal message, inside the node loop. 'auto' picks one of the target kind's
    prompts, and an empty prompt publishes no goal: both pass."""
    if not prompt or prompt == "auto":
        return
    try:
        m.Goal(prompt=prompt)
    except ValidationError as exc:
        why = "; ".join(e["msg"] for e in exc.errors() if e["loc"] == ("prompt",)) or str(exc)
        raise ConfigError(f"--goal-prompt: {why} ({len(prompt)} given; the goal message's prompt field)") from None


# Flags that set a sim.node field: validated with the section, like the same value given by --set.
_NODE_FLAGS = {"camera_hz": ("--camera-hz", "camera_hz"), "max_sim_time": ("--max-sim-time", "max_sim_time_s")}


def build_node(args: argparse.Namespace, cfg: dict) -> Node:
    check_goal_prompt(args.goal_prompt)
    sim_cfg = load_sim_config(cfg)
    given = {arg: getattr(args, arg) for arg in _NODE_FLAGS if getattr(args, arg) is not None}
    if given:
        # Why not assign to the validated model: pydantic does not check an assignment, and
        # --camera-hz 0 then divided by zero at the first frame.
        node = {**sim_cfg.node.model_dump(), **{_NODE_FLAGS[a][1]: v for a, v in given.items()}}
        try:
            sim_cfg = sim_cfg.model_copy(update={"node": NodeConfig.model_validate(node)})
        except ValidationError as exc:
            flags = ", ".join(_NODE_FLAGS[a][0] for a in given)
            raise ConfigError(f"{config_error('sim.node', exc)} (given by {flags})") from None
    return SimDriverNode(sim_cfg, seed=args.seed, scenario=args.scenario, target=args.target,
                         lockstep=args.lockstep, publish_segmentation=args.publish_segmentation,
                         max_sim_time=sim_cfg.node.max_sim_time_s, goal_prompt=args.goal_prompt,
                         failsafe=load_failsafe_config(cfg))
