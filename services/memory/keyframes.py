"""Keyframes (method §5): what a clear sighting of the target leaves behind, and the window of them.

A keyframe is taken from a perception/target observation that is `visible` and whose anchor score
passes `min_anchor_score`. It keeps the anchor tile's descriptor (for re-identification, §7), the
anchor score s_t and the mu_t, sigma_t, r of the anchor's level (the saliency that weights it in the
fusion, §6), the world-frame unit direction toward the target, the robot's 6-DoF pose (the fallback's
return point, §8), the message stamp and the camera frame seq it came from.

Gating rule against flooding (a robot that stares at the target at 10 Hz would otherwise fill the
window with N copies of one view and forget everything older than N/10 s). With dt, dd and da the
time, robot-position distance and direction angle between the candidate and the NEWEST keyframe:

    admit  iff  window empty
           or  ( dt >= min_interval_s
                 and ( dd >= min_distance_m  or  da >= min_angle_deg  or  dt >= refresh_interval_s ) )

So keyframes are at least `min_interval_s` apart, and a robot that neither moves nor sees the target
move still refreshes one every `refresh_interval_s` (the freshest sighting is what decays least).
The newest keyframe is the newest of any kind, committed or provisional (tracks.py): a track awaiting
re-ID fills memory at the same rate as a trusted one, so committing it changes nothing about the rate.

Partial seed (KeyframeParams.partial_seed, on by default): while memory holds nothing at all (no
keyframe of either kind, no track), a "partial" observation passing min_anchor_score is a candidate
too, and MemoryCore admits it as the first committed keyframe. Why: a target seen early only
"partially" (the coarse level failing, e.g. a thin statue 40-66 m away) otherwise leaves memory
empty, and the first later sighting, true or false, is then trusted without a reference
(docs/results.md, long-11). A seed is weak evidence, so it only seeds: once memory holds anything,
"partial" makes no keyframe, and every later visible track is verified against the seed.

Everything here is pure: numpy and dataclasses, no Zenoh, no files.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Iterator
from dataclasses import dataclass, field

import numpy as np

from services.memory.config import KeyframeParams
from shared.messages import LevelStats, Pose, TargetObservation


@dataclass(frozen=True, eq=False)
class Keyframe:
    seq: int
    stamp: float
    direction: np.ndarray  # (3,) float64 world-frame unit vector toward the target
    position: np.ndarray  # (3,) robot position in the world frame
    orientation: np.ndarray  # (4,) robot quaternion (x, y, z, w)
    descriptor: np.ndarray  # (D,) float32 anchor-tile embedding (D may be 0: no descriptor)
    score: float  # s_t: the anchor tile's (fused) prompt score
    mu: float  # mu_t of the anchor's level
    sigma: float  # sigma_t of the anchor's level
    r: float  # sparsity ratio max/mu of the anchor's level
    level: int
    anchor: tuple[int, int] = (0, 0)
    prompt: str = ""
    encoder: str = ""
    frame_id: str = ""
    _unit_descriptor: np.ndarray | None = field(default=None, repr=False, compare=False)

    def __post_init__(self) -> None:
        d = np.asarray(self.direction, dtype=float).reshape(3)
        n = np.linalg.norm(d)
        if not np.isfinite(n) or n < 1e-9:
            raise ValueError("keyframe direction has no length")
        # normalise only when needed, so a keyframe rebuilt from its file keeps its bits exactly
        object.__setattr__(self, "direction", d if abs(n - 1.0) < 1e-12 else d / n)
        object.__setattr__(self, "position", np.asarray(self.position, dtype=float).reshape(3))
        object.__setattr__(self, "orientation", np.asarray(self.orientation, dtype=float).reshape(4))
        desc = np.asarray(self.descriptor, dtype=np.float32).reshape(-1)
        object.__setattr__(self, "descriptor", desc)
        dn = float(np.linalg.norm(desc)) if desc.size else 0.0
        object.__setattr__(self, "_unit_descriptor", desc / dn if dn > 1e-12 else None)

    @property
    def bearing(self) -> float:
        return math.atan2(float(self.direction[1]), float(self.direction[0]))

    @property
    def unit_descriptor(self) -> np.ndarray | None:
        """The L2-normalised descriptor, or None when there is none (empty or all-zero)."""
        return self._unit_descriptor

    @property
    def pose(self) -> Pose:
        return Pose(position=tuple(float(c) for c in self.position),
                    orientation=tuple(float(c) for c in self.orientation))


def anchor_level_stats(obs: TargetObservation, level: int | None) -> LevelStats | None:
    """The stats of the anchor's level: `level` if given, else the coarsest (highest index) one."""
    if not obs.level_stats:
        return None
    if level is None:
        return max(obs.level_stats, key=lambda s: s.level)
    for s in obs.level_stats:
        if s.level == level:
            return s
    return None


def keyframe_from_observation(obs: TargetObservation, params: KeyframeParams,
                              seeding: bool = False) -> tuple[Keyframe | None, str]:
    """A keyframe candidate from one observation, or (None, why not). Gating is separate.

    `seeding`: memory holds nothing, so a "partial" observation may seed it (params.partial_seed)."""
    partial_seed = seeding and params.partial_seed and obs.visibility == "partial"
    if obs.visibility != "visible" and not partial_seed:
        return None, f"visibility is {obs.visibility}"
    if obs.anchor_score < params.min_anchor_score:
        return None, f"anchor score {obs.anchor_score:.4g} < min_anchor_score {params.min_anchor_score:.4g}"
    stats = anchor_level_stats(obs, params.anchor_level)
    if stats is None:
        return None, "no level stats for the anchor level"
    kf = Keyframe(
        seq=obs.seq,
        stamp=obs.stamp,
        direction=np.asarray(obs.direction_world, dtype=float),
        position=np.asarray(obs.robot_pose.position, dtype=float),
        orientation=np.asarray(obs.robot_pose.orientation, dtype=float),
        descriptor=np.asarray(obs.descriptor, dtype=np.float32),
        score=float(obs.anchor_score),
        mu=float(stats.mu),
        sigma=float(stats.sigma),
        r=float(stats.r),
        level=int(stats.level),
        anchor=(int(obs.anchor[0]), int(obs.anchor[1])),
        prompt=obs.prompt,
        encoder=obs.encoder,
        frame_id=obs.frame_id,
    )
    return kf, "candidate"


def direction_angle(a: np.ndarray, b: np.ndarray) -> float:
    """Angle (rad) between two unit vectors, robust at 0 and pi."""
    return math.atan2(float(np.linalg.norm(np.cross(a, b))), float(np.dot(a, b)))


def gate(candidate: Keyframe, newest: Keyframe | None, params: KeyframeParams) -> tuple[bool, str]:
    """The anti-flooding rule of the module docstring: (admit?, reason)."""
    if newest is None:
        return True, "first keyframe"
    dt = candidate.stamp - newest.stamp
    if dt < params.min_interval_s:
        return False, f"dt {dt:.3f} s < min_interval_s {params.min_interval_s}"
    dd = float(np.linalg.norm(candidate.position - newest.position))
    if dd >= params.min_distance_m:
        return True, f"moved {dd:.2f} m"
    da = direction_angle(candidate.direction, newest.direction)
    if da >= params.min_angle_rad:
        return True, f"direction changed {math.degrees(da):.1f} deg"
    if dt >= params.refresh_interval_s:
        return True, f"refresh after {dt:.2f} s"
    return False, f"near-identical to keyframe {newest.seq} (dt {dt:.2f} s, {dd:.2f} m, {math.degrees(da):.1f} deg)"


class KeyframeWindow:
    """The sliding window of the last N keyframes, oldest first."""

    def __init__(self, size: int, keyframes: list[Keyframe] | None = None) -> None:
        self._kfs: deque[Keyframe] = deque(maxlen=size)
        for kf in keyframes or []:
            self._kfs.append(kf)

    @property
    def size(self) -> int:
        return self._kfs.maxlen or 0

    def __len__(self) -> int:
        return len(self._kfs)

    def __iter__(self) -> Iterator[Keyframe]:
        return iter(self._kfs)

    def __getitem__(self, i: int) -> Keyframe:
        return self._kfs[i]

    @property
    def newest(self) -> Keyframe | None:
        return self._kfs[-1] if self._kfs else None

    def add(self, kf: Keyframe) -> None:
        self._kfs.append(kf)

    def clear(self) -> None:
        self._kfs.clear()

    def replace(self, keyframes: list[Keyframe]) -> None:
        """The window becomes these keyframes (oldest first); only the newest `size` are kept."""
        self._kfs.clear()
        self._kfs.extend(keyframes)

    def keyframes(self) -> list[Keyframe]:
        return list(self._kfs)

    def directions(self) -> np.ndarray:
        return np.array([k.direction for k in self._kfs], dtype=float).reshape(-1, 3)

    def stamps(self) -> np.ndarray:
        return np.array([k.stamp for k in self._kfs], dtype=float)

    def ratios(self) -> np.ndarray:
        return np.array([k.r for k in self._kfs], dtype=float)

    def sigmas(self) -> np.ndarray:
        return np.array([k.sigma for k in self._kfs], dtype=float)

    def positions(self) -> np.ndarray:
        return np.array([k.position for k in self._kfs], dtype=float).reshape(-1, 3)
