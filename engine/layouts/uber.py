"""`uber`: one kernel per ray batch does traversal, intersection and shading.

The walk alternates between its traverse and intersect phases inside one loop (the
per-ray state of the paper's uber-kernel is the walk's local state), and the frame kernel
also shades and casts the shadow ray, so register use is the maximum over all parts.
"""
from __future__ import annotations

import functools
from dataclasses import dataclass

import warp as wp

from ..camera import CameraParams
from ..errors import check_bool, check_params
from ..traversal.common import KdAccel, Side, ensure_ref_verts4, ensure_tri_verts4, ensure_woop4, make_side
from ..traversal.native import next_work
from .common import FrameResult, Shading, make_shading, pixel_camera_ray, shade_hit
from .registry import Layout, register


@dataclass(frozen=True)
class UberParams:
    """Launch and compile configuration. The paper holds registers and occupancy to matter most
    for the uber kernel; on a given GPU that is a hypothesis to measure: `block_dim` threads per
    block, `max_registers` (CUDA __maxnreg__; 0 = the compiler's choice) trades registers
    (spills to local memory) against resident warps, `max_blocks` > 0 runs that many blocks
    over all rays (persistent threads, Aila & Laine 2009), `work_fetch` how they share the
    rays: "static" a grid-stride loop, "dynamic" each warp takes the next rays from a global
    counter (one atomic per warp), so warps that finish early take more (load balance),
    `grid_stride` false compiles Warp's lean one-ray-per-thread kernel instead, `fast_math`
    compiles with --use_fast_math, `vector_loads` reads a node in one 64-bit load and a
    triangle in three 128-bit loads (engine/traversal/native.py; kd-tree walks only); unset,
    the strategy's `vector_loads_default` decides: on for local-stack and ropes, which
    measured 9-20% faster with them on an H100, and for kd-restart (not measured); off for
    short-stack, which measured slower (reports/traversal, reports/traversal-scenes).
    `triangles` = "indexed" reads a leaf's triangles through leaf_tris from one float4 record
    per triangle, in 128-bit loads, instead of from the per-reference copies in leaf order
    ("inline"): one dependent load more, a quarter of the memory (kd-tree walks only).
    `leaf_refs` = "node" takes a leaf's reference range from the leaf node's second word
    (common.pack_leaf_ranges) instead of leaf_begin, one dependent load fewer per leaf
    (local-stack, short-stack and ropes; the others load leaf_begin as before).
    `intersection` = "woop" tests each triangle on its precomputed unit-triangle transform
    (Woop 2004, as in Aila & Laine 2009; common.woop_records, 48 bytes a record like the
    vertices) instead of the watertight test on its vertices: fewer operations and t first, but
    not watertight, so its rows are validated by the peers' rule (harness/bench/frames.py)."""
    block_dim: int = 256
    max_registers: int = 0
    max_blocks: int = 0
    grid_stride: bool = True
    fast_math: bool = False
    vector_loads: bool | None = None  # None: the strategy's default (TraversalStrategy.vector_loads_default)
    work_fetch: str = "static"
    triangles: str = "inline"
    leaf_refs: str = "array"
    intersection: str = "watertight"

    @classmethod
    def from_params(cls, d: dict) -> "UberParams":
        d = check_params(cls, d)
        for k in ("grid_stride", "fast_math", "vector_loads"):
            if k in d:
                d[k] = check_bool(k, d[k])
        p = cls(int(d.pop("block_dim", cls.block_dim)), int(d.pop("max_registers", cls.max_registers)),
                int(d.pop("max_blocks", cls.max_blocks)), bool(d.pop("grid_stride", cls.grid_stride)),
                bool(d.pop("fast_math", cls.fast_math)),
                None if (v := d.pop("vector_loads", cls.vector_loads)) is None else bool(v),
                str(d.pop("work_fetch", cls.work_fetch)), str(d.pop("triangles", cls.triangles)),
                str(d.pop("leaf_refs", cls.leaf_refs)), str(d.pop("intersection", cls.intersection)))
        if p.block_dim < 32 or p.block_dim > 1024 or p.block_dim % 32:
            raise ValueError(f"block_dim must be a multiple of 32 in 32..1024 (got {p.block_dim})")
        if p.max_registers and not 16 <= p.max_registers <= 255:
            raise ValueError(f"max_registers must be 0 or in 16..255 (got {p.max_registers})")
        if p.max_blocks < 0:
            raise ValueError(f"max_blocks must be >= 0 (got {p.max_blocks})")
        if p.max_blocks and not p.grid_stride:
            raise ValueError("max_blocks needs grid_stride (a lean kernel cannot loop over rays)")
        if p.work_fetch not in WORK_FETCH:
            raise ValueError(f"work_fetch must be one of {', '.join(WORK_FETCH)} (got {p.work_fetch!r})")
        if p.triangles not in TRIANGLES:
            raise ValueError(f"triangles must be one of {', '.join(TRIANGLES)} (got {p.triangles!r})")
        if p.leaf_refs not in LEAF_REFS:
            raise ValueError(f"leaf_refs must be one of {', '.join(LEAF_REFS)} (got {p.leaf_refs!r})")
        if p.intersection not in INTERSECTIONS:
            raise ValueError(f"intersection must be one of {', '.join(INTERSECTIONS)} (got {p.intersection!r})")
        if p.work_fetch == "dynamic" and not p.max_blocks:
            raise ValueError('work_fetch = "dynamic" needs max_blocks (persistent threads)')
        return p

    def loads(self, strategy) -> bool:
        """Whether this launch reads with vector loads: as set, else the strategy's default."""
        return strategy.vector_loads_default if self.vector_loads is None else self.vector_loads

    def walk(self, strategy, kind: str, stats: bool):
        """The strategy's walk for leaf handler `kind` with these loads and triangle records."""
        return strategy.walk(kind, stats, self.loads(strategy), self.triangles, self.leaf_refs, self.intersection)

    def compile_key(self) -> tuple:
        return (self.max_registers, self.grid_stride, self.fast_math)

    @property
    def dynamic(self) -> bool:
        return self.work_fetch == "dynamic"

    def launch_dim(self, n: int) -> int:
        """Threads to launch for n rays: n, or with dynamic fetching one thread per ray up to
        the persistent grid (whole warps, so that a warp's lanes fetch together)."""
        if not self.dynamic:
            return n
        return min(self.max_blocks * self.block_dim, -(-n // 32) * 32)

    def launch_options(self) -> dict:
        return {"block_dim": self.block_dim, **({"max_blocks": self.max_blocks} if self.max_blocks else {})}


WORK_FETCH = ("static", "dynamic")
TRIANGLES = ("inline", "indexed")
LEAF_REFS = ("array", "node")
INTERSECTIONS = ("watertight", "woop")


def _kernel_options(max_registers: int = 0, grid_stride: bool = True, fast_math: bool = False) -> dict:
    opts = {"cuda_max_registers": max_registers} if max_registers else {}
    if not grid_stride:
        opts["grid_stride"] = False
    if fast_math:
        opts["module_options"] = {"fast_math": True}
    return opts


@functools.cache
def rays_kernel(walk, key: tuple = (), dynamic: bool = False):
    @wp.func
    def trace_ray(accel: KdAccel, side: Side, o: wp.array(dtype=wp.vec3), d: wp.array(dtype=wp.vec3),
                  t_max: wp.array(dtype=wp.float32), t_out: wp.array(dtype=wp.float32),
                  prim_out: wp.array(dtype=wp.int32), i: int):
        t, prim = walk(accel, side, i, o[i], d[i], 0.0, t_max[i])
        if prim < 0:
            t = wp.inf
        t_out[i] = t
        prim_out[i] = prim

    if dynamic:
        @wp.kernel(module="unique", **_kernel_options(*key))
        def trace_rays(accel: KdAccel, side: Side, o: wp.array(dtype=wp.vec3), d: wp.array(dtype=wp.vec3),
                       t_max: wp.array(dtype=wp.float32), t_out: wp.array(dtype=wp.float32),
                       prim_out: wp.array(dtype=wp.int32), next_ray: wp.array(dtype=wp.int32)):
            n = o.shape[0]
            i = next_work(next_ray)
            while i < n:
                trace_ray(accel, side, o, d, t_max, t_out, prim_out, i)
                i = next_work(next_ray)
    else:
        @wp.kernel(module="unique", **_kernel_options(*key))
        def trace_rays(accel: KdAccel, side: Side, o: wp.array(dtype=wp.vec3), d: wp.array(dtype=wp.vec3),
                       t_max: wp.array(dtype=wp.float32), t_out: wp.array(dtype=wp.float32),
                       prim_out: wp.array(dtype=wp.int32)):
            trace_ray(accel, side, o, d, t_max, t_out, prim_out, wp.tid())
    return trace_rays


@functools.cache
def frame_kernel(closest, any_hit, shadow: bool, key: tuple = (), dynamic: bool = False):
    @wp.func
    def frame_pixel(accel: KdAccel, side: Side, sh: Shading, cam: CameraParams, t_out: wp.array(dtype=wp.float32),
                    prim_out: wp.array(dtype=wp.int32), colour: wp.array(dtype=wp.vec3),
                    shadow_count: wp.array(dtype=wp.int32), i: int):
        o, d = pixel_camera_ray(cam, i)
        t, prim = closest(accel, side, i, o, d, 0.0, 3.0e38)
        c = wp.vec3(0.0)
        if prim >= 0:
            base, n, so, sd, st = shade_hit(accel, sh, o, d, t, prim)
            c = base
            if wp.static(shadow):
                if st > 0.0:
                    wp.atomic_add(shadow_count, 0, 1)
                    ts, ps = any_hit(accel, side, i, so, sd, 0.0, st)
                    if ps >= 0:
                        c = wp.vec3(0.0)
        else:
            t = wp.inf
        t_out[i] = t
        prim_out[i] = prim
        colour[i] = c

    if dynamic:
        @wp.kernel(module="unique", **_kernel_options(*key))
        def uber_frame(accel: KdAccel, side: Side, sh: Shading, cam: CameraParams, t_out: wp.array(dtype=wp.float32),
                       prim_out: wp.array(dtype=wp.int32), colour: wp.array(dtype=wp.vec3),
                       shadow_count: wp.array(dtype=wp.int32), next_pixel: wp.array(dtype=wp.int32)):
            n = cam.width * cam.height
            i = next_work(next_pixel)
            while i < n:
                frame_pixel(accel, side, sh, cam, t_out, prim_out, colour, shadow_count, i)
                i = next_work(next_pixel)
    else:
        @wp.kernel(module="unique", **_kernel_options(*key))
        def uber_frame(accel: KdAccel, side: Side, sh: Shading, cam: CameraParams, t_out: wp.array(dtype=wp.float32),
                       prim_out: wp.array(dtype=wp.int32), colour: wp.array(dtype=wp.vec3),
                       shadow_count: wp.array(dtype=wp.int32)):
            frame_pixel(accel, side, sh, cam, t_out, prim_out, colour, shadow_count, wp.tid())
    return uber_frame


class Uber(Layout):
    name = "uber"
    Params = UberParams

    def kernels(self, tracer, ray_type: str, stats: bool = False):
        return self.kernels_for(tracer.strategy, ray_type, stats)

    def trace_kernels(self, tracer, kind: str, stats: bool = False):
        return self.kernels_for(tracer.strategy, kind, stats)

    def kernels_for(self, strategy, ray_type: str, stats: bool = False) -> list:
        """The kernel for `ray_type` (a frame's, or the traversal-only closest / any) of a
        strategy: they depend on nothing else, so they can be compiled before any scene exists
        (harness.bench.rays.preload_kernels)."""
        p = self.params
        if ray_type in ("closest", "any"):
            return [rays_kernel(p.walk(strategy, ray_type, stats), p.compile_key(), p.dynamic)]
        return [frame_kernel(p.walk(strategy, "closest", stats), p.walk(strategy, "any", stats),
                             ray_type == "primary+shadow", p.compile_key(), p.dynamic)]

    def _accel(self, tracer):
        if tracer.strategy.uses_kdtree:
            if self.params.intersection == "woop":
                tracer.accel = ensure_woop4(tracer.accel, tracer.device, self.params.triangles == "indexed")
            elif self.params.triangles == "indexed":
                tracer.accel = ensure_tri_verts4(tracer.accel, tracer.device)
            if self.params.loads(tracer.strategy):
                tracer.accel = ensure_ref_verts4(tracer.accel, tracer.device)
        return tracer.accel

    def _counter(self, dev) -> list:
        """The dynamic schedule's work counter, zeroed before each launch (outside the timed
        stage: the memset is a launch of its own)."""
        return [wp.zeros(1, dtype=wp.int32, device=dev)] if self.params.dynamic else []

    def trace(self, tracer, o, d, t_max, kind: str, timer, stats: bool = False, side=None):
        n = o.shape[0]
        dev = tracer.device
        p = self.params
        side = side or make_side(n, stats, 0, dev)
        t = wp.empty(n, dtype=wp.float32, device=dev)
        prim = wp.empty(n, dtype=wp.int32, device=dev)
        accel = self._accel(tracer)
        counter = self._counter(dev)
        with timer.stage("trace"):
            wp.launch(self.trace_kernels(tracer, kind, stats)[0], p.launch_dim(n),
                      inputs=[accel, side, o, d, t_max, t, prim, *counter], device=dev, **p.launch_options())
        return t, prim

    def frame(self, tracer, ray_type: str, timer, stats: bool = False, buffers=None) -> FrameResult:
        scene = tracer.scene
        cam = scene.camera
        n = cam.width * cam.height
        dev = tracer.device
        b = buffers or FrameBuffers.alloc(scene, dev, n, stats)
        b.shadow_count.zero_()
        accel = self._accel(tracer)
        counter = self._counter(dev)
        with timer.stage("frame"):
            wp.launch(self.kernels(tracer, ray_type, stats)[0], self.params.launch_dim(n),
                      inputs=[accel, b.side, b.shading, cam.warp_params(), b.t, b.prim, b.colour,
                              b.shadow_count, *counter], device=dev, **self.params.launch_options())
        return b.result(n)


@dataclass
class FrameBuffers:
    """Device buffers of one frame, allocated once and reused across repeats."""
    side: Side
    shading: Shading
    t: wp.array
    prim: wp.array
    colour: wp.array
    shadow_count: wp.array

    @classmethod
    def alloc(cls, scene, dev, n: int, stats: bool):
        return cls(make_side(n, stats, 0, dev), make_shading(scene, dev), wp.empty(n, dtype=wp.float32, device=dev),
                   wp.empty(n, dtype=wp.int32, device=dev), wp.empty(n, dtype=wp.vec3, device=dev),
                   wp.zeros(1, dtype=wp.int32, device=dev))

    def result(self, n: int) -> FrameResult:
        return FrameResult(self.t.numpy(), self.prim.numpy(), self.colour.numpy(),
                           n + int(self.shadow_count.numpy()[0]))


register(Uber)
