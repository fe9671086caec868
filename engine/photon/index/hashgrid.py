"""hashgrid: Warp's wp.HashGrid over the stored photons, the baseline photon index.

Keys are the map number (map m's photons are one run of the sorted block), and every map
gets its own hash grid, with cells of cell_factor x its radius, over that run.
"""
from __future__ import annotations

import functools
import math

import warp as wp

from ...materials import BsdfTable
from ..bsdf import PointSurface, bsdf_kinds, non_lambertian
from ..gather import photon_counts, photon_gathered_func, point_sided, point_surface
from ..record import STORED, photon_class, photon_state, xyz
from .base import MAX_MAPS, PhotonIndex, register


@wp.kernel
def map_keys(classes: int, m: int, flags: wp.array(dtype=wp.int32), keys: wp.array(dtype=wp.int32)):
    """Stored photons of map m's classes -> key m (the others keep theirs)."""
    i = wp.tid()
    f = flags[i]
    if photon_state(f) == STORED and ((classes >> photon_class(f)) & 1) != 0:
        keys[i] = m


def gather_kernels(kinds):
    """The gathers (fixed radius, counted), with the per-photon BSDF evaluation compiled in
    only for a scene with non-Lambertian BSDFs (as kd_cells.gather_kernels)."""
    return _gather_kernels(bsdf_kinds(kinds))


@functools.cache
def _gather_kernels(kinds: tuple):
    glossy = bool(kinds)
    photon_gathered = photon_gathered_func(kinds)

    @wp.func
    def hashgrid_query(grid: wp.uint64, first: int, x: wp.vec3, nv: wp.vec3, wo: wp.vec4, ps: PointSurface, tab: BsdfTable, max_seg: int,
                       radius: float, ph_pos: wp.array(dtype=wp.vec4), ph_dir: wp.array(dtype=wp.vec3),
                       ph_power: wp.array(dtype=wp.vec3)):
        """(summed power, count) of the map's photons (block slots first + grid point id) that
        count for the point (x, nv; its eye direction and material wo) within radius."""
        r2 = radius * radius
        sided = int(1)
        if wp.static(glossy):
            sided = point_sided(tab, wo)
        total = wp.vec3(0.0)
        count = int(0)
        query = wp.hash_grid_query(grid, x, radius)
        j = int(0)
        while wp.hash_grid_query_next(query, j):
            if photon_counts(x, nv, max_seg, r2, ph_pos, ph_dir, first + j, sided) != 0:
                if wp.static(glossy):
                    total += photon_gathered(tab, nv, wo, ps, ph_dir, ph_power, first + j)
                else:
                    total += ph_power[first + j]
                count += 1
        return total, count


    @wp.kernel(module="unique")
    def gather_hashgrid(grid: wp.uint64, first: int, tab: BsdfTable, vp_pos: wp.array(dtype=wp.vec3),
                        vp_nrm: wp.array(dtype=wp.vec3), vp_wo: wp.array(dtype=wp.vec4), vp_surf: wp.array(dtype=PointSurface), vp_weight: wp.array(dtype=wp.vec3), vp_max_seg: wp.array(dtype=wp.int32),
                        vp_acc: wp.array(dtype=wp.vec3), ph_pos: wp.array(dtype=wp.vec4),
                        ph_dir: wp.array(dtype=wp.vec3), ph_power: wp.array(dtype=wp.vec3),
                        radius: float, inv_area: float):
        i = wp.tid()
        max_seg = vp_max_seg[i]
        if max_seg <= 0:
            return
        total, count = hashgrid_query(grid, first, vp_pos[i], vp_nrm[i], vp_wo[i], point_surface(vp_surf, i), tab, max_seg, radius, ph_pos, ph_dir,
                                      ph_power)
        vp_acc[i] = vp_acc[i] + wp.cw_mul(vp_weight[i], total) * inv_area


    @wp.kernel(module="unique")
    def gather_hashgrid_counted(grid: wp.uint64, first: int, tab: BsdfTable, vp_pos: wp.array(dtype=wp.vec3),
                                vp_nrm: wp.array(dtype=wp.vec3), vp_wo: wp.array(dtype=wp.vec4), vp_surf: wp.array(dtype=PointSurface),
                                vp_weight: wp.array(dtype=wp.vec3),
                                vp_max_seg: wp.array(dtype=wp.int32), vp_radius: wp.array(dtype=wp.float32),
                                vp_count: wp.array(dtype=wp.int32), vp_flux: wp.array(dtype=wp.vec3),
                                ph_pos: wp.array(dtype=wp.vec4), ph_dir: wp.array(dtype=wp.vec3),
                                ph_power: wp.array(dtype=wp.vec3)):
        i = wp.tid()
        max_seg = vp_max_seg[i]
        if max_seg <= 0:
            return
        total, count = hashgrid_query(grid, first, vp_pos[i], vp_nrm[i], vp_wo[i], point_surface(vp_surf, i), tab, max_seg, vp_radius[i], ph_pos,
                                      ph_dir, ph_power)
        vp_count[i] = vp_count[i] + count
        vp_flux[i] = vp_flux[i] + wp.cw_mul(vp_weight[i], total)

    return gather_hashgrid, gather_hashgrid_counted


@wp.kernel
def positions_of(pos: wp.array(dtype=wp.vec4), out: wp.array(dtype=wp.vec3)):
    i = wp.tid()
    out[i] = xyz(pos[i])


@register
class HashGridIndex(PhotonIndex):
    """Warp's hash grid (cells of cell_factor x the gather radius) over the stored photons: the baseline."""
    name = "hashgrid"
    KERNELS = (map_keys,)  # the module of the keys (the gathers: gather_kernels)
    GRID_DIM = 128

    def __init__(self, tracer, cell_factor: float = 1.0, cut_factor: float = 0.0):
        super().__init__(tracer, cell_factor, cut_factor)
        self.gathers = gather_kernels(non_lambertian(tracer.scene))
        self.kernels = (*self.kernels, *self.gathers)
        self.grids = [wp.HashGrid(self.GRID_DIM, self.GRID_DIM, self.GRID_DIM, device=self.device)
                      for _ in range(MAX_MAPS)]
        self.ranges = [(0, 0)] * MAX_MAPS

    def layout(self, maps):
        self.bounds = list(range(len(maps) + 1))

    def write_keys(self, block, n: int):
        for m, spec in enumerate(self.maps):
            wp.launch(map_keys, n, inputs=[int(spec.classes), m, block.flags, block.sort_keys], device=self.device)

    def finish(self, block):
        off = self.offsets.numpy()  # wp.HashGrid.build takes its point count on the host
        stored = int(off[self.num_keys])
        self.ranges = [(int(off[m]), int(off[m + 1])) for m in range(len(self.maps))]
        if stored:
            pts = block.scratch[wp.vec3]  # free after the permutation
            wp.launch(positions_of, stored, inputs=[block.pos, pts], device=self.device)
            for m, (a, b) in enumerate(self.ranges):
                if b > a:  # grid point j is block slot a + j
                    self.grids[m].build(pts[a:b], self.maps[m].radius * self.cell_factor)

    def gather(self, points, block, radius: float, m: int = 0):
        a, b = self.ranges[m]
        if b <= a:
            return
        wp.launch(self.gathers[0], points.n, device=self.device,
                  inputs=[self.grids[m].id, a, points.tab, points.pos, points.nrm, points.wo, points.surf, points.weight,
                          points.max_seg, points.acc,
                          block.pos, block.dir, block.power, float(radius), 1.0 / (math.pi * radius * radius)])

    def gather_counted(self, points, radii, count, flux, block, m: int = 0):
        a, b = self.ranges[m]
        if b <= a:
            return
        wp.launch(self.gathers[1], points.n, device=self.device,
                  inputs=[self.grids[m].id, a, points.tab, points.pos, points.nrm, points.wo, points.surf, points.weight,
                          points.max_seg, radii, count,
                          flux, block.pos, block.dir, block.power])

    def stats(self) -> dict:
        return dict(grid_dim=self.GRID_DIM)
