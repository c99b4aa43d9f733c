"""A RealSense without hardware: librealsense's own rs.software_device, for tests and the benchmark.

`SoftwareD4xx` registers a depth sensor (z16, with the read-only depth_units option a D4xx has) and
a colour sensor (rgb8) with the intrinsics you give, the depth->colour extrinsics, and a serial;
`inject(z16, rgb)` pushes one frame to each sensor with the same frame number and a timestamp on
the chosen domain. The RealSenseSource under test opens it through the same calls it uses on a
real device (query_sensors, open, start into a syncer, align, intrinsics, depth scale).

Observed with pyrealsense2 2.59 (and why the defaults are what they are):
- the syncer pairs depth and colour only when the timestamps advance with the wall clock (the
  first frameset comes out as two singles while it locks on); `inject` stamps from time.monotonic;
- with hardware_clock stamps the syncer stops pairing after a few frames (whatever their origin),
  while global_time and system_time pair every frame; a D4xx streams global_time (the SDK's own
  device->host mapping, `global_time_enabled`, on by default), which is the default here;
- rs.align re-projects every depth pixel, and float rounding can move a pixel by one even when
  both cameras share one calibration, unless the arithmetic is exact: focal lengths that are powers
  of two, integer principal points and a depth unit of 2^-10 m make alignment the identity, which
  is what a bit-for-bit test needs (`EXACT`).
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

import numpy as np


@dataclass(frozen=True)
class Intrinsics:
    width: int
    height: int
    fx: float
    fy: float
    ppx: float
    ppy: float

    def K(self) -> np.ndarray:
        """K as the device reports it (librealsense keeps float32)."""
        f = [float(np.float32(v)) for v in (self.fx, self.fy, self.ppx, self.ppy)]
        return np.array([[f[0], 0.0, f[2]], [0.0, f[1], f[3]], [0.0, 0.0, 1.0]])


EXACT_DEPTH_UNITS = 2.0 ** -10


def exact(width: int = 64, height: int = 48) -> Intrinsics:
    """Intrinsics whose alignment onto themselves is exact (see the module docstring)."""
    return Intrinsics(width, height, 64.0, 64.0, float(width // 2), float(height // 2))


class SoftwareD4xx:
    def __init__(self, depth: Intrinsics, color: Intrinsics, *, fps: int = 30, serial: str = "000000000001",
                 depth_units: float = 0.001, translation_m: tuple[float, float, float] = (0.0, 0.0, 0.0),
                 domain: str = "global_time", boot_ms: float = 1000.0) -> None:
        import pyrealsense2 as rs

        self.rs = rs
        self.depth_units = depth_units
        self.domain = getattr(rs.timestamp_domain, domain)
        # hardware_clock: ms since the device "booted" (now), starting at boot_ms; a D4xx's counter is
        # 32-bit microseconds and the syncer unwraps it, so stamps past ~4.29e6 ms stop pairing.
        self._boot = time.monotonic() - boot_ms / 1000.0
        self.dev = rs.software_device()
        self.dev.register_info(rs.camera_info.name, "EZREAL software D4xx")
        self.dev.register_info(rs.camera_info.serial_number, serial)
        self._depth_sensor = self.dev.add_sensor("Depth")
        self._color_sensor = self.dev.add_sensor("Color")
        self._dp = self._depth_sensor.add_video_stream(self._stream(rs.stream.depth, 0, depth, fps, 2, rs.format.z16))
        self._cp = self._color_sensor.add_video_stream(self._stream(rs.stream.color, 1, color, fps, 3, rs.format.rgb8))
        self._depth_sensor.add_read_only_option(rs.option.depth_units, depth_units)
        ext = rs.extrinsics()
        ext.rotation = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]
        ext.translation = list(translation_m)
        self._dp.register_extrinsics_to(self._cp, ext)
        self.dev.create_matcher(rs.matchers.default)
        self.depth_intr, self.color_intr = depth, color
        self.k = 0

    def _stream(self, kind: Any, uid: int, intr: Intrinsics, fps: int, bpp: int, fmt: Any) -> Any:
        rs = self.rs
        i = rs.intrinsics()
        i.width, i.height = intr.width, intr.height
        i.fx, i.fy, i.ppx, i.ppy = intr.fx, intr.fy, intr.ppx, intr.ppy
        i.model = rs.distortion.none
        i.coeffs = [0.0] * 5
        vs = rs.video_stream()
        vs.type, vs.index, vs.uid = kind, 0, uid
        vs.width, vs.height, vs.fps, vs.bpp, vs.fmt = intr.width, intr.height, fps, bpp, fmt
        vs.intrinsics = i
        return vs

    def timestamp_ms(self) -> float:
        if self.domain == self.rs.timestamp_domain.hardware_clock:
            return (time.monotonic() - self._boot) * 1000.0
        return time.time() * 1000.0

    def inject(self, z16: np.ndarray, rgb: np.ndarray, timestamp_ms: float | None = None) -> float:
        """Push one depth + colour frame (same frame number and stamp); returns the stamp (ms)."""
        rs = self.rs
        ts = self.timestamp_ms() if timestamp_ms is None else timestamp_ms
        for sensor, profile, pixels, bpp in ((self._depth_sensor, self._dp, z16, 2),
                                             (self._color_sensor, self._cp, rgb, 3)):
            pixels = np.ascontiguousarray(pixels)
            f = rs.software_video_frame()
            f.pixels = pixels
            f.bpp = bpp
            f.stride = pixels.shape[1] * bpp
            f.timestamp = ts
            f.domain = self.domain
            f.frame_number = self.k
            f.profile = profile.as_video_stream_profile()
            if sensor is self._depth_sensor:
                f.depth_units = self.depth_units
            sensor.on_video_frame(f)
        self.k += 1
        return ts
