"""What a traversal does when it reaches a leaf, chosen at kernel-build time.

A traversal algorithm walks the kd-tree front to back and calls
`handle(accel, side, ray, wray, leaf, t_near, t_far, t_max, best_t, best_prim)
-> (best_t, best_prim, done, tested)`
at every leaf; `done` ends the walk. The same algorithm thus serves closest-hit rays,
any-hit shadow rays and the split layout's leaf-list recording.
"""
import warp as wp

from .common import T_INF, KdAccel, Side, WatertightRay, closer, watertight_hit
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


def make_closest_hit_leaf(fetch_tri, vector: bool):
    @wp.func
    def closest_hit_leaf(accel: KdAccel, side: Side, ray: int, wray: WatertightRay, leaf: int, t_near: float,
                         t_far: float, t_max: float, best_t: float, best_prim: int):
        """Intersect every triangle of the leaf; stop once the closest hit lies inside this leaf."""
        b = accel.leaf_begin[leaf]
        e = accel.leaf_begin[leaf + 1]
        for i in range(b, e):
            p0, p1, p2, tri = fetch_tri(accel, i)
            t = watertight_hit(wray, p0, p1, p2, T_INF)
            if t > 0.0 and t <= best_t:
                if not wp.static(vector):
                    tri = accel.leaf_tris[i]  # loaded only for a candidate hit
                if closer(t, tri, best_t, best_prim):
                    best_t = t
                    best_prim = tri
        return best_t, best_prim, best_t <= t_far, e - b
    return closest_hit_leaf


def make_any_hit_leaf(fetch_tri, vector: bool):
    @wp.func
    def any_hit_leaf(accel: KdAccel, side: Side, ray: int, wray: WatertightRay, leaf: int, t_near: float,
                     t_far: float, t_max: float, best_t: float, best_prim: int):
        """Shadow rays: the first triangle hit before t_max ends the walk."""
        b = accel.leaf_begin[leaf]
        e = accel.leaf_begin[leaf + 1]
        tested = int(0)
        for i in range(b, e):
            tested += 1
            p0, p1, p2, tri = fetch_tri(accel, i)
            t = watertight_hit(wray, p0, p1, p2, t_max)
            if t > 0.0:
                if not wp.static(vector):
                    tri = accel.leaf_tris[i]
                return t, tri, True, tested
        return best_t, best_prim, False, tested
    return any_hit_leaf


closest_hit_leaf = make_closest_hit_leaf(tri_scalar, False)
any_hit_leaf = make_any_hit_leaf(tri_scalar, False)


@wp.func
def record_leaf(accel: KdAccel, side: Side, ray: int, wray: WatertightRay, leaf: int, t_near: float,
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
# With vector loads (UberParams.vector_loads); recording leaves reads no triangles.
VECTOR_HANDLERS = {"closest": make_closest_hit_leaf(tri_vector, True), "any": make_any_hit_leaf(tri_vector, True),
                   "record": record_leaf}
