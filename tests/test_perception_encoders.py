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


def test_channels_last_training_computes_the_same_loss():
    """--channels-last only changes the tensors' layout: one epoch from one seed gives the NCHW run's
    loss to float rounding (weights are not compared: Adam's first steps move a near-zero gradient by
    ~lr whatever its rounding), and the reproducing command names the option."""
    from ezreal.training.compact import TrainParams, boosted, train, train_command
    from ezreal.training.renderer import DataParams

    rng = np.random.default_rng(1)
    tiles = rng.integers(0, 255, (64, 32, 32, 3), dtype=np.uint8)
    labels = boosted(rng.dirichlet(np.ones(3), 64).astype(np.float32), [2], 4.0)
    caps = [["the sky"], ["grass"], ["a red water tower"]]
    _, _, plain = train(tiles, labels, caps, TrainParams(epochs=1, batch=32, seed=5), log=lambda *_: None)
    model, _, nhwc = train(tiles, labels, caps, TrainParams(epochs=1, batch=32, seed=5, channels_last=True),
                           log=lambda *_: None)
    assert next(model.image.parameters()).is_contiguous(memory_format=torch.channels_last)
    assert nhwc[0]["loss"] == pytest.approx(plain[0]["loss"], rel=1e-4)
    assert train_command(DataParams(), TrainParams(channels_last=True)).endswith(" --channels-last")
    assert "--channels-last" not in train_command(DataParams(), TrainParams())


def test_compact_encoder_runs_channels_last_and_matches_the_plain_nchw_tower():
    """The encoder converts its tower and input to NHWC for speed; a wrong layout (a transposed
    input, a tower left NCHW fed NHWC strides) would change the embeddings, not just their speed."""
    from services.perception.encoders.compact import load_checkpoint
    from services.perception.encoders.preprocessing import Normalizer, TileBatcher

    weights = "services/perception/weights/compact.pt"
    enc = CompactEncoder(weights)
    assert next(enc.model.image.parameters()).is_contiguous(memory_format=torch.channels_last)
    rng = np.random.default_rng(3)
    image = rng.integers(0, 256, (480, 640, 3), dtype=np.uint8)
    image[100:300, 200:260] = (150, 90, 40)  # structure, so embeddings differ between tiles
    boxes = np.array([[0, 0, 53, 60], [200, 100, 253, 160], [160, 120, 480, 360]])
    got = enc.encode_tiles(image, boxes)
    model, _, meta = load_checkpoint(weights)
    size = int(meta["arch"]["input_size"])
    x = Normalizer(meta["mean"], meta["std"])(TileBatcher(size).cut(image, boxes))
    assert x.is_contiguous()  # the default layout stays plain NCHW for the other encoders
    with torch.inference_mode():
        want = fold_batchnorm(model.eval()).encode_image(x).numpy()
    np.testing.assert_allclose(got, want, atol=1e-5)
    assert np.abs(got[0] - got[1]).max() > 1e-3


def test_bench_perception_times_the_nchw_layout_beside_the_shipped_one(capsys):
    """The speed claim for channels-last is a ratio measured in one run, not a number from a note."""
    import json

    from ezreal.cli import main

    assert main(["bench", "perception", "--json", "--encoders", "compact,compact-nchw", "--frames", "2",
                 "--width", "320", "--height", "240"]) == 0
    out = json.loads(capsys.readouterr().out)
    nhwc, nchw = out["compact"], out["compact-nchw"]
    assert nhwc["tiles"] == nchw["tiles"] == 126
    assert nhwc["nhwc_vs_nchw"] == pytest.approx(nchw["ms_per_frame"] / nhwc["ms_per_frame"])


def test_bench_perception_times_a_candidate_named_by_set_and_fails_fast_on_a_missing_one(tmp_path, capsys):
    from ezreal.cli import main

    assert main(["bench", "perception", "--json", "--encoders", "compact", "--frames", "1", "--width", "320",
                 "--height", "240", "--set", f"perception.compact.weights={tmp_path / 'none.pt'}"]) == 2
    assert "none.pt" in capsys.readouterr().err


def test_bench_perception_times_glibc_default_malloc_in_a_child_and_both_resize_modes(capsys):
    """The allocator's effect is measured in one run: the untuned entry is a child process (malloc is
    chosen per process) timing the same weights; the resize modes' cutting is timed on the same tiles."""
    import json

    from ezreal.cli import main

    assert main(["bench", "perception", "--json", "--encoders", "compact,compact-glibc-default", "--frames", "2",
                 "--width", "320", "--height", "240"]) == 0
    out = json.loads(capsys.readouterr().out)
    tuned, default = out["compact"], out["compact-glibc-default"]
    assert default["malloc"] == "off (EZREAL_MALLOC_TUNING=0)" and default["tiles"] == tuned["tiles"] == 126
    assert out["machine"]["malloc"] in ("tuned", "not glibc: left as it is")
    assert tuned["tuned_vs_glibc_default"] == pytest.approx(default["ms_per_frame"] / tuned["ms_per_frame"])
    assert tuned["minor_faults_per_frame"] >= 0 and tuned["resize"] == "area"
    assert tuned["octave_vs_area_cut"] == pytest.approx(tuned["cut_area_ms"] / tuned["cut_octave_ms"])
