"""Pieces every kernel layout shares: camera-ray generation, shading, the frame workload.

A benchmark frame is the paper's workload: one primary ray per pixel centre, and for
`primary+shadow` one shadow ray from each diffuse hit to the first point light. Shading is
deliberately light (albedo times cosine about the shading normal, point-light term) so that
the rays dominate.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import warp as wp

from ..camera import PERSPECTIVE, CameraParams, camera_ray
from ..scene.normals import Normals, offset_origin, shading_normal, upload_normals
from ..traversal.common import KdAccel, geometric_normal

RAY_TYPES = ("primary", "primary+shadow")


@wp.struct
class Shading:
    tri_material: wp.array(dtype=wp.int32)
    mat_albedo: wp.array(dtype=wp.vec3)
    light_pos: wp.vec3
    light_intensity: wp.vec3
    has_light: int
    eps: float
    nrm: Normals


def make_shading(scene, device) -> Shading:
    s = Shading()
    s.tri_material = wp.array(scene.tri_material, dtype=wp.int32, device=device)
    s.mat_albedo = wp.array(scene.materials.albedo, dtype=wp.vec3, device=device)
    s.has_light = int(len(scene.point_pos) > 0)
    p = scene.point_pos[0] if s.has_light else np.zeros(3)
    i = scene.point_intensity[0] if s.has_light else np.zeros(3)
    s.light_pos = wp.vec3(*p.astype(float))
    s.light_intensity = wp.vec3(*i.astype(float))
    s.eps = float(1e-5 * max(1.0, float(np.abs(scene.bounds).max())))
    s.nrm = upload_normals(scene, device)
    return s


@wp.func
def pixel_camera_ray(cam: CameraParams, i: int):
    """(origin, direction) of pixel i's centre ray, through the lens centre; perspective:
    (cam.origin, camera_ray_dir at the pixel centre) bit for bit."""
    x = i % cam.width
    y = i // cam.width
    return camera_ray(cam, (float(x) + 0.5) / float(cam.width), (float(y) + 0.5) / float(cam.height),
                      wp.vec2(0.5, 0.5))


@wp.func
def shade_hit(accel: KdAccel, sh: Shading, o: wp.vec3, d: wp.vec3, t: float, prim: int):
    """-> (colour without shadowing, shading normal, shadow origin, shadow dir, shadow t_max (0: none))."""
    p = o + d * t
    ng = geometric_normal(accel.v0[prim], accel.v1[prim], accel.v2[prim])
    n = shading_normal(sh.nrm, prim, accel.v0[prim], accel.v1[prim], accel.v2[prim], p, ng)
    if wp.dot(n, d) > 0.0:
        n = -n
    alb = sh.mat_albedo[sh.tri_material[prim]]
    base = alb * wp.abs(wp.dot(n, d))
    so = wp.vec3(0.0)
    sd = wp.vec3(0.0, 0.0, 1.0)
    st = float(0.0)
    if sh.has_light != 0:
        to_l = sh.light_pos - p
        dist2 = wp.dot(to_l, to_l)
        dist = wp.sqrt(dist2)
        wi = to_l / dist
        cos_s = wp.dot(n, wi)
        if cos_s > 0.0:
            base = wp.cw_mul(alb / wp.pi, sh.light_intensity) * (cos_s / dist2)
            so = offset_origin(p, ng, wi, sh.eps)
            sd = wi
            st = dist * (1.0 - 1.0e-5)
        else:
            base = wp.vec3(0.0)
    return base, n, so, sd, st


@dataclass
class FrameResult:
    t: np.ndarray
    prim: np.ndarray
    colour: np.ndarray
    rays: int
    stages_ms: dict = field(default_factory=dict)


@wp.kernel
def camera_rays(cam: CameraParams, o: wp.array(dtype=wp.vec3), d: wp.array(dtype=wp.vec3),
                t_max: wp.array(dtype=wp.float32)):
    i = wp.tid()
    oi, di = pixel_camera_ray(cam, i)
    o[i] = oi
    d[i] = di
    t_max[i] = 3.0e38


@wp.func
def shade_pixel(accel: KdAccel, sh: Shading, cam: CameraParams, d: wp.array(dtype=wp.vec3),
                t: wp.array(dtype=wp.float32), prim: wp.array(dtype=wp.int32), shadow: int,
                colour: wp.array(dtype=wp.vec3), so: wp.array(dtype=wp.vec3), sd: wp.array(dtype=wp.vec3),
                st: wp.array(dtype=wp.float32), i: int) -> int:
    """Pixel i's colour without shadowing and its shadow ray (st 0: none); 1 where it casts one."""
    st[i] = 0.0
    if prim[i] < 0:
        colour[i] = wp.vec3(0.0)
        return 0
    o = cam.origin
    if cam.kind != PERSPECTIVE:  # the ray's own origin (camera_rays'), not the camera position
        po, pd = pixel_camera_ray(cam, i)
        o = po
    base, n, o2, d2, tm = shade_hit(accel, sh, o, d[i], t[i], prim[i])
    colour[i] = base
    if shadow != 0 and tm > 0.0:
        so[i] = o2
        sd[i] = d2
        st[i] = tm
        return 1
    return 0


@wp.kernel
def shade_primary(accel: KdAccel, sh: Shading, cam: CameraParams, d: wp.array(dtype=wp.vec3),
                  t: wp.array(dtype=wp.float32), prim: wp.array(dtype=wp.int32), shadow: int,
                  colour: wp.array(dtype=wp.vec3), so: wp.array(dtype=wp.vec3), sd: wp.array(dtype=wp.vec3),
                  st: wp.array(dtype=wp.float32), shadow_count: wp.array(dtype=wp.int32)):
    """Kernel 3 of the split layout for primary rays; also spawns the shadow rays."""
    i = wp.tid()
    if shade_pixel(accel, sh, cam, d, t, prim, shadow, colour, so, sd, st, i) != 0:
        wp.atomic_add(shadow_count, 0, 1)


@wp.kernel
def shade_shadow(shadow_prim: wp.array(dtype=wp.int32), st: wp.array(dtype=wp.float32),
                 colour: wp.array(dtype=wp.vec3)):
    """Final shading: blacken the shadowed hits."""
    i = wp.tid()
    if st[i] > 0.0 and shadow_prim[i] >= 0:
        colour[i] = wp.vec3(0.0)
