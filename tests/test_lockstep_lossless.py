"""Lockstep sources publish every frame to every subscriber: their publishers block on congestion.

Found by CI (test_camera_lockstep_episode: 15 camera/rgb frames recorded of 16 answered, on a
loaded 2-core machine): camera streams drop on congestion (QoS.STREAM), and in lockstep the
driver re-sends frame k only until the loop's own consumer answers it, so a frame the router
dropped on its way to a recorder is lost for good although the loop waited for it anyway.
"""

from __future__ import annotations

import logging
import threading

import numpy as np
import pytest
import zenoh

from services.base_driver.sim.config import load_sim_config
from services.base_driver.sim.node import SimDriverNode
from services.camera.config import CameraConfig, FolderSettings
from services.camera.frames import CameraModel
from services.camera.node import CameraNode
from services.camera.sources.folder import FolderSource, write_frame, write_model
from shared.bus import Bus
from shared.config import load_config
from shared.health import HealthCounters
from shared.runner import NodeContext

BLOCK, DROP = "BLOCK", "DROP"


def _ctx(graph) -> NodeContext:
    bus = Bus(graph.session(), "test", HealthCounters("t", "t"))
    return NodeContext(bus=bus, clock=None, health=bus.health, log=logging.getLogger("test"), robot="test",
                       stop=threading.Event())


def _congestion(node) -> dict[str, str]:
    """Each publisher's congestion control by stream, as "BLOCK" or "DROP" (the enum is unhashable)."""
    return {s: _name(p._pub.congestion_control) for s, p in node.pub.items()}


def _name(cc: zenoh.CongestionControl) -> str:
    return "BLOCK" if cc == zenoh.CongestionControl.BLOCK else "DROP" if cc == zenoh.CongestionControl.DROP else "?"


@pytest.mark.timeout(60)
def test_a_lossless_publisher_blocks_and_keeps_its_streams_priority(graph):
    bus = Bus(graph.session(), "test", HealthCounters("t", "t"))
    try:
        plain, lossless = bus.publisher("camera/rgb"), bus.publisher("camera/rgb", lossless=True)
        assert _name(plain._pub.congestion_control) == DROP  # live: a late frame is worth nothing
        assert _name(lossless._pub.congestion_control) == BLOCK
        assert lossless._pub.priority == plain._pub.priority
    finally:
        bus.close()


def _sim_node(lockstep: bool) -> SimDriverNode:
    return SimDriverNode(load_sim_config(load_config()), seed=1, scenario="open", target="statue",
                         lockstep=lockstep, publish_segmentation=True, max_sim_time=1.0, goal_prompt=None)


@pytest.mark.timeout(60)
@pytest.mark.parametrize("lockstep", [True, False])
def test_the_simulated_driver_blocks_on_congestion_in_lockstep_only(graph, lockstep):
    node, ctx = _sim_node(lockstep), _ctx(graph)
    try:
        node.setup(ctx)
        got = _congestion(node)
        if lockstep:
            assert set(got.values()) == {BLOCK}, got
        else:
            assert got["camera/rgb"] == got["camera/depth"] == got["camera/segmentation"] == DROP
    finally:
        node.teardown()
        ctx.bus.close()


@pytest.mark.timeout(60)
@pytest.mark.parametrize("lockstep", [True, False])
def test_the_camera_service_blocks_on_congestion_in_folder_lockstep_only(graph, tmp_path, lockstep):
    folder = tmp_path / "frames"
    write_model(folder, CameraModel(8, 6, np.array([[5.0, 0.0, 4.0], [0.0, 5.0, 3.0], [0.0, 0.0, 1.0]])))
    write_frame(folder, "0000", np.zeros((6, 8, 3), np.uint8), np.ones((6, 8), np.float32), 1.0)
    cfg = CameraConfig(source="folder", folder=FolderSettings(path=str(folder), lockstep=lockstep, loop=False))
    node, ctx = CameraNode(cfg, lambda: FolderSource(cfg.folder)), _ctx(graph)
    try:
        node.setup(ctx)
        got = _congestion(node)
        assert set(got.values()) == ({BLOCK} if lockstep else {DROP, BLOCK}), got  # camera/info is state
        if not lockstep:
            assert got["camera/rgb"] == got["camera/depth"] == DROP
    finally:
        node.teardown()
        ctx.bus.close()
