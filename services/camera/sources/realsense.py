"""The `realsense` source: an Intel RealSense D4xx through pyrealsense2 (librealsense bundled).

Steps, per frameset:
1. the device's depth and colour sensors stream z16 and rgb8 at the configured size and rate into
   one rs.syncer (what rs.pipeline does inside; opening the sensors ourselves is what lets the same
   code run on librealsense's rs.software_device in the tests, which a pipeline cannot select);
2. optional depth filters (decimation, spatial, temporal) on the frameset;
3. rs.align to colour: depth re-projected into the colour camera with the device's own calibration
   (depth intrinsics, depth->colour extrinsics), so every published depth pixel is the colour pixel's;
4. depth units -> metres (services/camera/depth.py: the device's depth_units option, 0 -> inf);
5. K from the colour stream's intrinsics (the device's factory calibration);
6. the stamp: global_time (what a D4xx streams with `global_time_enabled`, switched on here) is
   librealsense's own device->host mapping, in host milliseconds; so is system_time (arrival); a
   hardware_clock timestamp (device ms since boot: a device or firmware without global time) goes
   through DeviceClockMap onto the host clock.

A frameset that lacks depth or colour (the syncer hands out singles while it locks on) is skipped
and counted (`unpaired`). pyrealsense2 is imported only here, so the rest of the service, and the
`opencv`/`folder` sources, run where it is not installed.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from services.camera import depth as depth_units
from services.camera.clock import DeviceClockMap
from services.camera.config import RealSenseSettings
from services.camera.frames import CameraModel, Frame, Source, SourceError


def import_rs() -> Any:
    """pyrealsense2, or SourceError(unavailable) with what to install."""
    try:
        import pyrealsense2 as rs
    except ImportError as exc:
        hint = ("install Debian's libusb-1.0-0 (make sysdeps)" if "libusb" in str(exc)
                else "pip install pyrealsense2 (or .[dev])")
        raise SourceError(f"pyrealsense2 is not usable: {exc} ({hint})", "unavailable") from None
    return rs


def _kind_of(exc: BaseException) -> str:
    text = str(exc).lower()
    if "permission" in text or "access" in text or "errno 13" in text:
        return "permission"
    if "no device" in text or "disconnected" in text or "not connected" in text:
        return "no_device"
    return "io"


def list_devices(rs: Any | None = None, ctx: Any | None = None) -> list[dict]:
    """Every RealSense attached: name, serial, firmware, USB type and each sensor's video modes."""
    rs = rs or import_rs()
    ctx = ctx or rs.context()
    out = []
    for dev in ctx.query_devices():
        def info(field: Any, dev: Any = dev) -> str | None:
            return dev.get_info(field) if dev.supports(field) else None
        sensors = []
        for s in dev.query_sensors():
            modes = set()
            for p in s.get_stream_profiles():
                if p.is_video_stream_profile():
                    v = p.as_video_stream_profile()
                    modes.add((p.stream_name(), v.width(), v.height(), str(p.format()).split(".")[-1], p.fps()))
            sensors.append({"name": s.get_info(rs.camera_info.name),
                            "modes": [f"{n} {w}x{h} {f} @{fps}" for n, w, h, f, fps in sorted(modes)]})
        out.append({"name": info(rs.camera_info.name), "serial": info(rs.camera_info.serial_number),
                    "firmware": info(rs.camera_info.firmware_version),
                    "usb": info(rs.camera_info.usb_type_descriptor), "sensors": sensors})
    return out


def find_device(rs: Any, serial: str | None, ctx: Any | None = None) -> Any:
    """The device with this serial (or the only one); SourceError(no_device / bad_config) otherwise."""
    try:
        devices = list((ctx or rs.context()).query_devices())
    except RuntimeError as exc:
        raise SourceError(f"cannot enumerate RealSense devices: {exc}", _kind_of(exc)) from None
    if not devices:
        raise SourceError("no RealSense device", "no_device")
    serials = [d.get_info(rs.camera_info.serial_number) for d in devices]
    if serial is None:
        if len(devices) > 1:
            raise SourceError(f"{len(devices)} RealSense devices ({', '.join(serials)}): set camera.realsense.serial",
                              "bad_config")
        return devices[0]
    for d, s in zip(devices, serials, strict=True):
        if s == serial:
            return d
    raise SourceError(f"no RealSense device with serial {serial} (found: {', '.join(serials)})", "no_device")


def _pick(rs: Any, sensor: Any, stream: Any, fmt: Any, s: RealSenseSettings) -> Any:
    for p in sensor.get_stream_profiles():
        if p.stream_type() == stream and p.format() == fmt and p.fps() == s.fps:
            v = p.as_video_stream_profile()
            if (v.width(), v.height()) == (s.width, s.height):
                return p
    raise SourceError(f"the device has no {stream.name} {fmt.name} {s.width}x{s.height} @{s.fps} mode "
                      "(`ezreal camera list` shows its modes)", "bad_config")


class RealSenseSource(Source):
    name = "realsense"

    def __init__(self, settings: RealSenseSettings, *, device: Any | None = None, rs: Any | None = None,
                 now=time.time) -> None:
        self.settings = settings
        self.rs = rs or import_rs()
        self._given = device  # a device handed in (rs.software_device in tests); else found by serial
        self._now = now
        self._sensors: list[Any] = []
        self._sync: Any = None
        self._clock = DeviceClockMap()
        self._filters: list[Any] = []
        self._align: Any = None
        self._scale = 0.001
        self.serial: str | None = None
        self.unpaired = 0
        self.domain: str | None = None

    def open(self) -> None:
        rs, s = self.rs, self.settings
        dev = self._given if self._given is not None else find_device(rs, s.serial)
        try:
            self.serial = dev.get_info(rs.camera_info.serial_number)
            depth_sensor = color_sensor = None
            for sensor in dev.query_sensors():
                if sensor.is_depth_sensor():
                    depth_sensor = sensor
                elif any(p.stream_type() == rs.stream.color for p in sensor.get_stream_profiles()):
                    color_sensor = sensor
            if depth_sensor is None or color_sensor is None:
                raise SourceError(f"RealSense {self.serial} lacks a depth or colour sensor", "bad_config")
            dp = _pick(rs, depth_sensor, rs.stream.depth, rs.format.z16, s)
            cp = _pick(rs, color_sensor, rs.stream.color, rs.format.rgb8, s)
            self._scale = float(depth_sensor.as_depth_sensor().get_depth_scale())
            self._set_exposure(color_sensor)
            for sensor in (depth_sensor, color_sensor):  # the SDK's own device->host clock mapping
                if sensor.supports(rs.option.global_time_enabled):
                    sensor.set_option(rs.option.global_time_enabled, 1.0)
            self._sync = rs.syncer(4)
            for sensor, profile in ((depth_sensor, dp), (color_sensor, cp)):
                sensor.open(profile)
                self._sensors.append(sensor)
                sensor.start(self._sync)
        except SourceError:
            self.close()
            raise
        except RuntimeError as exc:
            self.close()
            raise SourceError(f"cannot start RealSense {self.serial or ''}: {exc}", _kind_of(exc)) from None
        f = s.filters
        self._filters = ([rs.decimation_filter(float(f.decimation))] if f.decimation >= 2 else []) \
            + ([rs.spatial_filter()] if f.spatial else []) + ([rs.temporal_filter()] if f.temporal else [])
        self._align = rs.align(rs.stream.color)
        self._clock = DeviceClockMap()

    def _set_exposure(self, sensor: Any) -> None:
        rs, exp = self.rs, self.settings.exposure
        if sensor.supports(rs.option.enable_auto_exposure):
            sensor.set_option(rs.option.enable_auto_exposure, 1.0 if exp == "auto" else 0.0)
        if exp != "auto":
            if not sensor.supports(rs.option.exposure):
                raise SourceError("the colour sensor has no manual exposure: set camera.realsense.exposure "
                                  "to \"auto\"", "bad_config")
            # The colour sensor takes UVC's exposure unit, 100 µs (a D4xx: 1..10000), not the µs the
            # setting is in: sent as given, 33000 µs was refused and 330 µs gave 100x (found in review).
            units = max(1.0, round(float(exp) / 100.0))
            r = sensor.get_option_range(rs.option.exposure)
            if not r.min <= units <= r.max:
                raise SourceError(f"camera.realsense.exposure {exp:g} µs is outside this colour sensor's "
                                  f"{100 * r.min:g}..{100 * r.max:g} µs", "bad_config")
            sensor.set_option(rs.option.exposure, units)

    def _stamp(self, frame: Any) -> float:
        rs = self.rs
        domain = frame.get_frame_timestamp_domain()
        self.domain = domain.name
        ts_s = frame.get_timestamp() / 1000.0
        if domain == rs.timestamp_domain.hardware_clock:
            return self._clock.update(ts_s, self._now())
        return ts_s  # system_time / global_time: host milliseconds (Unix epoch)

    def read(self, timeout_s: float) -> Frame | None:
        if self._sync is None:
            raise SourceError("realsense source is not open", "io")
        deadline = time.monotonic() + timeout_s
        while True:
            left_ms = int(max(0.0, deadline - time.monotonic()) * 1000)
            try:
                ok, fs = self._sync.try_wait_for_frames(max(1, left_ms))
            except RuntimeError as exc:
                raise SourceError(f"RealSense {self.serial}: {exc}", _kind_of(exc)) from None
            if not ok:
                return None
            if fs.get_depth_frame() and fs.get_color_frame():
                return self._process(fs)
            self.unpaired += 1
            if time.monotonic() >= deadline:
                return None

    def _process(self, fs: Any) -> Frame:
        for flt in self._filters:
            fs = flt.process(fs).as_frameset()
        fs = self._align.process(fs)
        depth_f, color_f = fs.get_depth_frame(), fs.get_color_frame()
        rgb = np.array(np.asanyarray(color_f.get_data()), dtype=np.uint8, copy=True)
        raw = np.asanyarray(depth_f.get_data())
        depth = depth_units.to_metres(raw, self._scale, self.settings.max_depth_m)
        intr = color_f.get_profile().as_video_stream_profile().get_intrinsics()
        K = np.array([[intr.fx, 0.0, intr.ppx], [0.0, intr.fy, intr.ppy], [0.0, 0.0, 1.0]])
        model = CameraModel(int(intr.width), int(intr.height), K)
        return Frame(rgb=rgb, depth=depth, model=model, stamp=self._stamp(color_f),
                     index=int(color_f.get_frame_number()),
                     extra={"domain": self.domain, "distortion": str(intr.model).split(".")[-1]})

    def close(self) -> None:
        for sensor in self._sensors:
            for action in (sensor.stop, sensor.close):
                try:
                    action()
                except RuntimeError:
                    pass
        self._sensors = []
        self._sync = None

    def describe(self) -> dict:
        return {"source": self.name, "serial": self.serial, "depth_scale_m": self._scale,
                "timestamp_domain": self.domain, "clock_offset_s": self._clock.offset,
                "unpaired_framesets": self.unpaired,
                "filters": [type(f).__name__ for f in self._filters]}
