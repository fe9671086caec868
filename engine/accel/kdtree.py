"""The kd-tree: its format (KdTree), its build parameters (KdParams), the registry of its
builders (KD_BUILDERS), and what works on any finished tree: node boxes, the SAH cost, the
structure checks, depth-first node order.

The builders register themselves by name: "cpu", vectorised numpy (kdtree_cpu.py, whose
docstring sets out the algorithm and the rules every builder follows: the closed-box invariant,
candidate planes one float32 beside the events, exact float32 node boxes), and "gpu", the same
algorithm as Warp kernels (kdtree_gpu.py). engine/accel/__init__.py imports both.
"""

from __future__ import annotations

import json
import math
import os
import time
from dataclasses import asdict, dataclass, field

import numpy as np

from ..errors import check_params, unknown

__all__ = ["KdParams", "KdTree", "build_tree", "sah_cost", "structure_problems", "KD_BUILDERS", "register_builder"]

LEAF = 3                      # low two bits of node_info for a leaf
NODE_ORDERS = ("bfs", "dfs")
MAX_STACK_DEPTH = 32          # local-stack keeps a 32-entry stack: the automatic depth stays within it
MAX_TREE_DEPTH = 48           # an explicit max_depth may go deeper, for the walks without a full stack
_FORMAT_VERSION = 3           # bump when the .npz layout or the builder's output changes: load()
                              # then refuses old files, and callers' caches rebuild them

# kd-tree builders by name (KdParams.builder, --kd-builder, kd_params = {builder = ...}): each
# module registers its own; all build this module's tree format with the same rules.
# fn(v0, v1, v2, params=None, device=None, progress=False) -> KdTree (in host memory).
KD_BUILDERS: dict = {}
BUILDER_AUTO = "auto"         # the gpu builder on a CUDA device, the cpu builder elsewhere


def register_builder(name: str):
    def add(fn):
        KD_BUILDERS[name] = fn
        return fn
    return add


# ----------------------------------------------------------------------------- parameters

@dataclass
class KdParams:
    """Every build parameter with its default.  Costs are relative; only C_I / C_T matters.

    C_T = 1, C_I = 1.5: W&H (Table 1) use K_T = 15, K_I = 20 (ratio 1.33), pbrt-v3's
    KdTreeAccel 1 : 80 (pbrt-v4 dropped the kd-tree).  On a GPU a node visit is one 8-byte
    load and a few flops while a watertight triangle test fetches 36 bytes of vertices and
    does ~40 flops, so a ratio a little above W&H's fits; 1 : 80 would make trees so deep
    that the 32-entry traversal stack and the max_depth cap would bind everywhere.
    """
    traversal_cost: float = 1.0      # C_T: cost of visiting one inner node
    intersection_cost: float = 1.5   # C_I: cost of one ray/triangle test
    empty_bonus: float = 0.2         # 1 - lambda: W&H scale the cost of a split with an empty side by lambda = 0.8
    max_depth: int = 0               # 0 -> round(8 + 1.3 log2 N) (pbrt) capped at 32 (local-stack's stack);
                                     # set, up to 48: deeper trees for ropes, short-stack and kd-restart
    min_cell: float = 2.0 ** -17     # thinnest cell a split may make, relative to the scene diagonal
    min_leaf_size: int = 1           # nodes with <= this many references become leaves without an SAH test;
                                     # 1 stops W&H's lambda from carving empty space around lone triangles
    perfect_splits: bool = True      # clip straddling triangles to the child box (False: only cut the box)
    node_order: str = "bfs"          # memory order of the nodes: breadth-first, or "dfs" (depth_first_order)
    builder: str = BUILDER_AUTO      # "cpu" (numpy, kdtree_cpu.py), "gpu" (Warp kernels, kdtree_gpu.py; also on Warp's
                                     # CPU device), or "auto": gpu when the tree is for a CUDA device, else cpu
    # worker threads for the axis sweeps and clipping, 0 = one per CPU.  The tree does not
    # depend on it, so it stays out of repr / == (callers key tree caches on repr(params)).
    threads: int = field(default=0, repr=False, compare=False)

    def __post_init__(self):
        for name in ("traversal_cost", "intersection_cost", "empty_bonus", "min_cell"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ValueError(f"KdParams.{name} must be a finite number, got {v!r}")
            setattr(self, name, float(v))
        for name in ("max_depth", "min_leaf_size", "threads"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)):
                raise ValueError(f"KdParams.{name} must be an int, got {v!r}")
            setattr(self, name, int(v))
        if not isinstance(self.perfect_splits, (bool, np.bool_)):
            raise ValueError(f"KdParams.perfect_splits must be a bool, got {self.perfect_splits!r}")
        self.perfect_splits = bool(self.perfect_splits)
        if self.traversal_cost <= 0 or self.intersection_cost <= 0:
            raise ValueError("KdParams: traversal_cost and intersection_cost must be > 0")
        if not 0.0 <= self.empty_bonus < 1.0:
            raise ValueError(f"KdParams.empty_bonus must be in [0, 1), got {self.empty_bonus}")
        if not 0 <= self.max_depth <= MAX_TREE_DEPTH:
            raise ValueError(f"KdParams.max_depth must be in [0, {MAX_TREE_DEPTH}] (0 = automatic), "
                             f"got {self.max_depth}")
        if not 0.0 <= self.min_cell < 0.5:
            raise ValueError(f"KdParams.min_cell must be in [0, 0.5), got {self.min_cell}")
        if self.node_order not in NODE_ORDERS:
            raise ValueError(f"KdParams.node_order must be one of {', '.join(NODE_ORDERS)}, got {self.node_order!r}")
        if not isinstance(self.builder, str) or self.builder not in (BUILDER_AUTO, *KD_BUILDERS):
            raise unknown("kd-tree builder", str(self.builder), (BUILDER_AUTO, *KD_BUILDERS))
        if self.min_leaf_size < 0:
            raise ValueError(f"KdParams.min_leaf_size must be >= 0, got {self.min_leaf_size}")
        if self.threads < 0:
            raise ValueError(f"KdParams.threads must be >= 0 (0 = one per CPU), got {self.threads}")

    @classmethod
    def from_params(cls, d: dict | None) -> "KdParams":
        """Build from a (config-file) dict; unknown keys are an error, not silently ignored."""
        return cls(**check_params(cls, d, "kd-tree"))

    def resolved_threads(self) -> int:
        if self.threads > 0:
            return self.threads
        try:
            return max(1, len(os.sched_getaffinity(0)))
        except AttributeError:                    # not on Linux
            return max(1, os.cpu_count() or 1)

    def resolved_builder(self, device=None) -> str:
        """The builder actually used for a tree meant for `device` ("auto": gpu on CUDA)."""
        if self.builder != BUILDER_AUTO:
            return self.builder
        return "gpu" if device is not None and str(device).startswith("cuda") else "cpu"

    def resolved_max_depth(self, num_tris: int) -> int:
        """The depth limit actually used for a scene of num_tris triangles."""
        if self.max_depth > 0:
            return self.max_depth
        return int(min(MAX_STACK_DEPTH, round(8 + 1.3 * math.log2(max(num_tris, 1)))))


# ----------------------------------------------------------------------------- the tree

@dataclass
class KdTree:
    """Flat kd-tree, breadth-first node order, 8 bytes per node.

    node_info: low 2 bits = split axis (0/1/2) or 3 for a leaf; info >> 2 = first child c
    (below the plane: c, above: c + 1) or the leaf id.  node_split: plane position, 0 for
    leaves.  Leaf l holds leaf_tris[leaf_begin[l]:leaf_begin[l + 1]], its closed box is
    leaf_bounds[l] (min, max) and it lists every triangle touching that box.
    """
    node_split: np.ndarray   # float32 [num_nodes]
    node_info: np.ndarray    # int32 [num_nodes]
    leaf_begin: np.ndarray   # int32 [num_leaves + 1]
    leaf_tris: np.ndarray    # int32 [refs]
    leaf_bounds: np.ndarray  # float32 [num_leaves, 2, 3]
    bounds: np.ndarray       # float32 [2, 3]  scene (root) box
    stats: dict = field(default_factory=dict)

    _ARRAYS = ("node_split", "node_info", "leaf_begin", "leaf_tris", "leaf_bounds", "bounds")

    def save(self, path) -> None:
        """Write an .npz (exactly at `path`; numpy would otherwise append '.npz')."""
        arrays = {name: getattr(self, name) for name in self._ARRAYS}
        with open(path, "wb") as fh:
            np.savez(fh, format_version=np.int32(_FORMAT_VERSION),
                     stats_json=np.array(json.dumps(self.stats)), **arrays)

    @classmethod
    def load(cls, path) -> "KdTree":
        with np.load(path, allow_pickle=False) as f:
            version = int(f["format_version"])
            if version != _FORMAT_VERSION:
                raise ValueError(f"{path}: kd-tree format {version}, expected {_FORMAT_VERSION}")
            arrays = {name: f[name] for name in cls._ARRAYS}
            stats = json.loads(str(f["stats_json"]))
        return cls(stats=stats, **arrays)


def node_boxes(tree: KdTree) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(lo, hi, depth) of every node, from the root box and the split planes, level by level
    (children follow their parent in breadth-first order). A leaf's box is its leaf_bounds."""
    info, split = tree.node_info, tree.node_split
    M = len(info)
    lo = np.zeros((M, 3), np.float32)
    hi = np.zeros((M, 3), np.float32)
    depth = np.full(M, -1)
    lo[0], hi[0], depth[0] = tree.bounds[0], tree.bounds[1], 0
    frontier = np.array([0])
    while frontier.size:
        i = frontier[(info[frontier] & 3) != 3]
        ci, k, s = info[i] >> 2, info[i] & 3, split[i]
        for child, face in ((ci, hi), (ci + 1, lo)):
            lo[child], hi[child], depth[child] = lo[i], hi[i], depth[i] + 1
            face[child, k] = s
        frontier = np.concatenate([ci, ci + 1])
    return lo, hi, depth


def half_area(lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Half the surface area of boxes (the factor 2 cancels in every SAH ratio)."""
    e = hi.astype(np.float64) - lo.astype(np.float64)
    return e[..., 0] * e[..., 1] + e[..., 1] * e[..., 2] + e[..., 2] * e[..., 0]


def sah_cost(tree: KdTree, params: KdParams | None = None) -> float:
    """The tree's SAH cost, (C_T sum_inner A + C_I sum_leaves N A) / A_root over half surface
    areas A: the expected cost of a ray through the root box (what stats["sah_cost"] holds),
    for comparing trees of one scene. Any node order (children need only follow parents)."""
    lo, hi, _ = node_boxes(tree)
    return _sah_from_areas(half_area(lo, hi), tree.node_info, tree.leaf_begin, tree.leaf_tris, params)


def _sah_from_areas(A, node_info, leaf_begin, leaf_tris, params: KdParams | None = None) -> float:
    """sah_cost from every node's half area (in node order): the builders have them per level."""
    p = KdParams() if params is None else params
    leaf = (node_info & 3) == LEAF
    n = np.diff(leaf_begin)[node_info[leaf] >> 2]
    if A[0] <= 0:                               # no triangles (a triangle has area: so has the root)
        return float(p.intersection_cost * np.unique(leaf_tris).size)
    return float((p.traversal_cost * A[~leaf].sum() + p.intersection_cost * (n * A[leaf]).sum()) / A[0])


def structure_problems(tree: KdTree, num_tris: int, params: KdParams | None = None) -> list[str]:
    """What is wrong with the tree's structure (empty: nothing), in O(nodes + references), for
    validating a build before timing it: every node but the root has one parent, children follow
    their parent, planes lie strictly inside their node's box, leaf ids are 0..L-1, leaf boxes are
    the boxes the planes make, the leaves tile the root box, leaf lists are in range without
    duplicates, and the depth is within the limit. The closed-box
    invariant (every triangle touching a leaf is listed) costs O(leaves x triangles): the tests
    check it (tests/test_kdtree.py), not this."""
    p = KdParams() if params is None else params
    info, M = tree.node_info, len(tree.node_info)
    leaf = (info & 3) == LEAF
    inner = np.flatnonzero(~leaf)
    c = (info[inner] >> 2).astype(np.int64)
    problems = []
    if M == 0 or not ((c > inner) & (c + 1 < M)).all():
        return ["children do not follow their parent or are out of range"]
    parents = np.bincount(np.concatenate([c, c + 1]), minlength=M)
    if parents[0] != 0 or (parents[1:] != 1).any():
        return ["a node other than the root has no parent or several"]
    lo, hi, depth = node_boxes(tree)
    k, s = info[inner] & 3, tree.node_split[inner]
    if not ((lo[inner, k] < s) & (s < hi[inner, k])).all():
        problems.append("a split plane is not strictly inside its node's box")
    L = int(leaf.sum())
    ids = info[leaf] >> 2
    if tree.leaf_begin.shape != (L + 1,) or tree.leaf_bounds.shape != (L, 2, 3) or \
            not np.array_equal(np.sort(ids), np.arange(L)):
        return problems + ["leaf ids are not 0..L-1 or the leaf arrays do not match them"]
    if not (np.array_equal(tree.leaf_bounds[ids, 0], lo[leaf]) and np.array_equal(tree.leaf_bounds[ids, 1], hi[leaf])):
        problems.append("leaf_bounds differ from the boxes the planes make")
    ext = tree.bounds[1].astype(np.float64) - tree.bounds[0]
    lext = tree.leaf_bounds[:, 1].astype(np.float64) - tree.leaf_bounds[:, 0]
    live = ext > 0
    if live.any() and not np.isclose(np.prod(lext[:, live], axis=1).sum(), np.prod(ext[live]), rtol=1e-9, atol=0):
        problems.append("the leaves do not tile the root box")
    lb, tris = tree.leaf_begin, tree.leaf_tris
    if lb[0] != 0 or (np.diff(lb) < 0).any() or lb[-1] != len(tris) or ((tris < 0) | (tris >= num_tris)).any():
        problems.append("leaf lists are out of order or out of range")
    else:
        pairs = np.repeat(np.arange(L, dtype=np.int64), np.diff(lb)) * max(num_tris, 1) + tris
        if np.unique(pairs).size != pairs.size:
            problems.append("a triangle is listed twice in one leaf")
    if depth.max() > p.resolved_max_depth(num_tris):
        problems.append(f"depth {depth.max()} beyond the limit {p.resolved_max_depth(num_tris)}")
    return problems


def tree_depth(tree: KdTree) -> int:
    """Depth of the deepest leaf (the root is 0): the build's stats, else from the nodes."""
    if "max_depth" in tree.stats:
        return int(tree.stats["max_depth"])
    return int(node_boxes(tree)[2].max())


def depth_first_order(tree: KdTree) -> KdTree:
    """The same tree with its nodes in depth-first order of sibling pairs.

    Breadth-first order puts each level in its own stretch of memory, so a ray's walk from
    the root touches a new cache line at every level. Here the pair of children of a node is
    followed at once by the subtree of the first child, then that of the second (children
    stay adjacent, c and c + 1, so the format and every traversal are unchanged): a 128-byte
    line of 8-byte nodes then holds the next two or three levels below a pair, the subtree
    clustering of GPU kd-tree layouts. Leaf ids, leaf lists and boxes do not change.
    """
    info = tree.node_info.astype(np.int64)
    M = len(info)
    inner = (info & 3) != LEAF
    child = info >> 2
    # Nodes level by level (children always follow their parent level).
    levels, frontier = [], np.array([0])
    while frontier.size:
        levels.append(frontier)
        f = frontier[inner[frontier]]
        frontier = np.concatenate([child[f], child[f] + 1]) if f.size else np.zeros(0, np.int64)
    size = np.ones(M, np.int64)                      # nodes in each subtree, bottom-up
    for lv in reversed(levels):
        f = lv[inner[lv]]
        size[f] = 1 + size[child[f]] + size[child[f] + 1]
    pos = np.zeros(M, np.int64)                      # new index of every node
    pair = np.zeros(M, np.int64)                     # new index of an inner node's first child
    pair[0] = 1
    for lv in levels:
        f = lv[inner[lv]]
        a, b = child[f], child[f] + 1
        pos[a], pos[b] = pair[f], pair[f] + 1
        pair[a] = pair[f] + 2                        # a's children follow the pair at once
        pair[b] = pair[f] + 2 + size[a] - 1          # b's after a's whole subtree
    new_info = np.empty(M, np.int32)
    new_split = np.empty(M, np.float32)
    new_info[pos] = np.where(inner, (pair << 2) | (info & 3), info).astype(np.int32)
    new_split[pos] = tree.node_split
    stats = dict(tree.stats, node_order="dfs")
    return KdTree(node_split=new_split, node_info=new_info, leaf_begin=tree.leaf_begin,
                  leaf_tris=tree.leaf_tris, leaf_bounds=tree.leaf_bounds, bounds=tree.bounds, stats=stats)


# ----------------------------------------------------------------------------- what every builder shares

def builder_params(params) -> "KdParams":
    """A builder's parameters: KdParams as given, defaults for None, anything else refused."""
    p = KdParams() if params is None else params
    if not isinstance(p, KdParams):
        raise TypeError(f"params must be KdParams or None (use KdParams.from_params for dicts), got {type(p)}")
    return p


def check_input(v0, v1, v2) -> np.ndarray:
    """(N, 3, 3) float32 triangles from v0, v1, v2, checked (shapes, finite, int32-indexable)."""
    V = [np.asarray(v) for v in (v0, v1, v2)]
    for name, v in zip(("v0", "v1", "v2"), V):
        if v.ndim != 2 or v.shape[1] != 3:
            raise ValueError(f"{name} must have shape (N, 3), got {v.shape}")
    if not V[0].shape == V[1].shape == V[2].shape:
        raise ValueError(f"v0, v1, v2 differ in shape: {[v.shape for v in V]}")
    T = np.stack(V, axis=1).astype(np.float32)
    if not np.isfinite(T).all():
        raise ValueError("triangle vertices must be finite")
    if T.shape[0] >= 2 ** 31:
        raise ValueError("too many triangles for int32 indices")
    return T + np.float32(0)                     # canonical +0.0


def build_tree(v0, v1, v2, params: KdParams | None = None, device=None, progress: bool = False) -> KdTree:
    """The tree of params.builder (resolved for `device`, see KdParams.resolved_builder)."""
    p = KdParams() if params is None else params
    return KD_BUILDERS[p.resolved_builder(device)](v0, v1, v2, p, device=device, progress=progress)


def params_stat(p: KdParams, builder: str) -> dict:
    """The build parameters a tree depends on (its cache key and stats): all but the thread count."""
    return {**{k: v for k, v in asdict(p).items() if k != "threads"}, "builder": builder}


def tree_stats(tree: KdTree, areas, counts, depth: int, max_depth: int, num_tris: int, p: KdParams,
               builder: str, t_start: float, **extra) -> dict:
    """KdTree.stats of a finished build (every builder reports the same keys)."""
    nonempty = counts > 0
    return {
        "build_time_s": time.perf_counter() - t_start,
        "num_nodes": int(len(tree.node_info)),
        "num_leaves": int(len(tree.leaf_begin) - 1),
        "empty_leaves": int((~nonempty).sum()),
        "max_depth": int(depth),
        "max_depth_limit": int(max_depth),
        "sah_cost": _sah_from_areas(areas, tree.node_info, tree.leaf_begin, tree.leaf_tris, p),
        "mean_tris_per_leaf": float(counts[nonempty].mean()) if nonempty.any() else 0.0,
        "refs": int(tree.leaf_begin[-1]),
        "triangles": int(num_tris),
        "builder": builder,
        **extra,
        "params": params_stat(p, builder),
    }
