"""What a traversal does when it reaches a leaf, chosen at kernel-build time.

A traversal algorithm walks the kd-tree front to back and calls
`handle(accel, side, ray, wray, leaf, refs, t_near, t_far, t_max, best_t, best_prim)
-> (best_t, best_prim, done, tested)`
at every leaf; `done` ends the walk. `refs` is the second word of the leaf's node (its packed
reference range, common.pack_leaf_ranges), or NO_RANGE where the caller has not loaded it. The same algorithm thus serves closest-hit rays,
any-hit shadow rays and the split layout's leaf-list recording.
"""
import functools

import warp as wp

from .common import NO_RANGE, RANGE_BITS, T_INF, KdAccel, Side, WatertightRay, closer, watertight_hit
from .native import float_as_int, ldg_vec4


@wp.func
def tri_scalar(accel: KdAccel, i: int):
    """-> (p0, p1, p2, tri) of reference i; tri = -1: read accel.leaf_tris[i] when needed."""
    return accel.ref_verts[3 * i], accel.ref_verts[3 * i + 1], accel.ref_verts[3 * i + 2], -1


@wp.func
def tri_vector(accel: KdAccel, i: int):
    """tri_scalar in three 128-bit loads (KdAccel.ref_verts4); the triangle index rides along in w."""
    a = ldg_vec4(accel.ref_verts4, 3 * i)
    b = ldg_vec4(accel.ref_verts4, 3 * i + 1)
    c = ldg_vec4(accel.ref_verts4, 3 * i + 2)
    return wp.vec3(a[0], a[1], a[2]), wp.vec3(b[0], b[1], b[2]), wp.vec3(c[0], c[1], c[2]), float_as_int(a[3])


@wp.func
def tri_indexed(accel: KdAccel, i: int):
    """tri_vector from the triangle's own record (KdAccel.tri_verts4) through leaf_tris[i]: a
    dependent 4-byte load first, but a quarter to a fifth of the bytes a reference copy takes
    (kd-tree references per triangle: 3.7 on chairs, 4.9 on Conference)."""
    tri = accel.leaf_tris[i]
    a = ldg_vec4(accel.tri_verts4, 3 * tri)
    b = ldg_vec4(accel.tri_verts4, 3 * tri + 1)
    c = ldg_vec4(accel.tri_verts4, 3 * tri + 2)
    return wp.vec3(a[0], a[1], a[2]), wp.vec3(b[0], b[1], b[2]), wp.vec3(c[0], c[1], c[2]), tri


@wp.func
def woop_inline(accel: KdAccel, i: int):
    """-> the Woop record of reference i (KdAccel.ref_woop4) in three 128-bit loads, tri = -1
    (the record has no spare word: leaf_tris[i] is read for a candidate hit)."""
    return ldg_vec4(accel.ref_woop4, 3 * i), ldg_vec4(accel.ref_woop4, 3 * i + 1), \
        ldg_vec4(accel.ref_woop4, 3 * i + 2), -1


@wp.func
def woop_indexed(accel: KdAccel, i: int):
    """woop_inline from the triangle's own record (KdAccel.tri_woop4) through leaf_tris[i]."""
    tri = accel.leaf_tris[i]
    return ldg_vec4(accel.tri_woop4, 3 * tri), ldg_vec4(accel.tri_woop4, 3 * tri + 1), \
        ldg_vec4(accel.tri_woop4, 3 * tri + 2), tri


@wp.func
def woop_hit(r: WatertightRay, m2: wp.vec4, m0: wp.vec4, m1: wp.vec4, t_max: float) -> float:
    """Woop's unit-triangle test (Woop 2004; Aila & Laine 2009) on a record of
    common.woop_records: t from the ray's unit-space z first, so a triangle behind the ray or
    beyond t_max costs one division and no barycentrics. -> t in (0, t_max], or -1. Not
    watertight: a ray through a shared edge can miss both triangles, so a walk with it is
    validated like the peers (harness/bench/frames.py)."""
    o = r.o
    d = r.d
    oz = m2[3] - (o[0] * m2[0] + o[1] * m2[1] + o[2] * m2[2])
    t = oz / (d[0] * m2[0] + d[1] * m2[1] + d[2] * m2[2])
    if not (t > 0.0 and t <= t_max):
        return -1.0
    u = m0[3] + o[0] * m0[0] + o[1] * m0[1] + o[2] * m0[2] + t * (d[0] * m0[0] + d[1] * m0[1] + d[2] * m0[2])
    if u < 0.0:
        return -1.0
    v = m1[3] + o[0] * m1[0] + o[1] * m1[1] + o[2] * m1[2] + t * (d[0] * m1[0] + d[1] * m1[1] + d[2] * m1[2])
    if v < 0.0 or u + v > 1.0:
        return -1.0
    return t


@wp.func
def range_from_array(accel: KdAccel, leaf: int, refs: int):
    """-> (first, end) reference of the leaf, from leaf_begin."""
    return accel.leaf_begin[leaf], accel.leaf_begin[leaf + 1]


@wp.func
def range_from_node(accel: KdAccel, leaf: int, refs: int):
    """range_from_array from the node's packed range where the walk has it (no dependent load)."""
    if refs == NO_RANGE:
        return accel.leaf_begin[leaf], accel.leaf_begin[leaf + 1]
    b = refs & ((1 << RANGE_BITS) - 1)
    return b, b + ((refs >> RANGE_BITS) & 127)


def make_closest_hit_leaf(fetch_tri, vector: bool, leaf_range=range_from_array, hit=watertight_hit):
    bounded = hit is not watertight_hit  # the Woop test rejects by t first: bound it by the best hit

    @wp.func
    def closest_hit_leaf(accel: KdAccel, side: Side, ray: int, wray: WatertightRay, leaf: int, refs: int,
                         t_near: float, t_far: float, t_max: float, best_t: float, best_prim: int):
        """Intersect every triangle of the leaf; stop once the closest hit lies inside this leaf."""
        b, e = leaf_range(accel, leaf, refs)
        for i in range(b, e):
            p0, p1, p2, tri = fetch_tri(accel, i)
            t = float(-1.0)
            if wp.static(bounded):
                t = hit(wray, p0, p1, p2, best_t)
            else:
                t = hit(wray, p0, p1, p2, T_INF)
            if t > 0.0 and t <= best_t:
                if not wp.static(vector):
                    tri = accel.leaf_tris[i]  # loaded only for a candidate hit
                if closer(t, tri, best_t, best_prim):
                    best_t = t
                    best_prim = tri
        return best_t, best_prim, best_t <= t_far, e - b
    return closest_hit_leaf


def make_any_hit_leaf(fetch_tri, vector: bool, leaf_range=range_from_array, hit=watertight_hit):
    @wp.func
    def any_hit_leaf(accel: KdAccel, side: Side, ray: int, wray: WatertightRay, leaf: int, refs: int,
                     t_near: float, t_far: float, t_max: float, best_t: float, best_prim: int):
        """Shadow rays: the first triangle hit before t_max ends the walk."""
        b, e = leaf_range(accel, leaf, refs)
        tested = int(0)
        for i in range(b, e):
            tested += 1
            p0, p1, p2, tri = fetch_tri(accel, i)
            t = hit(wray, p0, p1, p2, t_max)
            if t > 0.0:
                if not wp.static(vector):
                    tri = accel.leaf_tris[i]
                return t, tri, True, tested
        return best_t, best_prim, False, tested
    return any_hit_leaf


closest_hit_leaf = make_closest_hit_leaf(tri_scalar, False)
any_hit_leaf = make_any_hit_leaf(tri_scalar, False)


@wp.func
def record_leaf(accel: KdAccel, side: Side, ray: int, wray: WatertightRay, leaf: int, refs: int, t_near: float,
                t_far: float, t_max: float, best_t: float, best_prim: int):
    """Split layout, kernel 1: append (leaf, t_far) to the ray's leaf list without intersecting.

    Here best_prim + 1 counts the recorded leaves (walks start with best_prim = -1). When
    the list is full the walk stops and best_t carries the t_near of the first unrecorded
    leaf, where the next round resumes.
    """
    n = best_prim + 1
    if n >= side.cap:
        return t_near, best_prim, True, 0
    side.leaf_ids[ray, n] = leaf
    side.leaf_t_far[ray, n] = t_far
    return best_t, n, False, 0


HANDLERS = {"closest": closest_hit_leaf, "any": any_hit_leaf, "record": record_leaf}
# (triangles, vector loads, intersection) -> (fetch, whether it returns the triangle index, hit test)
TRIANGLE_FETCH = {("inline", False, "watertight"): (tri_scalar, False, watertight_hit),
                  ("inline", True, "watertight"): (tri_vector, True, watertight_hit),
                  ("indexed", False, "watertight"): (tri_indexed, True, watertight_hit),
                  ("indexed", True, "watertight"): (tri_indexed, True, watertight_hit),
                  ("inline", False, "woop"): (woop_inline, False, woop_hit),
                  ("inline", True, "woop"): (woop_inline, False, woop_hit),
                  ("indexed", False, "woop"): (woop_indexed, True, woop_hit),
                  ("indexed", True, "woop"): (woop_indexed, True, woop_hit)}


@functools.cache
def leaf_handlers(triangles: str = "inline", vector: bool = False, refs_in_node: bool = False,
                  intersection: str = "watertight") -> dict:
    """The handlers by name for UberParams' `triangles` ("inline": the per-reference copies,
    scalar or with vector loads; "indexed": through leaf_tris, with vector loads), `vector`,
    `leaf_refs` = "node" (`refs_in_node`) and `intersection` ("watertight": Woop, Benthin &
    Wald 2013 on the vertices; "woop": Woop 2004 on common.woop_records, always 128-bit
    loads); recording leaves reads no triangles."""
    if (triangles, vector, refs_in_node, intersection) == ("inline", False, False, "watertight"):
        return HANDLERS
    fetch, known, hit = TRIANGLE_FETCH[triangles, vector, intersection]
    rng = range_from_node if refs_in_node else range_from_array
    return {"closest": make_closest_hit_leaf(fetch, known, rng, hit), "any": make_any_hit_leaf(fetch, known, rng, hit),
            "record": record_leaf}
