"""`ezreal perception train --arch clip-vit`: a transformers CLIPModel trained on sim tiles, saved so
that hf:<folder> loads it like a downloaded checkpoint. Tiny data and model: mechanics, not accuracy."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from transformers import CLIPTokenizer

from ezreal.cli import main
from ezreal.training.clip import ClipArch, ClipTrainParams, caption_merges, train
from services.perception.config import load
from services.perception.encoders import make_encoder
from services.perception.encoders.hf_local import write_tokenizer
from shared.config import load_config

TINY = ClipArch(image_size=16, patch_size=8, vision_width=16, vision_layers=1, vision_heads=2, text_width=16,
                text_layers=1, text_heads=2, projection_dim=8)


def test_caption_merges_make_every_training_word_one_token(tmp_path):
    merges = caption_merges(["a red water tower", "water tank"])
    assert merges[:3] == ("r e", "re d</w>", "w a") and "towe r</w>" in merges
    write_tokenizer(tmp_path, merges)
    tok = CLIPTokenizer.from_pretrained(str(tmp_path), local_files_only=True)
    assert tok.convert_ids_to_tokens(tok("the red water tower")["input_ids"])[1:-1] == [
        "t", "h", "e</w>", "red</w>", "water</w>", "tower</w>"]  # "the" was not a training word here
    assert len(tok("a purple elephant")["input_ids"]) > 5  # unseen words still encode, letter by letter


def _toy_data(n: int = 64) -> tuple[np.ndarray, np.ndarray, list[list[str]]]:
    rng = np.random.default_rng(0)
    tiles = np.zeros((n, 16, 16, 3), np.uint8)
    cls = np.arange(n) % 2
    tiles[cls == 0] = (200, 30, 30)
    tiles[cls == 1] = (30, 30, 200)
    tiles = np.clip(tiles + rng.integers(0, 30, tiles.shape), 0, 255).astype(np.uint8)
    labels = np.eye(2, dtype=np.float32)[cls]
    return tiles, labels, [["a red thing", "red"], ["a blue thing", "blue"]]


def test_training_is_reproducible_and_learns_the_toy_classes(tmp_path):
    tiles, labels, captions = _toy_data()
    merges = caption_merges([c for cs in captions for c in cs])
    n_vocab = write_tokenizer(tmp_path, merges)
    tok = CLIPTokenizer.from_pretrained(str(tmp_path), local_files_only=True)
    tp = ClipTrainParams(epochs=8, batch=16, lr=3e-3, seed=3, arch=TINY)
    a, hist = train(tiles, labels, captions, tok, n_vocab, tp, log=lambda *_: None)
    b, _ = train(tiles, labels, captions, tok, n_vocab, tp, log=lambda *_: None)
    for (k, va), vb in zip(a.state_dict().items(), b.state_dict().values(), strict=True):
        assert torch.equal(va, vb), k
    assert hist[-1]["loss"] < hist[0]["loss"] and hist[-1]["train_acc"] == 1.0


@pytest.mark.timeout(240)
def test_train_command_writes_a_checkpoint_hf_loads(tmp_path, capsys, monkeypatch):
    import ezreal.training.clip as tc

    monkeypatch.setattr(tc, "ClipTrainParams", lambda **kw: ClipTrainParams(**kw, arch=TINY, dense_scales=(0.5,)))
    out = tmp_path / "clip"
    assert main(["perception", "train", "--arch", "clip-vit", "--frames", "2", "--holdout", "2", "--epochs", "1",
                 "--out", str(out)]) == 0
    capsys.readouterr()
    for f in ("config.json", "model.safetensors", "vocab.json", "merges.txt", "preprocessor_config.json",
              "heldout.json", "training.csv", "loss.png"):
        assert (out / f).is_file(), f
    report = json.loads((out / "heldout.json").read_text())
    assert set(report["paths"]) == {"tiles", "dense@0.5"} and report["weights_bytes"] > 0
    pc = load(load_config())
    enc = make_encoder(f"hf:{out}", pc)  # the path a downloaded checkpoint takes
    assert enc.image_size == 16 and enc.encode_text("a red water tower").shape == (8,)
    dense = make_encoder(f"hf:{out}", pc.model_copy(update={"impl": "dense"}))
    assert dense.name.endswith("#dense")
    assert main(["perception", "train", "--arch", "clip-vit", "--pool", "avgmax", "--out", str(out)]) == 2
    assert "--arch compact" in capsys.readouterr().err
