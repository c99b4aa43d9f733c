"""shared/allocator.py: tuned glibc malloc keeps a frame's freed buffers mapped (no page faults on the
next frame); EZREAL_MALLOC_TUNING=0 leaves the defaults. Each case runs in a fresh interpreter,
since the allocator's state is per process."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

from shared.config import REPO_ROOT

# A frame's worth of large buffers: five 7 MB arrays allocated, written and freed, ten times; the
# minor page faults of the last eight frames, per frame.
FRAMES = """
import json, resource, sys
from shared.allocator import keep_freed_memory
state = keep_freed_memory()
import numpy as np
def frame():
    bufs = [np.ones(7 << 20, np.uint8) for _ in range(5)]
    return sum(int(b[::4096].sum()) for b in bufs)
frame(); frame()
f0 = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
for _ in range(8):
    frame()
print(json.dumps({"state": state, "faults": (resource.getrusage(resource.RUSAGE_SELF).ru_minflt - f0) / 8}))
"""


def _frames(env_value: str | None) -> dict:
    env = {k: v for k, v in os.environ.items() if k != "EZREAL_MALLOC_TUNING"}
    if env_value is not None:
        env["EZREAL_MALLOC_TUNING"] = env_value
    out = subprocess.run([sys.executable, "-c", FRAMES], cwd=REPO_ROOT, env=env, capture_output=True, text=True,
                         timeout=60, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def test_tuned_malloc_keeps_freed_frames_mapped_and_the_switch_turns_it_off():
    tuned = _frames(None)
    if tuned["state"] != "tuned":
        pytest.skip(f"no glibc malloc to tune here: {tuned['state']}")
    default = _frames("0")
    assert default["state"] == "off (EZREAL_MALLOC_TUNING=0)"
    pages = 5 * (7 << 20) // 4096  # what a frame touches
    # glibc's defaults give a good part of the pages back every frame (2030 of 8960 here; its dynamic
    # threshold adapts to the largest block, not to a frame of several), the tuned allocator none
    assert default["faults"] > pages / 10, default
    assert tuned["faults"] < pages / 100, tuned


def test_every_ezreal_process_tunes_malloc_first():
    """ezreal.cli main() is the entry of every service process and command: it tunes before it parses."""
    code = ("from shared import allocator\n"
            "from ezreal.cli import main\n"
            "print('BEFORE', allocator.state)\n"
            "try:\n    main(['status', '--help'])\nexcept SystemExit:\n    pass\n"
            "print('AFTER', allocator.state)\n")
    env = {k: v for k, v in os.environ.items() if k != "EZREAL_MALLOC_TUNING"}
    out = subprocess.run([sys.executable, "-c", code], cwd=REPO_ROOT, env=env, capture_output=True, text=True,
                         timeout=120, check=True).stdout
    lines = [ln for ln in out.splitlines() if ln.startswith(("BEFORE", "AFTER"))]
    assert lines[0] == "BEFORE not called"
    assert lines[1] in ("AFTER tuned", "AFTER not glibc: left as it is"), lines
