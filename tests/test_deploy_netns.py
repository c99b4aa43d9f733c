"""Two hosts, one link: remote perception across network namespaces "robot" and "workstation".

The robot namespace runs the real router (`ezreal router --profile router-remote`, mutual TLS on
loopback and on the veth address); the workstation is a TLS client of it, as remote perception is.
Measured and printed: latency and link bandwidth of 640x480 frames raw vs JPEG over a link shaped
to 100 Mbit/s; the gap when the link is cut and restored. Checked: what the ACL allows crosses
(camera frames to perception, perception/target back), and no unauthenticated or unauthorised peer
on the workstation gets a cmd_vel to a subscriber on the robot.

`deployment` is the fixture to reuse for a full sim episode across the link: it yields the started
router and both namespaces (`hosts.robot.python(...)`, `hosts.router_endpoint`, `hosts.cert_dir`).
"""

from __future__ import annotations

import itertools
import json
import os
import signal
import time

import json5
import netns
import pytest
from netns import PROBE, TwoHosts, wait_for

from shared.config import CONFIG_DIR

REASON = netns.unavailable_reason()
pytestmark = [pytest.mark.skipif(REASON is not None, reason=f"two-namespace harness unavailable: {REASON}"),
              pytest.mark.timeout(120)]
LINK_RATE = "100mbit"
FRAME_HZ = 15.0
LEASE_MS = json5.loads((CONFIG_DIR / "zenoh" / "workstation.json5").read_text())["transport"]["link"]["tx"]["lease"]


@pytest.fixture(scope="module")
def deployment(tmp_path_factory) -> TwoHosts:
    """Namespaces + veth + certificates + a running router-remote router in the robot namespace."""
    with netns.two_hosts(tmp_path_factory.mktemp("netns")) as hosts:
        hosts.start_router()
        yield hosts


def probe(hosts: TwoHosts, where: str, name: str, cmd: str, identity: str | None, *args: str,
          connect: str | None = None):
    host = hosts.robot if where == "robot" else hosts.workstation
    connect = connect or (hosts.local_endpoint if where == "robot" else hosts.router_endpoint)
    ident = ["--identity", identity] if identity else []
    # The workstation profile turns shared memory off: both namespaces see the same /dev/shm, and
    # zenoh would otherwise hand frames over through it, the link carrying only descriptors.
    profile = "robot-remote" if where == "robot" else "workstation"
    return host.python(PROBE, cmd, "--profile", profile, "--connect", connect, "--tls-dir", str(hosts.cert_dir),
                       *ident, *args, name=name)


def events(hosts: TwoHosts, name: str) -> list[dict]:
    path = next(p for h in (hosts.robot, hosts.workstation) if (p := h.logs / f"{name}.out").exists())
    return [json.loads(line) for line in path.read_text().splitlines() if line.startswith("{")]


def start_sink(hosts: TwoHosts, where: str, name: str, identity: str, streams: str, *extra: str):
    ready = hosts.tmp / f"{name}.ready"
    proc = probe(hosts, where, name, "sub", identity, "--streams", streams, "--duration", "60",
                 "--ready-file", str(ready), *extra)
    wait_for(lambda: ready.exists() or proc.poll() is not None, 20, f"{name} to subscribe")
    assert proc.poll() is None, hosts.log(name)
    return proc


def finish(proc, timeout: float = 20) -> int:
    """SIGTERM a sink (it then prints what it received) and wait for it."""
    if proc.poll() is None:
        os.killpg(proc.pid, signal.SIGTERM)
    return proc.wait(timeout)


def pct(values: list[float], q: float) -> float:
    s = sorted(values)
    return s[min(len(s) - 1, int(q * len(s)))] if s else float("nan")


def report(title: str, rows: list[str], capsys) -> None:
    with capsys.disabled():
        print(f"\n--- {title} ---")
        for row in rows:
            print("   " + row)


def test_frames_cross_the_link_jpeg_vs_raw(deployment: TwoHosts, capsys):
    hosts = deployment
    hosts.shape(LINK_RATE)
    sink = start_sink(hosts, "workstation", "ws-frames", "perception", "camera/rgb,camera/rgb_jpeg", "--decode")
    figures = {}
    for kind, stream in (("raw", "camera/rgb"), ("jpeg", "camera/rgb_jpeg")):
        before = hosts.robot.stats()["tx_bytes"]
        t0 = time.monotonic()
        pub = probe(hosts, "robot", f"pub-{kind}", "pub", "base_driver", "--stream", stream, "--kind", kind,
                    "--quality", "80", "--count", "45", "--rate", str(FRAME_HZ), "--linger", "0.5")
        assert pub.wait(60) == 0, hosts.log(f"pub-{kind}")
        figures[kind] = {"link_bytes": hosts.robot.stats()["tx_bytes"] - before, "wall_s": time.monotonic() - t0,
                         "pub": next(e for e in events(hosts, f"pub-{kind}") if e["event"] == "pub_done")}
    assert finish(sink) == 0, hosts.log("ws-frames")
    samples = [e for e in events(hosts, "ws-frames") if e["event"] == "sample"]
    rows = [f"640x480 rgb at {FRAME_HZ:.0f} Hz, robot -> workstation over TLS, link shaped to {LINK_RATE}"]
    for kind, stream in (("raw", "camera/rgb"), ("jpeg", "camera/rgb_jpeg")):
        got = [s for s in samples if s["key"].endswith("/" + stream)]
        f = figures[kind]
        sent = f["pub"]["sent"]
        link = [(s["t_recv"] - s["t_sent"]) * 1e3 for s in got]
        e2e = [(s["t_done"] - s["t_capture"]) * 1e3 for s in got if "t_done" in s]
        f.update(received=len(got), sent=sent, link_ms_p50=pct(link, 0.5), link_ms_p95=pct(link, 0.95),
                 e2e_ms_p50=pct(e2e, 0.5), bytes_per_frame=f["link_bytes"] / max(1, len(got)),
                 mbit_s=f["link_bytes"] * 8 / 1e6 / (sent / FRAME_HZ))
        rows.append(f"{kind:>4}: {len(got)}/{sent} frames, payload {f['pub']['mean_payload'] / 1e3:.0f} kB, "
                    f"on the wire {f['bytes_per_frame'] / 1e3:.0f} kB per delivered frame = {f['mbit_s']:.1f} Mbit/s; "
                    f"latency put->recv p50 {f['link_ms_p50']:.1f} ms p95 {f['link_ms_p95']:.1f} ms, "
                    f"capture->decoded p50 {f['e2e_ms_p50']:.1f} ms (encode {f['pub']['encode_ms_p50']:.1f} ms)")
    report("remote perception link", rows, capsys)
    raw, jpeg = figures["raw"], figures["jpeg"]
    assert jpeg["received"] >= 0.9 * jpeg["sent"], rows
    assert raw["received"] >= 1, rows
    assert jpeg["bytes_per_frame"] < 0.2 * raw["bytes_per_frame"], rows
    assert jpeg["link_ms_p50"] < raw["link_ms_p50"], rows


def test_unauthorised_peers_cannot_command_the_robot(deployment: TwoHosts, capsys):
    hosts = deployment
    sink = start_sink(hosts, "robot", "robot-sink", "base_driver", "cmd_vel,perception/target")
    lan = hosts.robot.addr
    attempts = {
        # name: (identity, stream, endpoint)
        "anonymous": (None, "cmd_vel", None),                       # TLS without a client certificate
        "plain-tcp": ("planner", "cmd_vel", f"tcp/{lan}:{hosts.port}"),  # no TLS at all
        "plain-7447": ("planner", "cmd_vel", f"tcp/{lan}:7447"),    # no plain listener on the LAN
        "perception": ("perception", "cmd_vel", None),              # authenticated, not authorised
        "tools": ("tools", "cmd_vel", None),
        "intruder": ("intruder", "cmd_vel", None),                  # our CA, a name the ACL does not know
        "target": ("perception", "perception/target", None),        # what perception may publish
        "planner": ("planner", "cmd_vel", None),                    # positive control: the path works
    }
    procs = {}
    for name, (identity, stream, endpoint) in attempts.items():
        procs[name] = probe(hosts, "workstation", f"peer-{name}", "pub", identity, "--stream", stream,
                            "--tag", name, "--count", "10", "--rate", "20", "--wait-match", "2",
                            connect=endpoint)
    codes = {name: p.wait(60) for name, p in procs.items()}
    time.sleep(0.3)
    assert finish(sink) == 0, hosts.log("robot-sink")
    got = [e for e in events(hosts, "robot-sink") if e["event"] == "sample"]
    tags = sorted({(e["key"].rsplit("/", 1)[-1], e["tag"].split(":")[0]) for e in got})
    router_log = hosts.log("router")
    report("unauthorised peers", [f"exit codes: {codes}", f"delivered (stream, sender): {tags}"], capsys)
    for name in ("anonymous", "plain-tcp", "plain-7447"):
        assert codes[name] == 3, (name, hosts.log(f"peer-{name}"))  # the session never opened
    assert all(codes[n] == 0 for n in ("perception", "tools", "intruder", "target", "planner")), codes
    assert tags == [("cmd_vel", "planner"), ("target", "target")], tags
    for line in ("DENIED Put (ingress) on ezreal/scout/cmd_vel from cn=perception",
                 "DENIED Put (ingress) on ezreal/scout/cmd_vel from cn=tools",
                 "matches no ACL subject", "TLS connection refused"):
        assert line in router_log, f"{line!r} missing from the router log:\n{router_log[-3000:]}"


def test_link_cut_and_restore(deployment: TwoHosts, capsys):
    hosts = deployment
    down_s, run_s = 4.0, 14.0
    ws_sink = start_sink(hosts, "workstation", "ws-cut", "perception", "camera/rgb_jpeg")
    robot_sink = start_sink(hosts, "robot", "robot-cut", "base_driver", "perception/target")
    pubs = [probe(hosts, "robot", "cut-frames", "pub", "base_driver", "--stream", "camera/rgb_jpeg", "--kind",
                  "jpeg", "--duration", str(run_s), "--rate", "10"),
            probe(hosts, "workstation", "cut-target", "pub", "perception", "--stream", "perception/target",
                  "--duration", str(run_s), "--rate", "20", "--qos", "block")]
    time.sleep(3.0)  # steady traffic both ways before the cut
    t_down = time.time()
    hosts.set_link(False)
    time.sleep(down_s)
    hosts.set_link(True)
    t_up = time.time()
    for p in pubs:
        assert p.wait(60) == 0, hosts.log("cut-frames") + hosts.log("cut-target")
    time.sleep(0.5)
    rows = [f"link down {down_s:.0f} s (robot end of the veth pair), zenoh lease {LEASE_MS / 1e3:.1f} s"]
    results = {}
    for sink, name, label in ((ws_sink, "ws-cut", "frames robot->ws"), (robot_sink, "robot-cut", "target ws->robot")):
        assert finish(sink) == 0, hosts.log(name)
        t = sorted(e["t_recv"] for e in events(hosts, name) if e["event"] == "sample")
        before = [x for x in t if x < t_down]
        after = [x for x in t if x > t_up]
        gap = max((b - a for a, b in itertools.pairwise(t)), default=float("nan"))
        recovery = (after[0] - t_up) if after else float("inf")
        results[label] = (len(before), len(after), gap, recovery)
        rows.append(f"{label}: {len(before)} before, {len(after)} after the cut; longest gap {gap:.2f} s, "
                    f"first sample {recovery:.2f} s after the link came back")
    report("link cut", rows, capsys)
    for label, (n_before, n_after, _gap, recovery) in results.items():
        assert n_before > 5 and n_after > 5, (label, rows)
        assert recovery < 8.0, (label, rows)


def test_real_services_and_status_across_the_link(deployment: TwoHosts, capsys):
    """The CLI itself, not a probe: a service on the robot, `ezreal status` from the workstation."""
    hosts = deployment
    memory = hosts.ezreal("robot", "run", "memory", "--state-dir", str(hosts.tmp / "memory-state"), name="memory")
    try:
        def listed() -> list[str]:
            st = hosts.ezreal("workstation", "status", "--json", name="status")
            assert st.wait(30) == 0, hosts.log("status")
            doc = json.loads((hosts.workstation.logs / "status.out").read_text())
            return sorted(f"{s['role']}/{s['impl']}" for s in doc["services"])

        deadline = time.monotonic() + 30
        while "memory/fused" not in (roles := listed()) and time.monotonic() < deadline:
            assert memory.poll() is None, hosts.log("memory")
            time.sleep(0.5)
        report("ezreal status from the workstation (identity tools)", [", ".join(roles)], capsys)
        assert {"router/zenoh", "memory/fused"} <= set(roles), (roles, hosts.log("memory"))
    finally:
        finish(memory)
