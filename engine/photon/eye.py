"""Eye points (visible points): eye rays through specular chains to the first diffuse hit.

`spp` samples per pixel and pass (box filter, as engine/direct.py; the render's samples of a
pixel are consecutive points of one shifted R2 sequence over every pass, pass_sample) follow
specular chains (mirror; glass with the Fresnel choice) to the first diffuse hit, a *visible
point* with the path's weight, the BSDF value f = albedo / pi, its shading normal (engine/scene/normals.py) turned towards the eye, and
the largest photon depth that keeps the whole path within max_depth (engine/photon/record.py);
emission seen on an emitter's front side is added on the way. Samples run through 8x4 pixel
tiles, so the 32 threads of a warp trace and gather neighbouring pixels.
"""
from __future__ import annotations

import functools

import warp as wp

from ..camera import THINLENS, CameraParams, camera_ray
from ..materials import (ANISOTROPIC, BLEND, PLASTIC, ROUGHCONDUCTOR, ROUGHDIELECTRIC, TEX_SPECULAR, TEX_TRANSMITTANCE, TEXTURED,
                         THINDIELECTRIC, dispatch, has_transmission, lobe_is_delta, textured_rgb)
from ..materials import thindielectric as td
from ..scene import DIELECTRIC, DIFFUSE, MIRROR
from ..scene.emission_texture import emitted_radiance
from ..scene.envmap import env_radiance
from ..scene.frames import frame_funcs
from ..scene.normals import shading_normal
from ..scene.textures import diffuse_albedo, hit_uv
from ..traversal.common import KdAccel, Side, geometric_normal
from .bsdf import (PointSurface, Surfaces, blend_delta_choice, bsdf_kinds, fresnel_conductor, fresnel_dielectric,
                   local_dir, non_lambertian, offset_origin, plastic_coat_probability, reflect, refract, world_dir)
from .qmc import r2_sample, render_sample

EYE_MAX_SEGMENTS = wp.constant(64)  # cap of the eye's specular chain for max_depth -1 (unlimited)


# -- visible points ---------------------------------------------------------------------------
TILE_W, TILE_H = 8, 4  # a warp's 32 pixels: a compact tile, not 32 pixels of one row
_TILE_W, _TILE_H = wp.constant(TILE_W), wp.constant(TILE_H)


def tiled_pixels(width: int, height: int) -> int:
    """Pixel slots in tile order: the image padded to whole 8x4 tiles."""
    return -(-width // TILE_W) * TILE_W * -(-height // TILE_H) * TILE_H


@wp.func
def tile_pixel(j: int, width: int) -> wp.vec2i:
    """(x, y) of pixel slot j: slots run through 8x4 tiles (row-major inside a tile, tiles
    row-major), so the 32 threads of a warp trace and gather 32 neighbouring pixels."""
    tiles_x = (width + _TILE_W - 1) // _TILE_W
    t = j // (_TILE_W * _TILE_H)
    w = j - t * (_TILE_W * _TILE_H)
    return wp.vec2i((t % tiles_x) * _TILE_W + w % _TILE_W, (t // tiles_x) * _TILE_H + w // _TILE_W)


@wp.func
def pixel_slot(x: int, y: int, width: int) -> int:
    tiles_x = (width + _TILE_W - 1) // _TILE_W
    return ((y // _TILE_H) * tiles_x + x // _TILE_W) * (_TILE_W * _TILE_H) + (y % _TILE_H) * _TILE_W + x % _TILE_W


class VisiblePoints:
    """spp eye samples per pixel slot (tiled_pixels of them, in tile order) of one pass: slot j
    owns samples j * spp ... j * spp + spp - 1; padding slots beyond the image see nothing.
    BYTES per sample (and SURFACE_BYTES more with textured or anisotropic BSDFs), outside the
    photon memory budget; `tab` is the scene's BsdfTable (the gathers evaluate a non-Lambertian
    point's BSDF per photon, its textured parameters at the point's uv, in its tangent frame)."""
    BYTES = 4 * 12 + 4 + 16
    SURFACE_BYTES = 20

    def __init__(self, n: int, device, tab, surface: bool = False):
        self.n = n
        self.tab = tab
        # texture coordinates and tangent (bsdf.PointSurface; kept only where a BSDF is textured or anisotropic)
        self.surf = wp.zeros(n if surface else 1, dtype=PointSurface, device=device)
        self.pos = wp.empty(n, dtype=wp.vec3, device=device)
        self.nrm = wp.empty(n, dtype=wp.vec3, device=device)      # shading normal (the BSDF frame's z)
        self.wo = wp.empty(n, dtype=wp.vec4, device=device)       # eye direction; w: material, -1 Lambertian
        self.weight = wp.empty(n, dtype=wp.vec3, device=device)   # path weight (* albedo / pi: Lambertian)
        self.max_seg = wp.empty(n, dtype=wp.int32, device=device)  # photon segments allowed (0: none)
        self.acc = wp.empty(n, dtype=wp.vec3, device=device)       # emission + gathered radiance


@wp.struct
class EyePath:
    """An eye sample's path through specular chains (the visible points)."""
    o: wp.vec3
    d: wp.vec3
    w: wp.vec3         # path weight
    emitted: wp.vec3   # emission seen on the way
    e: int             # segments of the path so far, the next one included
    rng: wp.uint32
    done: int          # 1: ended; pos, nrm, fw, max_seg hold its visible point (max_seg 0: none)
    pos: wp.vec3
    nrm: wp.vec3
    wo: wp.vec4        # eye direction at the visible point; w: its material (-1: Lambertian)
    fw: wp.vec3        # path weight * albedo / pi (a non-Lambertian point: the path weight)
    max_seg: int
    uv: wp.vec2        # the visible point's texture coordinates (a scene with textured BSDF parameters)
    tan: wp.vec3       # its BSDF frame's tangent (a scene with anisotropic BSDFs: engine/scene/frames.py)


@wp.func
def pass_sample(k: int, seq_seed: int, pix: int) -> wp.vec2:
    """Where in its pixel the pixel's k-th eye sample of the render falls (pass p's slot j of spp:
    k = p spp + j): point k of the R2 sequence, shifted per pixel (Cranley-Patterson) by a shift
    that stays the same in every pass, so that all the render's samples together cover the pixel
    evenly, not only one pass's (random points leave clumps and gaps: the noise at an edge or a
    small light falls as 1/N in variance instead of faster). Each point is still uniform over the
    pixel, the shift being uniform, so the estimate stays unbiased; an SPPM slot's samples (stride
    spp) are a Kronecker sequence of their own and cover the pixel too."""
    return r2_sample(k, seq_seed, pix)


@wp.func
def eye_start(cam: CameraParams, i: int, spp: int, seed: int, pass_k: int, seq_seed: int) -> EyePath:
    """Sample i of pass pass_k: its pixel slot's camera ray (box filter), placed by pass_sample
    (seq_seed: the same in every pass; seed: this pass's, for the path's own choices)."""
    s = EyePath()
    s.w = wp.vec3(1.0)
    s.wo = wp.vec4(0.0, 0.0, 0.0, -1.0)
    s.e = 1
    pix = i // spp
    xy = tile_pixel(pix, cam.width)
    x = xy[0]
    y = xy[1]
    if x >= cam.width or y >= cam.height:  # padding of the last tiles
        s.done = 1
        return s
    j = pass_sample(render_sample(i, spp, pass_k), seq_seed, pix)
    rng = wp.rand_init(seed, i)
    lens = wp.vec2(0.5, 0.5)
    if cam.kind == THINLENS:  # the aperture sample, after the pixel position
        lens = wp.vec2(wp.randf(rng), wp.randf(rng))
    s.rng = rng
    o, d = camera_ray(cam, (float(x) + j[0]) / float(cam.width), (float(y) + j[1]) / float(cam.height), lens)
    s.o = o
    s.d = d
    return s


def eye_hit_func(kinds, envmap: bool):
    """eye_hit, with the rough and layered BSDFs' handling (kinds: engine/photon/bsdf.non_lambertian's
    tuple, or a bool) and the environment map's lookup (envmap) compiled in only for a scene
    that has them: they would cost every scene registers (Scene.env_map)."""
    return _eye_hit_func(bsdf_kinds(kinds), bool(envmap))


@functools.cache
def _eye_hit_func(kinds: tuple, envmap: bool):
    glossy = bool(kinds)
    # a blend's Dirac BSDF (mirror, glass, thin glass, plastic's coating), sampled through the
    # dispatch of the scene's kinds: compiled only where a blend may have one
    dirac_kinds = (MIRROR, DIELECTRIC, THINDIELECTRIC, PLASTIC)
    blends = BLEND in kinds and any(k in kinds for k in dirac_kinds)
    textured = TEXTURED in kinds
    F = frame_funcs(ANISOTROPIC in kinds)  # the BSDF's tangent frame (Mitsuba's dp/du where anisotropic)
    D = dispatch(kinds, sample_kinds=dirac_kinds)  # (the other BSDF: any kind)
    bsdf_sample = D.sample

    @wp.func
    def eye_hit(accel: KdAccel, sf: Surfaces, s: EyePath, t: float, prim: int, max_depth: int) -> EyePath:
        """The path after its segment hit `prim` at t (< 0: missed): add emission seen on a front
        side, end at the first non-Dirac surface (its visible point, if the depth allows a photon:
        Lambertian with albedo / pi in its weight, any other BSDF evaluated per photon) or continue
        through a Dirac lobe (mirror; glass and thin glass with the Fresnel choice; plastic's
        coating, chosen with Mitsuba's probability; a blend's Dirac BSDF, chosen and sampled as
        Mitsuba's blendbsdf samples it) as the next segment."""
        out = s
        if prim < 0:
            if wp.static(envmap):
                out.emitted = s.emitted + wp.cw_mul(s.w, env_radiance(sf.envmap, sf.env, s.d))  # escaped: the map
            else:
                out.emitted = s.emitted + wp.cw_mul(s.w, sf.env)  # escaped: the constant environment
            out.done = 1
            return out
        d = s.d
        hp = s.o + d * t
        ng = geometric_normal(accel.v0[prim], accel.v1[prim], accel.v2[prim])
        n = shading_normal(sf.nrm, prim, accel.v0[prim], accel.v1[prim], accel.v2[prim], hp, ng)
        cos_i = -wp.dot(n, d)
        front = cos_i > 0.0  # the shading side, as Mitsuba's BSDFs and area lights see it
        if front:
            le = emitted_radiance(sf.et, sf.tex, sf.tri_emission, prim, accel.v0[prim], accel.v1[prim], accel.v2[prim],
                                  hp)
            out.emitted = s.emitted + wp.cw_mul(s.w, le)  # area lights emit on their front side
        mat = sf.tri_material[prim]
        kind = sf.mat_kind[mat]
        transmits = kind == DIELECTRIC or kind == THINDIELECTRIC or kind == ROUGHDIELECTRIC
        if wp.static(glossy):
            transmits = has_transmission(sf.bsdf, mat)  # also principled with spec_trans, a blend with glass
        if not transmits and not front and sf.mat_twosided[mat] == 0:
            out.done = 1  # one-sided BSDF seen from the back: black, as in Mitsuba
            return out
        ns = n
        if not front:
            ns = -n
        if kind == DIFFUSE:
            if s.e < max_depth:
                out.pos = hp
                out.nrm = ns
                alb = diffuse_albedo(sf.tex, sf.mat_albedo[mat], mat, prim, accel.v0[prim], accel.v1[prim],
                                     accel.v2[prim], hp)
                out.fw = wp.cw_mul(s.w, alb) / wp.pi
                out.max_seg = max_depth - s.e
            out.done = 1
            return out
        nb = ns  # the BSDF frame: flipped to the eye for a two-sided BSDF, the surface's own for glass
        if transmits:
            nb = n
        rng = s.rng
        tuv = wp.vec2(0.0)  # the hit's texture coordinates: where textured BSDF parameters are read
        if wp.static(textured):
            tuv = hit_uv(sf.tex, prim, accel.v0[prim], accel.v1[prim], accel.v2[prim], hp)
        if wp.static(glossy):
            if kind >= ROUGHCONDUCTOR and kind != THINDIELECTRIC:
                # A non-Dirac BSDF: the visible point (photons weighed by f per direction), except
                # where plastic's smooth coating is chosen (its Fresnel-weighted lobe choice, Mitsuba's)
                # or a blend's Dirac BSDF (the blend's own choice of BSDF and lobe by u1).
                tan = F.tangent(sf.nrm, prim, nb)
                coat = float(0.0)
                if kind == PLASTIC:
                    coat = plastic_coat_probability(sf.bsdf, mat, wp.abs(cos_i))
                u1 = wp.randf(rng)
                dirac = u1 < coat
                if wp.static(blends):
                    wi = F.local(-d, nb, tan)
                    if kind == BLEND:
                        choice = blend_delta_choice(sf.bsdf, mat, D.blend_weight(sf.bsdf, mat, tuv), wi[2], u1)
                        coat = choice[0]
                        dirac = choice[1] > 0.0
                if not dirac:
                    out.rng = rng
                    if s.e < max_depth:
                        out.pos = hp
                        out.nrm = nb
                        out.wo = wp.vec4(-d[0], -d[1], -d[2], float(mat))
                        out.uv = tuv
                        out.tan = tan
                        out.fw = s.w / (1.0 - coat)
                        out.max_seg = max_depth - s.e
                    out.done = 1
                    return out
                if wp.static(blends):
                    if kind == BLEND:
                        # Mitsuba's blendbsdf sample (radiance mode): the Dirac BSDF's lobe, weighted by
                        # the mixture of both BSDFs (table.bsdf_sample); its probability is in u1's choice
                        bs = bsdf_sample(sf.bsdf, mat, tuv, wi, u1, wp.vec2(wp.randf(rng), wp.randf(rng)), 0)
                        out.w = wp.cw_mul(s.w, bs.weight)
                        if bs.pdf <= 0.0 or not lobe_is_delta(bs.lobe):
                            out.w = wp.vec3(0.0)
                        d = F.world(bs.wo, nb, tan)
                if kind == PLASTIC:
                    spec = sf.bsdf.specular_reflectance[mat]
                    if wp.static(textured):
                        spec = textured_rgb(sf.bsdf, mat, TEX_SPECULAR, tuv, spec)
                    out.w = wp.cw_mul(s.w, spec) * (
                        fresnel_dielectric(wp.abs(cos_i), sf.bsdf.eta[mat])[0] / coat)
                    d = reflect(d, ns)
                out.rng = rng
        if s.e >= max_depth:
            out.done = 1
            return out
        if kind == MIRROR:
            spec = sf.mat_albedo[mat]
            if wp.static(textured):
                spec = textured_rgb(sf.bsdf, mat, TEX_SPECULAR, tuv, spec)
            out.w = wp.cw_mul(s.w, wp.cw_mul(spec, fresnel_conductor(wp.abs(cos_i), sf.mat_eta[mat], sf.mat_k[mat])))
            d = reflect(d, ns)
        elif wp.static(glossy) and kind == THINDIELECTRIC:
            tp = td.ThinDielectricParams()  # its own sampler, not the dispatcher: a light kernel for every scene
            tp.eta = sf.bsdf.eta[mat]
            tp.specular_reflectance = sf.bsdf.specular_reflectance[mat]
            tp.specular_transmittance = sf.bsdf.specular_transmittance[mat]
            if wp.static(textured):
                tp.specular_reflectance = textured_rgb(sf.bsdf, mat, TEX_SPECULAR, tuv, tp.specular_reflectance)
                tp.specular_transmittance = textured_rgb(sf.bsdf, mat, TEX_TRANSMITTANCE, tuv,
                                                         tp.specular_transmittance)
            bs = td.sample(tp, local_dir(-d, nb), wp.randf(rng), wp.vec2(wp.randf(rng), wp.randf(rng)), 0)
            out.w = wp.cw_mul(s.w, bs.weight)
            d = world_dir(bs.wo, nb)
            out.rng = rng
        elif kind == DIELECTRIC:
            # Mitsuba's dielectric: the lobe chosen with its Fresnel probability, weighted by the
            # specular reflectance or transmittance (1 unless tinted)
            fr = fresnel_dielectric(cos_i, sf.mat_eta[mat][0])
            if wp.randf(rng) < fr[0]:
                d = reflect(d, n)
                spec = sf.bsdf.specular_reflectance[mat]
                if wp.static(textured):
                    spec = textured_rgb(sf.bsdf, mat, TEX_SPECULAR, tuv, spec)
                out.w = wp.cw_mul(s.w, spec)
            else:
                d = wp.normalize(refract(-d, n, fr[1], fr[3]))
                spec = sf.bsdf.specular_transmittance[mat]
                if wp.static(textured):
                    spec = textured_rgb(sf.bsdf, mat, TEX_TRANSMITTANCE, tuv, spec)
                out.w = wp.cw_mul(s.w, spec) * (fr[3] * fr[3])  # radiance mode: x eta_ti^2 across the interface
            out.rng = rng
        out.d = d
        out.o = offset_origin(hp, ng, d, sf.eps)
        out.e = s.e + 1
        return out

    return eye_hit


def eye_flags(scene) -> tuple[tuple, bool]:
    """(kinds, envmap): the eye_hit_func variant of a scene (kinds: bsdf.non_lambertian's)."""
    return non_lambertian(scene), getattr(scene, "env_map", None) is not None


@wp.func
def write_visible_point(s: EyePath, i: int, vp_pos: wp.array(dtype=wp.vec3), vp_nrm: wp.array(dtype=wp.vec3),
                        vp_wo: wp.array(dtype=wp.vec4), vp_weight: wp.array(dtype=wp.vec3),
                        vp_max_seg: wp.array(dtype=wp.int32), vp_acc: wp.array(dtype=wp.vec3),
                        vp_surf: wp.array(dtype=PointSurface)):
    vp_pos[i] = s.pos
    vp_nrm[i] = s.nrm
    vp_wo[i] = s.wo
    vp_weight[i] = s.fw
    vp_max_seg[i] = s.max_seg
    vp_acc[i] = s.emitted
    if i < vp_surf.shape[0]:  # (one element where no BSDF is textured or anisotropic)
        ps = PointSurface()
        ps.uv = s.uv
        ps.s = s.tan
        vp_surf[i] = ps


def eye_kernel(walk, kinds=(), envmap: bool = False):
    """The uber layout: a sample's whole specular chain in one kernel (kinds, envmap: eye_flags)."""
    return _eye_kernel(walk, bsdf_kinds(kinds), bool(envmap))


@functools.cache
def _eye_kernel(walk, kinds: tuple, envmap: bool):
    eye_hit = eye_hit_func(kinds, envmap)

    @wp.kernel(module="unique")
    def trace_eye(accel: KdAccel, sf: Surfaces, cam: CameraParams, side: Side, spp: int, seed: int, pass_k: int,
                  seq_seed: int, max_depth: int, vp_pos: wp.array(dtype=wp.vec3), vp_nrm: wp.array(dtype=wp.vec3),
                  vp_wo: wp.array(dtype=wp.vec4), vp_weight: wp.array(dtype=wp.vec3),
                  vp_max_seg: wp.array(dtype=wp.int32), vp_acc: wp.array(dtype=wp.vec3),
                  vp_surf: wp.array(dtype=PointSurface)):
        i = wp.tid()
        s = eye_start(cam, i, spp, seed, pass_k, seq_seed)
        for _bounce in range(EYE_MAX_SEGMENTS):
            if s.done != 0:
                break
            t, prim = walk(accel, side, i, s.o, s.d, 0.0, 3.0e38)
            wp.atomic_add(side.rays, 0, wp.int64(1))
            s = eye_hit(accel, sf, s, t, prim, max_depth)
        write_visible_point(s, i, vp_pos, vp_nrm, vp_wo, vp_weight, vp_max_seg, vp_acc, vp_surf)
    return trace_eye


@wp.func
def first_ray(s: EyePath, i: int, paths: wp.array(dtype=EyePath), o: wp.array(dtype=wp.vec3),
              d: wp.array(dtype=wp.vec3), t_max: wp.array(dtype=wp.float32)):
    """Split and multipass layouts: path i and its first segment as a ray (none once done)."""
    paths[i] = s
    o[i] = s.o
    d[i] = s.d
    t_max[i] = 3.0e38
    if s.done != 0:
        t_max[i] = 0.0


@wp.kernel
def eye_begin(cam: CameraParams, spp: int, seed: int, pass_k: int, seq_seed: int, paths: wp.array(dtype=EyePath),
              o: wp.array(dtype=wp.vec3), d: wp.array(dtype=wp.vec3), t_max: wp.array(dtype=wp.float32)):
    """Split and multipass layouts: start every path; its first segment as a ray."""
    i = wp.tid()
    first_ray(eye_start(cam, i, spp, seed, pass_k, seq_seed), i, paths, o, d, t_max)


def eye_advance_kernel(kinds=(), envmap: bool = False):
    return _eye_advance_kernel(bsdf_kinds(kinds), bool(envmap))


@functools.cache
def _eye_advance_kernel(kinds: tuple, envmap: bool):
    eye_hit = eye_hit_func(kinds, envmap)

    @wp.kernel(module="unique")
    def eye_advance(accel: KdAccel, sf: Surfaces, side: Side, max_depth: int, paths: wp.array(dtype=EyePath),
                    t: wp.array(dtype=wp.float32), prim: wp.array(dtype=wp.int32), o: wp.array(dtype=wp.vec3),
                    d: wp.array(dtype=wp.vec3), t_max: wp.array(dtype=wp.float32), active: wp.array(dtype=wp.int32)):
        """Split and multipass layouts: eye_hit on what the layout's trace returned; the next rays."""
        i = wp.tid()
        s = paths[i]
        if s.done != 0:
            return
        wp.atomic_add(side.rays, 0, wp.int64(1))
        s = eye_hit(accel, sf, s, t[i], prim[i], max_depth)
        paths[i] = s
        o[i] = s.o
        d[i] = s.d
        if s.done != 0:
            t_max[i] = 0.0
        else:
            wp.atomic_add(active, 0, 1)

    return eye_advance


@wp.kernel
def eye_end(paths: wp.array(dtype=EyePath), vp_pos: wp.array(dtype=wp.vec3), vp_nrm: wp.array(dtype=wp.vec3),
            vp_wo: wp.array(dtype=wp.vec4), vp_weight: wp.array(dtype=wp.vec3), vp_max_seg: wp.array(dtype=wp.int32),
            vp_acc: wp.array(dtype=wp.vec3), vp_surf: wp.array(dtype=PointSurface)):
    i = wp.tid()
    write_visible_point(paths[i], i, vp_pos, vp_nrm, vp_wo, vp_weight, vp_max_seg, vp_acc, vp_surf)


@wp.kernel
def resolve_pixels(vp_acc: wp.array(dtype=wp.vec3), spp: int, width: int, out: wp.array(dtype=wp.vec3)):
    p = wp.tid()  # row-major pixel of the image
    j = pixel_slot(p % width, p // width, width)
    s = wp.vec3(0.0)
    for k in range(spp):
        s += vp_acc[j * spp + k]
    out[p] = s / float(spp)
