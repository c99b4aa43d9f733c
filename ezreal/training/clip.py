"""A CLIP of our own in Hugging Face format: `ezreal perception train --arch clip-vit`.

Why: the hf: path (crop per tile, and `--impl dense`) had only ever run with random weights, so
nothing on it was measured. This trains a small transformers `CLIPModel` (transformers' own
CLIPConfig / CLIPVisionModel / CLIPTextModel classes: a ViT image tower and a transformer text
tower) on the same simulator renderings and labels as the compact encoder, and saves it with
`save_pretrained` plus a CLIPTokenizer's files and a preprocessor_config.json, so that
`hf:<folder>` loads it through exactly the code a downloaded openai/clip-vit-base-patch32 takes
(HFEncoder: CLIPModel.from_pretrained + CLIPTokenizer.from_pretrained, local files only).

- Data: renderer.py's frame plan and frames, compact.py's tile labelling (frame_plan, render,
  tiles_of_frame, boosted: class histograms, target pixels boosted), tiles cut at the ViT's input
  size by the same TileBatcher the encoder uses at run time, normalised with CLIP's mean/std.
- Tokenizer: byte-level BPE as CLIP's (hf_local.write_tokenizer), with merges that make every word
  of the training captions one token (so a caption is a few tokens; an unseen word still encodes,
  letter by letter: the text tower is open-vocabulary in form, though it only learned our words).
- Loss: compact's soft cross-entropy of tile-vs-caption logits against the label distribution, one
  random caption per class per batch (the text tower runs on those ~11 captions each step).
- Report (in the checkpoint folder, beside the HF files): training.csv, loss.png, heldout.json:
  held-out fine-tile accuracy, target-tile recall and bearing error per distance, for the tile
  path AND the dense path (`--impl dense` at each of `dense_scales`) on the same held-out frames.

Reproducible: one seed fixes the data plan, the weights' init, the batch order and the
augmentation; one thread. The default ViT (32 px input, 8 px patches, width 96, 4 layers; text
tower width 64, 2 layers) has 0.45 M parameters, 1.8 MB of float32 weights; on the cached tiles of
the shipped compact data (62,640 tiles) an epoch takes about a minute on one loaded core.
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ezreal import progress
from ezreal.training.compact import (
    ContrastiveEpoch,
    captions_by_class,
    data_flags,
    flipped_batches,
    label_histograms,
    one_cycle,
    training_data,
    write_history,
)
from ezreal.training.renderer import (
    DataParams,
    class_names,
    frame_plan,
    min_distances,
    render,
    target_kinds,
)
from services.perception.encoders.hf import CLIP_MEAN, CLIP_STD
from services.perception.encoders.hf_local import write_tokenizer
from services.perception.encoders.preprocessing import Normalizer
from services.perception.pyramid import PyramidSpec


@dataclass
class ClipArch:
    """transformers CLIPConfig fields of the small model (vision and text towers)."""

    image_size: int = 32
    patch_size: int = 8
    vision_width: int = 96
    vision_layers: int = 4
    vision_heads: int = 4
    text_width: int = 64
    text_layers: int = 2
    text_heads: int = 4
    projection_dim: int = 64


@dataclass
class ClipTrainParams:
    epochs: int = 8
    batch: int = 256
    lr: float = 2e-3
    weight_decay: float = 0.05
    seed: int = 0
    threads: int = 1
    dense_scales: tuple[float, ...] = (0.5, 1.0)
    arch: ClipArch = field(default_factory=ClipArch)


# --- tokenizer ------------------------------------------------------------------------------------


def caption_merges(captions: list[str]) -> tuple[str, ...]:
    """BPE merges (CLIP's format: "left right" per line, end-of-word marked '</w>') that join every
    word of `captions` into one token, letter by letter from the left, in first-seen order."""
    merges: dict[str, None] = {}
    for text in captions:
        for word in text.lower().split():
            parts = [*word[:-1], word[-1] + "</w>"]
            left = parts[0]
            for right in parts[1:]:
                merges[f"{left} {right}"] = None
                left += right
    return tuple(merges)


# --- model ----------------------------------------------------------------------------------------


def build_model(arch: ClipArch, vocab_size: int, seed: int) -> Any:
    """A freshly initialised transformers CLIPModel of `arch` (eos = the last vocab id, as
    hf_local.write_tokenizer lays the vocabulary out)."""
    import torch
    from transformers import CLIPConfig, CLIPModel

    torch.manual_seed(seed)
    text = dict(hidden_size=arch.text_width, intermediate_size=2 * arch.text_width,
                num_hidden_layers=arch.text_layers, num_attention_heads=arch.text_heads, vocab_size=vocab_size,
                max_position_embeddings=77, bos_token_id=vocab_size - 2, eos_token_id=vocab_size - 1,
                pad_token_id=vocab_size - 1)
    vision = dict(hidden_size=arch.vision_width, intermediate_size=2 * arch.vision_width,
                  num_hidden_layers=arch.vision_layers, num_attention_heads=arch.vision_heads,
                  image_size=arch.image_size, patch_size=arch.patch_size)
    return CLIPModel(CLIPConfig(text_config=text, vision_config=vision, projection_dim=arch.projection_dim))


def image_features(model: Any, x: Any) -> Any:
    """Unnormalised joint-space image vectors, exactly as HFEncoder.forward computes them."""
    return model.visual_projection(model.vision_model(pixel_values=x).pooler_output)


def text_features(model: Any, ids: Any, mask: Any) -> Any:
    return model.text_projection(model.text_model(input_ids=ids, attention_mask=mask).pooler_output)


def train(tiles: np.ndarray, labels: np.ndarray, captions: list[list[str]], tokenizer: Any, vocab_size: int,
          tp: ClipTrainParams, log: Any = print) -> tuple[Any, list[dict[str, float]]]:
    """Contrastive training of a fresh CLIPModel on (tiles, label distributions)."""
    import torch
    from torch.nn import functional

    torch.set_num_threads(tp.threads)
    rng = np.random.default_rng(tp.seed)
    model = build_model(tp.arch, vocab_size, tp.seed)
    opt, sched = one_cycle(model, tp, len(tiles))
    norm = Normalizer(CLIP_MEAN, CLIP_STD)
    tok = [[tokenizer([c], return_tensors="pt")["input_ids"][0] for c in cs] for cs in captions]
    eos = int(tokenizer.eos_token_id)
    y_all = torch.from_numpy(labels)
    history = []
    for epoch in range(tp.epochs):
        model.train()
        order = rng.permutation(len(tiles))
        stats = ContrastiveEpoch()
        for idx, x in flipped_batches(tiles, order, tp.batch, rng, norm):
            jitter = torch.from_numpy(rng.normal(0.0, 0.1, (2, len(x), 3, 1, 1)).astype(np.float32))
            x = x * (1.0 + jitter[0]) + jitter[1]
            picks = [cs[rng.integers(len(cs))] for cs in tok]
            width = max(len(p) for p in picks)
            ids = torch.full((len(picks), width), eos, dtype=torch.long)
            mask = torch.zeros((len(picks), width), dtype=torch.long)
            for j, p in enumerate(picks):
                ids[j, :len(p)], mask[j, :len(p)] = p, 1
            img = functional.normalize(image_features(model, x), dim=-1)
            txt = functional.normalize(text_features(model, ids, mask), dim=-1)
            stats.step(model.logit_scale.exp().clamp(max=100.0) * img @ txt.T, y_all[idx], opt, sched)
        history.append(stats.close(epoch, tp.epochs, model.logit_scale.exp().item(), log))
    return model.eval(), history


def save(folder: Path, model: Any, merges: tuple[str, ...], arch: ClipArch, meta: dict[str, Any]) -> None:
    """The checkpoint as a hub download has it: config.json + weights (save_pretrained), vocab.json +
    merges.txt + tokenizer_config.json, preprocessor_config.json (mean/std/size); our own
    ezreal_training.json beside them (captions, parameters)."""
    folder.mkdir(parents=True, exist_ok=True)
    model.save_pretrained(folder)
    write_tokenizer(folder, merges)
    (folder / "preprocessor_config.json").write_text(json.dumps({
        "image_processor_type": "CLIPImageProcessor", "do_resize": True, "size": {"shortest_edge": arch.image_size},
        "do_center_crop": True, "crop_size": {"height": arch.image_size, "width": arch.image_size},
        "do_normalize": True, "image_mean": list(CLIP_MEAN), "image_std": list(CLIP_STD),
    }, indent=2))
    (folder / "ezreal_training.json").write_text(json.dumps(meta, indent=2))


# --- data + evaluation ----------------------------------------------------------------------------


def evaluate(folder: Path, dp: DataParams, kinds: list[str], hfov: float, dense_scales: tuple[float, ...],
             log: Any = print) -> dict[str, Any]:
    """Held-out frames (unseen seeds), each rendered once and run through the tile path and the
    dense path at each scale, loaded from `folder` as hf:<folder>: fine-tile class accuracy,
    target-tile recall, and the pipeline's bearing error (anchor centre, no visibility gate) per
    distance band."""
    CLASS_NAMES, TARGET_KINDS = class_names(), target_kinds()
    from services.perception.encoders.dense import DenseHFEncoder
    from services.perception.encoders.hf import HFEncoder
    from services.perception.pipeline import Options, Pipeline

    captions = captions_by_class(CLASS_NAMES, TARGET_KINDS)
    encoders = {"tiles": HFEncoder(str(folder))}
    for s in dense_scales:
        encoders[f"dense@{s:g}"] = DenseHFEncoder(str(folder), scale=s)
    opts = Options(levels=tuple(tuple(lv) for lv in dp.levels), thresholds=((math.inf, math.inf),) * len(dp.levels))
    pipes = {k: Pipeline(e, opts) for k, e in encoders.items()}
    spec = PyramidSpec(tuple(tuple(lv) for lv in dp.levels))
    target_ids = [CLASS_NAMES.index(k) for k in kinds]
    stats = {k: {"n": 0, "ok": 0, "tn": 0, "tok": 0, "rows": [], "ms": []} for k in encoders}
    for item in progress.each(frame_plan(dp, True, kinds, hfov, min_distances(kinds)), "held-out frames", "frame"):
        fr = render(item)
        boxes, sl = spec.flat_boxes(*fr["rgb"].shape[:2])
        truth_cls = label_histograms(fr["labels"], boxes[sl[0]], len(CLASS_NAMES)).argmax(1)
        is_t = np.isin(truth_cls, target_ids)
        tb = fr["truth"].get("target_bearing_camera")
        prompt = captions[CLASS_NAMES.index(item["kind"])][0]
        for name, enc in encoders.items():
            txt = np.stack([enc.encode_text(cs[0]) for cs in captions])
            st = stats[name]
            t0 = time.perf_counter()
            res = pipes[name].run(fr["rgb"], prompt, fr["K"])
            st["ms"].append((time.perf_counter() - t0) * 1e3)
            emb = enc.encode_tiles(fr["rgb"], boxes)[sl[0]]
            pred = (emb @ txt.T).argmax(1)
            st["n"] += len(pred)
            st["ok"] += int((pred == truth_cls).sum())
            st["tn"] += int(is_t.sum())
            st["tok"] += int((pred[is_t] == truth_cls[is_t]).sum())
            if not item["negative"] and tb is not None:
                st["rows"].append({"distance": item["distance"], "kind": item["kind"],
                                   "err_deg": abs(math.degrees(res.bearing_camera) - math.degrees(tb))})
    tile_deg = hfov / dp.levels[-1][1]
    bins = [(0, 10), (10, 20), (20, 40), (40, 70), (70, 110), (110, 151)]
    out: dict[str, Any] = {"heldout_frames": dp.n_holdout, "coarse_tile_deg": tile_deg, "paths": {}}
    for name, st in stats.items():
        by_d = {}
        for lo, hi in bins:
            e = [r["err_deg"] for r in st["rows"] if lo <= r["distance"] < hi]
            if e:
                by_d[f"{lo}-{hi}m"] = {"n": len(e), "mean_err_deg": float(np.mean(e)),
                                       "within_one_coarse_tile": float(np.mean([x <= tile_deg for x in e]))}
        out["paths"][name] = {
            "fine_tile_accuracy": st["ok"] / max(st["n"], 1), "target_tile_recall": st["tok"] / max(st["tn"], 1),
            "target_tiles": st["tn"], "bearing_by_distance": by_d,
            "mean_err_deg": float(np.mean([r["err_deg"] for r in st["rows"]])) if st["rows"] else None,
            "median_ms_per_frame": float(np.median(st["ms"])) if st["ms"] else None,
        }
        p = out["paths"][name]
        log(f"held-out {name}: fine-tile accuracy {p['fine_tile_accuracy']:.3f}, target-tile recall "
            f"{p['target_tile_recall']:.3f}, mean bearing error {p['mean_err_deg']}")
    return out


def run(out_dir: Path, dp: DataParams, tp: ClipTrainParams, cache: Path | None = None, log: Any = print
        ) -> dict[str, Any]:
    """Data (or cached tiles), training, save as an HF checkpoint in out_dir, held-out report."""
    import torch
    from transformers import CLIPTokenizer

    torch.set_num_threads(tp.threads)
    out_dir.mkdir(parents=True, exist_ok=True)
    data = training_data(dp, tp.arch.image_size, cache, log)
    tiles, captions = data.tiles, data.captions
    merges = caption_merges([c for cs in captions for c in cs])
    vocab_size = write_tokenizer(out_dir, merges)  # the tokenizer it trains with is the one it ships with
    tokenizer = CLIPTokenizer.from_pretrained(str(out_dir), local_files_only=True)
    t1 = time.time()
    model, history = train(tiles, data.labels, captions, tokenizer, vocab_size, tp, log)
    t_train = time.time() - t1
    meta = {"format": "ezreal-clip-vit-v1", "class_names": list(data.class_names), "captions": captions,
            "background_captions": [cs[0] for cs in captions], "data": asdict(dp), "train": asdict(tp),
            "tiles": len(tiles), "command": train_command(dp, tp)}
    save(out_dir, model, merges, tp.arch, meta)
    write_history(history, out_dir, "clip-vit training")
    report = evaluate(out_dir, dp, data.kinds, data.hfov, tp.dense_scales, log)
    weights = sum(p.stat().st_size for p in out_dir.glob("*.safetensors"))
    report.update(data_seconds=round(data.seconds, 1), train_seconds=round(t_train, 1), tiles=len(tiles),
                  final_loss=history[-1]["loss"], weights_bytes=weights,
                  parameters=int(sum(p.numel() for p in model.parameters())), command=meta["command"])
    (out_dir / "heldout.json").write_text(json.dumps(report, indent=2))
    return report


def train_command(dp: DataParams, tp: ClipTrainParams) -> str:
    """The `ezreal perception train --arch clip-vit` line that reproduces this run (data options
    that differ from the defaults included)."""
    extra = "".join(f" {flag}" for flag in data_flags(dp))
    return (f"ezreal perception train --arch clip-vit --seed {dp.seed} --frames {dp.n_frames} "
            f"--holdout {dp.n_holdout} --epochs {tp.epochs} --threads {tp.threads}{extra}")
