"""The compact tower's optional row plane ("row" coords): what the plane holds, that a checkpoint
trained with it is fed it at run time, and that training refuses to run without the tiles' boxes."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from services.perception.encoders.compact import (
    CompactCLIP,
    CompactEncoder,
    Vocabulary,
    fold_batchnorm,
    load_checkpoint,
    save_checkpoint,
)
from services.perception.encoders.preprocessing import Normalizer, TileBatcher, row_plane


def test_row_plane_holds_each_sampled_frame_row_scaled_to_minus_one_one():
    boxes = np.array([[0, 0, 640, 480], [100, 0, 153, 60], [400, 420, 453, 480], [0, 180, 53, 300]])
    p = row_plane(boxes, 480, 4).numpy()
    assert p.shape == (4, 1, 4, 4) and p.dtype == np.float32
    np.testing.assert_allclose(p[0, 0, :, 0], [-0.75, -0.25, 0.25, 0.75], atol=1e-6)  # the whole frame, row centres
    np.testing.assert_allclose(p[1, 0, :, 0], (np.array([7.5, 22.5, 37.5, 52.5]) / 240) - 1, atol=1e-6)  # top strip
    assert p[2].min() > 0.74  # a tile at the bottom: all below the horizon
    np.testing.assert_allclose(p[3, 0, :, 0], [-0.1875, -0.0625, 0.0625, 0.1875], atol=1e-6)  # straddles the horizon
    assert np.all(p == p[:, :, :, :1])  # constant along each row: the column carries nothing


def _checkpoint(tmp_path, coords: str) -> tuple:
    torch.manual_seed(0)
    captions = ["a statue", "the sky"]
    vocab = Vocabulary.build(captions)
    model = CompactCLIP(len(vocab.tokens), 16, (8, 8, 8), 8, pool="avgmax",
                        in_channels=4 if coords == "row" else 3).eval()
    arch = {"input_size": 16, "dim": 16, "channels": [8, 8, 8], "word_dim": 8, "pool": "avgmax", "coords": coords}
    meta = {"arch": arch, "mean": [0.5] * 3, "std": [0.25] * 3, "background_captions": ["the sky"],
            "captions": [["a statue"], ["the sky"]], "class_names": ["statue", "sky"]}
    save_checkpoint(tmp_path / "c.pt", model, vocab, meta)
    return tmp_path / "c.pt", model, meta


def _striped_image() -> np.ndarray:
    """The same texture repeated down the frame: two tiles at different rows hold equal pixels."""
    rng = np.random.default_rng(0)
    band = rng.integers(0, 255, (60, 640, 3), dtype=np.uint8)
    return np.concatenate([band] * 8)


def test_a_row_checkpoint_is_fed_the_plane_of_where_each_tile_was_cut(tmp_path):
    path, model, meta = _checkpoint(tmp_path, "row")
    enc = CompactEncoder(path)
    assert enc.model.image[0][0].in_channels == 4
    image = _striped_image()
    boxes = np.array([[0, 0, 64, 60], [0, 420, 64, 480]])  # equal pixels, top and bottom of the frame
    got = enc.encode_tiles(image, boxes)
    x = Normalizer(meta["mean"], meta["std"])(TileBatcher(16).cut(image, boxes).copy())
    with torch.no_grad():
        want = fold_batchnorm(model).encode_image(torch.cat([x, row_plane(boxes, 480, 16)], 1)).numpy()
    np.testing.assert_allclose(got, want, atol=1e-5)
    assert np.abs(got[0] - got[1]).max() > 1e-3  # the tower sees where each tile stands


def test_an_rgb_checkpoint_cannot_tell_equal_tiles_at_different_rows(tmp_path):
    path, _, _ = _checkpoint(tmp_path, "none")
    enc = CompactEncoder(path)
    got = enc.encode_tiles(_striped_image(), np.array([[0, 0, 64, 60], [0, 420, 64, 480]]))
    np.testing.assert_allclose(got[0], got[1], atol=1e-6)


def test_an_unknown_coords_in_a_checkpoint_is_refused_naming_it(tmp_path):
    path, _, _ = _checkpoint(tmp_path, "none")
    ck = torch.load(path, weights_only=True)
    ck["arch"]["coords"] = "column"
    torch.save(ck, path)
    with pytest.raises(RuntimeError, match=r"arch\.coords 'column'"):
        load_checkpoint(path)


def test_training_with_the_row_plane_needs_every_tiles_box():
    from ezreal.training.compact import TrainParams, train

    tiles = np.zeros((4, 16, 16, 3), np.uint8)
    labels = np.full((4, 2), 0.5, np.float32)
    tp = TrainParams(epochs=1, batch=2, input_size=16, dim=8, channels=(4, 4, 4), word_dim=4, coords="row")
    with pytest.raises(ValueError, match="box"):
        train(tiles, labels, [["a statue"], ["the sky"]], tp, log=lambda _: None)
    with pytest.raises(ValueError, match="box"):
        train(tiles, labels, [["a statue"], ["the sky"]], tp, log=lambda _: None, boxes=np.zeros((3, 4)),
              image_height=480)
    boxes = np.array([[0, 0, 16, 16], [0, 100, 16, 116], [0, 200, 16, 216], [0, 300, 16, 316]])
    model, _, history = train(tiles, labels, [["a statue"], ["the sky"]], tp, log=lambda _: None, boxes=boxes,
                              image_height=480)
    assert model.image[0][0].in_channels == 4 and len(history) == 1
    with pytest.raises(ValueError, match="coords 'diagonal'"):
        train(tiles, labels, [["a statue"], ["the sky"]], TrainParams(epochs=1, coords="diagonal"),
              log=lambda _: None)


def test_a_tile_cache_without_boxes_is_rendered_again_only_when_the_plane_needs_them(tmp_path, monkeypatch):
    from ezreal.training import compact
    from ezreal.training.renderer import DataParams

    rendered = []

    def fake_render(item):
        rendered.append(item)
        rng = np.random.default_rng(item)
        return {"rgb": rng.integers(0, 255, (96, 128, 3), dtype=np.uint8),
                "labels": rng.integers(0, 3, (96, 128), dtype=np.int32)}

    monkeypatch.setattr(compact, "frame_plan", lambda *a: [0, 1])
    monkeypatch.setattr(compact, "render", fake_render)
    monkeypatch.setattr(compact, "class_names", lambda: ["sky", "ground", "statue"])
    dp = DataParams(random_boxes=3)
    first = compact.training_tiles(dp, 16, ["statue"], 90.0, tmp_path, log=lambda _: None, need_boxes=True)
    assert len(rendered) == 2 and first.image_height == 96 and len(first.boxes) == len(first.tiles)
    # the boxes are where the tiles were cut: cutting frame 0's again gives the same pixels
    n = len(first.tiles) // 2
    np.testing.assert_array_equal(TileBatcher(16).cut(fake_render(0)["rgb"], first.boxes[:n]), first.tiles[:n])
    rendered.pop()
    again = compact.training_tiles(dp, 16, ["statue"], 90.0, tmp_path, log=lambda _: None, need_boxes=True)
    assert len(rendered) == 2  # loaded, boxes and all
    np.testing.assert_array_equal(again.boxes, first.boxes)
    # a cache written before boxes were kept: fine for RGB training, rendered again for the plane
    np.savez(tmp_path / "train.npz", tiles=first.tiles, hists=first.hists)
    old = compact.training_tiles(dp, 16, ["statue"], 90.0, tmp_path, log=lambda _: None)
    assert len(rendered) == 2 and old.boxes is None
    fresh = compact.training_tiles(dp, 16, ["statue"], 90.0, tmp_path, log=lambda _: None, need_boxes=True)
    assert len(rendered) == 4
    np.testing.assert_array_equal(fresh.boxes, first.boxes)
    np.testing.assert_array_equal(fresh.tiles, first.tiles)
