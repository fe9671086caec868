"""Acceleration structures: the SAH kd-tree (its format, parameters and builder registry in
kdtree.py), built on the host (numpy, kdtree_cpu.py) or by Warp kernels on a device
(kdtree_gpu.py, its device functions in kdtree_gpu_funcs.py), and its ropes. Importing this
package registers every kd-tree builder in KD_BUILDERS."""

from .kdtree import (KD_BUILDERS, LEAF, KdParams, KdTree, build_tree, depth_first_order, node_boxes, sah_cost,
                     structure_problems, tree_depth)
from .kdtree_cpu import build_kdtree  # registers "cpu"
from .kdtree_gpu import build_kdtree_gpu  # registers "gpu"

__all__ = ["KD_BUILDERS", "LEAF", "KdParams", "KdTree", "build_kdtree", "build_kdtree_gpu", "build_tree",
           "depth_first_order", "node_boxes", "sah_cost", "structure_problems", "tree_depth"]
