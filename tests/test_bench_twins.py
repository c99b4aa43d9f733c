"""`ezreal bench twins`: the pixel-twin core on hand cases, and the command end to end on three
rendered views (real simulator renders, the shipped compact weights)."""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest

from ezreal.eval import tile_twins
from ezreal.eval.tile_twins import filled_tiles, nearest_rms
from shared.config import REPO_ROOT

# --- the core -----------------------------------------------------------------------------------


def test_filled_tiles_counts_the_share_of_the_label():
    labels = np.zeros((4, 8), np.int64)
    labels[:, :3] = 7                       # tile 0 (x 0-4): 3 of 4 columns are class 7
    boxes = np.array([[0, 0, 4, 4], [4, 0, 8, 4], [0, 0, 3, 4]])
    assert filled_tiles(labels, boxes, 7, 0.75).tolist() == [True, False, True]
    assert filled_tiles(labels, boxes, 7, 0.9).tolist() == [False, False, True]
    with pytest.raises(ValueError, match="min_fraction"):
        filled_tiles(labels, boxes, 7, 0.0)


def test_nearest_rms_is_the_per_pixel_rms_to_the_closest_reference():
    refs = np.stack([np.full((2, 2, 3), v, np.uint8) for v in (0, 100, 200)])
    queries = np.stack([np.full((2, 2, 3), 90, np.uint8), np.full((2, 2, 3), 255, np.uint8)])
    d, i = nearest_rms(queries, refs)
    assert i.tolist() == [1, 2]
    assert d == pytest.approx([10.0, 55.0])
    half = queries.copy()
    half[1, 0] = 200                        # half the pixels 55 away, half 0: RMS 55 / sqrt(2)
    d, _ = nearest_rms(half[1:], refs)
    assert d[0] == pytest.approx(55.0 / np.sqrt(2.0))
    # no references at all (a kind with no filled tile) or no queries: inf / nothing, not a crash
    d, i = nearest_rms(queries, refs[:0])
    assert np.isinf(d).all() and i.tolist() == [-1, -1]
    assert nearest_rms(queries[:0], refs[:0])[0].shape == (0,)


def test_nearest_rms_skips_the_query_s_own_group():
    tiles = np.stack([np.full((1, 1, 3), v, np.uint8) for v in (10, 12, 50)])
    groups = np.array([0, 0, 1])            # tiles 0 and 1 come from one view
    d, i = nearest_rms(tiles, tiles, groups, groups)
    assert i.tolist() == [2, 2, 1]          # never itself, never its own view
    assert d == pytest.approx([40.0, 38.0, 38.0])
    d, i = nearest_rms(tiles[:2], tiles[:2], groups[:2], groups[:2])
    assert np.isinf(d).all() and i.tolist() == [-1, -1]   # no other view: no neighbour, said so
    with pytest.raises(ValueError, match="both"):
        nearest_rms(tiles, tiles, groups, None)
    with pytest.raises(ValueError, match="values per tile"):
        nearest_rms(tiles, np.zeros((2, 2, 2, 3), np.uint8))


def test_nearest_rms_in_chunks_equals_one_block(monkeypatch):
    rng = np.random.default_rng(0)
    q = rng.integers(0, 256, (37, 4, 4, 3), dtype=np.uint8)
    r = rng.integers(0, 256, (23, 4, 4, 3), dtype=np.uint8)
    gq, gr = rng.integers(0, 3, 37), rng.integers(0, 3, 23)
    whole = nearest_rms(q, r, gq, gr)
    monkeypatch.setattr(tile_twins, "CHUNK", 5)
    chunked = nearest_rms(q, r, gq, gr)
    assert np.array_equal(whole[1], chunked[1])
    assert np.allclose(whole[0], chunked[0])
    brute = np.sqrt(((q[:, None].astype(float) - r[None].astype(float)) ** 2).mean((2, 3, 4)))
    brute[gq[:, None] == gr[None, :]] = np.inf
    assert np.allclose(whole[0], brute.min(1))


def test_cut_tiles_survive_the_next_frame():
    """A TileBatcher reuses its buffer; tiles kept across frames must not turn into the last frame's
    (they did: every reference became the last view's tiles, and every twin distance that view's)."""
    from ezreal.bench.twins import cut_tiles
    from services.perception.encoders.preprocessing import TileBatcher

    batcher = TileBatcher(8)
    boxes = np.array([[0, 0, 16, 16], [16, 0, 32, 16]])
    first = cut_tiles(batcher, np.full((16, 32, 3), 10, np.uint8), boxes)
    second = cut_tiles(batcher, np.full((16, 32, 3), 200, np.uint8), boxes)   # as many boxes: same buffer
    assert (first == 10).all() and (second == 200).all()


# --- the command --------------------------------------------------------------------------------

try:
    from services.base_driver import sim
except ImportError:  # pragma: no cover - the simulator's extra is not installed
    sim = None
needs_sim = pytest.mark.skipif(sim is None or not hasattr(sim, "Simulator"), reason="no simulator in this checkout")
needs_compact = pytest.mark.skipif(not (REPO_ROOT / "services/perception/weights/compact.pt").is_file(),
                                   reason="the compact weights are not shipped in this checkout")


@needs_sim
@needs_compact
def test_twins_end_to_end_on_three_views(tmp_path, capsys):
    """Two library views give the references, one target-absent view (turned away, 10 m) the
    queries; a range.csv saying that view was detected is read back onto it."""
    from ezreal.cli import main

    run = tmp_path / "range.csv"
    with run.open("w", newline="") as f:
        w = csv.DictWriter(f, ["variant", "target", "distance_m", "view", "role", "detected"])
        w.writeheader()
        w.writerow({"variant": "full", "target": "library", "distance_m": "10.0", "view": "0", "role": "turned",
                    "detected": "True"})
    out = tmp_path / "twins"
    assert main(["bench", "twins", "--target", "library", "--views", "1", "--distances", "10",
                 "--reference-distances", "10,25", "--range-csv", str(run), "--out", str(out), "--json"]) == 0
    fig = json.loads(capsys.readouterr().out)
    assert fig["target"] == "library" and fig["references"] > 0
    assert fig["reference_own_rms_p10_p50_p90"][1] > 0.0 and fig["twin_rms"] == 2.0
    (cell,) = fig["cells"]
    assert {k: cell[k] for k in ("distance_m", "role", "views", "detected")} == {
        "distance_m": 10.0, "role": "turned", "views": 1, "detected": 1}
    (row,) = json.loads((out / "twins.json").read_text())["views"]
    assert row["detected"] is True and row["role"] == "turned" and row["view"] == 0
    assert 0 <= row["best_tile"] < 96 and 0.0 <= row["best_score"] <= 1.0
    assert 0.0 <= row["best_distractor_fraction"] <= 1.0
    assert cell["detected_on_lookalike"] == int(row["best_distractor_fraction"] > 0)
    assert cell["with_twins"] == cell["detected_with_twins"] == int(row["twin_tiles"] > 0)
    assert row["twins_alone"] in ("visible", "partial", "occluded")
    assert cell["twins_alone_fire"] == int(row["twins_alone"] != "occluded")
    if row["twin_tiles"] == 0:
        assert row["twins_alone"] == "occluded"                # no twin, no evidence
    assert len(row["twin_tile_indices"]) == row["twin_tiles"]
    assert row["closest_reference_view"]["distance_m"] in (10.0, 25.0)
    assert row["closest_rms"] <= row["best_twin_rms"]          # the closest tile is the closest
    assert (row["twin_tiles"] > 0) == (row["closest_rms"] <= fig["twin_rms"])
    assert "| 10 | turned | 0 | yes |" in (out / "twins.md").read_text()


@pytest.mark.parametrize(("argv", "says"), [
    (["--target", "castle"], "unknown target kind 'castle'"),
    (["--target", "library", "--distances", "ten"], "--distances 'ten' is not a comma list"),
    (["--target", "library", "--min-fraction", "1.5"], "--min-fraction: '1.5' must be between 0 and 1"),
    (["--target", "library", "--min-fraction", "0"], "--min-fraction 0.0 must be in (0, 1]"),
    (["--target", "library", "--views", "0"], "--views must be >= 1"),
    (["--target", "library", "--twin-rms", "-1"], "--twin-rms: '-1' must be >= 0"),
    (["--target", "library", "--twin-rms", "inf"], "--twin-rms: 'inf' is not a finite number"),
    (["--target", "library", "--distances", "12"], "--distances: 12 m is not among --plan-distances"),
])
def test_twins_bad_arguments_fail_fast(argv, says, capsys):
    from ezreal.cli import main

    assert main(["bench", "twins", *argv]) == 2
    assert says in capsys.readouterr().err


def test_twins_range_csv_without_the_target_is_refused(tmp_path, capsys):
    from ezreal.cli import main

    run = tmp_path / "range.csv"
    run.write_text("variant,target,distance_m,view,role,detected\nfull,statue,10.0,0,target,True\n")
    assert main(["bench", "twins", "--target", "library", "--range-csv", str(run)]) == 2
    assert "no full-variant rows of target 'library'" in capsys.readouterr().err


def test_twins_alone_state_applies_the_shipped_fusion_and_rule():
    from ezreal.eval.tile_twins import twins_alone_state
    from services.perception.pipeline import Options

    levels = ((8, 12), (4, 6), (2, 3))
    lone = np.zeros(96)
    lone[40] = 1.0                          # one twin, scored as the target tile it copies
    loose = Options(thresholds=((1.1, 0.015),) * 3)
    assert twins_alone_state(lone, levels, loose) == "visible"
    assert twins_alone_state(np.zeros(96), levels, loose) == "occluded"   # no twin: nothing fires
    # One tile among 96 gives sigma = sqrt(95) / 96 ~ 0.1015 at the finest level: a finest threshold
    # above that and an unreachable coarse one leave it occluded; the finest one below it, partial.
    strict = Options(thresholds=((1.1, 0.11), (1.1, 9.0), (1.1, 9.0)))
    assert twins_alone_state(lone, levels, strict) == "occluded"
    fine_only = Options(thresholds=((1.1, 0.10), (1.1, 9.0), (1.1, 9.0)))
    assert twins_alone_state(lone, levels, fine_only) == "partial"
    # a view the twins fill (>= fills_view.fraction of the finest tiles) is visible, as in Pipeline.run
    full = np.where(np.arange(96) < 48, 0.9, 0.0)
    fills = Options(thresholds=((1.1, 9.0),) * 3, fills_view_score=0.8, fills_view_fraction=0.4)
    assert twins_alone_state(full, levels, fills) == "visible"
    assert twins_alone_state(full, levels, Options(thresholds=((1.1, 9.0),) * 3)) == "occluded"


def test_picture_shows_the_views_twins_fire(tmp_path):
    """The picture draws a view that twins alone fire, and none when no view is fired by twins."""
    from types import SimpleNamespace

    from ezreal.bench.twins import References, picture
    from services.perception.encoders.preprocessing import TileBatcher

    batcher = TileBatcher(8)
    fine = np.array([[0, 0, 16, 16], [16, 0, 32, 16]])
    tiles = np.stack([np.full((8, 8, 3), v, np.uint8) for v in (40, 41)])
    refs = References(tiles, np.eye(2, dtype=np.float32), np.array([0, 1]),
                      [SimpleNamespace(distance_m=25.0, index=3), SimpleNamespace(distance_m=50.0, index=4)])
    frame = SimpleNamespace(rgb=np.full((16, 32, 3), 40, np.uint8))
    row = {"role": "distractor", "distance_m": 10.0, "view": 7, "detected": True, "twin_tiles": 1,
           "twin_tile_indices": [0], "twins_alone": "visible", "best_tile": 1, "closest_tile": 0,
           "closest_reference": 0, "closest_reference_view": {"distance_m": 25.0, "view": 3},
           "closest_score": 0.86, "closest_rms": 0.0}
    views = {("distractor", 10.0, 7): object()}
    path = tmp_path / "twins.png"
    picture([row], views, lambda v: frame, refs, batcher, fine, "library", path)
    assert path.stat().st_size > 1000
    quiet = tmp_path / "none.png"
    picture([{**row, "twins_alone": "occluded"}], views, lambda v: frame, refs, batcher, fine, "library", quiet)
    assert not quiet.exists()
