"""Photon index and fixed-radius gathering (paper section 4): direct visualisation.

Eye rays: `spp` samples per pixel (box filter, as engine/direct.py; jittered on a
sqrt(spp) x sqrt(spp) grid when spp is a square, new jitter every pass) follow specular chains
(mirror; glass with the Fresnel choice) to the first diffuse hit, a *visible point* with
the path's weight, the BSDF value f = albedo / pi, its normal turned towards the eye, and
the largest photon depth that keeps the whole path within max_depth (engine/photons.py);
emission seen on an emitter's front side is added on the way. After each photon generation
every visible point sums the power of the photons within the gather radius r that arrived
on its side of the surface, times f / (pi r^2). No final gather, no filtering.

Photon indexes, chosen by name (INDEXES, like the traversal registry):
  kd-cells  the paper's: the geometry's SAH kd-tree is reused, every leaf is cut into a
            uniform grid of cells about cell_factor x r wide (built on the host once per geometry and
            radius). Beyond the paper, cut_factor > 0 first merges every subtree whose box fits
            in cut_factor cells into one grid leaf (index_leaves): a deep tree's leaves can be
            far smaller than the radius. Each stored photon finds its grid leaf by descending
            the tree on the device, then its cell; photons are sorted by cell (wp.utils.radix_sort_pairs), cell counts
            come from a counting kernel and offsets from wp.utils.array_scan, and every SoA
            array is permuted once. A gather descends to the leaves that overlap the query
            box [x - r, x + r] (small stack) and visits the cells of each leaf inside the box.
  hashgrid  Warp's wp.HashGrid over the stored photons (the baseline).
Both sort the block by state first (stored, in flight, dead: the sort also compacts the
block for the next generation) and accept exactly the same photons, so they give the same
image up to the order of the float sums.
"""
from __future__ import annotations

import functools
import math

import numpy as np
import warp as wp

from .camera import CameraParams, camera_ray_dir
from .errors import unknown
from .photon_bsdf import Surfaces, fresnel_conductor, fresnel_dielectric, offset_origin, reflect, refract
from .textures import diffuse_albedo
from .photons import FLIGHT, STORED, photon_state, xyz

GATHER_FIELDS = ("pos", "dir", "power")  # what the gathers read of a photon
from .scene import DIELECTRIC, DIFFUSE, MIRROR
from .accel.kdtree import node_boxes
from .traversal.common import LEAF, KdAccel, Side, geometric_normal, stack_int

# kd-cells grid limits: cells per leaf axis, and in total (the index costs 8 bytes a cell).
CELLS_PER_AXIS_MAX = 1024
MAX_CELLS = 1 << 23
EYE_MAX_SEGMENTS = wp.constant(64)  # cap of the eye's specular chain for max_depth -1 (unlimited)


# -- visible points ---------------------------------------------------------------------------
TILE_W, TILE_H = 8, 4  # a warp's 32 pixels: a compact tile, not 32 pixels of one row
_TILE_W, _TILE_H = wp.constant(TILE_W), wp.constant(TILE_H)


def tiled_pixels(width: int, height: int) -> int:
    """Pixel slots in tile order: the image padded to whole 8x4 tiles."""
    return -(-width // TILE_W) * TILE_W * -(-height // TILE_H) * TILE_H


@wp.func
def tile_pixel(j: int, width: int) -> wp.vec2i:
    """(x, y) of pixel slot j: slots run through 8x4 tiles (row-major inside a tile, tiles
    row-major), so the 32 threads of a warp trace and gather 32 neighbouring pixels."""
    tiles_x = (width + _TILE_W - 1) // _TILE_W
    t = j // (_TILE_W * _TILE_H)
    w = j - t * (_TILE_W * _TILE_H)
    return wp.vec2i((t % tiles_x) * _TILE_W + w % _TILE_W, (t // tiles_x) * _TILE_H + w // _TILE_W)


@wp.func
def pixel_slot(x: int, y: int, width: int) -> int:
    tiles_x = (width + _TILE_W - 1) // _TILE_W
    return ((y // _TILE_H) * tiles_x + x // _TILE_W) * (_TILE_W * _TILE_H) + (y % _TILE_H) * _TILE_W + x % _TILE_W


class VisiblePoints:
    """spp eye samples per pixel slot (tiled_pixels of them, in tile order) of one pass: slot j
    owns samples j * spp ... j * spp + spp - 1; padding slots beyond the image see nothing.
    BYTES per sample, outside the photon memory budget."""
    BYTES = 4 * 12 + 4

    def __init__(self, n: int, device):
        self.n = n
        self.pos = wp.empty(n, dtype=wp.vec3, device=device)
        self.nrm = wp.empty(n, dtype=wp.vec3, device=device)
        self.weight = wp.empty(n, dtype=wp.vec3, device=device)   # path weight * albedo / pi
        self.max_seg = wp.empty(n, dtype=wp.int32, device=device)  # photon segments allowed (0: none)
        self.acc = wp.empty(n, dtype=wp.vec3, device=device)       # emission + gathered radiance


@wp.struct
class EyePath:
    """An eye sample's path through specular chains (engine/gather.py's visible points)."""
    o: wp.vec3
    d: wp.vec3
    w: wp.vec3         # path weight
    emitted: wp.vec3   # emission seen on the way
    e: int             # segments of the path so far, the next one included
    rng: wp.uint32
    done: int          # 1: ended; pos, nrm, fw, max_seg hold its visible point (max_seg 0: none)
    pos: wp.vec3
    nrm: wp.vec3
    fw: wp.vec3        # path weight * albedo / pi
    max_seg: int


@wp.func
def eye_start(cam: CameraParams, i: int, spp: int, strata: int, seed: int) -> EyePath:
    """Sample i: its pixel slot's camera ray (box filter, jittered strata when spp is a square)."""
    s = EyePath()
    s.w = wp.vec3(1.0)
    s.e = 1
    pix = i // spp
    xy = tile_pixel(pix, cam.width)
    x = xy[0]
    y = xy[1]
    if x >= cam.width or y >= cam.height:  # padding of the last tiles
        s.done = 1
        return s
    rng = wp.rand_init(seed, i)
    jx = wp.randf(rng)
    jy = wp.randf(rng)
    if strata > 0:  # jittered strata: an edge or a small emitter is covered with far less noise
        k = i - pix * spp
        jx = (float(k % strata) + jx) / float(strata)
        jy = (float(k // strata) + jy) / float(strata)
    s.rng = rng
    s.o = cam.origin
    s.d = camera_ray_dir(cam, (float(x) + jx) / float(cam.width), (float(y) + jy) / float(cam.height))
    return s


@wp.func
def eye_hit(accel: KdAccel, sf: Surfaces, s: EyePath, t: float, prim: int, max_depth: int) -> EyePath:
    """The path after its segment hit `prim` at t (< 0: missed): add emission seen on a front
    side, end at a diffuse surface (its visible point, if the depth allows a photon) or
    continue through a mirror or glass (Fresnel choice) as the next segment."""
    out = s
    if prim < 0:
        out.emitted = s.emitted + wp.cw_mul(s.w, sf.env)  # escaped: the constant environment
        out.done = 1
        return out
    d = s.d
    n = geometric_normal(accel.v0[prim], accel.v1[prim], accel.v2[prim])
    cos_i = -wp.dot(n, d)
    front = cos_i > 0.0
    if front:
        out.emitted = s.emitted + wp.cw_mul(s.w, sf.tri_emission[prim])  # area lights emit on their front side
    mat = sf.tri_material[prim]
    kind = sf.mat_kind[mat]
    hp = s.o + d * t
    if kind != DIELECTRIC and not front and sf.mat_twosided[mat] == 0:
        out.done = 1  # one-sided BSDF seen from the back: black, as in Mitsuba
        return out
    ns = n
    if not front:
        ns = -n
    if kind == DIFFUSE:
        if s.e < max_depth:
            out.pos = hp
            out.nrm = ns
            alb = diffuse_albedo(sf.tex, sf.mat_albedo[mat], mat, prim, accel.v0[prim], accel.v1[prim],
                                 accel.v2[prim], hp)
            out.fw = wp.cw_mul(s.w, alb) / wp.pi
            out.max_seg = max_depth - s.e
        out.done = 1
        return out
    if s.e >= max_depth:
        out.done = 1
        return out
    if kind == MIRROR:
        out.w = wp.cw_mul(s.w, wp.cw_mul(sf.mat_albedo[mat],
                                         fresnel_conductor(wp.abs(cos_i), sf.mat_eta[mat], sf.mat_k[mat])))
        d = reflect(d, ns)
    else:
        fr = fresnel_dielectric(cos_i, sf.mat_eta[mat][0])
        rng = s.rng
        if wp.randf(rng) < fr[0]:
            d = reflect(d, n)
        else:
            d = wp.normalize(refract(-d, n, fr[1], fr[3]))
            out.w = s.w * (fr[3] * fr[3])  # radiance mode: x eta_ti^2 across the interface (Mitsuba)
        out.rng = rng
    out.d = d
    out.o = offset_origin(hp, n, d, sf.eps)
    out.e = s.e + 1
    return out


@wp.func
def write_visible_point(s: EyePath, i: int, vp_pos: wp.array(dtype=wp.vec3), vp_nrm: wp.array(dtype=wp.vec3),
                        vp_weight: wp.array(dtype=wp.vec3), vp_max_seg: wp.array(dtype=wp.int32),
                        vp_acc: wp.array(dtype=wp.vec3)):
    vp_pos[i] = s.pos
    vp_nrm[i] = s.nrm
    vp_weight[i] = s.fw
    vp_max_seg[i] = s.max_seg
    vp_acc[i] = s.emitted


@functools.cache
def eye_kernel(walk):
    """The uber layout: a sample's whole specular chain in one kernel."""
    @wp.kernel(module="unique")
    def trace_eye(accel: KdAccel, sf: Surfaces, cam: CameraParams, side: Side, spp: int, strata: int, seed: int,
                  max_depth: int, vp_pos: wp.array(dtype=wp.vec3), vp_nrm: wp.array(dtype=wp.vec3),
                  vp_weight: wp.array(dtype=wp.vec3), vp_max_seg: wp.array(dtype=wp.int32),
                  vp_acc: wp.array(dtype=wp.vec3)):
        i = wp.tid()
        s = eye_start(cam, i, spp, strata, seed)
        for _bounce in range(EYE_MAX_SEGMENTS):
            if s.done != 0:
                break
            t, prim = walk(accel, side, i, s.o, s.d, 0.0, 3.0e38)
            wp.atomic_add(side.rays, 0, wp.int64(1))
            s = eye_hit(accel, sf, s, t, prim, max_depth)
        write_visible_point(s, i, vp_pos, vp_nrm, vp_weight, vp_max_seg, vp_acc)
    return trace_eye


@wp.kernel
def eye_begin(cam: CameraParams, spp: int, strata: int, seed: int, paths: wp.array(dtype=EyePath),
              o: wp.array(dtype=wp.vec3), d: wp.array(dtype=wp.vec3), t_max: wp.array(dtype=wp.float32)):
    """Split and multipass layouts: start every path; its first segment as a ray."""
    i = wp.tid()
    s = eye_start(cam, i, spp, strata, seed)
    paths[i] = s
    o[i] = s.o
    d[i] = s.d
    t_max[i] = 3.0e38
    if s.done != 0:
        t_max[i] = 0.0


@wp.kernel
def eye_advance(accel: KdAccel, sf: Surfaces, side: Side, max_depth: int, paths: wp.array(dtype=EyePath),
                t: wp.array(dtype=wp.float32), prim: wp.array(dtype=wp.int32), o: wp.array(dtype=wp.vec3),
                d: wp.array(dtype=wp.vec3), t_max: wp.array(dtype=wp.float32), active: wp.array(dtype=wp.int32)):
    """Split and multipass layouts: eye_hit on what the layout's trace returned; the next rays."""
    i = wp.tid()
    s = paths[i]
    if s.done != 0:
        return
    wp.atomic_add(side.rays, 0, wp.int64(1))
    s = eye_hit(accel, sf, s, t[i], prim[i], max_depth)
    paths[i] = s
    o[i] = s.o
    d[i] = s.d
    if s.done != 0:
        t_max[i] = 0.0
    else:
        wp.atomic_add(active, 0, 1)


@wp.kernel
def eye_end(paths: wp.array(dtype=EyePath), vp_pos: wp.array(dtype=wp.vec3), vp_nrm: wp.array(dtype=wp.vec3),
            vp_weight: wp.array(dtype=wp.vec3), vp_max_seg: wp.array(dtype=wp.int32), vp_acc: wp.array(dtype=wp.vec3)):
    i = wp.tid()
    write_visible_point(paths[i], i, vp_pos, vp_nrm, vp_weight, vp_max_seg, vp_acc)


@wp.kernel
def resolve_pixels(vp_acc: wp.array(dtype=wp.vec3), spp: int, width: int, out: wp.array(dtype=wp.vec3)):
    p = wp.tid()  # row-major pixel of the image
    j = pixel_slot(p % width, p // width, width)
    s = wp.vec3(0.0)
    for k in range(spp):
        s += vp_acc[j * spp + k]
    out[p] = s / float(spp)


@wp.func_native("""
#if defined(__CUDA_ARCH__)
    const float4 v = __ldg(reinterpret_cast<const float4*>(a.data) + i);
    return wp::vec4(v.x, v.y, v.z, v.w);
#else
    return a.data[i];
#endif
""")
def load_vec4(a: wp.array(dtype=wp.vec4), i: int) -> wp.vec4:
    """a[i] in one 16-byte load on the GPU (Warp's vec4 is only 4-byte aligned, so a plain
    a[i] becomes four loads): the gather's inner loop reads a photon's position and path
    length this way. The arrays are contiguous and 16-byte aligned (wp.empty)."""
    ...


@wp.func
def gathered_power(x: wp.vec3, n: wp.vec3, max_seg: int, r2: float, ph_pos: wp.array(dtype=wp.vec4),
                   ph_dir: wp.array(dtype=wp.vec3), ph_power: wp.array(dtype=wp.vec3), j: int) -> wp.vec3:
    """Photon j's power if it counts for the visible point (x, n): within r, its path short
    enough for this eye path (both from one load of pos, segments), arrived on n's side.
    Direction and power are read only for photons inside the radius (most of a box is not)."""
    q = load_vec4(ph_pos, j)
    dx = wp.vec3(q[0] - x[0], q[1] - x[1], q[2] - x[2])
    if wp.dot(dx, dx) <= r2 and q[3] <= float(max_seg):
        if wp.dot(ph_dir[j], n) < 0.0:
            return ph_power[j]
    return wp.vec3(0.0)


# -- the index interface -------------------------------------------------------------------------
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


# -- kd-cells ------------------------------------------------------------------------------------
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


# -- hashgrid ------------------------------------------------------------------------------------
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

