"""Occlusion scenarios and the measurement of their occlusion intervals.

Geometry forces the design: on a straight approach the line of sight to the target runs along the
path itself, so an occluder *beside* the path can never hide the target's centre. Scenario
occluders therefore straddle the approach and the robot drives *through* them:

- gantry: a billboard panel on two poles across the path (thin: short occlusions). The robot
  passes under the panel between the poles.
- arch: a gatehouse block with a passage (deep: long occlusions). The robot drives through.

Seen from afar the target shows over the occluder's top; closer, the top edge climbs over the
target and hides it; under/through the occluder the target reappears through the opening once the
remaining opening subtends the target. How long that takes at cruise speed depends on the
occluder's depth, height and distance to the target, so parameters are drawn and the result is
*measured* by ray sampling (visibility.py) along the straight approach; a draw is kept only when
the measured interval falls in the scenario's band. The stored intervals are the measurement on
the final world, never the intended value.
"""

from __future__ import annotations

import math
import random
from dataclasses import replace

import mujoco
import numpy as np

from services.base_driver.sim.config import SimConfig
from services.base_driver.sim.mjcf import build_mjcf
from services.base_driver.sim.spec import GROUP_TARGET, Gate, Primitive, WorldSpec
from services.base_driver.sim.targets import LABEL
from services.base_driver.sim.visibility import TargetSampler, VisibilityProbe

SCENARIOS = ("open", "short", "long", "mixed")

_GATE_COLOURS = [(0.62, 0.60, 0.58, 1.0), (0.75, 0.72, 0.66, 1.0), (0.50, 0.52, 0.56, 1.0)]
_PANEL_COLOURS = [(0.95, 0.85, 0.20, 1.0), (0.20, 0.45, 0.85, 1.0), (0.92, 0.92, 0.95, 1.0),
                  (0.30, 0.75, 0.35, 1.0)]


def _frame(spec: WorldSpec) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Start point, unit direction along the approach and unit lateral (left) direction."""
    s = spec.start_pose
    tx, ty, _ = spec.target_position
    u = np.array([tx - s.x, ty - s.y])
    u /= np.linalg.norm(u)
    return np.array([s.x, s.y]), u, np.array([-u[1], u[0]])


def gate_primitives(spec: WorldSpec, gate: Gate, rng: random.Random) -> list[Primitive]:
    """Primitives of a gate placed across the approach of `spec`."""
    o, u, n = _frame(spec)
    yaw = math.atan2(u[1], u[0])
    c = o + gate.along_m * u

    def at(lat: float) -> tuple[float, float]:
        p = c + lat * n
        return float(p[0]), float(p[1])

    half_pw, half_w = gate.passage_width_m / 2, gate.width_m / 2
    if gate.kind == "arch":
        colour = rng.choice(_GATE_COLOURS)
        lab = LABEL["building"]
        pillar_half = (half_w - half_pw) / 2
        parts = []
        for side in (1, -1):
            x, y = at(side * (half_pw + pillar_half))
            parts.append(Primitive("box", (gate.depth_m / 2, pillar_half, gate.top_m / 2), colour, lab,
                                   (x, y, gate.top_m / 2), yaw, role="gate"))
        x, y = at(0.0)
        lintel_h = (gate.top_m - gate.passage_height_m) / 2
        parts.append(Primitive("box", (gate.depth_m / 2, half_pw, lintel_h), colour, lab,
                               (x, y, gate.passage_height_m + lintel_h), yaw, role="gate"))
        return parts
    lab = LABEL["billboard"]
    parts = []
    for side in (1, -1):
        x, y = at(side * (half_pw + 0.25))
        parts.append(Primitive("cylinder", (0.2, gate.top_m / 2), (0.4, 0.4, 0.42, 1.0), lab,
                               (x, y, gate.top_m / 2), role="gate"))
    x, y = at(0.0)
    panel_h = (gate.top_m - gate.passage_height_m) / 2
    parts.append(Primitive("box", (gate.depth_m / 2, half_w, panel_h), rng.choice(_PANEL_COLOURS), lab,
                           (x, y, gate.passage_height_m + panel_h), yaw, role="gate"))
    return parts


def approach_length(spec: WorldSpec, cfg: SimConfig) -> float:
    """How far the straight approach runs: up to `stop_short_m` before the target's footprint."""
    return max(0.0, spec.start_distance_m - spec.target_radius_m - cfg.scenario.stop_short_m)


def target_sampler(spec: WorldSpec, cfg: SimConfig) -> TargetSampler:
    """Samples over the target's upper part (above sample_min_height_fraction of its height): the
    part a distant viewer sees over ground clutter, and what makes it recognisable."""
    sc = cfg.scenario
    tx, ty, _ = spec.target_position
    return TargetSampler((tx, ty), spec.target_radius_m, spec.target_height_m, sc.samples_lateral,
                         sc.samples_vertical, sc.sample_min_height_fraction * spec.target_height_m)


def visibility_profile(spec: WorldSpec, cfg: SimConfig, along_window: tuple[float, float] | None = None,
                       step_s: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(times_s, visible_fraction) at every measure step of a straight approach at cruise speed.

    The eye is the camera position of a robot driving the line toward the target; the model holds
    the world without the robot (the robot never occludes its own camera).
    """
    sc = cfg.scenario
    xml, _ = build_mjcf(spec, cfg, with_robot=False)
    model = mujoco.MjModel.from_xml_string(xml)
    data = mujoco.MjData(model)
    mujoco.mj_kinematics(model, data)
    sampler = target_sampler(spec, cfg)
    probe = VisibilityProbe(model, data, sampler)
    o, u, _ = _frame(spec)
    step = sc.cruise_speed_mps * (step_s or sc.measure_step_s)
    length = approach_length(spec, cfg)
    s = np.arange(0.0, length + 1e-9, step)
    if along_window is not None:
        s = s[(s >= along_window[0]) & (s <= along_window[1])]
    cam_fwd, _, cam_h = cfg.camera.position_m
    frac = np.empty(len(s))
    for i, si in enumerate(s):
        xy = o + (si + cam_fwd) * u
        frac[i] = probe.fraction(np.array([xy[0], xy[1], cam_h]))
    return s / sc.cruise_speed_mps, frac


def intervals_from_profile(times: np.ndarray, frac: np.ndarray, cfg: SimConfig, step_s: float | None = None
                           ) -> list[tuple[float, float]]:
    """Runs of `frac < occluded_below_fraction`, gaps shorter than merge_gap_s closed, runs shorter
    than min_interval_s dropped. Each run is (start_s, end_s) in sim seconds from the start."""
    sc = cfg.scenario
    occluded = frac < sc.occluded_below_fraction
    runs: list[list[float]] = []
    dt = step_s or sc.measure_step_s
    for t, occ in zip(times, occluded, strict=True):
        if not occ:
            continue
        if runs and t - runs[-1][1] <= dt + sc.merge_gap_s + 1e-9:
            runs[-1][1] = float(t)
        else:
            runs.append([float(t), float(t)])
    out = []
    for a, b in runs:
        b = b + dt  # a sample stands for the step that follows it
        if b - a >= sc.min_interval_s:
            out.append((round(a, 3), round(b, 3)))
    return out


def measure_occlusion(spec: WorldSpec, cfg: SimConfig) -> list[tuple[float, float]]:
    times, frac = visibility_profile(spec, cfg)
    return intervals_from_profile(times, frac, cfg)


def classify(duration_s: float, cfg: SimConfig) -> str | None:
    sc = cfg.scenario
    if sc.short_range_s[0] <= duration_s <= sc.short_range_s[1]:
        return "short"
    if sc.long_range_s[0] <= duration_s <= sc.long_range_s[1]:
        return "long"
    return None


def satisfies(scenario: str, intervals: list[tuple[float, float]], cfg: SimConfig) -> bool:
    """Does a measured set of intervals make the named scenario?"""
    kinds = [classify(b - a, cfg) for a, b in intervals]
    if scenario == "open":
        return not intervals
    if scenario in ("short", "long"):
        return kinds == [scenario]
    if None in kinds:
        return False
    return (len(kinds) >= 2 and kinds.count("short") >= cfg.scenario.mixed_short
            and kinds.count("long") >= cfg.scenario.mixed_long)


def draw_shape(rng: random.Random, want: str, spec: WorldSpec, cfg: SimConfig) -> Gate:
    """Random gate shape (everything but its position) for the wanted occlusion length. Short
    occlusions come from thin gantries or shallow arches, long ones from deep arches; the passage
    is low enough (a fraction of the target's height) that it cannot show most of the target."""
    sc = cfg.scenario
    h = spec.target_height_m
    kind = "gantry" if want == "short" and rng.random() < sc.gantry_fraction else "arch"
    ph = min(rng.uniform(*sc.passage_height_m), max(sc.passage_height_m[0], sc.passage_height_max_fraction * h))
    top = ph + 1.0  # initial top height: place_gates then searches for the one that gives the wanted occlusion
    if kind == "gantry":
        depth = rng.uniform(0.3, 0.6)
        pw = rng.uniform(*sc.gantry_width_m)
        width = pw + 1.0
    else:
        depth = rng.uniform(0.8, 3.0) if want == "short" else rng.uniform(3.0, 9.0)
        pw = rng.uniform(*sc.passage_width_m)
        width = max(2.0 * spec.target_radius_m + 6.0, pw + 8.0) * rng.uniform(1.0, 1.3)
    return Gate(kind, 0.0, round(depth, 3), round(width, 3), round(pw, 3), round(ph, 3), round(top, 3))


def _measure_with(spec: WorldSpec, cfg: SimConfig, parts: list[Primitive], from_s: float
                  ) -> list[tuple[float, float]]:
    """Occlusion intervals (coarse step) of the target plus `parts`, from `from_s` sim seconds on.
    An interval already running at from_s > 0 is reported as starting at 0: its real start is
    earlier than anything the caller allows."""
    target = [p for p in spec.primitives if p.group == GROUP_TARGET]
    probe = replace(spec, primitives=target + parts)
    v = cfg.scenario.cruise_speed_mps
    step = cfg.scenario.search_step_s
    times, frac = visibility_profile(probe, cfg, (from_s * v, math.inf), step_s=step)
    got = intervals_from_profile(times, frac, cfg, step_s=step)
    if got and from_s > 0 and got[0][0] <= times[0] + 1e-9:
        got[0] = (0.0, got[0][1])
    return got


def _top_guess(spec: WorldSpec, cfg: SimConfig, gate: Gate, goal_s: float) -> float:
    """First guess of the gate top for an occlusion of goal_s, from similar triangles.

    The target counts as occluded once the top edge hides all but `occluded_below_fraction` of
    the sampled span; that happens at D ahead of the gate with D / (D + depth + G) = r, where
    r = (top - eye) / (z_thr - eye) and G is the gate-to-target distance. It ends near the passage
    exit, so the length is about depth + D; solve for the top."""
    sc = cfg.scenario
    eye = cfg.camera.position_m[2]
    h = spec.target_height_m
    zmin = sc.sample_min_height_fraction * h
    z_thr = zmin + (1.0 - sc.occluded_below_fraction) * (h - zmin)
    g = spec.start_distance_m - gate.along_m - gate.depth_m / 2
    x = max(0.05, (goal_s * sc.cruise_speed_mps - gate.depth_m) / max(g + gate.depth_m, 1.0))
    return eye + x / (1.0 + x) * (z_thr - eye)


def place_gates(rng: random.Random, spec: WorldSpec, cfg: SimConfig, wants: list[str]) -> bool:
    """Add gates (wants: occlusion kinds from the start toward the target) to spec.

    Gates are placed from the target backwards. For each: draw a shape and a position, then search
    the gate's top height (occlusion length grows with it) by bisection from a geometric guess
    until the occlusion it makes (measured with the target and the gates already placed, as
    occlusions of two gates can combine) lasts a length in the kind's band, starts no earlier than
    its stretch allows and leaves the already placed gates' occlusions as they were.
    Returns False when some gate found no fit (the caller redraws the world).
    """
    if not wants:
        return True
    sc = cfg.scenario
    v = sc.cruise_speed_mps
    latest_end_s = approach_length(spec, cfg) / v
    placed: list[tuple[Gate, list[Primitive]]] = []   # nearest the target first
    placed_kinds: list[str] = []
    # Each gate gets its own stretch of the approach, long ones twice the room of short ones.
    first = sc.gate_min_start_gap_m
    last = spec.start_distance_m - spec.target_radius_m - sc.gate_min_target_gap_m
    weights = np.cumsum([0.0] + [2.0 if w == "long" else 1.0 for w in wants])
    edges = first + (last - first) * weights / weights[-1]
    lead_m = 4.0 * sc.long_range_s[1] * v  # occlusion may begin this far before its gate
    next_start_s = math.inf
    for idx in reversed(range(len(wants))):
        want = wants[idx]
        lo_s = sc.min_clear_start_s if idx == 0 else 0.0
        band = sc.short_range_s if want == "short" else sc.long_range_s
        found = None
        for _ in range(sc.max_shapes):
            goal = rng.uniform(*(sc.short_goal_s if want == "short" else sc.long_goal_s))
            shape = draw_shape(rng, want, spec, cfg)
            seed = rng.randrange(2**31)
            along_lo = max(edges[idx], lo_s * v) + goal * v + shape.depth_m / 2
            along_hi = min(edges[idx + 1], latest_end_s * v) - shape.depth_m / 2
            if along_hi <= along_lo:
                continue
            shape = replace(shape, along_m=round(float(rng.uniform(along_lo, along_hi)), 3))
            from_s = max(0.0, shape.along_m - lead_m) / v
            others = [q for _, ps in placed for q in ps]
            top_lo, top_hi = shape.passage_height_m + 0.3, spec.target_height_m
            top = min(max(_top_guess(spec, cfg, shape, goal), top_lo), top_hi)
            for _ in range(sc.search_refinements + 1):
                gate = replace(shape, top_m=round(float(top), 3))
                parts = gate_primitives(spec, gate, random.Random(seed))
                got = _measure_with(spec, cfg, parts + others, from_s)
                # got[0] is this gate's; the rest must still be the placed gates' (same kinds).
                rest_ok = [classify(b - a, cfg) for a, b in got[1:]] == placed_kinds[::-1]
                iv = got[0] if got and len(got) == len(placed) + 1 else None
                dur = 0.0 if iv is None else iv[1] - iv[0]
                if iv is not None and rest_ok and iv[0] >= lo_s and band[0] <= dur <= band[1]:
                    found = (gate, parts, iv)
                    break
                if len(got) > len(placed):
                    too_long = got[0][1] - got[0][0] > goal or got[0][0] < lo_s
                else:  # none of its own, or it merged into the next gate's occlusion
                    too_long = bool(got) and got[0][0] < next_start_s - 0.5
                if too_long:
                    top_hi = top
                else:
                    top_lo = top
                if top_hi - top_lo < 0.05:
                    break
                top = 0.5 * (top_lo + top_hi)
            if found is not None:
                break
        if found is None:
            return False
        gate, parts, iv = found
        placed.append((gate, parts))
        placed_kinds.append(want)
        latest_end_s = iv[0] - sc.min_clear_between_s
        next_start_s = iv[0]
    for gate, parts in reversed(placed):
        spec.gates.append(gate)
        spec.primitives.extend(parts)
    return True
