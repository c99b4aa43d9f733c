"""The planner's pure core: one control cycle from (observation, heading, pose, time) to (v, w).

It binds the one-job modules together: the FSM says what kind of motion the method step wants
(pursue a bearing, reach a frontier for the fused heading, scan, go to a keyframe, spin, stop); this
module turns that into a goal (virtual goal / frontier / keyframe), a path (A*) and a command (pure
pursuit), with stuck recovery on top. No I/O, no Zenoh: the node feeds it, the benchmark times it.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from services.planner import astar, frontiers, selection
from services.planner.config import PlannerConfig
from services.planner.follower import Follower
from services.planner.fsm import BehaviourFSM, Directive, FsmInput, Transition
from services.planner.occupancy import GridWindow, OccupancyMap
from services.planner.stuck import StuckMonitor
from shared.geometry import SE3, CameraIntrinsics


@dataclass
class CycleOutput:
    linear: float
    angular: float
    state: str
    reason: str
    directive: Directive
    goal: tuple[float, float] | None = None
    frontier: tuple[float, float] | None = None
    path: np.ndarray | None = None
    frontiers: list[frontiers.Frontier] = field(default_factory=list)
    transitions: list[Transition] = field(default_factory=list)  # new this cycle
    recovering: bool = False
    timings_ms: dict[str, float] = field(default_factory=dict)


class PlannerCore:
    def __init__(self, cfg: PlannerConfig) -> None:
        self.cfg = cfg
        self.map = OccupancyMap(cfg.grid)
        self.fsm = BehaviourFSM(cfg.fsm)
        self.follower = Follower(cfg.follower)
        self.stuck = StuckMonitor(cfg.follower)
        self._last_t: float | None = None
        self._n_transitions = 0
        self._plan: astar.PlanResult | None = None
        self._plan_t = -math.inf
        self.last_window: GridWindow | None = None
        self._pursue_frontier: tuple[float, float] | None = None

    def reset(self) -> None:
        """A new episode: forget the map, the behaviour and the motion state."""
        self.map.reset()
        self.fsm = BehaviourFSM(self.cfg.fsm)
        self.follower.reset()
        self.stuck.reset()
        self._last_t, self._n_transitions, self._plan, self._plan_t = None, 0, None, -math.inf
        self._pursue_frontier = None

    def hold(self, now: float) -> None:
        """The node sent a zero command at `now` without a cycle (no fresh pose, no camera model,
        perception lost): the follower ramps from standstill, and from `now`. Found in review: only
        the follower's speed was reset, so the next cycle's dt ran from the last cycle before the
        hold (capped at 1 s) and the first command after a 1 s hold could jump by a whole second's
        acceleration. Before the first cycle there is nothing to ramp from: its dt stays 0."""
        self.follower.reset()
        if self._last_t is not None:
            self._last_t = now

    def integrate(self, depth: np.ndarray, K: CameraIntrinsics, T_base_cam: SE3, T_world_base: SE3) -> None:
        self.map.integrate_depth(depth, K, T_base_cam, T_world_base)

    def _plan_to(self, win: GridWindow, xy: tuple[float, float], goal: tuple[float, float], now: float
                 ) -> astar.PlanResult:
        p = self.cfg.path
        old = self._plan
        if (old is not None and p.replan_period_s > 0 and now - self._plan_t < p.replan_period_s
                and math.hypot(old.goal[0] - goal[0], old.goal[1] - goal[1]) < win.resolution * 2
                and len(old.path) > 1 and not self._blocked(win, old.path)):
            return old
        self._plan = astar.plan(win, xy, goal, p)
        self._plan_t = now
        return self._plan

    @staticmethod
    def _blocked(win: GridWindow, path: np.ndarray) -> bool:
        rc = win.to_cell(path[1:])
        ok = win.inside(rc)
        return bool(win.occupied[rc[ok, 0], rc[ok, 1]].any())

    def step(self, inp: FsmInput) -> CycleOutput:
        cfg = self.cfg
        t0 = time.perf_counter()
        now, pose = inp.now, inp.pose
        dt = 0.0 if self._last_t is None else min(max(now - self._last_t, 0.0), 1.0)
        self._last_t = now
        xy = (pose.x, pose.y)
        d = self.fsm.update(inp)
        timings: dict[str, float] = {}
        tw = time.perf_counter()
        win = self.map.window(xy)
        self.last_window = win
        fr = frontiers.extract(win, xy, cfg.frontier)
        timings["frontiers_ms"] = (time.perf_counter() - tw) * 1e3

        goal: tuple[float, float] | None = None
        chosen: tuple[float, float] | None = None
        path: np.ndarray | None = None
        v = w = 0.0
        ts = time.perf_counter()
        if d.mode == "bearing":
            assert d.bearing is not None
            goal = selection.virtual_goal(win, xy, d.bearing, cfg.selection)
            if goal is None:
                f = selection.select_frontier(fr, d.bearing, cfg.selection, cone_deg=cfg.selection.pursue_cone_deg)
                cone = selection.in_cone(fr, d.bearing, cfg.selection.pursue_cone_deg)
                f = selection.keep_previous(cone, f, self._pursue_frontier, cfg.selection)
                if f is None:  # nothing inside the cone: the best-aligned frontier anywhere
                    f = selection.select_frontier(fr, d.bearing, cfg.selection, visited=self.fsm.visited)
                self._pursue_frontier = f.point if f is not None else None
                if f is not None:
                    goal = chosen = f.point
                else:  # boxed in along the bearing: let A* route toward a point further out
                    L = cfg.selection.virtual_goal_m
                    goal = (xy[0] + L * math.cos(d.bearing), xy[1] + L * math.sin(d.bearing))
        if d.mode != "bearing" or goal is None or chosen is None:
            self._pursue_frontier = None
        if d.mode == "frontier":
            assert d.bearing is not None
            if d.goal is None:
                f = selection.select_frontier(fr, d.bearing, cfg.selection, visited=self.fsm.visited)
                if f is not None:
                    target = f.point
                else:  # nothing to explore in view: a straight goal along the heading, if open
                    target = selection.virtual_goal(win, xy, d.bearing, cfg.selection,
                                                    cfg.selection.maintain_virtual_goal_m)
                if target is not None:
                    self.fsm.commit_goal(target, now, pose)
            goal = chosen = self.fsm.committed
        elif d.mode == "goto":
            goal = d.goal
        timings["selection_ms"] = (time.perf_counter() - ts) * 1e3

        tp = time.perf_counter()
        no_path = False
        if d.mode == "scan":
            assert d.yaw is not None
            v, w = self.follower.rotate_toward(pose, d.yaw, dt)
        elif d.mode == "spin":
            v, w = self.follower.limit(0.0, d.spin_sign * cfg.follower.spin_speed, dt)
        elif d.mode == "frontier" and goal is None:
            v, w = self.follower.rotate_toward(pose, d.bearing or pose.yaw, dt)
        elif goal is not None:
            plan = self._plan_to(win, xy, goal, now)
            path = plan.path
            tol = cfg.follower.goal_tolerance_m
            stuck_at_end = len(path) < 2 or math.hypot(path[-1][0] - xy[0], path[-1][1] - xy[1]) < tol
            if stuck_at_end and math.hypot(goal[0] - xy[0], goal[1] - xy[1]) > tol:
                # No path, or one that ends where the robot already is: the goal is cut off.
                no_path = True
                if d.mode == "frontier":
                    self.fsm.goal_failed()  # unreachable: choose another next cycle
                v, w = self.follower.stop(dt)
            else:
                v, w, _reached = self.follower.follow(path, pose, dt)
        else:
            v, w = self.follower.stop(dt)
        timings["path_ms"] = (time.perf_counter() - tp) * 1e3

        recovering = False
        if d.mode in ("bearing", "frontier", "goto"):
            # A cycle that wanted to move but found no path counts as a full-speed intent: a robot
            # boxed in by its own inflation must trigger the recovery, not stand still forever.
            self.stuck.observe(now, pose, cfg.follower.max_linear if no_path else v)
        else:
            self.stuck.reset()
        rec = self.stuck.command(now)
        if rec is not None:
            v, w = self.follower.limit(rec[0], rec[1], dt)
            recovering = True
        new = self.fsm.transitions[self._n_transitions:]
        self._n_transitions = len(self.fsm.transitions)
        timings["step_ms"] = (time.perf_counter() - t0) * 1e3
        return CycleOutput(linear=v, angular=w, state=self.fsm.state, reason=self.fsm.reason, directive=d,
                           goal=goal, frontier=chosen, path=path, frontiers=fr, transitions=list(new),
                           recovering=recovering, timings_ms=timings)
