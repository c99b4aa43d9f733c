"""Simulated Scout-Mini in procedural MuJoCo outdoor worlds.

    spec = generate_world(seed, scenario="open"|"short"|"long"|"mixed", target_kind=None, cfg=None)
    spec = snapshot_world(seed, target_kind, distance_m, bearing_deg=0.0, cfg=None)
    sim = Simulator(spec, cfg)     # render() from one thread only (GL context)
    sim.step(linear, angular, dt); frame = sim.render(segmentation=True); truth = sim.truth(frame.labels)

The pure core (worlds, scenarios, simulator) never touches Zenoh; node.py binds it to the bus.
"""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")  # before anything imports mujoco

from services.base_driver.sim.config import SimConfig, load_sim_config
from services.base_driver.sim.scenarios import SCENARIOS
from services.base_driver.sim.simulator import Frame, Simulator, Truth
from services.base_driver.sim.spec import Gate, Primitive, WorldSpec
from services.base_driver.sim.targets import CLASS_NAMES, LABEL, TARGET_KINDS, TargetKind
from services.base_driver.sim.worlds import generate_world, snapshot_world

__all__ = [
    "CLASS_NAMES", "LABEL", "SCENARIOS", "TARGET_KINDS", "Frame", "Gate", "Primitive", "SimConfig", "Simulator",
    "TargetKind", "Truth", "WorldSpec", "generate_world", "load_sim_config", "snapshot_world",
]
