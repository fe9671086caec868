"""The photon record and the photon block (paper sections 3 and 5), all on the device.

Photon record, structure of arrays, PHOTON_BYTES = 56 bytes per photon (the paper's 56):
    pos    vec4   16  position (the hit point; while in flight, the next ray's origin) and, in w,
                      the path segments from the light: a gather reads both with one 16-byte load
    dir    vec3   12  direction of travel (the incoming direction at the hit)
    power  vec3   12  flux carried, W, in the same units as Mitsuba (RGB)
    cell   int32   4  photon-index cell (engine/photon/index), the sort key
    prim   int32   4  triangle hit (surface info: material, normal)
    flags  int32   4  bits 0-15: path segments from the light (saturating); bits 16-17: state;
                      bit 18: the path has bounced off a diffuse surface (its photon class)
    id     int32   4  photon number within its pass: its random stream and its emission group
The working set of a block adds SCRATCH_BYTES = 48 per photon (one vec4, one vec3 and one
int32 buffer that the index permutes into, the radix sort's double-length key and value
arrays), so a block of n photons needs n * WORK_BYTES = 104 n bytes.

Generations (paper section 5): a block is emitted, traced to its first hit, indexed and
gathered; the survivors are then bounced in place (same slots, same memory), traced,
indexed and gathered again, until none is left or the depth limit is reached. The index
sort puts stored photons first, photons still in flight (specular hits) next and dead ones
last, so each generation runs on a shrinking prefix of the block.

Depth (Mitsuba's max_depth = D counts every segment of a path, the camera's included): a
photon that reached a diffuse surface after s segments from the light joins an eye path of
e segments (1 for a surface seen directly, +1 per specular bounce of the eye) into a path of
s + e segments, so the gather uses it only where s <= D - e, and photons are traced up to
D - 1 segments. D = -1 is Mitsuba's "unlimited" (Russian roulette ends the paths).

Photon classes (Jensen 1996), from the path so far: DIRECT_PHOTON (stored at its first hit,
light -> diffuse), CAUSTIC_PHOTON (light -> one or more specular bounces -> diffuse) and
INDIRECT_PHOTON (at least one diffuse bounce before the hit). A photon map holds the stored
photons of a set of classes (a mask of 1 << class; engine/photon/index): the estimators
(engine/photon/estimators) split them into a caustic and a global map.
"""
from __future__ import annotations

import warp as wp

from ..launcher import Launcher

PHOTON_FIELDS = (("pos", wp.vec4), ("dir", wp.vec3), ("power", wp.vec3), ("cell", wp.int32),
                 ("prim", wp.int32), ("flags", wp.int32), ("id", wp.int32))
PHOTON_BYTES = 56
SCRATCH_BYTES = 16 + 12 + 4 + 2 * 4 + 2 * 4
WORK_BYTES = PHOTON_BYTES + SCRATCH_BYTES
GROUP_SIZE = 32
GROUP = wp.constant(GROUP_SIZE)

SEG_MASK = wp.constant(0xFFFF)
STATE_SHIFT = wp.constant(16)
DEAD = wp.constant(0)       # absorbed, escaped, or seen from the back of a one-sided surface
FLIGHT = wp.constant(1)     # emitted or bounced, or at a specular hit: traced next generation
STORED = wp.constant(2)     # at a diffuse hit: in the photon map, and bounced next generation
UNLIMITED = 1 << 30         # max_depth -1
DIFFUSE_BIT = wp.constant(1 << 18)  # flags: the path has bounced off a diffuse surface

DIRECT_PHOTON = wp.constant(0)
CAUSTIC_PHOTON = wp.constant(1)
INDIRECT_PHOTON = wp.constant(2)
ALL_CLASSES = 7             # class mask of a map of every stored photon
CLASS_NAMES = ("direct", "caustic", "indirect")


def caustics_possible(scene) -> bool:
    """Whether a photon can be a CAUSTIC_PHOTON: only if some triangle has a Dirac lobe (a mirror,
    glass, thin glass, plastic's coating, a blend with one of those; a rough BSDF's lobes count
    as diffuse for the photon classes). Without one the caustic map is empty in every pass, and
    the estimators leave it out (its gathers would find nothing, at the cost of a cell search
    per gather point)."""
    import numpy as np

    from ..materials import BLEND, PLASTIC, THINDIELECTRIC
    from ..scene import DIELECTRIC, MIRROR
    dirac = (MIRROR, DIELECTRIC, THINDIELECTRIC, PLASTIC)
    used = np.unique(scene.tri_material)
    m = scene.materials
    if bool(len(used)) and bool(np.isin(m.kind[used], dirac).any()):
        return True
    return any(m.kind[i] == BLEND and any(c["kind"] in dirac for c in m.params[i]["children"]) for i in used)


@wp.func
def photon_state(flags: int) -> int:
    return (flags >> STATE_SHIFT) & 3


@wp.func
def photon_segments(flags: int) -> int:
    return flags & SEG_MASK


@wp.func
def make_flags(segments: int, state: int) -> int:
    return wp.min(segments, SEG_MASK) | (state << STATE_SHIFT)


@wp.func
def photon_class(flags: int) -> int:
    if (flags & DIFFUSE_BIT) != 0:
        return INDIRECT_PHOTON
    if photon_segments(flags) <= 1:
        return DIRECT_PHOTON
    return CAUSTIC_PHOTON


def class_mask(*classes: str) -> int:
    """The class mask of a photon map holding the named classes (CLASS_NAMES)."""
    return sum(1 << CLASS_NAMES.index(c) for c in classes)


# -- the photon block -------------------------------------------------------------------------
class PhotonBlock:
    """Device buffers for `capacity` photons, reused by every generation, block and pass."""

    def __init__(self, capacity: int, device):
        self.capacity = int(capacity)
        self.device = device
        for name, dtype in PHOTON_FIELDS:
            setattr(self, name, wp.empty(self.capacity, dtype=dtype, device=device))
        self.scratch = {dt: wp.empty(self.capacity, dtype=dt, device=device) for dt in (wp.vec4, wp.vec3, wp.int32)}
        self.sort_keys = wp.empty(2 * self.capacity, dtype=wp.int32, device=device)
        self.sort_vals = wp.empty(2 * self.capacity, dtype=wp.int32, device=device)
        self.launch = Launcher(device)  # recorded launches: the permutes run every generation

    def permute(self, n: int, names=None):
        """Reorder the first n records by sort_vals[:n] (new slot j <- old slot sort_vals[j]):
        each array copied into its type's scratch buffer, then the two swap roles. names: only
        these fields (the others are left in the old order: stale until the next emission).
        One launch copies one field of each type (pos, dir and prim; then power and flags;
        then id): three launches a generation instead of six, each reading the order once."""
        by_type = {wp.vec4: [], wp.vec3: [], wp.int32: []}
        for name, dtype in PHOTON_FIELDS:
            if name != "cell" and (names is None or name in names):  # the sorted keys are the cells: the index's
                by_type[dtype].append(name)
        for r in range(max(len(v) for v in by_type.values())):
            args, mask = [self.sort_vals], 0
            for bit, dtype in enumerate((wp.vec4, wp.vec3, wp.int32)):
                fields = by_type[dtype]
                src = getattr(self, fields[r]) if r < len(fields) else None
                dst = self.scratch[dtype] if src is not None else None
                args += [src, dst]
                if src is not None:
                    mask |= 1 << bit
                    self.scratch[dtype] = src
                    setattr(self, fields[r], dst)
            self.launch(permute_records, n, [*args, mask])

    def numpy(self, n: int) -> dict:
        """The first n records on the host (tests, debugging)."""
        return {name: getattr(self, name).numpy()[:n] for name, _ in PHOTON_FIELDS}


@wp.kernel
def permute_records(order: wp.array(dtype=wp.int32), s4: wp.array(dtype=wp.vec4), d4: wp.array(dtype=wp.vec4),
                    s3: wp.array(dtype=wp.vec3), d3: wp.array(dtype=wp.vec3), si: wp.array(dtype=wp.int32),
                    di: wp.array(dtype=wp.int32), mask: int):
    """dst[j] = src[order[j]] for each array pair that mask names (1: vec4, 2: vec3, 4: int)."""
    j = wp.tid()
    o = order[j]
    if mask & 1:
        d4[j] = s4[o]
    if mask & 2:
        d3[j] = s3[o]
    if mask & 4:
        di[j] = si[o]


@wp.func
def xyz(p: wp.vec4) -> wp.vec3:
    return wp.vec3(p[0], p[1], p[2])


@wp.func
def with_segments(p: wp.vec3, segments: int) -> wp.vec4:
    return wp.vec4(p[0], p[1], p[2], float(wp.min(segments, SEG_MASK)))
