"""Simulator: one world, one kinematic Scout-Mini, one camera. The pure core of the sim driver.

The world frame doubles as the odom frame: odometry is perfect (the pose the base integrates),
which isolates navigation from state-estimation error; add noise in a consumer if wanted.
base_link sits on the ground plane under the robot centre, x forward, y left, z up.

The GL context is made lazily by the first render() so the object can be constructed in one thread
and used in another, but every render must then come from that thread (EGL contexts are bound to
the thread that made them current).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import mujoco
import numpy as np

from services.base_driver.sim.config import SimConfig
from services.base_driver.sim.mjcf import (
    CAMERA_NAME,
    GROUND_NAME,
    ROBOT_BODY,
    ROBOT_COLLIDER,
    build_mjcf,
    camera_extrinsics,
)
from services.base_driver.sim.robot import KinematicBase
from services.base_driver.sim.scenarios import target_sampler
from services.base_driver.sim.spec import WorldSpec
from services.base_driver.sim.targets import TARGET_KINDS
from services.base_driver.sim.visibility import VisibilityProbe
from shared.geometry import R_BASE_OPTICAL, SE2, SE3, CameraIntrinsics, quat_from_yaw


@dataclass
class Frame:
    rgb: np.ndarray            # (H, W, 3) uint8
    depth: np.ndarray          # (H, W) float32, metres along the optical axis, inf = no return
    labels: np.ndarray | None  # (H, W) uint8 class per pixel (CLASS_NAMES), when asked for
    time: float                # sim seconds at which it was rendered
    pose: SE3                  # base_link in world at that time


@dataclass
class Truth:
    """Ground truth for evaluation; no service may act on it."""

    target_kind: str
    target_position: tuple[float, float, float]
    target_distance: float          # base_link to target centre, in the ground plane (m)
    target_visible_px: int | None   # target-label pixels of the frame's labels (None: not given)
    target_visible_fraction: float  # ray-sampled: see visibility.py (in view and unoccluded)
    target_in_view: bool            # the target centre projects inside the image, in front
    target_bearing_world: float     # yaw of camera -> target centre in the world (rad)
    target_bearing_camera: float    # bearing in the camera, positive left (rad)
    collision: bool                 # the last step() was blocked by an obstacle
    collisions: int                 # collision events so far (a run of blocked steps counts once)
    # Of the target samples inside the image, the share nothing hides (None: none in the image).
    # Unlike target_visible_fraction it ignores the frame edge: occlusion only.
    target_unoccluded_fraction: float | None = None


class Simulator:
    def __init__(self, spec: WorldSpec, cfg: SimConfig | None = None) -> None:
        self.spec = spec
        self.cfg = cfg = cfg or SimConfig()
        xml, labels = build_mjcf(spec, cfg)
        self.model = mujoco.MjModel.from_xml_string(xml)
        self.data = mujoco.MjData(self.model)
        self._geom_labels = np.asarray(labels, np.uint8)
        if len(self._geom_labels) != self.model.ngeom:
            raise RuntimeError(f"label table has {len(labels)} entries for {self.model.ngeom} geoms")
        self._body = self.model.body(ROBOT_BODY).id
        self._collider = self.model.geom(ROBOT_COLLIDER).id
        self._ground = self.model.geom(GROUND_NAME).id
        self._qadr = self.model.jnt_qposadr[self.model.body_jntadr[self._body]]
        self.base = KinematicBase(cfg.robot, spec.start_pose)
        cam = cfg.camera
        self.intrinsics = CameraIntrinsics.from_vfov(cam.width, cam.height, cam.effective_vfov_deg)
        self.T_base_camera = camera_extrinsics(cfg)
        self._probe = VisibilityProbe(self.model, self.data, target_sampler(spec, cfg), exclude_body=self._body)
        self._target_label = TARGET_KINDS[spec.target_kind].label
        self._renderer = None
        self.time = 0.0
        self.steps = 0
        # time = round(t0 + n * dt, 9) over the current run of n steps of one dt, which began at t0.
        # Found in review: accumulating round(time + dt, 9) loses up to 5e-10 s per step when dt is
        # not a 9-decimal number (1/3, 1/12 s), so sim time drifted from k/hz and the episode's
        # 'end' (sim.time >= max_sim_time) came a frame late. Decimal dts (0.1 s at 10 Hz) give the
        # same times as the accumulation did.
        self._run_t0 = 0.0
        self._run_dt: float | None = None
        self._run_n = 0
        self.collision = False
        self.collisions = 0
        self._set_pose(self.base.pose)
        if self._touches():
            raise RuntimeError(f"start pose {spec.start_pose} collides with the world")

    # --- state ------------------------------------------------------------------------------

    def pose(self) -> SE3:
        return self.base.pose.to_se3()

    def velocity(self) -> tuple[float, float]:
        return self.base.linear, self.base.angular

    def camera_pose(self) -> SE3:
        return self.pose().compose(self.T_base_camera)

    # --- motion -----------------------------------------------------------------------------

    def _set_pose(self, p: SE2) -> None:
        q = quat_from_yaw(p.yaw)
        a = self._qadr
        self.data.qpos[a:a + 7] = [p.x, p.y, 0.0, q[3], q[0], q[1], q[2]]
        mujoco.mj_fwdPosition(self.model, self.data)

    def _touches(self) -> bool:
        """Does the robot's collision box touch anything but the ground (at the current qpos)?"""
        d = self.data
        for i in range(d.ncon):
            c = d.contact[i]
            pair = (c.geom1, c.geom2)
            if self._collider in pair and self._ground not in pair and c.dist <= 0.0:
                return True
        return False

    def _try(self, p: SE2) -> bool:
        self._set_pose(p)
        return not self._touches()

    def teleport(self, pose: SE2) -> None:
        """Put the robot at `pose` at rest (data generation, tests); raises if it would collide."""
        if not self._try(pose):
            self._set_pose(self.base.pose)
            raise ValueError(f"pose {pose} collides with the world")
        self.base.pose, self.base.linear, self.base.angular = pose, 0.0, 0.0

    def step(self, linear: float, angular: float, dt: float, decel: tuple[float, float] | None = None) -> None:
        """Advance by dt sim seconds under the command (limits applied), in physics_dt sub-steps;
        `decel` (a fail-safe stop) is the braking rate, see KinematicBase.limited.

        A sub-step that would end in contact is refused; turning on the spot is still allowed when
        that alone is free, so the robot can turn away from a wall it ran into."""
        if dt <= 0:
            return
        n = max(1, math.ceil(dt / self.cfg.robot.physics_dt_s - 1e-9))
        h = dt / n
        blocked = False
        b = self.base
        for _ in range(n):
            v, w = b.limited(linear, angular, h, decel)
            # Mean velocity over the sub-step: exact distance under constant acceleration.
            new = b.integrate(0.5 * (v + b.linear), 0.5 * (w + b.angular), h)
            if self._try(new):
                b.pose, b.linear, b.angular = new, v, w
                continue
            blocked = True
            turn = SE2(b.pose.x, b.pose.y, new.yaw)
            if abs(w) > 1e-9 and self._try(turn):
                b.pose, b.linear, b.angular = turn, 0.0, w
            else:
                b.linear, b.angular = 0.0, 0.0
        self._set_pose(b.pose)
        if blocked and not self.collision:
            self.collisions += 1
        self.collision = blocked
        self.steps += 1
        if dt != self._run_dt:  # a new dt: count from the time reached so far
            self._run_t0, self._run_dt, self._run_n = self.time, dt, 0
        self._run_n += 1
        self.time = round(self._run_t0 + self._run_n * dt, 9)

    # --- sensing ----------------------------------------------------------------------------

    def _ensure_renderer(self):
        if self._renderer is None:
            from services.base_driver.sim.camera import Renderer

            self._renderer = Renderer(self.model, CAMERA_NAME, self.cfg.camera, self._geom_labels,
                                      self.cfg.camera.pitch_deg)
        return self._renderer

    def render(self, segmentation: bool = False) -> Frame:
        r = self._ensure_renderer()
        rgb, depth = r.render(self.data)
        labels = r.segment(self.data) if segmentation else None
        return Frame(rgb, depth, labels, self.time, self.pose())

    def truth(self, labels: np.ndarray | None = None) -> Truth:
        T_wc = self.camera_pose()
        eye = T_wc.t
        pts, on, vis = self._probe.sample(eye)
        K = self.intrinsics
        pc = T_wc.inverse().apply(pts)
        z = pc[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            u = K.fx * pc[:, 0] / z + K.cx
            v = K.fy * pc[:, 1] / z + K.cy
        in_view = (z > 0) & (u >= 0) & (u < K.width) & (v >= 0) & (v < K.height)
        total = int(on.sum())
        fraction = float((vis & in_view).sum()) / total if total else 0.0
        n_in = int((on & in_view).sum())
        unoccluded = float((vis & in_view).sum()) / n_in if n_in else None
        tx, ty, tz = self.spec.target_position
        base = self.base.pose
        tc = T_wc.inverse().apply(np.array([tx, ty, tz]))
        d_base = R_BASE_OPTICAL @ (tc / np.linalg.norm(tc))
        centre_in = bool(tc[2] > 0 and 0 <= K.fx * tc[0] / tc[2] + K.cx < K.width
                         and 0 <= K.fy * tc[1] / tc[2] + K.cy < K.height)
        px = None if labels is None else int(np.count_nonzero(labels == self._target_label))
        return Truth(
            target_kind=self.spec.target_kind,
            target_position=(float(tx), float(ty), float(tz)),
            target_distance=float(math.hypot(tx - base.x, ty - base.y)),
            target_visible_px=px,
            target_visible_fraction=min(1.0, max(0.0, fraction)),
            target_in_view=centre_in,
            target_bearing_world=math.atan2(ty - eye[1], tx - eye[0]),
            target_bearing_camera=math.atan2(d_base[1], d_base[0]),
            collision=self.collision,
            collisions=self.collisions,
            target_unoccluded_fraction=unoccluded,
        )

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    def __enter__(self) -> Simulator:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
