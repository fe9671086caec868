"""`nee`: direct light by light sampling, photons for the rest (as renderers use photon maps).

At the eye's first diffuse hit, direct light comes from next-event estimation: shadow rays
to the point lights (one each) and to sampled points of the area lights (`light_samples`,
triangles by area, uniform on the triangle) and, under a constant environment, cosine-
weighted shadow rays to it, engine/direct.py's light sampling (light_sample_at) with its
uniforms from the pixel's R3 sequence over the render (engine/photon/qmc.py), and with `mis`
(the default) one BSDF-sampled ray per point that adds the emission it meets, the two
strategies combined by the power heuristic as Mitsuba's direct integrator and path tracer
combine them (the same mean; far less noise on a glossy lobe narrower than the lights). The photons stored at their first hit from a light (the direct photons) are left out
of every map, so nothing is counted twice; the rest is gathered from the photon maps:

  caustic_map = true (default)   a caustic map (light -> one or more specular bounces ->
      diffuse) gathered with its own radius, caustic_radius x the global radius (smaller:
      caustics are sharp and their photons dense), and a global map of the photons that
      bounced off a diffuse surface at least once, at the global radius;
  caustic_map = false            one map of every photon that bounced at least once.

The two splits have the same expectation (the caustic and the global map hold exactly the
photons of the one map); with caustic_radius 1 they give the same image up to float order.
"""
from __future__ import annotations

import functools
from dataclasses import dataclass

import warp as wp

from ...direct import (SceneShading, emitter_pdf, light_sample_at, light_slots, power_heuristic, seen_emission,
                       upload_shading)
from ...materials import ANISOTROPIC, dispatch, has_transmission, lobe_is_delta
from ...sampling import cosine_hemisphere, onb_from
from ...scene.frames import frame_funcs
from ...scene.normals import offset_origin
from ..bsdf import PointSurface, bsdf_kinds, non_lambertian, photon_bsdf_func
from ..gather import point_surface
from ...traversal.common import KdAccel, Side
from ..index.base import MapSpec
from ..record import caustics_possible, class_mask
from ..qmc import r3_sample, render_sample
from ..seeds import BSDF_SEQUENCE, LIGHT_SEQUENCE
from .registry import Estimator, EstimatorParams, register

MAX_LIGHT_SAMPLES = 1024


def shadow_setup_kernel(kinds=(), mis: bool = False):
    """shadow_rays_setup, with the BSDF evaluation of non-Lambertian points compiled in only
    for a scene that has them (kinds: engine/photon/bsdf.non_lambertian's tuple, or a bool);
    mis: with one BSDF sample per point, MIS-weighted against the light samples."""
    return _shadow_setup_kernel(bsdf_kinds(kinds), bool(mis))


@functools.cache
def _shadow_setup_kernel(kinds: tuple, mis: bool):
    glossy = bool(kinds)
    photon_bsdf = photon_bsdf_func(kinds)
    D = dispatch(kinds)
    F = frame_funcs(ANISOTROPIC in kinds)

    @wp.func
    def point_pdf(sh: SceneShading, mat: int, ps: PointSurface, n: wp.vec3, wo: wp.vec4, wi: wp.vec3) -> float:
        """The density with which the point's BSDF sample draws wi (solid angle)."""
        if wp.static(glossy):
            if mat >= 0:
                return D.pdf(sh.bsdf, mat, ps.uv, F.local(wp.vec3(wo[0], wo[1], wo[2]), n, ps.s), F.local(wi, n, ps.s))
        return wp.max(wp.dot(n, wi), 0.0) / wp.pi

    @wp.kernel(module="unique")
    def shadow_rays_setup(accel: KdAccel, sh: SceneShading, slots: int, light_samples: int, spp: int, pass_k: int,
                          seq_seed: int, vp_pos: wp.array(dtype=wp.vec3), vp_nrm: wp.array(dtype=wp.vec3),
                          vp_wo: wp.array(dtype=wp.vec4), vp_surf: wp.array(dtype=PointSurface),
                          vp_weight: wp.array(dtype=wp.vec3),
                          vp_max_seg: wp.array(dtype=wp.int32),
                          o: wp.array(dtype=wp.vec3), d: wp.array(dtype=wp.vec3), t_max: wp.array(dtype=wp.float32),
                          contrib: wp.array(dtype=wp.vec3), bsdf_seq_seed: int, b_o: wp.array(dtype=wp.vec3),
                          b_d: wp.array(dtype=wp.vec3), b_tmax: wp.array(dtype=wp.float32),
                          b_thr: wp.array(dtype=wp.vec3), b_pdf: wp.array(dtype=wp.float32)):
        """Point i's shadow rays i * slots ... (engine/direct.py's samples) and what each brings.
        Point i is eye sample i of pass pass_k (slot i % spp of pixel i // spp); its light samples
        are points of the pixel's R3 sequence over the render (engine/photon/qmc.py), one per
        (eye sample, slot), as its position is a point of the pixel's R2 sequence."""
        i = wp.tid()
        base = i * slots
        if vp_max_seg[i] <= 0:  # no visible point, or no segment left for the light
            for s in range(slots):
                t_max[base + s] = 0.0
                contrib[base + s] = wp.vec3(0.0)
            if wp.static(mis):
                b_tmax[i] = 0.0
            return
        n = vp_nrm[i]
        po = vp_pos[i] + n * sh.eps
        fw = vp_weight[i]  # path weight * f (Lambertian), or the path weight (f evaluated here)
        wo = vp_wo[i]
        mat = int(wo[3])
        ps = point_surface(vp_surf, i)
        both = int(0)
        if wp.static(glossy):
            if mat >= 0:
                if has_transmission(sh.bsdf, mat):
                    both = 1  # light through the surface counts too
        first = render_sample(i, spp, pass_k) * slots
        for s in range(slots):
            wi, tm, le, w, _pdf = light_sample_at(accel, sh, s, light_samples, po, n,
                                                  r3_sample(first + s, seq_seed, i // spp), both)
            o[base + s] = offset_origin(vp_pos[i], n, wi, sh.eps)
            d[base + s] = wi
            t_max[base + s] = tm
            c = wp.vec3(0.0)
            if tm > 0.0:
                c = wp.cw_mul(fw, le) * w
                if wp.static(glossy):
                    if mat >= 0:
                        f = photon_bsdf(sh.bsdf, mat, ps, n, wp.vec3(wo[0], wo[1], wo[2]), -wi)  # f for light from wi
                        c = wp.cw_mul(wp.cw_mul(fw, f), le) * w
                if wp.static(mis):
                    if _pdf > 0.0:  # an area light or the environment (a point light's is a Dirac)
                        c = c * power_heuristic(float(light_samples), _pdf, 1.0, point_pdf(sh, mat, ps, n, wo, wi))
            contrib[base + s] = c
        if wp.static(mis):
            # One BSDF sample (Mitsuba's direct and path tracer's other strategy): its ray finds the
            # light it meets (bsdf_rays_apply), weighted by the power heuristic against the light samples.
            u = r3_sample(render_sample(i, spp, pass_k), bsdf_seq_seed, i // spp)
            dirn = wp.normalize(onb_from(n, cosine_hemisphere(u[0], u[1])))
            thr = fw * wp.pi  # Lambertian: f cos / pdf = albedo, and fw = path weight * albedo / pi
            pdf = wp.max(wp.dot(n, dirn), 0.0) / wp.pi
            ok = pdf > 0.0
            if wp.static(glossy):
                if mat >= 0:
                    bs = D.sample(sh.bsdf, mat, ps.uv, F.local(wp.vec3(wo[0], wo[1], wo[2]), n, ps.s), u[0],
                                  wp.vec2(u[1], u[2]), 0)
                    dirn = F.world(bs.wo, n, ps.s)
                    thr = wp.cw_mul(fw, bs.weight)
                    pdf = bs.pdf
                    ok = bs.pdf > 0.0 and not lobe_is_delta(bs.lobe)  # (a Dirac lobe: the point's other part)
            b_o[i] = offset_origin(vp_pos[i], n, dirn, sh.eps)
            b_d[i] = dirn
            b_thr[i] = thr
            b_pdf[i] = pdf
            b_tmax[i] = 0.0
            if ok:
                b_tmax[i] = 3.0e38

    return shadow_rays_setup


@wp.kernel
def shadow_rays_apply(slots: int, t_max: wp.array(dtype=wp.float32), prim: wp.array(dtype=wp.int32),
                      contrib: wp.array(dtype=wp.vec3), side: Side, vp_acc: wp.array(dtype=wp.vec3)):
    """The unoccluded shadow rays' light, in slot order (the same sum on every device)."""
    i = wp.tid()
    acc = vp_acc[i]
    rays = int(0)
    for s in range(slots):
        j = i * slots + s
        if t_max[j] > 0.0:
            rays += 1
            if prim[j] < 0:
                acc += contrib[j]
    vp_acc[i] = acc
    if rays > 0:
        wp.atomic_add(side.rays, 0, wp.int64(rays))


@wp.kernel
def bsdf_rays_apply(accel: KdAccel, sh: SceneShading, light_samples: int, vp_pos: wp.array(dtype=wp.vec3),
                    vp_nrm: wp.array(dtype=wp.vec3), b_d: wp.array(dtype=wp.vec3), b_tmax: wp.array(dtype=wp.float32),
                    t: wp.array(dtype=wp.float32), prim: wp.array(dtype=wp.int32), b_thr: wp.array(dtype=wp.vec3),
                    b_pdf: wp.array(dtype=wp.float32), side: Side, vp_acc: wp.array(dtype=wp.vec3)):
    """Each point's BSDF-sampled ray: the emission it meets (an area light's front, or the
    environment where it escapes), weighted by the power heuristic against the light samples'
    density of its direction (engine/direct.py's emitter_pdf), as Mitsuba's direct integrator."""
    i = wp.tid()
    if b_tmax[i] <= 0.0:
        return
    wp.atomic_add(side.rays, 0, wp.int64(1))
    d = b_d[i]
    h = prim[i]
    le = seen_emission(accel, sh, h, vp_pos[i] + d * t[i], d)
    if wp.max(le[0], wp.max(le[1], le[2])) > 0.0:
        pe = emitter_pdf(accel, sh, light_samples, vp_pos[i], d, t[i], h, vp_nrm[i])
        vp_acc[i] = vp_acc[i] + wp.cw_mul(b_thr[i], le) * power_heuristic(1.0, b_pdf[i], 1.0, pe)


class ShadowRays:
    """Direct light at a set of gather points by next-event estimation: the shadow rays are
    device arrays traced in the runner's kernel layout (engine/layouts: uber, split,
    multipass), `slots` per point; with `mis`, one BSDF-sampled ray per point more (closest
    hit), the two strategies combined by the power heuristic as in Mitsuba's direct integrator
    (the same mean; less noise where a glossy lobe is narrower than what the light samples
    cover, e.g. a near-specular surface under an environment)."""

    def __init__(self, runner, n_points: int, light_samples: int, mis: bool = False):
        self.runner = runner
        self.sh = upload_shading(runner.tracer.scene, runner.device)
        self.mis = bool(mis)
        self.k_setup = shadow_setup_kernel(non_lambertian(runner.tracer.scene), self.mis)
        self.light_samples = int(light_samples)
        self.slots = light_slots(self.sh, self.light_samples)
        n = n_points * self.slots
        dev = runner.device
        self.o = wp.empty(n, dtype=wp.vec3, device=dev)
        self.d = wp.empty(n, dtype=wp.vec3, device=dev)
        self.t_max = wp.empty(n, dtype=wp.float32, device=dev)
        self.contrib = wp.empty(n, dtype=wp.vec3, device=dev)
        m = n_points if self.mis else 1  # the BSDF rays (unused without mis)
        self.b_o, self.b_d, self.b_thr = (wp.empty(m, dtype=wp.vec3, device=dev) for _ in range(3))
        self.b_tmax, self.b_pdf = (wp.empty(m, dtype=wp.float32, device=dev) for _ in range(2))

    def kernels(self) -> list:
        """What add_direct launches (to load up front)."""
        return [self.k_setup, *([bsdf_rays_apply] if self.mis else [])]

    def add_direct(self, points):
        """points.acc += direct light (points.weight = path weight * f at each point)."""
        if self.slots == 0:
            return
        r = self.runner
        r.launch(self.k_setup, points.n, [
            r.tracer.accel, self.sh, self.slots, self.light_samples, r.params.spp, r.pass_info[0],
            r.render_seed(LIGHT_SEQUENCE), points.pos, points.nrm, points.wo, points.surf, points.weight,
            points.max_seg, self.o, self.d, self.t_max, self.contrib, r.render_seed(BSDF_SEQUENCE), self.b_o, self.b_d, self.b_tmax,
            self.b_thr, self.b_pdf])
        _, prim = r.trace_rays(self.o, self.d, self.t_max, "any")
        r.launch(shadow_rays_apply, points.n, [self.slots, self.t_max, prim, self.contrib, r.side, points.acc])
        if self.mis:
            t, prim = r.trace_rays(self.b_o, self.b_d, self.b_tmax, "closest")
            r.launch(bsdf_rays_apply, points.n, [r.tracer.accel, self.sh, self.light_samples, points.pos, points.nrm,
                                                 self.b_d, self.b_tmax, t, prim, self.b_thr, self.b_pdf, r.side,
                                                 points.acc])


def check_light_samples(n: int):
    if not 1 <= n <= MAX_LIGHT_SAMPLES:
        raise ValueError(f"light_samples must be in 1..{MAX_LIGHT_SAMPLES} (got {n})")


def check_caustic_radius(f: float):
    if not 0.01 <= f <= 4.0:
        raise ValueError(f"caustic_radius (a fraction of the global radius) must be in [0.01, 4] (got {f:g})")


@dataclass(frozen=True)
class NeeParams(EstimatorParams):
    caustic_map: bool = True       # caustics from their own map (else one map of every bounced photon)
    caustic_radius: float = 0.5    # caustic-map radius / global radius
    light_samples: int = 1         # area-light (and environment) shadow rays per visible point
    mis: bool = True               # and one BSDF sample, MIS-weighted (ShadowRays)

    def check(self):
        check_light_samples(self.light_samples)
        check_caustic_radius(self.caustic_radius)


def global_and_caustic(radius: float, base: float, factor: float) -> list[MapSpec]:
    """The global map (photons that bounced off a diffuse surface) at the radius, and the
    caustic map (light -> specular bounces -> diffuse) at factor x the radius."""
    return [MapSpec("global", class_mask("indirect"), radius, base),
            MapSpec("caustic", class_mask("caustic"), factor * radius, factor * base)]


@register
class Nee(Estimator):
    name = "nee"
    Params = NeeParams

    def setup(self, runner):
        self.shadow = ShadowRays(runner, runner.vp.n, self.params.light_samples, self.params.mis)
        self.caustic_map = self.params.caustic_map and caustics_possible(runner.tracer.scene)

    def kernels(self, runner) -> list:
        return [*self.shadow.kernels(), *runner.ray_kernels("any"),
                *(runner.ray_kernels("closest") if self.params.mis else [])]

    def eye(self, runner, seed: int):
        runner.trace_eye(seed)
        self.shadow.add_direct(runner.vp)

    def maps(self, radius: float, base: float) -> list[MapSpec]:
        if self.caustic_map:
            return global_and_caustic(radius, base, self.params.caustic_radius)
        return [MapSpec("global", class_mask("caustic", "indirect"), radius, base)]

    def gather(self, runner, radius: float):
        runner.index.gather(runner.vp, runner.block, radius, 0)
        if self.caustic_map:
            runner.index.gather(runner.vp, runner.block, self.params.caustic_radius * radius, 1)
