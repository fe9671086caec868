"""`local-stack`: the classic kd-tree traversal with a per-thread stack in local memory.

The paper's main algorithm (section 1): descend to a leaf, pushing the far child with
(t_split, t_far) whenever the ray crosses the split plane inside [t_near, t_far]; at a leaf,
hand over to the leaf handler; pop on the way back. The stack holds 32 entries, the
builder's automatic maximum depth, so it cannot overflow; a deeper tree (an explicit
kd max_depth above 32, for the stackless walks) is refused.

With `speculative` (Aila & Laine 2009's speculative traversal, for a kd-tree): a lane that
reaches its first leaf postpones it and goes on descending into the next stack entry
until no lane of its warp is still looking for a first leaf; then the postponed leaf and
the leaf (if any) it has reached since are intersected in ray order. The leaf phase then
runs with more lanes active, at the price of some descents that a hit in the postponed
leaf makes useless. The leaves visited and the answers are local-stack's.

With `shared_stack = N` (1..16), the first N entries of each thread's stack live in shared
memory instead (engine/traversal/native.py: slots interleaved by thread, so conflict-free), the
deeper ones in the local stack: the issue's "stack in shared memory", to set against the L1
traffic of the local stack on a given GPU. The multipass layout keeps its stacks in global
memory and ignores both options.
"""
from __future__ import annotations

from dataclasses import dataclass

import warp as wp

from ..errors import check_bool, check_params
from .common import (STACK_SIZE, KdAccel, LEAF, NO_RANGE, Side, ray_span, write_counters,
                     fetch_node, plane_children, stack_float, stack_int, watertight_setup)
from .native import SHARED_STACK_MAX, shared_stack, warp_any
from .registry import TraversalStrategy, register


@dataclass(frozen=True)
class LocalStackParams:
    speculative: bool = False  # postpone the first leaf while the warp still descends
    shared_stack: int = 0      # stack entries per thread in shared memory (0: all in local memory)

    @classmethod
    def from_params(cls, d: dict) -> "LocalStackParams":
        d = check_params(cls, d)
        spec = check_bool("speculative", d.pop("speculative", cls.speculative))
        n = d.pop("shared_stack", cls.shared_stack)
        if isinstance(n, bool) or not isinstance(n, (int, str)) or not str(n).strip().isdigit() \
                or not 0 <= int(n) <= SHARED_STACK_MAX:
            raise ValueError(f"shared_stack must be an entry count in 0..{SHARED_STACK_MAX} (got {n!r})")
        return cls(spec, int(n))


def make_walk(handle, stats: bool, fetch_node=fetch_node, shared: int = 0):
    """Build the traversal function for one leaf handler; `stats` compiles counters in;
    `shared`: stack entries per thread in shared memory."""
    sh_holds, sh_push, sh_pop = shared_stack(shared)

    @wp.func
    def walk(accel: KdAccel, side: Side, ray: int, o: wp.vec3, d: wp.vec3, t_min: float, t_max: float):
        best_t = t_max
        best_prim = int(-1)
        inv_d, t_near, t_far = ray_span(accel, o, d, t_min, t_max)
        if t_near > t_far:
            return best_t, best_prim
        wray = watertight_setup(o, d)
        # Entries are (far child, t_far); its t_near is the t_far of the leaf finished just
        # before the pop (the near subtree ends at the split plane), so it is not stored.
        st_node = stack_int()
        st_far = stack_float()
        sp = int(0)
        node = int(0)
        n_nodes = int(0)
        n_leaves = int(0)
        n_tris = int(0)
        max_sp = int(0)
        while True:
            info, split = fetch_node(accel, node)
            # Descend to a leaf.
            while (info & 3) != LEAF:
                if wp.static(stats):
                    n_nodes += 1
                t_split, first, second = plane_children(info, split, o, d, inv_d)
                if t_split > t_far or t_split <= 0.0:
                    node = first
                elif t_split < t_near:
                    node = second
                else:
                    if sh_holds(sp):
                        sh_push(sp, second, t_far)
                    else:
                        st_node[sp] = second
                        st_far[sp] = t_far
                    sp += 1
                    if wp.static(stats):
                        max_sp = wp.max(max_sp, sp)
                    node = first
                    t_far = t_split
                info, split = fetch_node(accel, node)
            leaf = info >> 2
            best_t, best_prim, done, tested = handle(accel, side, ray, wray, leaf, wp.cast(split, wp.int32), t_near,
                                                     t_far, t_max, best_t, best_prim)
            if wp.static(stats):
                n_leaves += 1
                n_tris += tested
            if done or sp == 0:
                break
            sp -= 1
            if sh_holds(sp):
                node, far = sh_pop(sp)
            else:
                node, far = st_node[sp], st_far[sp]
            t_near = t_far
            t_far = wp.min(far, best_t)
            if t_near > t_far:  # the rest of the stack lies beyond the hit found so far
                break
        if wp.static(stats):
            write_counters(side, ray, n_nodes, n_leaves, n_tris, 0, 0, max_sp)
        return best_t, best_prim

    return walk


def make_speculative_walk(handle, stats: bool, fetch_node=fetch_node, vote=warp_any, shared: int = 0):
    """make_walk with speculative descent; `vote(searching)`: is any lane of the warp still
    looking for its first leaf (native.warp_any; one lane on the CPU)."""
    sh_holds, sh_push, sh_pop = shared_stack(shared)

    @wp.func
    def walk(accel: KdAccel, side: Side, ray: int, o: wp.vec3, d: wp.vec3, t_min: float, t_max: float):
        best_t = t_max
        best_prim = int(-1)
        inv_d, t_near, t_far = ray_span(accel, o, d, t_min, t_max)
        if t_near > t_far:
            return best_t, best_prim
        wray = watertight_setup(o, d)
        st_node = stack_int()
        st_far = stack_float()
        sp = int(0)
        node = int(0)
        live = bool(True)     # (node, t_near, t_far) is a subtree still to walk
        p_leaf = int(-1)      # the postponed leaf and its segment
        p_near = float(0.0)
        p_far = float(0.0)
        n_nodes = int(0)
        n_leaves = int(0)
        n_tris = int(0)
        max_sp = int(0)
        info, split = fetch_node(accel, node)
        while True:
            # Descend; postpone the first leaf and go on with the next stack entry (its t_far
            # not yet cut by a hit in the postponed leaf), until no lane of the warp is still
            # looking for a first leaf. A lane at a second leaf waits there.
            while live and (info & 3) != LEAF:
                if wp.static(stats):
                    n_nodes += 1
                t_split, first, second = plane_children(info, split, o, d, inv_d)
                if t_split > t_far or t_split <= 0.0:
                    node = first
                elif t_split < t_near:
                    node = second
                else:
                    if sh_holds(sp):
                        sh_push(sp, second, t_far)
                    else:
                        st_node[sp] = second
                        st_far[sp] = t_far
                    sp += 1
                    if wp.static(stats):
                        max_sp = wp.max(max_sp, sp)
                    node = first
                    t_far = t_split
                info, split = fetch_node(accel, node)
                if (info & 3) == LEAF and p_leaf < 0:
                    p_leaf = info >> 2
                    p_near = t_near
                    p_far = t_far
                    if sp == 0:
                        live = False
                    else:
                        sp -= 1
                        t_near = t_far
                        if sh_holds(sp):
                            node, t_far = sh_pop(sp)
                        else:
                            node, t_far = st_node[sp], st_far[sp]
                        info, split = fetch_node(accel, node)
                if not vote(p_leaf < 0):
                    break
            # Intersect in ray order: the postponed leaf, then the current node while it is a
            # leaf (one call site, so that the leaf handler is inlined once).
            finished = bool(False)
            while True:
                leaf = int(-1)
                l_near = t_near
                l_far = t_far
                if p_leaf >= 0:
                    leaf = p_leaf
                    l_near = p_near
                    l_far = p_far
                elif live and (info & 3) == LEAF:
                    leaf = info >> 2
                else:
                    break  # back to the descent
                best_t, best_prim, done, tested = handle(accel, side, ray, wray, leaf, NO_RANGE, l_near, l_far, t_max,
                                                         best_t, best_prim)
                if wp.static(stats):
                    n_leaves += 1
                    n_tris += tested
                if done:
                    finished = True
                    break
                if p_leaf >= 0:
                    p_leaf = -1
                    t_far = wp.min(t_far, best_t)  # as local-stack's pop: what lies beyond the hit is skipped
                    if not live or t_near > t_far:
                        finished = True
                        break
                else:
                    if sp == 0:
                        finished = True
                        break
                    sp -= 1
                    if sh_holds(sp):
                        node, far = sh_pop(sp)
                    else:
                        node, far = st_node[sp], st_far[sp]
                    t_near = t_far
                    t_far = wp.min(far, best_t)
                    if t_near > t_far:  # the rest of the stack lies beyond the hit found so far
                        finished = True
                        break
                    info, split = fetch_node(accel, node)
            if finished:
                break
        if wp.static(stats):
            write_counters(side, ray, n_nodes, n_leaves, n_tris, 0, 0, max_sp)
        return best_t, best_prim

    return walk


class LocalStack(TraversalStrategy):
    name = "local-stack"
    Params = LocalStackParams

    def prepare_tree(self, tree, accel, device, scene=None):
        from ..accel.kdtree import tree_depth
        from ..errors import PhotonbenchError
        if (depth := tree_depth(tree)) > STACK_SIZE:
            raise PhotonbenchError(f"local-stack: the kd-tree is {depth} levels deep and the stack holds "
                                   f"{STACK_SIZE}: build it with max_depth <= {STACK_SIZE}")
        return accel

    def make_walk(self, handle, stats: bool, fetch_node=fetch_node, kind: str = ""):
        if self.params.speculative:
            return make_speculative_walk(handle, stats, fetch_node, shared=self.params.shared_stack)
        return make_walk(handle, stats, fetch_node, shared=self.params.shared_stack)


register(LocalStack)
