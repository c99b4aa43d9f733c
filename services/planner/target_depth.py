"""The target's depth from its own pixels: the planner's depth frame read inside perception's target tiles.

Why the planner reads it and not perception: perception may run on a remote host that gets no depth
(a float32 frame is bigger than the RGB), and its `depth_at_anchor` is the median of the best fine
tile, which for a far target seen through a gap (an arch's passage, a gateway) is mostly the
passage's wall or ground: a library 44 m away read 1.8 m and ended an episode with a false ARRIVED.

The rule, in three steps (every number is a `planner.target_depth` parameter):

1. tiles: the observation's `target_boxes` (finest tiles under the anchor), best score first, at most
   `top_boxes` of them and only those scoring >= `min_score_fraction` x the best one; each box is
   scaled from the observation's `image_size` to the depth frame's size.
2. per tile: the valid returns (finite, > 0; inf is no return, i.e. sky). Fewer than
   `min_valid_pixels` or than `min_valid_fraction` of the tile -> no reading from that tile.
   The bimodality test: sort the returns and split them at the largest ratio between neighbours
   (the largest relative gap), among the splits that leave at least `min_mode_fraction` of the
   returns on each side. When the far side's median is >= `far_near_ratio` x the near side's, the
   tile holds two things at different ranges and the reading is the FAR mode's median (the target
   seen through the gap; what is in front of it is what the gap is cut in). Otherwise the median
   of all returns. Returns beyond `max_depth_m` stay in the test: they are evidence of the far mode,
   and dropping them would leave the wall as the only mode.
3. combine: the score-weighted median of the tiles' readings, ties going to the farther one (a
   false far reading costs metres of driving, a false near one the episode). Beyond `max_depth_m`
   -> None, like no reading at all.

Pure numpy: no messages, no bus; the node passes arrays.
"""

from __future__ import annotations

import math

import numpy as np

from services.planner.config import TargetDepthParams


def select_tiles(scores: np.ndarray, p: TargetDepthParams) -> np.ndarray:
    """Indices of the tiles to read, best first: the top `top_boxes` scoring at least
    min_score_fraction of the best (the best one always, even with a score <= 0)."""
    s = np.asarray(scores, dtype=np.float64).ravel()
    if s.size == 0:
        return np.zeros(0, dtype=np.int64)
    order = np.argsort(-s, kind="stable")[: p.top_boxes]
    best = s[order[0]]
    if best <= 0:
        return order[:1]
    return order[s[order] >= p.min_score_fraction * best]


def scale_box(box: np.ndarray, image_size: tuple[int, int], shape: tuple[int, int]) -> tuple[int, int, int, int]:
    """(x0, y0, x1, y1) of an image of image_size (width, height) -> the same region of an array of
    `shape` (rows, cols), widened to whole pixels and clipped to the array."""
    w, h = image_size
    rows, cols = shape
    sx, sy = cols / w, rows / h
    eps = 1e-9  # 280 x 0.1 is 28.000000000000004: not a pixel more
    x0 = max(math.floor(float(box[0]) * sx + eps), 0)
    y0 = max(math.floor(float(box[1]) * sy + eps), 0)
    x1 = min(math.ceil(float(box[2]) * sx - eps), cols)
    y1 = min(math.ceil(float(box[3]) * sy - eps), rows)
    return x0, y0, x1, y1


def far_mode_split(values: np.ndarray, min_mode_fraction: float) -> int | None:
    """Index i splitting sorted `values` into near = values[:i], far = values[i:] at the largest
    relative gap, each side holding at least min_mode_fraction of them; None if no such split."""
    n = values.size
    k = max(math.ceil(min_mode_fraction * n), 1)
    if n - k < k:
        return None
    ratios = values[k:n - k + 1] / values[k - 1:n - k]  # split i = k..n-k: values[i] / values[i-1]
    return k + int(np.argmax(ratios))


def tile_depth(pixels: np.ndarray, p: TargetDepthParams) -> float | None:
    """One tile's reading (may exceed max_depth_m; the caller cuts), or None with too few returns."""
    d = np.asarray(pixels, dtype=np.float64).ravel()
    v = d[np.isfinite(d) & (d > 0)]
    if v.size == 0 or v.size < p.min_valid_pixels or v.size < p.min_valid_fraction * d.size:
        return None
    v = np.sort(v)
    i = far_mode_split(v, p.min_mode_fraction)
    if i is not None:
        near, far = float(np.median(v[:i])), float(np.median(v[i:]))
        if far >= p.far_near_ratio * near:
            return far
    return float(np.median(v))


def weighted_median(values: list[float], weights: list[float]) -> float:
    """The first value (ascending) whose cumulative weight exceeds half the total: ties go to the
    farther value. Non-positive weights all -> equal weights."""
    w = np.maximum(np.asarray(weights, dtype=np.float64), 0.0)
    if not w.sum() > 0:
        w = np.ones_like(w)
    order = np.argsort(np.asarray(values, dtype=np.float64), kind="stable")
    cum = np.cumsum(w[order])
    i = int(np.searchsorted(cum, 0.5 * cum[-1], side="right"))
    return float(np.asarray(values, dtype=np.float64)[order[min(i, len(order) - 1)]])


def target_depth(depth: np.ndarray, boxes: np.ndarray, scores: np.ndarray, image_size: tuple[int, int],
                 p: TargetDepthParams) -> float | None:
    """The target's depth (m) in `depth` (H, W) from its tiles, or None (no valid reading, or beyond
    max_depth_m)."""
    boxes = np.asarray(boxes).reshape(-1, 4)
    readings: list[float] = []
    weights: list[float] = []
    for i in select_tiles(scores, p):
        x0, y0, x1, y1 = scale_box(boxes[i], image_size, depth.shape[:2])
        if x1 <= x0 or y1 <= y0:
            continue
        r = tile_depth(depth[y0:y1, x0:x1], p)
        if r is not None:
            readings.append(r)
            weights.append(float(scores[i]))
    if not readings:
        return None
    value = weighted_median(readings, weights)
    return value if value <= p.max_depth_m else None
