"""The photon-index interface and registry: sort a block by key, then gather.

Photon indexes, chosen by name (INDEXES, like the traversal registry):
  kd-cells  the paper's (engine/photon/index/kd_cells.py): the geometry's SAH kd-tree, every
            leaf cut into radius-sized cells.
  hashgrid  Warp's wp.HashGrid over the stored photons (the baseline;
            engine/photon/index/hashgrid.py).
Both sort the block by state first (stored, in flight, dead: the sort also compacts the
block for the next generation).

Photon maps: an index holds up to MAX_MAPS maps at once, each the stored photons of a set of
photon classes (engine/photon/record.py) with its own gather radius (MapSpec): map m owns
the keys [bounds[m], bounds[m + 1]), so one sort stores every map apart (its photons are one
run of the block) and each map has its own cells sized to its own radius. A stored photon
of no map (a direct photon when direct light comes from shadow rays) is sorted with the
photons in flight: it is bounced, never gathered.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import warp as wp

from ...errors import unknown
from ...launcher import Launcher
from ..gather import GATHER_FIELDS
from ..record import ALL_CLASSES, DEAD, photon_state

MAX_MAPS = 2
INDEXES: dict[str, type] = {}


@dataclass(frozen=True)
class MapSpec:
    """One photon map of a pass: its name, class mask, gather radius and first radius (the
    radius of pass 0: kd-cells snaps its cell layouts to base / 2^m)."""
    name: str
    classes: int
    radius: float
    base: float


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
def count_keys(keys: wp.array(dtype=wp.int32), counts: wp.array(dtype=wp.int32), vals: wp.array(dtype=wp.int32)):
    """counts[key] += 1 for every photon, and its sort value: its slot."""
    i = wp.tid()
    wp.atomic_add(counts, keys[i], 1)
    vals[i] = i


@wp.kernel
def default_keys(flags: wp.array(dtype=wp.int32), num_keys: int, keys: wp.array(dtype=wp.int32)):
    """Every photon alive (stored or in flight) -> num_keys, dead -> num_keys + 1; the maps'
    key kernels then overwrite the keys of their own photons."""
    i = wp.tid()
    k = num_keys
    if photon_state(flags[i]) == DEAD:
        k = num_keys + 1
    keys[i] = k


@wp.kernel
def add_stored(offsets: wp.array(dtype=wp.int32), bounds: wp.array(dtype=wp.int32), num_maps: int,
               total: wp.array(dtype=wp.int64)):
    """total[0] += photons in any map; total[1 + m] += photons in map m."""
    total[0] = total[0] + wp.int64(offsets[bounds[num_maps]])
    for m in range(num_maps):
        total[1 + m] = total[1 + m] + wp.int64(offsets[bounds[m + 1]] - offsets[bounds[m]])


class PhotonIndex:
    """Sorts a block's photons by a key (stored photons of map m: [bounds[m], bounds[m + 1]);
    alive and in no map: num_keys = bounds[-1]; dead: num_keys + 1), permutes them, and
    gathers for gather points.

    Subclasses set `name` and implement `layout(maps)` (host-side layouts of the maps; sets
    `bounds`), `write_keys(block, n)` (the maps' keys in block.sort_keys[:n] after
    default_keys), optionally `finish(block)` (after the permutation), `gather(points,
    block, r, m)`, `gather_counted(points, radii, count, flux, block, m)` and `stats()`.
    """
    name = ""
    KERNELS: tuple = ()

    def __init__(self, tracer, cell_factor: float = 1.0, cut_factor: float = 0.0):
        self.kernels = (count_keys, *self.KERNELS)  # whose modules the pass runner loads up front
        self.tracer = tracer
        self.cell_factor = float(cell_factor)  # cell edge / gather radius
        self.cut_factor = float(cut_factor)    # kd-cells: merge subtrees of at most cut_factor x the cell edge
        self.device = tracer.device
        self.num_keys = 1
        self.counts = None
        self.offsets = None
        self.maps: tuple[MapSpec, ...] = ()
        self.bounds = [0, 1]
        self._bounds_dev = None
        self.launch = Launcher(self.device)  # a build's and a gather's launches, recorded
        # tally()'s (stored, alive), copied after each build into page-locked host memory: an
        # asynchronous copy, so that tally() waits for the build alone, not for the gather
        # launched after it (the GPU keeps that to run while the host sizes the next launch).
        dev = wp.get_device(self.device)
        self._tail = wp.zeros(2, dtype=wp.int32, device="cpu", pinned=dev.is_cuda)
        self._tail_ready = wp.Event(dev) if dev.is_cuda else None

    # -- maps ---------------------------------------------------------------------------------
    def set_maps(self, maps):
        """The photon maps of the coming builds (at most MAX_MAPS; disjoint class masks)."""
        maps = tuple(maps)
        if not 1 <= len(maps) <= MAX_MAPS:
            raise ValueError(f"an index holds 1 to {MAX_MAPS} photon maps (got {len(maps)})")
        seen = 0
        for m in maps:
            if m.classes & seen or not 0 < m.classes <= ALL_CLASSES:
                raise ValueError(f"photon maps need disjoint, non-empty class masks (got {[x.classes for x in maps]})")
            seen |= m.classes
        if maps == self.maps:
            return
        old = list(self.bounds)
        self.maps = maps
        self.layout(maps)
        self.num_keys = self.bounds[-1]
        if self._bounds_dev is None or old != self.bounds:
            self._bounds_dev = wp.array(np.asarray(self.bounds, np.int32), dtype=wp.int32, device=self.device)

    def set_radius(self, radius: float, base: float | None = None):
        """One map of every stored photon (direct visualisation)."""
        self.set_maps([MapSpec("global", ALL_CLASSES, float(radius), float(base if base is not None else radius))])

    def layout(self, maps):
        raise NotImplementedError

    def write_keys(self, block, n: int):
        raise NotImplementedError

    def finish(self, block):
        pass

    def gather(self, points, block, radius: float, m: int = 0):
        """Fixed radius: points.acc += points.weight * (power of map m's photons within radius) / (pi r^2)."""
        raise NotImplementedError

    def gather_counted(self, points, radii, count, flux, block, m: int = 0):
        """Per-point radius radii[i]: count[i] += photons of map m found, flux[i] += points.weight * their power."""
        raise NotImplementedError

    def stats(self) -> dict:
        return {}

    def _count_buffers(self):
        if self.counts is None or self.counts.shape[0] != self.num_keys + 2:
            self.counts = wp.zeros(self.num_keys + 2, dtype=wp.int32, device=self.device)
            self.offsets = wp.zeros(self.num_keys + 2, dtype=wp.int32, device=self.device)

    def build(self, block, n: int, stored_total: wp.array, last: bool = False):
        """Index the first n photons of the block; adds the stored counts to stored_total on the
        device (no host round trip): [0] in any map, [1 + m] in map m. `tally()` reads
        (stored, alive) when the host needs it. last: no bounce follows, so only the fields a
        gather reads are permuted."""
        self._count_buffers()
        keys = block.sort_keys
        self.launch(default_keys, n, [block.flags, self.num_keys, keys])
        self.write_keys(block, n)
        self.counts.zero_()
        self.launch(count_keys, n, [keys, self.counts, block.sort_vals])
        end_bit = max(1, int(self.num_keys + 1).bit_length())
        wp.utils.radix_sort_pairs(keys, block.sort_vals, n, 0, end_bit)
        wp.utils.array_scan(self.counts, self.offsets, inclusive=False)
        if not last:  # a bounce may follow: tally() may be asked
            wp.copy(self._tail, self.offsets, 0, self.num_keys, 2)
            if self._tail_ready is not None:
                wp.get_device(self.device).stream.record_event(self._tail_ready)
        block.permute(n, GATHER_FIELDS if last else None)
        wp.copy(block.cell, keys, 0, 0, n)
        self.launch(add_stored, 1, [self.offsets, self._bounds_dev, len(self.maps), stored_total])
        self.finish(block)

    def tally(self) -> tuple[int, int]:
        """(stored in a map, alive) of the last build not marked last: waits for that build alone."""
        if self._tail_ready is not None:
            wp.synchronize_event(self._tail_ready)
        tail = self._tail.numpy()
        return int(tail[0]), int(tail[1])
