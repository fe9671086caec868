"""SAH kd-tree over triangles, built breadth-first with vectorised numpy.

Algorithm: Wald & Havran 2006, "On building fast kd-trees for ray tracing, and on doing
that in O(N log N)" (W&H), restructured so that one numpy pass handles every node of a
level at once instead of recursing node by node:

  1. find splits  Per axis, the clipped box [lo, hi] of every triangle reference gives a
                  start and an end event.  One combined uint64 key (node id in the high
                  bits, the float position mapped to a monotone uint32, the event type in
                  the low bit) sorts the events of all nodes of the level together (a
                  segmented sort, see _EventLayout); prefix counts of the event types at
                  the ends of each run of equal positions give N_L and N_R of every
                  candidate plane, and a segmented min (np.minimum.reduceat) the per-node
                  argmin of the SAH cost.  The three axes run in parallel threads.
  2. terminate    A node becomes a leaf when C_I * N is not beaten by the best split, at
                  max_depth, or when it holds <= min_leaf_size references.
  3. distribute   References go below / above the plane; the ones that straddle it are
                  clipped ("perfect splits"): the triangle polygon is clipped against the
                  child box (vectorised Sutherland-Hodgman) and the child gets the bounds
                  of what is left, or drops the reference when nothing is left.

Closed-box invariant.  Every triangle that touches a leaf's *closed* box is listed in that
leaf (a triangle lying exactly in a split plane, or ending on it, counts as touching both
children).  Doing this with W&H's exact event planes would duplicate every triangle that
ends on a plane, and since candidate planes sit on triangle vertices that is most of the
triangles next to any split.  Instead the candidate planes are the float32 neighbours of
the events: one ulp below each start (the reference is strictly above the plane) and one
ulp above each end (strictly below).  A planar reference at p offers both p- and p+, so the
SAH picks the side a triangle lying in the plane goes to, exactly W&H's p_side choice, and
cutting off the empty space beside a wall is an ordinary empty-side split (lambda bonus).
Flat cells cost nothing special: a candidate must lie strictly inside the node box, so an
axis of zero extent simply offers none, and a split can never reproduce its parent.
Candidates that would be denormal are moved to +-FLT_MIN or 0 (GPU code may flush
denormals to zero).

Robustness.  All node boxes are exact float32 values (root = float32 bounds, children
replace one face by a float32 split), so leaf_bounds is exactly the box the builder used.
Clipping runs in float64 against planes pushed out by a tiny per-triangle epsilon (~1e-11
relative, far above float64 round-off, far below float32 spacing), computed bounds are
pushed out by the same epsilon (but never past the triangle's own bounds, so boxes set by
a vertex stay exact) and rounded outward to float32; a reference is therefore only ever
dropped from a cell that it misses.
"""

from __future__ import annotations

import json
import math
import os
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import asdict, dataclass, field

import numpy as np

from ..errors import check_params, unknown

__all__ = ["KdParams", "KdTree", "build_kdtree", "build_tree", "sah_cost", "structure_problems", "KD_BUILDERS",
           "register_builder"]

LEAF = 3                      # low two bits of node_info for a leaf
NODE_ORDERS = ("bfs", "dfs")
MAX_STACK_DEPTH = 32          # local-stack keeps a 32-entry stack: the automatic depth stays within it
MAX_TREE_DEPTH = 48           # an explicit max_depth may go deeper, for the walks without a full stack
_FORMAT_VERSION = 3           # bump when the .npz layout or the builder's output changes: load()
                              # then refuses old files, and callers' caches rebuild them
_EPS_REL = 2.0 ** -36         # clip tolerance relative to the triangle's largest |coordinate|
_POLY_W = 9                   # polygon slots: 3 vertices + 1 per box plane
_MIN_CHUNK = 4096             # straddlers per thread below which clipping stays on one thread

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
    builder: str = BUILDER_AUTO      # "cpu" (numpy, here), "gpu" (Warp kernels, kdtree_gpu.py; also on Warp's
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


def sah_cost(tree: KdTree, params: KdParams | None = None) -> float:
    """The tree's SAH cost, (C_T sum_inner A + C_I sum_leaves N A) / A_root over half surface
    areas A: the expected cost of a ray through the root box (what stats["sah_cost"] holds),
    for comparing trees of one scene. Any node order (children need only follow parents)."""
    lo, hi, _ = node_boxes(tree)
    return _sah_from_areas(_half_area(lo, hi), tree.node_info, tree.leaf_begin, tree.leaf_tris, params)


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


# ----------------------------------------------------------------------------- float helpers

_LOW32 = np.uint64(0xFFFFFFFF)
_HIGH32 = ~_LOW32
# monotone keys (_f2u) of -FLT_MIN, -0.0 (never used: positions are canonical +0.0), +0.0, +FLT_MIN
_KEY_NEG_MIN, _KEY_NEG_ZERO, _KEY_ZERO, _KEY_POS_MIN = (np.uint64(x) for x in
                                                        (0x7F7FFFFF, 0x7FFFFFFF, 0x80000000, 0x80800000))


def _f2u(x: np.ndarray) -> np.ndarray:
    """float32 -> uint32 with the same order (flip all bits of negatives, the sign of positives)."""
    b = np.ascontiguousarray(x, dtype=np.float32).view(np.uint32)
    return b ^ np.where(b >> np.uint32(31), np.uint32(0xFFFFFFFF), np.uint32(0x80000000))


def _u2f(u: np.ndarray) -> np.ndarray:
    u = u.astype(np.uint32)
    b = np.where(u >> np.uint32(31), u ^ np.uint32(0x80000000), ~u)
    return b.view(np.float32)


def _next_down_key(key: np.ndarray) -> np.ndarray:
    """Key of the float32 just below (node | position) keys; a denormal result becomes -FLT_MIN
    or +0.0, so that no split plane is denormal (device code may flush those to zero)."""
    low = (key & _LOW32) - np.uint64(1)
    low = np.where((low > _KEY_NEG_MIN) & (low <= _KEY_NEG_ZERO), _KEY_NEG_MIN, low)
    low = np.where((low > _KEY_ZERO) & (low < _KEY_POS_MIN), _KEY_ZERO, low)
    return (key & _HIGH32) | low


def _next_up_key(key: np.ndarray) -> np.ndarray:
    """Key of the float32 just above, denormals rounded up to +0.0 or +FLT_MIN."""
    low = (key & _LOW32) + np.uint64(1)
    low = np.where((low > _KEY_NEG_MIN) & (low <= _KEY_NEG_ZERO), _KEY_ZERO, low)
    low = np.where((low > _KEY_ZERO) & (low < _KEY_POS_MIN), _KEY_POS_MIN, low)
    return (key & _HIGH32) | low


def _round_down_f32(x: np.ndarray) -> np.ndarray:
    f = x.astype(np.float32)
    return np.where(f > x, np.nextafter(f, np.float32(-np.inf)), f)


def _round_up_f32(x: np.ndarray) -> np.ndarray:
    f = x.astype(np.float32)
    return np.where(f < x, np.nextafter(f, np.float32(np.inf)), f)


def _half_area(lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Half the surface area of boxes (the factor 2 cancels in every SAH ratio)."""
    e = hi.astype(np.float64) - lo.astype(np.float64)
    return e[..., 0] * e[..., 1] + e[..., 1] * e[..., 2] + e[..., 2] * e[..., 0]


# ----------------------------------------------------------------------------- threads

_POOLS: dict[int, ThreadPoolExecutor] = {}


def _pmap(fn, arg_tuples, threads):
    """[fn(*a) for a in arg_tuples], on `threads` threads (numpy drops the GIL in its loops)."""
    if threads <= 1 or len(arg_tuples) <= 1:
        return [fn(*a) for a in arg_tuples]
    if threads not in _POOLS:
        _POOLS[threads] = ThreadPoolExecutor(threads, thread_name_prefix="kdtree")
    return list(_POOLS[threads].map(lambda a: fn(*a), arg_tuples))


# ----------------------------------------------------------------------------- phase 1: SAH sweep

def _segment_argmin(cost, node, seg_start, M):
    """Per node (segments of consecutive equal `node`): min cost and the index of its first occurrence."""
    seg_min = np.full(M, np.inf)
    seg_min[node[seg_start]] = np.minimum.reduceat(cost, seg_start)
    hit = np.flatnonzero(cost == seg_min[node])
    hn = node[hit]
    first = np.ones(hit.size, bool)
    first[1:] = hn[1:] != hn[:-1]
    return seg_min, hn[first], hit[first]


_ROW_WIDTHS = (8, 16, 32, 64, 128, 256, 512, 1024, 2048, 4096)   # segmented-sort rows (events per node)
_KEY_PAD = np.uint64(0xFFFFFFFFFFFFFFFF)


class _EventLayout:
    """Where the 2 N events (start + end per reference) of every node go for sorting.

    One global sort of all events costs ~60 ns per element here (memory bound), while numpy
    sorts short rows of a 2-D array with in-register sorting networks at ~3-5 ns per
    element.  Deep levels have many small nodes, so nodes are grouped by event count into
    padded rows of width 8 ... 4096, sorted row-wise, and unpadded; the few larger nodes
    go through one flat np.sort.  Nodes end up contiguous but ordered by (width class,
    node id): off[v] = number of references (= end events) laid out before node v.
    """

    def __init__(self, cnt, r_node):
        M = len(cnt)
        ev = 2 * cnt
        cls = np.searchsorted(_ROW_WIDTHS, ev).astype(np.int8)   # len(_ROW_WIDTHS): flat sort
        perm = np.argsort(cls[r_node], kind="stable")             # int8 key: radix sort, O(R)
        self.perm, self.node = perm, r_node[perm]
        nodes = np.flatnonzero(cnt)
        nodes = nodes[np.argsort(cls[nodes], kind="stable")]
        self.off = np.zeros(M, np.int64)
        self.off[nodes] = np.cumsum(cnt[nodes]) - cnt[nodes]
        col = np.arange(r_node.size) - self.off[self.node]       # reference's slot in its node
        node_cls = cls[nodes]
        ref_bounds = np.searchsorted(cls[self.node], np.arange(len(_ROW_WIDTHS) + 2))
        node_bounds = np.searchsorted(node_cls, np.arange(len(_ROW_WIDTHS) + 2))
        self.groups = []                                          # (ref slice, width, slots, valid)
        for c in range(len(_ROW_WIDTHS) + 1):
            q0, q1 = ref_bounds[c], ref_bounds[c + 1]
            if q0 == q1:
                continue
            if c == len(_ROW_WIDTHS):
                self.groups.append((q0, q1, 0, None, None))
                continue
            W = _ROW_WIDTHS[c]
            gn = nodes[node_bounds[c]:node_bounds[c + 1]]
            row = np.zeros(M, np.int64)
            row[gn] = np.arange(gn.size)
            v = self.node[q0:q1]
            slot_lo = row[v] * W + col[q0:q1]
            self.groups.append((q0, q1, W, (slot_lo, slot_lo + cnt[v]),
                                np.arange(W) < ev[gn][:, None]))

    def sorted_keys(self, key_lo, key_hi):
        """Events sorted by key within each node (keys given in layout order)."""
        out = np.empty(2 * key_lo.size, np.uint64)
        for q0, q1, W, slots, valid in self.groups:
            if W == 0:
                out[2 * q0:2 * q1] = np.sort(np.concatenate([key_lo[q0:q1], key_hi[q0:q1]]))
                continue
            buf = np.full(valid.size, _KEY_PAD)
            buf[slots[0]] = key_lo[q0:q1]
            buf[slots[1]] = key_hi[q0:q1]
            buf = buf.reshape(valid.shape)
            buf.sort(axis=1)
            out[2 * q0:2 * q1] = buf[valid]
        return out


def _find_splits(C_T, C_I, lam, node_lo, node_hi, area, counts, can, r_node, r_lo, r_hi, threads, min_cell=0.0):
    """Best SAH plane of every node in `can`: returns (cost, axis, t_split) per node.

    Costs are not normalised by the node area: C(t) = lambda * (C_T A + C_I (A_L N_L + A_R N_R)),
    to be compared with the leaf cost C_I N A.  The three axes are independent sweeps
    (run in parallel threads: numpy releases the GIL in its loops); ties go to the lower axis.
    """
    M = len(counts)
    best_cost = np.full(M, np.inf)
    best_axis = np.zeros(M, np.int32)
    best_t = np.zeros(M, np.float32)
    sel = can[r_node]
    if not sel.all():
        r_node, r_lo, r_hi = r_node[sel], r_lo[sel], r_hi[sel]
    if r_node.size == 0:
        return best_cost, best_axis, best_t
    cnt = np.where(can, counts, 0)
    layout = _EventLayout(cnt, r_node)
    r_lo, r_hi = r_lo[layout.perm], r_hi[layout.perm]
    ctx = (C_T, C_I, lam, node_lo, node_hi, node_hi.astype(np.float64) - node_lo, area, cnt, layout,
           layout.node.astype(np.uint64) << np.uint64(33), min_cell)
    results = _pmap(_sweep_axis, [(k, r_lo[:, k], r_hi[:, k], ctx) for k in range(3)], threads)
    for k, (cost, t) in enumerate(results):
        better = cost < best_cost
        best_cost[better], best_axis[better], best_t[better] = cost[better], k, t[better]
    return best_cost, best_axis, best_t


def _sweep_axis(k, lo, hi, ctx):
    """SAH sweep along axis k for all nodes at once: (best cost, its t_split) per node.

    The start (lo) and end (hi) events of all nodes are sorted by one key (node | monotone
    position | type).  Each distinct (node, position) p offers two planes, p- = next_down(p)
    (references starting at p lie strictly above it) and p+ = next_up(p) (references ending
    at p lie strictly below); with closed boxes N_L(t) = #{lo <= t} and N_R(t) = #{hi >= t},
    prefix counts of the event types at the ends of each run of equal keys.
    """
    C_T, C_I, lam, node_lo, node_hi, ext, area, cnt, layout, base, min_cell = ctx
    M = len(cnt)
    one = np.uint64(1)
    keys = layout.sorted_keys(base | (_f2u(lo).astype(np.uint64) << one),
                              base | (_f2u(hi).astype(np.uint64) << one) | one)
    pos = keys >> one                            # node << 32 | position
    n_hi = np.cumsum(keys & one)                 # end events up to and including each slot
    run = np.ones(keys.size, bool)
    run[1:] = pos[1:] != pos[:-1]
    s = np.flatnonzero(run)                      # first slot of each run
    e = np.empty_like(s)                         # last slot of each run
    e[:-1], e[-1] = s[1:] - 1, keys.size - 1
    p = pos[s]
    node = (p >> np.uint64(32)).astype(np.int64)
    off, n = layout.off[node], cnt[node]         # events before the node: off starts + off ends
    H_before = (n_hi[s] - (keys[s] & one)).astype(np.int64) - off   # #{hi < p}
    L_before = s - H_before - 2 * off                                # #{lo < p}
    H_thru = n_hi[e].astype(np.int64) - off                         # #{hi <= p}
    L_thru = e + 1 - H_thru - 2 * off                               # #{lo <= p}

    p_dn, p_up = _next_down_key(p), _next_up_key(p)
    # a neighbouring run exactly one float away touches the plane: count it (closed boxes)
    NR_dn = n - H_before
    adj = np.flatnonzero(p[:-1] == p_dn[1:]) + 1
    NR_dn[adj] = n[adj] - H_before[adj - 1]
    NL_up = L_thru.copy()
    adj = np.flatnonzero(p[1:] == p_up[:-1])
    NL_up[adj] = L_thru[adj + 1]
    NR_up = n - H_thru

    seg_start = np.flatnonzero(np.r_[True, node[1:] != node[:-1]])
    lo_k, hi_k = node_lo[node, k], node_hi[node, k]
    a, b = (k + 1) % 3, (k + 2) % 3
    face = ext[node, a] * ext[node, b]
    perim = ext[node, a] + ext[node, b]
    area_n = area[node]
    best_cost = np.full(M, np.inf)
    best_t = np.zeros(M, np.float32)
    for key, N_L, N_R in ((p_dn, L_before, NR_dn), (p_up, NL_up, NR_up)):
        t = _u2f(key & _LOW32)
        t64 = t.astype(np.float64)
        cost = C_T * area_n + C_I * ((face + perim * (t64 - lo_k)) * N_L +
                                     (face + perim * (hi_k - t64)) * N_R)
        cost = np.where((N_L == 0) | (N_R == 0), lam * cost, cost)
        # Strictly inside, and no child thinner than min_cell: a cell whose extent along a ray
        # rounds to zero in t would be skipped by restart traversals (kd-restart, short stack).
        cost[(t64 - lo_k <= min_cell) | (hi_k - t64 <= min_cell)] = np.inf
        seg_min, hn, hit = _segment_argmin(cost, node, seg_start, M)
        better = seg_min[hn] < best_cost[hn]
        upd = hn[better]
        best_cost[upd] = seg_min[upd]
        best_t[upd] = t[hit[better]]
    return best_cost, best_t


# ----------------------------------------------------------------------------- phase 3: clipping

def _clip_plane(P, n, axis, c, keep_below):
    """Sutherland-Hodgman of convex polygons against one axis-aligned plane, all at once.

    P (S, W, 3) float64 vertices, n (S,) counts, c (S,) plane; keeps x[axis] <= c
    (keep_below) or >= c.  Rows whose result would exceed W vertices (only possible
    through round-off) come back unclipped, flagged.
    """
    S, W, _ = P.shape
    valid = np.arange(W) < n[:, None]
    d = P[:, :, axis] - c[:, None] if keep_below else c[:, None] - P[:, :, axis]   # > 0: outside
    inside = valid & (d <= 0.0)
    rows = np.arange(S)
    inside_next = np.roll(inside, -1, axis=1)                     # vertex i + 1, wrapping at n
    inside_next[rows, n - 1] = inside[:, 0]
    cross = valid & (inside != inside_next)
    cnt = inside.astype(np.int8) + cross
    off = np.cumsum(cnt, axis=1, dtype=np.int8) - cnt             # output slot of each edge's vertices
    n_new = off[:, -1].astype(np.int32) + cnt[:, -1]
    overflow = n_new > W
    if overflow.any():
        inside &= ~overflow[:, None]
        cross &= ~overflow[:, None]
    Pq = np.zeros_like(P)
    r, i = np.nonzero(inside)
    Pq[r, off[r, i]] = P[r, i]
    r, i = np.nonzero(cross)
    j = np.where(i + 1 < n[r], i + 1, 0)
    va, vb, di = P[r, i], P[r, j], d[r, i]
    X = va + (di / (di - d[r, j]))[:, None] * (vb - va)           # d changes sign: no 0/0
    X[:, axis] = c[r]
    Pq[r, off[r, i] + inside[r, i]] = X
    if overflow.any():
        Pq[overflow] = P[overflow]
        n_new = np.where(overflow, n, n_new)
    return Pq, n_new, overflow


def _clip_rows(P, n, bad, rows, axis, c, keep_below):
    """_clip_plane on a subset of rows, in place (most polygons do not cross most planes),
    on only as many slots as the largest of those polygons can grow to."""
    if rows.size:
        w = min(P.shape[1], int(n[rows].max()) + 1)
        P[rows, :w], n[rows], of = _clip_plane(P[rows, :w], n[rows], axis, c, keep_below)
        bad[rows] |= of


def _halfspace_bounds(V, row, nxt, seg, k, c, keep_below):
    """float64 bounds of (polygon ∩ {x_k <= c}) (keep_below) or {x_k >= c}, per polygon,
    without building the clipped polygon: its vertices are the inside vertices plus the
    points where edges cross the plane.  Polygons are flat: vertex j (V) belongs to
    polygon row[j], edge j runs to vertex nxt[j], polygon i owns vertices seg[i]:seg[i+1].
    Empty results get +-inf bounds."""
    x = V[np.arange(len(row)), k[row]]
    d = x - c[row] if keep_below else c[row] - x                  # > 0: outside
    inside = d <= 0.0
    cross = inside != inside[nxt]
    with np.errstate(invalid="ignore", divide="ignore"):
        f = np.where(cross, d / (d - d[nxt]), 0.0)
    X = V + f[:, None] * (V[nxt] - V)
    X = np.where(np.arange(3) == k[row][:, None], c[row][:, None], X)   # on the plane exactly
    iv, cr = inside[:, None], cross[:, None]
    lo = np.minimum(np.where(iv, V, np.inf), np.where(cr, X, np.inf))
    hi = np.maximum(np.where(iv, V, -np.inf), np.where(cr, X, -np.inf))
    return (np.minimum.reduceat(lo, seg[:-1]), np.maximum.reduceat(hi, seg[:-1]),
            np.logical_or.reduceat(inside, seg[:-1]))


def _split_straddlers(T, eps, lo, hi, k, t, perfect):
    """Child boxes of references whose box [lo, hi] (inside the node) reaches the plane t.

    Returns (keep_below, lo_below, hi_below, keep_above, lo_above, hi_above), float32 boxes
    that contain the triangle's part in that child and lie inside the child.  Computed
    coordinates are widened by eps but never beyond the triangle's own bounds, so the
    box stays exact where it is set by a triangle vertex (the common case).
    """
    S = len(t)
    ar = np.arange(S)
    t64 = t.astype(np.float64)
    lo_b, hi_b = lo.copy(), hi.copy()            # conservative child boxes: ref box cut at t
    hi_b[ar, k] = t
    lo_a, hi_a = lo.copy(), hi.copy()
    lo_a[ar, k] = t
    if not perfect or S == 0:
        ones = np.ones(S, bool)
        return ones, lo_b, hi_b, ones, lo_a, hi_a

    # triangle -> polygon inside the (slightly widened) reference box, by Sutherland-Hodgman
    P = np.zeros((S, _POLY_W, 3))
    P[:, :3] = T
    n = np.full(S, 3, np.int32)
    bad = np.zeros(S, bool)
    blo = lo.astype(np.float64) - eps[:, None]
    bhi = hi.astype(np.float64) + eps[:, None]
    tmin, tmax = T.min(axis=1), T.max(axis=1)
    for a in range(3):                            # a plane the triangle's vertices all satisfy is a no-op
        rows = np.flatnonzero(tmin[:, a] < blo[:, a])
        _clip_rows(P, n, bad, rows, a, blo[rows, a], keep_below=False)
        rows = np.flatnonzero(tmax[:, a] > bhi[:, a])
        _clip_rows(P, n, bad, rows, a, bhi[rows, a], keep_below=True)

    # ... and its part on each side of the (widened) split plane, on a flat vertex list
    bad |= n == 0                                 # cannot happen for a true reference: be conservative
    n = np.maximum(n, 1)
    row, slot = np.nonzero(np.arange(_POLY_W) < n[:, None])
    seg = np.zeros(S + 1, np.int64)
    np.cumsum(n, out=seg[1:])
    nxt = np.arange(row.size) + 1
    nxt[seg[1:] - 1] = seg[:-1]
    V = P[row, slot]
    sides = ((t64 + eps, True, lo_b, hi_b), (t64 - eps, False, lo_a, hi_a))
    parts = [_halfspace_bounds(V, row, nxt, seg, k, c, below) for c, below, _, _ in sides]
    bad |= ~parts[0][2] & ~parts[1][2]            # as above
    out = []
    e = eps[:, None]
    for (plo, phi, nonempty), (_, _, clo, chi) in zip(parts, sides):
        with np.errstate(invalid="ignore"):       # empty rows have inf bounds; masked below
            blo32 = np.clip(_round_down_f32(np.maximum(plo - e, tmin)), clo, chi)
            bhi32 = np.clip(_round_up_f32(np.minimum(phi + e, tmax)), clo, chi)
        blo32[bad], bhi32[bad] = clo[bad], chi[bad]
        out += [nonempty | bad, blo32 + np.float32(0), bhi32 + np.float32(0)]   # + 0: -0.0 -> +0.0
    return tuple(out)


def _distribute(perfect, T64, tri_eps, node_lo, node_hi, split, axis, t, r_node, r_tri, r_lo, r_hi, threads):
    """Child boxes and child references of the split nodes (child 2i below, 2i + 1 above),
    references again sorted by node."""
    sidx = np.flatnonzero(split)
    S = sidx.size
    rank = np.cumsum(split) - 1
    k_s, t_s = axis[sidx], t[sidx]
    j = np.arange(S)
    c_lo = np.repeat(node_lo[sidx], 2, axis=0)
    c_hi = np.repeat(node_hi[sidx], 2, axis=0)
    c_hi[2 * j, k_s] = t_s
    c_lo[2 * j + 1, k_s] = t_s

    sel = split[r_node]
    if sel.all():
        nd, tr, lo, hi = r_node, r_tri, r_lo, r_hi
    else:
        nd, tr, lo, hi = r_node[sel], r_tri[sel], r_lo[sel], r_hi[sel]
    k, tt = axis[nd], t[nd]
    i = np.arange(nd.size)
    below = hi[i, k] < tt                        # closed boxes: touching the plane is straddling
    above = lo[i, k] > tt
    s = np.flatnonzero(~(below | above))

    def clip_chunk(c):
        return _split_straddlers(T64[tr[c]], tri_eps[tr[c]], lo[c], hi[c], k[c], tt[c], perfect)

    chunks = np.array_split(s, threads if perfect and s.size >= _MIN_CHUNK * threads else 1)
    parts = _pmap(clip_chunk, [(c,) for c in chunks], threads)
    kb, lo_b, hi_b, ka, lo_a, hi_a = (np.concatenate(x) for x in zip(*parts))

    # child 2p gets p's references wholly below, then its straddlers' parts below; 2p + 1 the
    # same above.  Each of the four runs is in node order, so ranks come from counts alone.
    runs = ((np.flatnonzero(below), 0, tr, lo, hi), (s[kb], 0, tr, lo_b, hi_b, kb),
            (np.flatnonzero(above), 1, tr, lo, hi), (s[ka], 1, tr, lo_a, hi_a, ka))
    parent = [rank[nd[r[0]]] for r in runs]
    per = [np.bincount(q, minlength=S) for q in parent]
    sizes = np.stack([per[0] + per[1], per[2] + per[3]], axis=1).ravel()   # per child
    child_start = np.cumsum(sizes) - sizes
    R = int(sizes.sum())
    out_node = np.empty(R, np.int32)
    out_tri = np.empty(R, np.int32)
    out_lo = np.empty((R, 3), np.float32)
    out_hi = np.empty((R, 3), np.float32)
    for m, (run, q) in enumerate(zip(runs, parent)):
        idx, side, src_tri, src_lo, src_hi = run[:5]
        child = 2 * q + side
        first = np.cumsum(per[m]) - per[m]                   # run index of each parent's first
        dest = child_start[child] + (np.arange(idx.size) - first[q])
        if m % 2:
            dest += per[m - 1][q]                            # after the wholly-one-side refs
        out_node[dest] = child
        out_tri[dest] = src_tri[idx]
        if len(run) == 6:                                    # straddler parts: clipped boxes
            mask = run[5]
            out_lo[dest], out_hi[dest] = src_lo[mask], src_hi[mask]
        else:
            out_lo[dest], out_hi[dest] = src_lo[idx], src_hi[idx]
    return c_lo, c_hi, out_node, out_tri, out_lo, out_hi


# ----------------------------------------------------------------------------- driver

def _check_input(v0, v1, v2) -> np.ndarray:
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


@register_builder("cpu")
def build_kdtree(v0, v1, v2, params: KdParams | None = None, progress: bool = False, device=None) -> KdTree:
    """v0, v1, v2: float32 (N,3) triangle vertices, world space (degenerate triangles were already dropped).
    Runs on the host whatever `device` says (it is there for the registry's common signature)."""
    t_start = time.perf_counter()
    p = KdParams() if params is None else params
    if not isinstance(p, KdParams):
        raise TypeError(f"params must be KdParams or None (use KdParams.from_params for dicts), got {type(p)}")
    T = _check_input(v0, v1, v2)
    N = T.shape[0]
    T64 = T.astype(np.float64)
    tri_eps = _EPS_REL * np.abs(T64).max(axis=(1, 2)) if N else np.zeros(0)
    max_depth = p.resolved_max_depth(N)
    C_T, C_I, lam = p.traversal_cost, p.intersection_cost, 1.0 - p.empty_bonus
    threads = p.resolved_threads()

    # level state: node boxes, and references sorted by node with their clipped boxes
    r_lo, r_hi = T.min(axis=1), T.max(axis=1)
    root = np.stack([r_lo.min(axis=0), r_hi.max(axis=0)]) if N else np.zeros((2, 3), np.float32)
    node_lo, node_hi = root[:1].copy(), root[1:].copy()
    # Thinnest child a split may make: ~1e-5 of the scene's diagonal, far above the float32
    # spacing of ray distances across the scene (t ~ 6e-8 * t relative).
    min_cell = p.min_cell * float(np.linalg.norm(root[1].astype(np.float64) - root[0]))
    r_node = np.zeros(N, np.int32)
    r_tri = np.arange(N, dtype=np.int32)

    splits, infos, leaf_boxes, leaf_counts, leaf_refs, areas = [], [], [], [], [], []
    num_nodes = num_leaves = 0
    bar = None
    if progress:
        from tqdm import tqdm
        bar = tqdm(total=max_depth + 1, desc="kd-tree", unit="level")

    for depth in range(max_depth + 1):
        M = node_lo.shape[0]
        counts = np.bincount(r_node, minlength=M)
        area = _half_area(node_lo, node_hi)
        # phase 1 + 2: best plane per node, leaf if it does not beat C_I * N
        can = (counts > max(p.min_leaf_size, 0)) & (depth < max_depth)
        if can.any():
            cost, axis, t = _find_splits(C_T, C_I, lam, node_lo, node_hi, area, counts, can,
                                         r_node, r_lo, r_hi, threads, min_cell)
        else:
            cost, axis, t = np.full(M, np.inf), np.zeros(M, np.int32), np.zeros(M, np.float32)
        split = can & (cost < C_I * counts * area)

        # emit this level's nodes (breadth-first: its children follow right after it)
        sidx, lidx = np.flatnonzero(split), np.flatnonzero(~split)
        info = np.empty(M, np.int32)
        info[sidx] = ((num_nodes + M + 2 * np.arange(sidx.size)) << 2) | axis[sidx]
        info[lidx] = ((num_leaves + np.arange(lidx.size)) << 2) | LEAF
        splits.append(np.where(split, t, np.float32(0)))
        infos.append(info)
        areas.append(area)
        leaf_boxes.append(np.stack([node_lo[lidx], node_hi[lidx]], axis=1))
        leaf_counts.append(counts[lidx])
        leaf_refs.append(r_tri[~split[r_node]])  # refs are node-sorted, leaves numbered in node order
        num_nodes += M
        num_leaves += lidx.size
        if bar is not None:
            bar.update(1)
            bar.set_postfix(nodes=num_nodes, active=sidx.size, refs=r_node.size)
        if sidx.size == 0:
            break

        # phase 3: distribute (and clip) the references of the split nodes
        node_lo, node_hi, r_node, r_tri, r_lo, r_hi = _distribute(
            p.perfect_splits, T64, tri_eps, node_lo, node_hi, split, axis, t, r_node, r_tri, r_lo, r_hi,
            threads)
    if bar is not None:
        bar.close()

    counts_all = np.concatenate(leaf_counts)
    leaf_begin = np.zeros(num_leaves + 1, np.int32)
    np.cumsum(counts_all, out=leaf_begin[1:])
    tree = KdTree(node_split=np.concatenate(splits).astype(np.float32),
                  node_info=np.concatenate(infos).astype(np.int32),
                  leaf_begin=leaf_begin,
                  leaf_tris=np.concatenate(leaf_refs).astype(np.int32),
                  leaf_bounds=np.concatenate(leaf_boxes).astype(np.float32).reshape(-1, 2, 3),
                  bounds=root.astype(np.float32))
    tree.stats = tree_stats(tree, np.concatenate(areas), counts_all, depth, max_depth, N, p, "cpu", t_start)
    return depth_first_order(tree) if p.node_order == "dfs" else tree
