"""Pixel twins: is the tile a false detection fires on the same picture as one of the target's own?

A per-tile encoder can only be blamed for a false detection if the tile it fired on differs from
every tile of the real target. The range bench's target-coloured distractors are built from the
targets' own flat colours (services/base_driver/sim/targets.py), so some of their tiles may be the
target's tiles again, up to shading. This measures that, in the encoder's own input space (tiles
cut and resized as the encoder sees them):

- twin distance of a query tile = the RMS pixel difference (0-255 scale, per channel) to its
  nearest reference tile, a reference being a tile that the target fills, from the target's own
  views;
- a twin = a query within TWIN_RMS of a reference: the same picture up to a shading step, far
  inside the colour jitter the encoders are trained to ignore (a per-channel gain of std 0.1). Any
  encoder that scores the reference as the target must score its twin alike, whatever its weights;
- for scale, each reference's distance to the nearest reference of ANOTHER view: how far apart two
  views of the real target already are (the report gives its percentiles).

Pure numpy; `ezreal bench twins` (ezreal/bench/twins.py) renders the views and reads the encoder.
"""

from __future__ import annotations

import numpy as np

CHUNK = 512     # query rows per distance block: bounds the (chunk x refs) matrix, not the result
TWIN_RMS = 2.0  # 0-255 scale: under 1 % of the range, the step between two shades of one flat colour


def filled_tiles(labels: np.ndarray, boxes: np.ndarray, label: int, min_fraction: float) -> np.ndarray:
    """(N,) bool: the tiles whose pixels are at least `min_fraction` of class `label`.

    labels: (H, W) int segmentation; boxes: (N, 4) x0, y0, x1, y1 with x1, y1 exclusive.
    """
    if not 0.0 < min_fraction <= 1.0:
        raise ValueError(f"min_fraction {min_fraction} must be in (0, 1]")
    out = np.zeros(len(boxes), bool)
    for i, (x0, y0, x1, y1) in enumerate(np.asarray(boxes, np.int64).tolist()):
        cut = labels[y0:y1, x0:x1]
        out[i] = cut.size > 0 and float((cut == label).mean()) >= min_fraction
    return out


def nearest_rms(queries: np.ndarray, refs: np.ndarray, query_groups: np.ndarray | None = None,
                ref_groups: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(distance, index) of each query's nearest reference; refs of the query's own group skipped.

    queries (n, ...), refs (m, ...): uint8 or float tiles of one shape; the distance is the RMS over
    every pixel and channel. Groups (one id per row, e.g. the view a tile was cut from) exclude a
    query's own view, so a reference is never its own neighbour. A query with no eligible
    reference gets distance inf and index -1.
    """
    q, r = np.asarray(queries, np.float32), np.asarray(refs, np.float32)
    # explicit widths: reshape(0, -1) of an empty array has no size to infer (a kind with no filled tile)
    q = q.reshape(len(q), int(np.prod(q.shape[1:])))
    r = r.reshape(len(r), int(np.prod(r.shape[1:])))
    if len(q) and len(r) and q.shape[1] != r.shape[1]:
        raise ValueError(f"queries have {q.shape[1]} values per tile, references {r.shape[1]}")
    if (query_groups is None) != (ref_groups is None):
        raise ValueError("give both query_groups and ref_groups, or neither")
    dist = np.full(len(q), np.inf)
    idx = np.full(len(q), -1, np.int64)
    if not len(q) or not len(r):
        return dist, idx
    rr = (r * r).sum(1)
    for s in range(0, len(q), CHUNK):
        qb = q[s:s + CHUNK]
        d2 = (qb * qb).sum(1)[:, None] + rr[None, :] - 2.0 * (qb @ r.T)
        if query_groups is not None:
            d2[np.asarray(query_groups)[s:s + CHUNK, None] == np.asarray(ref_groups)[None, :]] = np.inf
        j = d2.argmin(1)
        best = d2[np.arange(len(qb)), j]
        ok = np.isfinite(best)
        dist[s:s + CHUNK] = np.where(ok, np.sqrt(np.maximum(best, 0.0) / q.shape[1]), np.inf)
        idx[s:s + CHUNK] = np.where(ok, j, -1)
    return dist, idx


def twins_alone_state(fine_scores: np.ndarray, levels: tuple[tuple[int, int], ...], options) -> str:
    """The §4 state of a view in which only its twin tiles carry evidence: the finest level's scores
    as given (0 off the twins), every coarser raw score 0, then the shipped fusion and visibility
    rule (options: services.perception.pipeline.Options). What an encoder that scores each twin as
    it scores the target tile it copies, and everything else 0, would still report: "visible" or
    "partial" means no weights that keep the target's own tile can clear the view."""
    from services.perception import fusion
    from services.perception.pipeline import visibility_state

    raw = [np.asarray(fine_scores, np.float64).reshape(levels[0])] + [np.zeros(lv) for lv in levels[1:]]
    fused = fusion.fuse_pyramid(raw, options.bases, options.top_k, options.amplification, options.hierarchical)
    return visibility_state(raw, fused, options, options.thresholds)[0]
