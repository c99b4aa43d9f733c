"""`--impl dense`: every tile of every pyramid level from ONE image-tower forward over the whole frame.

Why: the tile path re-encodes each of the 126 tiles at 224 px (50 tokens each: 6,300 tokens for a
ViT-B/32 per frame, ~11 s on one core). The frame itself at its native 640x480 is 15x20 = 300 patches
of 32 px, about a fine tile's size each: one forward over them costs ~1/20 of the tiles
(research/clip_cost.md, "Avoiding re-encoding pixels").

How (behind the same Encoder interface, so fusion, direction and visibility are unchanged):
1. the frame is resized to the nearest whole patch grid of its own size (x `scale`; 640x480 at
   patch 32 is not resized at all) and normalised as the tile path does;
2. the CLIP vision tower runs once with its position embeddings interpolated to that grid
   (transformers' `interpolate_pos_encoding=True`: bicubic resampling of the 7x7 table);
3. the last block, `last_block="value"`: its self-attention is replaced by each patch token's own
   value path, out_proj(v_proj(LN1(x))), residual and MLP kept. This is the MaskCLIP recipe (Zhou,
   Loy, Dai, "Extract Free Dense Labels from CLIP", ECCV 2022): CLIP's last attention mixes every
   token towards the global (CLS-like) content, so stock patch outputs localise poorly, whereas the
   value embedding of a patch stays about that patch and, having the same output projections as the
   pooled path, lands in the joint text-image space. `last_block="tokens"` keeps the stock block
   (plain last-layer patch tokens), for comparison;
4. each patch token goes through the same post-LayerNorm and visual projection as the CLS token of
   the tile path -> one joint-space vector per patch;
5. each tile's embedding is the area-weighted mean of the patch vectors it overlaps
   (dense_pool.pool_weights), L2-normalised. The projection is linear, so this equals projecting the
   pooled (normalised) tokens.

What it cannot show without real CLIP weights: whether dense tile scores rank targets as well as the
crop embeddings do (patch tokens of a stock CLIP are noisier than crops: MaskCLIP, SCLIP, ClearCLIP).
`ezreal bench range --encoders hf:DIR --set perception.impl=dense` measures that on any checkpoint.
"""

from __future__ import annotations

import time
from typing import Any

import cv2
import numpy as np
import torch

from services.perception.encoders.base import FrameAux, l2_normalize
from services.perception.encoders.dense_pool import patch_grid, pool_weights
from services.perception.encoders.device import autocast, synchronize, to_device, to_numpy
from services.perception.encoders.hf import HFEncoder

LAST_BLOCKS = ("value", "tokens")


class DenseHFEncoder(HFEncoder):
    """hf:<folder> CLIP, tiles pooled from one whole-frame pass (see the module docstring)."""

    def __init__(self, name_or_path: str, *, scale: float = 1.0, last_block: str = "value", **kwargs) -> None:
        if last_block not in LAST_BLOCKS:
            raise ValueError(f"last_block {last_block!r}: use one of {', '.join(LAST_BLOCKS)}")
        if scale <= 0:
            raise ValueError(f"scale {scale}: must be > 0")
        super().__init__(name_or_path, **kwargs)
        # A name of its own: memory keeps re-ID descriptors of one encoder name together, and a
        # dense descriptor is not comparable with a crop descriptor of the same checkpoint.
        self.name = f"hf:{name_or_path}#dense"
        self.scale = float(scale)
        self.last_block = last_block
        self.patch = int(self.model.config.vision_config.patch_size)
        self._pool_key: tuple | None = None
        self._pool: torch.Tensor | None = None
        self.grid: tuple[int, int] = (0, 0)

    def preprocess_frame(self, image: np.ndarray) -> tuple[torch.Tensor, tuple[int, int]]:
        """(1, 3, rows*patch, cols*patch) normalised pixels and the patch grid (rows, cols)."""
        h, w = image.shape[:2]
        rows, cols = patch_grid(h, w, self.patch, self.scale)
        size = (cols * self.patch, rows * self.patch)
        img = np.ascontiguousarray(image)
        if (w, h) != size:
            shrink = size[0] <= w and size[1] <= h
            img = cv2.resize(img, size, interpolation=cv2.INTER_AREA if shrink else cv2.INTER_LINEAR)
        return self.normalize(img[None]), (rows, cols)

    @torch.inference_mode()
    def patch_embeddings(self, pixels: torch.Tensor) -> torch.Tensor:
        """(rows*cols, D) joint-space vector of every patch, row-major, NOT normalised (a tile pools
        them first)."""
        vm = self.model.vision_model
        with autocast(self.device, self.dtype):
            return self._patch_embeddings(vm, to_device(pixels, self.device))

    def _patch_embeddings(self, vm: Any, pixels: torch.Tensor) -> torch.Tensor:
        h = vm.pre_layrnorm(vm.embeddings(pixels, interpolate_pos_encoding=True))
        layers = vm.encoder.layers
        for layer in layers[:-1]:
            h = layer(h, None)
        last = layers[-1]
        if self.last_block == "value":
            x = h[:, 1:]  # the CLS token is not needed: nothing reads it
            x = x + last.self_attn.out_proj(last.self_attn.v_proj(last.layer_norm1(x)))
            x = x + last.mlp(last.layer_norm2(x))
        else:
            x = last(h, None)[:, 1:]
        return self.model.visual_projection(vm.post_layernorm(x))[0]

    def _weights(self, boxes: np.ndarray, h: int, w: int, grid: tuple[int, int]) -> torch.Tensor:
        key = (h, w, grid, np.asarray(boxes).tobytes())
        if key != self._pool_key:  # the same frame size and pyramid every frame: built once
            self._pool = torch.from_numpy(pool_weights(boxes, h, w, grid)).to(self.device)
            self._pool_key = key
        return self._pool

    def encode_tiles(self, image: np.ndarray, boxes: np.ndarray, aux: FrameAux | None = None) -> np.ndarray:
        t0 = time.perf_counter()
        pixels, grid = self.preprocess_frame(image)
        t1 = time.perf_counter()
        patches = self.patch_embeddings(pixels)
        synchronize(self.device)  # forward_ms is the forward's, not its launch's
        t2 = time.perf_counter()
        tiles = self._weights(boxes, image.shape[0], image.shape[1], grid) @ patches.float()
        out = l2_normalize(to_numpy(tiles))
        t3 = time.perf_counter()
        self.grid = grid
        self.timing = {"preprocess_ms": (t1 - t0) * 1e3, "forward_ms": (t2 - t1) * 1e3, "pool_ms": (t3 - t2) * 1e3}
        return out

    def describe(self) -> dict:
        return {**super().describe(), "impl": "dense", "scale": self.scale, "last_block": self.last_block}
