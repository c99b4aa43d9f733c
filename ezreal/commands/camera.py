"""`ezreal camera list / check`: find the cameras, and try one before the robot depends on it.

- `ezreal camera list [--json]`: every RealSense attached (name, serial, firmware, USB type, each
  sensor's modes) and the V4L2 capture devices (/dev/video*, with their names) an `opencv` source
  can open. No RealSense prints "no RealSense device" and exits 0.
- `ezreal camera check [--source ...] [--device DEV] [--folder DIR] [--duration S] [--out FILE]`:
  opens the configured (or given) source the way the service does, reads for `--duration`
  seconds, prints the measured frame rate, the intrinsics, the depth range, and saves a preview
  (colour | depth colour-mapped) to `--out` (default out/camera/check.png). Nothing touches the bus.

A source that cannot open (no device, no permission, a mode the device lacks, a bad calibration
file) ends in one line and exit code 2; a source that opens but delivers nothing, in one line and 1.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from ezreal.argtypes import seconds
from ezreal.common import UsageError, add_config_arguments


def register(sub: argparse._SubParsersAction) -> None:
    from services.camera.cli import add_source_arguments

    p = sub.add_parser("camera", help="list cameras; check one (rate, intrinsics, depth range, preview)",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    csub = p.add_subparsers(dest="camera_command", metavar="COMMAND", required=True)
    lp = csub.add_parser("list", help="RealSense devices (serials, modes) and V4L2 capture devices")
    lp.add_argument("--json", action="store_true", help="print one JSON object")
    lp.set_defaults(func=_list)
    cp = csub.add_parser("check", help="open a source, measure it, save a preview")
    add_source_arguments(cp)
    cp.add_argument("--duration", type=seconds, default=3.0, metavar="S", help="seconds to read (default 3)")
    cp.add_argument("--out", default="out/camera/check.png", metavar="FILE",
                    help="the preview: colour | depth colour-mapped (default %(default)s)")
    cp.add_argument("--json", action="store_true", help="print one JSON object")
    add_config_arguments(cp)
    cp.set_defaults(func=_check)


def v4l2_devices(root: Path = Path("/sys/class/video4linux")) -> list[dict]:
    """Video devices the kernel lists, with their names (a RealSense shows several of them)."""
    if not root.is_dir():
        return []
    out = []
    for d in sorted(root.iterdir(), key=lambda p: (len(p.name), p.name)):
        try:
            name = (d / "name").read_text().strip()
        except OSError:
            name = "?"
        out.append({"device": f"/dev/{d.name}", "name": name})
    return out


def _list(args: argparse.Namespace) -> int:
    from services.camera.frames import SourceError
    from services.camera.sources.realsense import list_devices

    report: dict = {"realsense": [], "realsense_error": None, "v4l2": v4l2_devices()}
    try:
        report["realsense"] = list_devices()
    except SourceError as exc:
        report["realsense_error"] = exc.reason
    except RuntimeError as exc:  # librealsense could not enumerate (permissions on the USB bus)
        report["realsense_error"] = f"cannot enumerate RealSense devices: {exc}"
    if args.json:
        print(json.dumps(report, indent=2))
        return 0
    if report["realsense_error"]:
        print(f"RealSense: {report['realsense_error']}")
    elif not report["realsense"]:
        print("no RealSense device")
    for dev in report["realsense"]:
        print(f"RealSense {dev['name']}  serial {dev['serial']}  firmware {dev['firmware']}  USB {dev['usb']}")
        for s in dev["sensors"]:
            print(f"  {s['name']}: {len(s['modes'])} modes")
            for mode in s["modes"]:
                print(f"    {mode}")
    if report["v4l2"]:
        print("V4L2 capture devices (--source opencv --device PATH):")
        for v in report["v4l2"]:
            print(f"  {v['device']}  {v['name']}")
    else:
        print("no V4L2 capture device")
    return 0


def _check(args: argparse.Namespace) -> int:
    import cv2

    from services.camera.check import preview, summarize
    from services.camera.cli import resolve
    from services.camera.frames import SourceError
    from services.camera.sources import make_source
    from shared.config import load_config

    if not args.duration > 0:
        raise UsageError("--duration must be positive")
    cc, device = resolve(args, load_config(args.config, args.overrides))
    try:
        src = make_source(cc, device=device)
        src.open()
    except SourceError as exc:
        raise UsageError(f"{cc.source}: {exc.reason}") from None
    frames = []
    t0 = time.monotonic()
    try:
        while time.monotonic() - t0 < args.duration:
            try:
                f = src.read(min(0.2, args.duration))
            except SourceError as exc:
                if frames:  # the end of a file or folder: report what came
                    break
                raise UsageError(f"{cc.source}: {exc.reason}") from None
            if f is not None:
                f.check()
                frames.append(f)
        described = src.describe()
    finally:
        src.close()
    elapsed = time.monotonic() - t0
    if not frames:
        print(f"ezreal camera check: {cc.source} opened but delivered no frame in {elapsed:.1f} s")
        return 1
    report = {"source": described, **summarize(frames, elapsed)}
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(out), preview(frames[-1])):
        raise UsageError(f"cannot write the preview {out}")
    report["preview"] = str(out)
    if args.json:
        print(json.dumps(report, indent=2))
        return 0
    print(f"{cc.source}: {', '.join(f'{k}={v}' for k, v in described.items() if k != 'source')}")
    print(f"{report['frames']} frames in {report['elapsed_s']:.1f} s: {report['fps']:.1f} fps measured, "
          f"{report['width']}x{report['height']}")
    print(f"intrinsics: fx={report['fx']:.2f} fy={report['fy']:.2f} cx={report['cx']:.2f} cy={report['cy']:.2f}")
    d = report["depth"]
    if d is None:
        print("depth: none (an RGB-only source)")
    elif "median_m" in d:
        print(f"depth: {100 * d['valid_fraction']:.1f} % valid, {d['min_m']:.2f} .. {d['max_m']:.2f} m "
              f"(p5 {d['p5_m']:.2f}, median {d['median_m']:.2f}, p95 {d['p95_m']:.2f})")
    else:
        print("depth: no valid pixel in the last frame")
    print(f"preview: {out}")
    return 0
