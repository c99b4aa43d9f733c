"""Faults found in review of `ezreal bench range`, `bench perception` and `bench latency`: each test
fails on the code before the fix. Nothing here renders a full benchmark: the range CLI cases are
rejected before any view is rendered, the rest run on fakes."""

from __future__ import annotations

import argparse
import pickle
import random
import zlib
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from ezreal.cli import main
from ezreal.eval import range_eval as rev

sim = pytest.importorskip("services.base_driver.sim")
needs_sim = pytest.mark.skipif(not hasattr(sim, "Simulator"), reason="the simulator is not built in this checkout")


# --- bench range: arguments that make no sense ------------------------------------------------


@needs_sim
@pytest.mark.parametrize(("bad", "flag"), [
    (["--distances", "-10"], "--distances"),
    (["--distances", "nan"], "--distances"),
    (["--distances", "0"], "--distances"),
    (["--distances", "50,50"], "--distances"),          # each view counted twice: intervals on 2n
    (["--targets", "water_tower,water_tower"], "--targets"),
    (["--max-redraws", "-1"], "--max-redraws"),
    (["--jobs", "0"], "--jobs"),
    (["--threads", "0"], "--threads"),
])
def test_range_rejects_nonsense_arguments_naming_the_flag(tmp_path: Path, capsys: Any, bad: list[str],
                                                          flag: str) -> None:
    argv = ["bench", "range", "--views", "1", "--targets", "water_tower", "--encoders", "oracle",
            "--variants", "full", "--negatives", "none", "--distances", "10", "--out", str(tmp_path / "o"), *bad]
    rc = main(argv)
    err = capsys.readouterr().err.strip()
    assert rc == 2 and flag in err, err
    assert len(err.splitlines()) == 1
    assert not (tmp_path / "o" / "range.md").exists()


# --- bench range: a malformed cached view -------------------------------------------------------


def _view() -> rev.View:
    return rev.View("water_tower", 10.0, 0, 900_123, 0.0, "a water tower", rev.lighting(random.Random(0), 0.0))


@pytest.mark.parametrize("garbage", [b"not zlib at all", zlib.compress(b"truncated pickle"),
                                     zlib.compress(pickle.dumps({"rgb": None}))])
def test_malformed_render_cache_entry_is_rendered_again(tmp_path: Path, monkeypatch: Any, garbage: bytes) -> None:
    from ezreal.bench import range as rb

    calls: list[rev.View] = []

    def fake_render(view: rev.View, *_a: Any) -> rb.Rendered:
        calls.append(view)
        return rb.Rendered(np.zeros((4, 6, 3), np.uint8), np.zeros((4, 6), np.uint8), None, 1.5, 3, 0.5, 0.5,
                           view.seed, 0, 0.1)

    monkeypatch.setattr(rb, "render_view", fake_render)
    settings = {"render_cache": str(tmp_path), "distance_from": "edge", "min_visible_fraction": 0.25,
                "max_redraws": 6}
    cfg = sim.SimConfig()
    first = rb.cached_render(_view(), cfg, settings)
    (entry,) = list(tmp_path.glob("*.pkl.z"))
    assert rb.cached_render(_view(), cfg, settings).render_s == 0.0 and len(calls) == 1   # a hit
    entry.write_bytes(garbage)
    again = rb.cached_render(_view(), cfg, settings)
    assert len(calls) == 2 and isinstance(again, rb.Rendered)
    assert again.bearing_truth_deg == first.bearing_truth_deg
    assert isinstance(pickle.loads(zlib.decompress(entry.read_bytes())), rb.Rendered)       # overwritten


# --- bench range: a distance bin without target views --------------------------------------------


def _row(d: float, role: str = rev.TARGET_ROLE, det: bool = True) -> dict[str, Any]:
    target = role == rev.TARGET_ROLE
    return {"encoder": "oracle", "variant": "full", "distance_m": d, "target": "statue", "role": role,
            "detected": det, "target_absent": not target, "abs_error_deg": 3.0 if target else None,
            "penalised_error_deg": (3.0 if det else 180.0) if target else None, "view": 0,
            "level_r": "0.1;0.2", "level_sigma": "1;2"}


def test_report_survives_a_cell_with_target_absent_views_only() -> None:
    from ezreal.bench import range as rb

    rows = [_row(10.0), _row(150.0, role="turned", det=True)]
    meta = {"command": "x", "views": 1, "targets": ["statue"], "n_views": 2, "wall_s": 1.0, "cost": {},
            "thresholds": {"oracle": [[0.1, 1.0], [0.1, 1.0]]}}
    md = rb.markdown(rev.aggregate(rows), rows, ["oracle"], ["full"], [10.0, 150.0], meta)
    assert "| oracle | full | 100 / 3.0 | – |" in md
    assert "| oracle | full | – | 100 (n 1) |" in md         # its false detection is still reported


# --- bench perception ----------------------------------------------------------------------------


@pytest.mark.parametrize(("bad", "flag"), [
    (["--frames", "0"], "--frames"),
    (["--frames", "-3"], "--frames"),
    (["--threads", "0"], "--threads"),
    (["--width", "0"], "--width"),
    (["--hf-frames", "-1"], "--hf-frames"),
    (["--encoders", "oracle,bogus"], "--encoders"),
    (["--encoders", "oracle,oracle"], "--encoders"),
])
def test_perception_rejects_nonsense_arguments_naming_the_flag(capsys: Any, bad: list[str], flag: str) -> None:
    rc = main(["bench", "perception", "--json", "--encoders", "oracle", "--frames", "2", *bad])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and flag in err, err
    assert len(err.splitlines()) == 1


def test_every_perception_entry_is_timed_after_a_warm_up(tmp_path: Path, monkeypatch: Any) -> None:
    """The hf tile entry was timed from its first, cold frame: with --hf-frames 2 its median was the
    mean of a cold and a warm frame, while the dense entry it is divided by had warmed up."""
    from ezreal.bench import perception as pb
    from services.perception import pipeline
    from services.perception.encoders import hf

    class FakeHF:
        image_size, device, precision, name = 224, "cpu", "float32", "fake-hf"

        def __init__(self, *_a: Any, **_k: Any) -> None:
            pass

    class FakeSpec:
        n_tiles = 126

        def flat_boxes(self, h: int, w: int) -> tuple[np.ndarray, None]:
            return np.zeros((126, 4), np.int64), None

    class FakePipe:
        def __init__(self, enc: Any, opts: Any) -> None:
            self.spec = FakeSpec()

    warmups: dict[str, int] = {}

    def fake_time(pipe: Any, img: Any, aux: Any, frames: int, warmup: int) -> dict[str, float]:
        warmups[f"call{len(warmups)}"] = warmup
        return {"ms_per_frame": 10.0, "frames_per_s": 100.0, "tiles_per_s": 12600.0, "forward_ms": 9.0,
                "preprocess_ms": 0.5, "non_model_share": 0.1, "frames": frames, "tiles": 126,
                "minor_faults_per_frame": 0.0}

    monkeypatch.setattr(hf, "HFEncoder", FakeHF)
    monkeypatch.setattr(pipeline, "Pipeline", FakePipe)
    monkeypatch.setattr(pipeline.Options, "from_config", staticmethod(lambda *a, **k: None))
    monkeypatch.setattr(pb, "_hf_folder", lambda args, log: tmp_path)
    monkeypatch.setattr(pb, "_time_encoder", fake_time)
    monkeypatch.setattr(pb, "_pil_path", lambda *a, **k: {"pil_preprocess_ms": 1.0})
    monkeypatch.setattr(pb, "_gemm_gflops", lambda threads: 1.0)
    args = argparse.Namespace(json=True, frames=2, hf_frames=2, hf_dir=str(tmp_path), dense_frames=2,
                              encoders="hf-vit-b32", threads=1, device=None, precision=None, width=640,
                              height=480, config=None, overrides=[])
    assert pb.run(args) == 0
    assert warmups == {"call0": warmups["call0"]} and warmups["call0"] >= 1


# --- bench latency -------------------------------------------------------------------------------


def test_latency_rejects_an_encoder_named_twice() -> None:
    from ezreal.bench import latency as lb
    from shared.config import ConfigError

    args = argparse.Namespace(config=None, overrides=[], compare=[], frames=300, warmup=20, camera_hz=10.0,
                              scenario="open", encoders="compact,compact", impl=None)
    with pytest.raises(ConfigError, match="--encoders"):
        lb._check_args(args)


def test_a_run_that_timed_out_on_a_few_frames_does_not_meet_the_goal(tmp_path: Path, monkeypatch: Any) -> None:
    """Two fast frames joined out of --frames 300 before --timeout: p99 50 ms rests on 2 frames."""
    import zenoh

    from ezreal.bench import latency as lb
    from ezreal.commands import status
    from ezreal.eval import episode_runner
    from ezreal.eval.latency_join import Event
    from ezreal.ops import launch, supervisor
    from shared import bus as bus_mod

    class Ctx:
        def __init__(self, *_a: Any, **_k: Any) -> None:
            self.session = self

        def __enter__(self) -> Ctx:
            return self

        def __exit__(self, *_a: Any) -> None:
            return None

        def start(self, *_a: Any) -> None:
            return None

        def publisher(self, *_a: Any) -> Ctx:
            return self

        def put(self, *_a: Any) -> None:
            return None

        def close(self) -> None:
            return None

    events = []
    for k in range(2):
        stamp = 1000.0 + k
        events += [Event("target", stamp + 0.03, k, stamp, 20.0), Event("heading", stamp + 0.04, k),
                   Event("cmd", stamp + 0.05, k)]
    monkeypatch.setattr(zenoh, "open", lambda *_a, **_k: Ctx())
    monkeypatch.setattr(launch, "Launcher", Ctx)
    monkeypatch.setattr(bus_mod, "Bus", Ctx)
    monkeypatch.setattr(supervisor, "wait_for_port", lambda *_a: True)
    monkeypatch.setattr(episode_runner, "resolve_target", lambda spec: (None, "water_tower", "a water tower"))
    monkeypatch.setattr(episode_runner, "_hand_out_goal", lambda *_a, **_k: None)
    monkeypatch.setattr(episode_runner, "_check", lambda *_a: None)
    monkeypatch.setattr(status, "collect", lambda *_a: [])
    monkeypatch.setattr(lb._Observer, "attach", lambda self, bus: None)
    monkeypatch.setattr(lb._Observer, "snapshot", lambda self: list(events))
    args = argparse.Namespace(seed=1, scenario="open", config=None, impl=None, frames=300, warmup=0,
                              camera_hz=10.0, timeout=0.3)
    res = lb.measure("compact", args, [], tmp_path, lambda *a: None)
    assert res["frames"] == 2 and res["total_ms"]["p99"] == pytest.approx(50.0)
    assert res["complete"] is False
    assert res["meets_goal"] is False


def test_render_cost_is_over_the_views_actually_rendered() -> None:
    """A cache hit carries render_s 0: averaging it in halved the render cost with half the views cached."""
    from ezreal.bench import range as rb

    enc = {"oracle": {"full_ms": 5.0, "all_variants_s": 0.01}}
    timings = [{"render_s": 0.0, "redraws": 0, "encoders": enc}, {"render_s": 1.0, "redraws": 1, "encoders": enc}]
    cost = rb.cost_summary(timings, ["oracle"], 1)
    assert cost["render_s_per_view"] == pytest.approx(1.0)
    assert cost["render_views_per_s"] == pytest.approx(1.0)
    assert cost["oracle"]["frames_per_s"] == pytest.approx(200.0)
