"""Key construction, geometry conventions and config validation."""

from __future__ import annotations

import argparse
import math

import numpy as np
import pytest

from ezreal.common import key_chunk
from shared import keys
from shared.config import ConfigError, load_config, section
from shared.geometry import (
    SE2,
    SE3,
    CameraIntrinsics,
    camera_pose_in_base,
    quat_from_rpy,
    quat_from_yaw,
    quat_to_matrix,
    world_ray,
    wrap_angle,
)


def test_keys():
    assert keys.stream("scout", "camera/rgb") == "ezreal/scout/camera/rgb"
    assert keys.alive("scout", "memory", "fixed-heading") == "ezreal/scout/alive/memory/fixed-heading"
    assert keys.parse_alive("ezreal/scout/alive/memory/latest") == ("scout", "memory", "latest")
    assert keys.stream_of("scout", "ezreal/scout/perception/target") == "perception/target"
    for bad in ("a/b", "*", "x y", ""):
        with pytest.raises(ValueError):
            keys.alive("scout", bad, "impl")
    with pytest.raises(ValueError):
        keys.stream("scout", "camera/**")
    # "$" matched before a final newline: "scout\n" passed and put a node on a namespace of its
    # own instead of failing (found in review)
    for bad in ("scout\n", "scout\r\n"):
        with pytest.raises(ValueError):
            keys.stream(bad, "camera/rgb")
        with pytest.raises(ValueError):
            keys.health("scout", bad, "default")
    with pytest.raises(argparse.ArgumentTypeError):
        key_chunk("scout\n")


def test_wrap_angle():
    assert wrap_angle(math.pi) == pytest.approx(-math.pi)
    assert wrap_angle(3 * math.pi / 2) == pytest.approx(-math.pi / 2)
    assert np.allclose(wrap_angle(np.array([0.0, 2 * math.pi, -3 * math.pi])), [0.0, 0.0, -math.pi])


def test_se2_se3_compose_inverse():
    a = SE2(1.0, 2.0, 0.5)
    b = SE2(-0.3, 0.7, -1.2)
    ab = a.compose(b)
    back = a.inverse().compose(ab)
    assert (back.x, back.y, back.yaw) == pytest.approx((b.x, b.y, b.yaw))
    T = SE3(np.array([1.0, 2.0, 3.0]), quat_from_rpy(0.1, -0.2, 0.3))
    ident = T.compose(T.inverse())
    assert np.allclose(ident.t, 0) and np.allclose(quat_to_matrix(ident.q), np.eye(3))
    assert T.to_se2().yaw == pytest.approx(0.3, abs=0.05)


def test_camera_bearing_convention():
    K = CameraIntrinsics.from_fov(640, 480, 90.0)
    assert K.bearing_of_pixel(320, 240) == pytest.approx(0.0)
    assert K.bearing_of_pixel(0, 240) == pytest.approx(math.radians(45))   # left is positive
    assert K.bearing_of_pixel(640, 240) == pytest.approx(-math.radians(45))


def test_world_ray_uses_pose_and_extrinsics():
    K = CameraIntrinsics.from_fov(640, 480, 90.0)
    T_bc = camera_pose_in_base((0.2, 0.0, 0.5))
    T_wb = SE3(np.array([5.0, 5.0, 0.0]), quat_from_yaw(math.pi / 2))
    d = world_ray(K, T_bc, T_wb, 320, 240)
    assert np.allclose(d, [0, 1, 0], atol=1e-9)      # robot faces +y
    d_left = world_ray(K, T_bc, T_wb, 0, 240)
    assert math.degrees(math.atan2(d_left[1], d_left[0])) == pytest.approx(135.0)


def test_config_defaults_and_overrides(tmp_path, monkeypatch):
    from pydantic import BaseModel, ConfigDict, Field

    import shared.config

    class Demo(BaseModel):
        model_config = ConfigDict(extra="forbid")
        rate_hz: float = Field(10.0, gt=0)

    defaults = tmp_path / "defaults"
    defaults.mkdir()
    (defaults / "demo.json5").write_text("{ demo: { rate_hz: 10 } }")
    monkeypatch.setattr(shared.config, "DEFAULTS_DIR", defaults)
    cfg = load_config(overrides=["demo.rate_hz=5"])
    assert section(cfg, "demo", Demo).rate_hz == 5
    with pytest.raises(ConfigError, match=r"demo\.rate_hz"):
        section(load_config(overrides=["demo.rate_hz=-1"]), "demo", Demo)
    with pytest.raises(ConfigError, match=r"demo\.typo"):
        section({"demo": {"typo": 1}}, "demo", Demo)
    bad = tmp_path / "bad.json5"
    bad.write_text("{ demo: { rate_hz: ")
    with pytest.raises(ConfigError, match="JSON5"):
        load_config(bad)
    with pytest.raises(ConfigError, match=r"section\.key=value"):
        load_config(overrides=["nonsense"])


@pytest.mark.parametrize(("override", "message"), [
    ("nosection.key=3", r"--set nosection.key=3: unknown config section 'nosection' \(sections: base_driver, "),
    ("planner.max_speed=0.8", r"config field planner\.max_speed: unknown key \(known in planner: .*follower"),
    ("planner.grid.typo=1", r"config field planner\.grid\.typo: unknown key"),
    ("perception.levels.0=[8,12]", r"config field perception\.levels is a value, not a section"),
    ("memory.keyframes.anchor_level.x=1", r"memory\.keyframes\.anchor_level is a value"),
])
def test_set_rejects_unknown_sections_and_keys_naming_the_field(override, message):
    """`--set nosection.key=3` was accepted silently, by every command (issue 13)."""
    with pytest.raises(ConfigError, match=message):
        load_config(overrides=[override])
    with pytest.raises(ConfigError, match=message.replace(r"--set nosection.key=3: ", "")):
        import os

        os.environ["EZREAL_SET"] = override
        try:
            load_config()
        finally:
            del os.environ["EZREAL_SET"]


def test_set_accepts_free_maps_and_every_key_of_the_defaults():
    cfg = load_config(overrides=["perception.visibility.thresholds.hf:mine=[{r: 1.1, sigma: 0.01}]",
                                 "perception.fills_view.score.hf=0.4", "memory.reid.min_consistency_by_encoder.hf=0.7",
                                 "memory.keyframes.anchor_level=2", "perception.levels=[[8,12],[4,6],[2,3]]"])
    assert cfg["perception"]["visibility"]["thresholds"]["hf:mine"] == [{"r": 1.1, "sigma": 0.01}]
    assert cfg["memory"]["keyframes"]["anchor_level"] == 2
    # every leaf of the defaults is a key --set takes
    from shared.config import load_defaults

    def leaves(d, path=()):
        for k, v in d.items():
            yield from leaves(v, (*path, k)) if isinstance(v, dict) and v else [(*path, k)]

    load_config(overrides=[".".join(path) + "=null" for path in leaves(load_defaults())])


def test_config_file_keys_are_checked_too(tmp_path):
    f = tmp_path / "user.json5"
    f.write_text("{ planner: { follower: { max_linear: 0.5 } }, perception: { visibility: { thresholds: "
                 "{ hf: [{r: 1, sigma: 0}] } } } }")
    assert load_config(f)["planner"]["follower"]["max_linear"] == 0.5
    f.write_text("{ planer: { follower: { max_linear: 0.5 } } }")
    with pytest.raises(ConfigError, match=r"config file .*user\.json5: unknown config section 'planer'"):
        load_config(f)
    f.write_text("{ planner: { folower: { max_linear: 0.5 } } }")
    with pytest.raises(ConfigError, match=r"config field planner\.folower: unknown key"):
        load_config(f)


def test_set_with_an_object_merges_into_the_section_and_checks_its_keys(tmp_path):
    """Found in review: `--set SECTION={...}` replaced the section, dropping the user file's other
    values there without a word, and a typo inside the object was not named."""
    f = tmp_path / "user.json5"
    f.write_text("{ planner: { follower: { max_linear: 0.5, max_angular: 0.7 } } }")
    cfg = load_config(f, overrides=["planner.follower={max_linear: 0.4}"])
    assert cfg["planner"]["follower"]["max_linear"] == 0.4
    assert cfg["planner"]["follower"]["max_angular"] == 0.7  # the file's, kept
    with pytest.raises(ConfigError, match=r"config field planner\.follower\.max_liner: unknown key"):
        load_config(overrides=["planner.follower={max_liner: 0.4}"])
    # a free map takes new keys inside an object too
    cfg = load_config(overrides=["perception.visibility.thresholds={'hf:mine': [{r: 1.1, sigma: 0.01}]}"])
    assert cfg["perception"]["visibility"]["thresholds"]["hf:mine"] == [{"r": 1.1, "sigma": 0.01}]
    assert "compact" in cfg["perception"]["visibility"]["thresholds"]  # the shipped ones stay
