"""What `ezreal camera check` reports about a source: measured rate, model, depth range, a preview.

Pure (frames in, numbers and an image out), so the command stays a thin shell around it:
- `summarize(frames, elapsed)`: fps measured from the frames' own stamps (what the service would
  publish), resolution, fx/fy/cx/cy, and over the last frame's depth the finite share and its
  5th / 50th / 95th percentiles and extremes (inf = no return is not a range);
- `preview(frame)`: colour beside the depth colour-mapped (turbo, near = red... far = blue, by
  the depth's own 2nd-98th percentile; no return black), one BGR image for cv2.imwrite.
"""

from __future__ import annotations

import cv2
import numpy as np

from services.camera.frames import Frame


def summarize(frames: list[Frame], elapsed_s: float) -> dict:
    if not frames:
        raise ValueError("no frames to summarize")
    last = frames[-1]
    K = last.model.K
    stamps = [f.stamp for f in frames]
    fps = (len(frames) - 1) / (stamps[-1] - stamps[0]) if len(frames) > 1 and stamps[-1] > stamps[0] else 0.0
    out: dict = {
        "frames": len(frames), "elapsed_s": round(elapsed_s, 3), "fps": round(fps, 2),
        "width": last.model.width, "height": last.model.height,
        "fx": float(K[0, 0]), "fy": float(K[1, 1]), "cx": float(K[0, 2]), "cy": float(K[1, 2]),
        "depth": None,
    }
    if last.depth is not None:
        d = last.depth
        finite = d[np.isfinite(d)]
        out["depth"] = {"valid_fraction": round(float(finite.size / d.size), 4)}
        if finite.size:
            p5, p50, p95 = np.percentile(finite, [5, 50, 95])
            out["depth"].update(min_m=round(float(finite.min()), 3), p5_m=round(float(p5), 3),
                                median_m=round(float(p50), 3), p95_m=round(float(p95), 3),
                                max_m=round(float(finite.max()), 3))
    return out


def colourize_depth(depth: np.ndarray) -> np.ndarray:
    """(H, W) metres -> (H, W, 3) BGR, turbo over the 2-98th percentile, no return black."""
    finite = np.isfinite(depth)
    out = np.zeros((*depth.shape, 3), np.uint8)
    if not finite.any():
        return out
    lo, hi = np.percentile(depth[finite], [2, 98])
    hi = max(hi, lo + 1e-3)
    scaled = np.clip((np.where(finite, depth, hi) - lo) / (hi - lo), 0.0, 1.0)
    mapped = cv2.applyColorMap((255 * (1.0 - scaled)).astype(np.uint8), cv2.COLORMAP_TURBO)
    out[finite] = mapped[finite]
    return out


def preview(frame: Frame) -> np.ndarray:
    """Colour | depth side by side (BGR); colour alone for an RGB-only source."""
    bgr = cv2.cvtColor(frame.rgb, cv2.COLOR_RGB2BGR)
    if frame.depth is None:
        return bgr
    return np.hstack([bgr, colourize_depth(frame.depth)])
