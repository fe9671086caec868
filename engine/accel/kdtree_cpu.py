"""SAH kd-tree over triangles, built breadth-first with vectorised numpy: the "cpu" builder.

The tree format, KdParams and the builder registry are kdtree.py's; this module is the
algorithm, and the reference that kdtree_gpu.py reproduces in Warp kernels.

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

import time
from concurrent.futures import ThreadPoolExecutor

import numpy as np

from .kdtree import LEAF, KdParams, KdTree, check_input, builder_params, depth_first_order, half_area, register_builder, tree_stats

__all__ = ["build_kdtree"]

EPS_REL = 2.0 ** -36          # clip tolerance relative to the triangle's largest |coordinate|
POLY_W = 9                    # polygon slots: 3 vertices + 1 per box plane
_MIN_CHUNK = 4096             # straddlers per thread below which clipping stays on one thread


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
    P = np.zeros((S, POLY_W, 3))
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
    row, slot = np.nonzero(np.arange(POLY_W) < n[:, None])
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

@register_builder("cpu")
def build_kdtree(v0, v1, v2, params: KdParams | None = None, progress: bool = False, device=None) -> KdTree:
    """v0, v1, v2: float32 (N,3) triangle vertices, world space (degenerate triangles were already dropped).
    Runs on the host whatever `device` says (it is there for the registry's common signature)."""
    t_start = time.perf_counter()
    p = builder_params(params)
    T = check_input(v0, v1, v2)
    N = T.shape[0]
    T64 = T.astype(np.float64)
    tri_eps = EPS_REL * np.abs(T64).max(axis=(1, 2)) if N else np.zeros(0)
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
        area = half_area(node_lo, node_hi)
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
