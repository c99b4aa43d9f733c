"""Batched tile preprocessing: cut every tile from ONE image, resize, normalise, in one pass.

The measured recipe (research/clip_cost.md): cut + cv2.resize each tile straight into a
preallocated uint8 NHWC buffer (INTER_AREA where a tile shrinks, INTER_LINEAR where it grows),
then one torch op chain on the whole batch: permute to NCHW, cast to float32, and apply the
normalisation (x / 255 - mean) / std folded into a single per-channel scale and shift
(x * scale + shift, scale = 1 / (255 std), shift = -mean / std). About 53 ms for 126 tiles at
224 px on this CPU against ~16 s for the ViT-B/32 forward; the per-tile PIL path is the slow
reference the benchmark compares against.
"""

from __future__ import annotations

from collections.abc import Sequence

import cv2
import numpy as np
import torch


class TileBatcher:
    """Cuts tiles into a reused (N, size, size, 3) uint8 buffer; reallocated only when N changes."""

    def __init__(self, size: int | tuple[int, int]) -> None:
        self.size = (size, size) if isinstance(size, int) else (int(size[0]), int(size[1]))
        self._buf: np.ndarray | None = None

    def cut(self, image: np.ndarray, boxes: np.ndarray) -> np.ndarray:
        h, w = self.size
        n = len(boxes)
        if self._buf is None or self._buf.shape[0] != n:
            self._buf = np.empty((n, h, w, 3), np.uint8)
        buf = self._buf
        img = np.ascontiguousarray(image)
        for i, (x0, y0, x1, y1) in enumerate(np.asarray(boxes, dtype=np.int64)):
            tile = img[y0:y1, x0:x1]
            shrink = (x1 - x0) >= w and (y1 - y0) >= h
            cv2.resize(tile, (w, h), dst=buf[i], interpolation=cv2.INTER_AREA if shrink else cv2.INTER_LINEAR)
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
