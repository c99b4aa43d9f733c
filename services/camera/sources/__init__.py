"""The camera sources behind services.camera.frames.Source, built from the `camera` config.

`make_source(cfg)` imports only the source asked for: pyrealsense2 is loaded for `realsense` alone.
`source_factory(cfg)` is what the capture re-opens a source with after a fault: for a folder, every
source it makes shares one bookmark, so playback resumes where the fault was.
"""

from __future__ import annotations

from collections.abc import Callable

from services.camera.config import CameraConfig
from services.camera.frames import Source


def make_source(cfg: CameraConfig, *, device: str | None = None, bookmark=None) -> Source:
    """The configured source; `device` overrides its device (opencv), folder (folder) or serial
    (realsense); `bookmark` (a folder's FolderBookmark) is where its playback resumes."""
    if cfg.source == "folder":
        from services.camera.sources.folder import FolderSource

        return FolderSource(cfg.folder, device, bookmark=bookmark)
    if cfg.source == "opencv":
        from services.camera.sources.opencv import OpenCVSource

        return OpenCVSource(cfg.opencv, device)
    from services.camera.sources.realsense import RealSenseSource

    settings = cfg.realsense if device is None else cfg.realsense.model_copy(update={"serial": device})
    return RealSenseSource(settings)


def source_factory(cfg: CameraConfig, *, device: str | None = None) -> Callable[[], Source]:
    """A fresh source per (re-)open, as Capture needs; a folder's sources share one bookmark."""
    if cfg.source != "folder":
        return lambda: make_source(cfg, device=device)
    from services.camera.sources.folder import FolderBookmark

    bookmark = FolderBookmark()
    return lambda: make_source(cfg, device=device, bookmark=bookmark)
