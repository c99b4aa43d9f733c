"""Re-identification calibration: the ROC core, and `ezreal perception calibrate-reid` end to end."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from services.perception import reid_calibration as rc


def test_roc_and_the_chosen_threshold_keep_false_accepts_within_the_bound():
    rng = np.random.default_rng(0)
    ref = rng.normal(size=16)
    refs = {"w": [ref, ref + 0.1 * rng.normal(size=16)]}
    same = [rc.Query("w", ref + 0.3 * rng.normal(size=16), True, "same target", {}) for _ in range(40)]
    other = [rc.Query("w", rng.normal(size=16), False, "turned away", {}) for _ in range(40)]
    rep = rc.report(refs, same + other, max_far=0.05)
    assert rep["auc"] > 0.95 and rep["chosen"]["far"] <= 0.05 and rep["chosen"]["tar"] > 0.9
    assert rep["by_kind"]["turned away"]["accepted"] <= 2
    pts = rc.roc(np.array([0.9, 0.8, 0.3]), np.array([True, False, False]))
    assert [(p["tar"], p["far"]) for p in pts] == [(0.0, 0.0), (1.0, 0.0), (1.0, 0.5), (1.0, 1.0)]
    assert rc.choose(pts, 0.05)["threshold"] == pytest.approx(0.85)  # halfway to the next lower score
    assert rc.choose(pts, 0.05, "youden")["threshold"] == pytest.approx(0.85)  # TAR 1 - FAR 0 is the best J
    wide = rc.roc(np.array([0.9, 0.8, 0.7, 0.6, 0.5, 0.4, 0.3]),
                  np.array([True, False, True, True, False, False, False]))
    assert rc.choose(wide, 0.05, "youden")["tar"] == 1.0  # J = 1 - 1/4 at 0.6
    assert rc.choose(wide, 0.05, "far")["tar"] == pytest.approx(1 / 3)  # no false accept allowed: only 0.9
    with pytest.raises(ValueError):
        rc.choose(wide, 0.05, "best")
    # a query of a world without references has no consistency and is left out
    assert np.isnan(rc.consistencies(refs, [rc.Query("x", ref, True, "same target", {})])[0])


@pytest.mark.timeout(300)
def test_calibrate_reid_command_writes_the_roc_of_both_descriptors(tmp_path):
    out = tmp_path / "reid.json"
    proc = subprocess.run([sys.executable, "-m", "ezreal.cli", "perception", "calibrate-reid", "--worlds", "2",
                           "--out", str(out)], capture_output=True, text=True, timeout=280)
    assert proc.returncode == 0, proc.stderr[-2000:]
    rep = json.loads(out.read_text())
    assert set(rep["descriptors"]) == {"target", "coarse"} and rep["descriptor_in_use"] == "target"
    for r in rep["descriptors"].values():
        assert r["n_positive"] > 0 and r["n_negative"] > 0 and 0.0 <= r["chosen"]["far"] <= 1.0
    assert "| target (in use) |" in out.with_suffix(".md").read_text()
    # the command reproduces the report's other rule too (it used to drop --max-far with youden)
    assert rep["command"].endswith("--rule youden --max-far 0.05"), rep["command"]
    bad = subprocess.run([sys.executable, "-m", "ezreal.cli", "perception", "calibrate-reid", "--worlds", "1"],
                         capture_output=True, text=True, timeout=60)
    assert bad.returncode == 2 and "--worlds" in bad.stderr


def test_train_and_calibrations_never_write_over_the_shipped_files_by_default():
    """`perception train` used to default to services/perception/weights (issue 13 item 6)."""
    from ezreal.cli import build_parser
    from ezreal.commands.perception import OUT_DIR, WEIGHTS_DIR

    parser = build_parser()
    assert parser.parse_args(["perception", "train"]).out.startswith(OUT_DIR)
    assert not OUT_DIR.startswith(WEIGHTS_DIR) and OUT_DIR.startswith("out/")
    for action in ("calibrate", "calibrate-reid"):
        assert parser.parse_args(["perception", action]).out is None  # -> OUT_DIR/<report>.json


@pytest.mark.timeout(300)
def test_visibility_calibration_can_draw_its_frames_far_as_training_does(tmp_path, capsys):
    """A 150 m target is one calibration frame in seven under the log-uniform draw, so F1 hardly sees
    the single-tile case where the fine level's sigma tops out at ~0.10 (docs/results_range.md);
    --far-share redraws a share of the frames at 100-150 m and the report's command says so."""
    from ezreal.cli import main

    out = tmp_path / "cal.json"
    assert main(["perception", "calibrate", "--encoder", "oracle", "--frames", "4", "--negatives", "none",
                 "--far-share", "1", "--out", str(out)]) == 0
    report = json.loads(out.read_text())
    assert report["frames"] and all(100.0 <= f["distance"] <= 150.0 for f in report["frames"])
    assert report["command"].endswith("--far-share 1")
    assert main(["perception", "calibrate", "--far-share", "1.5", "--out", str(out)]) == 2
    assert "--far-share" in capsys.readouterr().err
