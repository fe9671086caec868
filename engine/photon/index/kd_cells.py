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
Several photon maps (a caustic and a global one) get a cell layout each, at their own
radius, in consecutive key ranges of the one sort (engine/photon/index/base.py).
"""
from __future__ import annotations

import functools
import math

import numpy as np
import warp as wp

from ...accel.kdtree import node_boxes
from ...traversal.common import LEAF, stack_int
from ...materials import BsdfTable
from ..bsdf import PointSurface, bsdf_kinds, non_lambertian
from ..gather import photon_counts, photon_gathered_func, point_sided, point_surface
from ..record import STORED, photon_class, photon_state, xyz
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
    leaf_base: wp.array(dtype=wp.int32)   # first cell (key) of the leaf, in the key range of its map
    num_cells: int                        # cells of this map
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
def kd_cells_keys(cells: KdCells, classes: int, pos: wp.array(dtype=wp.vec4), flags: wp.array(dtype=wp.int32),
                  keys: wp.array(dtype=wp.int32)):
    """Stored photons of the map's classes -> their cell's key (the others keep theirs)."""
    i = wp.tid()
    f = flags[i]
    if photon_state(f) == STORED and ((classes >> photon_class(f)) & 1) != 0:
        p = xyz(pos[i])
        leaf = leaf_of(cells, p)
        lo = cells.leaf_lo[leaf]
        sc = cells.leaf_scale[leaf]
        dm = cells.leaf_dims[leaf]
        cx = cell_coord(lo[0], sc[0], dm[0], p[0])
        cy = cell_coord(lo[1], sc[1], dm[1], p[1])
        cz = cell_coord(lo[2], sc[2], dm[2], p[2])
        keys[i] = cells.leaf_base[leaf] + (cz * dm[1] + cy) * dm[0] + cx


def gather_kernels(kinds):
    """The gathers (fixed radius, counted) of a scene with (glossy) or without non-Lambertian
    BSDFs: without, the per-photon BSDF evaluation is not compiled in (it would more than
    double the kernels' registers for nothing)."""
    return _gather_kernels(bsdf_kinds(kinds))


@functools.cache
def _gather_kernels(kinds: tuple):
    glossy = bool(kinds)
    photon_gathered = photon_gathered_func(kinds)

    @wp.func
    def kd_cells_query(cells: KdCells, x: wp.vec3, nv: wp.vec3, wo: wp.vec4, ps: PointSurface, tab: BsdfTable, max_seg: int,
                       radius: float, ph_pos: wp.array(dtype=wp.vec4), ph_dir: wp.array(dtype=wp.vec3),
                       ph_power: wp.array(dtype=wp.vec3)):
        """(summed power, count) of the map's photons that count for the point (x, nv; its eye
        direction and material wo) within radius."""
        r2 = radius * radius
        sided = int(1)
        if wp.static(glossy):
            sided = point_sided(tab, wo)
        pad = radius * 1.0001  # the box is a hair larger than the sphere: no photon is lost to rounding
        qlo = x - wp.vec3(pad)
        qhi = x + wp.vec3(pad)
        total = wp.vec3(0.0)
        count = int(0)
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
                        if photon_counts(x, nv, max_seg, r2, ph_pos, ph_dir, j, sided) != 0:
                            if wp.static(glossy):
                                total += photon_gathered(tab, nv, wo, ps, ph_dir, ph_power, j)
                            else:
                                total += ph_power[j]
                            count += 1
            if sp == 0:
                break
            sp -= 1
            node = stack[sp]
        return total, count


    @wp.kernel(module="unique")
    def gather_kd_cells(cells: KdCells, tab: BsdfTable, vp_pos: wp.array(dtype=wp.vec3), vp_nrm: wp.array(dtype=wp.vec3),
                        vp_wo: wp.array(dtype=wp.vec4), vp_surf: wp.array(dtype=PointSurface), vp_weight: wp.array(dtype=wp.vec3), vp_max_seg: wp.array(dtype=wp.int32),
                        vp_acc: wp.array(dtype=wp.vec3), ph_pos: wp.array(dtype=wp.vec4),
                        ph_dir: wp.array(dtype=wp.vec3), ph_power: wp.array(dtype=wp.vec3),
                        radius: float, inv_area: float):
        i = wp.tid()
        max_seg = vp_max_seg[i]
        if max_seg <= 0:
            return
        total, count = kd_cells_query(cells, vp_pos[i], vp_nrm[i], vp_wo[i], point_surface(vp_surf, i), tab, max_seg, radius, ph_pos, ph_dir,
                                      ph_power)
        vp_acc[i] = vp_acc[i] + wp.cw_mul(vp_weight[i], total) * inv_area


    @wp.kernel(module="unique")
    def gather_kd_cells_counted(cells: KdCells, tab: BsdfTable, vp_pos: wp.array(dtype=wp.vec3),
                                vp_nrm: wp.array(dtype=wp.vec3), vp_wo: wp.array(dtype=wp.vec4), vp_surf: wp.array(dtype=PointSurface),
                                vp_weight: wp.array(dtype=wp.vec3), vp_max_seg: wp.array(dtype=wp.int32),
                                vp_radius: wp.array(dtype=wp.float32), vp_count: wp.array(dtype=wp.int32),
                                vp_flux: wp.array(dtype=wp.vec3), ph_pos: wp.array(dtype=wp.vec4),
                                ph_dir: wp.array(dtype=wp.vec3), ph_power: wp.array(dtype=wp.vec3)):
        i = wp.tid()
        max_seg = vp_max_seg[i]
        if max_seg <= 0:
            return
        total, count = kd_cells_query(cells, vp_pos[i], vp_nrm[i], vp_wo[i], point_surface(vp_surf, i), tab, max_seg, vp_radius[i], ph_pos, ph_dir,
                                      ph_power)
        vp_count[i] = vp_count[i] + count
        vp_flux[i] = vp_flux[i] + wp.cw_mul(vp_weight[i], total)

    return gather_kd_cells, gather_kd_cells_counted


@register
class KdCellsIndex(PhotonIndex):
    """The paper's index: the geometry's kd-tree leaves cut into radius-sized cells."""
    name = "kd-cells"
    KERNELS = (kd_cells_keys,)  # the module of the keys (the gathers: gather_kernels)
    HOST_LAYOUTS = 4  # host layouts kept (radius -> cells); a shrinking radius never returns

    def __init__(self, tracer, cell_factor: float = 1.0, cut_factor: float = 0.0):
        super().__init__(tracer, cell_factor, cut_factor)
        self.gathers = gather_kernels(non_lambertian(tracer.scene))
        self.kernels = (*self.kernels, *self.gathers)
        self.tree = tracer.tree
        self._layouts: dict[float, dict] = {}
        self.map_cells: list[KdCells] = []
        self.cells = None
        self.layout_radius = None
        self._key = None

    @staticmethod
    def layout_radius_for(radius: float, base: float) -> float:
        """Radii are snapped to base / 2^m (m >= 0), so that a shrinking radius (progressive
        passes) rebuilds the cells only when it has halved, and the same pass gets the same
        layout (hence the same summation order) on every device."""
        if radius >= base:
            return float(radius)
        m = math.floor(math.log2(base / radius))
        return base / 2.0 ** m

    def _host_layout(self, lr: float) -> dict:
        """The grid leaves and cells for layout radius lr, on the device (keys from 0)."""
        if lr not in self._layouts:
            cell0 = lr * self.cell_factor
            info, lo, hi = index_leaves(self.tree, self.cut_factor * cell0)
            dims, lbase, total, cell = cell_layout(lo, hi, cell0)
            lo = lo.astype(np.float64)
            ext = hi.astype(np.float64) - lo
            scale = np.where(ext > 0, dims / np.where(ext > 0, ext, 1.0), 0.0)
            dev = self.device
            while len(self._layouts) >= self.HOST_LAYOUTS:
                self._layouts.pop(next(iter(self._layouts)))
            self._layouts[lr] = dict(
                node_info=wp.array(info, dtype=wp.int32, device=dev),
                leaf_lo=wp.array(lo.astype(np.float32), dtype=wp.vec3, device=dev),
                leaf_scale=wp.array(scale.astype(np.float32), dtype=wp.vec3, device=dev),
                leaf_dims=wp.array(dims, dtype=wp.vec3i, device=dev), lbase=lbase, bases={},
                total=int(total), cell=cell, grid_leaves=len(lo))
        return self._layouts[lr]

    def layout(self, maps):
        lrs = tuple(self.layout_radius_for(m.radius, m.base) for m in maps)
        if lrs == self._key:
            return
        hosts = [self._host_layout(lr) for lr in lrs]
        bounds = [0]
        for h in hosts:
            bounds.append(bounds[-1] + h["total"])
        self.bounds = bounds
        n = bounds[-1] + 2
        if self.counts is None or self.counts.shape[0] != n:
            self.counts = wp.zeros(n, dtype=wp.int32, device=self.device)
            self.offsets = wp.zeros(n, dtype=wp.int32, device=self.device)
        self.map_cells = []
        for h, b in zip(hosts, bounds):
            if b not in h["bases"]:  # the leaves' first keys, in this map's key range
                h["bases"][b] = wp.array(h["lbase"] + b, dtype=wp.int32, device=self.device)
            c = KdCells()
            c.node_split = self.tracer.accel.node_split
            c.node_info = h["node_info"]
            c.leaf_lo = h["leaf_lo"]
            c.leaf_scale = h["leaf_scale"]
            c.leaf_dims = h["leaf_dims"]
            c.leaf_base = h["bases"][b]
            c.num_cells = h["total"]
            c.cell_start = self.offsets
            c.cell_count = self.counts
            self.map_cells.append(c)
        self.cells = self.map_cells[0]
        self.cell_size, self.grid_leaves = hosts[0]["cell"], hosts[0]["grid_leaves"]
        self.layout_radius = lrs[0]
        self._hosts = hosts
        self._key = lrs

    def write_keys(self, block, n: int):
        for c, m in zip(self.map_cells, self.maps):
            self.launch(kd_cells_keys, n, [c, int(m.classes), block.pos, block.flags, block.sort_keys])

    def gather(self, points, block, radius: float, m: int = 0):
        self.launch(self.gathers[0], points.n, [self.map_cells[m], points.tab, points.pos, points.nrm, points.wo, points.surf,
                                                 points.weight, points.max_seg, points.acc, block.pos, block.dir,
                                                 block.power,
                                                 float(radius), 1.0 / (math.pi * radius * radius)])

    def gather_counted(self, points, radii, count, flux, block, m: int = 0):
        self.launch(self.gathers[1], points.n, [self.map_cells[m], points.tab, points.pos, points.nrm,
                                                         points.wo, points.surf, points.weight, points.max_seg, radii, count,
                                                         flux, block.pos, block.dir, block.power])

    def stats(self) -> dict:
        out = dict(cells=int(self.cells.num_cells), cell_size=float(self.cell_size),
                   leaves=int(len(self.tree.leaf_bounds)), grid_leaves=int(self.grid_leaves),
                   cut_factor=self.cut_factor)
        if len(self.maps) > 1:
            out["maps"] = [dict(map=m.name, cells=h["total"], cell_size=float(h["cell"]), grid_leaves=h["grid_leaves"])
                           for m, h in zip(self.maps, self._hosts)]
        return out
