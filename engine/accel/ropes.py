"""Ropes: the neighbour links of every kd-tree leaf, for stackless traversal.

Popov, Günther, Seidel & Slusallek 2007, "Stackless KD-Tree Traversal for High Performance
GPU Ray Tracing": each leaf face (order -x, +x, -y, +y, -z, +z) points to the node on the
other side of it (-1 on the scene box). The ray leaves a leaf through its exit face, follows
the rope and descends from there to the next leaf, so no stack and no restart from the root.

Construction is the paper's recursive ProcessNode, run breadth-first over whole levels
(like node_boxes) so that Conference's 554K leaves take under a second in numpy: a
node's ropes are its parent's, with the face on the parent's split plane pointing at the
sibling. Before they are handed on, ropes are pushed down (the paper's optimisation) while
the target's split is on the face's axis (take the child adjacent to the face) or does
not cut the face's extent (take the side the face lies in). An optimised rope is thus the
smallest node whose closed box holds the whole face: fewer steps down after each rope.
"""
from __future__ import annotations

import numpy as np

from .kdtree import LEAF, KdTree, node_boxes

__all__ = ["FACES", "build_ropes"]

FACES = ("-x", "+x", "-y", "+y", "-z", "+z")  # face f: axis f // 2, the box's hi side if f is odd


def build_ropes(tree: KdTree) -> np.ndarray:
    """int32 [num_leaves, 6]: the node across each leaf face (-1 on the scene box)."""
    info, split = tree.node_info, tree.node_split
    lo, hi, _ = node_boxes(tree)
    lo, hi = lo.ravel(), hi.ravel()           # flat: node n, axis k at 3 n + k
    axis = info & 3
    child = info >> 2
    out = np.full((len(tree.leaf_begin) - 1, 6), -1, np.int32)
    frontier, ropes = np.zeros(1, np.int32), np.full((1, 6), -1, np.int32)
    while ropes.size:
        # One level at a time; any node order works (breadth- or depth-first), as the
        # frontier lists its nodes explicitly, children pairs in their parents' order.
        _optimise(ropes, frontier, lo, hi, axis, child, split)
        is_leaf = axis[frontier] == LEAF
        out[child[frontier[is_leaf]]] = ropes[is_leaf]
        inner = frontier[~is_leaf]
        k, c = axis[inner], child[inner]
        rows = np.arange(inner.size)
        pair = np.repeat(ropes[~is_leaf][:, None], 2, axis=1)    # (inner, below/above, face)
        pair[rows, 0, 2 * k + 1] = c + 1      # the below child's +k face looks at its sibling ...
        pair[rows, 1, 2 * k] = c              # ... and the above child's -k face at the below one
        frontier = np.stack([c, c + 1], axis=1).ravel().astype(np.int32)
        ropes = pair.reshape(-1, 6)
    return out


def _optimise(ropes, frontier, lo, hi, axis, child, split):
    """Push the ropes (F, 6) of the F frontier nodes down in place, one tree level per pass,
    until the target is a leaf or its split cuts the face."""
    flat = ropes.reshape(-1)
    q = np.flatnonzero((flat >= 0) & (axis[flat] != LEAF)).astype(np.int32)  # axis[-1]: masked
    r = flat[q]
    while q.size:
        row, f = np.divmod(q, 6)
        k, c, p = axis[r], child[r], split[r]
        box = 3 * frontier[row] + k           # the face spans its node's box on the other axes
        below = p >= hi[box]
        nxt = np.where(k == f >> 1, c + 1 - (f & 1), np.where(below, c, c + 1))
        move = (k == f >> 1) | below | (p <= lo[box])
        nxt = np.where(move, nxt, r)
        flat[q] = nxt
        keep = move & (axis[nxt] != LEAF)
        q, r = q[keep], nxt[keep]
