"""hashgrid: Warp's wp.HashGrid over the stored photons, the baseline photon index."""
from __future__ import annotations

import math

import warp as wp

from ..eye import VisiblePoints
from ..gather import gathered_power
from ..record import FLIGHT, STORED, photon_state, xyz
from .base import PhotonIndex, register


@wp.kernel
def state_keys(flags: wp.array(dtype=wp.int32), keys: wp.array(dtype=wp.int32)):
    i = wp.tid()
    st = photon_state(flags[i])
    k = int(2)
    if st == STORED:
        k = 0
    elif st == FLIGHT:
        k = 1
    keys[i] = k


@wp.kernel
def gather_hashgrid(grid: wp.uint64, vp_pos: wp.array(dtype=wp.vec3), vp_nrm: wp.array(dtype=wp.vec3),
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
    total = wp.vec3(0.0)
    query = wp.hash_grid_query(grid, x, radius)
    j = int(0)
    while wp.hash_grid_query_next(query, j):
        total += gathered_power(x, nv, max_seg, r2, ph_pos, ph_dir, ph_power, j)
    vp_acc[i] = vp_acc[i] + wp.cw_mul(vp_weight[i], total) * inv_area


@wp.kernel
def positions_of(pos: wp.array(dtype=wp.vec4), out: wp.array(dtype=wp.vec3)):
    i = wp.tid()
    out[i] = xyz(pos[i])


@register
class HashGridIndex(PhotonIndex):
    """Warp's hash grid (cells of cell_factor x the gather radius) over the stored photons: the baseline."""
    name = "hashgrid"
    GRID_DIM = 128

    def __init__(self, tracer, cell_factor: float = 1.0, cut_factor: float = 0.0):
        super().__init__(tracer, cell_factor, cut_factor)
        self.grid = wp.HashGrid(self.GRID_DIM, self.GRID_DIM, self.GRID_DIM, device=self.device)
        self.num_keys = 1
        self.radius = None

    def set_radius(self, radius: float, base: float | None = None):
        self.radius = float(radius)

    def write_keys(self, block, n: int):
        wp.launch(state_keys, n, inputs=[block.flags, block.sort_keys], device=self.device)

    def finish(self, block):
        n_stored = self.tally()[0]  # wp.HashGrid.build takes its point count on the host
        self.n_stored = n_stored
        if n_stored:
            pts = block.scratch[wp.vec3]  # free after the permutation
            wp.launch(positions_of, n_stored, inputs=[block.pos, pts], device=self.device)
            self.grid.build(pts[:n_stored], self.radius * self.cell_factor)

    def gather(self, vp: VisiblePoints, block, radius: float):
        if not self.n_stored:
            return
        wp.launch(gather_hashgrid, vp.n, device=self.device,
                  inputs=[self.grid.id, vp.pos, vp.nrm, vp.weight, vp.max_seg, vp.acc, block.pos, block.dir,
                          block.power, float(radius), 1.0 / (math.pi * radius * radius)])

    def stats(self) -> dict:
        return dict(grid_dim=self.GRID_DIM)
