"""The Scout node over real Zenoh: cmd_vel in over an in-process router, CAN out to an emulated base.

The whole chain the robot runs, minus the wires: a planner-like publisher -> Zenoh -> ScoutNode ->
python-can virtual bus -> emulated Scout-Mini -> 0x311/0x211 back -> odom and base/status on Zenoh.
Killing the publisher must put a zero 0x111 on the bus within 300 ms.
"""

from __future__ import annotations

import threading
import time

import can

from services.base_driver.scout import protocol as p
from services.base_driver.scout.config import ScoutConfig
from services.base_driver.scout.node import ScoutNode
from services.base_driver.scout.testing import unique_channel
from shared import messages as m
from shared.bus import Bus
from shared.health import HealthCounters
from shared.testing import wait_for


class Sniffer:
    """Records every 0x111 the driver sends, with the send time the virtual bus stamps (time.time())."""

    def __init__(self, channel: str) -> None:
        self.bus = can.Bus(interface="virtual", channel=channel)
        self.proto = p.ScoutProtocol()
        self.frames: list[tuple[float, p.MotionCommand]] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            msg = self.bus.recv(timeout=0.05)
            if msg is not None and msg.arbitration_id == p.FrameId.MOTION_COMMAND:
                self.frames.append((msg.timestamp, self.proto.decode(msg)))

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2)
        self.bus.shutdown()


def test_cmd_vel_over_zenoh_moves_the_emulated_base_and_publisher_loss_stops_it(graph):
    channel = unique_channel("scout-node")
    cfg = ScoutConfig.model_validate({"can": {"interface": "virtual", "channel": channel}})
    sniffer = Sniffer(channel)
    node = ScoutNode(cfg, emulate=True)
    graph.start(node, robot="test")
    client = Bus(graph.session(), "test", HealthCounters("planner", "test"))
    odom = client.subscribe("odom")
    status = client.subscribe("base/status")
    pub = client.publisher("cmd_vel")
    estop = client.publisher("base/estop")
    try:
        assert wait_for(lambda: pub.has_subscribers() and odom.latest() is not None, timeout=15)
        assert wait_for(lambda: status.latest() is not None and status.latest().control_mode == "can_command",
                        timeout=10), status.latest()
        assert sniffer.frames and all(f.linear == 0.0 for _, f in sniffer.frames)  # nothing moved yet

        last_put = 0.0
        end = time.monotonic() + 1.5
        while time.monotonic() < end:  # a planner at 20 Hz
            pub.put(m.Twist(linear=0.4, angular=0.2, source="test"))
            last_put = time.time()
            time.sleep(0.05)
        moving = odom.latest()
        pub.undeclare()  # the publisher dies
        time.sleep(0.6)

        assert moving.linear > 0.3 and moving.angular > 0.1, moving  # odom shows the motion ...
        o = odom.latest()
        assert o.pose.position[0] > 0.2 and o.linear == 0.0, o  # ... and the pose it produced
        after = [(t, f) for t, f in sniffer.frames if t > last_put]
        first_zero = next(t for t, f in after if f.linear == 0.0 and f.angular == 0.0)
        latency = first_zero - last_put
        print(f"watchdog latency over Zenoh: {latency * 1000:.0f} ms")
        assert latency <= 0.3, f"zero command {latency * 1000:.0f} ms after the last cmd_vel"
        assert all(f.linear == 0.0 for t, f in after if t > first_zero)
        assert node.emulator is not None and node.emulator.v == 0.0

        st = status.latest()
        assert st.driver == "scout" and st.battery_voltage == 26.4 and not st.rc_override and not st.faults

        estop.put(m.EmergencyStop(engage=True, reason="test"))
        assert wait_for(lambda: status.latest().estop, timeout=5)
        assert any(f.startswith("estop_latched: test") for f in status.latest().faults)
    finally:
        client.close()
        graph.close()  # stops the node (teardown sends the zero frames) before the sniffer goes
        sniffer.close()
    tail = sniffer.frames[-5:]
    assert len(tail) == 5 and all(f.linear == 0.0 for _, f in tail)


def test_control_loop_keeps_50hz_and_the_watchdog_on_the_wall_clock():
    """The CAN loop needs nothing from Zenoh or the node loop: with neither running, it streams and
    the watchdog fires on time."""
    from services.base_driver.scout.driver import ControlLoop, ScoutDriverCore
    from services.base_driver.scout.emulator import EmulatorLoop, ScoutEmulator

    channel = unique_channel("scout-loop")
    cfg = ScoutConfig.model_validate({"can": {"interface": "virtual", "channel": channel}})
    emu = ScoutEmulator(can.Bus(interface="virtual", channel=channel, preserve_timestamps=True), cfg.emulator)
    emu_loop = EmulatorLoop(emu, cfg.emulator.tick_period_s)
    sniffer = Sniffer(channel)
    core = ScoutDriverCore(cfg, lambda: can.Bus(interface="virtual", channel=channel))
    loop = ControlLoop(core, cfg.control.period_s)
    emu_loop.start()
    loop.start()
    try:
        assert wait_for(lambda: core.state.value == "active", timeout=5)
        core.submit_command(0.3, 0.0, time.monotonic())
        t_cmd = time.time()
        time.sleep(1.0)
        window = [t for t, _ in sniffer.frames if t_cmd <= t <= t_cmd + 1.0]
        assert 45 <= len(window) <= 52, len(window)  # 50 Hz
        first_zero = next(t for t, f in sniffer.frames if t > t_cmd and f.linear == 0.0)
        assert first_zero - t_cmd <= 0.3
        assert any(f.linear > 0.0 for t, f in sniffer.frames if t_cmd < t < first_zero)
    finally:
        loop.stop()
        core.shutdown()
        emu_loop.stop()
        emu.bus.shutdown()
        sniffer.close()


def _drive_scout(channel: str, graph) -> ScoutNode:
    """A ScoutNode with its emulator on a virtual `channel`, running on the graph."""
    cfg = ScoutConfig.model_validate({"can": {"interface": "virtual", "channel": channel}})
    node = ScoutNode(cfg, emulate=True)
    graph.start(node, robot="test")
    return node


def _first_zero_after(sniffer: Sniffer, t: float) -> float | None:
    return next((ts for ts, f in list(sniffer.frames) if ts >= t and f.linear == 0.0 and f.angular == 0.0), None)


def test_cmd_vel_handed_to_the_core_is_not_counted_as_a_drop(graph):
    """Found in review: cmd_vel and base/estop were subscribed with depth=4 and the inbox was never
    drained (on_message hands each message to the core), so the full queue counted a health drop for
    nearly every cmd_vel delivered."""
    node = _drive_scout(unique_channel("scout-node-drops"), graph)
    pub = Bus(graph.session(), "test", HealthCounters("x", "y")).publisher("cmd_vel")
    try:
        assert wait_for(lambda: pub.has_subscribers() and node.core is not None, timeout=15)
        for _ in range(50):
            pub.put(m.Twist(linear=0.1))
            time.sleep(0.005)
        assert wait_for(lambda: node.core.counters.commands_accepted >= 50, timeout=5)
        assert node.ctx.health.drops == 0
    finally:
        graph.close()


def test_commander_token_loss_zeroes_the_base_within_100ms(graph):
    """kill -9 of the planner: its liveliness token vanishes ~10 ms later and the driver puts a zero
    0x111 on the bus at once (the old driver waited for its 250 ms watchdog: ~265 ms)."""
    from shared import keys

    channel = unique_channel("scout-node-cmdr")
    sniffer = Sniffer(channel)
    node = _drive_scout(channel, graph)
    planner = graph.session()
    token = planner.liveliness().declare_token(keys.alive("test", "planner", "test"))
    pbus = Bus(planner, "test", HealthCounters("planner", "test"))
    pub = pbus.publisher("cmd_vel")
    status = Bus(graph.session(), "test", HealthCounters("x", "y")).subscribe("base/status")
    try:
        assert wait_for(lambda: pub.has_subscribers() and node.core is not None
                        and node.core.state.value == "active", timeout=15)
        end = time.monotonic() + 1.5
        while time.monotonic() < end:
            pub.put(m.Twist(linear=0.8, source="planner"))
            time.sleep(0.05)
        assert node.emulator is not None and node.emulator.v > 0.7
        t_kill = time.time()
        token.undeclare()
        planner.close()
        assert wait_for(lambda: _first_zero_after(sniffer, t_kill) is not None, timeout=2)
        latency = _first_zero_after(sniffer, t_kill) - t_kill
        print(f"zero 0x111 {latency * 1000:.0f} ms after the commander's token vanished")
        assert latency <= 0.1, f"zero command {latency * 1000:.0f} ms after the token vanished"
        assert node.core.counters.commander_stops == 1
        assert wait_for(lambda: status.latest() is not None
                        and any(f.startswith("commander_lost") for f in status.latest().faults), timeout=3)
    finally:
        graph.close()
        sniffer.close()


def test_router_loss_zeroes_the_base_within_100ms():
    """The router gone (its session closed under the driver's): the driver's last link closes and it
    stops at once, not after the watchdog."""
    from shared.testing import LocalGraph

    channel = unique_channel("scout-node-bus")
    sniffer = Sniffer(channel)
    graph = LocalGraph()
    try:
        node = _drive_scout(channel, graph)
        pub = Bus(graph.session(), "test", HealthCounters("x", "y")).publisher("cmd_vel")
        assert wait_for(lambda: pub.has_subscribers() and node.core is not None
                        and node.core.state.value == "active", timeout=15)
        end = time.monotonic() + 1.5
        while time.monotonic() < end:
            pub.put(m.Twist(linear=0.8))
            time.sleep(0.05)
        assert node.emulator is not None and node.emulator.v > 0.7
        t_cut = time.time()
        graph.router.close()
        assert wait_for(lambda: _first_zero_after(sniffer, t_cut) is not None, timeout=2)
        latency = _first_zero_after(sniffer, t_cut) - t_cut
        print(f"zero 0x111 {latency * 1000:.0f} ms after the router closed")
        assert latency <= 0.1, f"zero command {latency * 1000:.0f} ms after the router closed"
        assert node.core.counters.bus_stops == 1
    finally:
        graph.close()
        sniffer.close()
