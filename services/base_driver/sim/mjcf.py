"""WorldSpec -> MJCF XML, with the render settings that make llvmpipe 25x faster than MuJoCo's
defaults (research/simulator.md): no MSAA, no shadows, a coarse ground-plane grid, explicit
statistic extent so the clip planes are exactly near/far metres, fewer slices on round geoms.

The robot is a free body whose pose the kinematic base sets each physics step (robot.py); its
collision box hovers `ground_clearance_m` above the ground so only obstacles ever touch it.
"""

from __future__ import annotations

import math

from services.base_driver.sim.config import SimConfig
from services.base_driver.sim.spec import GROUP_ROBOT, Primitive, WorldSpec
from services.base_driver.sim.targets import LABEL
from shared.geometry import SE3, camera_pose_in_base

# MuJoCo's camera looks down its -z with +y up; the optical frame looks down +z with +y down.
_OPTICAL_TO_MJCAM = ((1.0, 0.0, 0.0), (0.0, -1.0, 0.0), (0.0, 0.0, -1.0))

ROBOT_BODY = "robot"
ROBOT_COLLIDER = "robot_collider"
CAMERA_NAME = "front"
GROUND_NAME = "ground"
EXTENT = 100.0


def _f(v: float) -> str:
    return f"{v:.4f}".rstrip("0").rstrip(".") if abs(v) > 1e-9 else "0"


def _vec(vs: tuple[float, ...] | list[float]) -> str:
    return " ".join(_f(float(v)) for v in vs)


def _quat_yaw(yaw: float) -> str:
    return _vec((math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)))


def geom_xml(p: Primitive, name: str) -> str:
    attrs = [f'name="{name}"', f'type="{p.type}"', f'size="{_vec(p.size)}"', f'rgba="{_vec(p.rgba)}"',
             f'group="{p.group}"']
    if p.fromto is not None:
        attrs.append(f'fromto="{_vec(p.fromto)}"')
    else:
        attrs.append(f'pos="{_vec(p.pos)}"')
        if abs(p.yaw) > 1e-9:
            attrs.append(f'quat="{_quat_yaw(p.yaw)}"')
    return f"<geom {' '.join(attrs)}/>"


def camera_extrinsics(cfg: SimConfig) -> SE3:
    """T_base_camera: the optical frame in base_link (base_link sits on the ground plane)."""
    return camera_pose_in_base(tuple(cfg.camera.position_m), cfg.camera.pitch_deg)


def _camera_quat(cfg: SimConfig) -> str:
    import numpy as np

    from shared.geometry import quat_from_matrix

    R = camera_extrinsics(cfg).R @ np.array(_OPTICAL_TO_MJCAM)
    x, y, z, w = quat_from_matrix(R)
    return _vec((w, x, y, z))


def _robot_xml(spec: WorldSpec, cfg: SimConfig) -> str:
    r = cfg.robot
    hl, hw = r.length_m / 2, r.width_m / 2
    body_h = r.height_m - r.ground_clearance_m
    cz = r.ground_clearance_m + body_h / 2
    wheels = []
    for i, (sx, sy) in enumerate(((1, 1), (1, -1), (-1, 1), (-1, -1))):
        wheels.append(
            f'<geom name="wheel{i}" type="cylinder" size="{_f(r.wheel_radius_m)} 0.04" '
            f'pos="{_vec((sx * (hl - r.wheel_radius_m), sy * r.wheel_track_m / 2, r.wheel_radius_m))}" '
            f'zaxis="0 1 0" rgba="0.1 0.1 0.1 1" contype="0" conaffinity="0" group="{GROUP_ROBOT}"/>')
    cam = cfg.camera
    s = spec.start_pose
    return (
        f'<body name="{ROBOT_BODY}" pos="{_vec((s.x, s.y, 0.0))}" quat="{_quat_yaw(s.yaw)}">'
        f'<freejoint name="robot_free"/>'
        f'<geom name="{ROBOT_COLLIDER}" type="box" size="{_vec((hl, hw, body_h / 2))}" pos="0 0 {_f(cz)}" '
        f'rgba="0.85 0.85 0.85 1" mass="20" group="{GROUP_ROBOT}"/>'
        + "".join(wheels)
        + f'<camera name="{CAMERA_NAME}" pos="{_vec(cam.position_m)}" quat="{_camera_quat(cfg)}" '
        f'fovy="{_f(cam.effective_vfov_deg)}"/>'
        "</body>"
    )


def build_mjcf(spec: WorldSpec, cfg: SimConfig, with_robot: bool = True) -> tuple[str, list[int]]:
    """XML and the segmentation label of each geom in model order (the ground first).

    The geom order is fixed by construction (ground, primitives in spec order, robot geoms), so the
    label table needs no name lookups after compilation.
    """
    w, c = cfg.world, cfg.camera
    gx = w.size_x_m / 2 + w.ground_margin_m
    gy = w.size_y_m / 2 + w.ground_margin_m
    geoms = []
    labels = [LABEL["ground"]]
    for i, p in enumerate(spec.primitives):
        geoms.append(geom_xml(p, f"g{i}_{p.role or 'obj'}"))
        labels.append(p.label)
    robot = ""
    if with_robot:
        robot = _robot_xml(spec, cfg)
        labels += [LABEL["robot"]] * 5
    xml = f"""<mujoco model="ezreal_world_{spec.seed}_{spec.scenario}">
  <compiler angle="radian"/>
  <option timestep="{_f(cfg.robot.physics_dt_s)}" gravity="0 0 0"/>
  <statistic extent="{_f(EXTENT)}" center="0 0 0"/>
  <visual>
    <global offwidth="{c.width}" offheight="{c.height}"/>
    <quality offsamples="0" shadowsize="0" numslices="{c.render_quality_slices}" numstacks="{c.render_quality_stacks}"/>
    <map znear="{c.near_m / EXTENT:.6g}" zfar="{c.far_m / EXTENT:.6g}"/>
    <headlight ambient="0.45 0.45 0.45" diffuse="0.35 0.35 0.35" specular="0 0 0"/>
  </visual>
  <asset>
    <texture name="grass" type="2d" builtin="checker" rgb1="0.36 0.46 0.26" rgb2="0.40 0.50 0.30"
      width="512" height="512" mark="random" random="0.05" markrgb="0.30 0.32 0.20"/>
    <material name="ground" texture="grass" texrepeat="{_f(gx / 5)} {_f(gy / 5)}"/>
  </asset>
  <worldbody>
    <light directional="true" dir="-0.3 -0.2 -1" diffuse="0.55 0.55 0.5" specular="0 0 0" castshadow="false"/>
    <geom name="{GROUND_NAME}" type="plane" size="{_f(gx)} {_f(gy)} {_f(w.ground_grid_m)}" material="ground"/>
    {chr(10).join(geoms)}
    {robot}
  </worldbody>
</mujoco>"""
    return xml, labels
