"""Two real Zenoh sessions on loopback exchanging typed messages through a router."""

from __future__ import annotations

import numpy as np

from shared import messages as m
from shared.bus import Bus
from shared.health import HealthCounters
from shared.testing import wait_for


def test_two_sessions_exchange_messages(graph):
    a = Bus(graph.session(), "test", HealthCounters("a", "x"))
    b = Bus(graph.session(), "test", HealthCounters("b", "x"))
    inbox = b.subscribe("camera/depth")
    twists = b.subscribe("cmd_vel", depth=16)
    pub_d = a.publisher("camera/depth")
    pub_t = a.publisher("cmd_vel")
    assert wait_for(lambda: pub_d.has_subscribers() and pub_t.has_subscribers())
    depth = np.full((48, 64), 3.5, np.float32)
    pub_d.put(m.DepthImage(seq=7, stamp=1.0, depth=depth))
    for i in range(5):
        pub_t.put(m.Twist(linear=0.1 * i, seq=i))
    assert wait_for(lambda: inbox.latest() is not None and len(twists._queue) == 5)
    got = inbox.take()
    assert got.seq == 7 and np.array_equal(got.depth, depth)
    assert inbox.take() is None  # latest-only: nothing new
    assert [t.seq for t in twists.drain()] == [0, 1, 2, 3, 4]
    a.close()
    b.close()


def test_malformed_payload_is_counted_not_raised(graph):
    health = HealthCounters("b", "x")
    b = Bus(graph.session(), "test", health)
    inbox = b.subscribe("cmd_vel", depth=4)
    s = graph.session()
    pub = s.declare_publisher("ezreal/test/cmd_vel")
    assert wait_for(lambda: bool(pub.matching_status.matching))
    pub.put(b"\x93\xa5Twist\x01")  # truncated envelope
    from shared.codec import encode

    pub.put(encode(m.Twist(linear=0.2)))
    assert wait_for(lambda: inbox.latest() is not None)
    assert health.decode_errors == 1 and inbox.latest().linear == 0.2
    b.close()


def test_rejections_are_counted_per_stream_and_by_kind(graph):
    """What health shows of a malformed flood: a counter per stream and a few stable kinds."""
    import zenoh

    health = HealthCounters("b", "x")
    b = Bus(graph.session(), "test", health)
    b.subscribe("cmd_vel", depth=4)
    b.subscribe("odom", depth=4)
    assert b.errors_by_stream == {"cmd_vel": 0, "odom": 0}  # keys exist before anything is counted
    s = graph.session()
    pub = s.declare_publisher("ezreal/test/cmd_vel", congestion_control=zenoh.CongestionControl.BLOCK)
    assert wait_for(lambda: bool(pub.matching_status.matching))
    rng = np.random.default_rng(0)
    for i in range(100):
        pub.put(b"\xc1" + rng.bytes(i))  # 0xc1 is never valid msgpack
    assert wait_for(lambda: b.errors_by_stream["cmd_vel"] == 100)
    assert health.decode_errors == 100 and health.errors_by_reason == {"cmd_vel: not msgpack": 100}
    b.reject("odom", "size: does not fit", "a node's own check")  # what a node reports the same way
    snap = health.snapshot(0.0)
    assert snap.decode_errors == 101 and snap.extra["decode_errors_by_stream"] == {"cmd_vel": 100, "odom": 1}
    assert snap.extra["decode_errors_by_reason"]["odom: size: does not fit"] == 1
    b.close()


def test_open_session_waits_for_the_router_then_fails_in_one_line():
    import time

    import pytest

    from shared.bus import BusUnavailable, open_session, zenoh_config
    from shared.testing import free_port

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    t0 = time.monotonic()
    with pytest.raises(BusUnavailable) as exc:
        open_session(zenoh_config("robot", connect=[endpoint]), 0.5)
    assert 0.4 < time.monotonic() - t0 < 5.0
    msg = str(exc.value)
    assert "\n" not in msg and f"no Zenoh router at {endpoint} after 0.5 s" in msg and "ezreal router" in msg


def test_open_session_connects_to_a_router_that_comes_up_while_it_waits():
    import threading
    import time

    import zenoh

    from shared.bus import open_session, zenoh_config
    from shared.testing import free_port, session_config

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    routers: list = []
    threading.Timer(0.5, lambda: routers.append(zenoh.open(session_config("router", [endpoint], [])))).start()
    t0 = time.monotonic()
    try:
        with open_session(zenoh_config("robot", connect=[endpoint]), 10.0) as session:
            assert session.info.zid() is not None
        assert time.monotonic() - t0 < 8.0
    finally:
        for _ in range(50):
            if routers:
                break
            time.sleep(0.1)
        for r in routers:
            r.close()
