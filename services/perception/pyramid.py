"""The tile pyramid (method §1): aligned tilings of ONE image at one resolution.

Levels are given finest first, e.g. ((8, 12), (4, 6), (2, 3)). The method needs them dyadic: every
tile of level l+1 is exactly a 2x2 block of level-l tiles, so the fusion of §2 can treat "the
children of a parent" as a fixed 2x2 set. That is validated when a spec is built, with an error
that names the offending level.

Tile edges, for image sizes not divisible by the grid: the edge between tile columns i-1 and i of a
level with `cols` columns is at x = floor(i * W / cols) (same for rows with H). Because a parent
level has cols/2 columns, its edge i sits at floor(i * W / (cols/2)) = floor(2i * W / cols), which
is exactly the child level's edge 2i: the same rational number floored, so coarse edges are always
a subset of fine edges and a parent tile is exactly the union of its 2x2 children, pixel for pixel.
Tiles of one level differ in size by at most one pixel, and no pixel is dropped or duplicated.
Nothing is rescaled here: a tile is a rectangle of the input image; the encoders resize each tile
to their own input size.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


class PyramidError(ValueError):
    """A pyramid that breaks the method's alignment rule, or an image too small for it."""


def tile_edges(length: int, parts: int) -> np.ndarray:
    """The parts+1 edges floor(i * length / parts): integer arithmetic, so levels agree exactly."""
    i = np.arange(parts + 1, dtype=np.int64)
    return (i * int(length)) // int(parts)


@dataclass(frozen=True)
class PyramidSpec:
    """The levels of a pyramid, finest first; construction validates the dyadic alignment."""

    levels: tuple[tuple[int, int], ...] = ((8, 12), (4, 6), (2, 3))

    def __post_init__(self) -> None:
        levels = tuple((int(r), int(c)) for r, c in self.levels)
        object.__setattr__(self, "levels", levels)
        if not levels:
            raise PyramidError("a pyramid needs at least one level")
        for i, (r, c) in enumerate(levels):
            if r < 1 or c < 1:
                raise PyramidError(f"level {i} is {r}x{c}: rows and cols must be >= 1")
        for i in range(1, len(levels)):
            (rf, cf), (rc, cc) = levels[i - 1], levels[i]
            if rf != 2 * rc or cf != 2 * cc:
                raise PyramidError(
                    f"levels are not dyadic: level {i} is {rc}x{cc}, so level {i - 1} must be "
                    f"{2 * rc}x{2 * cc} (each tile a 2x2 block of the finer level), got {rf}x{cf}; "
                    "list levels finest first, e.g. [[8,12],[4,6],[2,3]]"
                )

    @property
    def n_levels(self) -> int:
        return len(self.levels)

    @property
    def n_tiles(self) -> int:
        return sum(r * c for r, c in self.levels)

    def boxes(self, height: int, width: int, min_tile_px: int = 1) -> list[np.ndarray]:
        """Per level, an int array (rows, cols, 4) of tile boxes (x0, y0, x1, y1), x1/y1 exclusive."""
        rf, cf = self.levels[0]
        if width // cf < min_tile_px or height // rf < min_tile_px:
            raise PyramidError(
                f"image {width}x{height} is too small for a {rf}x{cf} finest level "
                f"(tiles must be at least {min_tile_px} px on a side)"
            )
        out = []
        for r, c in self.levels:
            xs, ys = tile_edges(width, c), tile_edges(height, r)
            b = np.empty((r, c, 4), np.int64)
            b[..., 0] = xs[None, :-1]
            b[..., 2] = xs[None, 1:]
            b[..., 1] = ys[:-1, None]
            b[..., 3] = ys[1:, None]
            out.append(b)
        return out

    def flat_boxes(self, height: int, width: int, min_tile_px: int = 1) -> tuple[np.ndarray, list[slice]]:
        """All tiles of all levels as one (N, 4) batch (finest first, row-major) and each level's slice.

        One batch is what lets an encoder run every tile of every level in a single forward.
        """
        per_level = self.boxes(height, width, min_tile_px)
        slices, start = [], 0
        for b in per_level:
            n = b.shape[0] * b.shape[1]
            slices.append(slice(start, start + n))
            start += n
        return np.concatenate([b.reshape(-1, 4) for b in per_level]), slices

    def coarsest_only(self) -> PyramidSpec:
        """The no-pyramid ablation: only the coarsest level is encoded and scored."""
        return PyramidSpec((self.levels[-1],))


def children_block(level: int, row: int, col: int, target_level: int = 0) -> tuple[slice, slice]:
    """Rows/cols of `target_level` tiles under tile (row, col) of `level` (finest = 0)."""
    f = 2 ** (level - target_level)
    return slice(row * f, (row + 1) * f), slice(col * f, (col + 1) * f)
