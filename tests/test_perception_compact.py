"""The shipped compact encoder on held-out simulator renders, and `ezreal perceive` on sim snapshots.

Held-out = seeds the training and calibration never used (900_000+). Stated bound: at 50 m every
frame's bearing error is within one coarse tile (hfov / 3 = 25 deg for the simulator's camera) and
the mean error is at most 13 deg (half a coarse tile plus a margin: the anchor is the right tile).
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

sim = pytest.importorskip("services.base_driver.sim")
if not hasattr(sim, "Simulator"):
    pytest.skip("the simulator is not built in this checkout", allow_module_level=True)

from services.perception.config import load  # noqa: E402
from services.perception.encoders import make_encoder  # noqa: E402
from services.perception.pipeline import Options, Pipeline  # noqa: E402
from shared.config import REPO_ROOT, load_config  # noqa: E402

WEIGHTS = REPO_ROOT / "services/perception/weights/compact.pt"
HELDOUT = [("water_tower", 900_001, 12.0), ("library", 900_002, -18.0), ("radio_mast", 900_003, 25.0),
           ("statue", 900_004, -5.0)]


def _render(kind, seed, bearing, distance=50.0):
    cfg = sim.SimConfig()
    s = sim.Simulator(sim.snapshot_world(seed, kind, distance, bearing, cfg=cfg), cfg)
    try:
        fr = s.render(segmentation=True)
        return fr.rgb.copy(), fr.labels.copy(), s.truth(fr.labels), s.intrinsics
    finally:
        s.close()


def _truth_bearing(truth):
    b = truth["target_bearing_camera"] if isinstance(truth, dict) else truth.target_bearing_camera
    return math.degrees(b)


@pytest.fixture(scope="module")
def compact_pipeline():
    pc = load(load_config())
    return Pipeline(make_encoder("compact", pc), Options.from_config(pc, "compact"))


def test_compact_bearing_error_at_50m_on_heldout_renders(compact_pipeline):
    errs = []
    for kind, seed, bearing in HELDOUT:
        rgb, _, truth, K = _render(kind, seed, bearing)
        res = compact_pipeline.run(rgb, sim.TARGET_KINDS[kind].prompts[0], K)
        errs.append(abs(math.degrees(res.bearing_camera) - _truth_bearing(truth)))
    tile = math.degrees(K.hfov) / 3
    assert max(errs) <= tile, errs
    assert float(np.mean(errs)) <= 13.0, errs


@pytest.fixture(scope="module")
def snapshot_50m(tmp_path_factory):
    """A held-out `ezreal sim snapshot` folder: water tower at 50 m, 15 deg right."""
    from ezreal.cli import main

    out = tmp_path_factory.mktemp("snap50")
    assert main(["sim", "snapshot", "--seed", "900010", "--target", "water_tower", "--distance", "50",
                 "--bearing", "-15", "--out", str(out)]) == 0
    return out


@pytest.mark.parametrize("encoder", ["compact", "oracle"])
def test_perceive_on_a_50m_sim_snapshot_is_within_one_coarse_tile(snapshot_50m, capsys, encoder):
    from ezreal.cli import main

    capsys.readouterr()
    assert main(["perceive", str(snapshot_50m), "--encoder", encoder, "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["prompt"] == sim.TARGET_KINDS["water_tower"].prompts[0]
    assert out["truth"]["within_one_coarse_tile"], out["truth"]
    assert abs(out["truth"]["target_bearing_camera_deg"] + 15.0) < 1.0
    assert out["visibility"] != "occluded"


def test_avgmax_head_roundtrips_and_folds(tmp_path):
    import torch

    from services.perception.encoders.compact import (
        CompactCLIP,
        Vocabulary,
        fold_batchnorm,
        load_checkpoint,
        save_checkpoint,
    )

    torch.manual_seed(0)
    vocab = Vocabulary.build(["a statue", "the sky"])
    model = CompactCLIP(len(vocab.tokens), 16, (8, 8, 8), 8, pool="avgmax").eval()
    x = torch.randn(3, 3, 48, 48)
    want = model.encode_image(x)
    arch = {"input_size": 48, "dim": 16, "channels": [8, 8, 8], "word_dim": 8, "pool": "avgmax"}
    save_checkpoint(tmp_path / "c.pt", model, vocab, {"arch": arch})
    loaded, _, ck = load_checkpoint(tmp_path / "c.pt")
    assert ck["arch"]["pool"] == "avgmax"
    torch.testing.assert_close(fold_batchnorm(loaded).encode_image(x), want, atol=1e-5, rtol=1e-4)
    with pytest.raises(ValueError):
        CompactCLIP(4, pool="median")
