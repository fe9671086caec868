"""Acceleration structures: the SAH kd-tree, built on the host (numpy, kdtree.py) or by Warp
kernels on a device (kdtree_gpu.py), and its ropes. Importing this package registers every
kd-tree builder in KD_BUILDERS."""

from . import kdtree_gpu  # noqa: F401  (registers "gpu"; kdtree.py registers "cpu")
from .kdtree import KD_BUILDERS, KdParams, KdTree, build_kdtree, build_tree, sah_cost
from .kdtree_gpu import build_kdtree_gpu

__all__ = ["KD_BUILDERS", "KdParams", "KdTree", "build_kdtree", "build_kdtree_gpu", "build_tree", "sah_cost"]
