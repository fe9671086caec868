"""`short-stack`: a small stack kept in registers, restart on underflow (Horn et al. 2007).

The stack is a shift register of `depth` entries indexed only by compile-time constants,
so it can live in registers (a run-time index would force local memory). A push onto a
full stack drops the oldest (deepest-pending) entry; popping an empty stack after a drop
restarts at t_min = the current leaf's t_far. With `push_down` (Horn et al.'s push-down and
short stack; the default), the restart goes through the ordinary descent, which pushes far
children again, from the deepest node known to hold the whole rest of the ray (the last
node the ray entered with an empty stack, crossing no plane); without it, the restart is
kd-restart's own descent from the root, which pushes nothing, so every later leaf costs a
walk from the root.
"""
from __future__ import annotations

from dataclasses import dataclass

import warp as wp

from ..errors import check_bool, check_params
from .common import KdAccel, LEAF, Side, fetch_node, plane_children, ray_span, watertight_setup, write_counters
from .kd_restart import make_restart_descend
from .registry import TraversalStrategy, register

MAX_DEPTH = 16


@dataclass(frozen=True)
class ShortStackParams:
    depth: int = 3          # Horn et al. found 3 to 8 entries enough
    push_down: bool = True  # restart from the push-down node through the pushing descent

    @classmethod
    def from_params(cls, d: dict) -> "ShortStackParams":
        d = check_params(cls, d)
        depth = int(d.pop("depth", cls.depth))
        push = check_bool("push_down", d.pop("push_down", cls.push_down))
        if not 1 <= depth <= MAX_DEPTH:
            raise ValueError(f"depth must be in 1..{MAX_DEPTH} (got {depth})")
        return cls(depth, push)


def make_walk(handle, stats: bool, depth: int, push_down: bool = True, fetch_node=fetch_node):
    vec_i = wp.types.vector(length=depth, dtype=wp.int32)
    vec_f = wp.types.vector(length=depth, dtype=wp.float32)
    K = depth
    restart_descend = make_restart_descend(fetch_node)

    @wp.func
    def walk(accel: KdAccel, side: Side, ray: int, o: wp.vec3, d: wp.vec3, t_min: float, t_max: float):
        best_t = t_max
        best_prim = int(-1)
        inv_d, t_near, t_end = ray_span(accel, o, d, t_min, t_max)
        if t_near > t_end:
            return best_t, best_prim
        wray = watertight_setup(o, d)
        # Entry 0 is the top of the stack.
        st_node = vec_i()
        st_near = vec_f()
        st_far = vec_f()
        count = int(0)
        node = int(0)
        t_far = t_end
        root = int(0)             # push-down: the restart node
        restarting = bool(False)  # descending again after an underflow
        n_nodes = int(0)
        n_leaves = int(0)
        n_tris = int(0)
        n_restarts = int(0)
        n_overflows = int(0)
        max_count = int(0)
        while True:
            info, split = fetch_node(accel, node)
            while (info & 3) != LEAF:
                if wp.static(stats):
                    n_nodes += 1
                t_split, first, second = plane_children(info, split, o, d, inv_d)
                if t_split > t_far or t_split <= 0.0:
                    node = first
                    if wp.static(push_down):
                        if count == 0 and t_far >= t_end:
                            root = node
                elif t_split < t_near or (restarting and t_split == t_near):
                    # (a restart at a plane goes on beyond it, as kd-restart's descent does)
                    node = second
                    if wp.static(push_down):
                        if count == 0 and t_far >= t_end:
                            root = node
                else:
                    # Push: shift down (the deepest entry falls off when full).
                    for k in range(wp.static(K - 1)):
                        j = wp.static(K - 1) - k
                        st_node[j] = st_node[j - 1]
                        st_near[j] = st_near[j - 1]
                        st_far[j] = st_far[j - 1]
                    st_node[0] = second
                    st_near[0] = t_split
                    st_far[0] = t_far
                    if count == K:
                        if wp.static(stats):
                            n_overflows += 1
                    else:
                        count += 1
                    if wp.static(stats):
                        max_count = wp.max(max_count, count)
                    node = first
                    t_far = t_split
                info, split = fetch_node(accel, node)
            leaf = info >> 2
            restarting = False
            best_t, best_prim, done, tested = handle(accel, side, ray, wray, leaf, wp.cast(split, wp.int32), t_near,
                                                     t_far, t_max, best_t, best_prim)
            if wp.static(stats):
                n_leaves += 1
                n_tris += tested
            if done or t_far >= wp.min(t_end, best_t):
                break
            if count > 0:
                node = st_node[0]
                t_near = st_near[0]
                t_far = wp.min(st_far[0], best_t)
                for k in range(wp.static(K - 1)):
                    st_node[k] = st_node[k + 1]
                    st_near[k] = st_near[k + 1]
                    st_far[k] = st_far[k + 1]
                count -= 1
                if t_near > t_far:
                    break
            else:
                # Underflow: restart at the end of this leaf.
                t_near = t_far
                if wp.static(stats):
                    n_restarts += 1
                if wp.static(push_down):
                    node = root
                    t_far = t_end
                    restarting = True
                else:
                    node, t_far, steps = restart_descend(accel, o, d, inv_d, t_near, t_end)
                    if wp.static(stats):
                        n_nodes += steps
        if wp.static(stats):
            write_counters(side, ray, n_nodes, n_leaves, n_tris, n_restarts, n_overflows, max_count)
        return best_t, best_prim

    return walk


class ShortStack(TraversalStrategy):
    name = "short-stack"
    Params = ShortStackParams
    # Scalar loads: with vector loads it measured slower on an H100 (closest hits, cb6999e:
    # chairs-1024 -24%, Conference and Sponza -1%; reports/traversal, reports/traversal-scenes).
    vector_loads_default = False

    def make_walk(self, handle, stats: bool, fetch_node=fetch_node, kind: str = ""):
        return make_walk(handle, stats, self.params.depth, self.params.push_down, fetch_node)


register(ShortStack)
