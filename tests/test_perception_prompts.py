"""Closed-vocabulary encoders reject prompts they cannot ground (issue 13, item 7).

Before: `perceive --prompt "a purple elephant"` with the compact encoder reported the target
*visible* at -27 deg (the bag of words kept only "a"), and the oracle answered an all-zero map,
"occluded" for ever, to a goal that names no class. Now both say why and list what they know; the
hf encoder keeps an open vocabulary.
"""

from __future__ import annotations

import numpy as np
import pytest

from services.perception.config import load
from services.perception.encoders import make_encoder
from services.perception.encoders.base import FrameAux, UngroundablePrompt
from services.perception.pipeline import Options, Pipeline
from shared.config import load_config
from shared.geometry import CameraIntrinsics

CLASSES = ["sky", "ground", "building", "billboard", "vegetation", "distractor", "robot",
           "water_tower", "library", "radio_mast", "statue"]


@pytest.fixture(scope="module")
def compact():
    return make_encoder("compact", load(load_config()))


@pytest.mark.parametrize("prompt, why", [
    ("a purple elephant", "'elephant', 'purple'"),
    ("a", "names nothing"),
    ("go to the", "names nothing"),
    ("the red water tower next to the zebra", "'next', 'zebra'"),
])
def test_compact_rejects_what_it_was_never_taught_and_lists_what_it_knows(compact, prompt, why):
    with pytest.raises(UngroundablePrompt) as e:
        compact.check_prompt(prompt)
    msg = str(e.value)
    assert why in msg and "a red water tower" in msg and "the library" in msg and "hf:" in msg


def test_compact_grounds_every_prompt_the_simulator_uses_and_other_phrasings(compact):
    sim = pytest.importorskip("services.base_driver.sim")
    prompts = [p for kind in sim.TARGET_KINDS.values() for p in kind.prompts]
    assert prompts
    for p in [*prompts, "go to the red water tower", "Find the STATUE!", "a tall striped radio mast"]:
        compact.check_prompt(p)
    assert "a statue" in compact.known_prompts()


def test_a_pipeline_run_refuses_an_ungroundable_prompt_before_scoring(compact):
    pipe = Pipeline(compact, Options.from_config(load(load_config()), "compact"))
    rgb = np.zeros((480, 640, 3), np.uint8)
    K = CameraIntrinsics.from_vfov(640, 480, 60.0)
    with pytest.raises(UngroundablePrompt):
        pipe.run(rgb, "a purple elephant", K)
    assert pipe.run(rgb, "a statue", K).visibility in ("visible", "partial", "occluded")


def test_oracle_rejects_a_goal_that_names_no_segmentation_class():
    oracle = make_encoder("oracle", load(load_config()))
    with pytest.raises(UngroundablePrompt) as e:
        oracle.check_prompt("a purple elephant", None, CLASSES)
    assert "water tower" in str(e.value) and "radio mast" in str(e.value)
    with pytest.raises(UngroundablePrompt):
        oracle.check_prompt("anything", "unicorn", CLASSES)
    oracle.check_prompt("the statue", None, CLASSES)
    oracle.check_prompt("a purple elephant", "water_tower", CLASSES)  # the goal's kind decides
    oracle.check_prompt("a purple elephant", None, None)  # no segmentation yet: judged on the frame
    pipe = Pipeline(oracle, Options.from_config(load(load_config()), "oracle"))
    labels = np.zeros((480, 640), np.uint8)
    with pytest.raises(UngroundablePrompt):
        pipe.run(np.zeros((480, 640, 3), np.uint8), "a purple elephant", CameraIntrinsics.from_vfov(640, 480, 60.0),
                 FrameAux(labels=labels, classes=CLASSES))


def test_an_open_vocabulary_encoder_accepts_any_non_blank_prompt():
    from services.perception.encoders.base import Encoder

    class Open(Encoder):
        name = "open"

        def encode_tiles(self, image, boxes, aux=None):
            return np.zeros((len(boxes), 2), np.float32)

        def _encode_texts(self, texts):
            return np.zeros((len(texts), 2), np.float32)

    enc = Open()
    enc.check_prompt("a purple elephant")
    assert enc.known_prompts() is None
    with pytest.raises(UngroundablePrompt):
        enc.check_prompt("   ")


def test_perceive_with_an_ungroundable_prompt_is_a_one_line_error(tmp_path, capsys):
    import cv2

    from ezreal.cli import main

    img = tmp_path / "x.png"
    cv2.imwrite(str(img), np.zeros((48, 64, 3), np.uint8))
    capsys.readouterr()
    assert main(["perceive", str(img), "--prompt", "a purple elephant"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "cannot ground the prompt 'a purple elephant'" in err[0], err


def test_status_prints_the_goal_a_service_rejected():
    from ezreal.commands.status import problems

    services = [{"role": "perception", "health": {"extra": {"goal_error": "compact encoder cannot ground ..."}}},
                {"role": "planner", "health": {"extra": {}}}, {"role": "memory", "health": None}]
    assert problems(services) == ["perception: goal rejected: compact encoder cannot ground ..."]
