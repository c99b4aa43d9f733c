"""The `camera` config section as a pydantic model: which source, its settings, the mount, the node.

The documented defaults live in config/defaults/camera.json5; this model validates them (and any
user file or `--set camera.x=y`) before anything opens a device, so a typo or an out-of-range value
fails with a ConfigError naming the field (extra="forbid" everywhere: an unknown key is an error,
never a silently kept default).
"""

from __future__ import annotations

from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from shared.config import section

Pos = Annotated[float, Field(gt=0.0, allow_inf_nan=False)]
NonNeg = Annotated[float, Field(ge=0.0, allow_inf_nan=False)]
Finite = Annotated[float, Field(allow_inf_nan=False)]
Side = Annotated[int, Field(ge=1, le=8192)]

SOURCES = ("realsense", "opencv", "folder")


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class Mount(_Strict):
    """Where the camera's optical centre sits in base_link, and how it is turned (T_base_camera)."""

    position_m: tuple[Finite, Finite, Finite] = (0.25, 0.0, 0.55)
    roll_deg: Annotated[float, Field(ge=-180.0, le=180.0)] = 0.0
    pitch_deg: Annotated[float, Field(ge=-90.0, le=90.0)] = 0.0
    yaw_deg: Annotated[float, Field(ge=-180.0, le=180.0)] = 0.0


class Filters(_Strict):
    """librealsense post-processing on the depth frame, before alignment (all off by default)."""

    decimation: Annotated[int, Field(ge=0, le=8)] = 0   # 0 = off; 2..8 = the decimation magnitude
    spatial: bool = False
    temporal: bool = False


def _digits_as_text(v: Any) -> Any:
    """`--set camera.realsense.serial=123456` parses as a number; a serial or a V4L2 index is text."""
    return str(v) if isinstance(v, int) and not isinstance(v, bool) else v


class RealSenseSettings(_Strict):
    serial: str | None = None                   # None: the only device present (two or more: refuse)
    width: Side = 640
    height: Side = 480
    fps: Annotated[int, Field(ge=1, le=300)] = 30
    exposure: Literal["auto"] | Annotated[float, Field(gt=0.0, le=1000000.0)] = "auto"  # "auto" or µs (sent in 100 µs)
    filters: Filters = Filters()
    max_depth_m: Pos = 20.0                     # beyond it depth is inf ("no return"), like the sim sky

    _serial_text = field_validator("serial", mode="before")(_digits_as_text)


class OpenCVSettings(_Strict):
    # A V4L2 index (0, or "0"), a device path (/dev/video2), an RTSP/HTTP URL, a GStreamer pipeline
    # (needs backend "gstreamer") or a video file.
    device: str = "0"
    backend: Literal["any", "v4l2", "gstreamer", "ffmpeg"] = "any"
    width: Side | None = None                   # requested from the device (None: its default)
    height: Side | None = None
    fps: Annotated[float, Field(gt=0.0, le=300.0)] | None = None
    calibration: str | None = None              # OpenCV YAML/JSON (camera_matrix, distortion_coefficients)
    # undistort: remap every frame to a pinhole image (K of getOptimalNewCameraMatrix, alpha below);
    # off: publish the raw frames with the calibrated K (only sound for a lens with little distortion).
    undistort: bool = True
    alpha: Annotated[float, Field(ge=0.0, le=1.0)] = 0.0
    hfov_deg: Annotated[float, Field(gt=1.0, lt=179.0)] = 75.0   # without calibration: an ideal pinhole
    loop: bool = False                          # a video file: start again at its end

    _device_text = field_validator("device", mode="before")(_digits_as_text)


class FolderSettings(_Strict):
    path: str = ""                              # docs/camera.md "Folder format"
    rate_hz: Pos = 10.0                         # at most this rate (lockstep: also waits for the answer)
    loop: bool = True
    # Lockstep (docs/camera.md "Lockstep"): frame k+1 only once a cmd_vel with seq k arrived, the
    # simulated driver's protocol, with each frame's recorded stamp; frame k re-sent every
    # lockstep_republish_s while unanswered, given up on (counted) after lockstep_timeout_s.
    lockstep: bool = False
    lockstep_timeout_s: Pos = 20.0
    lockstep_republish_s: Pos = 1.0

    @model_validator(mode="after")
    def _lockstep_plays_once(self) -> FolderSettings:
        # A second pass would repeat the recorded stamps: every frame stale, nothing answered.
        if self.lockstep and self.loop:
            raise ValueError("lockstep plays the folder once: set camera.folder.loop=false")
        if self.lockstep and self.lockstep_republish_s > self.lockstep_timeout_s:
            raise ValueError(f"lockstep_republish_s={self.lockstep_republish_s} is above "
                             f"lockstep_timeout_s={self.lockstep_timeout_s}")
        return self


class NodeSettings(_Strict):
    frame_id: str = Field("camera_optical", min_length=1, max_length=128)
    jpeg_quality: Annotated[int, Field(ge=1, le=100)] = 80
    info_period_s: Pos = 1.0
    # No frame for this long -> the source is stalled: logged, counted, closed and re-opened.
    stall_timeout_ms: Annotated[int, Field(ge=20, le=60000)] = 500
    reopen_backoff_initial_s: Pos = 0.2
    reopen_backoff_max_s: Pos = 2.0
    loop_period_s: Annotated[float, Field(gt=0.0, le=1.0)] = 0.005

    @model_validator(mode="after")
    def _backoff_order(self) -> NodeSettings:
        if self.reopen_backoff_max_s < self.reopen_backoff_initial_s:
            raise ValueError(f"reopen_backoff_max_s={self.reopen_backoff_max_s} is below "
                             f"reopen_backoff_initial_s={self.reopen_backoff_initial_s}")
        return self


class CameraConfig(_Strict):
    source: Literal["realsense", "opencv", "folder"] = "realsense"
    mount: Mount = Mount()
    realsense: RealSenseSettings = RealSenseSettings()
    opencv: OpenCVSettings = OpenCVSettings()
    folder: FolderSettings = FolderSettings()
    node: NodeSettings = NodeSettings()


def load_camera_config(cfg: dict[str, Any]) -> CameraConfig:
    """Validate the `camera` section; a bad value raises ConfigError naming camera.<field>."""
    return section(cfg, "camera", CameraConfig)
