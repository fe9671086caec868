"""Where a results row comes from: the commit of the code, the library versions, the driver and
the device. Every writer of rows (the bench runner and its cluster workers, the studies, the
reference renders) takes them from here, so they say the same thing the same way.

A row never says "unknown": :func:`git_commit` refuses (one line) where it cannot tell the
commit, and the runner asks for it before anything is measured.
"""
from __future__ import annotations

import importlib.metadata
import os
import platform
import subprocess
from pathlib import Path

from engine.errors import PhotonbenchError

__all__ = ["ROOT", "git_commit", "version", "driver_version", "run_environment", "device_environment", "one_line"]

ROOT = Path(__file__).resolve().parents[1]


def git_commit(required: bool = True) -> str | None:
    """The commit of the code that runs: PHOTONBENCH_GIT_COMMIT where it is set (the GPU machine
    runs a copy that is not a checkout: harness/gpu_host/gpu_bench.sh documents passing it along), else
    git's HEAD of the project. Where neither tells one, raises (a row never says "unknown"), or
    with ``required=False`` returns None."""
    env = os.environ.get("PHOTONBENCH_GIT_COMMIT", "").strip()
    if env and env.lower() != "unknown":
        return env
    try:
        r = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True,
                           text=True, timeout=10)
    except (OSError, subprocess.SubprocessError):
        r = None
    if r is not None and r.returncode == 0 and r.stdout.strip():
        return r.stdout.strip()
    if not required:
        return None
    raise PhotonbenchError("cannot tell the git commit of this code (no git checkout here): set "
                           "PHOTONBENCH_GIT_COMMIT to the commit it was copied from, e.g. "
                           "PHOTONBENCH_GIT_COMMIT=$(git rev-parse --short HEAD)")


def version(dist: str) -> str:
    """The installed version of a distribution (``warp-lang``, ``mitsuba``, ...), or "not installed"."""
    try:
        return importlib.metadata.version(dist)
    except importlib.metadata.PackageNotFoundError:
        return "not installed"


def driver_version() -> str:
    """The CUDA driver's version as Warp sees it (the fallback where a measure reports none)."""
    try:
        import warp as wp
        if wp.get_cuda_device_count() == 0:
            return "none (no CUDA device)"
        return ".".join(map(str, wp.get_cuda_driver_version()))
    except Exception:  # Warp missing or too old to tell: the measure may still report it
        return "not reported"


def run_environment() -> dict:
    """Provenance every row carries (a measure's own values win): the commit (or a refusal),
    the library versions and the driver."""
    return {"git_commit": git_commit(), "warp_version": version("warp-lang"),
            "mitsuba_version": version("mitsuba"), "driver_version": driver_version()}


def device_environment(device: str) -> dict:
    """What a measure reports of the device it ran on: its name and memory, Warp's and Mitsuba's
    versions as imported, and the CUDA driver (empty on the CPU)."""
    import warp as wp
    dev = wp.get_device(device)
    env = {"device_name": dev.name if dev.is_cuda else platform.processor() or "cpu",
           "gpu_memory_gb": round(dev.total_memory / 2**30, 1) if dev.is_cuda else float("nan"),
           "warp_version": wp.__version__, "driver_version": ""}
    if dev.is_cuda:
        try:
            env["driver_version"] = ".".join(map(str, wp.get_cuda_driver_version()))
        except Exception:
            pass
    try:
        import mitsuba
        env["mitsuba_version"] = mitsuba.__version__
    except Exception:
        env["mitsuba_version"] = ""
    return env


def one_line(exc: BaseException) -> str:
    """An exception as the one line a row's `error` records: ``Type: message``."""
    msg = " ".join(str(exc).split())
    return f"{type(exc).__name__}: {msg}" if msg else type(exc).__name__
