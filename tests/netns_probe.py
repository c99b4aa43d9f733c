"""Zenoh client programs that tests/netns.py runs inside a namespace (`ip netns exec NS python ...`).

    python tests/netns_probe.py pub --connect EP --tls-dir D --identity perception --stream X ...
    python tests/netns_probe.py sub --connect EP --tls-dir D --identity base_driver --streams a,b ...

Each prints JSON lines on stdout (events and a final summary) for the test to parse. A probe is a
client opened from the same profile and TLS settings a service process gets from
`--profile robot-remote|workstation --tls-dir D`, minus the service logic. Every put carries
an attachment (seq, capture time, send time) so the receiver can compute latency: both namespaces
share the machine's clock.
"""

from __future__ import annotations

import argparse
import json
import signal
import struct
import sys
import threading
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np
import zenoh

from ezreal.ops import tls

ATTACH = struct.Struct("<qdd")  # seq, t_capture, t_sent


def emit(**event: object) -> None:
    print(json.dumps(event), flush=True)


def open_session(args: argparse.Namespace) -> zenoh.Session:
    """A client session exactly as `ezreal run ... --profile P --tls-dir D --connect EP` opens it."""
    from shared.bus import zenoh_config

    zenoh.init_log_from_env_or("error")  # RUST_LOG=zenoh=debug to see links come and go
    settings = {}
    if args.tls_dir and args.identity:
        settings = tls.tls_settings(args.tls_dir, args.identity)
    elif args.tls_dir:  # an anonymous TLS client: trusts the CA but has no certificate of its own
        settings = {f"{tls.TLS_KEY}/root_ca_certificate": str(Path(args.tls_dir) / "ca.pem")}
    try:
        return zenoh.open(zenoh_config(args.profile, connect=[args.connect], settings=settings))
    except Exception as exc:
        emit(event="open_failed", identity=args.identity, error=str(exc)[:300])
        sys.exit(3)


def scene(width: int = 640, height: int = 480, seed: int = 0) -> np.ndarray:
    """A synthetic outdoor frame (sky, buildings with windows, trees, textured ground): JPEG sizes
    near a real camera's, unlike noise (incompressible) or flat colour (trivially small)."""
    rng = np.random.default_rng(seed)
    img = np.zeros((height, width, 3), np.uint8)
    horizon = height // 2
    sky = np.linspace(200, 120, horizon)[:, None]
    img[:horizon] = np.stack([sky * 0.6, sky * 0.8, sky + 30], -1).clip(0, 255).astype(np.uint8)[:, :1]
    ground = rng.normal(90, 25, (height - horizon, width, 1)).clip(0, 255)
    img[horizon:] = (ground * np.array([0.8, 1.0, 0.6])).astype(np.uint8)
    for _ in range(8):
        x, w = rng.integers(0, width - 60), rng.integers(40, 120)
        top = rng.integers(horizon - 180, horizon - 40)
        colour = rng.integers(60, 200, 3)
        img[top:horizon, x:x + w] = colour
        img[top + 8:horizon - 8:16, x + 6:x + w - 6] = colour // 3  # window rows
    for _ in range(12):
        cx, cy, r = rng.integers(0, width), rng.integers(horizon - 30, horizon + 20), rng.integers(10, 35)
        yy, xx = np.ogrid[:height, :width]
        img[(yy - cy) ** 2 + (xx - cx) ** 2 < r * r] = (30, rng.integers(80, 140), 30)
    return img


def cmd_pub(args: argparse.Namespace) -> None:
    from shared import keys
    from shared.codec import encode
    from shared.messages import Image

    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    base = scene() if args.kind in ("raw", "jpeg") else None
    with open_session(args) as session:
        key = keys.stream(args.robot, args.stream)
        cc = zenoh.CongestionControl.BLOCK if args.qos == "block" else zenoh.CongestionControl.DROP
        pub = session.declare_publisher(key, congestion_control=cc)
        deadline = time.monotonic() + args.wait_match
        while not pub.matching_status.matching and time.monotonic() < deadline:
            time.sleep(0.02)
        emit(event="pub_start", key=key, matching=bool(pub.matching_status.matching))
        sizes, enc_ms = [], []
        period = 1.0 / args.rate
        t_next = time.monotonic()
        end = time.monotonic() + args.duration if args.duration else None
        seq = 0
        while not stop.is_set() and (seq < args.count if end is None else time.monotonic() < end):
            t_cap = time.time()
            if base is not None:
                frame = np.roll(base, seq * 4, axis=1)
                t0 = time.perf_counter()
                msg = Image.from_array(frame, seq=seq, stamp=t_cap,
                                       jpeg_quality=args.quality if args.kind == "jpeg" else None)
                payload = encode(msg)
                enc_ms.append((time.perf_counter() - t0) * 1e3)
            else:
                payload = f"{args.tag}:{seq}".encode()
            pub.put(payload, attachment=ATTACH.pack(seq, t_cap, time.time()))
            sizes.append(len(payload))
            seq += 1
            t_next += period
            time.sleep(max(0.0, t_next - time.monotonic()))
        time.sleep(args.linger)
        emit(event="pub_done", key=key, sent=seq, payload_bytes=int(sum(sizes)),
             mean_payload=float(np.mean(sizes)) if sizes else 0.0,
             encode_ms_p50=float(np.median(enc_ms)) if enc_ms else 0.0)


def cmd_sub(args: argparse.Namespace) -> None:
    from shared import keys
    from shared.codec import decode
    from shared.messages import Image

    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    samples: list[dict] = []
    lock = threading.Lock()

    def on_sample(sample: zenoh.Sample) -> None:
        t_recv = time.time()
        data = sample.payload.to_bytes()
        rec: dict = {"key": str(sample.key_expr), "bytes": len(data), "t_recv": t_recv}
        if sample.attachment is not None:
            seq, t_cap, t_sent = ATTACH.unpack(sample.attachment.to_bytes())
            rec.update(seq=seq, t_capture=t_cap, t_sent=t_sent)
        if len(data) < 64:
            rec["tag"] = data.decode(errors="replace")
        elif args.decode:
            t0 = time.perf_counter()
            decode(data, Image).to_array()
            rec["decode_ms"] = (time.perf_counter() - t0) * 1e3
            rec["t_done"] = time.time()
        with lock:
            samples.append(rec)

    with open_session(args) as session:
        subs = [session.declare_subscriber(keys.stream(args.robot, s), on_sample) for s in args.streams.split(",")]
        time.sleep(0.3)  # let the declarations reach the router before announcing readiness
        if args.ready_file:
            Path(args.ready_file).write_text("ready")
        emit(event="sub_ready")
        stop.wait(args.duration)
        for s in subs:
            s.undeclare()
    for rec in samples:
        emit(event="sample", **rec)
    emit(event="sub_done", count=len(samples))


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    sub = parser.add_subparsers(dest="cmd", required=True)
    for name in ("pub", "sub"):
        p = sub.add_parser(name)
        p.add_argument("--connect", required=True)
        p.add_argument("--tls-dir", default=None)
        p.add_argument("--identity", default=None, help="certificate to present; none = anonymous TLS")
        p.add_argument("--robot", default="scout")
        p.add_argument("--profile", default="workstation", help="zenoh profile: workstation or robot-remote")
    pub = sub.choices["pub"]
    pub.add_argument("--stream", required=True)
    pub.add_argument("--kind", choices=["raw", "jpeg", "tag"], default="tag")
    pub.add_argument("--quality", type=int, default=80)
    pub.add_argument("--count", type=int, default=10)
    pub.add_argument("--duration", type=float, default=0.0, help="publish for this long instead of --count")
    pub.add_argument("--rate", type=float, default=10.0)
    pub.add_argument("--tag", default="x")
    pub.add_argument("--qos", choices=["drop", "block"], default="drop")
    pub.add_argument("--wait-match", type=float, default=3.0)
    pub.add_argument("--linger", type=float, default=0.3)
    s = sub.choices["sub"]
    s.add_argument("--streams", required=True, help="comma-separated stream names")
    s.add_argument("--duration", type=float, default=5.0)
    s.add_argument("--ready-file", default=None)
    s.add_argument("--decode", action="store_true", help="decode Image payloads (JPEG decode cost)")
    args = parser.parse_args(argv)
    {"pub": cmd_pub, "sub": cmd_sub}[args.cmd](args)


if __name__ == "__main__":
    main()
