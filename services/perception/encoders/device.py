"""Where the hf: encoders run and at what precision: the remote-perception workstation's GPU path.

- device: "cpu", "cuda" / "cuda:N", or "auto" (the first CUDA device where torch has one, else
  the CPU). Asking for CUDA where there is none fails at start-up naming the config field, rather
  than a robot silently perceiving at a tenth of the rate it was planned for.
- precision: "float32" (the reference), or autocast to "bfloat16" / "float16": the matmuls run in
  half precision (tensor cores on a GPU), the outputs come back as float32 unit vectors, so
  scores, thresholds and descriptors keep their meaning. float16 is for GPUs; on the CPU use
  bfloat16 (or float32).
- transfers: the uint8-derived batch is pinned and copied asynchronously to a CUDA device, so the
  copy of the 126 tiles overlaps what is left of preprocessing.

Pure torch, no Zenoh; tested on the CPU (bfloat16 autocast against float32), the CUDA branch
only where a GPU is present (tests skip it otherwise).
"""

from __future__ import annotations

import contextlib
from typing import Any

import torch

from shared.config import ConfigError

PRECISIONS = {"float32": torch.float32, "bfloat16": torch.bfloat16, "float16": torch.float16}


def resolve_device(name: str, field: str = "perception.hf.device") -> torch.device:
    """The torch device for a config value, or ConfigError naming the field."""
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    try:
        dev = torch.device(name)
    except (RuntimeError, ValueError):
        raise ConfigError(f"config field {field}: {name!r} is not a device (cpu, cuda, cuda:N, auto)") from None
    if dev.type not in ("cpu", "cuda"):
        raise ConfigError(f"config field {field}: {name!r}: only cpu and cuda are supported")
    if dev.type == "cuda":
        if not torch.cuda.is_available():
            raise ConfigError(f"config field {field}: {name!r} but this torch sees no CUDA device "
                              f"(torch {torch.__version__}, CUDA build {torch.version.cuda}); use cpu or auto")
        if dev.index is not None and dev.index >= torch.cuda.device_count():
            raise ConfigError(f"config field {field}: {name!r} but only {torch.cuda.device_count()} CUDA device(s)")
    return dev


def check_precision(precision: str, device: torch.device, field: str = "perception.hf.precision") -> torch.dtype:
    if precision not in PRECISIONS:
        raise ConfigError(f"config field {field}: {precision!r}, use one of {', '.join(PRECISIONS)}")
    if precision == "float16" and device.type == "cpu":
        raise ConfigError(f"config field {field}: float16 autocast is for CUDA devices; on the CPU use bfloat16")
    return PRECISIONS[precision]


def autocast(device: torch.device, dtype: torch.dtype) -> Any:
    """The forward's precision context: nothing for float32, torch.autocast otherwise."""
    if dtype == torch.float32:
        return contextlib.nullcontext()
    return torch.autocast(device_type=device.type, dtype=dtype)


def to_device(x: torch.Tensor, device: torch.device) -> torch.Tensor:
    """A CPU tensor onto `device`: pinned and non-blocking for CUDA, untouched for the CPU."""
    if device.type != "cuda":
        return x
    return x.pin_memory().to(device, non_blocking=True)


def to_numpy(x: torch.Tensor) -> Any:
    """float32 on the host, whatever device and precision produced it."""
    return x.detach().float().cpu().numpy()


def synchronize(device: torch.device) -> None:
    """Wait for the device's queued work (CUDA runs asynchronously): a timing that ends here is true."""
    if device.type == "cuda":
        torch.cuda.synchronize(device)
