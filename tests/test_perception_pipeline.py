"""The pure pipeline with the oracle encoder on synthetic segmentation, and `ezreal perceive`."""

from __future__ import annotations

import json
import math

import cv2
import numpy as np
import pytest

from ezreal.cli import main
from services.perception.encoders.base import FrameAux
from services.perception.encoders.oracle import OracleEncoder, target_label
from services.perception.pipeline import Options, Pipeline, depth_at
from shared.geometry import CameraIntrinsics

CLASSES = ["sky", "ground", "building", "billboard", "vegetation", "distractor", "robot",
           "water_tower", "library", "radio_mast", "statue"]
W, H = 640, 480
K = CameraIntrinsics.from_vfov(W, H, 60.0)
ORACLE_TH = ((1.0, 0.0),) * 3


def _aux(labels):
    return FrameAux(labels=labels, classes=CLASSES, target_kind="water_tower")


def test_oracle_pipeline_finds_the_target_tile_and_bearing():
    labels = np.zeros((H, W), np.uint8)
    labels[200:230, 500:520] = 7  # right third, lower half
    res = Pipeline(OracleEncoder(), Options(thresholds=ORACLE_TH)).run(np.zeros((H, W, 3), np.uint8),
                                                                      "a red water tower", K, _aux(labels))
    assert res.anchor == (0, 2) or res.anchor == (1, 2)
    assert res.visibility == "visible" and res.bearing_camera < 0
    # refined pixel lands on the fine tile holding the target, closer to the truth than the centre
    truth = K.bearing_of_pixel(510.0, 215.0)
    pipe_r = Pipeline(OracleEncoder(), Options(thresholds=ORACLE_TH, refined=True))
    res_r = pipe_r.run(np.zeros((H, W, 3), np.uint8), "a red water tower", K, _aux(labels))
    assert abs(res_r.bearing_camera - truth) < abs(res.bearing_camera - truth)
    assert abs(res_r.bearing_camera - truth) < math.radians(3.0)


def test_no_target_is_occluded_and_whole_image_ablation_scores_coarse_only():
    labels = np.zeros((H, W), np.uint8)
    img = np.zeros((H, W, 3), np.uint8)
    res = Pipeline(OracleEncoder(), Options(thresholds=ORACLE_TH)).run(img, "a red water tower", K, _aux(labels))
    assert res.visibility == "occluded"
    labels[10:50, 10:50] = 7
    res = Pipeline(OracleEncoder(), Options(thresholds=ORACLE_TH, pyramid=False)).run(
        img, "a red water tower", K, _aux(labels))
    assert [r.shape for r in res.raw] == [(2, 3)] and res.anchor == (0, 0) and res.visibility == "visible"


def test_fills_view_and_depth_rule():
    labels = np.full((H, W), 7, np.uint8)
    labels[:40] = 0
    opts = Options(thresholds=ORACLE_TH, fills_view_score=0.5, fills_view_fraction=0.4)
    res = Pipeline(OracleEncoder(), opts).run(np.zeros((H, W, 3), np.uint8), "the water tower", K, _aux(labels))
    assert res.fills_view and res.visibility == "visible"
    depth = np.full((H, W), np.inf, np.float32)
    box = np.array([0, 0, 10, 10])
    assert depth_at(depth, box, 30.0, 30.0, 0.2) is None  # nothing returned
    depth[:10, :10] = 4.0
    assert depth_at(depth, box, 30.0, 30.0, 0.2) == pytest.approx(4.0)
    depth[:10, :10] = 50.0
    assert depth_at(depth, box, 30.0, 30.0, 0.2) is None  # beyond max range


def test_target_label_matching():
    assert target_label(CLASSES, "water_tower") == 7
    assert target_label(CLASSES, None, "the radio mast please") == 9
    assert target_label(CLASSES, "unicorn") is None


def test_perceive_cli_on_a_snapshot_folder(tmp_path, capsys):
    labels = np.zeros((H, W), np.uint8)
    labels[100:160, 40:70] = 8
    rgb = np.full((H, W, 3), 120, np.uint8)
    cv2.imwrite(str(tmp_path / "rgb.png"), rgb)
    cv2.imwrite(str(tmp_path / "seg.png"), labels)
    truth_b = math.degrees(K.bearing_of_pixel(55.0, 130.0))
    (tmp_path / "truth.json").write_text(json.dumps({"target_kind": "library", "classes": CLASSES,
                                                     "target_bearing_camera_deg": truth_b}))
    assert main(["perceive", str(tmp_path), "--encoder", "oracle", "--json",
                 "--overlay", str(tmp_path / "ov.png")]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["anchor"] == [0, 0] and out["visibility"] == "visible"
    assert out["truth"]["within_one_coarse_tile"] and abs(out["bearing_deg"] - truth_b) < 25
    assert (tmp_path / "ov.png").is_file()
    assert main(["perceive", str(tmp_path / "missing.png"), "--prompt", "x"]) == 2


def test_camera_info_file_forms(tmp_path):
    from services.perception.frames import intrinsics_from_json, read_camera_info

    k = intrinsics_from_json({"camera": {"width": 640, "height": 480, "K": [[400, 0, 300], [0, 410, 200], [0, 0, 1]]}})
    assert (k.fx, k.fy, k.cx, k.cy) == (400, 410, 300, 200)
    (tmp_path / "cam.json").write_text(json.dumps({"width": 64, "height": 48, "fx": 50, "fy": 50, "cx": 32, "cy": 24}))
    assert read_camera_info(tmp_path / "cam.json").fx == 50
    (tmp_path / "bad.json").write_text("{}")
    with pytest.raises(ValueError, match="expected K"):
        read_camera_info(tmp_path / "bad.json")
