"""The camera sources behind services.camera.frames.Source, built from the `camera` config.

`make_source(cfg)` imports only the source asked for: pyrealsense2 is loaded for `realsense` alone.
"""

from __future__ import annotations

from services.camera.config import CameraConfig
from services.camera.frames import Source


def make_source(cfg: CameraConfig, *, device: str | None = None) -> Source:
    """The configured source; `device` overrides its device (opencv), folder (folder) or serial (realsense)."""
    if cfg.source == "folder":
        from services.camera.sources.folder import FolderSource

        return FolderSource(cfg.folder, device)
    if cfg.source == "opencv":
        from services.camera.sources.opencv import OpenCVSource

        return OpenCVSource(cfg.opencv, device)
    from services.camera.sources.realsense import RealSenseSource

    settings = cfg.realsense if device is None else cfg.realsense.model_copy(update={"serial": device})
    return RealSenseSource(settings)
