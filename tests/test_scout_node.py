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
