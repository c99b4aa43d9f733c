"""Tile cutting (encoders/preprocessing.py): the two resize modes, and that a checkpoint's mode is the
one its encoder feeds it."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from services.perception.encoders.preprocessing import TileBatcher
from services.perception.pyramid import PyramidSpec


def _smooth_image(seed: int = 0) -> np.ndarray:
    import cv2

    noise = np.random.default_rng(seed).integers(0, 256, (480, 640, 3), dtype=np.uint8)
    return cv2.GaussianBlur(noise, (0, 0), 4)


def test_octave_tiles_match_area_tiles_on_a_smooth_image():
    """Both modes cut the same places: a misplaced octave tile (corners not scaled to its octave, the
    wrong octave) differs from the area tile by far more than rounding on a smooth image."""
    boxes, _ = PyramidSpec().flat_boxes(480, 640)
    img = _smooth_image()
    area = TileBatcher(48).cut(img, boxes).astype(np.float64)
    octave = TileBatcher(48, "octave").cut(img, boxes).astype(np.float64)
    assert area.shape == octave.shape == (126, 48, 48, 3)
    per_tile = np.abs(area - octave).mean(axis=(1, 2, 3))
    assert per_tile.max() < 1.5, per_tile.max()
    # a tile cut one fine-tile step off is far more different: the check can fail
    shifted = TileBatcher(48, "octave").cut(img, boxes + np.array([53, 0, 53, 0])).astype(np.float64)
    assert np.abs(area[:11] - shifted[:11]).mean() > 5 * per_tile[:11].mean()


def test_octave_mode_antialiases_a_coarse_tile_like_area():
    """A 1-px checkerboard shrunk 5x: box filtering (area, or octave's halvings) gives flat grey; a
    bilinear shrink straight from the full frame would sample it and keep stripes."""
    yy, xx = np.mgrid[0:480, 0:640]
    board = (((yy + xx) % 2) * 255).astype(np.uint8)
    img = np.repeat(board[:, :, None], 3, axis=2)
    box = np.array([[0, 0, 240, 240]])
    for mode in ("area", "octave"):
        tile = TileBatcher(48, mode).cut(img, box)[0].astype(np.float64)
        assert abs(tile.mean() - 127.5) < 3 and tile.std() < 10, (mode, tile.mean(), tile.std())


def test_octave_mode_handles_growing_and_odd_tiles():
    """Tiles smaller than the input are enlarged bilinearly (octave 0), odd frame sizes and tiles at
    the frame's edge stay inside it."""
    img = _smooth_image(1)[:479, :637]
    boxes = np.array([[0, 0, 20, 30], [600, 440, 637, 479], [1, 3, 637, 479], [300, 200, 301, 201]])
    out = TileBatcher(32, "octave").cut(img, boxes)
    assert out.shape == (4, 32, 32, 3)
    np.testing.assert_array_equal(out[3], np.broadcast_to(img[200, 300], (32, 32, 3)))
    ref = TileBatcher(32).cut(img, boxes[:1])
    assert np.abs(out[0].astype(int) - ref[0].astype(int)).max() <= 1  # both bilinear when growing


def test_unknown_resize_mode_is_rejected():
    with pytest.raises(ValueError, match="octave"):
        TileBatcher(48, "nearest")


def test_checkpoint_resize_mode_reaches_the_encoder(tmp_path):
    """A model trained on octave tiles must be fed octave tiles at run time (arch.resize); a
    checkpoint written before the option has none and keeps area."""
    from ezreal.training.compact import MEAN, STD
    from services.perception.encoders.compact import CompactCLIP, CompactEncoder, Vocabulary, save_checkpoint

    torch.manual_seed(0)
    vocab = Vocabulary.build(["the sky", "a red water tower"])
    model = CompactCLIP(len(vocab.tokens)).eval()
    arch = {"input_size": 32, "dim": 64, "channels": [24, 48, 96], "word_dim": 64, "pool": "avg"}
    common = {"mean": list(MEAN), "std": list(STD), "class_names": ["sky", "water_tower"],
              "captions": [["the sky"], ["a red water tower"]], "background_captions": ["the sky"]}
    save_checkpoint(tmp_path / "old.pt", model, vocab, {"arch": arch, **common})
    save_checkpoint(tmp_path / "octave.pt", model, vocab, {"arch": {**arch, "resize": "octave"}, **common})
    old, new = CompactEncoder(tmp_path / "old.pt"), CompactEncoder(tmp_path / "octave.pt")
    assert (old.resize, old.batcher.resize) == ("area", "area")
    assert (new.resize, new.batcher.resize, new.describe()["resize"]) == ("octave", "octave", "octave")
    img = np.random.default_rng(2).integers(0, 256, (480, 640, 3), dtype=np.uint8)
    boxes = np.array([[0, 0, 213, 240]])  # a coarse tile of noise: the two modes' pixels differ
    assert np.abs(old.encode_tiles(img, boxes) - new.encode_tiles(img, boxes)).max() > 1e-4


def test_train_command_names_a_non_default_resize():
    from ezreal.training.compact import TrainParams, train_command
    from ezreal.training.renderer import DataParams

    assert train_command(DataParams(), TrainParams(resize="octave")).endswith(" --resize octave")
    assert "--resize" not in train_command(DataParams(), TrainParams())
