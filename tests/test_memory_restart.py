"""Must-show: the real `ezreal run memory` process, kill -9 and restart.

The scripted sequence (visible for 4 s, then occluded for 8 s) goes over Zenoh to the service
running as a subprocess against this test's in-process router. The fused bearing must stay within
5 deg of the visible bearings' weighted mean; the process is SIGKILLed half-way through the
occlusion and restarted on the same --state-dir: the window is back and the rest of the sequence
gets exactly the headings an uninterrupted run (the pure core, same config) gives.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from test_memory_support import RATE_HZ, obs, scripted_sequence, visible_weighted_mean

from services.memory.config import memory_config
from services.memory.impls import make_core
from services.memory.store import WindowStore
from shared.bus import Bus
from shared.config import REPO_ROOT, load_config
from shared.geometry import angle_diff
from shared.health import HealthCounters
from shared.testing import LocalGraph, wait_for

ROBOT = "test"
PYTHON = str(Path(sys.executable))


class Service:
    """`python -m ezreal.cli run memory ...` as a child process, killed in finally."""

    def __init__(self, graph: LocalGraph, state_dir: Path, log: Path, impl: str = "fused") -> None:
        self.log = log
        cmd = [PYTHON, "-m", "ezreal.cli", "run", "memory", "--profile", "test", "--connect", graph.endpoint,
               "--robot", ROBOT, "--state-dir", str(state_dir), "--impl", impl]
        env = {k: v for k, v in os.environ.items() if not k.startswith("EZREAL_")}
        with open(log, "ab") as f:
            self.proc = subprocess.Popen(cmd, cwd=REPO_ROOT, env=env, stdout=f, stderr=subprocess.STDOUT)

    def kill9(self) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGKILL)
        self.proc.wait(10)

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(10)
            except subprocess.TimeoutExpired:
                self.kill9()

    def output(self) -> str:
        return self.log.read_text(errors="replace")[-3000:]


class Driver:
    def __init__(self, graph: LocalGraph) -> None:
        self.bus = Bus(graph.session(), ROBOT, HealthCounters("driver", "test"))
        self.headings = self.bus.subscribe("memory/heading", depth=4096)
        self.pub = self.bus.publisher("perception/target")
        self.got: dict[int, object] = {}

    def collect(self) -> dict:
        for h in self.headings.drain():
            self.got[h.seq] = h
        return self.got

    def step(self, o, timeout: float = 10.0):
        self.pub.put(o)
        assert wait_for(lambda: o.seq in self.collect(), timeout), f"no heading for seq {o.seq}"
        return self.got[o.seq]


def wait_up(drv: Driver, svc: Service, timeout: float = 30.0) -> None:
    ok = wait_for(lambda: drv.pub.has_subscribers() or svc.proc.poll() is not None, timeout, 0.05)
    assert ok and svc.proc.poll() is None, f"service did not come up:\n{svc.output()}"


def test_kill9_restart_keeps_the_window_and_the_heading(tmp_path):
    cfg = memory_config(load_config())
    seq = scripted_sequence()
    n_vis = sum(o.visibility == "visible" for o in seq)
    cut = n_vis + int(4.0 * RATE_HZ)  # kill 4 s into the 8 s occlusion
    reference = make_core("fused", cfg)
    expected = [reference.observe(o).heading for o in seq]

    state_dir = tmp_path / "state"
    log = tmp_path / "service.log"
    services: list[Service] = []
    with LocalGraph() as graph:
        try:
            drv = Driver(graph)
            services.append(Service(graph, state_dir, log))
            wait_up(drv, services[-1])
            for o in seq[:cut]:
                drv.step(o)
            services[-1].kill9()
            assert services[-1].proc.returncode == -signal.SIGKILL
            # the router drops the dead process's subscriber; only then is "subscribed" news again
            assert wait_for(lambda: not drv.pub.has_subscribers(), 10.0)
            on_disk = WindowStore(state_dir / f"window-{ROBOT}.msgpack").load()
            assert on_disk.status == "ok", on_disk.reason
            kept = [k.seq for k in on_disk.state.keyframes]
            assert kept == [k.seq for k in reference.window], "window on disk differs from the reference"

            services.append(Service(graph, state_dir, log))
            wait_up(drv, services[-1])
            for o in seq[cut:]:
                drv.step(o)
        finally:
            for s in services:
                s.stop()
        assert "restored" in services[-1].output()

    got = [drv.got[o.seq] for o in seq]
    # 1. the same headings as an uninterrupted run, before and after the kill
    for g, e in zip(got, expected, strict=True):
        assert _same(g, e), (g, e)
    # 2. within 5 deg of the last visible bearings' weighted mean, on both sides of the kill
    ref = visible_weighted_mean(seq, seq[-1].stamp, cfg.fusion.half_life_s)
    occluded = got[n_vis:]
    assert all(h.source == "fused" for h in occluded)
    worst = max(abs(angle_diff(h.bearing_world, ref)) for h in occluded)
    assert worst < 0.0873, f"fused bearing {worst:.4f} rad from the weighted mean"  # 5 deg
    assert got[cut].keyframe_count == got[cut - 1].keyframe_count == len(kept)


def _same(a, b) -> bool:
    da, db = a.model_dump(), b.model_dump()
    for k in da:
        x, y = da[k], db[k]
        if isinstance(x, float):
            if abs(x - y) > 1e-9:
                return False
        elif isinstance(x, np.ndarray):
            if x.shape != y.shape or not np.allclose(x, y, atol=1e-6):
                return False
        elif x != y:
            return False
    return True


def test_kill9_mid_stream_loses_at_most_the_frames_in_flight(tmp_path):
    """Frames streamed ~100 ahead of the answers, the process SIGKILLed mid-stream: the window on
    disk holds every keyframe whose heading was published (persist happens before publish), and is
    exactly the window of some frame at or after the last answered one."""
    cfg = memory_config(load_config())
    seq = [obs(k, 10.0 + 0.1 * k, 0.01 * k, position=(0.2 * k, 0.0, 0.0)) for k in range(1000)]
    reference = make_core("fused", cfg)
    admitted = [o.seq for o in seq if reference.observe(o).admitted]
    state_dir = tmp_path / "state"
    with LocalGraph() as graph:
        svc = Service(graph, state_dir, tmp_path / "service.log")
        try:
            drv = Driver(graph)
            wait_up(drv, svc)
            for o in seq:
                drv.pub.put(o)
                assert wait_for(lambda o=o: len(drv.collect()) >= o.seq - 100, 10.0), svc.output()
                if len(drv.got) >= 300:
                    break
            svc.kill9()
        finally:
            svc.stop()
        answered = max(drv.collect())
    assert 299 <= answered < 999  # killed mid-stream, not after the end
    kept = [k.seq for k in WindowStore(state_dir / f"window-{ROBOT}.msgpack").load().state.keyframes]
    n = cfg.keyframes.window_size

    def window_after(p: int) -> list[int]:
        return [s for s in admitted if s <= p][-n:]

    assert any(kept == window_after(p) for p in range(answered, len(seq))), (kept, window_after(answered))


@pytest.mark.parametrize("impl", ["fixed-heading", "latest"])
def test_baselines_run_as_services_that_status_lists_under_their_impl_names(tmp_path, impl):
    """Must-show: `ezreal run memory --impl <baseline>` is listed by `ezreal status --json`."""
    with LocalGraph() as graph:
        svc = Service(graph, tmp_path / "state", tmp_path / "service.log", impl=impl)
        try:
            drv = Driver(graph)
            wait_up(drv, svc)
            assert drv.step(obs(0, 1.0, 0.3)).impl == impl
            out = subprocess.run(
                [PYTHON, "-m", "ezreal.cli", "status", "--json", "--profile", "test", "--connect", graph.endpoint,
                 "--robot", ROBOT], cwd=REPO_ROOT, capture_output=True, text=True, timeout=60,
                env={k: v for k, v in os.environ.items() if not k.startswith("EZREAL_")})
            assert out.returncode == 0, out.stderr
            services = json.loads(out.stdout)["services"]
            mem = [s for s in services if s["role"] == "memory"]
            assert [s["impl"] for s in mem] == [impl]
            assert mem[0]["health"]["msgs_out"] >= 1 and mem[0]["health"]["extra"]["observations"] == 1
        finally:
            svc.stop()
        assert svc.proc.returncode == 0, svc.output()  # SIGTERM: a clean stop
