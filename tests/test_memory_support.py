"""Builders shared by the memory tests: TargetObservation messages and the scripted sequence.

(Named test_memory_* so it stays within the memory tests' files; it holds no tests itself.)
"""

from __future__ import annotations

import math

import numpy as np

from shared.codec import encode
from shared.geometry import quat_from_yaw, wrap_angle
from shared.messages import Heading, LevelStats, Pose, ReidRequest, TargetObservation

DESC_DIM = 32


def unit_desc(seed: int, dim: int = DESC_DIM) -> np.ndarray:
    v = np.random.default_rng(seed).normal(size=dim).astype(np.float32)
    return v / np.linalg.norm(v)


def obs(
    seq: int,
    stamp: float,
    bearing: float,
    *,
    visibility: str = "visible",
    position: tuple[float, float, float] = (0.0, 0.0, 0.0),
    yaw: float = 0.0,
    r: float = 1.5,
    sigma: float = 0.05,
    score: float = 0.3,
    descriptor: np.ndarray | None = None,
    prompt: str = "a red water tower",
    encoder: str = "test-encoder",
    elevation: float = 0.0,
) -> TargetObservation:
    """A valid perception/target message with every required field filled in."""
    d = (math.cos(elevation) * math.cos(bearing), math.cos(elevation) * math.sin(bearing), math.sin(elevation))
    return TargetObservation(
        seq=seq,
        stamp=stamp,
        frame_id="map",
        prompt=prompt,
        visibility=visibility,
        direction_world=d,
        bearing_world=float(wrap_angle(bearing)),
        bearing_camera=float(wrap_angle(bearing - yaw)),
        anchor=(0, 1),
        anchor_pixel=(320.0, 240.0),
        anchor_score=score,
        level_stats=[
            LevelStats(level=0, mu=0.2, sigma=sigma / 2, r=1.1, max=0.22, passed=False),
            LevelStats(level=2, mu=0.2, sigma=sigma, r=r, max=0.2 * r, passed=visibility == "visible"),
        ],
        descriptor=unit_desc(1) if descriptor is None else descriptor,
        encoder=encoder,
        robot_pose=Pose(position=position, orientation=tuple(float(c) for c in quat_from_yaw(yaw))),
    )


# --- the scripted "visible, then occluded for 8 s" sequence ------------------------------------

RATE_HZ = 10.0
VISIBLE_S = 4.0
OCCLUDED_S = 8.0
TARGET_XY = (-300.0, 5.0)  # bearings from the robot's path straddle +-180 deg


def scripted_sequence(seed: int = 7) -> list[TargetObservation]:
    """The robot drives +y at 1 m/s toward the side of a far target at ~180 deg, sees it for
    VISIBLE_S (bearing noise +-3 deg, varying saliency), then loses it for OCCLUDED_S."""
    rng = np.random.default_rng(seed)
    out = []
    n_vis = int(VISIBLE_S * RATE_HZ)
    n_occ = int(OCCLUDED_S * RATE_HZ)
    for k in range(n_vis + n_occ):
        t = 100.0 + k / RATE_HZ
        pos = (0.0, 1.0 * (t - 100.0), 0.0)
        true_bearing = math.atan2(TARGET_XY[1] - pos[1], TARGET_XY[0] - pos[0])
        visible = k < n_vis
        noise = math.radians(rng.uniform(-3.0, 3.0)) if visible else math.radians(rng.uniform(-40, 40))
        out.append(obs(
            k, t, true_bearing + noise,
            visibility="visible" if visible else "occluded",
            position=pos, yaw=math.pi / 2,
            r=float(rng.uniform(1.2, 2.0)) if visible else 1.02,
            sigma=float(rng.uniform(0.03, 0.08)) if visible else 0.005,
            descriptor=(unit_desc(1) + 0.05 * unit_desc(100 + k)).astype(np.float32),
        ))
    return out


def visible_weighted_mean(seq: list[TargetObservation], now: float, half_life_s: float) -> float:
    """Independent reference: the saliency (r * sigma) and age (half-life) weighted mean bearing of
    ALL visible frames, by plain angle arithmetic around a reference angle (no unit vectors)."""
    vis = [o for o in seq if o.visibility == "visible"]
    ref = vis[-1].bearing_world
    num = den = 0.0
    for o in vis:
        st = max(o.level_stats, key=lambda s: s.level)
        w = st.r * st.sigma * 2.0 ** (-(now - o.stamp) / half_life_s)
        num += w * float(wrap_angle(o.bearing_world - ref))
        den += w
    return float(wrap_angle(ref + num / den))


def same_heading(a: Heading, b: Heading) -> bool:
    """Equal on the wire (Heading carries an ndarray, which pydantic's == cannot compare)."""
    return encode(a) == encode(b)


# --- the track stories (test_memory_tracks, test_memory_partial_seed) ----------------------------

TARGET = np.array([20.0, 15.0])
D_TRUE = unit_desc(1)


def _orthogonal(d: np.ndarray, seed: int) -> np.ndarray:
    v = unit_desc(seed).astype(np.float64)
    v -= (v @ d) * d
    return (v / np.linalg.norm(v)).astype(np.float32)


D_FAKE = _orthogonal(D_TRUE.astype(np.float64), 2)


def seen(seq: int, t: float, x: float, *, desc: np.ndarray = D_TRUE, target=TARGET, visibility="visible",
         noise: float = 0.0):
    """The robot at (x, 0) looking at `target` (bearing from its position), 10 Hz stamps."""
    b = math.atan2(target[1], target[0] - x) + noise
    d = (desc + 0.02 * unit_desc(1000 + seq)).astype(np.float32)  # the same object, slightly different view
    return obs(seq, t, b, visibility=visibility, position=(x, 0.0, 0.0), descriptor=d)


def hidden(seq: int, t: float, x: float):
    return obs(seq, t, 0.0, visibility="occluded", position=(x, 0.0, 0.0))


def reid_req(desc: np.ndarray, before: float | None, settle: bool = False, score: float = 0.3) -> ReidRequest:
    return ReidRequest(embeddings=desc[None], prompt_scores=[score], reference_before=before, settle=settle)
