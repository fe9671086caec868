"""Photon tracing (paper section 5): one segment per photon in flight, then a bounce.

A photon is stored at a front (or two-sided) hit on any BSDF with a non-Dirac lobe (diffuse,
rough conductor, plastics, blends, principled; one that transmits, such as a rough dielectric,
from either side), stays in flight after a Dirac-only one (mirror, glass, thin glass, a blend
of two), and dies otherwise; survivors scatter in place
(diffuse: cosine hemisphere, in coherent groups as at emission, engine/photon/emission.py;
mirror: Fresnel-weighted reflection; glass: the Fresnel choice; the rest: their own
importance-mode sampling, engine/materials), with Russian roulette from rr_depth on. A photon
stored on a partly opaque mask (engine/scene/cutouts.py) weighs 1 / opacity in the map (the
eye's hit stays there with the same probability), and bounces with its own power.
"""
from __future__ import annotations

import functools

import warp as wp

from ..materials import (ANISOTROPIC, ROUGHDIELECTRIC, TEX_SPECULAR, TEX_TRANSMITTANCE, TEXTURED, THINDIELECTRIC,
                         dispatch, has_transmission, is_delta, lobe_is_delta, textured_rgb)
from ..scene import DIELECTRIC, DIFFUSE, MIRROR
from ..scene.cutouts import stay_weight
from ..scene.frames import frame_funcs
from ..scene.normals import shading_normal
from ..scene.textures import diffuse_albedo, hit_uv
from ..traversal.common import KdAccel, Side, geometric_normal
from .bsdf import (Surfaces, bsdf_kinds, cosine_hemisphere, fresnel_conductor, fresnel_dielectric, offset_origin,
                   onb_from, reflect, refract)
from .emission import square_sample
from .record import (DEAD, DIFFUSE_BIT, FLIGHT, GROUP, STORED, make_flags, photon_segments, photon_state,
                     with_segments, xyz)


@functools.cache
def photon_hit_func(glossy: bool = False):
    """photon_hit, with engine/materials' BSDF flags (which BSDF transmits, which is Dirac only:
    blends and principled) compiled in only for a scene that has such BSDFs (glossy:
    engine/photon/bsdf.non_lambertian); a Lambertian scene's kernels stay as they were."""
    @wp.func
    def photon_hit(accel: KdAccel, sf: Surfaces, o: wp.vec3, d: wp.vec3, t: float, hit: int, f: int,
                   pos: wp.array(dtype=wp.vec4), power: wp.array(dtype=wp.vec3), prim: wp.array(dtype=wp.int32),
                   flags: wp.array(dtype=wp.int32), i: int):
        """Photon i (state f, not dead) after its segment o + t d hit triangle `hit` (< 0: missed):
        stored at a diffuse front (or two-sided) hit, in flight after a specular one, dead otherwise.
        With shading normals (engine/scene/normals.py) the side is the shading normal's, a photon
        whose shading and geometric sides disagree dies (Mitsuba's ptracer: no light leaks), and a
        stored photon carries its flux times |cos_s / cos_g| of its arrival: the gather's density
        estimate is then the irradiance about the shading normal, as Mitsuba's path tracer
        integrates it (the first half of Veach's adjoint correction; bounce_photons has the rest)."""
        seg = photon_segments(f) + 1
        state = DEAD
        if hit >= 0:
            p = o + d * t
            ng = geometric_normal(accel.v0[hit], accel.v1[hit], accel.v2[hit])
            n = shading_normal(sf.nrm, hit, accel.v0[hit], accel.v1[hit], accel.v2[hit], p, ng)
            front = wp.dot(n, d) < 0.0
            mat = sf.tri_material[hit]
            kind = sf.mat_kind[mat]
            if wp.static(glossy):
                # Mitsuba's flags: a BSDF that transmits (glass, rough glass, principled with
                # spec_trans, a blend with one) takes light from either side, one with only Dirac
                # lobes (mirror, glass, thin glass, a blend of two) keeps the photon in flight,
                # any other stores it (a non-Dirac lobe: a blend's Dirac BSDF is sampled in the bounce)
                if front or sf.mat_twosided[mat] != 0 or has_transmission(sf.bsdf, mat):
                    if is_delta(sf.bsdf, mat):
                        state = FLIGHT
                    else:
                        state = STORED
            else:
                if kind == DIELECTRIC or kind == THINDIELECTRIC:
                    state = FLIGHT
                elif kind == ROUGHDIELECTRIC:
                    state = STORED
                elif front or sf.mat_twosided[mat] != 0:  # one-sided BSDFs absorb from the back
                    if kind == MIRROR:
                        state = FLIGHT
                    else:
                        state = STORED  # every BSDF with a non-Dirac lobe (diffuse, glossy, plastics)
            if sf.nrm.has != 0:
                cg = wp.dot(ng, d)
                cs = wp.dot(n, d)
                if cg * cs <= 0.0:
                    state = DEAD
                elif state == STORED:
                    power[i] = power[i] * (cs / cg)
            if accel.cut.has != 0 and state == STORED:  # a partly opaque hit that stayed: 1 / opacity
                power[i] = power[i] * stay_weight(accel.cut, hit, accel.v0[hit], accel.v1[hit], accel.v2[hit], p)
            pos[i] = with_segments(p, seg)
            prim[i] = hit
        flags[i] = make_flags(seg, state) | (f & DIFFUSE_BIT)

    return photon_hit


photon_hit = photon_hit_func(False)


@functools.cache
def trace_kernel(walk, glossy: bool = False):
    """The uber layout: walk and photon_hit in one kernel (glossy: photon_hit_func's)."""
    photon_hit = photon_hit_func(bool(glossy))

    @wp.kernel(module="unique")
    def trace_photons(accel: KdAccel, sf: Surfaces, side: Side, pos: wp.array(dtype=wp.vec4),
                      dir: wp.array(dtype=wp.vec3), power: wp.array(dtype=wp.vec3), prim: wp.array(dtype=wp.int32),
                      flags: wp.array(dtype=wp.int32)):
        i = wp.tid()
        f = flags[i]
        if photon_state(f) == DEAD:
            return
        o = xyz(pos[i])
        d = dir[i]
        t, hit = walk(accel, side, 0, o, d, 0.0, 3.0e38)
        wp.atomic_add(side.rays, 0, wp.int64(1))
        photon_hit(accel, sf, o, d, t, hit, f, pos, power, prim, flags, i)
    return trace_photons


@wp.kernel
def photon_rays(pos: wp.array(dtype=wp.vec4), dir: wp.array(dtype=wp.vec3), flags: wp.array(dtype=wp.int32),
                o: wp.array(dtype=wp.vec3), d: wp.array(dtype=wp.vec3), t_max: wp.array(dtype=wp.float32)):
    """Split and multipass layouts: the photons' next segments as rays (dead ones empty)."""
    i = wp.tid()
    o[i] = xyz(pos[i])
    d[i] = dir[i]
    t_max[i] = 3.0e38
    if photon_state(flags[i]) == DEAD:
        t_max[i] = 0.0


@wp.kernel
def apply_photon_hits(accel: KdAccel, sf: Surfaces, side: Side, o: wp.array(dtype=wp.vec3),
                      d: wp.array(dtype=wp.vec3), t: wp.array(dtype=wp.float32), hit: wp.array(dtype=wp.int32),
                      pos: wp.array(dtype=wp.vec4), power: wp.array(dtype=wp.vec3), prim: wp.array(dtype=wp.int32),
                      flags: wp.array(dtype=wp.int32)):
    """Split and multipass layouts: photon_hit on what the layout's trace returned."""
    i = wp.tid()
    f = flags[i]
    if photon_state(f) == DEAD:
        return
    wp.atomic_add(side.rays, 0, wp.int64(1))
    photon_hit(accel, sf, o[i], d[i], t[i], hit[i], f, pos, power, prim, flags, i)


@functools.cache
def apply_hits_kernel(glossy: bool = False):
    """apply_photon_hits, or for a scene with engine/materials' BSDFs (glossy) its variant with
    photon_hit_func(True)."""
    if not glossy:
        return apply_photon_hits
    photon_hit = photon_hit_func(True)

    @wp.kernel(module="unique")
    def apply_photon_hits_glossy(accel: KdAccel, sf: Surfaces, side: Side, o: wp.array(dtype=wp.vec3),
                                 d: wp.array(dtype=wp.vec3), t: wp.array(dtype=wp.float32),
                                 hit: wp.array(dtype=wp.int32), pos: wp.array(dtype=wp.vec4),
                                 power: wp.array(dtype=wp.vec3), prim: wp.array(dtype=wp.int32),
                                 flags: wp.array(dtype=wp.int32)):
        i = wp.tid()
        f = flags[i]
        if photon_state(f) == DEAD:
            return
        wp.atomic_add(side.rays, 0, wp.int64(1))
        photon_hit(accel, sf, o[i], d[i], t[i], hit[i], f, pos, power, prim, flags, i)

    return apply_photon_hits_glossy


def bounce_kernel(kinds=()):
    """bounce_photons, with engine/materials' BSDF sampling compiled in only for a scene that
    has a rough or layered BSDF (it would more than triple the kernel's registers): kinds is
    engine/photon/bsdf.non_lambertian's tuple (or a bool, bsdf_kinds)."""
    return _bounce_kernel(bsdf_kinds(kinds))


@functools.cache
def _bounce_kernel(kinds: tuple):
    glossy = bool(kinds)
    textured = TEXTURED in kinds
    bsdf_sample = dispatch(kinds).sample  # the scene's kinds only (a full dispatch would spill registers)
    F = frame_funcs(ANISOTROPIC in kinds)  # the BSDF's tangent frame (Mitsuba's dp/du where anisotropic)

    @wp.kernel(module="unique")
    def bounce_photons(accel: KdAccel, sf: Surfaces, seed: int, group_seed: int, coherent: int, cone: float,
                       rr_depth: int, rr_power: float, pos: wp.array(dtype=wp.vec4), dir: wp.array(dtype=wp.vec3),
                       power: wp.array(dtype=wp.vec3), prim: wp.array(dtype=wp.int32),
                       flags: wp.array(dtype=wp.int32), ids: wp.array(dtype=wp.int32)):
        """Scatter every live photon once at its hit (in place); the next trace follows it."""
        i = wp.tid()
        f = flags[i]
        if photon_state(f) == DEAD:
            return
        pid = ids[i]
        rng = wp.rand_init(seed, pid)
        hit = prim[i]
        p = xyz(pos[i])
        ng = geometric_normal(accel.v0[hit], accel.v1[hit], accel.v2[hit])
        n = shading_normal(sf.nrm, hit, accel.v0[hit], accel.v1[hit], accel.v2[hit], p, ng)
        d = dir[i]
        mat = sf.tri_material[hit]
        kind = sf.mat_kind[mat]
        cos_i = -wp.dot(n, d)                      # > 0 on the (shading) front side
        pw = power[i]
        if accel.cut.has != 0 and photon_state(f) == STORED:  # undo photon_hit's 1 / opacity
            sw = stay_weight(accel.cut, hit, accel.v0[hit], accel.v1[hit], accel.v2[hit], p)
            if sw > 0.0:
                pw = pw / sw
        wo = wp.vec3(0.0)
        path_bit = f & DIFFUSE_BIT                 # the photon's class bit, set by its first diffuse bounce
        if kind == DIFFUSE:
            path_bit = DIFFUSE_BIT
            ns = n
            if cos_i < 0.0:
                ns = -n                            # two-sided: the side the photon arrived on
            xi1 = wp.randf(rng)
            xi2 = wp.randf(rng)
            u0 = float(0.0)
            v0 = float(0.0)
            if coherent != 0:
                g = wp.rand_init(group_seed, pid // GROUP)
                u0 = wp.randf(g)
                v0 = wp.randf(g)
            uv = square_sample(coherent, u0, v0, cone, xi1, xi2)
            wo = wp.normalize(onb_from(ns, cosine_hemisphere(uv[0], uv[1])))
            alb = diffuse_albedo(sf.tex, sf.mat_albedo[mat], mat, hit, accel.v0[hit], accel.v1[hit], accel.v2[hit], p)
            pw = wp.cw_mul(pw, alb)  # f cos / pdf = albedo
        elif kind == MIRROR:
            ns = n
            if cos_i < 0.0:
                ns = -n
            wo = reflect(d, ns)
            spec = sf.mat_albedo[mat]
            if wp.static(textured):
                spec = textured_rgb(sf.bsdf, mat, TEX_SPECULAR, hit_uv(sf.tex, hit, accel.v0[hit], accel.v1[hit],
                                                                     accel.v2[hit], p), spec)
            pw = wp.cw_mul(pw, wp.cw_mul(spec, fresnel_conductor(wp.abs(cos_i), sf.mat_eta[mat], sf.mat_k[mat])))
        elif kind == DIELECTRIC:
            # lobe chosen with its Fresnel probability: the weight is the specular reflectance or
            # transmittance (1 unless tinted)
            fr = fresnel_dielectric(cos_i, sf.mat_eta[mat][0])
            slot = TEX_SPECULAR
            spec = sf.bsdf.specular_reflectance[mat]
            if wp.randf(rng) < fr[0]:
                wo = reflect(d, n)
            else:
                wo = wp.normalize(refract(-d, n, fr[1], fr[3]))  # flux: no 1/eta^2 (importance transport)
                slot = TEX_TRANSMITTANCE
                spec = sf.bsdf.specular_transmittance[mat]
            if wp.static(textured):
                spec = textured_rgb(sf.bsdf, mat, slot, hit_uv(sf.tex, hit, accel.v0[hit], accel.v1[hit], accel.v2[hit],
                                                             p), spec)
            pw = wp.cw_mul(pw, spec)
        elif wp.static(glossy):
            # engine/materials' BSDFs, sampled in importance mode; a non-Dirac lobe makes the path
            # "diffuse" for the photon classes (Dirac lobes alone count as specular for the caustic map)
            nb = n
            if cos_i < 0.0 and sf.mat_twosided[mat] != 0:
                nb = -n
            tuv = wp.vec2(0.0)
            if wp.static(textured):
                tuv = hit_uv(sf.tex, hit, accel.v0[hit], accel.v1[hit], accel.v2[hit], p)
            tan = F.tangent(sf.nrm, hit, nb)
            bs = bsdf_sample(sf.bsdf, mat, tuv, F.local(-d, nb, tan), wp.randf(rng),
                             wp.vec2(wp.randf(rng), wp.randf(rng)), 1)
            wo = F.world(bs.wo, nb, tan)
            pw = wp.cw_mul(pw, bs.weight)
            if not lobe_is_delta(bs.lobe):
                path_bit = DIFFUSE_BIT
            if bs.pdf <= 0.0:
                pw = wp.vec3(0.0)
        if sf.nrm.has != 0:
            # Veach's adjoint BSDF for shading normals, |cos_s(wi) cos_g(wo) / (cos_s(wo) cos_g(wi))|
            # (Mitsuba's ptracer), and its leak test on wo; a stored (diffuse) photon's power
            # already carries cos_s(wi) / cos_g(wi) (photon_hit).
            cgo = wp.dot(ng, wo)
            cso = wp.dot(n, wo)
            if cgo * cso <= 0.0:
                pw = wp.vec3(0.0)
            elif photon_state(f) == STORED:
                pw = pw * (cgo / cso)
            else:
                pw = pw * wp.abs(cos_i * cgo / (cso * wp.dot(ng, d)))
        seg = photon_segments(f)
        state = FLIGHT
        if seg >= rr_depth:
            q = wp.min(wp.max(pw[0], wp.max(pw[1], pw[2])) / rr_power, 0.95)
            if wp.randf(rng) >= q:
                state = DEAD
            else:
                pw = pw / q
        if wp.max(pw[0], wp.max(pw[1], pw[2])) <= 0.0:
            state = DEAD
        pos[i] = with_segments(offset_origin(p, ng, wo, sf.eps), seg)
        dir[i] = wo
        power[i] = pw
        flags[i] = make_flags(seg, state) | path_bit

    return bounce_photons
