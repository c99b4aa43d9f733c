"""Raw depth units -> metres as the simulator publishes them: float32, inf where nothing returned.

A RealSense (and most depth cameras) writes 0 for "no measurement" and counts in depth units
(0.001 m by default on a D4xx, the device's own `depth_units` option). Perception and the planner
read inf as "nothing within range" (the simulator's sky), so zeros, and readings beyond the usable
range `max_m` (stereo error grows with the square of the distance), become inf rather than a number
a grid would trust.

Pure: numpy in, numpy out. The product is computed in float32 (z16 * float32(scale)), so a test
can predict every published value bit for bit.
"""

from __future__ import annotations

import numpy as np


def to_metres(raw: np.ndarray, scale: float, max_m: float | None = None) -> np.ndarray:
    """(H, W) uint16 depth units -> (H, W) float32 metres; 0 (no return) and > max_m -> inf."""
    if raw.ndim != 2:
        raise ValueError(f"depth must be (H, W), got shape {raw.shape}")
    if not scale > 0:
        raise ValueError(f"depth scale must be positive, got {scale}")
    d = raw.astype(np.float32) * np.float32(scale)
    d[raw == 0] = np.inf
    if max_m is not None:
        d[d > np.float32(max_m)] = np.inf
    return d
