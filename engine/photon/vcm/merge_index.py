"""The light vertices of a pass indexed for merging: the paper's kd-cells, or Warp's hash grid.

`kd-cells` (the default: --photon-index, as for the photon maps) sorts the pass's light
vertices into the cells of the geometry's kd-tree leaves (engine/photon/index/kd_cells.py's
layout at the merging radius, with its cell_factor and cut_factor); a merge descends to the
leaves that overlap its box and visits the cells inside it, as a photon gather does. `hashgrid`:
wp.HashGrid over the vertices. Both are rebuilt every pass over the compacted vertices, and
both walk a merge's candidates through `for_each` functions that call the caller's visit on
each candidate's light-vertex slot (its context a struct of the caller's).
"""
from __future__ import annotations

import functools

import warp as wp

from ...traversal.common import LEAF, stack_int
from ..bsdf import Surfaces
from ..index.base import MapSpec
from ..index.kd_cells import KdCells, KdCellsIndex, cell_coord, leaf_of
from ..record import ALL_CLASSES

HASH_DIM = 128  # wp.HashGrid cells per axis (hashed: any scene size)
MERGE_INDEXES = ("kd-cells", "hashgrid")


@wp.kernel
def cell_keys(cells: KdCells, pos: wp.array(dtype=wp.vec3), keys: wp.array(dtype=wp.int32),
              vals: wp.array(dtype=wp.int32)):
    """Vertex i -> its cell's key (counted), and its sort value: i."""
    i = wp.tid()
    p = pos[i]
    leaf = leaf_of(cells, p)
    lo = cells.leaf_lo[leaf]
    sc = cells.leaf_scale[leaf]
    dm = cells.leaf_dims[leaf]
    key = cells.leaf_base[leaf] + (cell_coord(lo[2], sc[2], dm[2], p[2]) * dm[1]
                                   + cell_coord(lo[1], sc[1], dm[1], p[1])) * dm[0] + cell_coord(lo[0], sc[0], dm[0], p[0])
    keys[i] = key
    vals[i] = i
    wp.atomic_add(cells.cell_count, key, 1)


@wp.kernel
def slots_in_order(vals: wp.array(dtype=wp.int32), merge_slot: wp.array(dtype=wp.int32),
                   sorted_slot: wp.array(dtype=wp.int32)):
    k = wp.tid()
    sorted_slot[k] = merge_slot[vals[k]]


@wp.struct
class MergeCtx:
    """A camera vertex as a merge sees it (engine/photon/vcm/kernels.py's merge_visit)."""
    sf: Surfaces
    p: wp.vec3
    fs: wp.vec3
    ft: wp.vec3
    n: wp.vec3
    zs: float
    mat: int
    kind: int
    alb: wp.vec3
    uv: wp.vec2                       # texture coordinates (textured BSDF parameters)
    wi: wp.vec3                       # towards the previous camera vertex, local
    m: wp.vec3                        # its MIS quantities
    r2: float
    length: int
    max_len: int
    vc_weight: float
    power: int
    lv_pos: wp.array(dtype=wp.vec3)
    lv_thr: wp.array(dtype=wp.vec3)
    lv_wi: wp.array(dtype=wp.vec3)
    lv_mis: wp.array(dtype=wp.vec3)
    lv_len: wp.array(dtype=wp.int32)


@functools.cache
def for_each_funcs(visit):
    """(kd_cells_for_each, hashgrid_for_each): the sum of visit(ctx, slot) over the candidates of
    the query ball (x, radius) in either index."""
    @wp.func
    def kd_cells_for_each(cells: KdCells, slots: wp.array(dtype=wp.int32), x: wp.vec3, radius: float,
                          ctx: MergeCtx) -> wp.vec3:
        pad = radius * 1.0001  # the box a hair larger than the ball: nothing lost to rounding
        qlo = x - wp.vec3(pad)
        qhi = x + wp.vec3(pad)
        total = wp.vec3(0.0)
        stack = stack_int()
        sp = int(0)
        node = int(0)
        while True:
            info = cells.node_info[node]
            if (info & 3) != LEAF:
                axis = info & 3
                child = info >> 2
                split = cells.node_split[node]
                go_lo = qlo[axis] < split
                go_hi = qhi[axis] >= split
                if go_lo and go_hi:
                    stack[sp] = child + 1
                    sp += 1
                    node = child
                elif go_lo:
                    node = child
                else:
                    node = child + 1
                continue
            leaf = info >> 2
            lo = cells.leaf_lo[leaf]
            sc = cells.leaf_scale[leaf]
            dm = cells.leaf_dims[leaf]
            base = cells.leaf_base[leaf]
            x0 = cell_coord(lo[0], sc[0], dm[0], qlo[0])
            x1 = cell_coord(lo[0], sc[0], dm[0], qhi[0])
            for cz in range(cell_coord(lo[2], sc[2], dm[2], qlo[2]), cell_coord(lo[2], sc[2], dm[2], qhi[2]) + 1):
                for cy in range(cell_coord(lo[1], sc[1], dm[1], qlo[1]), cell_coord(lo[1], sc[1], dm[1], qhi[1]) + 1):
                    row = base + (cz * dm[1] + cy) * dm[0]  # cells x0..x1 of a row: one run of the sorted list
                    for k in range(cells.cell_start[row + x0], cells.cell_start[row + x1 + 1]):
                        total += visit(ctx, slots[k])
            if sp == 0:
                break
            sp -= 1
            node = stack[sp]
        return total

    @wp.func
    def hashgrid_for_each(grid: wp.uint64, slots: wp.array(dtype=wp.int32), x: wp.vec3, radius: float,
                          ctx: MergeCtx) -> wp.vec3:
        total = wp.vec3(0.0)
        query = wp.hash_grid_query(grid, x, radius)
        qi = int(0)
        while wp.hash_grid_query_next(query, qi):
            total += visit(ctx, slots[qi])
        return total

    return kd_cells_for_each, hashgrid_for_each


class MergeIndex:
    """One device's index of a pass's light vertices (kind 'kd-cells' or 'hashgrid')."""

    def __init__(self, tracer, kind: str, cell_factor: float, cut_factor: float):
        self.kind = kind
        self.device = dev = tracer.device
        self.capacity = 0
        self.grid = wp.HashGrid(HASH_DIM, HASH_DIM, HASH_DIM, device=dev) if kind == "hashgrid" else None
        self.cells_index = KdCellsIndex(tracer, cell_factor, cut_factor) if kind == "kd-cells" else None
        self.cells = None
        self.slots = wp.zeros(1, dtype=wp.int32, device=dev)
        self.grid_id = 0
        if self.cells_index is not None:  # a layout before the first build: the kernels' argument
            self.cells_index.set_maps([MapSpec("merge", ALL_CLASSES, 1.0, 1.0)])
            self.cells = self.cells_index.cells

    def build(self, launch, pos: wp.array, merge_slot: wp.array, n: int, radius: float, base: float):
        """Index the first n vertices (positions pos, light-vertex slots merge_slot) at radius."""
        if self.kind == "hashgrid":
            self.grid.build(pos[:n], radius)
            self.grid_id, self.slots = self.grid.id, merge_slot
            return
        idx = self.cells_index
        idx.set_maps([MapSpec("merge", ALL_CLASSES, float(radius), float(base))])
        self.cells = idx.cells
        if n > self.capacity:
            self.keys = wp.empty(2 * n, dtype=wp.int32, device=self.device)  # radix_sort_pairs: 2n
            self.vals = wp.empty(2 * n, dtype=wp.int32, device=self.device)
            self.sorted = wp.empty(n, dtype=wp.int32, device=self.device)
            self.capacity = n
        idx.counts.zero_()
        launch(cell_keys, n, [self.cells, pos, self.keys, self.vals])
        end_bit = max(1, int(idx.num_keys + 1).bit_length())
        wp.utils.radix_sort_pairs(self.keys, self.vals, n, 0, end_bit)
        wp.utils.array_scan(idx.counts, idx.offsets, inclusive=False)
        launch(slots_in_order, n, [self.vals, merge_slot, self.sorted])
        self.slots = self.sorted

    def stats(self) -> dict:
        out = {"merge_index": self.kind}
        if self.cells_index is not None:
            out.update({f"merge_{k}": v for k, v in self.cells_index.stats().items()})
        return out


def dummy_cells(device) -> KdCells:
    """A KdCells argument for kernels compiled for the hash grid (never read)."""
    c = KdCells()
    z = wp.zeros(1, dtype=wp.int32, device=device)
    c.node_split = wp.zeros(1, dtype=wp.float32, device=device)
    c.node_info = z
    c.leaf_lo = wp.zeros(1, dtype=wp.vec3, device=device)
    c.leaf_scale = wp.zeros(1, dtype=wp.vec3, device=device)
    c.leaf_dims = wp.zeros(1, dtype=wp.vec3i, device=device)
    c.leaf_base = z
    c.num_cells = 0
    c.cell_start = z
    c.cell_count = z
    return c
