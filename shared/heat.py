"""Saliency scores as colours on one absolute scale, and the colour bar that states it.

The scale is fixed, SCALE = (0, 1): a score s is drawn with colour map entry clip(s, 0, 1) * 255,
whatever the other scores of the frame are. A frame whose best tile scores 0.13 therefore stays
dark, instead of being stretched to the top of the map as a per-image min-max rescale would do
(the fault of the old `perceive --overlay`). Values outside the scale are clipped and that is said
beside the bar, so a clipped map is never mistaken for a calibrated one. Pure numpy + OpenCV's
colour map table: nothing here needs Rerun. It lives in shared/ because two pictures use it, the
Rerun view (ezreal/view/scene.py) and the perception service's `perceive --overlay`
(services/perception/overlay.py), and they must agree: one score, one colour, in both.
"""

from __future__ import annotations

import cv2
import numpy as np

SCALE = (0.0, 1.0)
COLORMAP = cv2.COLORMAP_INFERNO
COLORMAP_NAME = "inferno"
ALPHA = 150  # of 255: the camera image stays readable under the heat map


def _lut() -> np.ndarray:
    """The 256 RGB entries of the colour map (index 0 = SCALE[0], 255 = SCALE[1])."""
    bgr = cv2.applyColorMap(np.arange(256, dtype=np.uint8).reshape(256, 1), COLORMAP)
    return bgr[:, 0, ::-1].copy()


LUT = _lut()


def to_index(scores: np.ndarray) -> np.ndarray:
    """Scores -> colour map indices 0..255 on the absolute SCALE (clipped, never rescaled)."""
    lo, hi = SCALE
    x = (np.asarray(scores, dtype=np.float64) - lo) / (hi - lo)
    return np.round(np.clip(x, 0.0, 1.0) * 255.0).astype(np.uint8)


def heat_rgba(scores: np.ndarray, size: tuple[int, int] | None = None, alpha: int = ALPHA) -> np.ndarray:
    """(H, W, 4) uint8: the tile scores of one level coloured on SCALE, each tile blown up to the
    pixels it covers when `size` = (width, height) of the camera image is given (nearest neighbour:
    tile edges stay sharp, no interpolated score that was never computed)."""
    idx = to_index(scores)
    if size is not None:
        idx = cv2.resize(idx, (int(size[0]), int(size[1])), interpolation=cv2.INTER_NEAREST)
    rgba = np.empty((*idx.shape, 4), np.uint8)
    rgba[..., :3] = LUT[idx]
    rgba[..., 3] = alpha
    return rgba


def colorbar(width: int = 256, height: int = 20) -> np.ndarray:
    """(height, width, 3) uint8: SCALE[0] on the left to SCALE[1] on the right."""
    idx = np.round(np.linspace(0, 255, width)).astype(np.uint8)
    return np.repeat(LUT[idx][None, :, :], height, axis=0)


def scale_text() -> str:
    lo, hi = SCALE
    return (f"Saliency colour scale: absolute, {lo:g} (left of the bar, dark) to {hi:g} (right, bright), "
            f"colour map {COLORMAP_NAME}; scores outside [{lo:g}, {hi:g}] are clipped. The same score has the "
            f"same colour on every frame and every level (no per-image min-max rescale).")
