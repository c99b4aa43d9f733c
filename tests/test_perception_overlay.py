"""`perceive --overlay`'s picture (services/perception/overlay.py): absolute colour scale with its
bar, the prompt drawn, no anchor box on an occluded result. Pixels checked, oracle encoder."""

from __future__ import annotations

import dataclasses

import numpy as np

from services.perception import overlay
from services.perception.encoders.base import FrameAux
from services.perception.encoders.oracle import OracleEncoder
from services.perception.pipeline import Options, Pipeline, Result
from shared import heat
from shared.geometry import CameraIntrinsics

CLASSES = ["sky", "ground", "building", "billboard", "vegetation", "distractor", "robot",
           "water_tower", "library", "radio_mast", "statue"]
W, H = 640, 480
K = CameraIntrinsics.from_vfov(W, H, 60.0)
PROMPT = "a red water tower"


def _result(with_target: bool) -> Result:
    labels = np.zeros((H, W), np.uint8)
    if with_target:
        labels[200:230, 500:520] = 7
    aux = FrameAux(labels=labels, classes=CLASSES, target_kind="water_tower")
    return Pipeline(OracleEncoder(), Options(thresholds=((1.0, 0.0),) * 3)).run(
        np.zeros((H, W, 3), np.uint8), PROMPT, K, aux)


def _image(out: np.ndarray) -> np.ndarray:
    """The camera part of an overlay (between the header and footer strips)."""
    return out[overlay.HEADER_H:overlay.HEADER_H + H]


def _anchor_pixels(img: np.ndarray) -> int:
    return int((img == np.array(overlay.ANCHOR_COLOUR, np.uint8)).all(axis=2).sum())


def test_same_score_same_colour_whatever_the_frame_range():
    base = _result(True)
    fine = base.raw[0]
    r, c = fine.shape[0] // 2, fine.shape[1] // 2 + 1  # a fine tile away from the coarse numbers
    dull = np.full_like(fine, 0.05)
    bright = np.linspace(0.0, 0.95, fine.size).reshape(fine.shape)
    dull[r, c] = bright[r, c] = 0.3  # the top of the dull frame, the middle of the bright one
    dull[r, c + 1], bright[r, c + 1] = 0.13, 0.13
    outs = [overlay.draw_overlay(np.zeros((H, W, 3), np.uint8),
                                 dataclasses.replace(base, raw=[f, *base.raw[1:]], visibility="occluded"), PROMPT)
            for f in (dull, bright)]
    for cc in (c, c + 1):
        x0, y0, x1, y1 = (int(v) for v in base.boxes[0][r, cc])
        px = [_image(o)[(y0 + y1) // 2, (x0 + x1) // 2] for o in outs]
        assert (px[0] == px[1]).all()
        want = np.round(heat.LUT[heat.to_index(np.array(dull[r, cc]))] * 0.45).astype(int)
        assert np.abs(px[0].astype(int) - want).max() <= 1  # the absolute scale, not a min-max rescale
    # 0.3 at the top of the dull frame is not drawn with the top colour of the map
    x0, y0, x1, y1 = (int(v) for v in base.boxes[0][r, c])
    assert np.abs(_image(outs[0])[(y0 + y1) // 2, (x0 + x1) // 2].astype(int)
                  - np.round(heat.LUT[255] * 0.45)).max() > 40


def test_occluded_draws_no_anchor_box_visible_does():
    grey = np.full((H, W, 3), 90, np.uint8)
    seen, hidden = _result(True), _result(False)
    assert seen.visibility == "visible" and hidden.visibility == "occluded"
    assert _anchor_pixels(_image(overlay.draw_overlay(grey, seen, PROMPT))) > 500
    assert _anchor_pixels(_image(overlay.draw_overlay(grey, hidden, PROMPT))) == 0


def test_prompt_is_drawn_and_the_colour_bar_has_its_numbers():
    res = _result(True)
    out = overlay.draw_overlay(np.zeros((H, W, 3), np.uint8), res, PROMPT)
    assert out.shape == (overlay.HEADER_H + H + overlay.FOOTER_H, W, 3)
    head = out[:overlay.HEADER_H]
    left = head[:, :W // 2]
    assert ((left != np.array(overlay.STRIP, np.uint8)).any(axis=2)).sum() > 200  # prompt text drawn
    other = overlay.draw_overlay(np.zeros((H, W, 3), np.uint8), res, "a tall radio mast")[:overlay.HEADER_H]
    assert (other[:, :W // 2] != left).any()  # the text is the prompt's, not a fixed label
    foot = out[-overlay.FOOTER_H:]
    bar = foot[6:6 + overlay.BAR_H, 12:W - 12]
    assert (bar[:, 0] == heat.LUT[0]).all() and (bar[:, -1] == heat.LUT[255]).all()
    labels = foot[6 + overlay.BAR_H + 4:6 + overlay.BAR_H + 17]  # tick numbers under the bar
    assert ((labels != np.array(overlay.STRIP, np.uint8)).any(axis=2)).sum() > 50


def test_long_and_non_ascii_prompts_fit_the_strip():
    text = overlay.fit_text("ein sehr hoher Wasserturm mit rotem Dach, " * 5 + "grün", 300, 0.5)
    assert text.endswith("...") and text.isascii()
    import cv2

    assert cv2.getTextSize(text, overlay.FONT, 0.5, 1)[0][0] <= 300
