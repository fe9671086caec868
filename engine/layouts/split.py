"""`split`: the paper's decomposition into traversal, intersection and shading kernels.

Kernel 1 walks the kd-tree for every ray and writes the ordered list of leaves it visits
with each leaf's t_far, without intersecting. Kernel 2 intersects the triangles of the
list in order and stops at the first hit before the leaf's t_far. Kernel 3 shades (and
spawns shadow rays, which go through kernels 1 and 2 again as any-hit rays).

Leaf-list memory is bounded: rays are processed in tiles sized to `memory_budget`, and a
ray records at most `leaf_cap` leaves per round. A ray whose list overflows remembers
where it stopped (the t_near of its first unrecorded leaf); if kernel 2 finds no hit in
the recorded leaves, the next round resumes kernel 1 from there. So an overflow costs a
round, never a miss. `leaf_parts` > 1 cuts each list into parts intersected by separate
kernel-2 launches in a loop (the paper's experiment: 1.5x slower at n = 2 on G80).
"""
from __future__ import annotations

import functools
from dataclasses import dataclass

import warp as wp

from ..errors import check_params
from ..traversal.common import NO_RANGE, KdAccel, Side, make_side, watertight_setup
from ..traversal.leaf import HANDLERS
from .common import FrameResult, camera_rays, shade_primary, shade_shadow
from .registry import Layout, register
from .uber import FrameBuffers


@dataclass(frozen=True)
class SplitParams:
    leaf_cap: int = 64                  # leaves recorded per ray per round
    memory_budget: int = 512 << 20      # bytes for the leaf lists of one tile
    leaf_parts: int = 1                 # kernel-2 launches per round

    @classmethod
    def from_params(cls, d: dict) -> "SplitParams":
        d = check_params(cls, d)
        p = cls(int(d.pop("leaf_cap", cls.leaf_cap)), int(d.pop("memory_budget", cls.memory_budget)),
                int(d.pop("leaf_parts", cls.leaf_parts)))
        if p.leaf_cap < 1:
            raise ValueError("leaf_cap must be >= 1")
        if not 1 <= p.leaf_parts <= p.leaf_cap:
            raise ValueError("leaf_parts must be in 1..leaf_cap")
        if p.memory_budget < 8 * p.leaf_cap:
            raise ValueError(f"memory_budget too small for one ray's leaf list (needs {8 * p.leaf_cap} bytes)")
        return p


@functools.cache
def traverse_kernel(record_walk):
    @wp.kernel(module="unique")
    def kd_traverse(accel: KdAccel, side: Side, base: int, o: wp.array(dtype=wp.vec3), d: wp.array(dtype=wp.vec3),
                    t_min: wp.array(dtype=wp.float32), best_t: wp.array(dtype=wp.float32),
                    active: wp.array(dtype=wp.int32), count: wp.array(dtype=wp.int32),
                    resume: wp.array(dtype=wp.float32)):
        j = wp.tid()          # slot in the tile
        r = base + j          # ray
        count[j] = 0
        if active[r] == 0:
            return
        t_res, last = record_walk(accel, side, j, o[r], d[r], t_min[r], best_t[r])
        count[j] = last + 1
        resume[j] = t_res     # < best_t only when the list overflowed
    return kd_traverse


@functools.cache
def intersect_kernel(any_hit: bool):
    handle = HANDLERS["any" if any_hit else "closest"]

    @wp.kernel(module="unique")
    def intersect_leaves(accel: KdAccel, side: Side, base: int, part_begin: int, part_end: int,
                         o: wp.array(dtype=wp.vec3), d: wp.array(dtype=wp.vec3),
                         count: wp.array(dtype=wp.int32), best_t: wp.array(dtype=wp.float32),
                         best_prim: wp.array(dtype=wp.int32), done: wp.array(dtype=wp.int32)):
        j = wp.tid()
        r = base + j
        if done[j] != 0:
            return
        n = wp.min(count[j], part_end)
        if part_begin >= n:
            return
        wray = watertight_setup(o[r], d[r])
        bt = best_t[r]
        bp = best_prim[r]
        found = int(0)
        for k in range(part_begin, n):
            leaf = side.leaf_ids[j, k]
            bt, bp, hit, tested = handle(accel, side, j, wray, leaf, NO_RANGE, 0.0, side.leaf_t_far[j, k], bt, bt, bp)
            if hit:  # closest: the hit lies before this leaf's t_far; any: a hit at all
                found = 1
                break
        best_t[r] = bt
        best_prim[r] = bp
        done[j] = found
    return intersect_leaves


@wp.kernel
def continue_rays(base: int, count: wp.array(dtype=wp.int32), resume: wp.array(dtype=wp.float32),
                  done: wp.array(dtype=wp.int32), best_t: wp.array(dtype=wp.float32),
                  t_min: wp.array(dtype=wp.float32), active: wp.array(dtype=wp.int32),
                  pending: wp.array(dtype=wp.int32), fallback: wp.array(dtype=wp.int32), leaf_cap: int):
    """After a round: a ray with a full list and no hit resumes where its list stopped. If
    that is where the round began (more than leaf_cap cells meet at one point of the ray),
    resuming would record the same leaves again: the ray is traced whole by the fused walk."""
    j = wp.tid()
    r = base + j
    if active[r] == 0:
        return
    if done[j] == 0 and count[j] >= leaf_cap and resume[j] < best_t[r]:
        if resume[j] > t_min[r]:
            t_min[r] = resume[j]
            wp.atomic_add(pending, 0, 1)
            return
        fallback[r] = 1
    active[r] = 0


@functools.cache
def fallback_kernel(walk):
    @wp.kernel(module="unique")
    def trace_fallback(accel: KdAccel, side: Side, o: wp.array(dtype=wp.vec3), d: wp.array(dtype=wp.vec3),
                       t_max: wp.array(dtype=wp.float32), fallback: wp.array(dtype=wp.int32),
                       best_t: wp.array(dtype=wp.float32), best_prim: wp.array(dtype=wp.int32)):
        i = wp.tid()
        if fallback[i] == 0:
            return
        t, prim = walk(accel, side, 0, o[i], d[i], 0.0, t_max[i])
        best_t[i] = t
        best_prim[i] = prim
    return trace_fallback


@wp.kernel
def init_rays(t_max: wp.array(dtype=wp.float32), t_min: wp.array(dtype=wp.float32),
              best_t: wp.array(dtype=wp.float32), best_prim: wp.array(dtype=wp.int32),
              active: wp.array(dtype=wp.int32)):
    i = wp.tid()
    t_min[i] = 0.0
    best_t[i] = t_max[i]
    best_prim[i] = -1
    active[i] = wp.where(t_max[i] > 0.0, 1, 0)


@wp.kernel
def finish_rays(best_t: wp.array(dtype=wp.float32), best_prim: wp.array(dtype=wp.int32)):
    i = wp.tid()
    if best_prim[i] < 0:
        best_t[i] = wp.inf


class Split(Layout):
    name = "split"
    Params = SplitParams

    def kernels(self, tracer, ray_type: str, stats: bool = False):
        ks = [traverse_kernel(tracer.strategy.walk("record", False)), intersect_kernel(False), shade_primary]
        if ray_type == "primary+shadow":
            ks += [intersect_kernel(True), shade_shadow]
        return ks

    def tile_size(self, n: int) -> int:
        return max(1, min(n, self.params.memory_budget // (8 * self.params.leaf_cap)))

    def trace(self, tracer, o, d, t_max, kind: str, timer, stats: bool = False, side=None):
        dev = tracer.device
        n = o.shape[0]
        p = self.params
        tile = self.tile_size(n)
        side = make_side(tile, False, p.leaf_cap, dev)
        t_min = wp.empty(n, dtype=wp.float32, device=dev)
        best_t = wp.empty(n, dtype=wp.float32, device=dev)
        best_prim = wp.empty(n, dtype=wp.int32, device=dev)
        active = wp.empty(n, dtype=wp.int32, device=dev)
        count = wp.empty(tile, dtype=wp.int32, device=dev)
        resume = wp.empty(tile, dtype=wp.float32, device=dev)
        done = wp.empty(tile, dtype=wp.int32, device=dev)
        pending = wp.zeros(1, dtype=wp.int32, device=dev)
        fallback = wp.zeros(n, dtype=wp.int32, device=dev)
        k1 = traverse_kernel(tracer.strategy.walk("record", False))
        k2 = intersect_kernel(kind == "any")
        wp.launch(init_rays, n, inputs=[t_max, t_min, best_t, best_prim, active], device=dev)
        step = -(-p.leaf_cap // p.leaf_parts)
        for base in range(0, n, tile):
            m = min(tile, n - base)
            while True:
                with timer.stage("traversal"):
                    wp.launch(k1, m, inputs=[tracer.accel, side, base, o, d, t_min, best_t, active, count, resume],
                              device=dev)
                with timer.stage("intersection"):
                    done.zero_()
                    for part in range(p.leaf_parts):
                        wp.launch(k2, m, inputs=[tracer.accel, side, base, part * step, (part + 1) * step, o, d,
                                                 count, best_t, best_prim, done], device=dev)
                pending.zero_()
                wp.launch(continue_rays, m, inputs=[base, count, resume, done, best_t, t_min, active, pending,
                                                    fallback, p.leaf_cap], device=dev)
                if int(pending.numpy()[0]) == 0:  # overflowed rays are rare: one more round for them
                    break
        with timer.stage("traversal"):
            wp.launch(fallback_kernel(tracer.strategy.walk(kind, False)), n,
                      inputs=[tracer.accel, make_side(1, False, 0, dev), o, d, t_max, fallback, best_t, best_prim],
                      device=dev)
        wp.launch(finish_rays, n, inputs=[best_t, best_prim], device=dev)
        return best_t, best_prim

    def frame(self, tracer, ray_type: str, timer, stats: bool = False, buffers=None) -> FrameResult:
        return staged_frame(self, tracer, ray_type, timer, buffers)


def staged_frame(layout, tracer, ray_type: str, timer, buffers=None) -> FrameResult:
    """Camera rays -> trace -> shade (+ shadow rays -> trace -> shade), each its own kernels."""
    scene = tracer.scene
    cam = scene.camera
    n = cam.width * cam.height
    dev = tracer.device
    b = buffers or FrameBuffers.alloc(scene, dev, n, False)
    b.shadow_count.zero_()
    o = wp.empty(n, dtype=wp.vec3, device=dev)
    d = wp.empty(n, dtype=wp.vec3, device=dev)
    t_max = wp.empty(n, dtype=wp.float32, device=dev)
    so = wp.empty(n, dtype=wp.vec3, device=dev)
    sd = wp.empty(n, dtype=wp.vec3, device=dev)
    st = wp.empty(n, dtype=wp.float32, device=dev)
    cp = cam.warp_params()
    with timer.stage("shading"):
        wp.launch(camera_rays, n, inputs=[cp, o, d, t_max], device=dev)
    t, prim = layout.trace(tracer, o, d, t_max, "closest", timer)
    shadow = ray_type == "primary+shadow"
    with timer.stage("shading"):
        wp.launch(shade_primary, n, inputs=[tracer.accel, b.shading, cp, d, t, prim, int(shadow), b.colour,
                                            so, sd, st, b.shadow_count], device=dev)
    if shadow:
        _, sprim = layout.trace(tracer, so, sd, st, "any", timer)
        with timer.stage("shading"):
            wp.launch(shade_shadow, n, inputs=[sprim, st, b.colour], device=dev)
    b.t, b.prim = t, prim
    return b.result(n)


register(Split)
