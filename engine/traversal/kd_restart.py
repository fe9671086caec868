"""`kd-restart`: stackless kd-tree traversal that restarts from the root (Foley & Sugerman 2005).

Each descent finds the leaf containing the ray segment starting at t_min and the t_max
where the ray leaves it; after the leaf, t_min advances to that t_max and the walk
restarts at the root. No stack, at the price of re-walking the upper levels.
"""
from __future__ import annotations

import functools

import warp as wp

from .common import (KdAccel, LEAF, NO_RANGE, NoParams, Side, ray_span, write_counters,
                     fetch_node, plane_children, watertight_setup)
from .registry import TraversalStrategy, register


class KdRestartParams(NoParams):
    pass


@functools.cache
def make_restart_descend(fetch_node):
    @wp.func
    def restart_descend(accel: KdAccel, o: wp.vec3, d: wp.vec3, inv_d: wp.vec3, t_min: float, t_max: float):
        """From the root to the leaf holding the segment that starts at t_min; -> (node, t_exit, steps)."""
        node = int(0)
        t_exit = t_max
        steps = int(0)
        info, split = fetch_node(accel, node)
        while (info & 3) != LEAF:
            steps += 1
            t_split, first, second = plane_children(info, split, o, d, inv_d)
            # A plane at or behind the origin (t_split <= 0) is never crossed: stay on the origin's
            # side, which plane_children picks by the direction when the origin lies in the plane
            # (as every other walk does; `< 0` sent shadow rays that start on a split plane into
            # the cell behind them).
            if t_split >= t_exit or t_split <= 0.0:
                node = first
            elif t_split <= t_min:
                node = second
            else:
                node = first
                t_exit = t_split
            info, split = fetch_node(accel, node)
        return node, t_exit, steps
    return restart_descend


restart_descend = make_restart_descend(fetch_node)


def make_walk(handle, stats: bool, fetch_node=fetch_node):
    restart_descend = make_restart_descend(fetch_node)

    @wp.func
    def walk(accel: KdAccel, side: Side, ray: int, o: wp.vec3, d: wp.vec3, t_min: float, t_max: float):
        best_t = t_max
        best_prim = int(-1)
        inv_d, t_near, t_end = ray_span(accel, o, d, t_min, t_max)
        if t_near > t_end:
            return best_t, best_prim
        wray = watertight_setup(o, d)
        n_nodes = int(0)
        n_leaves = int(0)
        n_tris = int(0)
        n_restarts = int(-1)
        while True:
            node, t_far, steps = restart_descend(accel, o, d, inv_d, t_near, t_end)
            leaf = accel.node_info[node] >> 2
            best_t, best_prim, done, tested = handle(accel, side, ray, wray, leaf, NO_RANGE, t_near, t_far, t_max,
                                                     best_t, best_prim)
            if wp.static(stats):
                n_nodes += steps
                n_leaves += 1
                n_tris += tested
                n_restarts += 1
            if done or t_far >= wp.min(t_end, best_t):
                break
            t_near = t_far
        if wp.static(stats):
            write_counters(side, ray, n_nodes, n_leaves, n_tris, wp.max(n_restarts, 0), 0, 0)
        return best_t, best_prim

    return walk


class KdRestart(TraversalStrategy):
    name = "kd-restart"
    Params = KdRestartParams

    def make_walk(self, handle, stats: bool, fetch_node=fetch_node, kind: str = ""):
        return make_walk(handle, stats, fetch_node)


register(KdRestart)
