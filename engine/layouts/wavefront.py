"""`wavefront`: the frame as a queue of lean kernels (Laine, Karras & Aila 2013, "Megakernels
considered harmful"; van Antwerpen 2011 for ray streams).

The uber kernel holds traversal, shading and the shadow ray in one kernel, so its registers are
the maximum over all of them and a warp waits for its slowest ray's shadow. Here each stage is
its own kernel over a compacted stream of rays: camera rays; the traversal-only closest-hit
kernel on them (the uber layout's `rays_kernel`, so every strategy and its UberParams apply,
warp-bvh included); shading, which flags the hits that cast a shadow ray; an order-keeping
compaction of those rays (a scan of the flags: a warp's shadow rays stay neighbours,
as their pixels were); the any-hit kernel on exactly that many rays; and a resolve that darkens
the shadowed pixels. The shadow-ray count is read back once a frame to size the any-hit launch.

Colours, distances and primitives are those of the uber frame bit for bit: the same walks on the
same rays, the same shading function.
"""
from __future__ import annotations

import warp as wp

from ..camera import CameraParams
from ..traversal.common import KdAccel, make_side
from .common import FrameResult, Shading, camera_rays, shade_pixel
from .registry import register
from .uber import FrameBuffers, Uber, UberParams


@wp.kernel
def shade_flag(accel: KdAccel, sh: Shading, cam: CameraParams, d: wp.array(dtype=wp.vec3),
               t: wp.array(dtype=wp.float32), prim: wp.array(dtype=wp.int32), shadow: int,
               colour: wp.array(dtype=wp.vec3), so: wp.array(dtype=wp.vec3), sd: wp.array(dtype=wp.vec3),
               st: wp.array(dtype=wp.float32), flag: wp.array(dtype=wp.int32)):
    """The split layout's shading (common.shade_pixel), its shadow rays flagged for the compaction
    instead of counted with an atomic."""
    i = wp.tid()
    flag[i] = shade_pixel(accel, sh, cam, d, t, prim, shadow, colour, so, sd, st, i)


@wp.kernel
def compact_shadow(flag: wp.array(dtype=wp.int32), slot: wp.array(dtype=wp.int32),
                   so: wp.array(dtype=wp.vec3), sd: wp.array(dtype=wp.vec3), st: wp.array(dtype=wp.float32),
                   qo: wp.array(dtype=wp.vec3), qd: wp.array(dtype=wp.vec3), qt: wp.array(dtype=wp.float32),
                   pixel: wp.array(dtype=wp.int32)):
    """Flagged rays to their slots of the queue (slot: the inclusive scan of the flags, so the
    last one is the queue's length)."""
    i = wp.tid()
    if flag[i] != 0:
        k = slot[i] - 1
        qo[k] = so[i]
        qd[k] = sd[i]
        qt[k] = st[i]
        pixel[k] = i


@wp.kernel
def resolve_shadow(pixel: wp.array(dtype=wp.int32), sprim: wp.array(dtype=wp.int32),
                   colour: wp.array(dtype=wp.vec3)):
    k = wp.tid()
    if sprim[k] >= 0:
        colour[pixel[k]] = wp.vec3(0.0)


class Wavefront(Uber):
    """The uber layout's traversal kernels and parameters, the frame cut into a kernel queue."""
    name = "wavefront"
    Params = UberParams

    def kernels(self, tracer, ray_type: str, stats: bool = False):
        if ray_type in ("closest", "any"):
            return self.kernels_for(tracer.strategy, ray_type, stats)
        ks = [camera_rays, *self.kernels_for(tracer.strategy, "closest", stats), shade_flag]
        if ray_type == "primary+shadow":
            ks += [compact_shadow, *self.kernels_for(tracer.strategy, "any", stats), resolve_shadow]
        return ks

    def frame(self, tracer, ray_type: str, timer, stats: bool = False, buffers=None) -> FrameResult:
        scene = tracer.scene
        cam = scene.camera
        n = cam.width * cam.height
        dev = tracer.device
        b = buffers or FrameBuffers.alloc(scene, dev, n, False)
        q = _Queue.alloc(n, dev)
        cp = cam.warp_params()
        with timer.stage("shading"):
            wp.launch(camera_rays, n, inputs=[cp, q.o, q.d, q.t_max], device=dev)
        t, prim = self.trace(tracer, q.o, q.d, q.t_max, "closest", timer)
        shadow = ray_type == "primary+shadow"
        with timer.stage("shading"):
            wp.launch(shade_flag, n, inputs=[self._accel(tracer), b.shading, cp, q.d, t, prim, int(shadow), b.colour,
                                             q.so, q.sd, q.st, q.flag], device=dev)
        m = 0
        if shadow:
            with timer.stage("shading"):
                wp.utils.array_scan(q.flag, q.slot, inclusive=True)
                wp.launch(compact_shadow, n, inputs=[q.flag, q.slot, q.so, q.sd, q.st, q.qo, q.qd, q.qt, q.pixel],
                          device=dev)
            m = int(q.slot[n - 1:].numpy()[0]) if n else 0   # the queue's length sizes the any-hit launch
            if m:
                _, sprim = self.trace(tracer, q.qo[:m], q.qd[:m], q.qt[:m], "any", timer,
                                      side=make_side(m, False, 0, dev))
                with timer.stage("shading"):
                    wp.launch(resolve_shadow, m, inputs=[q.pixel[:m], sprim, b.colour], device=dev)
        return FrameResult(t.numpy(), prim.numpy(), b.colour.numpy(), n + m)


class _Queue:
    """The frame's ray streams: camera rays, per-pixel shadow rays and their compacted queue."""

    @classmethod
    def alloc(cls, n: int, dev):
        q = cls()
        q.o, q.d, q.so, q.sd, q.qo, q.qd = (wp.empty(n, dtype=wp.vec3, device=dev) for _ in range(6))
        q.t_max, q.st, q.qt = (wp.empty(n, dtype=wp.float32, device=dev) for _ in range(3))
        q.flag, q.slot, q.pixel = (wp.empty(n, dtype=wp.int32, device=dev) for _ in range(3))
        return q


register(Wavefront)
