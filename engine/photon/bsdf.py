"""Surface data and the scattering functions shared by photon tracing and eye rays.

Every formula follows Mitsuba 3 so that the photon mapper converges to Mitsuba's images:
`fresnel_dielectric` is mitsuba/render/fresnel.h `fresnel()` (signed cos_theta_i, total
internal reflection gives 1), `fresnel_conductor` is its `fresnel_conductor()` (eta = 0,
k = 1, the "none" material, gives exactly 1), one-sided BSDFs are black from the back, and
BSDF frames take the shading normal, new rays start off the geometric one (engine/scene/normals.py).
Sample warps take (u, v) in [0, 1)^2 and are continuous in v across the seam v = 0 ~ 1
(polar maps), which keeps a coherent photon group together (engine/photon/emission.py).
"""
from __future__ import annotations

import functools

import numpy as np
import warp as wp

from ..materials import (ALL_KINDS, ANISOTROPIC, PLASTIC, THINDIELECTRIC, BsdfTable, dispatch, material_kinds,
                         upload_bsdf_table)
from ..materials.microfacet import fresnel_conductor  # noqa: F401  (the photon modules take it from here)
from ..sampling import (coordinate_system, cosine_hemisphere, onb_from, to_local,  # noqa: F401  (the photon
                        to_world)                                                  # modules take them from here)
from ..scene import DIELECTRIC, MIRROR
from ..scene.emission_texture import EmitterTextures, upload_emitter_textures
from ..scene.envmap import EnvMap, upload_envmap
from ..scene.frames import frame_funcs
from ..scene.normals import Normals, offset_origin, upload_normals  # noqa: F401  (offset_origin: as above)
from ..scene.textures import Textures, texture_table, upload_textures


@wp.struct
class Surfaces:
    tri_material: wp.array(dtype=wp.int32)
    tri_emission: wp.array(dtype=wp.vec3)
    mat_kind: wp.array(dtype=wp.int32)
    mat_albedo: wp.array(dtype=wp.vec3)   # diffuse / specular reflectance
    mat_eta: wp.array(dtype=wp.vec3)      # dielectric int_ior/ext_ior; conductor eta
    mat_k: wp.array(dtype=wp.vec3)        # conductor extinction
    mat_twosided: wp.array(dtype=wp.int32)
    eps: float                            # ray-origin offset along the normal (scene-relative)
    tex: Textures                         # bitmap diffuse reflectance (engine/textures.py)
    env: wp.vec3                          # constant environment radiance (0: none)
    nrm: Normals                          # shading normals (engine/scene/normals.py)
    bsdf: BsdfTable                       # every material's BSDF (engine/materials): the rough ones
    envmap: EnvMap                        # an environment map (engine/scene/envmap.py), if any
    et: EmitterTextures                   # textured area lights, projectors (engine/scene/emission_texture.py)


def non_lambertian(scene) -> tuple:
    """The BSDF kinds that a scene's kernels evaluate or sample through engine/materials' table:
    every used material of a rough or layered kind (thin glass, blendbsdf and principled
    included) and the kinds of a blend's two nested BSDFs (diffuse, mirror or glass among them),
    sorted, and engine/materials' pseudo-kind TEXTURED (last) where one of them has a textured
    parameter. Empty (false) for a scene of untextured diffuse, mirror and glass only: the kernels that need
    BSDF evaluation or sampling are compiled only for a non-empty one (the kernel factories
    take this tuple, `bsdf_kinds`), so a Lambertian scene's kernels stay as they were."""
    return material_kinds(scene.materials, scene.tri_material, table_only=True)


def bsdf_kinds(kinds) -> tuple:
    """A kernel factory's key: non_lambertian's tuple as it is; a bool (the old flag) as every
    kind (True) or none (False)."""
    if kinds is True:
        return ALL_KINDS
    if not kinds:
        return ()
    return tuple(sorted(set(int(k) for k in kinds)))


def upload_surfaces(scene, device) -> Surfaces:
    s = Surfaces()
    m = scene.materials
    s.tri_material = wp.array(scene.tri_material, dtype=wp.int32, device=device)
    s.tri_emission = wp.array(np.ascontiguousarray(scene.tri_emission, np.float32), dtype=wp.vec3, device=device)
    s.mat_kind = wp.array(m.kind, dtype=wp.int32, device=device)
    s.mat_albedo = wp.array(m.albedo, dtype=wp.vec3, device=device)
    s.mat_eta = wp.array(m.eta, dtype=wp.vec3, device=device)
    s.mat_k = wp.array(m.k, dtype=wp.vec3, device=device)
    s.mat_twosided = wp.array(m.twosided.astype(np.int32), dtype=wp.int32, device=device)
    s.eps = float(1e-5 * max(1.0, float(np.abs(scene.bounds).max())))
    s.tex = upload_textures(scene, device)
    s.env = wp.vec3(*(scene.env_radiance if scene.env_radiance is not None else np.zeros(3)).tolist())
    s.nrm = upload_normals(scene, device)
    s.bsdf = upload_bsdf_table(scene.materials.bsdf_params(), device, texture_table(scene))
    s.envmap = upload_envmap(scene, device)
    s.et = upload_emitter_textures(scene, device)
    return s


@wp.func
def uniform_sphere(u: float, v: float) -> wp.vec3:
    z = 1.0 - 2.0 * u
    r = wp.sqrt(wp.max(0.0, 1.0 - z * z))
    phi = 2.0 * wp.pi * v
    return wp.vec3(r * wp.cos(phi), r * wp.sin(phi), z)


@wp.func
def reflect(d: wp.vec3, n: wp.vec3) -> wp.vec3:
    return d - n * (2.0 * wp.dot(d, n))


@wp.func
def fresnel_dielectric(cos_theta_i: float, eta: float) -> wp.vec4:
    """Mitsuba's fresnel(): (R, cos_theta_t (sign opposite to cos_theta_i), eta_it, eta_ti)."""
    eta_it = eta
    eta_ti = 1.0 / eta
    if cos_theta_i < 0.0:
        eta_it = 1.0 / eta
        eta_ti = eta
    cos_t2 = 1.0 - (1.0 - cos_theta_i * cos_theta_i) * eta_ti * eta_ti
    ci = wp.abs(cos_theta_i)
    ct = wp.sqrt(wp.max(0.0, cos_t2))
    a_s = (ci - eta_it * ct) / (ci + eta_it * ct)
    a_p = (ct - eta_it * ci) / (ct + eta_it * ci)
    r = 0.5 * (a_s * a_s + a_p * a_p)
    if eta == 1.0:
        r = 0.0
    elif ci == 0.0:
        r = 1.0
    if cos_theta_i >= 0.0:
        ct = -ct
    return wp.vec4(r, ct, eta_it, eta_ti)


@wp.func
def refract(wi: wp.vec3, n: wp.vec3, cos_theta_t: float, eta_ti: float) -> wp.vec3:
    """Mitsuba's refract(): wi points away from the surface (towards where the ray came from)."""
    return n * (wp.dot(wi, n) * eta_ti + cos_theta_t) - wi * eta_ti


@wp.func
def local_dir(v: wp.vec3, n: wp.vec3) -> wp.vec3:
    """v in the BSDF frame about n (Mitsuba's tangents, engine/sampling.coordinate_system)."""
    s, t = coordinate_system(n)
    return to_local(v, s, t, n, 1.0)


@wp.func
def world_dir(v: wp.vec3, n: wp.vec3) -> wp.vec3:
    s, t = coordinate_system(n)
    return to_world(v, s, t, n, 1.0)


@wp.struct
class PointSurface:
    """What a gather point keeps of its surface beyond position and normal, for the BSDF
    evaluated there per photon or light sample: its texture coordinates (textured BSDF
    parameters) and its frame's tangent (anisotropic BSDFs, engine/scene/frames.py)."""
    uv: wp.vec2
    s: wp.vec3


@functools.cache
def photon_bsdf_func(kinds: tuple = ALL_KINDS):
    """photon_bsdf with the BSDF dispatch of the given kinds only (engine/materials.dispatch)."""
    bsdf_eval = dispatch(kinds).eval
    F = frame_funcs(ANISOTROPIC in kinds)

    @wp.func
    def photon_bsdf(tab: BsdfTable, mat: int, ps: PointSurface, n: wp.vec3, wi: wp.vec3, ph_dir: wp.vec3) -> wp.vec3:
        """f(wi, towards the photon's light) of material mat at a gather point with BSDF frame n
        (and tangent ps.s), texture coordinates ps.uv and eye direction wi (world, pointing away):
        the photon's power already carries the cosine (engine/photon/tracing.py), so Mitsuba's
        eval (f |cos|) is divided by it."""
        wo = F.local(-ph_dir, n, ps.s)
        c = wp.abs(wo[2])
        if c <= 0.0:
            return wp.vec3(0.0)
        return bsdf_eval(tab, mat, ps.uv, F.local(wi, n, ps.s), wo) / c

    return photon_bsdf


photon_bsdf = photon_bsdf_func(ALL_KINDS)  # every kind (engine/materials' full dispatch)


@wp.func
def plastic_coat_probability(tab: BsdfTable, mat: int, cos_i: float) -> float:
    """Mitsuba's plastic: the probability of sampling its smooth coating's reflection at
    incidence cos_i > 0, F ssw / (F ssw + (1 - F)(1 - ssw)) (ssw: its specular sampling weight)."""
    f = fresnel_dielectric(cos_i, tab.eta[mat])[0]
    ps = f * tab.specular_sampling_weight[mat]
    pd = (1.0 - f) * (1.0 - tab.specular_sampling_weight[mat])
    return ps / (ps + pd)


@wp.func
def leaf_delta_probability(tab: BsdfTable, mat: int, cos_i: float) -> float:
    """The probability that bsdf_sample picks a Dirac lobe of the non-blend material mat at
    incidence cos_i (the local z of wi): 1 for the Dirac-only kinds (smooth conductor, glass,
    thin glass), plastic's coating probability on its front side, 0 otherwise."""
    kind = tab.kind[mat]
    if kind == MIRROR or kind == DIELECTRIC or kind == THINDIELECTRIC:
        return 1.0
    if kind == PLASTIC and cos_i > 0.0:
        return plastic_coat_probability(tab, mat, cos_i)
    return 0.0


@wp.func
def blend_delta_choice(tab: BsdfTable, mat: int, w: float, cos_i: float, u1: float) -> wp.vec2:
    """Blend mat of weight w (at the hit: BsdfDispatch.blend_weight) at incidence cos_i: (the
    probability that bsdf_sample with a uniform u1 picks a Dirac lobe of one of its BSDFs, 1 if
    this u1 does, else 0), from the blend's own split of u1 (u1 > w: bsdf_0 with
    (u1 - w) / (1 - w), else bsdf_1 with u1 / w; table.bsdf_sample) and each BSDF's (plastic:
    u < its coating probability)."""
    c = tab.children[mat]
    p0 = leaf_delta_probability(tab, c[0], cos_i)
    p1 = leaf_delta_probability(tab, c[1], cos_i)
    dirac = float(0.0)
    if u1 > w:
        if p0 >= 1.0 or (u1 - w) / (1.0 - w) < p0:
            dirac = 1.0
    elif p1 >= 1.0 or u1 / w < p1:
        dirac = 1.0
    return wp.vec2((1.0 - w) * p0 + w * p1, dirac)
