"""Where photonbench keeps what it generates: converted scenes, generated meshes, kd-trees."""
from __future__ import annotations

import os
from pathlib import Path


def cache_dir() -> Path:
    d = Path(os.environ.get("PHOTONBENCH_CACHE", Path.home() / ".cache" / "photonbench"))
    d.mkdir(parents=True, exist_ok=True)
    return d
