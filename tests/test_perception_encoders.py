"""Encoder pieces that need no simulator: compact model plumbing, score modes, the shipped checkpoint."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from services.perception.encoders.base import Encoder
from services.perception.encoders.compact import CompactCLIP, CompactEncoder, Vocabulary, fold_batchnorm
from shared.config import REPO_ROOT

WEIGHTS = REPO_ROOT / "services/perception/weights/compact.pt"


def test_batchnorm_folding_is_exact():
    torch.manual_seed(0)
    m = CompactCLIP(10)
    for mod in m.modules():  # non-trivial running statistics
        if isinstance(mod, torch.nn.BatchNorm2d):
            mod.running_mean.uniform_(-0.5, 0.5)
            mod.running_var.uniform_(0.5, 2.0)
            mod.weight.data.uniform_(0.5, 1.5)
    m.eval()
    x = torch.randn(8, 3, 32, 32)
    with torch.inference_mode():
        a = m.encode_image(x)
        b = fold_batchnorm(m).encode_image(x)
    torch.testing.assert_close(a, b, atol=1e-5, rtol=1e-5)


class _Toy(Encoder):
    """Fixed 2-d embeddings: tiles along x are 'target', along y 'background'."""

    def __init__(self, mode):
        super().__init__()
        self.score_mode, self.logit_scale, self.background = mode, 10.0, ["bg", "target synonym"]

    def encode_tiles(self, image, boxes, aux=None):
        return np.array([[1.0, 0.0], [0.0, 1.0], [-1.0, 0.0]], np.float32)

    def _encode_texts(self, texts):
        table = {"target": [1.0, 0.0], "target synonym": [0.99, 0.141], "bg": [0.0, 1.0]}
        return np.array([table[t] for t in texts], np.float32)


def test_score_modes_are_non_negative_and_synonyms_do_not_compete():
    emb = _Toy("cosine").encode_tiles(None, None)
    assert _Toy("cosine").score(emb, "target").tolist() == pytest.approx([1.0, 0.0, -1.0])
    assert _Toy("shifted").score(emb, "target").tolist() == pytest.approx([1.0, 0.5, 0.0])
    soft = _Toy("softmax").score(emb, "target")
    # only "bg" competes (the synonym is within bg_exclude_cos): p = e^10 / (e^10 + e^0)
    assert soft[0] == pytest.approx(1 / (1 + np.exp(-10.0))) and (soft >= 0).all() and (soft <= 1).all()
    assert soft[1] < 0.01


def test_vocabulary_rejects_prompts_without_known_words():
    v = Vocabulary.build(["a red water tower", "the sky"])
    _ids, offs, unknown = v.encode(["the tower", "zebra crossing"])
    assert unknown == [1] and len(offs) == 2


@pytest.mark.skipif(not WEIGHTS.is_file(), reason="no shipped compact weights")
def test_shipped_compact_checkpoint_is_small_fast_shaped_and_rejects_unknown_words():
    assert WEIGHTS.stat().st_size <= 20 * 1024 * 1024
    enc = CompactEncoder(WEIGHTS)
    img = np.random.default_rng(0).integers(0, 255, (480, 640, 3), dtype=np.uint8)
    from services.perception.pyramid import PyramidSpec

    boxes, _ = PyramidSpec().flat_boxes(480, 640)
    emb = enc.encode_tiles(img, boxes)
    assert emb.shape == (126, enc.dim)
    np.testing.assert_allclose(np.linalg.norm(emb, axis=1), 1.0, atol=1e-5)
    s = enc.score(emb, "a red water tower")
    assert ((s >= 0) & (s <= 1)).all()
    with pytest.raises(ValueError, match="vocabulary"):
        enc.encode_text("zebra crossing")


def test_training_is_reproducible_from_its_seed():
    from ezreal.training.compact import TrainParams, boosted, train

    rng = np.random.default_rng(0)
    tiles = rng.integers(0, 255, (96, 32, 32, 3), dtype=np.uint8)
    hist = rng.dirichlet(np.ones(3), 96).astype(np.float32)
    labels = boosted(hist, [2], 4.0)
    np.testing.assert_allclose(labels.sum(1), 1.0, atol=1e-5)
    caps = [["the sky", "sky"], ["grass"], ["a red water tower", "the water tower"]]
    tp = TrainParams(epochs=1, batch=32, seed=3)
    a, _, ha = train(tiles, labels, caps, tp, log=lambda *_: None)
    b, _, hb = train(tiles, labels, caps, tp, log=lambda *_: None)
    assert ha[0]["loss"] == hb[0]["loss"]
    for (k, va), vb in zip(a.state_dict().items(), b.state_dict().values(), strict=True):
        assert torch.equal(va, vb), k
