"""SAH kd-tree built by Warp kernels, on CUDA or on Warp's CPU device (issue 13).

It builds the tree that engine/accel/kdtree_cpu.py builds with numpy, in the same format (8-byte
nodes, breadth-first, children adjacent), with the same rules (the closed-box invariant,
candidate planes one float32 beside the events, exact float32 node boxes, min_cell, the
depth cap, min_leaf_size, the KdParams costs) and the same float64 arithmetic; read that
module's docstring first. The structure is Zhou, Hou, Wang & Guo 2008, "Real-time KD-tree
construction on graphics hardware": breadth-first, every node of a level in each launch.
Unlike them it evaluates the exact SAH at every level (Wald & Havran's event sweep, as the
numpy builder does) instead of median / empty-space cuts for the large nodes near the root:
the levels are few and a radix sort of a whole level is cheap on a GPU.

Per level (M nodes, R references sorted by node):

  1. find splits  Per axis: two events per reference, key (node | monotone position | type)
                  in one uint64, all nodes at once by one radix sort (the node bits make it a
                  segmented sort). One exclusive scan of (end event, run start) gives, at every
                  run of equal keys, N_L and N_R of the planes one float below and one above it.
                  The per-node argmin is two passes of atomics: atomic_min of the cost's bits
                  (a non-negative float64 orders as its uint64), then atomic_min of the candidate
                  index among those that reach it: the lowest position, planes below a run before
                  planes above, lower axes first (the numpy builder's tie-breaking).
  2. terminate    A node splits when the best cost beats C_I N A (and it has more than
                  min_leaf_size references, above max_depth); an exclusive scan of (split, leaf)
                  flags numbers the children (c, c + 1 in the next level) and the leaves.
  3. distribute   Per reference: wholly below, wholly above, or straddling; straddlers are
                  clipped against the child boxes in registers (Sutherland-Hodgman in float64
                  with the numpy builder's epsilon and outward float32 rounding, so a reference
                  is only dropped from a cell it misses). A scan of (below, above, leaf) flags
                  places the children's references and the leaves' lists.

The host reads four counts per level (split nodes, leaves, leaf references, child references)
to size the next level's arrays; nothing else leaves the device before the tree is complete.
The kernels do the numpy builder's float64 operations in its order, with multiply-adds left
unfused, so the two trees are the same (tests/test_kdtree_gpu.py checks it on Warp's CPU device;
on CUDA it rests on IEEE float64 without fast math, as Warp compiles by default).
"""
from __future__ import annotations

import time

import numpy as np
import warp as wp

from ..errors import PhotonbenchError
from .kdtree import LEAF, KdParams, KdTree, check_input, builder_params, depth_first_order, params_stat, register_builder, tree_stats
from .kdtree_cpu import EPS_REL
from .kdtree_gpu_funcs import (Poly, child_box, clip_plane, f2u, half_area, next_down_low, next_up_low, side_bounds,
                               u2f, with_axis)

__all__ = ["build_kdtree_gpu"]

# fuse_fp off: no fused multiply-adds (nvcc's --fmad=false), so that CUDA rounds every float64
# operation as numpy does and the two builders make the same choices.
wp.set_module_options({"enable_backward": False, "fuse_fp": False})

# The kernels index references and events with int32 (wp.tid()): a level holds at most this
# many references (4 R event slots: keys and the radix sort's scratch half).
MAX_REFS = (1 << 29) - 1

vec3i = wp.types.vector(length=3, dtype=wp.int32)

_INF_BITS = wp.constant(wp.uint64(0x7FF0000000000000))        # +inf as float64 bits
_NO_ARG = wp.constant(2147483647)


# ----------------------------------------------------------------------------- set-up

@wp.kernel
def _init_refs(v0: wp.array(dtype=wp.vec3), v1: wp.array(dtype=wp.vec3), v2: wp.array(dtype=wp.vec3),
               r_node: wp.array(dtype=wp.int32), r_tri: wp.array(dtype=wp.int32),
               r_lo: wp.array(dtype=wp.vec3), r_hi: wp.array(dtype=wp.vec3), tri_eps: wp.array(dtype=wp.float64)):
    i = wp.tid()
    a, b, c = v0[i], v1[i], v2[i]
    r_node[i] = 0
    r_tri[i] = i
    r_lo[i] = wp.min(wp.min(a, b), c)
    r_hi[i] = wp.max(wp.max(a, b), c)
    m = wp.max(wp.max(wp.max(wp.abs(a)), wp.max(wp.abs(b))), wp.max(wp.abs(c)))
    tri_eps[i] = wp.float64(EPS_REL) * wp.float64(m)


# ----------------------------------------------------------------------------- phase 1: SAH sweep

@wp.kernel
def _node_prep(node_lo: wp.array(dtype=wp.vec3), node_hi: wp.array(dtype=wp.vec3),
               node_begin: wp.array(dtype=wp.int32), min_leaf: int, may_split: int,
               count: wp.array(dtype=wp.int32), area: wp.array(dtype=wp.float64), can: wp.array(dtype=wp.int32),
               best_bits: wp.array(dtype=wp.uint64), best_axis: wp.array(dtype=wp.int32),
               best_t: wp.array(dtype=wp.float32), axis_min: wp.array(dtype=wp.uint64),
               axis_arg: wp.array(dtype=wp.int32)):
    i = wp.tid()
    n = node_begin[i + 1] - node_begin[i]
    count[i] = n
    area[i] = half_area(node_lo[i], node_hi[i])
    can[i] = wp.where(may_split != 0 and n > min_leaf, 1, 0)
    best_bits[i] = _INF_BITS
    best_axis[i] = 0
    best_t[i] = wp.float32(0.0)
    axis_min[i] = _INF_BITS
    axis_arg[i] = _NO_ARG


@wp.kernel
def _events(k: int, r_node: wp.array(dtype=wp.int32), r_lo: wp.array(dtype=wp.vec3), r_hi: wp.array(dtype=wp.vec3),
            keys: wp.array(dtype=wp.uint64)):
    """Start and end event of every reference along axis k: node << 33 | position << 1 | type."""
    i = wp.tid()
    base = wp.uint64(r_node[i]) << wp.uint64(33)
    keys[2 * i] = base | (wp.uint64(f2u(r_lo[i][k])) << wp.uint64(1))
    keys[2 * i + 1] = base | (wp.uint64(f2u(r_hi[i][k])) << wp.uint64(1)) | wp.uint64(1)


@wp.kernel
def _event_flags(keys: wp.array(dtype=wp.uint64), n: int, flags: wp.array(dtype=wp.vec2i)):
    """(end event, first slot of a run of equal node | position) per sorted slot; slot n is (0, 0)."""
    s = wp.tid()
    if s == n:
        flags[s] = wp.vec2i(0, 0)
        return
    key = keys[s]
    start = 1
    if s > 0:
        if (keys[s - 1] >> wp.uint64(1)) == (key >> wp.uint64(1)):
            start = 0
    flags[s] = wp.vec2i(wp.int32(key & wp.uint64(1)), start)


@wp.kernel
def _run_starts(keys: wp.array(dtype=wp.uint64), ex: wp.array(dtype=wp.vec2i), n: int,
                run_first: wp.array(dtype=wp.int32)):
    s = wp.tid()
    if ex[s + 1][1] != ex[s][1]:         # slot s starts a run
        run_first[ex[s][1]] = s


@wp.func
def _run_end(run_first: wp.array(dtype=wp.int32), u: int, num_runs: int, n: int) -> int:
    if u + 1 < num_runs:
        return run_first[u + 1] - 1
    return n - 1


@wp.kernel
def _sweep(k: int, keys: wp.array(dtype=wp.uint64), ex: wp.array(dtype=wp.vec2i),
           run_first: wp.array(dtype=wp.int32), n: int,
           node_lo: wp.array(dtype=wp.vec3), node_hi: wp.array(dtype=wp.vec3),
           node_begin: wp.array(dtype=wp.int32), count: wp.array(dtype=wp.int32),
           area: wp.array(dtype=wp.float64), can: wp.array(dtype=wp.int32),
           c_t: wp.float64, c_i: wp.float64, lam: wp.float64, min_cell: wp.float64,
           cost_dn: wp.array(dtype=wp.uint64), cost_up: wp.array(dtype=wp.uint64),
           t_dn: wp.array(dtype=wp.float32), t_up: wp.array(dtype=wp.float32),
           axis_min: wp.array(dtype=wp.uint64)):
    """Both candidate planes of run u (kdtree_cpu._sweep_axis): cost bits and position."""
    u = wp.tid()
    num_runs = ex[n][1]
    if u >= num_runs:
        return
    s = run_first[u]
    e = _run_end(run_first, u, num_runs, n)
    p = keys[s] >> wp.uint64(1)                     # node << 32 | position
    node = wp.int32(p >> wp.uint64(32))
    cost_dn[u] = _INF_BITS
    cost_up[u] = _INF_BITS
    t_dn[u] = wp.float32(0.0)
    t_up[u] = wp.float32(0.0)
    if can[node] == 0:
        return
    off = node_begin[node]
    cnt = count[node]
    H_before = ex[s][0] - off                       # #{hi < p}
    L_before = s - H_before - 2 * off               # #{lo < p}
    H_thru = ex[e + 1][0] - off                     # #{hi <= p}
    L_thru = e + 1 - H_thru - 2 * off               # #{lo <= p}
    high = (p >> wp.uint64(32)) << wp.uint64(32)
    low = wp.uint32(p & wp.uint64(0xFFFFFFFF))
    low_dn = next_down_low(low)
    low_up = next_up_low(low)
    # a neighbouring run exactly one float away touches the plane: count it (closed boxes)
    NR_dn = cnt - H_before
    if u > 0:
        sp = run_first[u - 1]
        if (keys[sp] >> wp.uint64(1)) == (high | wp.uint64(low_dn)):
            NR_dn = cnt - (ex[sp][0] - off)
    NL_up = L_thru
    if u + 1 < num_runs:
        sn = run_first[u + 1]
        if (keys[sn] >> wp.uint64(1)) == (high | wp.uint64(low_up)):
            en = _run_end(run_first, u + 1, num_runs, n)
            NL_up = en + 1 - (ex[en + 1][0] - off) - 2 * off
    NR_up = cnt - H_thru

    lo = node_lo[node]
    hi = node_hi[node]
    lo_k = wp.float64(lo[k])
    hi_k = wp.float64(hi[k])
    a = (k + 1) % 3
    b = (k + 2) % 3
    ea = wp.float64(hi[a]) - wp.float64(lo[a])
    eb = wp.float64(hi[b]) - wp.float64(lo[b])
    face = ea * eb
    perim = ea + eb
    area_n = area[node]
    best = _INF_BITS
    for side in range(2):
        N_L = L_before
        N_R = NR_dn
        lw = low_dn
        if side == 1:
            N_L = NL_up
            N_R = NR_up
            lw = low_up
        t = u2f(lw)
        t64 = wp.float64(t)
        cost = c_t * area_n + c_i * ((face + perim * (t64 - lo_k)) * wp.float64(N_L) +
                                     (face + perim * (hi_k - t64)) * wp.float64(N_R))
        if N_L == 0 or N_R == 0:
            cost = lam * cost
        bits = wp.cast(cost, wp.uint64)
        # strictly inside, and no child thinner than min_cell (kdtree_cpu._sweep_axis says why)
        if t64 - lo_k <= min_cell or hi_k - t64 <= min_cell or not (cost >= wp.float64(0.0)):
            bits = _INF_BITS
        if side == 0:
            cost_dn[u] = bits
            t_dn[u] = t
        else:
            cost_up[u] = bits
            t_up[u] = t
        best = wp.min(best, bits)
    if best < axis_min[node]:                       # most candidates lose: skip their atomics
        wp.atomic_min(axis_min, node, best)


@wp.kernel
def _argmin(keys: wp.array(dtype=wp.uint64), ex: wp.array(dtype=wp.vec2i), run_first: wp.array(dtype=wp.int32),
            n: int, cost_dn: wp.array(dtype=wp.uint64), cost_up: wp.array(dtype=wp.uint64),
            axis_min: wp.array(dtype=wp.uint64), axis_arg: wp.array(dtype=wp.int32)):
    """The first candidate reaching its node's minimum: planes below runs (index u) before planes
    above (n + u), each by position, as kdtree_cpu._segment_argmin and _sweep_axis choose."""
    u = wp.tid()
    if u >= ex[n][1]:
        return
    node = wp.int32(keys[run_first[u]] >> wp.uint64(33))
    m = axis_min[node]
    if m == _INF_BITS:
        return
    if cost_dn[u] == m:
        wp.atomic_min(axis_arg, node, u)
    elif cost_up[u] == m:
        wp.atomic_min(axis_arg, node, n + u)


@wp.kernel
def _take(k: int, n: int, axis_min: wp.array(dtype=wp.uint64), axis_arg: wp.array(dtype=wp.int32),
          t_dn: wp.array(dtype=wp.float32), t_up: wp.array(dtype=wp.float32),
          best_bits: wp.array(dtype=wp.uint64), best_axis: wp.array(dtype=wp.int32),
          best_t: wp.array(dtype=wp.float32)):
    """Axis k's best plane replaces the node's best if strictly cheaper (ties: the lower axis)."""
    i = wp.tid()
    m = axis_min[i]
    if m < best_bits[i]:
        j = axis_arg[i]
        best_bits[i] = m
        best_axis[i] = k
        if j < n:
            best_t[i] = t_dn[j]
        else:
            best_t[i] = t_up[j - n]
    axis_min[i] = _INF_BITS
    axis_arg[i] = _NO_ARG


# ----------------------------------------------------------------------------- phase 2: terminate

@wp.kernel
def _decide(M: int, c_i: wp.float64, count: wp.array(dtype=wp.int32), area: wp.array(dtype=wp.float64),
            can: wp.array(dtype=wp.int32), best_bits: wp.array(dtype=wp.uint64), flags: wp.array(dtype=wp.vec2i)):
    """(split, leaf) per node; slot M is (0, 0) so that the exclusive scan ends with the totals."""
    i = wp.tid()
    if i == M:
        flags[i] = wp.vec2i(0, 0)
        return
    cost = wp.cast(best_bits[i], wp.float64)
    if can[i] != 0 and cost < c_i * wp.float64(count[i]) * area[i]:
        flags[i] = wp.vec2i(1, 0)
    else:
        flags[i] = wp.vec2i(0, 1)


@wp.kernel
def _emit(M: int, first_child: int, first_leaf: int, nflags: wp.array(dtype=wp.vec2i), nex: wp.array(dtype=wp.vec2i),
          best_axis: wp.array(dtype=wp.int32), best_t: wp.array(dtype=wp.float32),
          node_lo: wp.array(dtype=wp.vec3), node_hi: wp.array(dtype=wp.vec3), count: wp.array(dtype=wp.int32),
          info: wp.array(dtype=wp.int32), split: wp.array(dtype=wp.float32),
          leaf_lo: wp.array(dtype=wp.vec3), leaf_hi: wp.array(dtype=wp.vec3), leaf_count: wp.array(dtype=wp.int32),
          child_lo: wp.array(dtype=wp.vec3), child_hi: wp.array(dtype=wp.vec3)):
    """This level's nodes (children of split j: first_child + 2j, + 1), its leaves, the children's boxes."""
    i = wp.tid()
    lo = node_lo[i]
    hi = node_hi[i]
    if nflags[i][0] != 0:
        j = nex[i][0]
        k = best_axis[i]
        t = best_t[i]
        info[i] = ((first_child + 2 * j) << 2) | k
        split[i] = t
        child_lo[2 * j] = lo
        child_hi[2 * j] = with_axis(hi, k, t)
        child_lo[2 * j + 1] = with_axis(lo, k, t)
        child_hi[2 * j + 1] = hi
    else:
        j = nex[i][1]
        info[i] = ((first_leaf + j) << 2) | LEAF
        split[i] = wp.float32(0.0)
        leaf_lo[j] = lo
        leaf_hi[j] = hi
        leaf_count[j] = count[i]


# ----------------------------------------------------------------------------- phase 3: clipping

@wp.kernel
def _classify(perfect: int, r_node: wp.array(dtype=wp.int32), r_tri: wp.array(dtype=wp.int32),
              r_lo: wp.array(dtype=wp.vec3), r_hi: wp.array(dtype=wp.vec3),
              v0: wp.array(dtype=wp.vec3), v1: wp.array(dtype=wp.vec3), v2: wp.array(dtype=wp.vec3),
              tri_eps: wp.array(dtype=wp.float64), nflags: wp.array(dtype=wp.vec2i),
              best_axis: wp.array(dtype=wp.int32), best_t: wp.array(dtype=wp.float32), R: int,
              rflags: wp.array(dtype=vec3i), b_lo: wp.array(dtype=wp.vec3), b_hi: wp.array(dtype=wp.vec3),
              a_lo: wp.array(dtype=wp.vec3), a_hi: wp.array(dtype=wp.vec3)):
    """Per reference: (goes below, goes above, stays in a leaf) and its boxes in the two
    children; slot R is (0, 0, 0) so that the exclusive scan ends with the totals."""
    i = wp.tid()
    if i == R:
        rflags[i] = vec3i(0, 0, 0)
        return
    node = r_node[i]
    if nflags[node][0] == 0:
        rflags[i] = vec3i(0, 0, 1)
        return
    k = best_axis[node]
    t = best_t[node]
    lo = r_lo[i]
    hi = r_hi[i]
    if hi[k] < t:                                   # closed boxes: touching the plane is straddling
        rflags[i] = vec3i(1, 0, 0)
        b_lo[i] = lo
        b_hi[i] = hi
        return
    if lo[k] > t:
        rflags[i] = vec3i(0, 1, 0)
        a_lo[i] = lo
        a_hi[i] = hi
        return
    # straddler: conservative child boxes (the reference's box cut at t), tightened by clipping
    clo_b = lo
    chi_b = with_axis(hi, k, t)
    clo_a = with_axis(lo, k, t)
    chi_a = hi
    keep_b = int(1)
    keep_a = int(1)
    if perfect != 0:
        tri = r_tri[i]
        eps = tri_eps[tri]
        P = Poly()
        P[0] = wp.vec3d(v0[tri])
        P[1] = wp.vec3d(v1[tri])
        P[2] = wp.vec3d(v2[tri])
        tmin = wp.min(wp.min(P[0], P[1]), P[2])
        tmax = wp.max(wp.max(P[0], P[1]), P[2])
        nv = int(3)
        bad = int(0)
        # the triangle clipped to its (slightly widened) reference box; a plane that all of its
        # vertices satisfy is a no-op
        for a in range(3):
            blo = wp.float64(lo[a]) - eps
            bhi = wp.float64(hi[a]) + eps
            if bad == 0 and tmin[a] < blo:
                P, nv, of = clip_plane(P, nv, a, blo, 0)
                bad = bad | of
            if bad == 0 and tmax[a] > bhi:
                P, nv, of = clip_plane(P, nv, a, bhi, 1)
                bad = bad | of
        if nv == 0:                                 # cannot happen for a true reference: be conservative
            bad = 1
        if bad == 0:
            t64 = wp.float64(t)
            plo_b, phi_b, ne_b = side_bounds(P, nv, k, t64 + eps, 1)
            plo_a, phi_a, ne_a = side_bounds(P, nv, k, t64 - eps, 0)
            if ne_b == 0 and ne_a == 0:             # as above
                bad = 1
            else:
                keep_b = ne_b
                keep_a = ne_a
                if ne_b != 0:
                    clo_b, chi_b = child_box(plo_b, phi_b, eps, tmin, tmax, clo_b, chi_b)
                if ne_a != 0:
                    clo_a, chi_a = child_box(plo_a, phi_a, eps, tmin, tmax, clo_a, chi_a)
    rflags[i] = vec3i(keep_b, keep_a, 0)
    b_lo[i] = clo_b
    b_hi[i] = chi_b
    a_lo[i] = clo_a
    a_hi[i] = chi_a


@wp.kernel
def _child_sizes(node_begin: wp.array(dtype=wp.int32), nflags: wp.array(dtype=wp.vec2i),
                 nex: wp.array(dtype=wp.vec2i), rex: wp.array(dtype=vec3i), sizes: wp.array(dtype=wp.int32)):
    i = wp.tid()
    if nflags[i][0] == 0:
        return
    j = nex[i][0]
    first = rex[node_begin[i]]
    last = rex[node_begin[i + 1]]
    sizes[2 * j] = last[0] - first[0]
    sizes[2 * j + 1] = last[1] - first[1]


@wp.kernel
def _scatter(r_node: wp.array(dtype=wp.int32), r_tri: wp.array(dtype=wp.int32),
             node_begin: wp.array(dtype=wp.int32), nex: wp.array(dtype=wp.vec2i),
             rflags: wp.array(dtype=vec3i), rex: wp.array(dtype=vec3i), child_begin: wp.array(dtype=wp.int32),
             b_lo: wp.array(dtype=wp.vec3), b_hi: wp.array(dtype=wp.vec3),
             a_lo: wp.array(dtype=wp.vec3), a_hi: wp.array(dtype=wp.vec3),
             out_node: wp.array(dtype=wp.int32), out_tri: wp.array(dtype=wp.int32),
             out_lo: wp.array(dtype=wp.vec3), out_hi: wp.array(dtype=wp.vec3), leaf_tris: wp.array(dtype=wp.int32)):
    """Child references (grouped by child, in reference order) and this level's leaf lists."""
    i = wp.tid()
    f = rflags[i]
    x = rex[i]
    tri = r_tri[i]
    if f[2] != 0:
        leaf_tris[x[2]] = tri
        return
    node = r_node[i]
    j = nex[node][0]
    first = rex[node_begin[node]]
    if f[0] != 0:
        d = child_begin[2 * j] + x[0] - first[0]
        out_node[d] = 2 * j
        out_tri[d] = tri
        out_lo[d] = b_lo[i]
        out_hi[d] = b_hi[i]
    if f[1] != 0:
        d = child_begin[2 * j + 1] + x[1] - first[1]
        out_node[d] = 2 * j + 1
        out_tri[d] = tri
        out_lo[d] = a_lo[i]
        out_hi[d] = a_hi[i]


@wp.kernel
def _level_counts(M: int, R: int, nex: wp.array(dtype=wp.vec2i), rex: wp.array(dtype=vec3i),
                  child_begin: wp.array(dtype=wp.int32), out: wp.array(dtype=wp.int32)):
    """(split nodes, leaves, leaf references, child references): what the host reads per level."""
    s = nex[M][0]
    out[0] = s
    out[1] = nex[M][1]
    out[2] = rex[R][2]
    out[3] = child_begin[2 * s]


# ----------------------------------------------------------------------------- driver

def _scan(a: wp.array, inclusive: bool = False) -> wp.array:
    out = wp.empty_like(a)
    wp.utils.array_scan(a, out, inclusive=inclusive)
    return out


def _resolve(device) -> str:
    from ..device import resolve_device
    return resolve_device(None if device is None else str(device))


def _empty_tree(p: KdParams, t_start: float, device: str) -> KdTree:
    stats = {"build_time_s": time.perf_counter() - t_start, "num_nodes": 1, "num_leaves": 1, "empty_leaves": 1,
             "max_depth": 0, "max_depth_limit": int(p.resolved_max_depth(0)), "sah_cost": 0.0,
             "mean_tris_per_leaf": 0.0, "refs": 0, "triangles": 0, "builder": "gpu", "device": device,
             "params": params_stat(p, "gpu")}
    return KdTree(node_split=np.zeros(1, np.float32), node_info=np.array([LEAF], np.int32),
                  leaf_begin=np.zeros(2, np.int32), leaf_tris=np.zeros(0, np.int32),
                  leaf_bounds=np.zeros((1, 2, 3), np.float32), bounds=np.zeros((2, 3), np.float32), stats=stats)


@register_builder("gpu")
def build_kdtree_gpu(v0, v1, v2, params: KdParams | None = None, device=None, progress: bool = False) -> KdTree:
    """v0, v1, v2: float32 (N,3) triangle vertices (numpy or anything np.asarray takes), world
    space, degenerate triangles already dropped. device: a Warp device (None: the first CUDA
    device, else the CPU). The tree comes back in host memory, like build_kdtree's."""
    t_start = time.perf_counter()
    p = builder_params(params)
    T = check_input(v0, v1, v2)
    N = T.shape[0]
    dev = _resolve(device)
    if N == 0:
        return _empty_tree(p, t_start, dev)
    if N > MAX_REFS:
        raise PhotonbenchError(f"kd-tree (gpu builder): {N:,} triangles, at most {MAX_REFS:,}")
    max_depth = p.resolved_max_depth(N)
    C_T, C_I, lam = p.traversal_cost, p.intersection_cost, 1.0 - p.empty_bonus
    root = np.stack([T.min(axis=(0, 1)), T.max(axis=(0, 1))]).astype(np.float32)
    min_cell = p.min_cell * float(np.linalg.norm(root[1].astype(np.float64) - root[0]))

    bar = None
    if progress:
        from tqdm import tqdm
        bar = tqdm(total=max_depth + 1, desc="kd-tree (gpu)", unit="level")

    levels = []               # per level: sizes (nodes, leaves, leaf references) and its device arrays
    num_nodes = num_leaves = 0
    with wp.ScopedDevice(dev):
        tv = [wp.array(np.ascontiguousarray(T[:, j]), dtype=wp.vec3) for j in range(3)]
        R = N
        r_node, r_tri = wp.empty(R, dtype=wp.int32), wp.empty(R, dtype=wp.int32)
        r_lo, r_hi = wp.empty(R, dtype=wp.vec3), wp.empty(R, dtype=wp.vec3)
        tri_eps = wp.empty(N, dtype=wp.float64)
        wp.launch(_init_refs, N, inputs=[*tv, r_node, r_tri, r_lo, r_hi, tri_eps])
        M = 1
        node_lo = wp.array(root[:1], dtype=wp.vec3)
        node_hi = wp.array(root[1:], dtype=wp.vec3)
        node_begin = wp.array(np.array([0, N], np.int32))

        for depth in range(max_depth + 1):
            may_split = depth < max_depth
            count, can = wp.empty(M, dtype=wp.int32), wp.empty(M, dtype=wp.int32)
            area = wp.empty(M, dtype=wp.float64)
            best_bits, best_axis, best_t = (wp.empty(M, dtype=d) for d in (wp.uint64, wp.int32, wp.float32))
            axis_min, axis_arg = wp.empty(M, dtype=wp.uint64), wp.empty(M, dtype=wp.int32)
            wp.launch(_node_prep, M, inputs=[node_lo, node_hi, node_begin, max(p.min_leaf_size, 0), int(may_split),
                                             count, area, can, best_bits, best_axis, best_t, axis_min, axis_arg])

            # phase 1: best plane of every node, axis by axis
            if may_split:
                n = 2 * R
                end_bit = 33 + max(1, (M - 1).bit_length())
                keys = wp.empty(2 * n, dtype=wp.uint64)
                vals = wp.empty(2 * n, dtype=wp.int32)        # the sort needs values; nothing reads them
                flags = wp.empty(n + 1, dtype=wp.vec2i)
                run_first = wp.empty(n, dtype=wp.int32)
                cost_dn, cost_up = wp.empty(n, dtype=wp.uint64), wp.empty(n, dtype=wp.uint64)
                t_dn, t_up = wp.empty(n, dtype=wp.float32), wp.empty(n, dtype=wp.float32)
                for k in range(3):
                    wp.launch(_events, R, inputs=[k, r_node, r_lo, r_hi, keys])
                    wp.utils.radix_sort_pairs(keys, vals, n, 0, end_bit)
                    wp.launch(_event_flags, n + 1, inputs=[keys, n, flags])
                    ex = _scan(flags)
                    wp.launch(_run_starts, n, inputs=[keys, ex, n, run_first])
                    wp.launch(_sweep, n, inputs=[k, keys, ex, run_first, n, node_lo, node_hi, node_begin, count, area,
                                                 can, C_T, C_I, lam, min_cell, cost_dn, cost_up, t_dn, t_up, axis_min])
                    wp.launch(_argmin, n, inputs=[keys, ex, run_first, n, cost_dn, cost_up, axis_min, axis_arg])
                    wp.launch(_take, M, inputs=[k, n, axis_min, axis_arg, t_dn, t_up, best_bits, best_axis, best_t])
                del keys, vals, flags, run_first, cost_dn, cost_up, t_dn, t_up

            # phase 2: split or leaf; this level's nodes and leaves
            nflags = wp.empty(M + 1, dtype=wp.vec2i)
            wp.launch(_decide, M + 1, inputs=[M, C_I, count, area, can, best_bits, nflags])
            nex = _scan(nflags)
            info, split = wp.empty(M, dtype=wp.int32), wp.empty(M, dtype=wp.float32)
            leaf_lo, leaf_hi = wp.empty(M, dtype=wp.vec3), wp.empty(M, dtype=wp.vec3)
            leaf_count = wp.empty(M, dtype=wp.int32)
            child_lo, child_hi = wp.empty(2 * M, dtype=wp.vec3), wp.empty(2 * M, dtype=wp.vec3)
            wp.launch(_emit, M, inputs=[M, num_nodes + M, num_leaves, nflags, nex, best_axis, best_t, node_lo, node_hi,
                                        count, info, split, leaf_lo, leaf_hi, leaf_count, child_lo, child_hi])

            # phase 3: distribute (and clip) the references of the split nodes
            rflags = wp.empty(R + 1, dtype=vec3i)
            b_lo, b_hi, a_lo, a_hi = (wp.empty(R, dtype=wp.vec3) for _ in range(4))
            wp.launch(_classify, R + 1, inputs=[int(p.perfect_splits), r_node, r_tri, r_lo, r_hi, *tv, tri_eps,
                                                nflags, best_axis, best_t, R, rflags, b_lo, b_hi, a_lo, a_hi])
            rex = _scan(rflags)
            sizes = wp.zeros(2 * M + 1, dtype=wp.int32)
            wp.launch(_child_sizes, M, inputs=[node_begin, nflags, nex, rex, sizes])
            child_begin = _scan(sizes)
            cap = 2 * R
            out_node, out_tri = wp.empty(cap, dtype=wp.int32), wp.empty(cap, dtype=wp.int32)
            out_lo, out_hi = wp.empty(cap, dtype=wp.vec3), wp.empty(cap, dtype=wp.vec3)
            leaf_tris = wp.empty(R, dtype=wp.int32)
            wp.launch(_scatter, R, inputs=[r_node, r_tri, node_begin, nex, rflags, rex, child_begin, b_lo, b_hi, a_lo,
                                           a_hi, out_node, out_tri, out_lo, out_hi, leaf_tris])
            counts = wp.empty(4, dtype=wp.int32)
            wp.launch(_level_counts, 1, inputs=[M, R, nex, rex, child_begin, counts])
            S, L, leaf_refs, R_next = (int(x) for x in counts.numpy())    # the level's one host sync

            if leaf_refs < R:                   # keep what the leaves hold, not a level's worth of slots
                leaf_tris = wp.clone(leaf_tris[:leaf_refs])
            levels.append((M, L, leaf_refs, info, split, leaf_lo, leaf_hi, leaf_count, leaf_tris, area))
            num_nodes += M
            num_leaves += L
            if bar is not None:
                bar.update(1)
                bar.set_postfix(nodes=num_nodes, active=S, refs=R)
            if S == 0:
                break
            if R_next > MAX_REFS:
                raise PhotonbenchError(f"kd-tree (gpu builder): {R_next:,} references at depth {depth + 1}, "
                                       f"more than the builder's {MAX_REFS:,} (a lower max_depth or "
                                       f"min_leaf_size bounds the duplication)")
            M, R = 2 * S, R_next
            node_lo, node_hi, node_begin = child_lo, child_hi, child_begin
            r_node, r_tri, r_lo, r_hi = out_node, out_tri, out_lo, out_hi
        wp.synchronize_device(dev)

        # the tree, level by level, in host memory
        node_info = np.concatenate([lv[3].numpy()[:lv[0]] for lv in levels])
        node_split = np.concatenate([lv[4].numpy()[:lv[0]] for lv in levels])
        leaf_bounds = np.concatenate([np.stack([lv[5].numpy()[:lv[1]], lv[6].numpy()[:lv[1]]], axis=1)
                                      for lv in levels]).astype(np.float32).reshape(-1, 2, 3)
        counts_all = np.concatenate([lv[7].numpy()[:lv[1]] for lv in levels])
        leaf_tris = np.concatenate([lv[8].numpy()[:lv[2]] for lv in levels]).astype(np.int32)
        areas = np.concatenate([lv[9].numpy()[:lv[0]] for lv in levels])   # every node's, as sah_cost computes them
    if bar is not None:
        bar.close()

    leaf_begin = np.zeros(num_leaves + 1, np.int32)
    np.cumsum(counts_all, out=leaf_begin[1:])
    tree = KdTree(node_split=node_split.astype(np.float32), node_info=node_info.astype(np.int32),
                  leaf_begin=leaf_begin, leaf_tris=leaf_tris, leaf_bounds=leaf_bounds, bounds=root, stats={})
    tree.stats = tree_stats(tree, areas, counts_all, depth, max_depth, N, p, "gpu", t_start, device=dev)
    return depth_first_order(tree) if p.node_order == "dfs" else tree
