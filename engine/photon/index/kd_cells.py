"""kd-cells, the paper's photon index: the geometry's SAH kd-tree, leaves cut into cells.

The geometry's SAH kd-tree is reused, every leaf is cut into a
uniform grid of cells about cell_factor x r wide (built on the host once per geometry and
radius). Beyond the paper, cut_factor > 0 first merges every subtree whose box fits
in cut_factor cells into one grid leaf (index_leaves): a deep tree's leaves can be
far smaller than the radius. Each stored photon finds its grid leaf by descending
the tree on the device, then its cell; photons are sorted by cell (wp.utils.radix_sort_pairs), cell counts
come from a counting kernel and offsets from wp.utils.array_scan, and every SoA
array is permuted once. A gather descends to the leaves that overlap the query
box [x - r, x + r] (small stack) and visits the cells of each leaf inside the box.
"""
from __future__ import annotations

import math

import numpy as np
import warp as wp

from ...accel.kdtree import node_boxes
from ...traversal.common import LEAF, stack_int
from ..eye import VisiblePoints
from ..gather import gathered_power
from ..record import FLIGHT, STORED, photon_state, xyz
from .base import PhotonIndex, register

# kd-cells grid limits: cells per leaf axis, and in total (the index costs 8 bytes a cell).
CELLS_PER_AXIS_MAX = 1024
MAX_CELLS = 1 << 23


@wp.struct
class KdCells:
    node_split: wp.array(dtype=wp.float32)
    node_info: wp.array(dtype=wp.int32)
    leaf_lo: wp.array(dtype=wp.vec3)
    leaf_scale: wp.array(dtype=wp.vec3)   # cells per unit length, per axis (0 on a flat axis)
    leaf_dims: wp.array(dtype=wp.vec3i)
    leaf_base: wp.array(dtype=wp.int32)   # first cell of the leaf
    num_cells: int
    cell_start: wp.array(dtype=wp.int32)  # exclusive scan of cell_count
    cell_count: wp.array(dtype=wp.int32)


def index_leaves(tree, cut_size: float):
    """The grid leaves of the index: the kd-tree's nodes where a descent from the root stops,
    at a tree leaf or at the first node whose box is at most cut_size on every side (cut_size
    0: exactly the tree's leaves). A deep tree has leaves far smaller than the gather radius
    (Conference: ~1 mm against a 4 cm radius), and a gather would visit thousands of them;
    merging each small subtree into one grid keeps the tree (its upper levels locate photons
    and queries) and visits a few. Returns (node_info with every grid leaf marked as a leaf
    of its grid-leaf id, lo (G,3), hi (G,3))."""
    info = tree.node_info
    lo, hi, _ = node_boxes(tree)
    is_leaf = (info & 3) == LEAF
    small = (hi - lo).max(1) <= cut_size
    picked = []
    frontier = np.array([0])
    while frontier.size:
        stop = is_leaf[frontier] | small[frontier]
        picked.append(frontier[stop])
        c = info[frontier[~stop]] >> 2
        frontier = np.concatenate([c, c + 1])
    nodes = np.sort(np.concatenate(picked))
    out = info.copy()
    out[nodes] = (np.arange(len(nodes), dtype=np.int32) << 2) | LEAF
    return out, lo[nodes], hi[nodes]


def cell_layout(lo, hi, cell: float, max_cells: int = MAX_CELLS, axis_max: int = CELLS_PER_AXIS_MAX):
    """Cells per axis of every grid leaf: ceil(extent / cell) clamped to [1, axis_max], with the
    cell size grown from `cell` until the total fits max_cells. Leaves without triangles get
    their grid too: a photon on a split plane descends to the side above it, which can be an
    empty leaf (with one cell there, that cell held every photon of a face: hundreds tested
    per gather). Returns (dims (G,3) int32, base (G,) int32, total, cell size)."""
    ext = np.maximum(hi.astype(np.float64) - lo, 0.0)
    cell = float(cell)
    while True:
        dims = np.clip(np.ceil(ext / cell), 1, axis_max).astype(np.int64)
        cnt = dims.prod(1)
        total = int(cnt.sum())
        if total <= max_cells:
            break
        cell *= 1.25
    base = np.zeros(len(cnt), np.int64)
    np.cumsum(cnt[:-1], out=base[1:])
    return dims.astype(np.int32), base.astype(np.int32), total, cell


@wp.func
def leaf_of(cells: KdCells, p: wp.vec3) -> int:
    """Point location: descend the kd-tree (below if p < split, else above)."""
    node = int(0)
    info = cells.node_info[node]
    while (info & 3) != LEAF:
        axis = info & 3
        child = info >> 2
        if p[axis] >= cells.node_split[node]:
            child += 1
        node = child
        info = cells.node_info[node]
    return info >> 2


@wp.func
def cell_coord(lo: float, scale: float, dim: int, x: float) -> int:
    # Monotone in x, and the same expression for photons and query boxes: a photon inside a
    # query box always has its cell inside the box's cell range (points outside clamp).
    return int(wp.clamp((x - lo) * scale, 0.0, float(dim - 1)))


@wp.kernel
def kd_cells_keys(cells: KdCells, pos: wp.array(dtype=wp.vec4), flags: wp.array(dtype=wp.int32),
                  keys: wp.array(dtype=wp.int32)):
    i = wp.tid()
    st = photon_state(flags[i])
    if st == STORED:
        p = xyz(pos[i])
        leaf = leaf_of(cells, p)
        lo = cells.leaf_lo[leaf]
        sc = cells.leaf_scale[leaf]
        dm = cells.leaf_dims[leaf]
        cx = cell_coord(lo[0], sc[0], dm[0], p[0])
        cy = cell_coord(lo[1], sc[1], dm[1], p[1])
        cz = cell_coord(lo[2], sc[2], dm[2], p[2])
        keys[i] = cells.leaf_base[leaf] + (cz * dm[1] + cy) * dm[0] + cx
    elif st == FLIGHT:
        keys[i] = cells.num_cells
    else:
        keys[i] = cells.num_cells + 1


@wp.kernel
def gather_kd_cells(cells: KdCells, vp_pos: wp.array(dtype=wp.vec3), vp_nrm: wp.array(dtype=wp.vec3),
                    vp_weight: wp.array(dtype=wp.vec3), vp_max_seg: wp.array(dtype=wp.int32),
                    vp_acc: wp.array(dtype=wp.vec3), ph_pos: wp.array(dtype=wp.vec4),
                    ph_dir: wp.array(dtype=wp.vec3), ph_power: wp.array(dtype=wp.vec3),
                    radius: float, inv_area: float):
    i = wp.tid()
    max_seg = vp_max_seg[i]
    if max_seg <= 0:
        return
    x = vp_pos[i]
    nv = vp_nrm[i]
    r2 = radius * radius
    pad = radius * 1.0001  # the box is a hair larger than the sphere: no photon is lost to rounding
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
        y0 = cell_coord(lo[1], sc[1], dm[1], qlo[1])
        y1 = cell_coord(lo[1], sc[1], dm[1], qhi[1])
        z0 = cell_coord(lo[2], sc[2], dm[2], qlo[2])
        z1 = cell_coord(lo[2], sc[2], dm[2], qhi[2])
        for cz in range(z0, z1 + 1):
            for cy in range(y0, y1 + 1):
                # Cells x0..x1 of a row are consecutive keys, so their photons are one run
                # of the sorted list: two offsets per row instead of two per cell.
                row = base + (cz * dm[1] + cy) * dm[0]
                for j in range(cells.cell_start[row + x0], cells.cell_start[row + x1 + 1]):
                    total += gathered_power(x, nv, max_seg, r2, ph_pos, ph_dir, ph_power, j)
        if sp == 0:
            break
        sp -= 1
        node = stack[sp]
    vp_acc[i] = vp_acc[i] + wp.cw_mul(vp_weight[i], total) * inv_area


@register
class KdCellsIndex(PhotonIndex):
    """The paper's index: the geometry's kd-tree leaves cut into radius-sized cells."""
    name = "kd-cells"

    def __init__(self, tracer, cell_factor: float = 1.0, cut_factor: float = 0.0):
        super().__init__(tracer, cell_factor, cut_factor)
        self.tree = tracer.tree
        self._layouts: dict[float, tuple] = {}
        self.cells = None
        self.layout_radius = None

    @staticmethod
    def layout_radius_for(radius: float, base: float) -> float:
        """Radii are snapped to base / 2^m (m >= 0), so that a shrinking radius (progressive
        passes) rebuilds the cells only when it has halved, and the same pass gets the same
        layout (hence the same summation order) on every device."""
        if radius >= base:
            return float(radius)
        m = math.floor(math.log2(base / radius))
        return base / 2.0 ** m

    def set_radius(self, radius: float, base: float | None = None):
        lr = self.layout_radius_for(radius, base if base is not None else radius)
        if lr == self.layout_radius:
            return
        if lr not in self._layouts:
            cell0 = lr * self.cell_factor
            info, lo, hi = index_leaves(self.tree, self.cut_factor * cell0)
            dims, lbase, total, cell = cell_layout(lo, hi, cell0)
            lo = lo.astype(np.float64)
            ext = hi.astype(np.float64) - lo
            scale = np.where(ext > 0, dims / np.where(ext > 0, ext, 1.0), 0.0)
            c = KdCells()
            dev = self.device
            c.node_split = self.tracer.accel.node_split
            c.node_info = wp.array(info, dtype=wp.int32, device=dev)
            c.leaf_lo = wp.array(lo.astype(np.float32), dtype=wp.vec3, device=dev)
            c.leaf_scale = wp.array(scale.astype(np.float32), dtype=wp.vec3, device=dev)
            c.leaf_dims = wp.array(dims, dtype=wp.vec3i, device=dev)
            c.leaf_base = wp.array(lbase, dtype=wp.int32, device=dev)
            c.num_cells = int(total)
            c.cell_start = wp.zeros(total + 2, dtype=wp.int32, device=dev)
            c.cell_count = wp.zeros(total + 2, dtype=wp.int32, device=dev)
            self._layouts = {lr: (c, cell, len(lo))}  # keep one: a shrinking radius never returns
        self.cells, self.cell_size, self.grid_leaves = self._layouts[lr]
        self.layout_radius = lr
        self.num_keys = self.cells.num_cells
        self.counts, self.offsets = self.cells.cell_count, self.cells.cell_start

    def write_keys(self, block, n: int):
        wp.launch(kd_cells_keys, n, inputs=[self.cells, block.pos, block.flags, block.sort_keys], device=self.device)

    def gather(self, vp: VisiblePoints, block, radius: float):
        wp.launch(gather_kd_cells, vp.n, device=self.device,
                  inputs=[self.cells, vp.pos, vp.nrm, vp.weight, vp.max_seg, vp.acc, block.pos, block.dir,
                          block.power, float(radius), 1.0 / (math.pi * radius * radius)])

    def stats(self) -> dict:
        return dict(cells=int(self.cells.num_cells), cell_size=float(self.cell_size),
                    leaves=int(len(self.tree.leaf_bounds)), grid_leaves=int(self.grid_leaves),
                    cut_factor=self.cut_factor)
