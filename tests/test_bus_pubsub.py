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
