"""Walks through alpha cut-outs (engine/scene/cutouts.py): any strategy's closest-hit walk,
continued past the hits that a masked triangle lets through.

A hit on a masked triangle with opacity a at the hit point stays with probability a, decided
by a hash of the ray and the triangle as pbrt-v4's alpha test does (a = 0 and a = 1 need no
hash); a hit let through restarts the walk from the hit point, pushed off the triangle's plane
along its geometric normal to the far side (Mitsuba's spawn_ray), so that it cannot find the
same triangle again. The walk in a kernel (`cutout_walk`, for kernels that walk inside) and
for ray arrays in any kernel layout (`trace_cutouts`, one layout trace per layer of holes)
do the same. An any-hit query walks closest hits too: the first opaque one decides, and a
walk that returns some hit cannot skip the holes before it. After MAX_LAYERS holes a hit stays.
"""
from __future__ import annotations

import functools

import warp as wp

from ..scene.cutouts import Cutouts, opacity_at
from .common import KdAccel, Side, geometric_normal
from .native import float_as_int

MAX_LAYERS = 64


@wp.func
def passes(c: Cutouts, prim: int, a: wp.vec3, b: wp.vec3, cc: wp.vec3, p: wp.vec3, o: wp.vec3, d: wp.vec3) -> bool:
    """Whether the hit on triangle prim at p of the ray (o, d) goes through a hole."""
    if c.tri_mask[prim] < 0:
        return False
    alpha = opacity_at(c, prim, a, b, cc, p)
    if alpha >= 1.0:
        return False
    if alpha <= 0.0:
        return True
    h = wp.uint32(float_as_int(o[0])) ^ (wp.uint32(float_as_int(o[1])) * wp.uint32(73856093))
    h = h ^ (wp.uint32(float_as_int(o[2])) * wp.uint32(19349663)) ^ (wp.uint32(float_as_int(d[0])) * wp.uint32(83492791))
    h = h ^ (wp.uint32(float_as_int(d[1])) * wp.uint32(1540483477)) ^ (wp.uint32(float_as_int(d[2])) * wp.uint32(40503))
    rng = wp.rand_init(wp.int32(h), prim)
    return wp.randf(rng) >= alpha


@wp.func
def past_hole(c: Cutouts, a: wp.vec3, b: wp.vec3, cc: wp.vec3, p: wp.vec3, d: wp.vec3) -> wp.vec3:
    """The origin that continues a ray through the hole at p: off the triangle's plane, beyond it."""
    ng = geometric_normal(a, b, cc)
    if wp.dot(ng, d) < 0.0:
        return p - ng * c.eps
    return p + ng * c.eps


@functools.cache
def cutout_walk(closest):
    """The closest-hit walk `closest` continued through holes; for closest and any-hit rays."""
    @wp.func
    def walk_cutouts(accel: KdAccel, side: Side, ray: int, o: wp.vec3, d: wp.vec3, t_min: float, t_max: float):
        oo = o
        base = float(0.0)
        tm = t_min
        t = float(0.0)
        prim = int(-1)
        for layer in range(MAX_LAYERS):
            t, prim = closest(accel, side, ray, oo, d, tm, t_max - base)
            if prim < 0:
                return base + t, prim
            a = accel.v0[prim]
            b = accel.v1[prim]
            cc = accel.v2[prim]
            p = oo + d * t
            if layer == MAX_LAYERS - 1 or not passes(accel.cut, prim, a, b, cc, p, oo, d):
                return base + t, prim
            oo = past_hole(accel.cut, a, b, cc, p, d)
            base = base + t
            tm = 0.0
        return base + t, prim
    return walk_cutouts


@wp.kernel
def resolve_layer(accel: KdAccel, o: wp.array(dtype=wp.vec3), d: wp.array(dtype=wp.vec3),
                  t_max: wp.array(dtype=wp.float32), t: wp.array(dtype=wp.float32), prim: wp.array(dtype=wp.int32),
                  base: wp.array(dtype=wp.float32), t_out: wp.array(dtype=wp.float32),
                  prim_out: wp.array(dtype=wp.int32), last: int, left: wp.array(dtype=wp.int32)):
    """One layer of trace_cutouts: rays still going (t_max > 0) take their hit, or, through a
    hole, a new origin and what is left of t_max."""
    i = wp.tid()
    if t_max[i] <= 0.0:
        return
    q = prim[i]
    t_out[i] = base[i] + t[i]
    prim_out[i] = q
    if q < 0 or last != 0:
        t_max[i] = 0.0
        return
    a = accel.v0[q]
    b = accel.v1[q]
    cc = accel.v2[q]
    p = o[i] + d[i] * t[i]
    if not passes(accel.cut, q, a, b, cc, p, o[i], d[i]):
        t_max[i] = 0.0
        return
    o[i] = past_hole(accel.cut, a, b, cc, p, d[i])
    base[i] = base[i] + t[i]
    t_max[i] = t_max[i] - t[i]
    wp.atomic_add(left, 0, 1)


def trace_cutouts(layout, tracer, o, d, t_max, kind: str, timer):
    """layout.trace of the ray arrays through the scene's holes: (t, prim) as layout.trace's
    (t from the given origins); a scene without masks goes straight to layout.trace."""
    if not tracer.cutouts:
        return layout.trace(tracer, o, d, t_max, kind, timer)
    n = len(o)
    dev = tracer.device
    oo, tm = wp.clone(o), wp.clone(t_max)
    base = wp.zeros(n, dtype=wp.float32, device=dev)
    t_out = wp.empty(n, dtype=wp.float32, device=dev)
    prim_out = wp.empty(n, dtype=wp.int32, device=dev)
    left = wp.zeros(1, dtype=wp.int32, device=dev)
    for layer in range(MAX_LAYERS):
        t, prim = layout.trace(tracer, oo, d, tm, "closest", timer)
        if layer == 0:  # rays with nothing to trace keep the layout's answer
            wp.copy(t_out, t)
            wp.copy(prim_out, prim)
        left.zero_()
        wp.launch(resolve_layer, n, inputs=[tracer.accel, oo, d, tm, t, prim, base, t_out, prim_out,
                                            int(layer == MAX_LAYERS - 1), left], device=dev)
        if int(left.numpy()[0]) == 0:
            break
    return t_out, prim_out
