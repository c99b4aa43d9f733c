"""Pure geometry of the dense path: which ViT patches a frame becomes, and how much of each patch
falls in each pyramid tile.

The dense encoder (dense.py) runs the image tower once over the whole frame resized to a patch grid
of (near) its native size; every tile of every level is then the area-weighted mean of the patch
embeddings it overlaps. Tile boxes (pyramid.py) do not line up with the patch grid (a 640 px frame
has 12 fine columns of 53.3 px over 20 patches of 32 px), so a patch that a tile edge cuts counts
with the share of its area inside the tile; a tile that covers whole patches is exactly their mean.
No torch here: the weights are numpy, built once per frame size and box set.
"""

from __future__ import annotations

import numpy as np


def patch_grid(height: int, width: int, patch: int, scale: float = 1.0) -> tuple[int, int]:
    """(rows, cols) of patches for a frame: the frame's size x scale in patches, rounded, >= 1 each.
    scale 1 keeps the native resolution (640x480 at patch 32 -> 15x20); scale 2 halves the patch
    footprint on the frame (finer tokens for small tiles, 4x the tokens)."""
    if patch < 1 or scale <= 0:
        raise ValueError(f"patch {patch} and scale {scale} must be positive")
    return max(1, round(height * scale / patch)), max(1, round(width * scale / patch))


def _overlap_1d(lo: np.ndarray, hi: np.ndarray, n_cells: int, extent: int) -> np.ndarray:
    """(N, n_cells): length of [lo, hi) inside each of n_cells equal cells spanning [0, extent)."""
    edges = np.arange(n_cells + 1, dtype=np.float64) * (extent / n_cells)
    a = np.maximum(lo[:, None], edges[None, :-1])
    b = np.minimum(hi[:, None], edges[None, 1:])
    return np.clip(b - a, 0.0, None)


def pool_weights(boxes: np.ndarray, height: int, width: int, grid: tuple[int, int]) -> np.ndarray:
    """(N, rows*cols) float32 weights, each row summing to 1: tile i's embedding is
    weights[i] @ patch_embeddings (patches row-major, as the ViT flattens them). Patch (r, c) covers
    frame pixels [c*W/cols, (c+1)*W/cols) x [r*H/rows, (r+1)*H/rows); a weight is the area of the
    tile inside the patch over the tile's area."""
    rows, cols = grid
    b = np.asarray(boxes, dtype=np.float64).reshape(-1, 4)
    wx = _overlap_1d(b[:, 0], b[:, 2], cols, width)
    wy = _overlap_1d(b[:, 1], b[:, 3], rows, height)
    w = (wy[:, :, None] * wx[:, None, :]).reshape(len(b), rows * cols)
    total = w.sum(axis=1, keepdims=True)
    if np.any(total <= 0):
        bad = int(np.argmax(total[:, 0] <= 0))
        raise ValueError(f"tile {b[bad].tolist()} covers no patch of a {width}x{height} frame")
    return (w / total).astype(np.float32)
