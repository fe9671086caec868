"""`warp-bvh`: Warp's own BVH (`wp.Mesh` + `mesh_query_ray`) as the baseline from outside
the kd-tree family; builder selectable (sah, lbvh, median).

Warp's traversal keeps a fixed 32-entry stack and stops silently when it overflows, so
its misses are found by comparing against the kd-tree strategies (the bench runner and
the tests list every difference). Its internals are opaque: no per-ray counters, and it
cannot record leaf lists (split layout) or run as multipass kernels.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import warp as wp

from ..errors import check_params
from .common import KdAccel, Side
from .registry import TraversalStrategy, register

BUILDERS = ("sah", "lbvh", "median")


@dataclass(frozen=True)
class WarpBvhParams:
    builder: str = "sah"
    leaf_size: int = 0  # 0: Warp's default for the builder

    @classmethod
    def from_params(cls, d: dict) -> "WarpBvhParams":
        d = check_params(cls, d)
        builder = str(d.pop("builder", cls.builder))
        leaf = int(d.pop("leaf_size", cls.leaf_size))
        if builder not in BUILDERS:
            raise ValueError(f"builder must be one of {', '.join(BUILDERS)} (got {builder})")
        if leaf < 0:
            raise ValueError("leaf_size must be >= 0")
        return cls(builder, leaf)


@wp.func
def bvh_closest(accel: KdAccel, side: Side, ray: int, o: wp.vec3, d: wp.vec3, t_min: float, t_max: float):
    q = wp.mesh_query_ray(accel.mesh, o + d * t_min, d, t_max - t_min)
    if q.result:
        return q.t + t_min, q.face
    return t_max, int(-1)


@wp.func
def bvh_any(accel: KdAccel, side: Side, ray: int, o: wp.vec3, d: wp.vec3, t_min: float, t_max: float):
    if wp.mesh_query_ray_anyhit(accel.mesh, o + d * t_min, d, t_max - t_min):
        return t_min, int(0)
    return t_max, int(-1)


@wp.kernel
def _closest_t(mesh: wp.uint64, o: wp.array(dtype=wp.vec3), d: wp.array(dtype=wp.vec3),
               t_max: wp.array(dtype=wp.float32), t: wp.array(dtype=wp.float32)):
    i = wp.tid()
    q = wp.mesh_query_ray(mesh, o[i], d[i], t_max[i])
    t[i] = wp.where(q.result, q.t, wp.inf)


def closest_t(mesh: wp.Mesh, o, d, t_max) -> np.ndarray:
    """Closest-hit distances (inf for a miss) of the rays (numpy or Warp arrays) through a
    built wp.Mesh: how the bench checks a BVH it timed the build of."""
    dev = mesh.device
    o, d = (wp.array(np.asarray(a, np.float32), dtype=wp.vec3, device=dev) for a in (o, d))
    tm = wp.array(np.minimum(np.asarray(t_max, np.float32), 3.0e38), dtype=wp.float32, device=dev)
    t = wp.empty(len(tm), dtype=wp.float32, device=dev)
    wp.launch(_closest_t, len(tm), inputs=[mesh.id, o, d, tm, t], device=dev)
    return t.numpy()


class WarpBvh(TraversalStrategy):
    name = "warp-bvh"
    Params = WarpBvhParams
    uses_kdtree = False
    layouts = ("uber", "wavefront")  # Warp's walk in our kernels: no leaf lists (split) or multipass

    def make_walk(self, handle, stats: bool, fetch_node=None, kind: str = ""):
        from .leaf import HANDLERS
        if handle is HANDLERS["closest"]:
            return bvh_closest
        if handle is HANDLERS["any"]:
            return bvh_any
        raise ValueError("warp-bvh cannot record leaf lists (its traversal is Warp's own)")

    def prepare(self, scene, accel: KdAccel, device):
        """Build the wp.Mesh (one vertex triple per triangle, so face ids = our prim ids)."""
        pts = np.stack([scene.v0, scene.v1, scene.v2], 1).reshape(-1, 3)
        self._points = wp.array(pts, dtype=wp.vec3, device=device)
        self._indices = wp.array(np.arange(len(pts), dtype=np.int32), dtype=wp.int32, device=device)
        kw = {"bvh_leaf_size": self.params.leaf_size} if self.params.leaf_size else {}
        self.mesh = wp.Mesh(points=self._points, indices=self._indices,
                            bvh_constructor=self.params.builder, **kw)
        accel.mesh = self.mesh.id
        return accel


register(WarpBvh)
