"""Simulator core: deterministic worlds and renders, the 150 m target, camera geometry, kinematics."""

from __future__ import annotations

import math

import numpy as np
import pytest

from services.base_driver.sim import (
    CLASS_NAMES,
    LABEL,
    TARGET_KINDS,
    SimConfig,
    Simulator,
    generate_world,
    snapshot_world,
)
from services.base_driver.sim.config import load_sim_config
from shared.geometry import SE2


def test_class_names_and_target_kinds_agree():
    assert CLASS_NAMES[:7] == ["sky", "ground", "building", "billboard", "vegetation", "distractor", "robot"]
    assert len(TARGET_KINDS) >= 4
    for name, kind in TARGET_KINDS.items():
        assert CLASS_NAMES[kind.label] == name
        assert len(kind.prompts) >= 3 and all(isinstance(p, str) and p for p in kind.prompts)
        assert kind.description


def test_shipped_config_equals_model_defaults():
    assert load_sim_config() == SimConfig()


def test_world_generation_is_deterministic():
    a, b = generate_world(3, "open"), generate_world(3, "open")
    assert a.digest() == b.digest()
    assert generate_world(4, "open").digest() != a.digest()
    assert a.size_m[0] >= 200 and a.size_m[1] >= 170
    assert 60.0 <= a.start_distance_m <= 80.0
    roles = {p.role for p in a.primitives}
    assert {"building", "billboard", "tree", "shrub", "distractor", "target", "landmark"} <= roles
    # the start faces the target
    s = a.start_pose
    toward = math.atan2(a.target_position[1] - s.y, a.target_position[0] - s.x)
    assert abs(math.remainder(toward - s.yaw, 2 * math.pi)) < 1e-6
    # primitives only: what keeps a frame under ~20 ms on llvmpipe
    assert {p.type for p in a.primitives} <= {"box", "cylinder", "sphere", "capsule"}


def test_target_kind_is_honoured():
    for kind in TARGET_KINDS:
        assert generate_world(11, "open", kind).target_kind == kind


@pytest.fixture(scope="module")
def far_sim():
    sim = Simulator(snapshot_world(1, "water_tower", 150.0))
    try:
        yield sim
    finally:
        sim.close()


def test_render_is_deterministic(far_sim):
    f1 = far_sim.render(segmentation=True)
    other = Simulator(snapshot_world(1, "water_tower", 150.0))
    try:
        f2 = other.render(segmentation=True)
    finally:
        other.close()
    assert np.array_equal(f1.rgb, f2.rgb)
    assert np.array_equal(f1.depth, f2.depth)
    assert np.array_equal(f1.labels, f2.labels)


def test_water_tower_visible_at_150_m(far_sim):
    frame = far_sim.render(segmentation=True)
    assert frame.rgb.shape == (480, 640, 3) and frame.rgb.dtype == np.uint8
    assert frame.depth.shape == (480, 640) and frame.depth.dtype == np.float32
    truth = far_sim.truth(frame.labels)
    assert truth.target_distance == pytest.approx(150.0, abs=0.01)
    assert truth.target_visible_px > 300            # ~28 px wide tank, ~80 px tall
    assert truth.target_visible_fraction > 0.9 and truth.target_in_view
    assert truth.target_unoccluded_fraction > 0.9
    assert abs(truth.target_bearing_camera) < 1e-6
    mask = frame.labels == LABEL["water_tower"]
    _, us = np.nonzero(mask)
    assert abs(us.mean() - 320) < 6                # straight ahead
    assert 22 <= us.max() - us.min() + 1 <= 36     # tank 10 m at 150 m with f = 415.7 px
    # metric depth on the target: ~150 m minus the tank radius, sky is inf
    assert 140 < np.median(frame.depth[mask]) < 151
    assert np.isinf(frame.depth[0]).all() and (frame.labels[0] == LABEL["sky"]).all()
    # the pixels are red where the label says water tower (the tank)
    red = frame.rgb[mask]
    assert (red[:, 0].astype(int) - red[:, 2]).max() > 100


def test_bearing_and_intrinsics():
    sim = Simulator(snapshot_world(2, "radio_mast", 60.0, bearing_deg=20.0))
    try:
        K = sim.intrinsics
        assert (K.width, K.height) == (640, 480)
        assert math.degrees(K.hfov) == pytest.approx(75.18, abs=0.05)   # vfov 60 at 4:3
        frame = sim.render(segmentation=True)
        truth = sim.truth(frame.labels)
        assert math.degrees(truth.target_bearing_camera) == pytest.approx(20.0, abs=0.01)
        _, us = np.nonzero(frame.labels == LABEL["radio_mast"])
        # positive bearing = left of the image centre, where K^-1 puts it
        u_expected = K.cx - K.fx * math.tan(math.radians(20.0))
        assert abs(np.median(us) - u_expected) < 8
        assert truth.target_bearing_world == pytest.approx(sim.pose().yaw + math.radians(20.0), abs=0.02)
        # T_base_camera: optical z is base x (forward), optical x is base -y (right)
        R = sim.T_base_camera.R
        assert np.allclose(R[:, 2], [1, 0, 0]) and np.allclose(R[:, 0], [0, -1, 0])
        assert np.allclose(sim.T_base_camera.t, SimConfig().camera.position_m)
    finally:
        sim.close()


def test_kinematics_respect_limits():
    sim = Simulator(snapshot_world(5, "statue", 70.0))  # open corridor ahead
    try:
        x0 = sim.pose().t.copy()
        for _ in range(20):
            sim.step(5.0, 0.0, 0.1)                     # asks for more than the 1.5 m/s limit
        v, w = sim.velocity()
        assert v == pytest.approx(1.5) and w == 0.0
        # 1.5 s at 1 m/s^2 up to 1.5 m/s (1.125 m), then 0.5 s at 1.5 m/s
        assert np.linalg.norm(sim.pose().t - x0) == pytest.approx(1.125 + 0.75, abs=1e-6)
        assert sim.time == pytest.approx(2.0)
        for _ in range(10):
            sim.step(0.0, 3.0, 0.1)                     # spin: capped at 1.5 rad/s, accel 2 rad/s^2
        assert sim.velocity()[1] == pytest.approx(1.5)
        assert not sim.collision and sim.collisions == 0
    finally:
        sim.close()


def test_collision_blocks_motion_and_counts():
    spec = generate_world(3, "open")
    building = next(p for p in spec.primitives if p.role == "building")
    bx, by = building.pos[0], building.pos[1]
    reach = max(building.size[0], building.size[1]) * math.sqrt(2) + 3.0
    # start `reach` m from the building centre, facing it
    ang = 0.3
    sx, sy = bx - reach * math.cos(ang), by - reach * math.sin(ang)
    cfg = SimConfig()
    spec.start_pose = SE2(sx, sy, ang)
    spec.primitives = [p for p in spec.primitives if p.role == "target" or p is building]
    sim = Simulator(spec, cfg)
    try:
        for _ in range(200):
            sim.step(1.0, 0.0, 0.1)
        assert sim.collision and sim.collisions == 1     # one event, however long it pushes
        travelled = math.hypot(sim.pose().t[0] - sx, sim.pose().t[1] - sy)
        assert travelled < reach                           # it stopped at the wall
        sim.step(-0.5, 0.0, 0.5)                          # backing off is free
        assert not sim.collision
        assert sim.truth().collisions == 1
    finally:
        sim.close()


def test_snapshot_command_writes_readable_outputs(tmp_path):
    import json

    import cv2

    from ezreal.cli import main

    out = tmp_path / "snap"
    assert main(["sim", "snapshot", "--seed", "1", "--target", "water_tower", "--distance", "150",
                 "--bearing", "10", "--out", str(out)]) == 0
    truth = json.loads((out / "truth.json").read_text())
    assert truth["visible_px"] > 0 and truth["target_kind"] == "water_tower"
    assert truth["bearing_camera_deg"] == pytest.approx(10.0, abs=0.01)
    assert truth["distance_m"] == pytest.approx(150.0, abs=0.01)
    assert truth["class_names"] == CLASS_NAMES and "a red water tower" in truth["prompts"]
    assert np.array(truth["camera"]["K"]).shape == (3, 3)
    assert cv2.imread(str(out / "rgb.png")).shape == (480, 640, 3)
    assert cv2.imread(str(out / "seg.png")) is not None
    assert np.load(out / "depth.npy").shape == (480, 640)
    assert (np.load(out / "labels.npy") == LABEL["water_tower"]).sum() == truth["visible_px"]


def test_replay_renders_a_recorded_pose_of_an_episode(tmp_path):
    import json

    from ezreal.cli import main
    from services.base_driver.sim import generate_world

    spec = generate_world(2, "short", "statue", SimConfig())
    start = spec.start_pose
    episode = tmp_path / "episode"
    episode.mkdir()
    (episode / "result.json").write_text(json.dumps({"seed": 2, "scenario": "short", "target_kind": "statue"}))
    steps = [{"t": 0.0, "x": start.x, "y": start.y, "yaw": start.yaw},
             {"t": 5.0, "x": start.x + 3.0, "y": start.y, "yaw": start.yaw + math.pi}]  # turned away
    (episode / "steps.json").write_text(json.dumps(steps))
    out = tmp_path / "frame"
    assert main(["sim", "replay", "--episode", str(episode), "--t", "0.4", "--out", str(out)]) == 0
    truth = json.loads((out / "truth.json").read_text())
    assert truth["t"] == 0.0 and truth["scenario"] == "short" and truth["target_kind"] == "statue"
    assert truth["robot_pose"]["x"] == pytest.approx(start.x, abs=1e-6) and truth["visible_px"] > 0
    assert main(["sim", "replay", "--episode", str(episode), "--t", "4.0", "--out", str(out)]) == 0
    assert json.loads((out / "truth.json").read_text())["visible_px"] == 0  # the target is behind the robot
    assert main(["sim", "replay", "--episode", str(tmp_path / "nothing"), "--t", "1", "--out", str(out)]) == 2


def test_bench_sim_json(capsys, monkeypatch):
    import json

    from ezreal.cli import main

    monkeypatch.setenv("LP_NUM_THREADS", "1")  # the bench sets it: keep it from leaking

    assert main(["bench", "sim", "--frames", "5", "--json"]) == 0
    figures = json.loads(capsys.readouterr().out.strip())
    assert figures["frames_per_s"] > 0 and figures["width"] == 640


def test_extrinsics_match_the_rendered_image():
    """A pitched camera: K and T_base_camera project the target where the renderer drew it."""
    cfg = SimConfig()
    cfg.camera.pitch_deg = 10.0
    cfg.camera.hfov_deg = 90.0
    sim = Simulator(snapshot_world(4, "radio_mast", 60.0, bearing_deg=15.0, cfg=cfg), cfg)
    try:
        K = sim.intrinsics
        assert math.degrees(K.hfov) == pytest.approx(90.0, abs=1e-6)
        R = sim.T_base_camera.R
        assert np.allclose(R[:, 2], [math.cos(math.radians(10)), 0, -math.sin(math.radians(10))])
        labels = sim.render(segmentation=True).labels
        vs, us = np.nonzero(labels == LABEL["radio_mast"])
        T_cw = sim.camera_pose().inverse()
        tx, ty, _ = sim.spec.target_position
        for z in (5.0, 15.0):  # the mast's axis at two heights: same column, rows as projected
            p = T_cw.apply(np.array([tx, ty, z]))
            u, v = K.fx * p[0] / p[2] + K.cx, K.fy * p[1] / p[2] + K.cy
            row = us[np.abs(vs - v) < 1.0]
            assert len(row) and abs(np.median(row) - u) < 2.0, (z, u, v)
        base = T_cw.apply(np.array([tx, ty, 0.0]))
        assert abs(vs.max() - (K.fy * base[1] / base[2] + K.cy)) < 3.0   # the foot of the mast
    finally:
        sim.close()
