"""`ezreal camera list / check` and `ezreal run camera` as a user runs them (subprocesses): one line
and exit code 2 for what the user got wrong, never a traceback; a preview and figures when it works."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import cv2
import pytest
from test_camera_folder import H, W, write_snapshots  # tests/ is on sys.path under pytest

REPO = Path(__file__).resolve().parent.parent


def _ezreal(*args: str, timeout: float = 60) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "ezreal.cli", *args], capture_output=True, text=True,
                          timeout=timeout, cwd=REPO)


def _realsense_attached() -> bool:
    try:
        import pyrealsense2 as rs
    except ImportError:
        return False
    return len(rs.context().query_devices()) > 0


def test_camera_list_without_a_device_says_so_cleanly():
    if _realsense_attached():
        pytest.skip("a RealSense is attached to this machine")
    r = _ezreal("camera", "list")
    assert r.returncode == 0, r.stderr
    assert "no RealSense device" in r.stdout.splitlines()[0]
    assert "Traceback" not in r.stdout + r.stderr
    j = _ezreal("camera", "list", "--json")
    assert j.returncode == 0 and json.loads(j.stdout)["realsense"] == []


@pytest.mark.parametrize(("args", "message"), [
    (["--source", "opencv", "--device", "/dev/video97"], "no camera at /dev/video97"),
    (["--folder", "/nonexistent/frames"], "folder /nonexistent/frames does not exist"),
    (["--source", "opencv", "--calibration", "/nonexistent/cal.yaml"], "calibration file /nonexistent/cal.yaml"),
    (["--set", "camera.realsense.fpz=30"], "camera.realsense.fpz: unknown key"),
    (["--set", "camera.realsense.fps=0"], "camera.realsense.fps"),
    (["--source", "kinect"], "invalid choice"),
    (["--folder", "/tmp", "--source", "opencv"], "--folder needs --source folder"),
])
def test_camera_check_errors_are_one_line_with_exit_code_2(args, message):
    r = _ezreal("camera", "check", "--duration", "0.5", *args)
    assert r.returncode == 2, (r.stdout, r.stderr)
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and message in lines[0], r.stderr
    assert "Traceback" not in r.stderr


def test_camera_check_without_a_realsense_is_a_one_line_error():
    if _realsense_attached():
        pytest.skip("a RealSense is attached to this machine")
    r = _ezreal("camera", "check", "--source", "realsense", "--duration", "0.5")
    assert r.returncode == 2 and r.stderr.strip() == "ezreal camera: realsense: no RealSense device", r.stderr


def test_camera_check_measures_a_folder_and_saves_the_preview(tmp_path):
    write_snapshots(tmp_path / "snaps", 3)
    out = tmp_path / "preview.png"
    r = _ezreal("camera", "check", "--folder", str(tmp_path / "snaps"), "--set", "camera.folder.rate_hz=20",
                "--duration", "1.0", "--out", str(out), "--json")
    assert r.returncode == 0, r.stderr
    rep = json.loads(r.stdout)
    assert rep["fps"] == pytest.approx(20.0, rel=0.2)
    assert (rep["width"], rep["height"], rep["fx"], rep["cx"]) == (W, H, 70.0, 40.0)
    assert rep["depth"]["valid_fraction"] == pytest.approx(1 - 10 / H, abs=1e-3)  # the sky rows are inf
    assert 0.3 <= rep["depth"]["min_m"] < rep["depth"]["max_m"] <= 40.0
    img = cv2.imread(str(out))
    assert img.shape == (H, 2 * W, 3)  # colour | depth
    assert not img[:10, W:].any() and img[20:, W:].any()  # no return black, the rest colour-mapped
    text = _ezreal("camera", "check", "--folder", str(tmp_path / "snaps"), "--duration", "0.5", "--out", str(out))
    assert text.returncode == 0 and "fps measured" in text.stdout and "intrinsics: fx=70.00" in text.stdout


def test_run_camera_is_a_role_and_rejects_bad_sources_in_one_line():
    r = _ezreal("run", "camera", "--help")
    assert r.returncode == 0 and "--source" in r.stdout and "--folder" in r.stdout
    bad = _ezreal("run", "camera", "--source", "folder", "--wait", "0")
    assert bad.returncode == 2 and "needs a folder" in bad.stderr and "Traceback" not in bad.stderr
