"""The hf: backend on a tiny randomly initialised CLIP checkpoint saved to a temp folder (no network)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from services.perception.encoders.hf import HFEncoder
from services.perception.encoders.hf_local import build_random_clip
from services.perception.encoders.preprocessing import Normalizer, TileBatcher
from services.perception.pipeline import Options, Pipeline
from services.perception.pyramid import PyramidSpec
from shared.geometry import CameraIntrinsics


@pytest.fixture(scope="module")
def tiny_clip(tmp_path_factory):
    return build_random_clip(tmp_path_factory.mktemp("tiny_clip"))


def test_hf_encoder_batches_all_tiles_and_returns_unit_vectors(tiny_clip, monkeypatch):
    enc = HFEncoder(str(tiny_clip))
    calls = []
    orig = enc.forward
    monkeypatch.setattr(enc, "forward", lambda x: calls.append(len(x)) or orig(x))
    img = np.random.default_rng(0).integers(0, 255, (480, 640, 3), dtype=np.uint8)
    boxes, _ = PyramidSpec().flat_boxes(480, 640)
    emb = enc.encode_tiles(img, boxes)
    assert calls == [126]  # ONE batched forward for the whole pyramid
    assert emb.shape == (126, enc.dim)
    np.testing.assert_allclose(np.linalg.norm(emb, axis=1), 1.0, atol=1e-5)
    t = enc.encode_text("a red water tower")
    assert t.shape == (enc.dim,) and enc.encode_text("a red water tower") is t  # cached
    assert enc.timing["forward_ms"] > 0


def test_hf_pipeline_end_to_end(tiny_clip):
    enc = HFEncoder(str(tiny_clip), score_mode="softmax", background=["a building", "the sky"])
    img = np.random.default_rng(1).integers(0, 255, (240, 320, 3), dtype=np.uint8)
    res = Pipeline(enc, Options()).run(img, "the water tower", CameraIntrinsics.from_vfov(320, 240, 60))
    assert [r.shape for r in res.raw] == [(8, 12), (4, 6), (2, 3)]
    assert all(((r >= 0) & (r <= 1)).all() for r in res.raw)  # softmax scores
    assert res.visibility in ("visible", "partial", "occluded")
    assert res.descriptor.shape == (enc.dim,)


def test_fused_normalisation_matches_the_textbook_formula():
    rng = np.random.default_rng(2)
    img = rng.integers(0, 255, (60, 80, 3), dtype=np.uint8)
    boxes = np.array([[0, 0, 40, 30], [40, 30, 80, 60]])
    mean, std = (0.48, 0.45, 0.40), (0.27, 0.26, 0.28)
    x = Normalizer(mean, std)(TileBatcher(16).cut(img, boxes))
    raw = TileBatcher(16).cut(img, boxes).astype(np.float32) / 255.0
    ref = ((raw - np.array(mean, np.float32)) / np.array(std, np.float32)).transpose(0, 3, 1, 2)
    torch.testing.assert_close(x, torch.from_numpy(ref), atol=1e-5, rtol=1e-5)


def test_missing_checkpoint_fails_clearly(tmp_path):
    with pytest.raises(RuntimeError, match="offline"):
        HFEncoder(str(tmp_path / "nope"))


@pytest.mark.parametrize("impl", ["pyramid", "dense"])
def test_a_folder_under_home_named_with_a_tilde_loads(tiny_clip, tmp_path, monkeypatch, impl):
    """Found in review: `hf:~/clip` passed check_name (which expands ~) but transformers was handed
    the literal "~/clip" and failed as an uncached hub name; the preprocessor_config.json lookup
    missed it too. The expanded folder is used for both."""
    import json
    import shutil

    from services.perception import config as pcfg
    from services.perception.encoders import check_name, make_encoder
    from shared.config import load_config

    monkeypatch.setenv("HOME", str(tmp_path))
    shutil.copytree(tiny_clip, tmp_path / "clip")
    mean, std = (0.5, 0.25, 0.125), (0.2, 0.3, 0.4)
    (tmp_path / "clip" / "preprocessor_config.json").write_text(json.dumps({"image_mean": mean, "image_std": std}))
    check_name("hf:~/clip")
    pc = pcfg.load(load_config(overrides=[f"perception.impl={impl}"]))
    enc = make_encoder("hf:~/clip", pc)
    assert enc.mean == mean and enc.std == std
    assert enc.name == ("hf:~/clip#dense" if impl == "dense" else "hf:~/clip")
    img = np.random.default_rng(3).integers(0, 255, (48, 64, 3), dtype=np.uint8)
    assert enc.encode_tiles(img, np.array([[0, 0, 32, 24]])).shape == (1, enc.dim)
