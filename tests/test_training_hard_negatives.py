"""Hard-negative mining for `ezreal perception train --hard-negatives` (ezreal/training/hard_negatives.py)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from ezreal.training.hard_negatives import (
    check_teacher,
    mine,
    teacher_checkpoint,
    with_repeats,
)
from ezreal.training.renderer import DataParams


def tiny_teacher(path, input_size=48, resize="area", seed=0):
    """A random compact checkpoint that knows the simulator's captions, saved as `train` saves one."""
    import torch

    from ezreal.training.compact import MEAN, STD, captions_by_class
    from ezreal.training.renderer import class_names, target_kinds
    from services.perception.encoders.compact import CompactCLIP, Vocabulary, save_checkpoint

    torch.manual_seed(seed)
    names = class_names()
    captions = captions_by_class(names, target_kinds())
    vocab = Vocabulary.build([c for cs in captions for c in cs])
    # 32-d words and embeddings: random captions far enough apart that none is dropped as the
    # prompt's synonym from the softmax's background (16-d ones sometimes all were)
    model = CompactCLIP(len(vocab.tokens), 32, (8, 8, 8), 32, pool="avgmax").eval()
    arch = {"input_size": input_size, "dim": 32, "channels": [8, 8, 8], "word_dim": 32, "pool": "avgmax",
            "resize": resize, "coords": "none"}
    meta = {"arch": arch, "mean": list(MEAN), "std": list(STD), "class_names": names, "captions": captions,
            "background_captions": [cs[0] for cs in captions if cs]}
    path.parent.mkdir(parents=True, exist_ok=True)
    save_checkpoint(path, model, vocab, meta)
    return path


def test_a_hard_negative_is_a_confident_tile_without_the_kind_and_no_twin_of_it():
    """Tile 0: scored high, the kind absent -> mined. Tile 1: scored high but it is the kind. Tile 2:
    scored high, kind absent, but a pixel twin (1 grey level off) of filled tile 1 -> kept out. Tile
    3: the kind absent, scored low. Kind 1 (column 1) has no filled tiles: its twins are none."""
    tiles = np.zeros((4, 6, 6, 3), np.uint8)
    tiles[0] = 200
    tiles[1] = 90
    tiles[2] = 91
    tiles[3] = 30
    labels = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.01, 0.0, 0.99], [0.0, 0.0, 1.0]])
    scores = np.array([[0.9, 0.1], [0.95, 0.1], [0.8, 0.7], [0.2, 0.1]])
    hard, counts = mine(scores, labels, tiles, [0, 1], min_score=0.5)
    # kind 0: tiles 0 and 2 scored >= 0.5 without it, 2 is a twin of tile 1; kind 1: tile 2 scored 0.7
    assert counts == [(2, 1, 1, 1), (1, 0, 1, 0)]
    np.testing.assert_array_equal(hard, [True, False, True, False])  # tile 2 is kind 1's hard negative
    hard0, _ = mine(scores[:, :1], labels, tiles, [0], min_score=0.5)
    np.testing.assert_array_equal(hard0, [True, False, False, False])
    # a twin bound of 0 keeps the twin: it is then mined like any other tile
    hard_all, counts = mine(scores[:, :1], labels, tiles, [0], min_score=0.5, twin_rms=0.0)
    assert counts == [(2, 0, 2, 1)] and hard_all.tolist() == [True, False, True, False]
    # a threshold no tile reaches mines nothing
    assert not mine(scores, labels, tiles, [0, 1], min_score=0.99)[0].any()


def test_repeats_append_the_hard_rows_and_keep_the_rest_in_place():
    a = np.arange(5) * 10
    b = np.arange(10).reshape(5, 2)
    hard = np.array([False, True, False, True, False])
    ra, rb, rn = with_repeats(hard, 2, a, b, None)
    assert ra.tolist() == [0, 10, 20, 30, 40, 10, 10, 30, 30]
    np.testing.assert_array_equal(rb[:5], b)
    np.testing.assert_array_equal(rb[5:], b[[1, 1, 3, 3]])
    assert rn is None


def test_a_teacher_is_a_checkpoint_or_its_folder_and_must_cut_tiles_as_the_student(tmp_path):
    ck = tiny_teacher(tmp_path / "w" / "compact.pt")
    assert teacher_checkpoint(tmp_path / "w") == ck == teacher_checkpoint(ck)
    with pytest.raises(FileNotFoundError, match="no compact checkpoint"):
        teacher_checkpoint(tmp_path / "nowhere")
    assert check_teacher(tmp_path / "w", 48, "area") == ck
    with pytest.raises(ValueError, match="48 px 'area', the student's 32 px 'area'"):
        check_teacher(ck, 32, "area")
    with pytest.raises(ValueError, match="the student's 48 px 'octave'"):
        check_teacher(ck, 48, "octave")
    (tmp_path / "junk.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(ValueError, match="not a compact checkpoint"):
        check_teacher(tmp_path / "junk.pt", 48, "area")


def test_encoding_cut_tiles_equals_encoding_them_from_the_frame(tmp_path):
    """The teacher scores the cached tiles (cut by the trainer) as it scores a frame's at run time."""
    from services.perception.encoders.compact import CompactEncoder

    enc = CompactEncoder(tiny_teacher(tmp_path / "c.pt"))
    rng = np.random.default_rng(0)
    frame = rng.integers(0, 255, (96, 128, 3), dtype=np.uint8)
    boxes = np.array([[0, 0, 64, 48], [64, 48, 128, 96], [10, 20, 42, 44]])
    want = enc.encode_tiles(frame, boxes)
    cut = enc.batcher.cut(frame, boxes).copy()
    np.testing.assert_allclose(enc.encode_cut(cut, batch=2), want, atol=1e-6)
    assert enc.encode_cut(cut[:0]).shape == (0, enc.dim)
    with pytest.raises(ValueError, match="its input is 48 px"):
        enc.encode_cut(np.zeros((2, 32, 32, 3), np.uint8))


def _fake_tiles(n=60, seed=1):
    """A stand-in for the rendered tile cache: random tiles, one-class histograms."""
    from ezreal.training.compact import TileSet
    from ezreal.training.renderer import class_names

    rng = np.random.default_rng(seed)
    tiles = rng.integers(0, 255, (n, 48, 48, 3), dtype=np.uint8)
    hists = np.zeros((n, len(class_names())), np.float32)
    hists[np.arange(n), rng.integers(0, len(class_names()), n)] = 1.0
    boxes = np.tile(np.array([[0, 0, 53, 60]], np.int32), (n, 1))
    return TileSet(tiles, hists, boxes, 480)


def test_training_data_adds_each_teachers_hard_negatives_repeated_and_says_so(tmp_path, monkeypatch):
    """The wiring: the tiles after the cache, their labels and boxes grow by repeat x the union of
    the teachers' hard negatives; the report names each teacher with its checksum; the cache's key
    and the tiles before the appended ones are those of a run without mining."""
    import ezreal.training.compact as tc
    from services.perception.encoders.compact import CompactEncoder

    ts = _fake_tiles()
    monkeypatch.setattr(tc, "training_tiles", lambda *a, **k: ts)
    a, b = tiny_teacher(tmp_path / "a.pt", seed=0), tiny_teacher(tmp_path / "b.pt", seed=1)
    plain = tc.training_data(DataParams(), 48, None, log=lambda *_: None)
    # a threshold each teacher reaches on some negatives: the median of its best negative scores
    kinds_idx = [plain.class_names.index(k) for k in plain.kinds]
    prompts = [plain.captions[c][0] for c in kinds_idx]
    best = []
    for t in (a, b):
        enc = CompactEncoder(t)
        emb = enc.encode_cut(ts.tiles)
        s = np.stack([enc.score(emb, p) for p in prompts], 1)
        s[plain.labels[:, kinds_idx] >= 0.05] = 0.0
        best.append(s.max(1))
    min_score = float(np.median(np.concatenate(best)))
    lines: list[str] = []
    dp = DataParams(hard_negatives=(str(a), str(tmp_path / "b.pt")), hard_negative_repeat=3,
                    hard_negative_min_score=min_score)
    data = tc.training_data(dp, 48, None, log=lines.append)
    want = (best[0] >= min_score) | (best[1] >= min_score)
    assert 0 < want.sum() < len(want)
    n = len(ts.tiles)
    assert len(data.tiles) == len(data.labels) == len(data.boxes) == n + 3 * int(want.sum())
    np.testing.assert_array_equal(data.tiles[:n], plain.tiles)
    np.testing.assert_array_equal(data.labels[:n], plain.labels)
    np.testing.assert_array_equal(data.tiles[n:], ts.tiles[np.repeat(np.flatnonzero(want), 3)])
    rep = data.hard_negatives
    assert [r["teacher"] for r in rep] == [str(a), str(b)] and all(len(r["sha256"]) == 64 for r in rep)
    assert rep[0]["new"] == rep[0]["hard"] and rep[0]["new"] + rep[1]["new"] == int(want.sum())
    assert sum(k["kept"] for k in rep[0]["kinds"]) >= rep[0]["hard"]  # a tile may be hard for two kinds
    assert any("hard negatives x3 added to 60 tiles" in line for line in lines)
    assert tc.cache_key(dp, 48, plain.kinds) == tc.cache_key(DataParams(), 48, plain.kinds)


def test_the_reproducing_command_names_the_teachers_and_non_default_mining():
    from ezreal.training.compact import TrainParams, train_command

    assert "--hard-negative" not in train_command(DataParams(hard_negative_repeat=9), TrainParams())
    cmd = train_command(DataParams(hard_negatives=("w/st", "w/sthn"), hard_negative_min_score=0.6), TrainParams())
    assert cmd.endswith(" --hard-negatives w/st --hard-negatives w/sthn --hard-negative-min-score 0.6")
    assert "--hard-negative-repeat" not in cmd


@pytest.mark.parametrize("bad, named", [
    (["--hard-negatives", "NOWHERE"], "--hard-negatives NOWHERE: no compact checkpoint"),
    (["--hard-negatives", "TEACHER", "--input-size", "32"], "the student's 32 px"),
    (["--hard-negatives", "TEACHER", "--hard-negative-repeat", "0"], "--hard-negative-repeat >= 1 (got 0)"),
    (["--hard-negatives", "TEACHER", "--hard-negative-min-score", "1.5"], "--hard-negative-min-score in (0, 1)"),
    (["--arch", "clip-vit", "--hard-negatives", "TEACHER"], "--hard-negatives are for --arch compact"),
])
def test_bad_hard_negative_options_fail_before_rendering(tmp_path, capsys, bad, named):
    from ezreal.cli import main

    teacher = tiny_teacher(tmp_path / "teacher" / "compact.pt")
    out = tmp_path / "out"
    args = [str(teacher.parent) if a == "TEACHER" else str(tmp_path / a) if a == "NOWHERE" else a for a in bad]
    size = [] if "clip-vit" in bad else ["--input-size", "48"]
    assert main(["perception", "train", *size, *args, "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert named.replace("NOWHERE", str(tmp_path / "NOWHERE")) in err, err
    assert not out.exists()


def test_the_checkpoint_and_report_record_the_mining(tmp_path, monkeypatch):
    """run() keeps the per-teacher report in the checkpoint's meta and heldout.json (the held-out
    evaluation itself is stubbed: it renders frames)."""
    import ezreal.training.compact as tc
    from services.perception.encoders.compact import load_checkpoint

    monkeypatch.setattr(tc, "training_tiles", lambda *a, **k: _fake_tiles(24))
    monkeypatch.setattr(tc, "evaluate", lambda *a, **k: {})
    teacher = tiny_teacher(tmp_path / "t.pt")
    dp = DataParams(hard_negatives=(str(teacher),), hard_negative_min_score=0.01)
    tp = tc.TrainParams(epochs=1, input_size=48, threads=1, pool="avgmax")
    report = tc.run(tmp_path / "out", dp, tp, log=lambda *_: None)
    saved = json.loads((tmp_path / "out" / "heldout.json").read_text())
    assert saved["hard_negatives"][0]["teacher"] == str(teacher) == report["hard_negatives"][0]["teacher"]
    assert f"--hard-negatives {teacher} --hard-negative-min-score 0.01" in saved["command"]
    meta = load_checkpoint(tmp_path / "out" / "compact.pt")[2]
    assert meta["train"]["hard_negatives"][0]["sha256"] == saved["hard_negatives"][0]["sha256"]
    assert saved["tiles"] == 24 + 4 * saved["hard_negatives"][0]["hard"]
