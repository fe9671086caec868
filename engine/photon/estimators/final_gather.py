"""`final-gather`: Jensen's (1996) two-pass estimator with a final gather at the first hit.

At the eye's first diffuse hit x (through specular chains, as the visible points):
  direct light    next-event estimation (shadow rays; estimators/nee.py);
  caustics        the caustic map (light -> specular bounces -> diffuse) at caustic_radius x
                  the global radius;
  indirect light  `gather_rays` cosine-distributed rays from x, each followed through specular
                  chains to its diffuse hit y, where the global map (every stored photon: the
                  caustic map's and the rest) gives the radiance towards x at the global radius.
                  Their directions are consecutive points of the pixel's gather sequence over
                  the whole render (engine/photon/qmc.py), N per eye sample, as the eye samples
                  and their light samples follow theirs: spread over the hemisphere within a
                  pass and across passes.
Each gather ray carries weight albedo(x) / N of the eye path (f cos / pdf = albedo); emission
it meets is not counted (direct light and caustics at x come from the shadow rays and the
caustic map), and the photons it can use keep the whole path within max_depth. The photon
maps' blur moves one bounce away from the eye: far less visible than direct visualisation's.
Cost: N gather points per visible point, each gathering after every photon generation.
"""
from __future__ import annotations

import functools
from dataclasses import dataclass

import warp as wp

from ...traversal.common import KdAccel, Side
from ...materials import ANISOTROPIC, dispatch, lobe_is_delta
from ...scene.frames import frame_funcs
from ..bsdf import PointSurface, Surfaces, bsdf_kinds, cosine_hemisphere, non_lambertian, offset_origin, onb_from
from ..eye import EYE_MAX_SEGMENTS, EyePath, VisiblePoints, eye_hit_func, first_ray, pixel_slot, write_visible_point
from ..gather import point_surface
from ..index.base import MapSpec
from ..record import caustics_possible, class_mask
from ..qmc import r4_pair, render_sample
from ..seeds import GATHER_RAYS, GATHER_SEQUENCE, mix
from .nee import ShadowRays, check_caustic_radius, check_light_samples
from .registry import Estimator, EstimatorParams, register

MAX_GATHER_RAYS = 4096


def gather_start_func(kinds):
    """gather_start, with BSDF sampling at non-Lambertian points compiled in only for a scene
    that has them (kinds: engine/photon/bsdf.non_lambertian's tuple, or a bool)."""
    return _gather_start_func(bsdf_kinds(kinds))


@functools.cache
def _gather_start_func(kinds: tuple):
    glossy = bool(kinds)
    bsdf_sample = dispatch(kinds).sample
    F = frame_funcs(ANISOTROPIC in kinds)

    @wp.func
    def gather_start(sf: Surfaces, i: int, rays: int, spp: int, pass_k: int, seq_seed: int, seed: int, max_depth: int,
                     vp_pos: wp.array(dtype=wp.vec3), vp_nrm: wp.array(dtype=wp.vec3), vp_wo: wp.array(dtype=wp.vec4),
                     vp_surf: wp.array(dtype=PointSurface), vp_weight: wp.array(dtype=wp.vec3),
                     vp_max_seg: wp.array(dtype=wp.int32)) -> EyePath:
        """Gather ray i: ray i % rays of visible point i // rays (eye sample v of pass pass_k: slot
        v % spp of pixel slot v // spp), cosine-distributed about its normal at a Lambertian point,
        drawn from its BSDF's non-Dirac lobes elsewhere (a Dirac lobe's sample ends the ray: the
        point stands for the rest of its BSDF, engine/photon/eye.py)."""
        s = EyePath()
        s.wo = wp.vec4(0.0, 0.0, 0.0, -1.0)
        v = i // rays
        ms = vp_max_seg[v]
        if ms < 2:  # no visible point, or no room for a gather segment and a photon segment
            s.done = 1
            return s
        k = i - v * rays
        u = r4_pair(render_sample(v, spp, pass_k) * rays + k, seq_seed, v // spp)
        n = vp_nrm[v]
        s.rng = wp.rand_init(seed, i)  # the path's own choices beyond the gather ray
        s.e = max_depth - ms + 1       # the eye's segments to x, and this one
        wo = vp_wo[v]
        mat = int(wo[3])
        lambertian = mat < 0
        if wp.static(glossy):
            if not lambertian:
                rng = s.rng
                ps = point_surface(vp_surf, v)
                bs = bsdf_sample(sf.bsdf, mat, ps.uv, F.local(wp.vec3(wo[0], wo[1], wo[2]), n, ps.s),
                                 wp.randf(rng), wp.vec2(u[0], u[1]), 0)
                s.rng = rng
                if bs.pdf <= 0.0 or lobe_is_delta(bs.lobe):
                    s.done = 1
                    return s
                s.d = F.world(bs.wo, n, ps.s)
                s.w = wp.cw_mul(vp_weight[v], bs.weight) / float(rays)
        else:
            lambertian = True
        if lambertian:
            s.d = wp.normalize(onb_from(n, cosine_hemisphere(u[0], u[1])))
            s.w = vp_weight[v] * (wp.pi / float(rays))  # path weight * f * pi / N = path weight * albedo / N
        s.o = offset_origin(vp_pos[v], n, s.d, sf.eps)
        return s

    return gather_start


def gather_rays_kernel(walk, kinds, envmap: bool = False):
    """The uber layout: start, follow and end every gather ray in one kernel (kinds, envmap:
    engine/photon/eye.eye_flags)."""
    return _gather_rays_kernel(walk, bsdf_kinds(kinds), bool(envmap))


@functools.cache
def _gather_rays_kernel(walk, kinds: tuple, envmap: bool):
    start = gather_start_func(kinds)
    eye_hit = eye_hit_func(kinds, envmap)

    @wp.kernel(module="unique")
    def trace_gather_rays(accel: KdAccel, sf: Surfaces, side: Side, rays: int, spp: int, pass_k: int,
                          seq_seed: int, seed: int, max_depth: int, vp_pos: wp.array(dtype=wp.vec3),
                          vp_nrm: wp.array(dtype=wp.vec3), vp_wo: wp.array(dtype=wp.vec4),
                          vp_surf: wp.array(dtype=PointSurface), vp_weight: wp.array(dtype=wp.vec3),
                          vp_max_seg: wp.array(dtype=wp.int32), gp_pos: wp.array(dtype=wp.vec3),
                          gp_nrm: wp.array(dtype=wp.vec3), gp_wo: wp.array(dtype=wp.vec4),
                          gp_weight: wp.array(dtype=wp.vec3), gp_max_seg: wp.array(dtype=wp.int32),
                          gp_acc: wp.array(dtype=wp.vec3), gp_surf: wp.array(dtype=PointSurface)):
        i = wp.tid()
        s = start(sf, i, rays, spp, pass_k, seq_seed, seed, max_depth, vp_pos, vp_nrm, vp_wo, vp_surf, vp_weight,
                  vp_max_seg)
        for _bounce in range(EYE_MAX_SEGMENTS):
            if s.done != 0:
                break
            t, prim = walk(accel, side, i, s.o, s.d, 0.0, 3.0e38)
            wp.atomic_add(side.rays, 0, wp.int64(1))
            s = eye_hit(accel, sf, s, t, prim, max_depth)
        write_visible_point(s, i, gp_pos, gp_nrm, gp_wo, gp_weight, gp_max_seg, gp_acc, gp_surf)
        gp_acc[i] = wp.vec3(0.0)  # emission a gather ray meets is direct light or a caustic at x
    return trace_gather_rays


def gather_begin_kernel(kinds):
    return _gather_begin_kernel(bsdf_kinds(kinds))


@functools.cache
def _gather_begin_kernel(kinds: tuple):
    start = gather_start_func(kinds)

    @wp.kernel(module="unique")
    def gather_rays_begin(sf: Surfaces, rays: int, spp: int, pass_k: int, seq_seed: int, seed: int, max_depth: int,
                          vp_pos: wp.array(dtype=wp.vec3), vp_nrm: wp.array(dtype=wp.vec3), vp_wo: wp.array(dtype=wp.vec4),
                          vp_surf: wp.array(dtype=PointSurface), vp_weight: wp.array(dtype=wp.vec3),
                          vp_max_seg: wp.array(dtype=wp.int32), paths: wp.array(dtype=EyePath), o: wp.array(dtype=wp.vec3), d: wp.array(dtype=wp.vec3),
                          t_max: wp.array(dtype=wp.float32)):
        """Split and multipass layouts: start every gather ray; its first segment as a ray."""
        i = wp.tid()
        first_ray(start(sf, i, rays, spp, pass_k, seq_seed, seed, max_depth, vp_pos, vp_nrm, vp_wo, vp_surf,
                        vp_weight, vp_max_seg), i, paths, o, d, t_max)

    return gather_rays_begin


@wp.kernel
def resolve_final_gather(vp_acc: wp.array(dtype=wp.vec3), gp_acc: wp.array(dtype=wp.vec3), spp: int, rays: int,
                         width: int, out: wp.array(dtype=wp.vec3)):
    """Pixel = mean over its samples of (emission + direct + caustics + its gather rays' light)."""
    p = wp.tid()
    j = pixel_slot(p % width, p // width, width)
    s = wp.vec3(0.0)
    for k in range(spp):
        v = j * spp + k
        g = wp.vec3(0.0)
        for r in range(rays):
            g += gp_acc[v * rays + r]
        s += vp_acc[v] + g
    out[p] = s / float(spp)


@dataclass(frozen=True)
class FinalGatherParams(EstimatorParams):
    gather_rays: int = 16          # N: cosine-distributed gather rays per visible point
    caustic_radius: float = 0.5    # caustic-map radius / global radius
    light_samples: int = 1         # area-light (and environment) shadow rays per visible point
    mis: bool = True               # and one BSDF sample, MIS-weighted (nee.ShadowRays)

    def check(self):
        if not 1 <= self.gather_rays <= MAX_GATHER_RAYS:
            raise ValueError(f"gather_rays must be in 1..{MAX_GATHER_RAYS} (got {self.gather_rays})")
        check_light_samples(self.light_samples)
        check_caustic_radius(self.caustic_radius)


@register
class FinalGather(Estimator):
    name = "final-gather"
    Params = FinalGatherParams

    def setup(self, runner):
        n = self.params.gather_rays
        self.shadow = ShadowRays(runner, runner.vp.n, self.params.light_samples, self.params.mis)
        self.gp = VisiblePoints(runner.vp.n * n, runner.device, runner.sf.bsdf, runner.point_surface)
        self.glossy = non_lambertian(runner.tracer.scene)
        self.caustic_map = caustics_possible(runner.tracer.scene)
        if runner.layout is not None:
            dev = runner.device
            self.paths = wp.empty(self.gp.n, dtype=EyePath, device=dev)
            self.ray_o = wp.empty(self.gp.n, dtype=wp.vec3, device=dev)
            self.ray_d = wp.empty(self.gp.n, dtype=wp.vec3, device=dev)
            self.ray_tmax = wp.empty(self.gp.n, dtype=wp.float32, device=dev)

    def eye(self, runner, seed: int):
        runner.trace_eye(seed)
        vp, gp, n = runner.vp, self.gp, self.params.gather_rays
        self.shadow.add_direct(vp)
        # Gather rays: from each visible point to the diffuse surfaces it sees.
        common = [n, runner.params.spp, runner.pass_info[0], runner.render_seed(GATHER_SEQUENCE),
                  mix(seed, GATHER_RAYS), runner.max_depth, vp.pos, vp.nrm, vp.wo, vp.surf, vp.weight, vp.max_seg]
        if runner.layout is None:
            runner.launch(gather_rays_kernel(runner.walk, *runner.eye_flags), gp.n, [
                runner.tracer.accel, runner.sf, runner.side, *common, gp.pos, gp.nrm, gp.wo, gp.weight, gp.max_seg,
                gp.acc, gp.surf])
        else:
            runner.launch(gather_begin_kernel(self.glossy), gp.n, [
                runner.sf, *common, self.paths, self.ray_o, self.ray_d, self.ray_tmax])
            runner.follow_in_layout(self.paths, self.ray_o, self.ray_d, self.ray_tmax, gp)
            gp.acc.zero_()

    def kernels(self, runner) -> list:
        return [*self.shadow.kernels(), gather_begin_kernel(self.glossy), *runner.ray_kernels("any"),
                *([gather_rays_kernel(runner.walk, *runner.eye_flags)] if runner.layout is None else [])]

    def maps(self, radius: float, base: float) -> list[MapSpec]:
        f = self.params.caustic_radius
        maps = [MapSpec("global", class_mask("direct", "indirect"), radius, base)]
        if self.caustic_map:  # without a specular surface every stored photon is direct or indirect
            maps.append(MapSpec("caustic", class_mask("caustic"), f * radius, f * base))
        return maps

    def gather(self, runner, radius: float):
        index, block = runner.index, runner.block
        index.gather(self.gp, block, radius, 0)       # the global map at the gather rays' hits:
        if self.caustic_map:
            index.gather(runner.vp, block, self.params.caustic_radius * radius, 1)  # caustics at x
            index.gather(self.gp, block, radius, 1)   # every photon, the caustic map's included

    def resolve(self, runner):
        cam = runner.tracer.scene.camera
        runner.launch(resolve_final_gather, runner.pixels, [runner.vp.acc, self.gp.acc, runner.params.spp,
                                                            self.params.gather_rays, cam.width, runner.img])
