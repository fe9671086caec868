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
from ..errors import check_params
from ..traversal.common import KdAccel, Side, make_side
from .common import FrameResult, Shading, make_shading, pixel_ray, shade_hit
from .registry import Layout, register


@dataclass(frozen=True)
class UberParams:
    """Launch and compile configuration. The paper holds registers and occupancy to matter most
    for the uber kernel; on a given GPU that is a hypothesis to measure: `block_dim` threads per
    block, `max_registers` (CUDA __maxnreg__; 0 = the compiler's choice) trades registers
    (spills to local memory) against resident warps, `max_blocks` > 0 runs that many blocks
    over all rays in a grid-stride loop (persistent threads, Aila & Laine 2009, with a static
    schedule), `grid_stride` false compiles Warp's lean one-ray-per-thread kernel instead,
    `fast_math` compiles with --use_fast_math."""
    block_dim: int = 256
    max_registers: int = 0
    max_blocks: int = 0
    grid_stride: bool = True
    fast_math: bool = False

    @classmethod
    def from_params(cls, d: dict) -> "UberParams":
        d = check_params(cls, d)
        p = cls(int(d.pop("block_dim", cls.block_dim)), int(d.pop("max_registers", cls.max_registers)),
                int(d.pop("max_blocks", cls.max_blocks)), bool(d.pop("grid_stride", cls.grid_stride)),
                bool(d.pop("fast_math", cls.fast_math)))
        if p.block_dim < 32 or p.block_dim > 1024 or p.block_dim % 32:
            raise ValueError(f"block_dim must be a multiple of 32 in 32..1024 (got {p.block_dim})")
        if p.max_registers and not 16 <= p.max_registers <= 255:
            raise ValueError(f"max_registers must be 0 or in 16..255 (got {p.max_registers})")
        if p.max_blocks < 0:
            raise ValueError(f"max_blocks must be >= 0 (got {p.max_blocks})")
        if p.max_blocks and not p.grid_stride:
            raise ValueError("max_blocks needs grid_stride (a lean kernel cannot loop over rays)")
        return p

    def compile_key(self) -> tuple:
        return (self.max_registers, self.grid_stride, self.fast_math)

    def launch_options(self) -> dict:
        return {"block_dim": self.block_dim, **({"max_blocks": self.max_blocks} if self.max_blocks else {})}


def _kernel_options(max_registers: int = 0, grid_stride: bool = True, fast_math: bool = False) -> dict:
    opts = {"cuda_max_registers": max_registers} if max_registers else {}
    if not grid_stride:
        opts["grid_stride"] = False
    if fast_math:
        opts["module_options"] = {"fast_math": True}
    return opts


@functools.cache
def rays_kernel(walk, key: tuple = ()):
    @wp.kernel(module="unique", **_kernel_options(*key))
    def trace_rays(accel: KdAccel, side: Side, o: wp.array(dtype=wp.vec3), d: wp.array(dtype=wp.vec3),
                   t_max: wp.array(dtype=wp.float32), t_out: wp.array(dtype=wp.float32),
                   prim_out: wp.array(dtype=wp.int32)):
        i = wp.tid()
        t, prim = walk(accel, side, i, o[i], d[i], 0.0, t_max[i])
        if prim < 0:
            t = wp.inf
        t_out[i] = t
        prim_out[i] = prim
    return trace_rays


@functools.cache
def frame_kernel(closest, any_hit, shadow: bool, key: tuple = ()):
    @wp.kernel(module="unique", **_kernel_options(*key))
    def uber_frame(accel: KdAccel, side: Side, sh: Shading, cam: CameraParams, t_out: wp.array(dtype=wp.float32),
                   prim_out: wp.array(dtype=wp.int32), colour: wp.array(dtype=wp.vec3),
                   shadow_count: wp.array(dtype=wp.int32)):
        i = wp.tid()
        d = pixel_ray(cam, i)
        t, prim = closest(accel, side, i, cam.origin, d, 0.0, 3.0e38)
        c = wp.vec3(0.0)
        if prim >= 0:
            base, n, so, sd, st = shade_hit(accel, sh, cam.origin, d, t, prim)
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
    return uber_frame


class Uber(Layout):
    name = "uber"
    Params = UberParams

    def kernels(self, tracer, ray_type: str, stats: bool = False):
        s = tracer.strategy
        return [frame_kernel(s.walk("closest", stats), s.walk("any", stats), ray_type == "primary+shadow",
                             self.params.compile_key())]

    def trace(self, tracer, o, d, t_max, kind: str, timer, stats: bool = False, side=None):
        n = o.shape[0]
        dev = tracer.device
        side = side or make_side(n, stats, 0, dev)
        t = wp.empty(n, dtype=wp.float32, device=dev)
        prim = wp.empty(n, dtype=wp.int32, device=dev)
        with timer.stage("trace"):
            wp.launch(rays_kernel(tracer.strategy.walk(kind, stats), self.params.compile_key()), n,
                      inputs=[tracer.accel, side, o, d, t_max, t, prim], device=dev, **self.params.launch_options())
        return t, prim

    def frame(self, tracer, ray_type: str, timer, stats: bool = False, buffers=None) -> FrameResult:
        scene = tracer.scene
        cam = scene.camera
        n = cam.width * cam.height
        dev = tracer.device
        b = buffers or FrameBuffers.alloc(scene, dev, n, stats)
        b.shadow_count.zero_()
        with timer.stage("frame"):
            wp.launch(self.kernels(tracer, ray_type, stats)[0], n,
                      inputs=[tracer.accel, b.side, b.shading, cam.warp_params(), b.t, b.prim, b.colour,
                              b.shadow_count], device=dev, **self.params.launch_options())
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
