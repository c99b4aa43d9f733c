"""The `opencv` source: any cv2.VideoCapture (V4L2 index or path, RTSP/HTTP URL, GStreamer pipeline,
video file) for RGB-only rigs; no depth.

- The model comes from an OpenCV calibration file (services/camera/calibration.py), fitted to the
  size the device actually delivers; without one, an ideal pinhole of `hfov_deg`.
- `undistort: true` remaps every frame to a pinhole image, so perception's rays hold at the edges;
  false publishes the raw frames with the calibrated K.
- A video file is paced at its own frame rate (or `fps`), since VideoCapture reads a file as fast as
  it can; its end is the end of the source (`loop` starts it again). Live sources are read as they
  come; the FFmpeg backend's open/read timeouts are set so a dead stream returns instead of hanging.
- Stamps are the host time a frame was read (VideoCapture has no exposure clock worth trusting).
"""

from __future__ import annotations

import os
import time
from pathlib import Path

import cv2
import numpy as np

from services.camera.calibration import Calibration, Undistorter, ideal_pinhole, load_calibration
from services.camera.config import OpenCVSettings
from services.camera.frames import CameraModel, Frame, Source, SourceError

_BACKENDS = {"any": cv2.CAP_ANY, "v4l2": cv2.CAP_V4L2, "gstreamer": cv2.CAP_GSTREAMER, "ffmpeg": cv2.CAP_FFMPEG}


def parse_device(device: str) -> int | str:
    """"0" -> 0 (a V4L2 index); anything else stays a string (path, URL, pipeline, file)."""
    d = device.strip()
    if not d:
        raise SourceError("camera.opencv.device is empty", "bad_config")
    return int(d) if d.isdigit() else d


def _is_file(device: int | str) -> bool:
    return isinstance(device, str) and "://" not in device and "!" not in device and Path(device).is_file() \
        and not device.startswith("/dev/")


def _why_not(device: int | str) -> SourceError:
    """The clearest reason we can tell for a VideoCapture that did not open."""
    path = f"/dev/video{device}" if isinstance(device, int) else device
    if isinstance(device, int) or path.startswith("/dev/"):
        if not os.path.exists(path):
            return SourceError(f"no camera at {path}", "no_device")
        if not os.access(path, os.R_OK | os.W_OK):
            return SourceError(f"no permission to open {path} (add the user to the 'video' group: docs/camera.md)",
                               "permission")
        return SourceError(f"{path} exists but does not stream (busy, or not a capture device)", "no_device")
    if "://" not in path and "!" not in path and not os.path.exists(path):
        return SourceError(f"no such video file {path}", "no_device")
    return SourceError(f"cv2.VideoCapture cannot open {path!r}", "no_device")


class OpenCVSource(Source):
    name = "opencv"

    def __init__(self, settings: OpenCVSettings, device: str | None = None,
                 now=time.time, sleep=time.sleep) -> None:
        self.settings = settings
        self.device = parse_device(device if device is not None else settings.device)
        self.is_file = _is_file(self.device)
        self._cal: Calibration | None = load_calibration(settings.calibration) if settings.calibration else None
        self._cap: cv2.VideoCapture | None = None
        self._undistort: Undistorter | None = None
        self._model: CameraModel | None = None
        self._now, self._sleep = now, sleep
        self._period = 0.0
        self._next = 0.0
        self._index = 0
        self._ended = False

    def open(self) -> None:
        s = self.settings
        params: list[int] = []
        if s.backend in ("any", "ffmpeg") and not self.is_file:
            params = [cv2.CAP_PROP_OPEN_TIMEOUT_MSEC, 5000, cv2.CAP_PROP_READ_TIMEOUT_MSEC, 2000]
        cap = cv2.VideoCapture(self.device, _BACKENDS[s.backend], params)
        if not cap.isOpened():
            cap.release()
            raise _why_not(self.device)
        if s.width is not None:
            cap.set(cv2.CAP_PROP_FRAME_WIDTH, s.width)
        if s.height is not None:
            cap.set(cv2.CAP_PROP_FRAME_HEIGHT, s.height)
        if s.fps is not None and not self.is_file:
            cap.set(cv2.CAP_PROP_FPS, s.fps)
        self._cap = cap
        self._model = None
        self._undistort = None
        self._index = 0
        self._ended = False
        fps = s.fps or (cap.get(cv2.CAP_PROP_FPS) if self.is_file else 0.0)
        self._period = 1.0 / fps if self.is_file and fps and fps > 0 else 0.0
        self._next = self._now()

    def _fit(self, width: int, height: int) -> None:
        """The model for the size the device delivers (known for sure only from its first frame)."""
        s = self.settings
        if self._cal is None:
            self._model = CameraModel(width, height, ideal_pinhole(width, height, s.hfov_deg))
            return
        cal = self._cal.scaled_to(width, height)
        if s.undistort:
            self._undistort = Undistorter(cal, s.alpha)
            self._model = CameraModel(width, height, self._undistort.K)
        else:
            self._model = CameraModel(width, height, cal.K)

    def read(self, timeout_s: float) -> Frame | None:
        if self._cap is None:
            raise SourceError("opencv source is not open", "io")
        if self._period:
            wait = self._next - self._now()
            if wait > timeout_s:
                self._sleep(timeout_s)
                return None
            if wait > 0:
                self._sleep(wait)
            self._next = max(self._next + self._period, self._now() - self._period)
        ok, bgr = self._cap.read()
        if not ok or bgr is None:
            if self.is_file and self._index > 0 and not self.settings.loop:
                self._ended = True  # played to its end: ended(), not a fault
                return None
            if self.is_file and self.settings.loop and self._index > 0:
                self._cap.set(cv2.CAP_PROP_POS_FRAMES, 0)
                ok, bgr = self._cap.read()
            if not ok or bgr is None:
                raise SourceError("end of video file" if self.is_file else "the capture returned no frame", "io")
        stamp = self._now()
        if bgr.ndim == 2:
            bgr = cv2.cvtColor(bgr, cv2.COLOR_GRAY2BGR)
        h, w = bgr.shape[:2]
        if self._model is None or (self._model.width, self._model.height) != (w, h):
            self._fit(w, h)
        if self._undistort is not None:
            bgr = self._undistort(bgr)
        rgb = np.ascontiguousarray(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB))
        index = self._index
        self._index += 1
        return Frame(rgb=rgb, depth=None, model=self._model, stamp=stamp, index=index)

    def close(self) -> None:
        if self._cap is not None:
            self._cap.release()
            self._cap = None

    def frame_gap_s(self) -> float:
        return self._period

    def ended(self) -> bool:
        return self._ended

    def describe(self) -> dict:
        d: dict = {"source": self.name, "device": str(self.device), "file": self.is_file,
                   "undistort": bool(self._undistort), "calibration": self.settings.calibration}
        if self._cap is not None:
            d["backend"] = self._cap.getBackendName()
        return d
