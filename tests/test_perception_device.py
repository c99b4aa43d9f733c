"""The hf: encoders' GPU path (issue 17 item 4), tested where it can be here: device resolution and
its errors, bfloat16 autocast on the CPU against float32 on a tiny CLIP, both impls, and the config
reaching the encoder. The CUDA comparison runs only where torch sees a GPU."""

from __future__ import annotations

import re

import numpy as np
import pytest
import torch

from services.perception.config import PerceptionConfig
from services.perception.encoders import make_encoder
from services.perception.encoders.dense import DenseHFEncoder
from services.perception.encoders.device import check_precision, resolve_device
from services.perception.encoders.hf import HFEncoder
from services.perception.encoders.hf_local import build_random_clip
from services.perception.pyramid import PyramidSpec
from shared.config import ConfigError

IMG = np.random.default_rng(3).integers(0, 255, (240, 320, 3), dtype=np.uint8)
BOXES, _ = PyramidSpec().flat_boxes(240, 320)


@pytest.fixture(scope="module")
def tiny_clip(tmp_path_factory):
    return build_random_clip(tmp_path_factory.mktemp("tiny_clip"))


def cosines(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return (a * b).sum(1) / np.linalg.norm(a, axis=1) / np.linalg.norm(b, axis=1)


def test_devices_resolve_or_fail_naming_the_field():
    assert resolve_device("cpu").type == "cpu"
    assert resolve_device("auto").type == ("cuda" if torch.cuda.is_available() else "cpu")
    with pytest.raises(ConfigError, match=re.escape("perception.hf.device: 'gpu0' is not a device")):
        resolve_device("gpu0")
    with pytest.raises(ConfigError, match="only cpu and cuda"):
        resolve_device("meta")
    if not torch.cuda.is_available():
        with pytest.raises(ConfigError, match=re.escape("hf.device: 'cuda' but this torch sees no CUDA")):
            resolve_device("cuda")
    with pytest.raises(ConfigError, match="float16 autocast is for CUDA"):
        check_precision("float16", torch.device("cpu"))
    with pytest.raises(ConfigError, match=re.escape("perception.hf.precision: 'int8'")):
        check_precision("int8", torch.device("cpu"))
    assert check_precision("bfloat16", torch.device("cpu")) == torch.bfloat16


@pytest.mark.parametrize("cls", [HFEncoder, DenseHFEncoder])
def test_bfloat16_autocast_agrees_with_float32(tiny_clip, cls):
    ref = cls(str(tiny_clip))
    half = cls(str(tiny_clip), precision="bfloat16")
    a, b = ref.encode_tiles(IMG, BOXES), half.encode_tiles(IMG, BOXES)
    assert b.dtype == np.float32 and b.shape == a.shape
    np.testing.assert_allclose(np.linalg.norm(b, axis=1), 1.0, atol=1e-5)  # unit vectors, as float32's
    assert cosines(a, b).min() > 0.98, cosines(a, b).min()
    ta, tb = ref.encode_text("a red water tower"), half.encode_text("a red water tower")
    assert tb.dtype == np.float32 and float(ta @ tb) > 0.98
    assert half.describe()["precision"] == "bfloat16" and half.describe()["device"] == "cpu"
    # the autocast is real: the forward's matmuls ran in bfloat16 (not a float32 run under another name)
    assert not np.array_equal(a, b)


def test_the_config_reaches_the_encoder(tiny_clip):
    pc = PerceptionConfig.model_validate({"hf": {"precision": "bfloat16", "device": "auto"}})
    enc = make_encoder(f"hf:{tiny_clip}", pc)
    assert enc.precision == "bfloat16" and enc.device == resolve_device("auto")
    pc = PerceptionConfig.model_validate({"impl": "dense", "hf": {"precision": "bfloat16"}})
    assert make_encoder(f"hf:{tiny_clip}", pc).precision == "bfloat16"
    with pytest.raises(ConfigError, match=re.escape("perception.hf.device")):
        make_encoder(f"hf:{tiny_clip}", PerceptionConfig.model_validate({"hf": {"device": "tpu"}}))


@pytest.mark.skipif(not torch.cuda.is_available(), reason="no CUDA device here (the CPU path is tested above)")
@pytest.mark.parametrize("precision", ["float32", "float16", "bfloat16"])
def test_cuda_matches_the_cpu(tiny_clip, precision):
    ref = HFEncoder(str(tiny_clip)).encode_tiles(IMG, BOXES)
    gpu = HFEncoder(str(tiny_clip), device="cuda", precision=precision)
    assert cosines(ref, gpu.encode_tiles(IMG, BOXES)).min() > 0.98
    dense_ref = DenseHFEncoder(str(tiny_clip)).encode_tiles(IMG, BOXES)
    dense = DenseHFEncoder(str(tiny_clip), device="cuda", precision=precision).encode_tiles(IMG, BOXES)
    assert cosines(dense_ref, dense).min() > 0.98
