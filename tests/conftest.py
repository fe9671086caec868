"""Test set-up: CPU by default, a private scene/kd-tree cache, GPU tests skipped with a reason."""
import os
import sys
import tempfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(Path(__file__).parent))
os.environ.setdefault("PHOTONBENCH_CACHE", tempfile.mkdtemp(prefix="photonbench-test-cache-"))

import warp as wp  # noqa: E402

wp.config.quiet = True
wp.config.log_level = wp.LOG_WARNING
wp.init()
HAVE_CUDA = wp.get_cuda_device_count() > 0


def devices():
    """Warp devices to parametrise over: the CPU, plus the first GPU when there is one."""
    return ["cpu"] + (["cuda:0"] if HAVE_CUDA else [])


def pytest_collection_modifyitems(config, items):
    if HAVE_CUDA:
        return
    skip = pytest.mark.skip(reason="needs a CUDA GPU; Warp sees none on this machine")
    for item in items:
        if "gpu" in item.keywords:
            item.add_marker(skip)


def have_external(name: str) -> bool:
    from engine.scene import builtin as scenes
    from engine.errors import SceneError
    try:
        scenes.find_external(name)
        return True
    except SceneError:
        return False
