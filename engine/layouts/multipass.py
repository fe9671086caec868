"""`multipass`: kd_down / intersect / kd_up kernels launched in a loop (Foley & Sugerman 2005,
Horn et al. 2007 lineage), the earlier work the paper compares against.

Every ray's whole state (node, t_near, t_far, best hit, and its stack) lives in global
memory between launches. kd_down descends to a leaf, intersect tests that leaf, kd_up pops
the stack (or restarts from the root) or retires the ray; the host relaunches the three
until no ray is active. The three kd algorithms are one family here: the stack has
`stack_depth` entries (32 for local-stack: never overflows; the short-stack depth; 0 for
kd-restart), a push onto a full stack drops the deepest entry, and an empty stack after a
drop means restart at the current leaf's t_far. `ropes` (Popov et al. 2007) has its own
pair: kd_down descends from the rope's target and takes t_far and the exit face from the
leaf's box, kd_up follows the exit face's rope or retires the ray; no stack.
"""
from __future__ import annotations

import functools
from dataclasses import dataclass

import warp as wp

from ..errors import check_params
from ..traversal.common import (KdAccel, LEAF, NO_RANGE, STACK_SIZE, Side, fetch_node, make_side, plane_children, ray_box,
                                safe_inv, watertight_setup)
from ..traversal.kd_restart import restart_descend
from ..traversal.leaf import HANDLERS
from ..traversal.ropes import rope_step
from .registry import Layout, register
from .split import finish_rays, staged_frame

DOWN, INTERSECT, UP, DONE = 0, 1, 2, 3


@dataclass(frozen=True)
class MultipassParams:
    check_every: int = 4  # launches of the three kernels between host checks of the active count

    @classmethod
    def from_params(cls, d: dict) -> "MultipassParams":
        d = check_params(cls, d)
        p = cls(int(d.pop("check_every", cls.check_every)))
        if p.check_every < 1:
            raise ValueError("check_every must be >= 1")
        return p


@wp.struct
class RayState:
    phase: wp.array(dtype=wp.int32)
    node: wp.array(dtype=wp.int32)
    t_near: wp.array(dtype=wp.float32)
    t_far: wp.array(dtype=wp.float32)
    t_end: wp.array(dtype=wp.float32)
    best_t: wp.array(dtype=wp.float32)
    best_prim: wp.array(dtype=wp.int32)
    count: wp.array(dtype=wp.int32)     # entries on the stack
    dropped: wp.array(dtype=wp.int32)   # a push fell off: an empty stack means restart
    face: wp.array(dtype=wp.int32)      # ropes: the current leaf's exit face (count: leaves visited)
    st_node: wp.array2d(dtype=wp.int32)
    st_near: wp.array2d(dtype=wp.float32)
    st_far: wp.array2d(dtype=wp.float32)


def alloc_state(n: int, depth: int, dev) -> RayState:
    s = RayState()
    for name, dt in (("phase", wp.int32), ("node", wp.int32), ("t_near", wp.float32), ("t_far", wp.float32),
                     ("t_end", wp.float32), ("best_t", wp.float32), ("best_prim", wp.int32),
                     ("count", wp.int32), ("dropped", wp.int32), ("face", wp.int32)):
        setattr(s, name, wp.empty(n, dtype=dt, device=dev))
    k = max(depth, 1)
    s.st_node = wp.empty((n, k), dtype=wp.int32, device=dev)
    s.st_near = wp.empty((n, k), dtype=wp.float32, device=dev)
    s.st_far = wp.empty((n, k), dtype=wp.float32, device=dev)
    return s


@wp.kernel
def mp_init(accel: KdAccel, s: RayState, o: wp.array(dtype=wp.vec3), d: wp.array(dtype=wp.vec3),
            t_max: wp.array(dtype=wp.float32)):
    i = wp.tid()
    s.best_t[i] = t_max[i]
    s.best_prim[i] = -1
    s.count[i] = 0
    s.dropped[i] = 0
    s.node[i] = 0
    dd = d[i]
    span = ray_box(o[i], wp.vec3(safe_inv(dd[0]), safe_inv(dd[1]), safe_inv(dd[2])), accel.lo, accel.hi, 0.0, t_max[i])
    s.t_near[i] = span[0]
    s.t_far[i] = span[1]
    s.t_end[i] = span[1]
    s.phase[i] = wp.where(span[0] <= span[1] and t_max[i] > 0.0, DOWN, DONE)


@functools.cache
def down_kernel(depth: int):
    @wp.kernel(module="unique")
    def kd_down(accel: KdAccel, s: RayState, o: wp.array(dtype=wp.vec3), d: wp.array(dtype=wp.vec3)):
        i = wp.tid()
        if s.phase[i] != DOWN:
            return
        oo = o[i]
        dd = d[i]
        inv_d = wp.vec3(safe_inv(dd[0]), safe_inv(dd[1]), safe_inv(dd[2]))
        node = s.node[i]
        t_near = s.t_near[i]
        t_far = s.t_far[i]
        count = s.count[i]
        if wp.static(depth == 0):
            # kd-restart: every descent starts at the root (node is 0 here); a crossed plane
            # shortens t_far, and the far side is dropped until the restart.
            node, t_exit, steps = restart_descend(accel, oo, dd, inv_d, t_near, t_far)
            if t_exit < t_far:
                s.dropped[i] = 1
            t_far = t_exit
        else:
            info, split = fetch_node(accel, node)
            while (info & 3) != LEAF:
                t_split, first, second = plane_children(info, split, oo, dd, inv_d)
                if t_split > t_far or t_split <= 0.0:
                    node = first
                elif t_split < t_near:
                    node = second
                else:
                    if count == wp.static(depth):
                        # Full: drop the deepest (oldest) entry, shift the rest down.
                        for k in range(wp.static(depth) - 1):
                            s.st_node[i, k] = s.st_node[i, k + 1]
                            s.st_near[i, k] = s.st_near[i, k + 1]
                            s.st_far[i, k] = s.st_far[i, k + 1]
                        count -= 1
                        s.dropped[i] = 1
                    s.st_node[i, count] = second
                    s.st_near[i, count] = t_split
                    s.st_far[i, count] = t_far
                    count += 1
                    node = first
                    t_far = t_split
                info, split = fetch_node(accel, node)
        s.node[i] = node
        s.t_far[i] = t_far
        s.count[i] = count
        s.phase[i] = INTERSECT
    return kd_down


@functools.cache
def intersect_kernel(any_hit: bool):
    handle = HANDLERS["any" if any_hit else "closest"]

    @wp.kernel(module="unique")
    def mp_intersect(accel: KdAccel, side: Side, s: RayState, o: wp.array(dtype=wp.vec3), d: wp.array(dtype=wp.vec3)):
        i = wp.tid()
        if s.phase[i] != INTERSECT:
            return
        wray = watertight_setup(o[i], d[i])
        leaf = accel.node_info[s.node[i]] >> 2
        bt = s.best_t[i]
        bp = s.best_prim[i]
        bt, bp, finished, tested = handle(accel, side, i, wray, leaf, NO_RANGE, s.t_near[i], s.t_far[i], bt, bt, bp)
        s.best_t[i] = bt
        s.best_prim[i] = bp
        s.phase[i] = wp.where(finished, DONE, UP)
    return mp_intersect


@wp.kernel
def kd_up(s: RayState, active: wp.array(dtype=wp.int32)):
    i = wp.tid()
    if s.phase[i] != UP:
        return
    count = s.count[i]
    bt = s.best_t[i]
    phase = int(DOWN)
    if count > 0:
        count -= 1
        s.node[i] = s.st_node[i, count]
        s.t_near[i] = s.st_near[i, count]
        s.t_far[i] = wp.min(s.st_far[i, count], bt)
        s.count[i] = count
        if s.t_near[i] > s.t_far[i]:
            phase = DONE
    elif s.dropped[i] != 0 and s.t_far[i] < wp.min(s.t_end[i], bt):
        # Restart from the root at the end of the current leaf.
        s.t_near[i] = s.t_far[i]
        s.t_far[i] = s.t_end[i]
        s.node[i] = 0
        s.dropped[i] = 0
    else:
        phase = DONE
    s.phase[i] = phase
    if phase == DOWN:
        wp.atomic_add(active, 0, 1)


@wp.kernel
def ropes_down(accel: KdAccel, s: RayState, o: wp.array(dtype=wp.vec3), d: wp.array(dtype=wp.vec3)):
    """Ropes: from s.node (the root or a rope's target) to the leaf holding the segment at
    t_near; its t_far and exit face come from the leaf's box."""
    i = wp.tid()
    if s.phase[i] != DOWN:
        return
    dd = d[i]
    inv_d = wp.vec3(safe_inv(dd[0]), safe_inv(dd[1]), safe_inv(dd[2]))
    node, leaf, _refs, t_far, face, steps = rope_step(accel, s.node[i], o[i], dd, inv_d, s.t_near[i], s.t_end[i])
    s.node[i] = node
    s.t_far[i] = t_far
    s.face[i] = face
    s.phase[i] = INTERSECT


@wp.kernel
def ropes_up(accel: KdAccel, s: RayState, active: wp.array(dtype=wp.int32)):
    """Ropes: follow the exit face's rope, or retire the ray (its segment ends in this leaf
    or before it, the scene box, or more leaves than the tree has: a step cap that only a
    bug can reach). count holds the leaves visited."""
    i = wp.tid()
    if s.phase[i] != UP:
        return
    face = s.face[i]
    visits = s.count[i] + 1
    s.count[i] = visits
    phase = int(DONE)
    if face >= 0 and s.t_far[i] <= s.best_t[i] and visits < accel.leaf_begin.shape[0]:
        nxt = accel.ropes[6 * (accel.node_info[s.node[i]] >> 2) + face]
        if nxt >= 0:
            s.node[i] = nxt
            s.t_near[i] = s.t_far[i]
            phase = DOWN
    s.phase[i] = phase
    if phase == DOWN:
        wp.atomic_add(active, 0, 1)


class Multipass(Layout):
    name = "multipass"
    Params = MultipassParams

    @staticmethod
    def depth(tracer) -> int:
        s = tracer.strategy
        return {"local-stack": STACK_SIZE, "kd-restart": 0, "ropes": 0}.get(s.name,
                                                                        getattr(s.params, "depth", STACK_SIZE))

    @staticmethod
    def walk_kernels(tracer):
        """(kd_down, kd_up, kd_up's first inputs) of the tracer's algorithm."""
        if tracer.strategy.name == "ropes":
            return ropes_down, ropes_up, [tracer.accel]
        return down_kernel(Multipass.depth(tracer)), kd_up, []

    def kernels(self, tracer, ray_type: str, stats: bool = False):
        down, up, _ = self.walk_kernels(tracer)
        ks = [mp_init, down, intersect_kernel(False), up]
        if ray_type == "primary+shadow":
            ks.append(intersect_kernel(True))
        return ks

    def trace(self, tracer, o, d, t_max, kind: str, timer, stats: bool = False, side=None):
        dev = tracer.device
        n = o.shape[0]
        depth = self.depth(tracer)
        s = alloc_state(n, depth, dev)
        active = wp.zeros(1, dtype=wp.int32, device=dev)
        kd, up, up_inputs = self.walk_kernels(tracer)
        ki = intersect_kernel(kind == "any")
        side = make_side(1, False, 0, dev)
        wp.launch(mp_init, n, inputs=[tracer.accel, s, o, d, t_max], device=dev)
        it = 0
        while True:
            if it % self.params.check_every == 0:
                active.zero_()
            with timer.stage("traversal"):
                wp.launch(kd, n, inputs=[tracer.accel, s, o, d], device=dev)
            with timer.stage("intersection"):
                wp.launch(ki, n, inputs=[tracer.accel, side, s, o, d], device=dev)
            with timer.stage("traversal"):
                wp.launch(up, n, inputs=[*up_inputs, s, active], device=dev)
            it += 1
            if it % self.params.check_every == 0 and int(active.numpy()[0]) == 0:
                break
        wp.launch(finish_rays, n, inputs=[s.best_t, s.best_prim], device=dev)
        return s.best_t, s.best_prim

    def frame(self, tracer, ray_type: str, timer, stats: bool = False, buffers=None):
        return staged_frame(self, tracer, ray_type, timer, buffers)


register(Multipass)
