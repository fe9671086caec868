"""Device data and device functions shared by every kd-tree traversal strategy.

Node layout (engine/accel/kdtree.py): node_info low 2 bits = split axis, 3 = leaf;
info >> 2 = first child (below = c, above = c + 1) or leaf id; node_split = split position.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import warp as wp

from ..errors import check_params
from ..scene.cutouts import Cutouts, upload_cutouts
from .native import ldg_node, ldg_vec4

# Per-ray counters (instrumentation; compiled out when off).
STAT_NAMES = ("nodes", "leaves", "triangles", "restarts", "overflows", "max_depth")
S_NODES, S_LEAVES, S_TRIS, S_RESTARTS, S_OVERFLOWS, S_MAXDEPTH = range(6)
NUM_STATS = len(STAT_NAMES)

STACK_SIZE = 32  # the builder caps depth at 32, so a full stack never overflows
stack_int = wp.types.vector(length=STACK_SIZE, dtype=wp.int32)
stack_float = wp.types.vector(length=STACK_SIZE, dtype=wp.float32)

LEAF = wp.constant(3)
NO_HIT = wp.constant(-1)


@wp.struct
class KdAccel:
    nodes: wp.array(dtype=wp.vec2i)        # (info, split bits; a leaf: its packed reference range): one 8-byte load
    node_split: wp.array(dtype=wp.float32)
    node_info: wp.array(dtype=wp.int32)
    leaf_begin: wp.array(dtype=wp.int32)
    leaf_tris: wp.array(dtype=wp.int32)
    ref_verts: wp.array(dtype=wp.vec3)     # the 3 vertices of leaf_tris[q] at 3q..3q+2: one stream per leaf
    ref_verts4: wp.array(dtype=wp.vec4)    # vector loads only (ensure_ref_verts4): ref_verts as float4, else 1 dummy
    v0: wp.array(dtype=wp.vec3)
    v1: wp.array(dtype=wp.vec3)
    v2: wp.array(dtype=wp.vec3)
    lo: wp.vec3
    hi: wp.vec3
    mesh: wp.uint64  # wp.Mesh id, for the warp-bvh baseline (0 otherwise)
    ropes: wp.array(dtype=wp.int32)        # ropes only (engine/traversal/ropes.py): 6 per leaf, else 1 dummy
    leaf_box: wp.array(dtype=wp.vec3)      # ropes only: (lo, hi) per leaf, else 1 dummy
    leaf_box4: wp.array(dtype=wp.vec4)     # ropes with vector loads only (ensure_ref_verts4): leaf_box as float4
    tri_verts4: wp.array(dtype=wp.vec4)    # indexed triangles only (ensure_tri_verts4): v0, v1, v2 of triangle t at 3t..3t+2
    ref_woop4: wp.array(dtype=wp.vec4)     # Woop intersection only (ensure_woop4): woop_records of reference q at 3q..3q+2
    tri_woop4: wp.array(dtype=wp.vec4)     # Woop intersection with indexed triangles: woop_records of triangle t at 3t..3t+2
    origin_node: int                       # ropes with origin_leaf only (entry_leaf): the leaf node holding
    origin_lo: wp.vec3                     # the camera and its box; rays starting strictly inside the box start
    origin_hi: wp.vec3                     # their walk there instead of at the root; -1: none
    light_node: int                        # ropes with light_leaf only: the same for the point light, where
    light_lo: wp.vec3                      # any-hit segments that end inside its box start, walked backwards
    light_hi: wp.vec3
    cut: Cutouts                           # alpha cut-outs (engine/scene/cutouts.py): walks built with
    #                                        cutouts=True pass through their holes (traversal/cutout.py)


@wp.struct
class Side:
    """Side outputs of a walk: per-ray counters and the split layout's leaf lists."""
    counters: wp.array2d(dtype=wp.int32)   # (rays, NUM_STATS) when stats are on, else (1, NUM_STATS)
    leaf_ids: wp.array2d(dtype=wp.int32)   # (rays, cap) ordered leaves a ray visits
    leaf_t_far: wp.array2d(dtype=wp.float32)
    cap: int
    rays: wp.array(dtype=wp.int64)         # rays cast, for kernels that count them (photon mapper)


def make_side(n: int, stats: bool, cap: int, device) -> Side:
    s = Side()
    s.counters = wp.zeros((n, NUM_STATS) if stats else (1, NUM_STATS), dtype=wp.int32, device=device)
    s.leaf_ids = wp.zeros((n, cap) if cap else (1, 1), dtype=wp.int32, device=device)
    s.leaf_t_far = wp.zeros((n, cap) if cap else (1, 1), dtype=wp.float32, device=device)
    s.cap = cap
    s.rays = wp.zeros(1, dtype=wp.int64, device=device)
    return s


@wp.func
def fetch_node(accel: KdAccel, node: int):
    """-> (info, split) from the packed 8-byte node."""
    n = accel.nodes[node]
    return n[0], wp.cast(n[1], wp.float32)


@wp.func
def fetch_node_v(accel: KdAccel, node: int):
    """fetch_node in one 64-bit load (engine/traversal/native.py)."""
    n = ldg_node(accel.nodes, node)
    return n[0], wp.cast(n[1], wp.float32)


NODE_FETCH = {False: fetch_node, True: fetch_node_v}  # by `vector_loads`


@wp.func
def fetch_leaf_box(accel: KdAccel, leaf: int):
    """-> (lo, hi) of a leaf's box (ropes)."""
    return accel.leaf_box[2 * leaf], accel.leaf_box[2 * leaf + 1]


@wp.func
def fetch_leaf_box_v(accel: KdAccel, leaf: int):
    """fetch_leaf_box in two 128-bit loads (KdAccel.leaf_box4)."""
    lo = ldg_vec4(accel.leaf_box4, 2 * leaf)
    hi = ldg_vec4(accel.leaf_box4, 2 * leaf + 1)
    return wp.vec3(lo[0], lo[1], lo[2]), wp.vec3(hi[0], hi[1], hi[2])


LEAF_BOX_FETCH = {fetch_node: fetch_leaf_box, fetch_node_v: fetch_leaf_box_v}  # the same choice as the node fetch


def ensure_ref_verts4(accel: KdAccel, device) -> KdAccel:
    """Fill accel.ref_verts4 for vector loads, once per accelerator: ref_verts padded to
    float4 (three 16-byte loads per triangle); the first vertex's w holds the bits of
    leaf_tris[q], so a hit needs no load of its triangle index. Where the ropes strategy has
    uploaded leaf boxes, leaf_box4 gets them as float4 too (two 16-byte loads per leaf)."""
    if accel.leaf_box.shape[0] > 1 and accel.leaf_box4.shape[0] != accel.leaf_box.shape[0]:
        b = np.zeros((accel.leaf_box.shape[0], 4), np.float32)
        b[:, :3] = accel.leaf_box.numpy()
        accel.leaf_box4 = wp.array(b, dtype=wp.vec4, device=device)
    n = accel.ref_verts.shape[0]
    if accel.ref_verts4.shape[0] == n:
        return accel
    v = np.zeros((n, 4), np.float32)
    v[:, :3] = accel.ref_verts.numpy()
    v[0::3, 3] = accel.leaf_tris.numpy()[: n // 3].astype(np.int32).view(np.float32)
    accel.ref_verts4 = wp.array(v, dtype=wp.vec4, device=device)
    return accel


def ensure_tri_verts4(accel: KdAccel, device) -> KdAccel:
    """Fill accel.tri_verts4 for indexed triangles, once per accelerator: each triangle's
    three vertices once, as float4 (48 bytes a triangle instead of 48 bytes a reference),
    reached through leaf_tris."""
    n = accel.v0.shape[0]
    if accel.tri_verts4.shape[0] == 3 * n:
        return accel
    v = np.zeros((n, 3, 4), np.float32)
    for k, a in enumerate((accel.v0, accel.v1, accel.v2)):
        v[:, k, :3] = a.numpy()
    accel.tri_verts4 = wp.array(v.reshape(-1, 4), dtype=wp.vec4, device=device)
    return accel


def woop_records(v0: np.ndarray, v1: np.ndarray, v2: np.ndarray) -> np.ndarray:
    """(n, 3, 4) float32: each triangle's world-to-unit-triangle transform (Woop 2004, the
    record of Aila & Laine 2009's kernels). With M = [v0 - v2, v1 - v2, n, v2] (n the
    unnormalised normal) taking (u, v, w, 1) to world space, the rows are (M^-1 row 2 with its
    translation negated), M^-1 row 0 and row 1: the ray's unit-space z gives t, then x and y the
    barycentrics u and v. Computed in double; a degenerate triangle gets zeros, which never hit
    (t = 0 * inf is NaN)."""
    v0, v1, v2 = (np.asarray(a, np.float64).reshape(-1, 3) for a in (v0, v1, v2))
    c0, c1 = v0 - v2, v1 - v2
    nrm = np.cross(c0, c1)
    rec = np.zeros((len(v0), 3, 4), np.float64)
    ok = np.einsum("ij,ij->i", nrm, nrm) > 0.0
    m = np.zeros((int(ok.sum()), 4, 4))
    m[:, :3, 0], m[:, :3, 1], m[:, :3, 2], m[:, :3, 3] = c0[ok], c1[ok], nrm[ok], v2[ok]
    m[:, 3, 3] = 1.0
    inv = np.linalg.inv(m) if len(m) else m
    rec[ok, 0, :3], rec[ok, 0, 3] = inv[:, 2, :3], -inv[:, 2, 3]
    rec[ok, 1], rec[ok, 2] = inv[:, 0], inv[:, 1]
    return rec.astype(np.float32)


def ensure_woop4(accel: KdAccel, device, indexed: bool) -> KdAccel:
    """Fill accel.ref_woop4 (per reference, in leaf order) or, for indexed triangles,
    accel.tri_woop4 (per triangle) with woop_records, once per accelerator. Each triangle's
    record is computed once; the per-reference copies are gathered through leaf_tris."""
    target = accel.tri_woop4 if indexed else accel.ref_woop4
    n = 3 * accel.v0.shape[0] if indexed else accel.ref_verts.shape[0]
    if target.shape[0] == n:
        return accel
    rec = woop_records(accel.v0.numpy(), accel.v1.numpy(), accel.v2.numpy())
    if not indexed:
        rec = rec[accel.leaf_tris.numpy()[: n // 3]]
    arr = wp.array(rec.reshape(-1, 4), dtype=wp.vec4, device=device)
    if indexed:
        accel.tri_woop4 = arr
    else:
        accel.ref_woop4 = arr
    return accel


@wp.func
def pick(v: wp.vec3, axis: int) -> float:
    """v[axis] without a run-time index: a run-time index puts the vector in local memory."""
    if axis == 0:
        return v[0]
    if axis == 1:
        return v[1]
    return v[2]


@wp.func
def split_distance(split: float, o: float, inv_d: float) -> float:
    """t of the split plane; a ray lying in the plane (0 * inf = NaN) never crosses it."""
    t = (split - o) * inv_d
    if wp.isnan(t):
        return wp.inf
    return t


@dataclass
class DeviceGeometry:
    """Triangle arrays on one device (kept alive while kernels use them)."""
    v0: wp.array
    v1: wp.array
    v2: wp.array

    @classmethod
    def upload(cls, scene, device) -> "DeviceGeometry":
        return cls(*(wp.array(np.ascontiguousarray(a, np.float32), dtype=wp.vec3, device=device)
                     for a in (scene.v0, scene.v1, scene.v2)))


# A leaf node's second word (unused by the walk otherwise) holds its reference range, so that a
# leaf handler reading it (UberParams.leaf_refs = "node") skips the dependent leaf_begin load:
# first reference in the low 25 bits, count in the high 7; NO_RANGE where either does not fit.
RANGE_BITS = 25
RANGE_COUNT_MAX = 126
NO_RANGE = wp.constant(-1)


def pack_leaf_ranges(node_info: np.ndarray, leaf_begin: np.ndarray) -> np.ndarray:
    """The second word of each leaf node: begin | count << 25, or -1 (see RANGE_BITS)."""
    is_leaf = (node_info & 3) == 3
    leaf = node_info[is_leaf] >> 2
    begin = leaf_begin[leaf].astype(np.int64)
    count = leaf_begin[leaf + 1].astype(np.int64) - begin
    fits = (count <= RANGE_COUNT_MAX) & (begin < (1 << RANGE_BITS))
    return np.where(fits, begin | (count << RANGE_BITS), -1).astype(np.uint32).view(np.int32), is_leaf


def upload_kdtree(tree, geom: DeviceGeometry, device, scene=None) -> KdAccel:
    a = KdAccel()
    packed = np.stack([tree.node_info.astype(np.int32), tree.node_split.astype(np.float32).view(np.int32)], 1)
    ranges, is_leaf = pack_leaf_ranges(tree.node_info.astype(np.int64), np.asarray(tree.leaf_begin))
    packed[is_leaf, 1] = ranges
    a.nodes = wp.array(packed, dtype=wp.vec2i, device=device)
    a.node_split = wp.array(tree.node_split, dtype=wp.float32, device=device)
    a.node_info = wp.array(tree.node_info, dtype=wp.int32, device=device)
    a.leaf_begin = wp.array(tree.leaf_begin, dtype=wp.int32, device=device)
    a.leaf_tris = wp.array(tree.leaf_tris if len(tree.leaf_tris) else np.zeros(1, np.int32),
                           dtype=wp.int32, device=device)
    refs = tree.leaf_tris if len(tree.leaf_tris) else np.zeros(1, np.int32)
    if scene is not None:
        rv = np.stack([scene.v0[refs], scene.v1[refs], scene.v2[refs]], 1).reshape(-1, 3)
    else:
        rv = np.stack([g.numpy()[refs] for g in (geom.v0, geom.v1, geom.v2)], 1).reshape(-1, 3)
    a.ref_verts = wp.array(np.ascontiguousarray(rv, np.float32), dtype=wp.vec3, device=device)
    a.v0, a.v1, a.v2 = geom.v0, geom.v1, geom.v2
    a.lo = wp.vec3(*tree.bounds[0].astype(float))
    a.hi = wp.vec3(*tree.bounds[1].astype(float))
    a.ref_verts4 = wp.zeros(1, dtype=wp.vec4, device=device)  # filled by ensure_ref_verts4 when used
    a.mesh = wp.uint64(0)
    a.ropes = wp.full(1, -1, dtype=wp.int32, device=device)  # filled by the ropes strategy's prepare_tree
    a.leaf_box = wp.zeros(1, dtype=wp.vec3, device=device)
    a.leaf_box4 = wp.zeros(1, dtype=wp.vec4, device=device)
    a.tri_verts4 = wp.zeros(1, dtype=wp.vec4, device=device)  # filled by ensure_tri_verts4 when used
    a.ref_woop4 = wp.zeros(1, dtype=wp.vec4, device=device)   # filled by ensure_woop4 when used
    a.tri_woop4 = wp.zeros(1, dtype=wp.vec4, device=device)
    a.origin_node = -1
    a.light_node = -1
    a.cut = upload_cutouts(scene, device)
    return a


def leaf_holding(tree, point) -> tuple[int, np.ndarray, np.ndarray] | None:
    """(node, lo, hi): the leaf node whose box holds `point` (float32) strictly inside, and that
    box; None where the point lies on a split plane or a leaf face, or outside the tree (the
    descent then ends in a leaf whose box has the point on its face or outside)."""
    p = np.asarray(point, np.float32)
    info, split = np.asarray(tree.node_info), np.asarray(tree.node_split, np.float32)
    node = 0
    while (info[node] & 3) != 3:
        node = int(info[node] >> 2) + int(p[info[node] & 3] >= split[node])
    box = np.asarray(tree.leaf_bounds, np.float32)[int(info[node] >> 2)]
    if not ((box[0] < p) & (p < box[1])).all():
        return None
    return node, box[0], box[1]


def entry_leaf(tree, point) -> tuple[int, wp.vec3, wp.vec3]:
    """(node, lo, hi) of leaf_holding(tree, point) for KdAccel's origin_* or light_* fields;
    node -1 (no entry leaf) where it finds none."""
    found = leaf_holding(tree, point)
    if found is None:
        return -1, wp.vec3(0.0), wp.vec3(0.0)
    return int(found[0]), wp.vec3(*found[1].astype(float)), wp.vec3(*found[2].astype(float))


@wp.func
def strictly_inside(p: wp.vec3, lo: wp.vec3, hi: wp.vec3) -> bool:
    return p[0] > lo[0] and p[0] < hi[0] and p[1] > lo[1] and p[1] < hi[1] and p[2] > lo[2] and p[2] < hi[2]


@wp.func
def start_node(accel: KdAccel, o: wp.vec3) -> int:
    """Where a walk that goes on by ropes starts: the origin leaf (entry_leaf) for a ray whose
    origin lies strictly inside its box, else the root. No plane on the root's way to that leaf
    passes through o, so for a segment that starts in the box (t_min 0, as camera rays) the
    descent ends there and the walk visits the same leaves with the same t values; one that
    starts beyond it steps through the leaves before it with empty segments, hits unchanged."""
    if accel.origin_node >= 0 and strictly_inside(o, accel.origin_lo, accel.origin_hi):
        return accel.origin_node
    return 0


@wp.func
def safe_inv(x: float) -> float:
    # IEEE 1/(+-0) = +-inf keeps slab tests and t_split defined for axis-parallel rays.
    return 1.0 / x


@wp.func
def ray_box(o: wp.vec3, inv_d: wp.vec3, lo: wp.vec3, hi: wp.vec3, t_min: float, t_max: float) -> wp.vec2:
    """Slab test; returns (t_near, t_far), t_near > t_far for a miss."""
    t0 = t_min
    t1 = t_max
    for a in range(3):
        ta = (lo[a] - o[a]) * inv_d[a]
        tb = (hi[a] - o[a]) * inv_d[a]
        # NaN (0 * inf, origin on a slab with a parallel ray) must not shrink the interval.
        if ta > tb:
            tmp = ta
            ta = tb
            tb = tmp
        if ta > t0:
            t0 = ta
        if tb < t1:
            t1 = tb
    return wp.vec2(t0, t1)


@wp.func
def ray_span(accel: KdAccel, o: wp.vec3, d: wp.vec3, t_min: float, t_max: float):
    """Start of every walk: (inv_d, t_near, t_end) of the ray's segment in the scene box
    (t_near > t_end: it misses the box)."""
    inv_d = wp.vec3(safe_inv(d[0]), safe_inv(d[1]), safe_inv(d[2]))
    span = ray_box(o, inv_d, accel.lo, accel.hi, t_min, t_max)
    return inv_d, span[0], span[1]


@wp.func
def write_counters(side: Side, ray: int, nodes: int, leaves: int, tris: int, restarts: int, overflows: int,
                   max_depth: int):
    side.counters[ray, S_NODES] = nodes
    side.counters[ray, S_LEAVES] = leaves
    side.counters[ray, S_TRIS] = tris
    side.counters[ray, S_RESTARTS] = restarts
    side.counters[ray, S_OVERFLOWS] = overflows
    side.counters[ray, S_MAXDEPTH] = max_depth


@dataclass(frozen=True)
class NoParams:
    """Parameters of a strategy or layout that takes none."""

    @classmethod
    def from_params(cls, d: dict):
        check_params(cls, d)
        return cls()


@wp.func
def plane_children(info: int, split: float, o: wp.vec3, d: wp.vec3, inv_d: wp.vec3):
    """At an inner node: (t_split, first, second), the children in the ray's order. The ray's
    origin side comes first; an origin on the plane goes by the direction (below if d <= 0)."""
    axis = info & 3
    child = info >> 2
    o_a = pick(o, axis)
    t_split = split_distance(split, o_a, pick(inv_d, axis))
    first = child + 1
    second = child
    if (o_a < split) or (o_a == split and pick(d, axis) <= 0.0):
        first = child
        second = child + 1
    return t_split, first, second


@wp.struct
class WatertightRay:
    """Ray in the shear frame of Woop, Benthin & Wald 2013 ("Watertight ray/triangle intersection").

    The permutation (kx, ky, kz) and shear (Sx, Sy, Sz) are folded into one matrix `shear`
    whose rows are e_kx - Sx e_kz, e_ky - Sy e_kz and Sz e_kz, so a vertex is transformed
    with fixed-index arithmetic (no run-time vector index, hence no local memory). The
    transform is the same for every vertex of a ray, so shared edges still give identical
    edge functions: the test stays watertight. `d` is kept for the Woop (2004) test
    (leaf.woop_hit), which works on the ray itself; a walk with the watertight test never
    reads it, nor a Woop walk the shear, and the compiler drops what is not read.
    """
    o: wp.vec3
    d: wp.vec3
    shear: wp.mat33


@wp.func
def watertight_setup(o: wp.vec3, d: wp.vec3) -> WatertightRay:
    r = WatertightRay()
    r.o = o
    r.d = d
    kz = int(0)
    ax = wp.abs(d[0])
    if wp.abs(d[1]) > ax:
        kz = 1
        ax = wp.abs(d[1])
    if wp.abs(d[2]) > ax:
        kz = 2
    kx = (kz + 1) % 3
    ky = (kx + 1) % 3
    dz = pick(d, kz)
    if dz < 0.0:  # keep the winding
        tmp = kx
        kx = ky
        ky = tmp
    sx = pick(d, kx) / dz
    sy = pick(d, ky) / dz
    sz = 1.0 / dz
    ex = wp.vec3(wp.where(kx == 0, 1.0, 0.0), wp.where(kx == 1, 1.0, 0.0), wp.where(kx == 2, 1.0, 0.0))
    ey = wp.vec3(wp.where(ky == 0, 1.0, 0.0), wp.where(ky == 1, 1.0, 0.0), wp.where(ky == 2, 1.0, 0.0))
    ez = wp.vec3(wp.where(kz == 0, 1.0, 0.0), wp.where(kz == 1, 1.0, 0.0), wp.where(kz == 2, 1.0, 0.0))
    rx = ex - sx * ez
    ry = ey - sy * ez
    rz = sz * ez
    r.shear = wp.mat33(rx[0], rx[1], rx[2], ry[0], ry[1], ry[2], rz[0], rz[1], rz[2])
    return r


@wp.func
def watertight_hit(r: WatertightRay, p0: wp.vec3, p1: wp.vec3, p2: wp.vec3, t_max: float) -> float:
    """Distance to the triangle along the ray, or -1 for a miss (t must lie in (0, t_max))."""
    a = r.shear * (p0 - r.o)
    b = r.shear * (p1 - r.o)
    c = r.shear * (p2 - r.o)
    ax = a[0]
    ay = a[1]
    bx = b[0]
    by = b[1]
    cx = c[0]
    cy = c[1]
    u = cx * by - cy * bx
    v = ax * cy - ay * cx
    w = bx * ay - by * ax
    if u == 0.0 or v == 0.0 or w == 0.0:
        # Edge case: redo the 2D edge tests in double precision (as the paper suggests).
        u = float(wp.float64(cx) * wp.float64(by) - wp.float64(cy) * wp.float64(bx))
        v = float(wp.float64(ax) * wp.float64(cy) - wp.float64(ay) * wp.float64(cx))
        w = float(wp.float64(bx) * wp.float64(ay) - wp.float64(by) * wp.float64(ax))
    if (u < 0.0 or v < 0.0 or w < 0.0) and (u > 0.0 or v > 0.0 or w > 0.0):
        return -1.0
    det = u + v + w
    if det == 0.0:
        return -1.0
    t_scaled = u * a[2] + v * b[2] + w * c[2]
    t = t_scaled / det
    if t > 0.0 and t < t_max:
        return t
    return -1.0


@wp.func
def closer(t: float, tri: int, best_t: float, best_prim: int) -> bool:
    """A hit that beats the best so far; exact ties (coincident or edge-sharing triangles at
    the same t) go to the lower triangle index, so every traversal order gives one answer."""
    return t > 0.0 and (t < best_t or (t == best_t and best_prim >= 0 and tri < best_prim))


T_INF = wp.constant(3.4e38)


@wp.func
def geometric_normal(p0: wp.vec3, p1: wp.vec3, p2: wp.vec3) -> wp.vec3:
    return wp.normalize(wp.cross(p1 - p0, p2 - p0))
