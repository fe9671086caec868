"""The photon-index interface and registry: sort a block by key, then gather.

Photon indexes, chosen by name (INDEXES, like the traversal registry):
  kd-cells  the paper's (engine/photon/index/kd_cells.py): the geometry's SAH kd-tree, every
            leaf cut into radius-sized cells.
  hashgrid  Warp's wp.HashGrid over the stored photons (the baseline;
            engine/photon/index/hashgrid.py).
Both sort the block by state first (stored, in flight, dead: the sort also compacts the
block for the next generation).
"""
from __future__ import annotations

import warp as wp

from ...errors import unknown
from ..eye import VisiblePoints
from ..gather import GATHER_FIELDS

INDEXES: dict[str, type] = {}


def register(cls):
    INDEXES[cls.name] = cls
    return cls


def get_index(name: str, tracer, cell_factor: float = 1.0, cut_factor: float = 0.0) -> "PhotonIndex":
    if name not in INDEXES:
        raise unknown("photon index", name, INDEXES)
    return INDEXES[name](tracer, cell_factor, cut_factor)


def names() -> list[str]:
    return sorted(INDEXES)


@wp.kernel
def count_keys(keys: wp.array(dtype=wp.int32), counts: wp.array(dtype=wp.int32)):
    i = wp.tid()
    wp.atomic_add(counts, keys[i], 1)


@wp.kernel
def iota(vals: wp.array(dtype=wp.int32)):
    i = wp.tid()
    vals[i] = i


class PhotonIndex:
    """Sorts a block's photons by a key (stored photons: [0, num_keys); in flight: num_keys;
    dead: num_keys + 1), permutes them, and gathers for every visible point.

    Subclasses set `name` and implement `set_radius(r, base)` (host-side layout for radius r of
    a render whose first radius is base), `write_keys(block, n)` (fill block.sort_keys[:n]),
    optionally `finish(block)` (after the permutation), `gather(vp, block, r)` and `stats()`.
    """
    name = ""

    def __init__(self, tracer, cell_factor: float = 1.0, cut_factor: float = 0.0):
        self.tracer = tracer
        self.cell_factor = float(cell_factor)  # cell edge / gather radius
        self.cut_factor = float(cut_factor)    # kd-cells: merge subtrees of at most cut_factor x the cell edge
        self.device = tracer.device
        self.num_keys = 1
        self.counts = None
        self.offsets = None

    def set_radius(self, radius: float, base: float | None = None):
        raise NotImplementedError

    def write_keys(self, block, n: int):
        raise NotImplementedError

    def finish(self, block):
        pass

    def gather(self, vp: VisiblePoints, block, radius: float):
        raise NotImplementedError

    def stats(self) -> dict:
        return {}

    def _count_buffers(self):
        if self.counts is None or self.counts.shape[0] != self.num_keys + 2:
            self.counts = wp.zeros(self.num_keys + 2, dtype=wp.int32, device=self.device)
            self.offsets = wp.zeros(self.num_keys + 2, dtype=wp.int32, device=self.device)

    def build(self, block, n: int, stored_total: wp.array, last: bool = False):
        """Index the first n photons of the block; adds the stored count to stored_total[0] on
        the device (no host round trip). `tally()` reads (stored, alive) when the host needs it.
        last: no bounce follows, so only the fields a gather reads are permuted."""
        self._count_buffers()
        self.write_keys(block, n)
        keys = block.sort_keys
        self.counts.zero_()
        wp.launch(count_keys, n, inputs=[keys, self.counts], device=self.device)
        wp.launch(iota, n, inputs=[block.sort_vals], device=self.device)
        end_bit = max(1, int(self.num_keys + 1).bit_length())
        wp.utils.radix_sort_pairs(keys, block.sort_vals, n, 0, end_bit)
        wp.utils.array_scan(self.counts, self.offsets, inclusive=False)
        block.permute(n, GATHER_FIELDS if last else None)
        wp.copy(block.cell, keys, 0, 0, n)
        wp.launch(add_stored, 1, inputs=[self.offsets, self.num_keys, stored_total], device=self.device)
        self.finish(block)

    def tally(self) -> tuple[int, int]:
        """(stored, stored + in flight) of the last build: synchronises with the device."""
        tail = self.offsets[self.num_keys:].numpy()
        return int(tail[0]), int(tail[1])


@wp.kernel
def add_stored(offsets: wp.array(dtype=wp.int32), num_keys: int, total: wp.array(dtype=wp.int64)):
    total[0] = total[0] + wp.int64(offsets[num_keys])
