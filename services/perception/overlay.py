"""Debug overlay for `ezreal perceive --overlay`: fine tiles tinted by score, coarse grid, anchor."""

from __future__ import annotations

import cv2
import numpy as np

from services.perception.pipeline import Result


def draw_overlay(rgb: np.ndarray, res: Result, alpha: float = 0.45) -> np.ndarray:
    out = rgb.copy()
    fine = res.raw[0]
    lo, hi = float(fine.min()), float(fine.max())
    norm = (fine - lo) / (hi - lo) if hi > lo else np.zeros_like(fine)
    colours = cv2.applyColorMap((norm * 255).astype(np.uint8).reshape(-1, 1), cv2.COLORMAP_JET)[:, 0, ::-1]
    tint = out.copy()
    for (x0, y0, x1, y1), c in zip(res.boxes[0].reshape(-1, 4), colours, strict=True):
        tint[y0:y1, x0:x1] = c
    out = cv2.addWeighted(tint, alpha, out, 1 - alpha, 0)
    top = len(res.boxes) - 1
    rows, cols = res.boxes[top].shape[:2]
    for r in range(rows):
        for c in range(cols):
            x0, y0, x1, y1 = (int(v) for v in res.boxes[top][r, c])
            cv2.rectangle(out, (x0, y0), (x1 - 1, y1 - 1), (255, 255, 255), 1)
            cv2.putText(out, f"{res.fused[top][r, c]:.2f}", (x0 + 4, y0 + 16), cv2.FONT_HERSHEY_SIMPLEX, 0.45,
                        (255, 255, 255), 1, cv2.LINE_AA)
    x0, y0, x1, y1 = (int(v) for v in res.anchor_box)
    cv2.rectangle(out, (x0, y0), (x1 - 1, y1 - 1), (255, 0, 0), 3)
    u, v = (round(p) for p in res.anchor_pixel)
    cv2.drawMarker(out, (u, v), (255, 255, 0), cv2.MARKER_CROSS, 18, 2)
    cv2.putText(out, res.visibility, (8, out.shape[0] - 10), cv2.FONT_HERSHEY_SIMPLEX, 0.6, (255, 255, 0), 2,
                cv2.LINE_AA)
    return out
