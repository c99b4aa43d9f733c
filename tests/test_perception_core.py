"""Pure perception core: pyramid alignment, fusion (method §2), direction (§3), visibility (§4)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from services.perception import direction, fusion, visibility
from services.perception.pyramid import PyramidError, PyramidSpec, tile_edges
from shared.geometry import SE3, CameraIntrinsics, camera_pose_in_base, quat_from_yaw

# --- pyramid --------------------------------------------------------------------------------------


def test_default_pyramid_has_126_tiles_and_coarse_edges_are_fine_edges():
    spec = PyramidSpec()
    assert spec.n_tiles == 126
    for w, h in [(640, 480), (641, 479), (1280, 720), (97, 53)]:
        b = spec.boxes(h, w)
        for lv in range(1, 3):
            fine, coarse = b[lv - 1], b[lv]
            # every parent is exactly the union of its 2x2 children, pixel for pixel
            for r in range(coarse.shape[0]):
                for c in range(coarse.shape[1]):
                    kids = fine[2 * r:2 * r + 2, 2 * c:2 * c + 2].reshape(-1, 4)
                    assert tuple(coarse[r, c]) == (kids[:, 0].min(), kids[:, 1].min(), kids[:, 2].max(),
                                                   kids[:, 3].max())
        # tiles tile the image: no gap, no overlap, sizes differ by at most 1 px
        xs = tile_edges(w, 12)
        assert xs[0] == 0 and xs[-1] == w and np.ptp(np.diff(xs)) <= 1


def test_non_dyadic_levels_are_rejected_with_a_clear_error():
    with pytest.raises(PyramidError, match=r"not dyadic.*level 1"):
        PyramidSpec(((8, 12), (4, 5), (2, 3)))
    with pytest.raises(PyramidError, match="finest first"):
        PyramidSpec(((2, 3), (4, 6)))
    with pytest.raises(PyramidError, match="too small"):
        PyramidSpec().boxes(20, 30, min_tile_px=4)


def test_config_rejects_bad_levels_at_startup():
    from services.perception.config import load
    from shared.config import ConfigError, load_config

    with pytest.raises(ConfigError, match=r"perception\.levels"):
        load(load_config(overrides=["perception.levels=[[8,12],[3,6],[2,3]]"]))


# --- fusion ---------------------------------------------------------------------------------------


def test_fuse_hand_computed():
    s1 = np.array([[0.9, 0.1, 0.0, 0.0],
                   [0.1, 0.1, 0.0, 0.0],
                   [0.0, 0.0, 0.2, 0.2],
                   [0.0, 0.0, 0.2, 0.2]])
    s2 = np.array([[0.5, 0.0], [0.0, 0.3]])
    s3 = np.array([[0.2]])
    s2f, s3f = fusion.fuse(s1, s2, s3)
    # top-left children 0.9, 0.1, 0.1, 0.1: std = sqrt(0.12), top-2 sum = 1.0
    b00 = 1.5 ** math.sqrt(0.12)
    assert s2f[0, 0] == pytest.approx(0.5 + b00 * 1.0)
    assert s2f[0, 1] == pytest.approx(0.0) and s2f[1, 0] == pytest.approx(0.0)
    assert s2f[1, 1] == pytest.approx(0.3 + 1.0 * 0.4)  # flat children: beta = 1
    kids = np.array([0.5 + b00, 0.0, 0.0, 0.7])
    assert s3f[0, 0] == pytest.approx(0.2 + 1.5 ** np.std(kids) * kids.max())
    assert s3f[0, 0] == pytest.approx(2.3723, abs=1e-3)


def test_sigma_is_clipped_to_one():
    s1 = np.zeros((4, 4))
    s1[0, 0] = 4.0  # children 4, 0, 0, 0: std = sqrt(3) > 1 -> beta = 1.5
    s2f, _ = fusion.fuse(s1, np.zeros((2, 2)), np.zeros((1, 1)))
    assert s2f[0, 0] == pytest.approx(1.5 * 4.0)


def _slow_fuse(s1, s2, s3, b12, b23):
    R, C = s3.shape
    s2f = np.array(s2, dtype=float)
    for i in range(2 * R):
        for j in range(2 * C):
            ch = [s1[2 * i + a, 2 * j + b] for a in (0, 1) for b in (0, 1)]
            beta = b12 ** min(max(float(np.std(ch)), 0.0), 1.0)
            s2f[i, j] = s2[i, j] + beta * sum(sorted(ch)[-2:])
    s3f = np.array(s3, dtype=float)
    for i in range(R):
        for j in range(C):
            ch = [s2f[2 * i + a, 2 * j + b] for a in (0, 1) for b in (0, 1)]
            beta = b23 ** min(max(float(np.std(ch)), 0.0), 1.0)
            s3f[i, j] = s3[i, j] + beta * max(ch)
    return s2f, s3f


@settings(max_examples=60, deadline=None)
@given(R=st.integers(1, 3), C=st.integers(1, 4), seed=st.integers(0, 10_000),
       b12=st.floats(0.5, 3.0), b23=st.floats(0.5, 3.0), scale=st.sampled_from([0.05, 1.0, 5.0]))
def test_fuse_matches_a_slow_reference_loop(R, C, seed, b12, b23, scale):
    rng = np.random.default_rng(seed)
    s1 = rng.normal(size=(4 * R, 4 * C)) * scale
    s2 = rng.normal(size=(2 * R, 2 * C)) * scale
    s3 = rng.normal(size=(R, C)) * scale
    got = fusion.fuse(s1, s2, s3, b12, b23)
    want = _slow_fuse(s1, s2, s3, b12, b23)
    np.testing.assert_allclose(got[0], want[0], rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(got[1], want[1], rtol=1e-12, atol=1e-12)


def test_fuse_rejects_misaligned_shapes_and_ablations_behave():
    with pytest.raises(ValueError, match="4R,4C"):
        fusion.fuse(np.zeros((8, 12)), np.zeros((4, 6)), np.zeros((2, 2)))
    rng = np.random.default_rng(0)
    raw = [rng.random((8, 12)), rng.random((4, 6)), rng.random((2, 3))]
    full = fusion.fuse_pyramid(raw)
    np.testing.assert_allclose(full[2], fusion.fuse(*raw)[1])
    no_amp = fusion.fuse_pyramid(raw, amplify=False)
    sets = fusion.child_sets(raw[0])
    np.testing.assert_allclose(no_amp[1], raw[1] + np.sort(sets, -1)[..., -2:].sum(-1))
    no_fusion = fusion.fuse_pyramid(raw, hierarchical=False)
    np.testing.assert_allclose(no_fusion[2], raw[2])


# --- direction ------------------------------------------------------------------------------------


def test_direction_from_synthetic_K():
    K = CameraIntrinsics(640, 480, 500.0, 500.0, 320.0, 240.0)
    assert direction.bearing_camera(K, 320.0, 240.0) == pytest.approx(0.0)
    assert direction.bearing_camera(K, 0.0, 240.0) == pytest.approx(math.atan(320.0 / 500.0))  # left edge: +
    assert direction.bearing_camera(K, 640.0, 240.0) == pytest.approx(-math.atan(320.0 / 500.0))
    # off-centre principal point: the K^-1 model, not a per-column linear guess
    K2 = CameraIntrinsics(640, 480, 500.0, 500.0, 300.0, 240.0)
    assert direction.bearing_camera(K2, 300.0, 100.0) == pytest.approx(0.0)
    # world: robot turned by 90 deg, camera on base_link: centre pixel points along world +y
    T_bc = camera_pose_in_base((0.3, 0.0, 0.5))
    d, yaw = direction.world_direction(K, T_bc, SE3(np.array([5.0, 1.0, 0.0]), quat_from_yaw(math.pi / 2)),
                                       320.0, 240.0)
    assert np.linalg.norm(d) == pytest.approx(1.0)
    assert yaw == pytest.approx(math.pi / 2)
    _, yaw_edge = direction.world_direction(K, T_bc, SE3.identity(), 0.0, 240.0)
    assert yaw_edge == pytest.approx(math.atan(320.0 / 500.0))


def test_anchor_and_refined_centroid():
    s3 = np.array([[0.1, 0.5, 0.2], [0.0, 0.3, 0.4]])
    assert direction.anchor_tile(s3) == (0, 1)
    boxes = np.array([[[0, 0, 10, 10], [10, 0, 20, 10]], [[0, 10, 10, 20], [10, 10, 20, 20]]])
    u, v = direction.refined_pixel(boxes, np.array([[0.0, 1.0], [0.0, 0.0]]))
    assert (u, v) == (15.0, 5.0)
    assert direction.refined_pixel(boxes, np.full((2, 2), 0.3)) == (10.0, 10.0)  # flat -> centre


# --- visibility -----------------------------------------------------------------------------------


TH = [(2.0, 0.05)] * 3


def test_visibility_states_on_synthetic_maps():
    flat = [np.full((8, 12), 0.1), np.full((4, 6), 0.1), np.full((2, 3), 0.1)]
    state, stats = visibility.evaluate(flat, TH)
    assert state == "occluded" and stats[0].r == pytest.approx(1.0, rel=1e-4)
    peak = [m.copy() for m in flat]
    peak[0][3, 4] = 0.9
    state, stats = visibility.evaluate(peak, TH)
    assert state == "partial" and stats[0].passed and not stats[2].passed
    peak[2][0, 1] = 0.9
    assert visibility.evaluate(peak, TH)[0] == "visible"
    zeros = [np.zeros((8, 12)), np.zeros((4, 6)), np.zeros((2, 3))]
    state, stats = visibility.evaluate(zeros, TH)
    assert state == "occluded" and all(s.r == 0.0 and math.isfinite(s.r) for s in stats)
    with pytest.raises(ValueError, match="thresholds"):
        visibility.evaluate(flat, TH[:2])
