"""Training data of the compact encoder: the frame plan, and scenario frames in front of gates."""

from __future__ import annotations

import math

import pytest

from ezreal.training.renderer import DataParams, frame_plan, min_distances, scenario_view
from services.base_driver.sim import TARGET_KINDS, SimConfig, generate_world

KINDS = sorted(TARGET_KINDS)
HFOV = 67.2


def _plan(**kw):
    return frame_plan(DataParams(n_frames=12, **kw), False, KINDS, HFOV, min_distances(KINDS))


def test_without_scenario_frames_the_plan_is_the_shipped_one():
    plan = _plan()
    assert all("scenario" not in item for item in plan)
    assert [it["seed"] for it in plan] == list(range(12))
    assert plan == _plan(scenario_every=0)  # the shipped weights' data stay reproducible


def test_far_share_and_distractor_frames_leave_the_rest_of_the_plan_alone():
    shipped = _plan()
    far = _plan(far_share=0.5)
    changed = [i for i, (a, b) in enumerate(zip(shipped, far, strict=True)) if a != b]
    assert changed and all(100.0 <= far[i]["distance"] <= 150.0 for i in changed)
    assert all({k: v for k, v in a.items() if k != "distance"} == {k: v for k, v in b.items() if k != "distance"}
               for a, b in zip(shipped, far, strict=True))
    hard = _plan(distractor_every=4)
    for i, (a, b) in enumerate(zip(shipped, hard, strict=True)):
        if i % 4 == 2:
            assert 4.0 <= b["distractor_m"] <= 40.0 and b["negative"] and b["seed"] == a["seed"]
        else:
            assert a == b


def test_a_kinds_own_far_share_adds_far_frames_of_that_kind_only():
    """More 100-150 m statues (the kind missed at 150 m) without touching any other frame, so a
    candidate trained with it differs from the shipped recipe in those frames alone."""
    closest = min_distances(KINDS)
    shipped = frame_plan(DataParams(n_frames=400, far_share=0.4), False, KINDS, HFOV, closest)
    more = frame_plan(DataParams(n_frames=400, far_share=0.4, far_share_by_kind={"statue": 0.8}), False, KINDS,
                      HFOV, closest)
    changed = [i for i, (a, b) in enumerate(zip(shipped, more, strict=True)) if a != b]
    assert changed and {more[i]["kind"] for i in changed} == {"statue"}
    assert all(100.0 <= more[i]["distance"] <= 150.0 for i in changed)
    statues = [it for it in more if it["kind"] == "statue"]
    assert 0.65 < sum(it["distance"] >= 100.0 for it in statues) / len(statues) < 0.95  # asked: 0.8
    held_out = [frame_plan(DataParams(n_frames=400, far_share=0.4, **kw), True, KINDS, HFOV, closest)
                for kw in ({}, {"far_share_by_kind": {"statue": 0.8}})]
    assert held_out[0] == held_out[1]  # the held-out frames stay comparable across candidates


def test_far_share_kind_arguments_are_checked_naming_the_item(capsys):
    from ezreal.commands.perception import _far_share_by_kind

    assert _far_share_by_kind(["statue=0.7"], 0.4) == {"statue": 0.7}
    for bad in (["statue=0.2"], ["statu=0.7"], ["statue=x"], ["statue=0.7", "statue=0.8"], ["statue=1.5"]):
        assert _far_share_by_kind(bad, 0.4) is None
        assert repr(bad[-1]) in capsys.readouterr().err


def test_distractor_range_arguments_are_checked_naming_the_value(capsys):
    from ezreal.commands.perception import _distractor_range

    assert _distractor_range("4,15") == (4.0, 15.0)
    for bad in ("15,4", "0,10", "4", "4,x", "4,10,20", "-1,5", "4,inf", "nan,5"):
        assert _distractor_range(bad) is None
        assert repr(bad) in capsys.readouterr().err


def test_the_distractor_range_bounds_the_distractor_frames_and_is_in_key_and_command():
    """Close kiosks and balls (4-15 m) are what the library prompt fired on in the range bench; the
    range moves only the distractor frames' distances, and a cache of another range never matches."""
    import json

    from ezreal.training.compact import TrainParams, cache_key, train_command

    wide = frame_plan(DataParams(n_frames=240, distractor_every=4), False, KINDS, HFOV, min_distances(KINDS))
    close = frame_plan(DataParams(n_frames=240, distractor_every=4, distractor_range_m=(4.0, 15.0)), False, KINDS,
                       HFOV, min_distances(KINDS))
    moved = [b for b in close if b.get("distractor_m") is not None]
    assert moved and all(4.0 <= b["distractor_m"] <= 15.0 for b in moved)
    assert max(a["distractor_m"] for a in wide if a.get("distractor_m") is not None) > 15.0
    assert [i for i, a in enumerate(wide) if a.get("distractor_m") is not None] == \
        [i for i, b in enumerate(close) if b.get("distractor_m") is not None]
    dp = DataParams(distractor_every=4, distractor_range_m=(4.0, 15.0))
    assert json.loads(cache_key(dp, 48, KINDS))["data"]["distractor_range_m"] == [4.0, 15.0]
    assert cache_key(dp, 48, KINDS) != cache_key(DataParams(distractor_every=4), 48, KINDS)
    assert " --distractor-every 4 --distractor-range 4,15" in train_command(dp, TrainParams())
    assert "--distractor-range" not in train_command(DataParams(distractor_every=4), TrainParams())


def test_a_distractor_boost_labels_a_few_distractor_pixels_as_the_distractor():
    """A tile 4 % kiosk and 96 % building: with the target boosted alone its label stays the building
    (and 4 % library-coloured *target* pixels would make it the target), so colour is what the labels
    teach. Boosted x25 too, the kiosk's tile says distractor; the target's own boost is unchanged."""
    import numpy as np

    from ezreal.training.compact import boosted

    # classes: 0 building, 1 distractor, 2 target
    kiosk = np.array([[0.96, 0.04, 0.0]], np.float32)
    target = np.array([[0.96, 0.0, 0.04]], np.float32)
    plain = boosted(np.concatenate([kiosk, target]), [2], 25.0)
    both = boosted(np.concatenate([kiosk, target]), [2, 1], [25.0, 25.0])
    assert plain[0].argmax() == 0 and plain[1].argmax() == 2
    assert both[0].argmax() == 1 and both[0, 1] == pytest.approx(1.0)
    np.testing.assert_allclose(both[1], plain[1])
    np.testing.assert_allclose(both.sum(1), 1.0, atol=1e-6)


def test_the_distractor_boost_reuses_the_tile_cache_and_is_in_the_command():
    from ezreal.training.compact import TrainParams, cache_key, train_command

    assert cache_key(DataParams(distractor_boost=25.0), 48, KINDS) == cache_key(DataParams(), 48, KINDS)
    assert " --distractor-boost 25" in train_command(DataParams(distractor_boost=25.0), TrainParams())
    assert "--distractor-boost" not in train_command(DataParams(), TrainParams())


def _train_args(extra: list[str]):
    from ezreal.cli import build_parser

    return build_parser("perception").parse_args(["perception", "train", *extra])


def test_boost_by_area_keeps_a_fine_tiles_boost_and_takes_most_of_a_coarse_tiles():
    """A coarse tile 90 % grass with a strip of a close library's wall (5 %) along its top edge was
    labelled the library at x25; a kiosk 10 m away puts the same strip there. By area, the coarse
    tile (16 fine tiles) gets x2.5 and says grass; a fine tile 5 % statue still says statue."""
    import numpy as np

    from ezreal.training.compact import area_scale, boosted
    from services.perception.pyramid import PyramidSpec

    boxes, sl = PyramidSpec(((8, 12), (4, 6), (2, 3))).flat_boxes(480, 640)
    scale = area_scale(boxes, 640 / 12 * 480 / 8)
    assert np.all(scale[sl[0]] > 0.98) and np.allclose(scale[sl[1]], 0.25, atol=0.01)
    assert np.allclose(scale[sl[2]], 1 / 16, atol=0.002)
    # classes: 0 grass, 1 distractor, 2 target
    hist = np.array([[0.95, 0.0, 0.05], [0.95, 0.0, 0.05], [0.90, 0.10, 0.0]], np.float32)
    by_area = boosted(hist, [2, 1], [25.0, 25.0], np.array([1.0, 1 / 16, 1 / 16], np.float32))
    flat = boosted(hist, [2, 1], [25.0, 25.0])
    assert flat[1].argmax() == 2 and by_area[1].argmax() == 0  # the coarse strip: grass now
    assert by_area[1, 2] == pytest.approx(0.05 * 2.5, rel=1e-5)
    np.testing.assert_allclose(by_area[0], flat[0])  # the fine tile keeps its full boost
    assert by_area[2, 1] == pytest.approx(0.25, rel=1e-5)  # the kiosk strip x2.5 as well
    np.testing.assert_allclose(by_area.sum(1), 1.0, atol=1e-6)


def test_boost_by_area_reuses_the_tile_cache_and_is_in_the_command(capsys):
    from ezreal.commands.perception import _data_params
    from ezreal.training.compact import TrainParams, cache_key, train_command

    assert cache_key(DataParams(boost_by_area=True), 48, KINDS) == cache_key(DataParams(), 48, KINDS)
    assert train_command(DataParams(boost_by_area=True), TrainParams()).endswith(" --boost-by-area")
    assert "--boost-by-area" not in train_command(DataParams(), TrainParams())
    assert _data_params(_train_args(["--boost-by-area"])).boost_by_area
    assert not _data_params(_train_args([])).boost_by_area


def test_near_share_redraws_some_frames_into_the_last_metres_of_each_kind():
    """The statue 4 m away fills three quarters of the view; an encoder trained from 10 m on called
    it occluded there (issue 12: statues lost close up). near_share draws such frames."""
    closest = min_distances(KINDS)
    shipped = frame_plan(DataParams(n_frames=200), False, KINDS, HFOV, closest)
    near = frame_plan(DataParams(n_frames=200, near_share=0.3), False, KINDS, HFOV, closest)
    changed = [i for i, (a, b) in enumerate(zip(shipped, near, strict=True)) if a != b]
    assert 0.15 * 200 < len(changed) < 0.3 * 200  # 30 % drawn; the library (closest 16.6 m > 10 m) never
    assert all(closest[near[i]["kind"]] <= near[i]["distance"] <= 10.0 for i in changed)
    assert {near[i]["kind"] for i in changed} == set(KINDS) - {"library"}
    assert all({k: v for k, v in a.items() if k != "distance"} == {k: v for k, v in b.items() if k != "distance"}
               for a, b in zip(shipped, near, strict=True))
    assert frame_plan(DataParams(n_frames=200, near_share=0.0), False, KINDS, HFOV, closest) == shipped


@pytest.mark.timeout(120)
def test_a_distractor_view_looks_at_a_distractor_from_the_asked_distance():
    from ezreal.training.renderer import distractor_view
    from services.base_driver.sim import LABEL

    sim = distractor_view(7, "water_tower", 12.0, 0.0, SimConfig())
    try:
        labels = sim.render(segmentation=True).labels
        assert (labels == LABEL["distractor"]).sum() > 200   # a close distractor fills part of the frame
    finally:
        sim.close()


def test_every_nth_frame_is_a_scenario_view_on_seeds_away_from_the_benchmark():
    shipped, mixed = _plan(), _plan(scenario_every=3)
    for i, (a, b) in enumerate(zip(shipped, mixed, strict=True)):
        if i % 3 != 2:
            assert a == b
            continue
        assert b["scenario"] in ("short", "long", "mixed") and b["seed"] == 50_000 + i and b["kind"] == a["kind"]
        assert abs(b["bearing"]) <= HFOV / 2
    assert [mixed[i]["scenario"] for i in (2, 5, 8)] == ["short", "long", "mixed"]
    assert [mixed[i]["before_gate_m"] is None for i in (2, 5)] == [True, False]
    held_out = frame_plan(DataParams(n_frames=12, scenario_every=3), True, KINDS, HFOV, min_distances(KINDS))
    assert all("scenario" not in item for item in held_out)  # evaluation stays on the open protocol


@pytest.mark.timeout(120)
def test_a_before_gate_view_stands_in_front_of_the_gate_facing_the_target():
    cfg = SimConfig()
    item = {"seed": 50_005, "kind": "radio_mast", "scenario": "long", "along": 0.5, "bearing": 0.0,
            "before_gate_m": 6.0}
    spec = generate_world(item["seed"], item["scenario"], item["kind"], cfg)
    gate = spec.gates[0]
    sim = scenario_view(item, cfg)
    try:
        pose = sim.base.pose
        along = math.hypot(pose.x - spec.start_pose.x, pose.y - spec.start_pose.y)
        assert along == pytest.approx(gate.along_m - gate.depth_m / 2 - 6.0, abs=1e-6)
        truth = sim.truth(sim.render(segmentation=True).labels)
        assert abs(truth.target_bearing_camera) < math.radians(1.0)  # looking down the approach
        assert truth.target_unoccluded_fraction is not None and truth.target_unoccluded_fraction < 1.0
    finally:
        sim.close()


def test_a_negative_scenario_share_fails_before_rendering(tmp_path, capsys):
    from ezreal.cli import main

    assert main(["perception", "train", "--scenario-every", "-1", "--out", str(tmp_path)]) == 2
    assert "--scenario-every" in capsys.readouterr().err and not any(tmp_path.iterdir())


@pytest.mark.parametrize("arch", ["compact", "clip-vit"])
@pytest.mark.parametrize("bad", [["--near-share", "1.5"], ["--far-share", "0.7", "--near-share", "0.4"],
                                 ["--far-share", "-0.1"], ["--target-boost", "0.5"], ["--target-crops", "-2"]])
def test_bad_frame_options_fail_before_rendering_for_both_architectures(tmp_path, capsys, arch, bad):
    from ezreal.cli import main

    assert main(["perception", "train", "--arch", arch, *bad, "--out", str(tmp_path)]) == 2
    assert bad[-2] in capsys.readouterr().err and not any(tmp_path.iterdir())


def _scene_with_a_small_target():
    import numpy as np

    labels = np.zeros((480, 640), np.int64)
    labels[200:230, 401:407] = 5  # a 6x30 px statue-sized target of class 5
    rgb = np.zeros((480, 640, 3), np.uint8)
    rgb[labels == 5] = (160, 110, 60)
    return rgb, labels


def test_target_crops_are_fine_tiles_around_the_target_and_leave_the_other_boxes_alone():
    """Every crop contains target pixels and is about a fine tile; the pyramid and random boxes (and
    so every tile of a run without crops) are those of the run without them: the random boxes'
    stream is not consumed by the crops."""
    import numpy as np

    from ezreal.training.compact import target_crop_boxes, tiles_of_frame

    rgb, labels = _scene_with_a_small_target()
    boxes = target_crop_boxes(labels, [5], 64, (53, 60), np.random.default_rng(0))
    assert boxes.shape == (64, 4)
    w, h = boxes[:, 2] - boxes[:, 0], boxes[:, 3] - boxes[:, 1]
    assert (w >= 45).all() and (w <= 61).all() and (h >= 51).all() and (h <= 69).all()
    assert (boxes[:, :2] >= 0).all() and (boxes[:, 2] <= 640).all() and (boxes[:, 3] <= 480).all()
    assert all((labels[y0:y1, x0:x1] == 5).any() for x0, y0, x1, y1 in boxes)
    # the target lands at many places inside the crops, not always the same one
    assert len(set((401 - boxes[:, 0]).tolist())) > 20
    assert target_crop_boxes(labels * 0, [5], 8, (53, 60), np.random.default_rng(0)).shape == (0, 4)

    plain_t, plain_h, _ = tiles_of_frame(rgb, labels, DataParams(), 32, 8, np.random.default_rng(3))
    crop_t, crop_h, _ = tiles_of_frame(rgb, labels, DataParams(target_crops=8), 32, 8, np.random.default_rng(3),
                                    target_classes=[5], crop_rng=np.random.default_rng(4))
    n = len(plain_t)
    assert len(crop_t) == n + 8
    np.testing.assert_array_equal(crop_t[:n], plain_t)
    np.testing.assert_array_equal(crop_h[:n], plain_h)
    assert (crop_h[n:, 5] > 0).all()  # every crop's label holds target mass
    with pytest.raises(ValueError, match="crop_rng"):
        tiles_of_frame(rgb, labels, DataParams(target_crops=8), 32, 8, np.random.default_rng(3), target_classes=[5])


def test_cache_key_and_command_name_new_data_options_only_when_set():
    """Caches written before target_crops / resize / far_share_by_kind existed still match at the defaults; set, the
    options change the key and appear in the reproducing command."""
    import json

    from ezreal.training.compact import TrainParams, cache_key, train_command

    plain = json.loads(cache_key(DataParams(), 48, KINDS))
    assert "target_crops" not in plain["data"] and "resize" not in plain
    crops = json.loads(cache_key(DataParams(target_crops=6), 48, KINDS, "octave"))
    assert crops["data"]["target_crops"] == 6 and crops["resize"] == "octave"
    assert " --target-crops 6" in train_command(DataParams(target_crops=6), TrainParams())
    assert "--target-crops" not in train_command(DataParams(), TrainParams())
    assert "far_share_by_kind" not in plain["data"]
    statue = DataParams(far_share=0.4, far_share_by_kind={"statue": 0.7})
    assert json.loads(cache_key(statue, 48, KINDS))["data"]["far_share_by_kind"] == {"statue": 0.7}
    assert " --far-share 0.4 --far-share-kind statue=0.7" in train_command(statue, TrainParams())
    assert "--far-share-kind" not in train_command(DataParams(far_share=0.4), TrainParams())
