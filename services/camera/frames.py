"""What every camera source hands the node: one Frame type and one small Source interface.

A source knows how to talk to its device (librealsense, cv2.VideoCapture, a folder) and nothing
about Zenoh; the node knows the bus and nothing about devices. Everything between them is numpy:
rgb (H, W, 3) uint8, depth (H, W) float32 metres along the optical axis with inf for "no return"
(the simulator's convention), K the 3x3 pinhole matrix of the published pixels, and the host-clock
stamp of the exposure, so the same node serves every source and a test can feed it anything.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass, field

import numpy as np


class SourceError(RuntimeError):
    """A source that cannot open or read. `kind` is the stable category health counts and the CLI
    maps to its one-line errors: no_device, permission, bad_config, io, unavailable (SDK missing)."""

    def __init__(self, reason: str, kind: str = "io") -> None:
        super().__init__(reason)
        self.reason = reason
        self.kind = kind


@dataclass(frozen=True)
class CameraModel:
    """The pinhole model of the published pixels (after any undistortion or alignment)."""

    width: int
    height: int
    K: np.ndarray  # (3, 3) float64

    def __post_init__(self) -> None:
        K = np.asarray(self.K, dtype=np.float64)
        if K.shape != (3, 3):
            raise ValueError(f"K must be 3x3, got shape {K.shape}")
        if not np.isfinite(K).all() or K[0, 0] <= 0 or K[1, 1] <= 0:
            raise ValueError(f"K must be finite with positive focal lengths, got fx={K[0, 0]} fy={K[1, 1]}")
        object.__setattr__(self, "K", K)

    def same_as(self, other: CameraModel | None) -> bool:
        return (other is not None and (self.width, self.height) == (other.width, other.height)
                and np.array_equal(self.K, other.K))


@dataclass
class Frame:
    """One capture: colour, optional aligned depth, the model they share, and when it was exposed."""

    rgb: np.ndarray                  # (H, W, 3) uint8 RGB
    depth: np.ndarray | None         # (H, W) float32 m, inf = no return; None for RGB-only sources
    model: CameraModel
    stamp: float                     # host clock (Unix seconds) of the exposure
    index: int                       # the source's own frame counter (device frame number, file index)
    extra: dict = field(default_factory=dict)

    def check(self) -> None:
        """ValueError naming what is wrong: a source bug must not reach the bus as a bad message."""
        h, w = self.model.height, self.model.width
        if self.rgb.dtype != np.uint8 or self.rgb.shape != (h, w, 3):
            raise ValueError(f"rgb is {self.rgb.dtype} {self.rgb.shape}, the model says ({h}, {w}, 3) uint8")
        if self.depth is not None:
            if self.depth.dtype != np.float32 or self.depth.shape != (h, w):
                raise ValueError(f"depth is {self.depth.dtype} {self.depth.shape}, the model says ({h}, {w}) float32")
            if np.isnan(self.depth).any() or (self.depth < 0).any():
                raise ValueError("depth holds NaN or negative values")


class Source(ABC):
    """A camera behind one interface. open() and read() raise SourceError; read() returns None when
    no frame came within `timeout_s` (the caller decides when that is a stall)."""

    name: str = "source"

    @abstractmethod
    def open(self) -> None:
        """Connect to the device (or file) and start streaming; SourceError if it cannot."""

    @abstractmethod
    def read(self, timeout_s: float) -> Frame | None:
        """The next frame, or None if none came within timeout_s."""

    @abstractmethod
    def close(self) -> None:
        """Stop streaming and release the device; safe to call twice or after a failed open()."""

    def describe(self) -> dict:
        """What `ezreal camera check` and health show about the opened source."""
        return {"source": self.name}

    def frame_gap_s(self) -> float:
        """The longest wait between two frames that is the source's own pacing, not a fault: a
        folder or a video file played at its rate waits one period. Capture adds it to the stall
        limit; without it a recording slower than the limit re-opened at every frame and played
        frame 0 forever (found in review). 0 for a live device, which is paced by its sensor."""
        return 0.0

    def ended(self) -> bool:
        """A recording played to its last frame with looping off: not a stall and nothing to
        re-open (re-opening played it again from the start with fresh stamps)."""
        return False
