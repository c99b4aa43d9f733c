"""`compact`: the project's small CLIP-style dual encoder, the offline default.

Why it exists: no CLIP weights can be downloaded here, and even ViT-B/32 costs ~16 s per 126-tile
frame on this CPU. This model keeps CLIP's shape (an image tower and a text tower mapping into one
unit-sphere embedding space, compared by cosine with a learned logit scale, trained contrastively
against captions) at a size that runs the full pyramid at ~20 frames/s on one core (48 px tiles; ~40 at 32 px):

- image tower: a 6-layer CNN (three stride-2 stages, BatchNorm + ReLU, global average pool, or
  average + max pool ("avgmax", keeps a small far target's evidence), linear projection) on
  48x48 px tiles in the shipped weights (32x32 before; input size and pool stored in the
  checkpoint), run channels-last; optionally a fourth input plane with each pixel's frame row
  ("row" coords, preprocessing.row_plane: where the tile stands against the horizon);
- text tower: a bag of words (mean of word embeddings over a vocabulary built from the training
  captions) + linear projection. A closed vocabulary: a prompt is grounded only when every word
  that names something (FUNCTION_WORDS aside) is in it; otherwise it is rejected with the prompts
  the checkpoint knows (check_prompt), since a bag of the remaining words ("a purple elephant" ->
  "a") scores some random thing as the target.

It is trained by ezreal/training/compact.py on the simulator's own renderings (tiles
labelled from segmentation). Zero-shot in the sense the system needs: any caption built from the
vocabulary works, but it knows only the simulator's world.
"""

from __future__ import annotations

import re
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from services.perception.encoders.base import Encoder, FrameAux, UngroundablePrompt, l2_normalize
from services.perception.encoders.preprocessing import COORDS, Normalizer, TileBatcher, row_plane

FORMAT = "ezreal-compact-v1"
_WORD = re.compile(r"[a-z0-9]+")


# Words a prompt may carry that name nothing ("go to the ..."): skipped when grounding it. Every
# other word must be one the checkpoint was trained on.
FUNCTION_WORDS = frozenset({"a", "an", "the", "to", "go", "drive", "head", "find", "reach", "please", "towards",
                            "toward", "at", "near", "of", "on", "with", "and", "that", "this", "over", "there"})


def words(text: str) -> list[str]:
    return _WORD.findall(text.lower())


def _block(cin: int, cout: int, stride: int) -> nn.Sequential:
    return nn.Sequential(nn.Conv2d(cin, cout, 3, stride, 1, bias=False), nn.BatchNorm2d(cout), nn.ReLU(inplace=True))


POOLS = ("avg", "avgmax")


class AvgMaxPool(nn.Module):
    """Global average and global max, concatenated: (N, C, H, W) -> (N, 2C).

    Why: a target 150 m away covers a few percent of a fine tile; the average over the feature map
    dilutes its response into the background's, while the max keeps the strongest local evidence.
    No parameters, so the state dict's layer indices stay those of the average-pool model."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return torch.cat([x.mean(dim=(2, 3)), x.amax(dim=(2, 3))], dim=1)


class CompactCLIP(nn.Module):
    """Image tower (CNN) + text tower (bag of words), both ending in `dim`-d unit vectors."""

    def __init__(self, vocab_size: int, dim: int = 64, channels: tuple[int, int, int] = (24, 48, 96),
                 word_dim: int = 64, pool: str = "avg", in_channels: int = 3) -> None:
        super().__init__()
        if pool not in POOLS:
            raise ValueError(f"compact encoder: pool {pool!r} is not one of {', '.join(POOLS)}")
        a, b, c = channels
        head = ([nn.AdaptiveAvgPool2d(1), nn.Flatten(), nn.Linear(c, dim)] if pool == "avg"
                else [AvgMaxPool(), nn.Flatten(), nn.Linear(2 * c, dim)])
        self.image = nn.Sequential(
            _block(in_channels, a, 2), _block(a, a, 1), _block(a, b, 2), _block(b, b, 1),
            _block(b, c, 2), _block(c, c, 1),
            *head,
        )
        self.words = nn.EmbeddingBag(vocab_size, word_dim, mode="mean")
        self.text = nn.Sequential(nn.Linear(word_dim, word_dim), nn.ReLU(inplace=True), nn.Linear(word_dim, dim))
        self.logit_scale = nn.Parameter(torch.tensor(float(np.log(10.0))))

    def encode_image(self, x: torch.Tensor) -> torch.Tensor:
        return nn.functional.normalize(self.image(x), dim=-1)

    def encode_text(self, ids: torch.Tensor, offsets: torch.Tensor) -> torch.Tensor:
        return nn.functional.normalize(self.text(self.words(ids, offsets)), dim=-1)


def fold_batchnorm(model: CompactCLIP) -> CompactCLIP:
    """Inference copy of the image tower with each BatchNorm folded into its conv (w' = w g / s,
    b' = beta - mu g / s): the same function, a third fewer ops per tile."""
    layers: list[nn.Module] = []
    for m in model.image:
        if isinstance(m, nn.Sequential) and len(m) == 3 and isinstance(m[1], nn.BatchNorm2d):
            conv, bn = m[0], m[1]
            scale = bn.weight / torch.sqrt(bn.running_var + bn.eps)
            fused = nn.Conv2d(conv.in_channels, conv.out_channels, conv.kernel_size, conv.stride, conv.padding,
                              bias=True)
            with torch.no_grad():
                fused.weight.copy_(conv.weight * scale.view(-1, 1, 1, 1))
                fused.bias.copy_(bn.bias - bn.running_mean * scale)
            layers.append(nn.Sequential(fused, nn.ReLU(inplace=True)))
        else:
            layers.append(m)
    model.image = nn.Sequential(*layers)
    return model.eval()


class Vocabulary:
    def __init__(self, tokens: list[str]) -> None:
        self.tokens = list(tokens)
        self.index = {w: i for i, w in enumerate(self.tokens)}

    @staticmethod
    def build(captions: list[str]) -> Vocabulary:
        return Vocabulary(sorted({w for c in captions for w in words(c)}))

    def encode(self, texts: list[str]) -> tuple[torch.Tensor, torch.Tensor, list[int]]:
        """EmbeddingBag inputs; also the indices of texts that had no known word."""
        ids, offsets, unknown = [], [], []
        for i, t in enumerate(texts):
            offsets.append(len(ids))
            known = [self.index[w] for w in words(t) if w in self.index]
            if not known:
                unknown.append(i)
                known = [0]
            ids.extend(known)
        return torch.tensor(ids, dtype=torch.long), torch.tensor(offsets, dtype=torch.long), unknown


def input_channels(coords: str) -> int:
    """The image tower's input planes: RGB, plus the row plane (preprocessing.row_plane) for "row"."""
    return 3 + (coords == "row")


def save_checkpoint(path: str | Path, model: CompactCLIP, vocab: Vocabulary, meta: dict[str, Any]) -> None:
    torch.save({"format": FORMAT, "state_dict": model.state_dict(), "vocab": vocab.tokens, **meta}, str(path))


def load_checkpoint(path: str | Path) -> tuple[CompactCLIP, Vocabulary, dict[str, Any]]:
    p = Path(path)
    if not p.is_file():
        raise RuntimeError(
            f"compact weights {p} not found: train them with `ezreal perception train` "
            "(or point perception.compact.weights at a checkpoint)"
        )
    ck = torch.load(str(p), map_location="cpu", weights_only=True)
    if ck.get("format") != FORMAT:
        raise RuntimeError(f"{p} is not an {FORMAT} checkpoint")
    vocab = Vocabulary(ck["vocab"])
    arch = ck["arch"]
    coords = arch.get("coords", "none")  # pre-option checkpoints: RGB only
    if coords not in COORDS:
        raise RuntimeError(f"{p}: arch.coords {coords!r} is not one of {', '.join(COORDS)}")
    model = CompactCLIP(len(vocab.tokens), dim=arch["dim"], channels=tuple(arch["channels"]),
                        word_dim=arch["word_dim"], pool=arch.get("pool", "avg"),  # pre-pool checkpoints: avg
                        in_channels=input_channels(coords))
    model.load_state_dict(ck["state_dict"])
    return model.eval(), vocab, ck


class CompactEncoder(Encoder):
    def __init__(self, weights: str | Path, *, score_mode: str = "softmax") -> None:
        super().__init__()
        self.model, self.vocab, meta = load_checkpoint(weights)
        # NHWC: oneDNN's channels-last convolutions run this small CNN faster on one core
        # (`ezreal bench perception`: `compact` against `compact-nchw`, the plain layout, in one run);
        # outputs equal NCHW's to float rounding (~1e-7).
        self.model = fold_batchnorm(self.model)
        self.set_channels_last(True)
        self.meta = {k: v for k, v in meta.items() if k not in ("state_dict", "vocab")}
        self.name = "compact"
        self.score_mode = score_mode
        self.input_size = int(meta["arch"]["input_size"])
        self.background = list(meta["background_captions"])
        self.logit_scale = float(self.model.logit_scale.exp().item())
        # the resize its tiles were trained with (pre-option checkpoints: area)
        self.resize = str(meta["arch"].get("resize", "area"))
        self.batcher = TileBatcher(self.input_size, self.resize)
        # the extra input planes it was trained with (pre-option checkpoints: none)
        self.coords = str(meta["arch"].get("coords", "none"))
        self.normalize = Normalizer(meta["mean"], meta["std"])
        self.dim = int(meta["arch"]["dim"])

    def set_channels_last(self, on: bool) -> None:
        """The image tower's and its input's layout: NHWC (on) or plain NCHW."""
        self.memory_format = torch.channels_last if on else torch.contiguous_format
        self.model = self.model.to(memory_format=self.memory_format)

    def encode_tiles(self, image: np.ndarray, boxes: np.ndarray, aux: FrameAux | None = None) -> np.ndarray:
        t0 = time.perf_counter()
        x = self._input(self.batcher.cut(image, boxes), boxes, image.shape[0])
        t1 = time.perf_counter()
        with torch.inference_mode():
            e = self.model.encode_image(x)
        t2 = time.perf_counter()
        self.timing = {"preprocess_ms": (t1 - t0) * 1e3, "forward_ms": (t2 - t1) * 1e3}
        return e.numpy().astype(np.float32)

    def encode_cut(self, tiles: np.ndarray, boxes: np.ndarray | None = None, image_height: int | None = None,
                   batch: int = 2048) -> np.ndarray:
        """(N, input_size, input_size, 3) uint8 tiles already cut and resized, as the trainer caches
        them -> (N, D) embeddings. Why: a teacher mining hard negatives scores the training tiles
        themselves, not frames. A row-plane checkpoint also needs where each tile was cut."""
        if tiles.shape[1:3] != (self.input_size, self.input_size):
            raise ValueError(f"encoder {self.name}: tiles of {tiles.shape[1]}x{tiles.shape[2]} px, "
                             f"its input is {self.input_size} px")
        if self.coords == "row" and (boxes is None or image_height is None):
            raise ValueError(f"encoder {self.name}: coords 'row' needs the tiles' boxes and frame height")
        out = []
        with torch.inference_mode():
            for s in range(0, len(tiles), batch):
                b = None if boxes is None else boxes[s:s + batch]
                x = self._input(np.ascontiguousarray(tiles[s:s + batch]), b, image_height)
                out.append(self.model.encode_image(x).numpy().astype(np.float32))
        return np.concatenate(out) if out else np.zeros((0, self.dim), np.float32)

    def _input(self, cut: np.ndarray, boxes: np.ndarray | None, image_height: int | None) -> torch.Tensor:
        """Cut tiles -> the tower's input: normalised, plus the row plane when trained with one."""
        x = self.normalize(cut, self.memory_format)
        if self.coords == "row":
            x = torch.cat([x, row_plane(boxes, image_height, self.input_size)], 1).contiguous(
                memory_format=self.memory_format)
        return x

    def _encode_texts(self, texts: list[str]) -> np.ndarray:
        ids, offsets, unknown = self.vocab.encode(texts)
        if unknown:
            bad = [texts[i] for i in unknown]
            raise ValueError(
                f"compact encoder: no word of {bad} is in its vocabulary "
                f"({len(self.vocab.tokens)} words, e.g. {', '.join(self.vocab.tokens[:12])}...)"
            )
        with torch.inference_mode():
            return l2_normalize(self.model.encode_text(ids, offsets).numpy())

    def known_prompts(self) -> list[str]:
        """The checkpoint's target captions, one per class it was trained to find (the first of each
        class's captions), background classes included: those are what the scores mean."""
        caps = self.meta.get("captions") or [[c] for c in self.background]
        return [c[0] for c in caps if c]

    def check_prompt(self, prompt: str, target_kind: str | None = None, classes: list[str] | None = None) -> None:
        super().check_prompt(prompt)
        content = [w for w in words(prompt) if w not in FUNCTION_WORDS]
        unknown = sorted({w for w in content if w not in self.vocab.index})
        if content and not unknown:
            return
        why = (f"the words {', '.join(map(repr, unknown))} are not in its vocabulary" if unknown
               else "it names nothing (no word besides articles and verbs)")
        raise UngroundablePrompt(
            f"compact encoder cannot ground the prompt {prompt!r}: {why}. It knows the simulator's world: "
            f"{'; '.join(self.known_prompts())} (other phrasings from its {len(self.vocab.tokens)} words work; "
            f"an open-vocabulary encoder is --encoder hf:<CLIP folder>)")

    def describe(self) -> dict[str, Any]:
        return {"name": self.name, "score_mode": self.score_mode, "input_size": self.input_size,
                "resize": self.resize, "vocab": len(self.vocab.tokens), "train": self.meta.get("train", {})}
