"""§7 re-identification, pure: consistency with stored descriptors AND prompt score."""

from __future__ import annotations

import math

import numpy as np
import pytest
from test_memory_support import DESC_DIM, obs, unit_desc

from services.memory.config import KeyframeParams, ReidParams
from services.memory.keyframes import keyframe_from_observation
from services.memory.reid import ReidError, ReidIndex, consistency, verdicts

P = ReidParams()


def index_of(*descs: np.ndarray, saliency=None) -> ReidIndex:
    kfs = [keyframe_from_observation(obs(i, float(i), math.radians(10.0), descriptor=d), KeyframeParams())[0]
           for i, d in enumerate(descs)]
    return ReidIndex.from_keyframes(kfs, saliency)


def test_stored_descriptor_is_accepted_and_unrelated_rejected():
    stored = unit_desc(1)
    idx = index_of(stored, unit_desc(2))
    near = stored + 0.1 * unit_desc(50)  # the same target from a slightly different view
    v = verdicts(idx, np.stack([stored, near, unit_desc(99)]), [0.3, 0.3, 0.3], P)
    assert v[0].is_target and v[0].consistency == pytest.approx(1.0, abs=1e-6) and v[0].reason == "target"
    assert v[1].is_target and v[1].consistency > 0.95
    assert not v[2].is_target and "consistency" in v[2].reason and v[2].consistency < 0.6


def test_consistent_descriptor_with_low_prompt_score_is_rejected():
    stored = unit_desc(1)
    v = verdicts(index_of(stored), stored[None], [0.05], P)[0]
    assert not v.is_target and "prompt score" in v.reason and v.consistency == pytest.approx(1.0, abs=1e-6)


def test_scale_of_the_embedding_does_not_matter():
    stored = unit_desc(1)
    v = verdicts(index_of(stored), (7.5 * stored)[None], [0.3], P)[0]
    assert v.is_target


def test_weighted_mean_mode_uses_saliency_weights():
    a, b = unit_desc(1), unit_desc(2)
    idx = index_of(a, b, saliency=np.array([3.0, 1.0]))
    c = consistency(idx, a[None], "weighted_mean")[0]
    assert c == pytest.approx(0.75 * 1.0 + 0.25 * float(a @ b), abs=1e-5)
    assert consistency(idx, a[None], "max")[0] == pytest.approx(1.0, abs=1e-6)


def test_no_keyframes_means_no_target():
    v = verdicts(ReidIndex.empty(), unit_desc(1)[None], [0.9], P)[0]
    assert not v.is_target and "no keyframe descriptors" in v.reason


def test_zero_embedding_and_empty_request():
    idx = index_of(unit_desc(1))
    v = verdicts(idx, np.zeros((1, DESC_DIM), np.float32), [0.9], P)[0]
    assert not v.is_target and "zero" in v.reason and v.consistency == 0.0
    assert verdicts(idx, np.zeros((0, DESC_DIM), np.float32), [], P) == []


def test_size_mismatch_is_an_error_not_a_verdict():
    with pytest.raises(ReidError, match="size"):
        verdicts(index_of(unit_desc(1)), np.ones((1, DESC_DIM + 1), np.float32), [0.3], P)


def test_keyframes_without_descriptor_are_skipped():
    idx = index_of(np.zeros(0, np.float32), unit_desc(1))
    assert idx.keyframe_count == 2 and idx.descriptors.shape == (1, DESC_DIM)


def test_prompt_threshold_is_relative_to_what_the_keyframes_scored():
    stored = unit_desc(1)
    kfs = [keyframe_from_observation(obs(i, float(i), 0.0, descriptor=stored, score=s), KeyframeParams())[0]
           for i, s in enumerate([0.2, 0.4])]
    idx = ReidIndex.from_keyframes(kfs)  # equal weights: s_ref = 0.3
    assert idx.score_ref == pytest.approx(0.3)
    v = verdicts(idx, np.stack([stored, stored]), [0.16, 0.14], P)  # ratio 0.5: p_min = 0.15
    assert [x.is_target for x in v] == [True, False] and "0.150" in v[1].reason
    floor = ReidParams(min_prompt_score=0.2)
    assert not verdicts(idx, stored[None], [0.16], floor)[0].is_target
    # a different encoder scale (e.g. fused softmax scores ~2): the same rule still separates
    big = [keyframe_from_observation(obs(0, 0.0, 0.0, descriptor=stored, score=2.4), KeyframeParams())[0]]
    v = verdicts(ReidIndex.from_keyframes(big), np.stack([stored, stored]), [1.9, 0.3], P)
    assert [x.is_target for x in v] == [True, False]


def test_the_keyframes_encoder_picks_its_calibrated_threshold():
    stored = unit_desc(1)
    idx = index_of(stored)
    assert idx.encoder == "test-encoder"
    cand = stored / np.linalg.norm(stored) + 0.9 * unit_desc(7) / np.linalg.norm(unit_desc(7))
    c = float(consistency(idx, cand[None], "max")[0])
    loose = ReidParams(min_consistency=0.99, min_consistency_by_encoder={"test-encoder": c - 0.01})
    strict = ReidParams(min_consistency=0.0, min_consistency_by_encoder={"test-encoder": c + 0.01})
    assert verdicts(idx, cand[None], [0.3], loose)[0].is_target
    assert not verdicts(idx, cand[None], [0.3], strict)[0].is_target
    assert ReidParams(min_consistency=0.5, min_consistency_by_encoder={"hf": 0.9}).threshold("hf:openai/clip") == 0.9
    assert ReidParams(min_consistency=0.5).threshold("hf:clip") == 0.5  # not calibrated: the plain one
    assert ReidParams().threshold("compact") == pytest.approx(0.819)
