"""`hf:<name-or-folder>`: a Hugging Face CLIP checkpoint through transformers (no torchvision).

Real deployments use openai/clip-vit-base-patch32, as the paper's authors did. The checkpoint is a
local folder (config.json + weights + tokenizer files: vocab.json, merges.txt) or a hub name that is
already in the local cache: nothing is ever downloaded (local_files_only), so an offline robot fails
at start-up with a clear message instead of hanging on the network.

Image path: all tiles of all levels are cut and resized with OpenCV into one uint8 batch and
normalised by one fused torch multiply-add (preprocessing.py), then encoded in ONE batched forward
(vision tower + projection), L2-normalised. Tiles are squashed to the model's square input, as the
reference does (PIL resize to 224x224), not centre-cropped, so no pixel of a tile is lost.
`device` / `precision` (config perception.hf.device / precision; device.py): the GPU path, with
autocast to bfloat16 / float16 and a pinned, asynchronous copy of the batch.
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path

import numpy as np
import torch

from services.perception.encoders.base import Encoder, FrameAux, l2_normalize
from services.perception.encoders.device import autocast, check_precision, resolve_device, to_device, to_numpy
from services.perception.encoders.preprocessing import Normalizer, TileBatcher

# CLIP's published normalisation; used when the checkpoint has no preprocessor_config.json.
CLIP_MEAN = (0.48145466, 0.4578275, 0.40821073)
CLIP_STD = (0.26862954, 0.26130258, 0.27577711)


class HFEncoder(Encoder):
    def __init__(self, name_or_path: str, *, score_mode: str = "cosine", background: list[str] | None = None,
                 batch_size: int = 0, local_files_only: bool = True, device: str = "cpu",
                 precision: str = "float32") -> None:
        super().__init__()
        from transformers import CLIPModel, CLIPTokenizer

        self.device = resolve_device(device)
        self.dtype = check_precision(precision, self.device)
        self.precision = precision
        self.name = f"hf:{name_or_path}"
        self.score_mode = score_mode
        self.background = list(background or [])
        self.batch_size = batch_size
        # Found in review: `hf:~/clip` passed check_name (which expands ~) but transformers got the
        # literal "~/clip" and failed as an uncached hub name. Expanded once, used for every file.
        path = os.path.expanduser(name_or_path)
        try:
            self.model = CLIPModel.from_pretrained(path, local_files_only=local_files_only).eval().to(self.device)
            self.tokenizer = CLIPTokenizer.from_pretrained(path, local_files_only=local_files_only)
        except OSError as exc:
            raise RuntimeError(
                f"cannot load CLIP checkpoint {name_or_path!r} offline: give a local folder holding "
                f"config.json, the weights, vocab.json and merges.txt ({exc})"
            ) from None
        self.image_size = int(self.model.config.vision_config.image_size)
        self.logit_scale = float(self.model.logit_scale.exp().item())
        mean, std = CLIP_MEAN, CLIP_STD
        pp = Path(path) / "preprocessor_config.json"
        if pp.is_file():
            meta = json.loads(pp.read_text())
            mean = tuple(meta.get("image_mean", mean))
            std = tuple(meta.get("image_std", std))
        self.mean, self.std = mean, std
        self.batcher = TileBatcher(self.image_size)
        self.normalize = Normalizer(mean, std)
        self.dim = int(self.model.config.projection_dim)

    def preprocess(self, image: np.ndarray, boxes: np.ndarray) -> torch.Tensor:
        return self.normalize(self.batcher.cut(image, boxes))

    @torch.inference_mode()
    def forward(self, pixels: torch.Tensor) -> torch.Tensor:
        with autocast(self.device, self.dtype):
            out = self.model.vision_model(pixel_values=to_device(pixels, self.device))
            return self.model.visual_projection(out.pooler_output)

    def encode_tiles(self, image: np.ndarray, boxes: np.ndarray, aux: FrameAux | None = None) -> np.ndarray:
        t0 = time.perf_counter()
        x = self.preprocess(image, boxes)
        t1 = time.perf_counter()
        if self.batch_size and self.batch_size < len(x):
            feats = torch.cat([self.forward(x[i:i + self.batch_size]) for i in range(0, len(x), self.batch_size)])
        else:
            feats = self.forward(x)
        emb = to_numpy(feats)  # waits for the device: forward_ms is the whole forward, copy back included
        t2 = time.perf_counter()
        self.timing = {"preprocess_ms": (t1 - t0) * 1e3, "forward_ms": (t2 - t1) * 1e3}
        return l2_normalize(emb)

    @torch.inference_mode()
    def _encode_texts(self, texts: list[str]) -> np.ndarray:
        tok = self.tokenizer(texts, padding=True, truncation=True, return_tensors="pt")
        with autocast(self.device, self.dtype):
            out = self.model.text_model(input_ids=tok["input_ids"].to(self.device),
                                        attention_mask=tok["attention_mask"].to(self.device))
            return l2_normalize(to_numpy(self.model.text_projection(out.pooler_output)))

    def describe(self) -> dict:
        return {**super().describe(), "device": str(self.device), "precision": self.precision}
