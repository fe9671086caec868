"""Warp start-up and device names: below every module that picks a device (the tracer, the
GPU kd-tree builder, the photon mapper)."""
from __future__ import annotations

import warp as wp

from .errors import PhotonbenchError, unknown

# A frame-sized buffer above this many pixels is refused up front (a clear error instead of
# an allocation failure deep inside Warp).
MAX_PIXELS = 64 * 1024 * 1024


def init_warp():
    """wp.init() without the driver's 'no CUDA driver' line on CPU-only machines (it is
    printed by native code, so stderr is silenced at the file-descriptor level)."""
    import os
    import sys
    wp.config.quiet = True
    wp.config.log_level = wp.LOG_WARNING  # no per-module load lines
    if getattr(init_warp, "done", False):
        return
    sys.stderr.flush()
    saved = os.dup(2)
    try:
        with open(os.devnull, "w") as null:
            os.dup2(null.fileno(), 2)
            wp.init()
    finally:
        os.dup2(saved, 2)
        os.close(saved)
    init_warp.done = True


def resolve_device(name: str | None) -> str:
    """'best' (or None): the first CUDA device if Warp sees one, else the CPU."""
    init_warp()
    cuda = [d.alias for d in wp.get_cuda_devices()]
    if name in (None, "", "best"):
        return cuda[0] if cuda else "cpu"
    if name == "cuda":
        name = "cuda:0"
    known = ["cpu", *cuda]
    if name not in known:
        if name.startswith("cuda"):
            raise PhotonbenchError(f'device "{name}" not available (Warp sees: {", ".join(known)})')
        raise unknown("device", name, known + ["best"])
    return name


def check_resolution(width: int, height: int):
    if width <= 0 or height <= 0:
        raise PhotonbenchError(f"resolution must be positive (got {width}x{height})")
    if width * height > MAX_PIXELS:
        raise PhotonbenchError(f"resolution {width}x{height} is too large (at most {MAX_PIXELS} pixels)")
