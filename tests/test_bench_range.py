"""`ezreal bench range`: the e_avg metric on hand cases, the view plan, the per-frame tile cache, and
the --tiny configuration end to end (real simulator renders; oracle, and compact when its weights
are shipped)."""

from __future__ import annotations

import csv
import json
import math
import random

import numpy as np
import pytest

from ezreal.eval import range_eval as rev
from shared.config import REPO_ROOT

# --- the metric ---------------------------------------------------------------------------------


@pytest.mark.parametrize(("a", "b", "want"), [
    (10.0, -10.0, 20.0),
    (-10.0, 10.0, 20.0),
    (179.0, -179.0, 2.0),      # across the +-180 seam: 2 deg, not 358
    (-170.0, 170.0, 20.0),
    (0.0, 180.0, 180.0),       # the largest possible error
    (365.0, 5.0, 0.0),         # a full turn apart is the same bearing
    (-90.0, 90.0, 180.0),
    (12.5, 12.5, 0.0),
])
def test_angle_error_is_wrap_safe(a, b, want):
    assert rev.angle_error_deg(a, b) == pytest.approx(want, abs=1e-9)


def test_penalty_for_undetected_and_missing_estimates():
    assert rev.penalised_error_deg(5.0, -3.0, detected=True) == pytest.approx(8.0)
    assert rev.penalised_error_deg(5.0, -3.0, detected=False) == 180.0      # a right answer not detected
    assert rev.penalised_error_deg(None, -3.0, detected=True) == 180.0
    assert rev.penalised_error_deg(math.nan, -3.0, detected=True) == 180.0
    assert rev.penalised_error_deg(179.0, -179.0, detected=True) == pytest.approx(2.0)


def test_detection_rule_is_the_papers_some_level_passes():
    assert rev.is_detected("visible") and rev.is_detected("partial")
    assert not rev.is_detected("occluded")


def test_e_avg_on_hand_cases():
    # Three views: two detected (errors 4 and 10 deg), one not (180): (4 + 10 + 180) / 3.
    pen = [rev.penalised_error_deg(14.0, 10.0, True), rev.penalised_error_deg(-5.0, 5.0, True),
           rev.penalised_error_deg(3.0, 3.0, False)]
    assert rev.e_avg(pen) == pytest.approx((4 + 10 + 180) / 3)
    assert rev.e_avg([]) is None                       # not measured is not zero error
    assert rev.e_avg([180.0] * 4) == 180.0


def _row(enc, var, dist, hat, truth, state):
    det = rev.is_detected(state)
    return {"encoder": enc, "variant": var, "distance_m": dist, "target": "statue", "detected": det,
            "abs_error_deg": rev.angle_error_deg(hat, truth),
            "penalised_error_deg": rev.penalised_error_deg(hat, truth, det)}


def test_aggregate_cells_and_best_variant():
    rows = [_row("oracle", "full", 50.0, 2.0, 0.0, "visible"), _row("oracle", "full", 50.0, 0.0, 6.0, "partial"),
            _row("oracle", "full", 50.0, 90.0, 0.0, "occluded"),
            _row("oracle", "refined", 50.0, 1.0, 0.0, "visible"), _row("oracle", "refined", 50.0, 0.0, 1.0, "visible"),
            _row("oracle", "refined", 50.0, 0.0, 0.0, "visible")]
    cells = {c["variant"]: c for c in rev.aggregate(rows)}
    full = cells["full"]
    assert full["n"] == 3
    assert full["e_avg"] == pytest.approx((2 + 6 + 180) / 3)
    assert full["detection_rate"][0] == pytest.approx(2 / 3)
    assert full["error_detected_deg"] == pytest.approx(4.0)    # the undetected view's 90 deg is not in it
    lo, hi = full["e_avg_ci"][1:]
    assert lo < full["e_avg"] < hi
    assert cells["refined"]["e_avg"] == pytest.approx(2 / 3)
    assert cells["refined"]["e_avg_ci"][1] >= 0.0                  # clipped: no negative mean error
    assert rev.best_variant(list(cells.values()), "oracle", 50.0) == "refined"
    assert rev.best_variant(list(cells.values()), "oracle", 10.0) is None


def test_paper_table_matches_method_note():
    assert rev.PAPER_E_AVG["full"] == (26.0, 30.5, 35.0, 42.5, 51.0)
    assert rev.PAPER_E_AVG["no-pyramid"][-1] == 130.0
    assert set(rev.PAPER_E_AVG) <= set(rev.VARIANTS)
    assert all(len(v) == len(rev.DISTANCES_M) for v in rev.PAPER_E_AVG.values())


# --- the plan -----------------------------------------------------------------------------------


def test_view_plan_covers_the_fov_with_distinct_seeds():
    prompts = {"statue": ["a statue", "the statue"], "library": ["the library"]}
    views = rev.plan_views(["statue", "library"], [10.0, 150.0], 8, 1000, half_fov_deg=37.6, prompts=prompts)
    assert len(views) == 2 * 2 * 8
    assert len({v.seed for v in views}) == len(views)             # every view its own world
    assert views == rev.plan_views(["statue", "library"], [10.0, 150.0], 8, 1000, 37.6, prompts)  # deterministic
    cell = sorted(v.bearing_deg for v in views if v.target == "statue" and v.distance_m == 10.0)
    half = 37.6 - 6.0
    assert -half <= cell[0] and cell[-1] <= half
    slots = {int((b + half) // (2 * half / 8)) for b in cell}
    assert slots == set(range(8))                                  # stratified: one per slot
    assert {v.prompt for v in views if v.target == "statue"} == {"a statue", "the statue"}
    lights = {v.lighting for v in views}
    assert len(lights) == len(views)
    assert all(0.4 < li.sun < 1.4 and 0.6 < li.exposure < 1.3 and 15 <= li.elevation_deg <= 70 for li in lights)
    off = rev.plan_views(["statue"], [50.0], 3, 0, 37.6, prompts, lighting_strength=0.0)
    assert {v.lighting for v in off} == {rev.Lighting()} and off[0].lighting.is_identity


def test_negative_twins_keep_distance_prompt_and_world():
    prompts = {"statue": ["a statue"], "library": ["the library"]}
    views = rev.plan_views(["statue", "library"], [25.0, 150.0], 3, 1000, 37.6, prompts)
    negs = rev.plan_negatives(views, ["library", "radio_mast", "statue"])
    assert len(negs) == len(views) and all(n.negative for n in negs) and not any(v.negative for v in views)
    assert [n.role for n in negs[:3]] == list(rev.NEGATIVE_ROLES)
    for v, n in zip(views, negs, strict=True):
        assert (n.target, n.distance_m, n.seed, n.prompt, n.lighting) == (v.target, v.distance_m, v.seed, v.prompt,
                                                                           v.lighting)
        if n.role == "turned":
            assert abs(n.bearing_deg) >= rev.TURNED_MIN_DEG
        if n.role == "other":
            assert n.shown and n.shown != n.target
    assert rev.plan_negatives(views, ["statue"], ["turned"]) == rev.plan_negatives(views, ["statue"], ["turned"])
    with pytest.raises(ValueError):
        rev.plan_negatives(views, ["statue"], ["sideways"])


def test_false_detection_rate_counts_only_target_absent_rows():
    rows = [_row("compact", "full", 150.0, 1.0, 0.0, "visible")]
    for state, role, absent in [("partial", "turned", True), ("occluded", "other", True),
                                ("occluded", "distractor", True), ("visible", "other", False)]:
        rows.append({"encoder": "compact", "variant": "full", "distance_m": 150.0, "target": "statue",
                     "role": role, "target_absent": absent, "detected": rev.is_detected(state),
                     "abs_error_deg": None, "penalised_error_deg": None})
    (cell,) = rev.aggregate(rows)
    assert cell["n"] == 1 and cell["e_avg"] == pytest.approx(1.0)     # negatives never enter e_avg
    assert cell["n_negative"] == 3                                     # the one still showing the target is out
    assert cell["false_detection_rate"][0] == pytest.approx(1 / 3)
    assert cell["false_detection_by_role"] == {"turned": (1.0, 1), "other": (0.0, 1), "distractor": (0.0, 1)}


def test_bearings_stay_inside_a_tiny_fov():
    assert all(b == 0.0 for b in rev.bearings(4, 3.0, 6.0, random.Random(0)))
    assert rev.bearings(0, 30.0, 6.0, random.Random(0)) == []


def test_snapshot_distance_measured_to_the_footprint_edge():
    assert rev.snapshot_distance_m(10.0, 15.0, "edge") == 25.0     # not inside the library
    assert rev.snapshot_distance_m(10.0, 15.0, "centre") == 10.0
    with pytest.raises(ValueError):
        rev.snapshot_distance_m(10.0, 15.0, "middle")


def test_exposure_identity_and_direction():
    from ezreal.bench.range import apply_exposure

    img = np.full((4, 4, 3), 128, np.uint8)
    assert apply_exposure(img, 1.0) is img
    assert apply_exposure(img, 0.6).mean() < img.mean()
    assert apply_exposure(img, 3.0).max() == 255     # clipped, not wrapped


# --- one frame, every variant -------------------------------------------------------------------


def _scene() -> tuple[np.ndarray, np.ndarray]:
    """A 480x640 frame with an 8-label 'target' blob right of centre."""
    rng = np.random.default_rng(1)
    img = rng.integers(0, 255, (480, 640, 3), dtype=np.uint8)
    labels = np.zeros((480, 640), np.uint8)
    labels[150:260, 430:470] = 7
    return img, labels


def test_frame_cache_changes_no_result_and_encodes_once():
    import dataclasses

    from ezreal.bench.range import FrameCache
    from services.perception.encoders.base import FrameAux
    from services.perception.encoders.oracle import OracleEncoder
    from services.perception.pipeline import Options, Pipeline
    from shared.geometry import CameraIntrinsics

    img, labels = _scene()
    aux = FrameAux(labels=labels, classes=["sky"] * 7 + ["statue"], target_kind="statue")
    K = CameraIntrinsics.from_vfov(640, 480, 60.0)
    base = Options(thresholds=((1.0, 0.0),) * 3, fills_view_score=0.5)
    cache = FrameCache(OracleEncoder())
    cache.new_frame(img)
    for variant, change in rev.VARIANTS.items():
        opts = dataclasses.replace(base, **change)
        got = Pipeline(cache, opts).run(img, "a statue", K, aux)
        want = Pipeline(OracleEncoder(), opts).run(img, "a statue", K, aux)
        assert got.bearing_camera == want.bearing_camera, variant
        assert got.visibility == want.visibility, variant
        assert got.anchor == want.anchor, variant
        for a, b in zip(got.fused, want.fused, strict=True):
            np.testing.assert_array_equal(a, b)
    assert cache.misses == 1 and cache.hits == len(rev.VARIANTS) - 1
    other = img.copy()                        # a new image object is never served from the cache
    Pipeline(cache, base).run(other, "a statue", K, aux)
    assert cache.misses == 2


# --- end to end ---------------------------------------------------------------------------------

sim = pytest.importorskip("services.base_driver.sim")
needs_sim = pytest.mark.skipif(not hasattr(sim, "Simulator"), reason="the simulator is not built in this checkout")
COMPACT = (REPO_ROOT / "services/perception/weights/compact.pt").is_file()


@needs_sim
def test_tiny_run_end_to_end(tmp_path, capsys):
    from ezreal.cli import main

    encoders = "oracle,compact" if COMPACT else "oracle"
    out = tmp_path / "range"
    assert main(["bench", "range", "--tiny", "--encoders", encoders, "--out", str(out), "--json"]) == 0
    fig = json.loads(capsys.readouterr().out)
    encs = encoders.split(",")
    assert set(fig["e_avg"]) == set(encs)
    assert fig["views"] == 5 and fig["targets"] == ["water_tower"]
    for e in encs:
        assert set(fig["e_avg"][e]) == set(rev.VARIANTS)
        for v in rev.VARIANTS:
            assert set(fig["e_avg"][e][v]) == {"10", "25", "50", "100", "150"}
            for val in fig["e_avg"][e][v].values():
                assert 0.0 <= val <= 180.0
        assert fig["cost"][e]["frames_per_s"] > 0
    # The oracle sees the unoccluded part of the target: it detects at every distance, and its
    # full-method error is bounded by the coarse tile's half width plus the target's own extent.
    for d, rate in fig["detection_rate"]["oracle"]["full"].items():
        assert rate == 1.0, d
    assert max(fig["e_avg"]["oracle"]["full"].values()) < 40.0
    assert fig["paper_e_avg"]["full"]["150"] == 51.0

    # False detections: one target-absent twin per view (turned, other, distractor in turn), scored
    # under the same prompt; the oracle sees no target pixel in them, so it never fires.
    assert fig["negative_views"] == 5
    for e in encs:
        for v in rev.VARIANTS:
            fd = fig["false_detection_rate"][e][v]
            assert set(fd) == {"10", "25", "50", "100", "150"} and all(0.0 <= x <= 1.0 for x in fd.values())
            assert all(n == 1 for n in fig["n_negative"][e][v].values())
    assert set(fig["false_detection_rate"]["oracle"]["full"].values()) == {0.0}

    all_rows = list(csv.DictReader((out / "range.csv").read_text().splitlines()))
    rows = [r for r in all_rows if r["role"] == "target"]
    negs = [r for r in all_rows if r["role"] != "target"]
    assert len(rows) == 5 * len(encs) * len(rev.VARIANTS)         # one row per view per encoder per variant
    assert len(negs) == len(rows)
    assert {r["role"] for r in negs} == set(rev.NEGATIVE_ROLES)
    assert all(r["target_absent"] == "True" and r["abs_error_deg"] == "" for r in negs)
    assert {r["shown_kind"] for r in negs if r["role"] == "other"} <= set(sim.TARGET_KINDS) - {"water_tower"}
    assert {r["variant"] for r in rows} == set(rev.VARIANTS)
    for r in rows:
        pen, err = float(r["penalised_error_deg"]), float(r["abs_error_deg"])
        assert pen == (err if r["detected"] == "True" else 180.0)
    # Every variant and encoder of one view saw the same frame (same seed, same truth).
    for (dist,) in {(r["distance_m"],) for r in rows}:
        same = {(r["seed"], r["bearing_truth_deg"]) for r in rows if r["distance_m"] == dist}
        assert len(same) == 1
    md = (out / "range.md").read_text()
    assert "| oracle | full method |" in md and "(26.0)" in md and "frames/s" in md
    assert "False detections %" in md and "| oracle | water_tower | full |" in md
    # §4's per-level evidence per row, and the frontier of what thresholds alone could buy
    levels = {r["variant"]: {len(r["level_sigma"].split(";")), len(r["level_r"].split(";"))} for r in all_rows}
    assert levels["full"] == {3} and levels["no-pyramid"] == {1}
    # the anchor's own raw score and its fine tiles' raw scores, best first (16 under a coarse anchor)
    for r in all_rows:
        fine = [float(x) for x in r["anchor_fine_scores"].split(";")]
        assert len(fine) == (1 if r["variant"] == "no-pyramid" else 16) and fine == sorted(fine, reverse=True)
        assert 0.0 <= float(r["anchor_raw"]) <= 1.0 and all(0.0 <= x <= 1.0 for x in fine)
    assert "Threshold frontier" in md and "| oracle | as calibrated |" in md
    assert (out / "range.png").stat().st_size > 10_000


def test_unknown_variant_is_rejected(capsys):
    if not hasattr(sim, "TARGET_KINDS"):
        pytest.skip("the simulator package does not export its API in this checkout")
    from ezreal.cli import main

    assert main(["bench", "range", "--variants", "full,bogus", "--tiny"]) == 2
    assert "bogus" in capsys.readouterr().err


@needs_sim
def test_an_hf_checkpoint_runs_beside_the_others(tmp_path, capsys):
    """--encoders hf:PATH (a tiny random CLIP: the code path, not its accuracy) on one view."""
    pytest.importorskip("transformers")
    from ezreal.cli import main
    from services.perception.encoders.hf_local import build_random_clip

    ck = build_random_clip(tmp_path / "tiny_clip")
    enc = f"hf:{ck}"
    assert main(["bench", "range", "--tiny", "--distances", "50", "--variants", "full,no-pyramid",
                 "--encoders", f"oracle,{enc}", "--out", str(tmp_path / "o"), "--json"]) == 0
    fig = json.loads(capsys.readouterr().out)
    assert fig["views"] == 1
    assert set(fig["e_avg"]) == {"oracle", enc}
    assert 0.0 <= fig["e_avg"][enc]["no-pyramid"]["50"] <= 180.0
