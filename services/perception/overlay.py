"""Debug overlay for `ezreal perceive --overlay`: one picture that can be read without the console.

Layout, top to bottom: a header strip with the prompt, the visibility state and the anchor score;
the camera image with the finest level's tiles tinted by their raw score, the coarse grid with its
fused scores, and the anchor (box + cross) unless the target is occluded; a footer strip with the
colour bar and its numbers.

Why each part: the tint uses shared/heat.py's absolute scale (0 -> dark end, 1 -> bright end,
clipped), the same mapping as `ezreal view`, so a dull frame whose best tile scores 0.13 stays dark
instead of being stretched to the top of the map, and two overlays compare by colour. The prompt is
in the picture because an overlay passed around without its command line is otherwise ambiguous.
An occluded result still has an arg-max tile, but the pipeline says the target is not there, so
drawing a box on it would show a detection that was rejected; the header says "no anchor" instead.

Pure: numpy image in, numpy image out (RGB); the file I/O is in ezreal/commands/perceive.py.
"""

from __future__ import annotations

import cv2
import numpy as np

from services.perception.pipeline import Result
from shared import heat

FONT = cv2.FONT_HERSHEY_SIMPLEX
HEADER_H = 30
FOOTER_H = 46
BAR_H = 12
TICKS = (0.0, 0.25, 0.5, 0.75, 1.0)
VISIBILITY_COLOURS = {"visible": (0, 200, 0), "partial": (255, 200, 0), "occluded": (160, 160, 160)}
ANCHOR_COLOUR = (0, 120, 255)  # blue: no entry of the inferno map, so it stands out on any tint
TEXT = (255, 255, 255)
STRIP = (32, 32, 32)


def fit_text(text: str, max_width: int, scale: float, thickness: int = 1) -> str:
    """`text` cut with "..." to fit max_width pixels (a long prompt must not run off the strip).
    Hershey fonts are ASCII only: other characters are drawn as '?', so they are replaced here
    explicitly rather than left to OpenCV."""
    text = text.encode("ascii", "replace").decode("ascii")
    if cv2.getTextSize(text, FONT, scale, thickness)[0][0] <= max_width:
        return text
    while text and cv2.getTextSize(text + "...", FONT, scale, thickness)[0][0] > max_width:
        text = text[:-1]
    return text + "..."


def tint_tiles(rgb: np.ndarray, boxes: np.ndarray, scores: np.ndarray, alpha: float) -> np.ndarray:
    """The image with every tile (boxes (r, c, 4) x0 y0 x1 y1) blended with its score's colour."""
    colours = heat.LUT[heat.to_index(scores).reshape(-1)]
    tint = rgb.copy()
    for (x0, y0, x1, y1), c in zip(boxes.reshape(-1, 4).astype(int), colours, strict=True):
        tint[y0:y1, x0:x1] = c
    return cv2.addWeighted(tint, alpha, rgb, 1 - alpha, 0)


def header(width: int, prompt: str, res: Result) -> np.ndarray:
    """(HEADER_H, width, 3): `prompt: "..."` on the left, visibility and anchor score on the right."""
    strip = np.full((HEADER_H, width, 3), STRIP, np.uint8)
    right = (f"{res.visibility}, anchor {res.anchor_score:.2f}" if res.visibility != "occluded"
             else f"occluded (best {res.anchor_score:.2f}), no anchor")
    rw = cv2.getTextSize(right, FONT, 0.5, 1)[0][0]
    cv2.putText(strip, right, (width - rw - 8, 20), FONT, 0.5, VISIBILITY_COLOURS.get(res.visibility, TEXT), 1,
                cv2.LINE_AA)
    left = fit_text(f'prompt: "{prompt}"', max(width - rw - 24, 0), 0.5)
    cv2.putText(strip, left, (8, 20), FONT, 0.5, TEXT, 1, cv2.LINE_AA)
    return strip


def footer(width: int) -> np.ndarray:
    """(FOOTER_H, width, 3): the colour bar of shared/heat.py with its tick values, and what it is."""
    strip = np.full((FOOTER_H, width, 3), STRIP, np.uint8)
    x0, x1 = 12, width - 12
    strip[6:6 + BAR_H, x0:x1] = heat.colorbar(x1 - x0, BAR_H)
    lo, hi = heat.SCALE
    for t in TICKS:
        x = round(x0 + (t - lo) / (hi - lo) * (x1 - x0 - 1))
        cv2.line(strip, (x, 6 + BAR_H), (x, 6 + BAR_H + 3), TEXT, 1)
        label = f"{t:g}"
        lw = cv2.getTextSize(label, FONT, 0.4, 1)[0][0]
        lx = min(max(x - lw // 2, 0), width - lw)
        cv2.putText(strip, label, (lx, 6 + BAR_H + 15), FONT, 0.4, TEXT, 1, cv2.LINE_AA)
    note = fit_text(f"fine-tile saliency, absolute {lo:g}..{hi:g} ({heat.COLORMAP_NAME}, clipped); "
                    "numbers: fused coarse scores", width - 16, 0.38)
    cv2.putText(strip, note, (8, FOOTER_H - 4), FONT, 0.38, TEXT, 1, cv2.LINE_AA)
    return strip


def draw_overlay(rgb: np.ndarray, res: Result, prompt: str, alpha: float = 0.45) -> np.ndarray:
    """(HEADER_H + H + FOOTER_H, W, 3) RGB uint8: header, annotated image, colour bar (see above)."""
    out = tint_tiles(rgb, res.boxes[0], res.raw[0], alpha)
    top = len(res.boxes) - 1
    rows, cols = res.boxes[top].shape[:2]
    for r in range(rows):
        for c in range(cols):
            x0, y0, x1, y1 = (int(v) for v in res.boxes[top][r, c])
            cv2.rectangle(out, (x0, y0), (x1 - 1, y1 - 1), TEXT, 1)
            cv2.putText(out, f"{res.fused[top][r, c]:.2f}", (x0 + 4, y0 + 16), FONT, 0.45, TEXT, 1, cv2.LINE_AA)
    if res.visibility != "occluded":
        x0, y0, x1, y1 = (int(v) for v in res.anchor_box)
        cv2.rectangle(out, (x0, y0), (x1 - 1, y1 - 1), ANCHOR_COLOUR, 3)
        u, v = (round(p) for p in res.anchor_pixel)
        cv2.drawMarker(out, (u, v), ANCHOR_COLOUR, cv2.MARKER_CROSS, 18, 2)
    w = out.shape[1]
    return np.concatenate([header(w, prompt, res), out, footer(w)], axis=0)
