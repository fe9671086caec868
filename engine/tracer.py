"""Tracer: one scene's kd-tree on one device, and kernels that cast rays with a chosen strategy.

Kernels are built per (strategy, ray kind, stats) by factories that close over the
strategy's walk function, so each combination compiles to its own specialised kernel.
"""
from __future__ import annotations

import functools
import logging
import time

import numpy as np
import warp as wp

from .camera import CameraParams, camera_ray
from .device import MAX_PIXELS, check_resolution, init_warp, resolve_device  # noqa: F401  (the tracer's own names too)
from .errors import PhotonbenchError, unknown
from .scene.cutouts import has_cutouts
from .traversal import get_strategy
from .traversal.common import DeviceGeometry, KdAccel, Side, geometric_normal, make_side, upload_kdtree

log = logging.getLogger("photonbench")

def kdtree_for(scene, kd_params=None, progress: bool = False, device: str | None = None):
    """The scene's kd-tree for `device`, from the on-disk cache (keyed by geometry hash, the
    resolved builder and the parameters) or built by that builder (on `device` for gpu)."""
    import hashlib

    import dataclasses

    from .accel.kdtree import KdParams, KdTree, build_tree, depth_first_order
    from .scene import cache_dir
    params = kd_params or KdParams()
    # "auto" becomes cpu or gpu here: the two builders' trees never share a cache file
    params = dataclasses.replace(params, builder=params.resolved_builder(device))
    if params.node_order != "bfs":  # the same tree in another memory order: reorder the cached one
        return depth_first_order(kdtree_for(scene, dataclasses.replace(params, node_order="bfs"), progress, device))
    key = hashlib.sha256(f"{scene.geometry_hash()}|{params!r}".encode()).hexdigest()[:20]
    path = cache_dir() / f"kdtree-{key}.npz"
    if path.exists():
        try:
            tree = KdTree.load(path)
            tree.stats["cached"] = True
            return tree
        except Exception:
            path.unlink(missing_ok=True)
    tree = build_tree(scene.v0, scene.v1, scene.v2, params, device=device, progress=progress)
    tree.save(path)
    tree.stats["cached"] = False
    return tree


def single_leaf_tree(scene):
    """A one-leaf 'tree' for strategies that bring their own accelerator (keeps KdAccel valid)."""
    from .accel.kdtree import KdTree
    n = scene.num_triangles
    b = scene.bounds.astype(np.float32)
    return KdTree(node_split=np.zeros(1, np.float32), node_info=np.array([3], np.int32),
                  leaf_begin=np.array([0, n], np.int32), leaf_tris=np.arange(n, dtype=np.int32),
                  leaf_bounds=b[None], bounds=b, stats={"cached": False})


@functools.cache
def primary_kernel(walk):
    @wp.kernel(module="unique")
    def trace_primary(accel: KdAccel, cam: CameraParams, t_out: wp.array(dtype=wp.float32),
                      prim_out: wp.array(dtype=wp.int32), n_out: wp.array(dtype=wp.vec3), side: Side):
        i = wp.tid()
        x = i % cam.width
        y = i // cam.width
        o, d = camera_ray(cam, (float(x) + 0.5) / float(cam.width), (float(y) + 0.5) / float(cam.height),
                          wp.vec2(0.5, 0.5))
        t, prim = walk(accel, side, i, o, d, 0.0, 3.0e38)
        if prim >= 0:
            t_out[i] = t
            n_out[i] = geometric_normal(accel.v0[prim], accel.v1[prim], accel.v2[prim])
        else:
            t_out[i] = wp.inf
            n_out[i] = wp.vec3(0.0)
        prim_out[i] = prim
    return trace_primary


class Tracer:
    """Owns the device copies of a scene's triangles and kd-tree for one strategy."""

    def __init__(self, scene, strategy: str = "local-stack", device: str | None = None,
                 strategy_params: dict | None = None, kd_params=None, progress: bool = False):
        self.scene = scene
        self.device = resolve_device(device)
        self.strategy = get_strategy(strategy, strategy_params)
        self.timings: dict[str, float] = {}
        t0 = time.perf_counter()
        if self.strategy.uses_kdtree:
            self.tree = kdtree_for(scene, kd_params, progress=progress, device=self.device)
            self.timings["kd_build_s" if not self.tree.stats.get("cached") else "kd_load_s"] = time.perf_counter() - t0
        else:
            self.tree = single_leaf_tree(scene)
        t0 = time.perf_counter()
        with wp.ScopedDevice(self.device):
            self.geom = DeviceGeometry.upload(scene, self.device)
            self.accel = upload_kdtree(self.tree, self.geom, self.device, scene)
            self.accel = self.strategy.prepare_tree(self.tree, self.accel, self.device, scene)
            self.accel = self.strategy.prepare(scene, self.accel, self.device)
            wp.synchronize_device(self.device)
        self.timings["upload_s" if self.strategy.uses_kdtree else "bvh_build_s"] = time.perf_counter() - t0
        self.cutouts = has_cutouts(scene)

    def walk(self, kind: str):
        """The strategy's walk for rendering: through the scene's alpha cut-outs where it has masks
        (engine/traversal/cutout.py; the traversal benchmarks walk the bare geometry, as Mitsuba's
        ray_intersect does)."""
        if self.cutouts:
            return self.strategy.walk(kind, False, cutouts=True)
        return self.strategy.walk(kind, False)  # the same cache key (and kernels) as before

    def primary_kernel(self, stats: bool = False):
        return primary_kernel(self.strategy.walk("closest", stats))

    def trace_primary(self, stats: bool = False) -> dict:
        """One ray through each pixel centre: t (H,W), prim (H,W), normal (H,W,3) [+ counters]."""
        cam = self.scene.camera
        check_resolution(cam.width, cam.height)
        n = cam.width * cam.height
        with wp.ScopedDevice(self.device):
            t = wp.empty(n, dtype=wp.float32)
            prim = wp.empty(n, dtype=wp.int32)
            nrm = wp.empty(n, dtype=wp.vec3)
            side = make_side(n, stats, 0, self.device)
            kernel = self.primary_kernel(stats)
            wp.launch(kernel, n, inputs=[self.accel, cam.warp_params(), t, prim, nrm, side])
            wp.synchronize_device(self.device)
        h, w = cam.height, cam.width
        out = dict(t=t.numpy().reshape(h, w), prim=prim.numpy().reshape(h, w),
                   normal=nrm.numpy().reshape(h, w, 3))
        if stats:
            out["counters"] = side.counters.numpy()
        return out

    def trace_primary_layout(self, layout: str, layout_params: dict | None = None) -> dict:
        """Primary rays through a kernel layout (engine/layouts): t, prim, normal."""
        from .layouts import get_layout
        from .timing import StageTimer
        cam = self.scene.camera
        check_resolution(cam.width, cam.height)
        with wp.ScopedDevice(self.device):
            fr = get_layout(layout, layout_params).frame(self, "primary", StageTimer(self.device, enabled=False))
        h, w = cam.height, cam.width
        prim = fr.prim.reshape(h, w)
        nrm = np.zeros((h, w, 3), np.float32)
        hit = prim >= 0
        p = prim[hit]
        nrm[hit] = np.cross(self.scene.v1[p] - self.scene.v0[p], self.scene.v2[p] - self.scene.v0[p])
        nrm[hit] /= np.linalg.norm(nrm[hit], axis=-1, keepdims=True)
        return dict(t=fr.t.reshape(h, w), prim=prim, normal=nrm)

