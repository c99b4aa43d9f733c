"""Procedural outdoor worlds from a seed: pure data in, pure data out (plus ray-cast measurement).

Layout: the start pose and the target are placed first (start 60-80 m from the target, facing it),
then a corridor along the approach and discs around the target and the start are kept clear, and
buildings, billboards, trees, shrubs, distractors and the other target kinds (as landmarks the
prompt must tell apart) fill the rest. Scenario gates (scenarios.py) then go across the corridor.
Every random draw comes from one `random.Random(seed)` stream (attempt k of a seed re-seeds with
(seed, k)), so a seed always gives the same world, on any machine.
"""

from __future__ import annotations

import math
import random
from dataclasses import dataclass

import numpy as np

from services.base_driver.sim import scenarios
from services.base_driver.sim.config import SimConfig
from services.base_driver.sim.spec import GROUP_TARGET, GROUP_WORLD, Primitive, WorldSpec
from services.base_driver.sim.targets import LABEL, TARGET_KINDS, distractor_primitives, target_primitives
from shared.geometry import SE2, wrap_angle

_BUILDING_COLOURS = [(0.80, 0.78, 0.74), (0.62, 0.62, 0.64), (0.72, 0.66, 0.56), (0.55, 0.50, 0.46),
                     (0.85, 0.84, 0.80), (0.46, 0.50, 0.56), (0.66, 0.58, 0.50)]
_ROOF_COLOURS = [(0.35, 0.33, 0.32), (0.45, 0.30, 0.25), (0.30, 0.34, 0.38)]
_PANEL_COLOURS = [(0.95, 0.85, 0.2), (0.2, 0.45, 0.85), (0.95, 0.95, 0.97), (0.3, 0.75, 0.35),
                  (0.9, 0.5, 0.15), (0.6, 0.3, 0.7)]
_LEAF_COLOURS = [(0.20, 0.42, 0.18), (0.26, 0.50, 0.22), (0.18, 0.36, 0.20), (0.32, 0.48, 0.20)]
TRUNK = (0.38, 0.27, 0.17, 1.0)


def _rgba(c: tuple[float, float, float], rng: random.Random, jitter: float = 0.04) -> tuple[float, ...]:
    return (*(round(min(1.0, max(0.0, v + rng.uniform(-jitter, jitter))), 3) for v in c), 1.0)


@dataclass
class _Layout:
    """Where things may go: the placement area, the clear corridor and the discs already taken."""

    half_x: float
    half_y: float
    start: np.ndarray
    target: np.ndarray
    corridor: float
    target_keep: float
    start_keep: float
    discs: list[tuple[float, float, float]]

    def free(self, x: float, y: float, r: float, gap: float = 1.0) -> bool:
        if abs(x) > self.half_x - r or abs(y) > self.half_y - r:
            return False
        p = np.array([x, y])
        seg = self.target - self.start
        t = float(np.clip(np.dot(p - self.start, seg) / np.dot(seg, seg), 0.0, 1.0))
        if np.linalg.norm(p - (self.start + t * seg)) < self.corridor + r:
            return False
        if np.linalg.norm(p - self.target) < self.target_keep + r:
            return False
        if np.linalg.norm(p - self.start) < self.start_keep + r:
            return False
        return all(math.hypot(x - dx, y - dy) >= r + dr + gap for dx, dy, dr in self.discs)


def _place_approach(rng: random.Random, cfg: SimConfig, distance: float, margin: float
                    ) -> tuple[np.ndarray, np.ndarray]:
    """A start and a target `distance` apart, both inside the placement area."""
    hx = cfg.world.size_x_m / 2 - margin
    hy = cfg.world.size_y_m / 2 - margin
    for _ in range(2000):
        th = rng.uniform(-math.pi, math.pi)
        dx, dy = distance * math.cos(th), distance * math.sin(th)
        xlo, xhi = max(-hx, -hx + dx), min(hx, hx + dx)
        ylo, yhi = max(-hy, -hy + dy), min(hy, hy + dy)
        if xlo <= xhi and ylo <= yhi:
            target = np.array([rng.uniform(xlo, xhi), rng.uniform(ylo, yhi)])
            return target - np.array([dx, dy]), target
    raise ValueError(f"a {distance:.0f} m approach does not fit a {cfg.world.size_x_m} x {cfg.world.size_y_m} "
                     "m world")


def _spot(rng: random.Random, lay: _Layout, r: float, tries: int = 60) -> tuple[float, float] | None:
    for _ in range(tries):
        x, y = rng.uniform(-lay.half_x, lay.half_x), rng.uniform(-lay.half_y, lay.half_y)
        if lay.free(x, y, r):
            lay.discs.append((x, y, r))
            return x, y
    return None


def _buildings(rng: random.Random, lay: _Layout, cfg: SimConfig) -> list[Primitive]:
    w = cfg.world
    out = []
    for _ in range(w.n_buildings):
        hx, hy = rng.uniform(*w.building_half_extent_m), rng.uniform(*w.building_half_extent_m)
        spot = _spot(rng, lay, math.hypot(hx, hy))
        if spot is None:
            continue
        h = rng.uniform(*w.building_height_m)
        yaw = rng.uniform(0, math.pi)
        lab = LABEL["building"]
        out.append(Primitive("box", (hx, hy, h / 2), _rgba(rng.choice(_BUILDING_COLOURS), rng), lab,
                             (spot[0], spot[1], h / 2), yaw, role="building"))
        if rng.random() < 0.35:  # a darker roof storey makes silhouettes less uniform
            out.append(Primitive("box", (hx * 0.7, hy * 0.7, 1.2), _rgba(rng.choice(_ROOF_COLOURS), rng), lab,
                                 (spot[0], spot[1], h + 1.2), yaw, role="building"))
    return out


def _billboards(rng: random.Random, lay: _Layout, cfg: SimConfig) -> list[Primitive]:
    out = []
    lab = LABEL["billboard"]
    for _ in range(cfg.world.n_billboards):
        half_w = rng.uniform(2.0, 4.0)
        spot = _spot(rng, lay, half_w)
        if spot is None:
            continue
        yaw = rng.uniform(0, math.pi)
        bottom, half_h = rng.uniform(2.5, 5.0), rng.uniform(1.0, 2.0)
        c, s = math.cos(yaw), math.sin(yaw)
        for side in (-1, 1):
            px, py = spot[0] - s * side * half_w * 0.8, spot[1] + c * side * half_w * 0.8
            out.append(Primitive("cylinder", (0.15, (bottom + half_h) / 2), (0.4, 0.4, 0.42, 1.0), lab,
                                 (px, py, (bottom + half_h) / 2), role="billboard"))
        out.append(Primitive("box", (0.15, half_w, half_h), _rgba(rng.choice(_PANEL_COLOURS), rng), lab,
                             (spot[0], spot[1], bottom + half_h), yaw, role="billboard"))
    return out


def _vegetation(rng: random.Random, lay: _Layout, cfg: SimConfig) -> list[Primitive]:
    out = []
    lab = LABEL["vegetation"]
    for _ in range(cfg.world.n_trees):
        crown = rng.uniform(1.5, 4.0)
        spot = _spot(rng, lay, crown)
        if spot is None:
            continue
        trunk_h = rng.uniform(2.0, 5.0)
        out.append(Primitive("cylinder", (rng.uniform(0.2, 0.4), trunk_h / 2), TRUNK, lab,
                             (spot[0], spot[1], trunk_h / 2), role="tree"))
        leaf = _rgba(rng.choice(_LEAF_COLOURS), rng)
        if rng.random() < 0.3:  # conifer: a tall capsule crown
            out.append(Primitive("capsule", (crown * 0.6, crown), leaf, lab,
                                 (spot[0], spot[1], trunk_h + crown), role="tree"))
        else:
            out.append(Primitive("sphere", (crown,), leaf, lab, (spot[0], spot[1], trunk_h + crown * 0.8),
                                 role="tree"))
    for _ in range(cfg.world.n_shrubs):
        r = rng.uniform(0.5, 1.5)
        spot = _spot(rng, lay, r)
        if spot is None:
            continue
        out.append(Primitive("sphere", (r,), _rgba(rng.choice(_LEAF_COLOURS), rng, 0.06), lab,
                             (spot[0], spot[1], r * 0.6), role="shrub"))
    return out


def _distractors(rng: random.Random, lay: _Layout, cfg: SimConfig) -> list[Primitive]:
    out = []
    for _ in range(cfg.world.n_distractors):
        spot = _spot(rng, lay, 3.0)
        if spot is None:
            continue
        parts, _ = distractor_primitives(rng, spot[0], spot[1])
        out += parts
    return out


def _landmarks(rng: random.Random, lay: _Layout, cfg: SimConfig, kind: str
               ) -> tuple[list[Primitive], dict[str, tuple[float, float]]]:
    """The other target kinds, somewhere off the approach: the prompt, not the scene, picks one."""
    out: list[Primitive] = []
    where: dict[str, tuple[float, float]] = {}
    for other in sorted(TARGET_KINDS):
        if other == kind:
            continue
        k = TARGET_KINDS[other]
        for _ in range(80):
            x, y = rng.uniform(-lay.half_x, lay.half_x), rng.uniform(-lay.half_y, lay.half_y)
            far = all(math.hypot(x - px, y - py) >= cfg.world.landmark_min_separation_m
                      for px, py in [tuple(lay.target), *where.values()])
            if far and lay.free(x, y, k.radius_m + 2.0):
                lay.discs.append((x, y, k.radius_m + 2.0))
                out += target_primitives(other, x, y, rng.uniform(-math.pi, math.pi), GROUP_WORLD)
                where[other] = (round(x, 3), round(y, 3))
                break
    return out, where


def _base_world(rng: random.Random, seed: int, scenario: str, kind: str, distance: float,
                cfg: SimConfig, start_yaw_offset: float = 0.0) -> WorldSpec:
    w = cfg.world
    k = TARGET_KINDS[kind]
    start, target = _place_approach(rng, cfg, distance, w.edge_margin_m + k.radius_m)
    toward = math.atan2(target[1] - start[1], target[0] - start[0])
    jitter = math.radians(rng.uniform(-w.start_yaw_jitter_deg, w.start_yaw_jitter_deg))
    yaw = float(wrap_angle(toward + start_yaw_offset + jitter))
    lay = _Layout(w.size_x_m / 2 - w.edge_margin_m, w.size_y_m / 2 - w.edge_margin_m, start, target,
                  w.corridor_half_width_m, w.target_clearance_m + k.radius_m, w.start_clearance_m,
                  [(float(target[0]), float(target[1]), k.radius_m)])
    # The target's front (library colonnade, mast hut side) faces the start.
    prims = target_primitives(kind, float(target[0]), float(target[1]), toward + math.pi + math.pi / 2,
                              GROUP_TARGET)
    landmarks: dict[str, tuple[float, float]] = {}
    if w.other_targets:
        lm, landmarks = _landmarks(rng, lay, cfg, kind)
        prims += lm
    prims += _buildings(rng, lay, cfg) + _billboards(rng, lay, cfg)
    prims += _vegetation(rng, lay, cfg) + _distractors(rng, lay, cfg)
    return WorldSpec(
        seed=seed, scenario=scenario, target_kind=kind,
        target_position=(round(float(target[0]), 4), round(float(target[1]), 4), k.center_z_m),
        target_height_m=k.height_m, target_radius_m=k.radius_m,
        start_pose=SE2(round(float(start[0]), 4), round(float(start[1]), 4), round(yaw, 6)),
        size_m=(w.size_x_m, w.size_y_m), primitives=prims, cruise_speed_mps=cfg.scenario.cruise_speed_mps,
        landmarks=landmarks,
    )


def _wanted_gates(rng: random.Random, scenario: str, cfg: SimConfig) -> list[str]:
    if scenario == "open":
        return []
    if scenario in ("short", "long"):
        return [scenario]
    wants = ["short"] * max(1, cfg.scenario.mixed_short) + ["long"] * max(1, cfg.scenario.mixed_long)
    if rng.random() < 0.5:
        wants.append("short")
    rng.shuffle(wants)
    return wants


def generate_world(seed: int, scenario: str = "open", target_kind: str | None = None,
                   cfg: SimConfig | None = None) -> WorldSpec:
    """A world for `seed` whose measured occlusion intervals make `scenario`; deterministic.

    Each attempt re-seeds from (seed, attempt), so a rare failed layout never shifts the others.
    """
    cfg = cfg or SimConfig()
    if scenario not in scenarios.SCENARIOS:
        raise ValueError(f"scenario {scenario!r} not one of {', '.join(scenarios.SCENARIOS)}")
    if target_kind is not None and target_kind not in TARGET_KINDS:
        raise ValueError(f"target kind {target_kind!r} not one of {', '.join(TARGET_KINDS)}")
    last: WorldSpec | None = None
    for attempt in range(cfg.world.max_attempts):
        rng = random.Random(f"ezreal-world/{seed}/{attempt}")
        kind = target_kind or rng.choice(sorted(TARGET_KINDS))
        distance = rng.uniform(*cfg.world.start_distance_m)
        spec = _base_world(rng, seed, scenario, kind, distance, cfg)
        if not scenarios.place_gates(rng, spec, cfg, _wanted_gates(rng, scenario, cfg)):
            continue
        spec.occlusion_intervals = scenarios.measure_occlusion(spec, cfg)
        spec.approach_length_m = round(scenarios.approach_length(spec, cfg), 3)
        spec.attempts = attempt + 1
        last = spec
        if scenarios.satisfies(scenario, spec.occlusion_intervals, cfg):
            return spec
    raise RuntimeError(f"no {scenario!r} world for seed {seed} in {cfg.world.max_attempts} attempts"
                       + (f" (last measured {last.occlusion_intervals})" if last else ""))


def snapshot_world(seed: int, target_kind: str, distance_m: float, bearing_deg: float = 0.0,
                   cfg: SimConfig | None = None) -> WorldSpec:
    """An open world with the robot `distance_m` from the target, the target at `bearing_deg` in the
    camera (positive = left of the optical axis), for single-frame checks and training data."""
    cfg = cfg or SimConfig()
    if target_kind not in TARGET_KINDS:
        raise ValueError(f"target kind {target_kind!r} not one of {', '.join(TARGET_KINDS)}")
    closest = TARGET_KINDS[target_kind].radius_m + cfg.robot.length_m + 1.0
    if not distance_m >= closest:
        raise ValueError(f"distance {distance_m} m: the robot must stand >= {closest:.1f} m from a {target_kind}")
    rng = random.Random(f"ezreal-snapshot/{seed}/{target_kind}/{distance_m:.3f}")
    spec = _base_world(rng, seed, "snapshot", target_kind, float(distance_m), cfg)
    # Turn the base so the bearing holds at the camera (which sits ahead of base_link): fixed point.
    s = spec.start_pose
    tx, ty, _ = spec.target_position
    fwd = cfg.camera.position_m[0]
    yaw = math.atan2(ty - s.y, tx - s.x) - math.radians(bearing_deg)
    for _ in range(8):
        cx, cy = s.x + fwd * math.cos(yaw), s.y + fwd * math.sin(yaw)
        yaw = math.atan2(ty - cy, tx - cx) - math.radians(bearing_deg)
    spec.start_pose = SE2(s.x, s.y, float(wrap_angle(yaw)))
    spec.approach_length_m = round(scenarios.approach_length(spec, cfg), 3)
    return spec
