"""`ropes`: stackless kd-tree traversal with ropes and per-leaf boxes (Popov, Günther, Seidel &
Slusallek 2007, "Stackless KD-Tree Traversal for High Performance GPU Ray Tracing").

Each leaf stores its box and, per face, a rope to the node on the other side of it
(engine/accel/ropes.py). The ray leaves a leaf through the face where its box slab ends
first, follows that face's rope and descends from the rope's target to the next leaf: no
stack and no restart from the root. The descent compares t values, never the coordinates
of the point o + t d, so every plane is resolved by the same float expression
(plane - o) * inv_d as in the other walks, with local-stack's tie rules. A ray through an
edge or corner leaves by one of the tied faces and makes zero-length steps through the
neighbours, which local-stack visits too. A rope's target lies across the face, and the
plane between the two leaves splits their lowest common ancestor with the ray's origin on
the side it leaves, so every step goes on in front-to-back order: no leaf twice, no cycle.
Because a walk can go on from any leaf, it need not begin at the root: `origin_leaf` starts
rays from inside the camera's leaf there, and `light_leaf` walks shadow segments that end in
the point light's leaf backwards from there (RopesParams).
"""
from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np
import warp as wp

from ..errors import check_bool, check_params
from .common import (LEAF_BOX_FETCH, KdAccel, LEAF, Side, fetch_node, pick, plane_children, ray_span,
                     entry_leaf, split_distance, start_node, strictly_inside, watertight_setup,
                     write_counters)
from .registry import TraversalStrategy, register


END_MARGIN = wp.constant(1.0 - 1.0e-6)  # light_leaf: the share of a backwards segment walked (8 ulps short)


@dataclass(frozen=True)
class RopesParams:
    # Load the exit face's rope before the leaf's triangles are tested, not after: its latency
    # then overlaps the tests instead of adding to each step (a rope the walk then does not
    # follow, because of a hit or the segment's end, is a wasted 4-byte load).
    prefetch: bool = False
    # Start rays whose origin lies strictly inside the camera's leaf in that leaf instead of at
    # the root, as rope trees allow (Havran, Bittner & Zara 1998, "Ray Tracing with Rope
    # Trees"): a pinhole camera's rays skip the whole first descent, the same two dozen node
    # steps for every ray.
    origin_leaf: bool = False
    # Any-hit segments (shadow rays) that end strictly inside the point light's leaf are walked
    # from that end backwards (visibility is symmetric), so they too start in one leaf for every
    # ray and skip the first descent. Not the same ray, so the rows are validated by the peers'
    # rule (a triangle within rounding of a segment's end can count on one side only).
    light_leaf: bool = False

    @classmethod
    def from_params(cls, d: dict) -> "RopesParams":
        d = check_params(cls, d)
        return cls(*(check_bool(k, d.pop(k, getattr(cls, k))) for k in ("prefetch", "origin_leaf", "light_leaf")))


@wp.func
def leaf_exit(accel: KdAccel, lo: wp.vec3, hi: wp.vec3, o: wp.vec3, inv_d: wp.vec3):
    """-> (t, face): where the ray leaves the leaf's box, through the slab side it heads for
    (face 2a + 1 for +a); NaN (a ray lying in the plane) never counts. Ties (an edge or a
    corner): x, then y, then z, but a face inside the scene before one on the scene box, so
    that a ray leaving the scene through an edge still steps through the zero-length cells
    at its end, as local-stack visits them."""
    t = float(wp.inf)
    face = int(-1)
    outer = bool(True)
    for a in range(3):
        inv = pick(inv_d, a)
        up = inv > 0.0
        plane = wp.where(up, pick(hi, a), pick(lo, a))
        ta = split_distance(plane, pick(o, a), inv)
        on_box = plane == wp.where(up, pick(accel.hi, a), pick(accel.lo, a))
        if ta < t or (ta == t and outer and not on_box):
            t = ta
            face = 2 * a + wp.where(up, 1, 0)
            outer = on_box
    return t, face


@functools.cache
def make_rope_step(fetch_node):
    """rope_descend and rope_step reading nodes with `fetch_node` (and leaf boxes the same way)."""
    fetch_leaf_box = LEAF_BOX_FETCH[fetch_node]

    @wp.func
    def rope_descend(accel: KdAccel, node: int, o: wp.vec3, d: wp.vec3, inv_d: wp.vec3, t_min: float, t_max: float):
        """From `node` (the root or a rope's target) to the leaf holding the segment that starts
        at t_min; -> (node, leaf, refs, t_exit, steps). restart_descend from a given node, with local-stack's
        tie rules: a plane at t_min leads into the side before it (a zero-length cell, which
        local-stack visits too: it may list a triangle hit a rounding error before t_min), and a
        plane through the origin (t = +-0) into the side the ray heads for."""
        t_exit = t_max
        steps = int(0)
        info, split = fetch_node(accel, node)
        while (info & 3) != LEAF:
            steps += 1
            t_split, first, second = plane_children(info, split, o, d, inv_d)
            if t_split > t_exit or t_split <= 0.0:
                node = first
            elif t_split < t_min:
                node = second
            else:
                node = first
                t_exit = t_split
            info, split = fetch_node(accel, node)
        return node, info >> 2, wp.cast(split, wp.int32), t_exit, steps

    @wp.func
    def rope_step(accel: KdAccel, node: int, o: wp.vec3, d: wp.vec3, inv_d: wp.vec3, t_near: float, t_end: float):
        """One leaf of the walk, from `node` at t_near: -> (node, leaf, refs, t_far, face, steps); face is the
        exit face whose rope leads on, or -1 where the segment ends inside the leaf. A face at
        exactly t_end still leads on (into zero-length cells, as local-stack visits them)."""
        node, leaf, refs, t_exit, steps = rope_descend(accel, node, o, d, inv_d, t_near, t_end)
        lo, hi = fetch_leaf_box(accel, leaf)
        t_box, face = leaf_exit(accel, lo, hi, o, inv_d)
        if t_box > t_end:
            face = -1
        return node, leaf, refs, wp.max(t_near, wp.min(t_box, t_exit)), face, steps
    return rope_step


rope_step = make_rope_step(fetch_node)


def make_walk(handle, stats: bool, fetch_node=fetch_node, prefetch: bool = False, origin_leaf: bool = False,
              light_leaf: bool = False):
    """light_leaf: only for the any-hit handler (the caller's choice: the split layout's recording
    walk must keep the ray's own direction)."""
    rope_step = make_rope_step(fetch_node)

    @wp.func
    def walk(accel: KdAccel, side: Side, ray: int, o_in: wp.vec3, d_in: wp.vec3, t_min_in: float, t_max_in: float):
        o = o_in
        d = d_in
        t_min = t_min_in
        t_max = t_max_in
        node = int(0)
        backwards = bool(False)
        if wp.static(light_leaf):
            end = o_in + d_in * t_max_in
            if accel.light_node >= 0 and strictly_inside(end, accel.light_lo, accel.light_hi):
                o = end
                d = -d_in
                t_min = 0.0
                # stop a few ulps short of the ray's origin: o + d t_max carries rounding, and a
                # surface within it behind the origin (a shadow ray leaving a concave corner)
                # must not count, as it does not for the ray as given (t > 0)
                t_max = (t_max_in - t_min_in) * END_MARGIN
                node = accel.light_node
                backwards = True
        if wp.static(origin_leaf):
            if not backwards:
                node = start_node(accel, o)
        best_t = t_max
        best_prim = int(-1)
        inv_d, t_near, t_end = ray_span(accel, o, d, t_min, t_max)
        if t_near > t_end:
            return t_max_in, best_prim
        wray = watertight_setup(o, d)
        n_nodes = int(0)
        n_leaves = int(0)
        n_tris = int(0)
        capped = int(1)
        # Each rope step moves on in front-to-back order, so a ray meets each leaf at most
        # once: more steps than leaves can only be a bug, and must not hang the kernel.
        for _step in range(accel.leaf_begin.shape[0]):
            node, leaf, refs, t_far, face, steps = rope_step(accel, node, o, d, inv_d, t_near, t_end)
            rope = int(-1)
            if wp.static(prefetch):
                rope = accel.ropes[6 * leaf + wp.max(face, 0)]
            best_t, best_prim, done, tested = handle(accel, side, ray, wray, leaf, refs, t_near, t_far, t_max, best_t,
                                                     best_prim)
            if wp.static(stats):
                n_nodes += steps
                n_leaves += 1
                n_tris += tested
            if done or face < 0 or t_far > best_t:
                capped = 0
                break
            if wp.static(prefetch):
                node = rope
            else:
                node = accel.ropes[6 * leaf + face]
            if node < 0:  # the scene box
                capped = 0
                break
            t_near = t_far
        if wp.static(stats):
            # overflows: rays cut off by the step cap (always 0 unless the ropes are wrong)
            write_counters(side, ray, n_nodes, n_leaves, n_tris, 0, capped, 0)
        if wp.static(light_leaf):
            if backwards:  # t along the ray as given
                if best_prim >= 0:
                    best_t = t_max_in - best_t
                else:
                    best_t = t_max_in
        return best_t, best_prim

    return walk


def upload_ropes(tree, accel: KdAccel, device) -> KdAccel:
    """Fill KdAccel.ropes (6 per leaf) and KdAccel.leaf_box (lo, hi per leaf)."""
    from ..accel.ropes import build_ropes
    ropes = build_ropes(tree)
    boxes = np.ascontiguousarray(tree.leaf_bounds, np.float32).reshape(-1, 3)
    accel.ropes = wp.array(ropes.reshape(-1), dtype=wp.int32, device=device)
    accel.leaf_box = wp.array(boxes, dtype=wp.vec3, device=device)
    return accel


class Ropes(TraversalStrategy):
    name = "ropes"
    Params = RopesParams

    @property
    def exact_any_hit(self) -> bool:
        return not self.params.light_leaf

    def make_walk(self, handle, stats: bool, fetch_node=fetch_node, kind: str = ""):
        return make_walk(handle, stats, fetch_node, self.params.prefetch, self.params.origin_leaf,
                         self.params.light_leaf and kind == "any")

    def prepare_tree(self, tree, accel: KdAccel, device, scene=None):
        accel = upload_ropes(tree, accel, device)
        if scene is not None:
            if self.params.origin_leaf:
                accel.origin_node, accel.origin_lo, accel.origin_hi = entry_leaf(tree, scene.camera.origin)
            if self.params.light_leaf and len(scene.point_pos):
                accel.light_node, accel.light_lo, accel.light_hi = entry_leaf(tree, scene.point_pos[0])
        return accel


register(Ropes)
