"""The pure planner core in a small closed loop: synthetic depth, a kinematic base, a scripted target."""

from __future__ import annotations

import math

import numpy as np

from services.planner.config import PlannerConfig
from services.planner.core import PlannerCore
from services.planner.fsm import FsmInput, HeadingView, TargetView
from services.planner.synthetic import render_depth
from shared.geometry import SE2, CameraIntrinsics, camera_pose_in_base

K = CameraIntrinsics.from_vfov(120, 90, 60)
T_BC = camera_pose_in_base((0.25, 0.0, 0.55))
DT = 0.1


def shadowed(p: SE2, wall, target) -> bool:
    """Is the straight line from the robot to the target blocked by the wall's footprint?"""
    x0, y0, _, x1, y1, _ = wall
    for s in np.linspace(0, 1, 60):
        x, y = p.x + s * (target[0] - p.x), p.y + s * (target[1] - p.y)
        if x0 <= x <= x1 and y0 <= y <= y1:
            return True
    return False


def episode(boxes, target, start: SE2, frames: int, cfg: PlannerConfig | None = None):
    core = PlannerCore(cfg or PlannerConfig())
    pose, states, collisions = start, [], 0
    last_live = math.atan2(target[1] - start.y, target[0] - start.x)
    for k in range(frames):
        T_wb = pose.to_se3()
        core.integrate(render_depth(K, T_wb.compose(T_BC), boxes), K, T_BC, T_wb)
        dist = math.hypot(target[0] - pose.x, target[1] - pose.y)
        bearing = math.atan2(target[1] - pose.y, target[0] - pose.x)
        occluded = any(shadowed(pose, b, target) for b in boxes)
        if not occluded:
            last_live = bearing
        tv = TargetView("occluded" if occluded else "visible", bearing, None if occluded or dist > 20 else dist)
        hv = HeadingView(last_live, "fused" if occluded else "live", (start.x, start.y))
        out = core.step(FsmInput(now=k * DT, pose=pose, target=tv, heading=hv))
        states.append(out.state)
        if out.state in ("ARRIVED", "TIMEOUT"):
            break
        nx = pose.x + out.linear * math.cos(pose.yaw) * DT
        ny = pose.y + out.linear * math.sin(pose.yaw) * DT
        if any(b[0] - 0.3 < nx < b[3] + 0.3 and b[1] - 0.3 < ny < b[4] + 0.3 for b in boxes):
            collisions += 1
            nx, ny = pose.x, pose.y
        pose = SE2(nx, ny, float(math.remainder(pose.yaw + out.angular * DT, 2 * math.pi)))
    return core, pose, states, collisions


def test_open_field_arrives_straight():
    target = (25.0, 5.0)
    core, pose, states, collisions = episode([], target, SE2(0, 0, 0), 400)
    assert states[-1] == "ARRIVED", core.fsm.reason
    assert set(states) == {"PURSUE", "ARRIVED"}
    assert collisions == 0
    assert math.hypot(target[0] - pose.x, target[1] - pose.y) < 5.0


def test_wall_occlusion_maintain_then_reacquire_and_arrive():
    wall = (8.0, -4.0, 0.0, 9.0, 4.0, 3.0)
    target = (26.0, 0.0)
    core, pose, states, collisions = episode([wall], target, SE2(0, -6.0, 0.3), 900)
    assert states[-1] == "ARRIVED", [(t.src, t.dst, t.reason) for t in core.fsm.transitions]
    assert "MAINTAIN" in states  # the wall hid the target on the way
    assert collisions == 0
    assert math.hypot(target[0] - pose.x, target[1] - pose.y) < 5.0


def test_timeout():
    cfg = PlannerConfig().with_fsm(max_time_s=2.0)
    _core, _pose, states, _ = episode([], (80.0, 0.0), SE2(), 40, cfg)
    assert states[-1] == "TIMEOUT"


def test_deterministic_given_inputs():
    """Lockstep episodes must depend on their inputs only: the same run twice gives the same path."""
    wall = (8.0, -4.0, 0.0, 9.0, 4.0, 3.0)
    a = episode([wall], (20.0, 0.0), SE2(0, -6.0, 0.3), 120)
    b = episode([wall], (20.0, 0.0), SE2(0, -6.0, 0.3), 120)
    assert a[1] == b[1] and a[2] == b[2]
