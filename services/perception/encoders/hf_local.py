"""Build a randomly initialised CLIP checkpoint in a local folder, fully offline.

Tests and the benchmark need the real `hf:` code path (CLIPModel.from_pretrained + CLIPTokenizer)
without a hub: this writes config + weights with save_pretrained and a minimal byte-level BPE
tokenizer (vocab.json holding the 256 byte symbols, with and without the end-of-word mark, plus a
few merges, and merges.txt). Speed does not depend on the weights, so a checkpoint with ViT-B/32's
shape measures the real cost of a frame; accuracy does, so none is claimed for these.
"""

from __future__ import annotations

import json
from pathlib import Path

VIT_B32 = dict(
    vision=dict(hidden_size=768, intermediate_size=3072, num_hidden_layers=12, num_attention_heads=12,
                image_size=224, patch_size=32),
    text=dict(hidden_size=512, intermediate_size=2048, num_hidden_layers=12, num_attention_heads=8),
    projection_dim=512,
)
TINY = dict(
    vision=dict(hidden_size=32, intermediate_size=64, num_hidden_layers=2, num_attention_heads=2,
                image_size=32, patch_size=8),
    text=dict(hidden_size=32, intermediate_size=64, num_hidden_layers=2, num_attention_heads=2),
    projection_dim=16,
)


def _bytes_to_unicode() -> dict[int, str]:
    """GPT-2/CLIP's reversible byte -> printable-unicode map (the BPE alphabet)."""
    bs = list(range(ord("!"), ord("~") + 1)) + list(range(ord("¡"), ord("¬") + 1)) + list(range(ord("®"), ord("ÿ") + 1))
    cs = bs[:]
    n = 0
    for b in range(256):
        if b not in bs:
            bs.append(b)
            cs.append(256 + n)
            n += 1
    return dict(zip(bs, [chr(c) for c in cs], strict=True))


def write_tokenizer(folder: Path, merges: tuple[str, ...] = ("t h", "th e</w>", "e r</w>")) -> int:
    """Write vocab.json + merges.txt (+ tokenizer/special tokens config); returns the vocab size."""
    symbols = list(_bytes_to_unicode().values())
    vocab_list = symbols + [s + "</w>" for s in symbols]
    for m in merges:
        vocab_list.append(m.replace(" ", ""))
    vocab_list += ["<|startoftext|>", "<|endoftext|>"]
    vocab = {tok: i for i, tok in enumerate(dict.fromkeys(vocab_list))}
    (folder / "vocab.json").write_text(json.dumps(vocab))
    (folder / "merges.txt").write_text("#version: 0.2\n" + "\n".join(merges) + "\n")
    (folder / "tokenizer_config.json").write_text(json.dumps({
        "model_max_length": 77, "bos_token": "<|startoftext|>", "eos_token": "<|endoftext|>",
        "unk_token": "<|endoftext|>", "pad_token": "<|endoftext|>", "tokenizer_class": "CLIPTokenizer",
    }))
    return len(vocab)


def build_random_clip(folder: str | Path, shape: dict | None = None, seed: int = 0) -> Path:
    """Save a random CLIP (config `shape`: TINY by default, or VIT_B32) + tokenizer into `folder`."""
    import torch
    from transformers import CLIPConfig, CLIPModel

    shape = shape or TINY
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    vocab_size = write_tokenizer(folder)
    torch.manual_seed(seed)
    text = dict(shape["text"], vocab_size=vocab_size, max_position_embeddings=77,
                bos_token_id=vocab_size - 2, eos_token_id=vocab_size - 1, pad_token_id=vocab_size - 1)
    cfg = CLIPConfig(text_config=text, vision_config=dict(shape["vision"]), projection_dim=shape["projection_dim"])
    CLIPModel(cfg).eval().save_pretrained(folder)
    return folder
