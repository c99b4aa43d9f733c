"""Reading frames from disk: a plain image, or a `ezreal sim snapshot` folder.

A snapshot folder holds rgb.png, labels.npy (uint8 class per pixel; or a single-channel seg.png of
labels), depth.npy (float32 metres) and truth.json (target kind, class names, distance, bearings,
visible pixels, the camera). `ezreal sim snapshot`'s seg.png is a colour picture with a legend, so
labels.npy is read first and a colour seg.png is never taken for labels. The oracle encoder needs
the labels + the target kind; everything else reads only rgb.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from services.perception.encoders.base import FrameAux
from shared.geometry import CameraIntrinsics


@dataclass
class Frame:
    rgb: np.ndarray
    aux: FrameAux
    depth: np.ndarray | None = None
    truth: dict[str, Any] = field(default_factory=dict)
    intrinsics: CameraIntrinsics | None = None


def read_rgb(path: Path) -> np.ndarray:
    bgr = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if bgr is None:
        raise FileNotFoundError(f"cannot read image {path}")
    return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)


def intrinsics_from_json(data: dict[str, Any]) -> CameraIntrinsics | None:
    """Accepts a CameraInfo-like dict (K as 9 numbers, width, height) or fx/fy/cx/cy/width/height."""
    if not isinstance(data, dict):
        return None
    if "K" in data and "width" in data and "height" in data:
        return CameraIntrinsics.from_matrix(np.asarray(data["K"], float), int(data["width"]), int(data["height"]))
    if all(k in data for k in ("fx", "fy", "cx", "cy", "width", "height")):
        return CameraIntrinsics(int(data["width"]), int(data["height"]), float(data["fx"]), float(data["fy"]),
                                float(data["cx"]), float(data["cy"]))
    for key in ("camera", "intrinsics", "camera_info"):
        if key in data:
            return intrinsics_from_json(data[key])
    return None


def read_camera_info(path: str | Path) -> CameraIntrinsics:
    k = intrinsics_from_json(json.loads(Path(path).read_text()))
    if k is None:
        raise ValueError(f"{path}: expected K (9 numbers) + width + height, or fx, fy, cx, cy, width, height")
    return k


def load_frame(path: str | Path, classes: list[str] | None = None) -> Frame:
    """An image file, or a snapshot folder (rgb.png [+ seg.png, depth.npy, truth.json])."""
    p = Path(path)
    if not p.is_dir():
        return Frame(read_rgb(p), FrameAux())
    rgb = read_rgb(p / "rgb.png")
    truth: dict[str, Any] = {}
    if (p / "truth.json").is_file():
        truth = json.loads((p / "truth.json").read_text())
    labels = None
    if (p / "labels.npy").is_file():
        labels = np.load(p / "labels.npy")
    elif (p / "seg.png").is_file():
        seg = cv2.imread(str(p / "seg.png"), cv2.IMREAD_UNCHANGED)
        if seg is not None and seg.ndim == 2 and seg.shape == rgb.shape[:2]:
            labels = seg
    if labels is not None and labels.shape != rgb.shape[:2]:
        raise ValueError(f"{p}: labels {labels.shape} do not match rgb {rgb.shape[:2]}")
    depth = np.load(p / "depth.npy") if (p / "depth.npy").is_file() else None
    cls = truth.get("classes") or truth.get("class_names") or classes or []
    kind = truth.get("target_kind") or truth.get("target") or truth.get("kind")
    aux = FrameAux(labels=None if labels is None else labels.astype(np.uint8), classes=list(cls),
                   target_kind=kind if isinstance(kind, str) else None)
    return Frame(rgb, aux, depth, truth, intrinsics_from_json(truth))
