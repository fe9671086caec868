"""The bidirectional estimators' subpaths in the kernel layouts other than uber (split, multipass,
wavefront): the subpath kernels cut at every ray, each ray traced by the layout's own kernels.

The uber kernels (kernels.py) walk a whole subpath per thread, their traversal inlined. Here a
subpath's state (origin, direction, throughput, MIS quantities, length, finite, the random
state as a uint32: Warp's rand state stored and resumed) lives in arrays between kernels, and
a pass is, per segment: the layout traces the live subpaths' rays (closest); a hit kernel does
what the uber loop body does up to the next ray, the shadow rays it would trace written to
arrays with what each brings unoccluded; the layout traces those (any); an apply kernel adds
the unoccluded ones. The blocks are the uber kernels' own functions (kernels.path_funcs), and
each subpath draws its random numbers in the uber kernel's order, so the same subpaths come out.

  light subpaths  a start kernel (emission, as light_paths'), then per segment the hit kernel:
                  the arrival, the leak test, the kept vertex, light tracing's shadow ray to the
                  camera (one at most, with its contribution and pixel) and the scatter; the
                  unoccluded ones are splatted with atomics, as the uber kernel's.
  camera subpaths the same: the hit kernel adds the emission it finds and writes next-event
                  estimation's shadow ray and one per connection to the paired light subpath's
                  vertices (`per` = 1 + slots a subpath, slot order), merges through the index
                  (no rays) and scatters; the apply kernel adds the unoccluded ones and the
                  merges in slot order, as the uber kernel adds them (a fixed order: the same sum
                  on every device).

After every segment the live subpaths are compacted in order (a scan of the survivors, read back
to size the next launches; a segment with none ends the chunk). Subpaths go in chunks whose
arrays fit memory_budget (LIGHT_PATH_BYTES, camera_path_bytes; the layout's own buffers for a
trace come on top, as for the photon mapper's rays); a chunk's subpaths keep their
pass-wide index, seeds and light vertices, so chunks change nothing but the order of the
splats. On the CPU the camera subpaths' colours are the uber kernel's bit for bit and the
splats differ in float summation order only (tests/test_vcm_layouts.py).
"""
from __future__ import annotations

import functools

import warp as wp

from ...camera import CameraParams
from ...timing import StageTimer
from ...traversal.common import KdAccel, Side
from ...traversal.cutout import trace_cutouts
from ..bsdf import Surfaces
from ..index.kd_cells import KdCells
from ..record import GROUP_SIZE
from .kernels import (PathFeatures, camera_start, cutout_merge_weight, emission_term, keep_vertex, light_partner,
                      light_start, path_funcs)
from .lights import VcmLights, light_funcs
from .mis import max3

# Bytes of a subpath's arrays: state 60 (4 vec3, length, finite, rng), queue 16 (two path
# lists, survivor flags, their scan), its ray and hit 36; a light subpath's shadow ray, hit,
# contribution and pixel 52; per camera subpath its merge 16 and per shadow ray 48.
LIGHT_PATH_BYTES = 60 + 16 + 36 + 52


def camera_path_bytes(per: int) -> int:
    return 60 + 16 + 36 + 16 + 48 * per


def chunk_size(n: int, budget: int, per_path: int) -> int:
    """Subpaths a chunk: all n, or as many whole groups of 32 as budget bytes hold (one group at least)."""
    return min(n, max(GROUP_SIZE, budget // per_path // GROUP_SIZE * GROUP_SIZE))


@wp.struct
class PathState:
    """The subpaths of a chunk between segments (index: the subpath within the chunk)."""
    o: wp.array(dtype=wp.vec3)
    d: wp.array(dtype=wp.vec3)
    thr: wp.array(dtype=wp.vec3)
    m: wp.array(dtype=wp.vec3)
    length: wp.array(dtype=wp.int32)   # the segment its next ray is
    finite: wp.array(dtype=wp.int32)
    rng: wp.array(dtype=wp.uint32)


@wp.func
def set_state(st: PathState, q: int, o: wp.vec3, d: wp.vec3, thr: wp.vec3, m: wp.vec3, length: int, rng: wp.uint32):
    st.o[q] = o
    st.d[q] = d
    st.thr[q] = thr
    st.m[q] = m
    st.length[q] = length
    st.rng[q] = rng


@wp.kernel
def light_begin(L: VcmLights, accel: KdAccel, base: int, seed: int, seq_first: wp.uint32, seq_seed: int,
                coherent: int, cone: float, hit_weight: float, power: int, max_len: int, st: PathState,
                path: wp.array(dtype=wp.int32), keep: wp.array(dtype=wp.int32), lv_count: wp.array(dtype=wp.int32)):
    """Light subpath base + q's start (light_paths')."""
    q = wp.tid()
    i = base + q
    ok, rng, o, d, thr, m, finite = light_start(L, accel, i, seed, seq_first, seq_seed, coherent, cone, hit_weight,
                                                power)
    set_state(st, q, o, d, thr, m, 1, rng)
    st.finite[q] = finite
    path[q] = q
    keep[q] = 0
    if ok != 0 and max_len > 1:
        keep[q] = 1
    lv_count[i] = 0


@wp.kernel
def camera_begin(cam: CameraParams, a_pix: float, n_light: float, spp: int, base: int, seed: int, pass_k: int,
                 seq_seed: int, power: int, st: PathState, path: wp.array(dtype=wp.int32),
                 keep: wp.array(dtype=wp.int32), out: wp.array(dtype=wp.vec3)):
    """Camera subpath base + q's first ray (camera_paths')."""
    q = wp.tid()
    c = base + q
    out[c] = wp.vec3(0.0)
    ok, rng, o, d, m = camera_start(cam, a_pix, n_light, spp, c, seed, pass_k, seq_seed, power)
    set_state(st, q, o, d, wp.vec3(1.0), m, 1, rng)
    st.finite[q] = 1
    path[q] = q
    keep[q] = ok


@wp.kernel
def next_rays(keep: wp.array(dtype=wp.int32), slot: wp.array(dtype=wp.int32), path_in: wp.array(dtype=wp.int32),
              path_out: wp.array(dtype=wp.int32), st: PathState, o: wp.array(dtype=wp.vec3),
              d: wp.array(dtype=wp.vec3), t_max: wp.array(dtype=wp.float32)):
    """The queue's survivors to the next queue in order (slot: the inclusive scan of keep) and their rays."""
    k = wp.tid()
    if keep[k] != 0:
        s = slot[k] - 1
        q = path_in[k]
        path_out[s] = q
        o[s] = st.o[q]
        d[s] = st.d[q]
        t_max[s] = 3.0e38


@wp.kernel
def splat_unoccluded(t_max: wp.array(dtype=wp.float32), prim: wp.array(dtype=wp.int32),
                     contrib: wp.array(dtype=wp.vec3), pixel: wp.array(dtype=wp.int32), splat: wp.array(dtype=wp.vec3)):
    """Light tracing: the camera connections that reached it."""
    k = wp.tid()
    if t_max[k] > 0.0 and prim[k] < 0:
        wp.atomic_add(splat, pixel[k], contrib[k])


@wp.kernel
def add_unoccluded(per: int, base: int, path: wp.array(dtype=wp.int32), t_max: wp.array(dtype=wp.float32),
                   prim: wp.array(dtype=wp.int32), contrib: wp.array(dtype=wp.vec3), merged: wp.array(dtype=wp.int32),
                   merge_c: wp.array(dtype=wp.vec3), out: wp.array(dtype=wp.vec3)):
    """A camera vertex's unoccluded shadow rays (next-event, then the connections) and its merges,
    in the uber kernel's order."""
    k = wp.tid()
    c = base + path[k]
    color = out[c]
    for s in range(per):
        j = k * per + s
        if t_max[j] > 0.0 and prim[j] < 0:
            color += contrib[j]
    if merged[k] != 0:
        color += merge_c[k]
    out[c] = color


@functools.cache
def wavefront_kernels(kinds: tuple, merge: str = "kd-cells", features: PathFeatures = PathFeatures()):
    """(light_hit, camera_hit) for the scene's BSDF kinds, the merging index and its lights and
    camera (as vcm_kernels)."""
    F = path_funcs(kinds, merge, features)
    radiance_hit = light_funcs(features.lights)[2]
    is_delta, light_vertex, to_camera, light_scatter = F.is_delta, F.light_vertex, F.to_camera, F.light_scatter
    camera_vertex, nee, connection, merge_term, camera_scatter = (F.camera_vertex, F.nee, F.connection,
                                                                  F.merge_term, F.camera_scatter)

    @wp.kernel(module="unique")
    def light_hit(accel: KdAccel, sf: Surfaces, cam: CameraParams, cam_inv: wp.mat33, a_pix: float, n_light: float,
                  spp: int, max_len: int, rr_depth: int, slots: int, power: int, vm_weight: float, vc_weight: float,
                  use_vc: int, store: int, connect: int, lt_only: int, base: int, side: Side,
                  path: wp.array(dtype=wp.int32), t: wp.array(dtype=wp.float32), prim: wp.array(dtype=wp.int32),
                  st: PathState, keep: wp.array(dtype=wp.int32),
                  lv_pos: wp.array(dtype=wp.vec3), lv_thr: wp.array(dtype=wp.vec3), lv_wi: wp.array(dtype=wp.vec3),
                  lv_mis: wp.array(dtype=wp.vec3), lv_prim: wp.array(dtype=wp.int32),
                  lv_len: wp.array(dtype=wp.int32), lv_count: wp.array(dtype=wp.int32),
                  sh_o: wp.array(dtype=wp.vec3), sh_d: wp.array(dtype=wp.vec3), sh_t: wp.array(dtype=wp.float32),
                  sh_c: wp.array(dtype=wp.vec3), sh_px: wp.array(dtype=wp.int32)):
        """Queue entry k's segment: light_paths' loop body, its shadow ray to the camera in sh_*."""
        k = wp.tid()
        q = path[k]
        i = base + q
        sh_t[k] = 0.0
        keep[k] = 0
        rays = int(1)
        h = prim[k]
        if h >= 0:
            d = st.d[q]
            length = st.length[q]
            alive, v, m, thr = light_vertex(accel, sf, h, st.o[q], d, t[k], length, st.finite[q], st.m[q],
                                            st.thr[q], power)
            rng = st.rng[q]
            if alive != 0:
                if not is_delta(sf.bsdf, v.mat):
                    count = lv_count[i]
                    if store != 0 and count < slots:
                        keep_vertex(lv_pos, lv_thr, lv_wi, lv_mis, lv_prim, lv_len, i * slots + count, v, d, thr, m,
                                    length)
                        lv_count[i] = count + 1
                    if connect != 0:
                        seen, so, sd, stm, c, pixel, rng = to_camera(sf, cam, cam_inv, a_pix, n_light, spp, lt_only,
                                                                     vm_weight, power, v, m, thr, rng)
                        if seen != 0:
                            sh_o[k] = so
                            sh_d[k] = sd
                            sh_t[k] = stm
                            sh_c[k] = c
                            sh_px[k] = pixel
                            rays += 1
                if length + 2 <= max_len:
                    alive, rng, thr, m, o, d = light_scatter(sf, v, thr, m, length, rr_depth, rng, use_vc,
                                                             vm_weight, vc_weight, power)
                    if alive != 0:
                        set_state(st, q, o, d, thr, m, length + 1, rng)
                        keep[k] = 1
        wp.atomic_add(side.rays, 0, wp.int64(rays))

    @wp.kernel(module="unique")
    def camera_hit(accel: KdAccel, sf: Surfaces, L: VcmLights, max_len: int, rr_depth: int, slots: int, per: int,
                   power: int, vm_weight: float, vc_weight: float, use_vc: int, use_vm: int, lt_only: int,
                   vm_norm: float, radius: float, num_light: int, cells: KdCells, grid: wp.uint64,
                   merge_slot: wp.array(dtype=wp.int32), base: int, side: Side, path: wp.array(dtype=wp.int32),
                   t: wp.array(dtype=wp.float32), prim: wp.array(dtype=wp.int32), st: PathState,
                   keep: wp.array(dtype=wp.int32),
                   lv_pos: wp.array(dtype=wp.vec3), lv_thr: wp.array(dtype=wp.vec3), lv_wi: wp.array(dtype=wp.vec3),
                   lv_mis: wp.array(dtype=wp.vec3), lv_prim: wp.array(dtype=wp.int32),
                   lv_len: wp.array(dtype=wp.int32), lv_count: wp.array(dtype=wp.int32),
                   sh_o: wp.array(dtype=wp.vec3), sh_d: wp.array(dtype=wp.vec3), sh_t: wp.array(dtype=wp.float32),
                   sh_c: wp.array(dtype=wp.vec3), merged: wp.array(dtype=wp.int32),
                   merge_c: wp.array(dtype=wp.vec3), out: wp.array(dtype=wp.vec3)):
        """Queue entry k's segment: camera_paths' loop body, its shadow rays in sh_* (per a subpath:
        next-event, then connection e to slot 1 + e) and its merges in merge_c."""
        k = wp.tid()
        q = path[k]
        c = base + q
        first = k * per
        for s in range(per):
            sh_t[first + s] = 0.0
        merged[k] = 0
        keep[k] = 0
        rays = int(1)
        o = st.o[q]
        d = st.d[q]
        thr = st.thr[q]
        length = st.length[q]
        color = out[c]
        h = prim[k]
        if h < 0:
            le, direct_pdf, emission_pdf = radiance_hit(L, accel, h, o, d)
            if max3(le) > 0.0:
                color += emission_term(thr, le, st.m[q], direct_pdf, emission_pdf, length, use_vc, power)
        else:
            alive, valid, v, m = camera_vertex(accel, sf, h, o, d, t[k], st.m[q], power)
            if alive != 0:
                le, direct_pdf, emission_pdf = radiance_hit(L, accel, h, v.p, d)
                if max3(le) > 0.0:
                    color += emission_term(thr, le, m, direct_pdf, emission_pdf, length, use_vc, power)
                if lt_only == 0 and length < max_len and valid != 0:
                    rng = st.rng[q]
                    if not is_delta(sf.bsdf, v.mat):
                        if use_vc != 0:
                            lit, rng, so, sd, stm, cn = nee(L, accel, sf, v, m, thr, rng, vm_weight, power)
                            if lit != 0:
                                sh_o[first] = so
                                sh_d[first] = sd
                                sh_t[first] = stm
                                sh_c[first] = cn
                                rays += 1
                            lp = light_partner(c, num_light)
                            for e in range(lv_count[lp]):
                                j = lp * slots + e
                                if lv_len[j] + 1 + length > max_len:
                                    break
                                linked, co, cd, ct, cc = connection(accel, sf, v, m, thr, j, lv_pos, lv_thr, lv_wi,
                                                                    lv_mis, lv_prim, vm_weight, power)
                                if linked != 0:
                                    sh_o[first + 1 + e] = co
                                    sh_d[first + 1 + e] = cd
                                    sh_t[first + 1 + e] = ct
                                    sh_c[first + 1 + e] = cc
                                    rays += 1
                        if use_vm != 0:
                            merge_c[k] = merge_term(sf, v, m, thr * cutout_merge_weight(accel, v), length, max_len,
                                                    vc_weight, power, vm_norm, radius, cells, grid, merge_slot,
                                                    lv_pos, lv_thr, lv_wi, lv_mis, lv_len)
                            merged[k] = 1
                    alive, rng, thr, m, o, d = camera_scatter(sf, v, thr, m, length, rr_depth, rng, use_vc,
                                                              vm_weight, vc_weight, power)
                    if alive != 0:
                        set_state(st, q, o, d, thr, m, length + 1, rng)
                        keep[k] = 1
        out[c] = color
        wp.atomic_add(side.rays, 0, wp.int64(rays))

    return light_hit, camera_hit


class _Stream:
    """A chunk's arrays: state, two queues, survivor flags and their scan, rays, `per` shadow rays
    a subpath (their contributions, and a light subpath's pixel or a camera subpath's merges)."""

    def __init__(self, n: int, per: int, dev):
        def vec3(k):
            return wp.empty(k, dtype=wp.vec3, device=dev)

        def i32(k):
            return wp.empty(k, dtype=wp.int32, device=dev)
        self.st = PathState()
        self.st.o, self.st.d, self.st.thr, self.st.m = vec3(n), vec3(n), vec3(n), vec3(n)
        self.st.length, self.st.finite = i32(n), i32(n)
        self.st.rng = wp.empty(n, dtype=wp.uint32, device=dev)
        self.path = [i32(n), i32(n)]
        self.keep, self.slot = i32(n), i32(n)
        self.o, self.d, self.t_max = vec3(n), vec3(n), wp.empty(n, dtype=wp.float32, device=dev)
        k = n * max(per, 1)
        self.sh_o, self.sh_d, self.sh_c = vec3(k), vec3(k), vec3(k)
        self.sh_t = wp.empty(k, dtype=wp.float32, device=dev)
        self.sh_px, self.merged, self.merge = i32(n), i32(n), vec3(n)
        self.capacity = n


class WavefrontPaths:
    """A BidirectionalRunner's subpaths in its layout (runner.py drives the pass; these its two halves)."""

    def __init__(self, runner, layout, kinds: tuple, merge: str, features: PathFeatures):
        self.r = runner
        self.layout = layout
        self.k_light_hit, self.k_camera_hit = wavefront_kernels(kinds, merge, features)
        self.per = 1 + runner.slots if runner.use_vc else 0  # a camera vertex's shadow rays: next-event, connections
        self.no_timer = StageTimer(runner.device, enabled=False)
        self.light = self.camera = None
        self.chunk = {}  # the last pass's subpaths a chunk ("light", "camera")

    def kernels(self) -> list:
        """Every kernel a pass launches (to load up front), the layout's included."""
        return [light_begin, camera_begin, next_rays, splat_unoccluded, add_unoccluded, self.k_light_hit,
                self.k_camera_hit, *self.layout.kernels(self.r.tracer, "primary+shadow")]

    def _stream(self, name: str, n: int, per: int) -> _Stream:
        self.chunk[name] = n
        s = getattr(self, name)
        if s is None or s.capacity < n:
            s = _Stream(n, per, self.r.device)
            setattr(self, name, s)
        return s

    def _trace(self, o, d, t_max, kind: str):
        return trace_cutouts(self.layout, self.r.tracer, o, d, t_max, kind, self.no_timer)

    def _survivors(self, s: _Stream, m: int, cur: int) -> int:
        """Queue s.path[cur][:m]'s survivors to s.path[1 - cur] with their rays: how many."""
        wp.utils.array_scan(s.keep[:m], s.slot[:m], inclusive=True)
        self.r.launch(next_rays, m, [s.keep, s.slot, s.path[cur], s.path[1 - cur], s.st, s.o, s.d, s.t_max])
        return int(s.slot[m - 1:m].numpy()[0])

    def light_paths(self, n_light: int, seed: int, seq_first, seq_seed: int, coherent: int, w: dict, lv: list):
        """The pass's n_light light subpaths: their vertices to lv, light tracing to runner.splat."""
        r, p = self.r, self.r.params
        chunk = chunk_size(n_light, p.memory_budget, LIGHT_PATH_BYTES)
        s = self._stream("light", chunk, 1)
        connect = int(r.use_vc or r.lt_only)
        for base in range(0, n_light, chunk):
            n = min(chunk, n_light - base)
            r.launch(light_begin, n, [r.lights, r.tracer.accel, base, seed, seq_first, seq_seed, coherent,
                                      p.cone_angle, w["hit_weight"], w["power"], r.max_len, s.st, s.path[0], s.keep,
                                      r.lv_count])
            cur = 1
            m = self._survivors(s, n, 0)
            while m > 0:
                t, prim = self._trace(s.o[:m], s.d[:m], s.t_max[:m], "closest")
                r.launch(self.k_light_hit, m, [
                    r.tracer.accel, r.sf, r.cam, r.cam_inv, r.a_pix, float(n_light), p.spp, r.max_len, p.rr_depth,
                    r.slots, w["power"], w["vm_weight"], w["vc_weight"], r.use_vc, r.store, connect, r.lt_only, base,
                    r.side, s.path[cur], t, prim, s.st, s.keep, *lv, s.sh_o, s.sh_d, s.sh_t, s.sh_c, s.sh_px])
                if connect:
                    _, sprim = self._trace(s.sh_o[:m], s.sh_d[:m], s.sh_t[:m], "any")
                    r.launch(splat_unoccluded, m, [s.sh_t, sprim, s.sh_c, s.sh_px, r.splat])
                m = self._survivors(s, m, cur)
                cur = 1 - cur

    def camera_paths(self, n_light: int, seed: int, pass_k: int, seq_seed: int, w: dict, use_vm: int, vm_norm: float,
                     radius: float, merge_args: list, lv: list):
        """The pass's camera subpaths to runner.colors (camera_paths' arguments)."""
        r, p, per = self.r, self.r.params, self.per
        chunk = chunk_size(r.n_camera, p.memory_budget, camera_path_bytes(per))
        s = self._stream("camera", chunk, per)
        for base in range(0, r.n_camera, chunk):
            n = min(chunk, r.n_camera - base)
            r.launch(camera_begin, n, [r.cam, r.a_pix, float(n_light), p.spp, base, seed, pass_k, seq_seed,
                                       w["power"], s.st, s.path[0], s.keep, r.colors])
            cur = 1
            m = self._survivors(s, n, 0)
            while m > 0:
                t, prim = self._trace(s.o[:m], s.d[:m], s.t_max[:m], "closest")
                r.launch(self.k_camera_hit, m, [
                    r.tracer.accel, r.sf, r.lights, r.max_len, p.rr_depth, r.slots, per, w["power"], w["vm_weight"],
                    w["vc_weight"], r.use_vc, use_vm, r.lt_only, vm_norm, float(radius), int(n_light), *merge_args,
                    base, r.side, s.path[cur], t, prim, s.st, s.keep, *lv, s.sh_o, s.sh_d, s.sh_t, s.sh_c, s.merged,
                    s.merge, r.colors])
                sprim = s.keep  # no shadow rays (per 0): not read
                if per:
                    _, sprim = self._trace(s.sh_o[:m * per], s.sh_d[:m * per], s.sh_t[:m * per], "any")
                if per or use_vm:
                    r.launch(add_unoccluded, m, [per, base, s.path[cur], s.sh_t, sprim, s.sh_c, s.merged, s.merge,
                                                 r.colors])
                m = self._survivors(s, m, cur)
                cur = 1 - cur
