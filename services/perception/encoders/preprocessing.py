"""Batched tile preprocessing: cut every tile from ONE image, resize, normalise, in one pass.

The measured recipe (research/clip_cost.md): cut + cv2.resize each tile straight into a
preallocated uint8 NHWC buffer (INTER_AREA where a tile shrinks, INTER_LINEAR where it grows),
then one torch op chain on the whole batch: permute to NCHW, cast to float32, and apply the
normalisation (x / 255 - mean) / std folded into a single per-channel scale and shift
(x * scale + shift, scale = 1 / (255 std), shift = -mean / std). About 53 ms for 126 tiles at
224 px on this CPU against ~16 s for the ViT-B/32 forward; the per-tile PIL path is the slow
reference the benchmark compares against.

Two resize modes (`TileBatcher(resize=...)`, stored in a compact checkpoint as arch.resize, since
the pixels a model was trained on are the pixels it must be fed):
- "area": each tile resized from the full frame, INTER_AREA where it shrinks. At 48 px OpenCV takes
  its slow non-integer area path for every tile (53x60 -> 48 and 213x240 -> 48): ~9 ms of the
  ~50 ms 126-tile frame.
- "octave": the frame is halved by box filtering (INTER_AREA at exactly 1/2, OpenCV's fast path)
  as often as the largest tile needs; each tile is cut from the smallest octave in which it still
  covers the output size and resized bilinearly, so the last step shrinks by less than 2x and the
  box filters before it did the anti-aliasing. ~4x less preprocessing (`ezreal bench perception`:
  area vs octave on the same tiles). A tile's corners are rounded to the octave's pixel grid
  (at most half an octave pixel off).
"""

from __future__ import annotations

from collections.abc import Sequence

import cv2
import numpy as np
import torch

RESIZES = ("area", "octave")

# Extra input planes a compact checkpoint may ask for (arch.coords): "none", or "row", one plane
# holding each pixel's image row (see row_plane).
COORDS = ("none", "row")


def row_plane(boxes: np.ndarray, image_height: int, size: int) -> torch.Tensor:
    """(N, 1, size, size) float32: for each tile row, the frame row it samples, scaled to [-1, 1]
    from the top of the frame to the bottom (0 at the optical centre, where a level camera's horizon lies).

    Why: a tile alone cannot tell a 3 m brick kiosk 10 m away from a 16 m brick library 50 m away,
    since both fill it alike; where the tile sits against the horizon, and how many frame rows it
    spans (the plane's slope), can. This is CoordConv's idea (Liu et al. 2018) with the vertical
    coordinate only: a target seen from either side, or at any bearing, is the same target, so the
    column carries nothing. It assumes the training camera's mounting (level, the same vertical
    field of view): a camera pitched or zoomed differently shifts the planes, and needs its own weights."""
    b = np.asarray(boxes, dtype=np.float32).reshape(-1, 4)
    centres = (np.arange(size, dtype=np.float32) + 0.5) / size
    rows = b[:, 1:2] + centres[None, :] * (b[:, 3:4] - b[:, 1:2])  # (N, size) frame rows
    v = rows * (2.0 / float(image_height)) - 1.0
    return torch.from_numpy(np.ascontiguousarray(np.broadcast_to(v[:, None, :, None], (len(b), 1, size, size))))


class TileBatcher:
    """Cuts tiles into a reused (N, size, size, 3) uint8 buffer; reallocated only when N changes."""

    def __init__(self, size: int | tuple[int, int], resize: str = "area") -> None:
        if resize not in RESIZES:
            raise ValueError(f"tile resize {resize!r} is not one of {', '.join(RESIZES)}")
        self.size = (size, size) if isinstance(size, int) else (int(size[0]), int(size[1]))
        self.resize = resize
        self._buf: np.ndarray | None = None

    def cut(self, image: np.ndarray, boxes: np.ndarray) -> np.ndarray:
        h, w = self.size
        n = len(boxes)
        if self._buf is None or self._buf.shape[0] != n:
            self._buf = np.empty((n, h, w, 3), np.uint8)
        img = np.ascontiguousarray(image)
        if self.resize == "octave":
            return self._cut_octaves(img, np.asarray(boxes, dtype=np.int64), self._buf)
        buf = self._buf
        for i, (x0, y0, x1, y1) in enumerate(np.asarray(boxes, dtype=np.int64).tolist()):  # ints, not numpy scalars
            shrink = (x1 - x0) >= w and (y1 - y0) >= h
            cv2.resize(img[y0:y1, x0:x1], (w, h), dst=buf[i],
                       interpolation=cv2.INTER_AREA if shrink else cv2.INTER_LINEAR)
        return buf

    def _cut_octaves(self, img: np.ndarray, boxes: np.ndarray, buf: np.ndarray) -> np.ndarray:
        h, w = self.size
        # octave k of a tile: the largest k with tile / 2^k still >= the output on both axes
        fit = np.minimum((boxes[:, 2] - boxes[:, 0]) / w, (boxes[:, 3] - boxes[:, 1]) / h)
        ks = np.floor(np.log2(np.maximum(fit, 1.0))).astype(np.int64)  # 0 for a tile that grows
        octaves = [img]
        for _ in range(int(ks.max(initial=0))):
            prev = octaves[-1]
            if prev.shape[0] < 2 or prev.shape[1] < 2:
                break
            octaves.append(cv2.resize(prev, (prev.shape[1] // 2, prev.shape[0] // 2), interpolation=cv2.INTER_AREA))
        ks = np.minimum(ks, len(octaves) - 1)
        # each tile's corners on its octave's pixel grid, computed for all tiles at once (a Python
        # loop over numpy scalars would cost more than the resizes)
        full_h, full_w = img.shape[:2]
        sx = np.array([o.shape[1] / full_w for o in octaves])[ks]
        sy = np.array([o.shape[0] / full_h for o in octaves])[ks]
        ox0, oy0 = np.rint(boxes[:, 0] * sx).astype(np.int64), np.rint(boxes[:, 1] * sy).astype(np.int64)
        ox1 = np.maximum(ox0 + 1, np.rint(boxes[:, 2] * sx).astype(np.int64))
        oy1 = np.maximum(oy0 + 1, np.rint(boxes[:, 3] * sy).astype(np.int64))
        for i, (k, a, b, c, d) in enumerate(zip(ks.tolist(), ox0.tolist(), oy0.tolist(), ox1.tolist(), oy1.tolist(),
                                                strict=True)):
            cv2.resize(octaves[k][b:d, a:c], (w, h), dst=buf[i], interpolation=cv2.INTER_LINEAR)
        return buf


class Normalizer:
    """(x / 255 - mean) / std as one fused multiply-add on an NCHW float32 tensor."""

    def __init__(self, mean: Sequence[float], std: Sequence[float]) -> None:
        mean_t = torch.tensor(mean, dtype=torch.float32).view(1, 3, 1, 1)
        std_t = torch.tensor(std, dtype=torch.float32).view(1, 3, 1, 1)
        self.scale = 1.0 / (255.0 * std_t)
        self.shift = -mean_t / std_t

    def __call__(self, nhwc_uint8: np.ndarray, memory_format: torch.memory_format = torch.contiguous_format
                 ) -> torch.Tensor:
        """NCHW-shaped float32; `torch.channels_last` keeps the buffer's own NHWC layout (no copy)
        for a model converted to it, the default packs it as plain NCHW."""
        x = torch.from_numpy(nhwc_uint8).permute(0, 3, 1, 2).to(torch.float32)
        return x.mul_(self.scale).add_(self.shift).contiguous(memory_format=memory_format)


def pil_reference(image: np.ndarray, boxes: np.ndarray, size: int, mean: Sequence[float],
                  std: Sequence[float]) -> torch.Tensor:
    """The reference implementation's approach, for the benchmark only: per tile, PIL crop and
    resize (bicubic, as CLIP's transform), then per-tile float conversion and normalisation."""
    from PIL import Image as PILImage

    pil = PILImage.fromarray(image)
    m = np.asarray(mean, np.float32)
    s = np.asarray(std, np.float32)
    out = []
    for x0, y0, x1, y1 in np.asarray(boxes, dtype=np.int64):
        t = pil.crop((int(x0), int(y0), int(x1), int(y1))).resize((size, size), PILImage.BICUBIC)
        a = (np.asarray(t, np.float32) / 255.0 - m) / s
        out.append(torch.from_numpy(a.transpose(2, 0, 1).copy()))
    return torch.stack(out)
