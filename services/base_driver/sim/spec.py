"""WorldSpec: a generated world as plain data (no MuJoCo objects), so it can be compared, logged,
hashed for determinism tests, and turned into MJCF by mjcf.py in any process."""

from __future__ import annotations

import hashlib
import json
from dataclasses import asdict, dataclass, field
from typing import Literal

from shared.geometry import SE2

PrimitiveType = Literal["box", "cylinder", "sphere", "capsule"]

# Geom groups: rays select the episode target by group; every other static geom is group 0.
GROUP_WORLD = 0
GROUP_TARGET = 1
GROUP_ROBOT = 2


@dataclass(frozen=True)
class Primitive:
    """One MuJoCo geom. `size` follows MuJoCo: box half-extents, cylinder/capsule (radius,
    half-length), sphere (radius,). With `fromto` set (cylinder/capsule), pos and yaw are ignored."""

    type: PrimitiveType
    size: tuple[float, ...]
    rgba: tuple[float, float, float, float]
    label: int
    pos: tuple[float, float, float] = (0.0, 0.0, 0.0)
    yaw: float = 0.0
    fromto: tuple[float, float, float, float, float, float] | None = None
    group: int = GROUP_WORLD
    role: str = ""  # what placed it: "building", "gate", "target", ... (debugging, tests)


@dataclass(frozen=True)
class Gate:
    """A scenario occluder straddling the approach: the robot drives through its passage."""

    kind: Literal["gantry", "arch"]
    along_m: float      # distance from the start to the gate's centre along the approach
    depth_m: float      # extent along the approach
    width_m: float      # total extent across the approach
    passage_width_m: float
    passage_height_m: float
    top_m: float


@dataclass
class WorldSpec:
    seed: int
    scenario: str
    target_kind: str
    target_position: tuple[float, float, float]   # footprint centre at ground (x, y) and centre height z
    target_height_m: float
    target_radius_m: float                        # half-extent of the footprint (stand-off for success)
    start_pose: SE2
    size_m: tuple[float, float]
    primitives: list[Primitive] = field(default_factory=list)
    gates: list[Gate] = field(default_factory=list)
    occlusion_intervals: list[tuple[float, float]] = field(default_factory=list)
    approach_length_m: float = 0.0
    cruise_speed_mps: float = 1.0
    landmarks: dict[str, tuple[float, float]] = field(default_factory=dict)
    attempts: int = 1

    @property
    def start_distance_m(self) -> float:
        dx = self.target_position[0] - self.start_pose.x
        dy = self.target_position[1] - self.start_pose.y
        return float((dx * dx + dy * dy) ** 0.5)

    def to_dict(self) -> dict:
        d = asdict(self)
        d["start_pose"] = {"x": self.start_pose.x, "y": self.start_pose.y, "yaw": self.start_pose.yaw}
        return d

    def digest(self) -> str:
        """Stable hash of everything generated: equal digests <=> identical worlds."""
        blob = json.dumps(self.to_dict(), sort_keys=True, default=repr).encode()
        return hashlib.sha256(blob).hexdigest()
