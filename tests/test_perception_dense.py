"""`--impl dense`: tiles pooled from one whole-frame pass of a tiny random CLIP built locally (no hub)."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from ezreal.cli import main
from services.perception.config import load
from services.perception.encoders.base import l2_normalize
from services.perception.encoders.dense import DenseHFEncoder
from services.perception.encoders.dense_pool import patch_grid, pool_weights
from services.perception.encoders.hf import HFEncoder
from services.perception.encoders.hf_local import build_random_clip
from services.perception.pipeline import Options, Pipeline
from services.perception.pyramid import PyramidSpec
from shared.config import ConfigError, load_config
from shared.geometry import CameraIntrinsics

# 192x128 at the tiny CLIP's 8 px patches is a 16x24 grid: every fine tile (8x12) is 2x2 whole patches.
H, W = 128, 192
RED_TILE = (3, 7)  # (row, col) of the fine tile painted red


@pytest.fixture(scope="module")
def tiny_clip(tmp_path_factory):
    return build_random_clip(tmp_path_factory.mktemp("tiny_clip_dense"))


def _scene() -> np.ndarray:
    img = np.random.default_rng(3).integers(90, 160, (H, W, 3), dtype=np.uint8)  # grey clutter
    r, c = RED_TILE
    th, tw = H // 8, W // 12
    img[r * th:(r + 1) * th, c * tw:(c + 1) * tw] = (220, 30, 30)
    return img


def test_pool_weights_are_area_shares_of_the_patches_a_tile_overlaps():
    grid = patch_grid(480, 640, 32)
    assert grid == (15, 20) and patch_grid(480, 640, 32, 2.0) == (30, 40)
    w = pool_weights(np.array([[0, 0, 64, 32], [16, 0, 48, 32]]), 480, 640, grid)
    assert w.shape == (2, 300)
    np.testing.assert_allclose(w.sum(axis=1), 1.0, rtol=1e-6)
    np.testing.assert_allclose(w[0, :2], [0.5, 0.5])                # two whole patches, equal share
    np.testing.assert_allclose(w[1, :2], [0.5, 0.5])                # half of each of two patches
    assert np.count_nonzero(w) == 4
    w3 = pool_weights(np.array([[0, 0, 48, 32]]), 480, 640, grid)  # 1.5 patches: 2/3 and 1/3
    np.testing.assert_allclose(w3[0, :2], [2 / 3, 1 / 3], rtol=1e-6)
    with pytest.raises(ValueError, match="covers no patch"):
        pool_weights(np.array([[10, 10, 10, 20]]), 480, 640, grid)


def test_dense_tiles_have_the_tile_path_shape_unit_norm_from_one_forward(tiny_clip, monkeypatch):
    dense, tiles = DenseHFEncoder(str(tiny_clip)), HFEncoder(str(tiny_clip))
    calls = []
    orig = dense.patch_embeddings
    monkeypatch.setattr(dense, "patch_embeddings", lambda x: calls.append(tuple(x.shape)) or orig(x))
    img = np.random.default_rng(0).integers(0, 255, (240, 320, 3), dtype=np.uint8)
    boxes, _ = PyramidSpec().flat_boxes(240, 320)
    e_dense, e_tiles = dense.encode_tiles(img, boxes), tiles.encode_tiles(img, boxes)
    assert e_dense.shape == e_tiles.shape == (126, dense.dim)
    np.testing.assert_allclose(np.linalg.norm(e_dense, axis=1), 1.0, atol=1e-5)
    assert calls == [(1, 3, 240, 320)]  # ONE forward over the whole frame at its native size
    assert dense.grid == (30, 40) and dense.timing["forward_ms"] > 0
    assert dense.name.endswith("#dense") and dense.describe()["last_block"] == "value"


@pytest.mark.parametrize("last_block", ["value", "tokens"])
def test_the_red_tile_gets_exactly_its_patches_and_scores_highest(tiny_clip, monkeypatch, last_block):
    enc = DenseHFEncoder(str(tiny_clip), last_block=last_block)
    img = _scene()
    pixels, grid = enc.preprocess_frame(img)
    assert grid == (16, 24)
    patches = enc.patch_embeddings(pixels).numpy()
    r, c = RED_TILE
    own = [(2 * r + i) * 24 + (2 * c + j) for i in (0, 1) for j in (0, 1)]  # its 2x2 patches, row-major
    boxes, slices = PyramidSpec().flat_boxes(H, W)
    emb = enc.encode_tiles(img, boxes)
    fine = emb[slices[0]].reshape(8, 12, -1)
    np.testing.assert_allclose(fine[r, c], l2_normalize(patches[own].mean(axis=0)), atol=1e-5)
    assert not np.allclose(fine[r, c], l2_normalize(patches[[i + 1 for i in own]].mean(axis=0)), atol=1e-3)

    # The "text" for red: what a frame that is all red gives, through the same dense path.
    red = np.zeros_like(img)
    red[:] = (220, 30, 30)
    text = l2_normalize(enc.patch_embeddings(enc.preprocess_frame(red)[0]).numpy().mean(axis=0))
    monkeypatch.setattr(enc, "encode_text", lambda prompt: text)
    res = Pipeline(enc, Options()).run(img, "the red thing", CameraIntrinsics.from_vfov(W, H, 60))
    assert np.unravel_index(np.argmax(res.raw[0]), (8, 12)) == RED_TILE
    assert res.anchor == (r // 4, c // 4)  # fusion and direction ran on the dense scores
    x0, y0, x1, y1 = res.target_boxes[0]
    assert (x0, y0) == (c * 16, r * 16) and (x1 - x0, y1 - y0) == (16, 16)


def test_impl_dense_is_for_hf_encoders_only(tiny_clip, tmp_path, capsys):
    pc = load(load_config()).model_copy(update={"impl": "dense"})
    assert Options.from_config(pc, f"hf:{tiny_clip}").pyramid
    for name in ("compact", "oracle"):
        with pytest.raises(ConfigError, match=r"perception\.impl"):
            Options.from_config(pc, name)
    assert main(["run", "perception", "--encoder", "compact", "--impl", "dense"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "perception.impl" in err and "'dense'" in err
    assert main(["run", "perception", "--impl", "sparse"]) == 2
    assert "--impl" in capsys.readouterr().err

    img = tmp_path / "frame.png"
    cv2.imwrite(str(img), _scene()[:, :, ::-1])
    assert main(["perceive", str(img), "--prompt", "a red water tower", "--encoder", f"hf:{tiny_clip}",
                 "--impl", "dense", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["impl"] == "dense" and out["encoder"].endswith("#dense")
    assert main(["perceive", str(img), "--prompt", "a red water tower", "--encoder", "oracle", "--impl", "dense"]) == 2
    assert "perception.impl" in capsys.readouterr().err


def test_dense_config_fails_fast_naming_the_field():
    with pytest.raises(ConfigError, match=r"perception\.dense\.scale"):
        load(load_config(overrides=["perception.dense.scale=0"]))
    with pytest.raises(ConfigError, match=r"perception\.dense\.last_block"):
        load(load_config(overrides=["perception.dense.last_block=cls"]))


def test_bench_perception_times_dense_beside_tiles_in_one_run(tiny_clip, capsys):
    assert main(["bench", "perception", "--json", "--encoders", "hf-vit-b32,hf-vit-b32-dense", "--hf-dir",
                 str(tiny_clip), "--hf-frames", "1", "--dense-frames", "1", "--width", "320", "--height", "240"]) == 0
    out = json.loads(capsys.readouterr().out)
    tiles, dense = out["hf-vit-b32"], out["hf-vit-b32-dense"]
    assert dense["impl"] == "dense" and dense["patch_grid"] == [30, 40] and dense["tiles"] == tiles["tiles"] == 126
    assert dense["dense_vs_tiles"] == pytest.approx(tiles["ms_per_frame"] / dense["ms_per_frame"])
    assert dense["frames_per_s"] > 0 and out["machine"]["gemm_gflops_1024"] > 0
