"""Keep freed memory in the process: glibc malloc tuned for code that allocates and frees the same
large buffers every frame.

Why: glibc serves a request above its mmap threshold (128 KiB at start, raised only as far as the
largest block freed so far) with a fresh mmap and gives the heap top back to the kernel above its
trim threshold, so each frame's large buffers come back as new pages that the kernel must fault in
and zero. The compact encoder's 126-tile forward allocates ~7 MB per layer, so every frame cost
~3500 minor page faults and ~10 ms of system time, about a fifth of the frame on this CPU. Raised
thresholds keep those pages mapped: the computation is unchanged (the same bytes out), only the
allocator's bookkeeping differs. `ezreal bench perception` measures it (faults per frame, and the
compact entry with glibc's defaults in a child process, `compact-glibc-default`).

Every `ezreal` process calls `keep_freed_memory()` first thing (ezreal/cli.py). The cost is memory
that stays mapped after it is freed: at most about `trim_threshold` more resident memory per
process, and in practice what its largest frame needed. `EZREAL_MALLOC_TUNING=0` in the
environment leaves glibc's defaults (a robot short of RAM, or to compare). On a C library other
than glibc (musl, macOS) there is nothing to tune and the call says so.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import os

ENV = "EZREAL_MALLOC_TUNING"

# mallopt parameter numbers from glibc's <malloc.h>
_M_TRIM_THRESHOLD = -1
_M_TOP_PAD = -2
_M_MMAP_THRESHOLD = -3

MIB = 1 << 20

# what the last keep_freed_memory() call did in this process (bench perception reports it)
state = "not called"


def keep_freed_memory(mmap_threshold: int = 32 * MIB, trim_threshold: int = 256 * MIB,
                      top_pad: int = 16 * MIB) -> str:
    """Raise glibc's mmap and trim thresholds (and the heap's growth step) for this process.

    Returns what was done, for a log line: "tuned", "off (EZREAL_MALLOC_TUNING=0)", or why not.
    Call it before the large allocations start; buffers already mmapped stay as they are. The mmap
    threshold's ceiling in glibc is 32 MiB on 64-bit; a buffer larger than that is mmapped anyway."""
    global state
    state = _apply(mmap_threshold, trim_threshold, top_pad)
    return state


def _apply(mmap_threshold: int, trim_threshold: int, top_pad: int) -> str:
    if os.environ.get(ENV, "1").strip().lower() in ("0", "off", "false", "no"):
        return f"off ({ENV}={os.environ[ENV]})"
    name = ctypes.util.find_library("c")
    try:
        libc = ctypes.CDLL(name or "libc.so.6")
        mallopt = libc.mallopt
    except (OSError, AttributeError):
        return "not glibc: left as it is"
    mallopt.argtypes = [ctypes.c_int, ctypes.c_int]
    mallopt.restype = ctypes.c_int
    ok = all(mallopt(param, value) == 1 for param, value in
             ((_M_MMAP_THRESHOLD, mmap_threshold), (_M_TRIM_THRESHOLD, trim_threshold), (_M_TOP_PAD, top_pad)))
    return "tuned" if ok else "mallopt refused: left as it is"
