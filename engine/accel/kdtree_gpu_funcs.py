"""Device functions of the Warp kd-tree builder (kdtree_gpu.py): the float32 keys and outward
rounding, and the clipping of a triangle polygon in registers, each the twin of a numpy helper
of the cpu builder (kdtree_cpu.py) that it must reproduce bit for bit."""
from __future__ import annotations

import math

import warp as wp

from .kdtree_cpu import POLY_W

__all__ = ["Poly", "child_box", "clip_plane", "f2u", "half_area", "next_down_low", "next_up_low", "side_bounds",
           "u2f", "with_axis"]

# As in kdtree_gpu.py: no fused multiply-adds, so that these round as numpy does.
wp.set_module_options({"enable_backward": False, "fuse_fp": False})

Poly = wp.types.matrix(shape=(POLY_W, 3), dtype=wp.float64)   # one vertex a row

_SIGN32 = wp.constant(wp.uint32(0x80000000))
_ALL32 = wp.constant(wp.uint32(0xFFFFFFFF))
# monotone keys (f2u) of -FLT_MIN, -0.0, +0.0, +FLT_MIN, as in kdtree_cpu.py
_KEY_NEG_MIN = wp.constant(wp.uint32(0x7F7FFFFF))
_KEY_NEG_ZERO = wp.constant(wp.uint32(0x7FFFFFFF))
_KEY_ZERO = wp.constant(wp.uint32(0x80000000))
_KEY_POS_MIN = wp.constant(wp.uint32(0x80800000))
_NEG_DENORM_MIN = wp.constant(wp.uint32(0x80000001))


# ----------------------------------------------------------------------------- float helpers

@wp.func
def f2u(x: wp.float32) -> wp.uint32:
    """float32 -> uint32 with the same order (kdtree_cpu._f2u)."""
    b = wp.cast(x, wp.uint32)
    if (b & _SIGN32) != wp.uint32(0):
        return b ^ _ALL32
    return b ^ _SIGN32


@wp.func
def u2f(u: wp.uint32) -> wp.float32:
    if (u & _SIGN32) != wp.uint32(0):
        return wp.cast(u ^ _SIGN32, wp.float32)
    return wp.cast(u ^ _ALL32, wp.float32)


@wp.func
def next_down_low(low: wp.uint32) -> wp.uint32:
    """kdtree_cpu._next_down_key on the position bits: one float below, denormals to -FLT_MIN or +0."""
    x = low - wp.uint32(1)
    if x > _KEY_NEG_MIN and x <= _KEY_NEG_ZERO:
        x = _KEY_NEG_MIN
    if x > _KEY_ZERO and x < _KEY_POS_MIN:
        x = _KEY_ZERO
    return x


@wp.func
def next_up_low(low: wp.uint32) -> wp.uint32:
    x = low + wp.uint32(1)
    if x > _KEY_NEG_MIN and x <= _KEY_NEG_ZERO:
        x = _KEY_ZERO
    if x > _KEY_ZERO and x < _KEY_POS_MIN:
        x = _KEY_POS_MIN
    return x


@wp.func
def _below_f32(f: wp.float32) -> wp.float32:
    """np.nextafter(f, -inf) for a finite float32."""
    if f == wp.float32(0.0):
        return wp.cast(_NEG_DENORM_MIN, wp.float32)
    b = wp.cast(f, wp.uint32)
    if f > wp.float32(0.0):
        return wp.cast(b - wp.uint32(1), wp.float32)
    return wp.cast(b + wp.uint32(1), wp.float32)


@wp.func
def _above_f32(f: wp.float32) -> wp.float32:
    """np.nextafter(f, +inf) for a finite float32."""
    if f == wp.float32(0.0):
        return wp.cast(wp.uint32(1), wp.float32)
    b = wp.cast(f, wp.uint32)
    if f > wp.float32(0.0):
        return wp.cast(b + wp.uint32(1), wp.float32)
    return wp.cast(b - wp.uint32(1), wp.float32)


@wp.func
def _round_down_f32(x: wp.float64) -> wp.float32:
    f = wp.float32(x)
    if wp.isfinite(f) and wp.float64(f) > x:
        f = _below_f32(f)
    return f


@wp.func
def _round_up_f32(x: wp.float64) -> wp.float32:
    f = wp.float32(x)
    if wp.isfinite(f) and wp.float64(f) < x:
        f = _above_f32(f)
    return f


@wp.func
def _plus_zero(x: wp.float32) -> wp.float32:
    """-0.0 -> +0.0 (positions are canonical +0.0: their keys must be unique)."""
    if x == wp.float32(0.0):
        return wp.float32(0.0)
    return x


@wp.func
def half_area(lo: wp.vec3, hi: wp.vec3) -> wp.float64:
    e0 = wp.float64(hi[0]) - wp.float64(lo[0])
    e1 = wp.float64(hi[1]) - wp.float64(lo[1])
    e2 = wp.float64(hi[2]) - wp.float64(lo[2])
    return e0 * e1 + e1 * e2 + e2 * e0


@wp.func
def with_axis(v: wp.vec3, k: int, x: wp.float32) -> wp.vec3:
    w = v
    w[k] = x
    return w


@wp.func
def plane_side(P: Poly, i: int, axis: int, c: wp.float64, keep_below: int) -> wp.float64:
    """Signed distance of vertex i to the plane x[axis] = c, <= 0 on the kept side."""
    if keep_below == 0:
        return c - P[i, axis]
    return P[i, axis] - c


@wp.func
def clip_plane(P: Poly, n: int, axis: int, c: wp.float64, keep_below: int):
    """Sutherland-Hodgman of the polygon P[:n] against x[axis] <= c (keep_below) or >= c
    (kdtree_cpu._clip_plane). A result of more than n + 1 vertices (only through round-off) comes
    back unclipped, flagged."""
    Q = Poly()
    m = int(0)
    over = int(0)
    for i in range(n):
        j = i + 1
        if j == n:
            j = 0
        di = plane_side(P, i, axis, c, keep_below)
        dj = plane_side(P, j, axis, c, keep_below)
        inside_i = di <= wp.float64(0.0)
        inside_j = dj <= wp.float64(0.0)
        if inside_i:
            if m < POLY_W:
                Q[m] = P[i]
            m += 1
        if inside_i != inside_j:
            if m < POLY_W:
                X = P[i] + (di / (di - dj)) * (P[j] - P[i])   # d changes sign: no 0/0
                X[axis] = c
                Q[m] = X
            m += 1
    if m > wp.min(POLY_W, n + 1):
        over = 1
    if over != 0:
        return P, n, 1
    return Q, m, 0


@wp.func
def side_bounds(P: Poly, n: int, k: int, c: wp.float64, keep_below: int):
    """float64 bounds of (polygon and x_k <= c) (keep_below) or x_k >= c, and whether it is
    non-empty: the inside vertices and the points where edges cross the plane
    (kdtree_cpu._halfspace_bounds)."""
    big = wp.float64(math.inf)
    lo = wp.vec3d(big, big, big)
    hi = wp.vec3d(-big, -big, -big)
    nonempty = int(0)
    for i in range(n):
        j = i + 1
        if j == n:
            j = 0
        di = plane_side(P, i, k, c, keep_below)
        dj = plane_side(P, j, k, c, keep_below)
        inside_i = di <= wp.float64(0.0)
        if inside_i:
            lo = wp.min(lo, P[i])
            hi = wp.max(hi, P[i])
            nonempty = 1
        if inside_i != (dj <= wp.float64(0.0)):
            X = P[i] + (di / (di - dj)) * (P[j] - P[i])
            X[k] = c
            lo = wp.min(lo, X)
            hi = wp.max(hi, X)
    return lo, hi, nonempty


@wp.func
def child_box(plo: wp.vec3d, phi: wp.vec3d, eps: wp.float64, tmin: wp.vec3d, tmax: wp.vec3d,
               clo: wp.vec3, chi: wp.vec3):
    """A part's bounds widened by eps, but not past the triangle's own bounds, rounded outward
    to float32 and clamped to the conservative box [clo, chi] (kdtree_cpu._split_straddlers)."""
    lo = wp.vec3()
    hi = wp.vec3()
    for a in range(3):
        x = _round_down_f32(wp.max(plo[a] - eps, tmin[a]))
        y = _round_up_f32(wp.min(phi[a] + eps, tmax[a]))
        lo[a] = _plus_zero(wp.min(wp.max(x, clo[a]), chi[a]))
        hi[a] = _plus_zero(wp.min(wp.max(y, clo[a]), chi[a]))
    return lo, hi
