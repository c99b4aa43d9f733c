"""The arrival depth from the target's own pixels (services/planner/target_depth.py), and what it does
to the FSM: a far target seen through an arch's passage is read far, not as the passage's wall."""

from __future__ import annotations

import numpy as np
import pytest

from services.perception.pipeline import depth_at
from services.planner import target_depth as td
from services.planner.config import FsmParams, TargetDepthParams
from services.planner.fsm import BehaviourFSM, FsmInput, HeadingView, TargetView
from shared.geometry import SE2

P = TargetDepthParams()
IMAGE = (640, 480)
BOX = np.array([[240, 120, 440, 300]], np.int32)  # 20 x 18 pixels of a 64 x 48 depth frame


def frame(tile: np.ndarray | None = None, background: float = np.inf) -> np.ndarray:
    """A 64 x 48 depth frame (inf = sky), `tile` (18 x 20) pasted where BOX lands."""
    d = np.full((48, 64), background, np.float32)
    if tile is not None:
        d[12:30, 24:44] = tile
    return d


def arch_tile(wall_m: float, target_m: float) -> np.ndarray:
    """60 % of the tile is the passage's wall (left columns), 40 % the target seen through it."""
    t = np.empty((18, 20), np.float32)
    t[:, :12] = wall_m
    t[:, 12:] = target_m
    return t


def test_uniform_tile_reads_its_depth():
    assert td.target_depth(frame(np.full((18, 20), 12.0)), BOX, np.ones(1, np.float32), IMAGE, P) == pytest.approx(12.0)


def test_arch_passage_reads_the_far_target():
    """Issue 12: library 44 m away through an arch; the best fine tile is 60 % wall at 1.8 m."""
    depth = frame(arch_tile(1.8, 44.0))
    got = td.target_depth(depth, BOX, np.ones(1, np.float32), IMAGE, P)
    assert got == pytest.approx(44.0)
    # perception's own reading of that tile (the median of the best fine tile) is the wall
    assert depth_at(depth, np.array([24, 12, 44, 30]), 60.0, 50.0, 0.2) == pytest.approx(1.8)
    # beyond max_depth_m the target's depth is unknown: None, never the wall in front of it
    near_max = TargetDepthParams(max_depth_m=40.0)
    assert td.target_depth(depth, BOX, np.ones(1, np.float32), IMAGE, near_max) is None


def test_small_far_minority_is_not_a_mode():
    """Close to a real target a little background in the tile does not make it read far."""
    t = np.full((18, 20), 3.0, np.float32)
    t[:, :2] = 40.0  # 10 % background, below min_mode_fraction
    assert td.target_depth(frame(t), BOX, np.ones(1, np.float32), IMAGE, P) == pytest.approx(3.0)


def test_continuous_ramp_is_unimodal():
    """The ground in a tile: depth rising smoothly, no gap, so the median of all of it."""
    t = np.repeat(np.linspace(4.0, 7.0, 18, dtype=np.float32)[:, None], 20, axis=1)
    assert td.target_depth(frame(t), BOX, np.ones(1, np.float32), IMAGE, P) == pytest.approx(5.5, abs=0.2)


def test_too_few_returns_is_none():
    t = np.full((18, 20), np.inf, np.float32)
    t[0, :3] = 2.0  # three returns, the rest is sky
    assert td.target_depth(frame(t), BOX, np.ones(1, np.float32), IMAGE, P) is None
    assert td.tile_depth(np.zeros((4, 4), np.float32), P) is None  # zeros are no returns either


def test_tiles_selected_by_score_and_weighted_median_goes_far_on_ties():
    s = np.array([1.0, 0.9, 0.5, 0.95], np.float32)
    assert list(td.select_tiles(s, P)) == [0, 3, 1]  # top 3, all >= 0.7 of the best
    assert list(td.select_tiles(s, TargetDepthParams(top_boxes=8, min_score_fraction=0.92))) == [0, 3]
    assert td.weighted_median([1.8, 44.0], [1.0, 1.0]) == 44.0
    assert td.weighted_median([1.8, 44.0, 5.0], [3.0, 1.0, 1.0]) == 1.8
    # two tiles, the better one on the far target: 44 m wins over a wall tile scoring a bit less
    boxes = np.array([[240, 120, 440, 300], [0, 0, 100, 100]], np.int32)
    depth = frame(arch_tile(1.8, 44.0), background=1.8)
    assert td.target_depth(depth, boxes, np.array([1.0, 0.9], np.float32), IMAGE, P) == pytest.approx(44.0)


def test_boxes_scale_from_image_size_to_the_depth_frame():
    assert td.scale_box(np.array([240, 120, 440, 300]), (640, 480), (48, 64)) == (24, 12, 44, 30)
    assert td.scale_box(np.array([0, 0, 50, 50]), (100, 100), (48, 64)) == (0, 0, 32, 24)
    assert td.scale_box(np.array([90, 90, 200, 200]), (100, 100), (48, 64)) == (57, 43, 64, 48)


def test_fsm_does_not_arrive_through_the_arch():
    """Driving at an arch: the passage's wall comes from 20 m to 1.8 m while the library is 42 m
    behind it. Perception's reading (the wall) ends one continuous approach -> false ARRIVED; the
    planner's reading of the same tile is the library, so PURSUE goes on."""
    def run(read) -> BehaviourFSM:
        f = BehaviourFSM(FsmParams())
        for i, wall in enumerate(np.linspace(20.0, 1.8, 20)):
            depth = frame(arch_tile(float(wall), float(wall) + 42.0))
            tv = TargetView("visible", 0.0, read(depth), False)
            f.update(FsmInput(now=0.5 * i, pose=SE2(20.0 - wall, 0.0), target=tv, heading=HeadingView(0.0)))
        return f

    perception = run(lambda d: depth_at(d, np.array([24, 12, 44, 30]), 30.0, 50.0, 0.2))
    assert perception.state == "ARRIVED"  # the failure mode of issue 12, with perception's depth
    planner = run(lambda d: td.target_depth(d, BOX, np.ones(1, np.float32), IMAGE, P))
    assert planner.state == "PURSUE", [(t.src, t.dst, t.reason) for t in planner.transitions]
