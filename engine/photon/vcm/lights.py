"""The lights of vertex connection and merging: emission, illumination and the densities of both.

Bidirectional estimators need, for every light, three samplings and their densities in one
consistent set of measures (Georgiev et al. 2012, "Implementing vertex connection and
merging", section 5; SmallVCM's lights): `emit` (a light subpath's first vertex and direction:
emission density per solid angle, times the density of its position per area), `illuminate`
(a point's next-event sample: the direct density per solid angle at the receiver, and the
emission density the light would have had for the same ray) and `radiance_hit` (a camera
subpath that lands on a light: both densities of that light for the vertex it found). Lights
are chosen by power (engine/photon/emission.light_powers, the photons' choice), the choice's
probability folded into every density, so each technique's weight sees the same choice.

Lights: area-light triangles (Lambertian, front side of the shading normal, as Mitsuba's area
light), point lights (a Dirac in position and in the direct density; a spot emits uniformly
in its cutoff cone, its falloff in the energy), directional lights (a Dirac in direction,
positions on the disk of the scene's bounding sphere that faces it: SmallVCM's), projectors
(uniform over their film, 1 / (A cos^3) per solid angle; their texture / cos^3 in the energy), and the
environment (infinite: its direct density stays per solid angle; positions on that disk): a
constant one by uniform directions, a map by its luminance (engine/scene/envmap.py, the
photons' and the direct-light renderer's sampling). An area light's radiance may be a texture
(engine/scene/emission_texture.py): its choice and its densities stay those of its mean's
power and its area, the radiance it emits, sees and illuminates with is the texture's at the
point.
"""
from __future__ import annotations

import functools
from typing import NamedTuple

import numpy as np
import warp as wp

from ...direct import sample_cdf, sample_triangle, spot_falloff, upload_spots
from ...errors import PhotonbenchError
from ...sampling import cosine_hemisphere, onb_from
from ...scene.emission_texture import EmitterTextures, emitted_radiance, projector_photon, projector_weight
from ...scene.envmap import EnvMap, envmap_eval, envmap_pdf, envmap_sample
from ...scene.normals import Normals, offset_origin, shading_normal
from ...scene.textures import Textures
from ...traversal.common import KdAccel, geometric_normal
from ..bsdf import uniform_sphere
from ..emission import DIR_CODE, ENV_CODE, env_sphere, light_powers

INV_4PI = wp.constant(1.0 / (4.0 * np.pi))


@wp.struct
class VcmLights:
    cdf: wp.array(dtype=wp.float32)        # lights chosen in proportion to their power
    code: wp.array(dtype=wp.int32)         # triangle, -1 - k for point light k, DIR_CODE - k, ENV_CODE
    prob: wp.array(dtype=wp.float32)       # each light's choice probability
    tri_light: wp.array(dtype=wp.int32)    # per triangle: its light index, or -1
    env_light: int                         # the environment's light index, or -1
    count: int
    tri_emission: wp.array(dtype=wp.vec3)
    point_pos: wp.array(dtype=wp.vec3)
    point_intensity: wp.array(dtype=wp.vec3)
    env: wp.vec3                           # constant environment radiance
    envmap: EnvMap                         # or the environment map (has 1)
    has_spot: int                          # spot lights among the point lights (engine/direct.upload_spots)
    spot_frame: wp.array(dtype=wp.mat33)
    spot_cone: wp.array(dtype=wp.vec2)
    dir_dir: wp.array(dtype=wp.vec3)       # directional lights' travel directions
    dir_irr: wp.array(dtype=wp.vec3)       # and irradiance
    env_centre: wp.vec3                    # the scene's bounding sphere
    env_radius: float
    nrm: Normals                           # area lights emit about the shading normal
    eps: float
    tex: Textures                          # textured radiance (engine/scene/emission_texture.py)
    et: EmitterTextures


def upload_vcm_lights(scene, sf, device, estimator: str = "vcm") -> VcmLights:
    """The scene's lights; its emission, normals, textures and ray offset shared with the
    path kernels' Surfaces sf (engine/photon/bsdf.upload_surfaces), not uploaded again."""
    codes, power = light_powers(scene)
    scalar = power.mean(1)
    keep = scalar > 0
    codes, scalar = codes[keep], scalar[keep]
    if not len(codes):
        raise PhotonbenchError(f"{estimator}: scene '{scene.name}' has no lights")
    prob = scalar / scalar.sum()
    cdf = np.cumsum(prob)
    cdf[-1] = 1.0
    L = VcmLights()
    L.cdf = wp.array(cdf.astype(np.float32), dtype=wp.float32, device=device)
    L.code = wp.array(codes.astype(np.int32), dtype=wp.int32, device=device)
    L.prob = wp.array(prob.astype(np.float32), dtype=wp.float32, device=device)
    tri_light = np.full(len(scene.tri_material), -1, np.int32)
    tris = codes >= 0
    tri_light[codes[tris]] = np.flatnonzero(tris)
    L.tri_light = wp.array(tri_light, dtype=wp.int32, device=device)
    env = np.flatnonzero(codes == int(ENV_CODE))
    L.env_light = int(env[0]) if len(env) else -1
    L.count = len(codes)
    L.tri_emission = sf.tri_emission
    pp = scene.point_pos if len(scene.point_pos) else np.zeros((1, 3), np.float32)
    pi = scene.point_intensity if len(scene.point_intensity) else np.zeros((1, 3), np.float32)
    L.point_pos = wp.array(np.ascontiguousarray(pp, np.float32), dtype=wp.vec3, device=device)
    L.point_intensity = wp.array(np.ascontiguousarray(pi, np.float32), dtype=wp.vec3, device=device)
    e = scene.env_radiance if scene.env_radiance is not None else np.zeros(3)
    L.env = wp.vec3(*np.asarray(e, np.float64).tolist())
    L.envmap = sf.envmap
    L.has_spot, L.spot_frame, L.spot_cone = upload_spots(scene, device)
    dl = getattr(scene, "dir_lights", None)
    dl = dl if dl is not None and len(dl) else np.zeros((1, 6), np.float32)
    L.dir_dir = wp.array(np.ascontiguousarray(dl[:, :3], np.float32), dtype=wp.vec3, device=device)
    L.dir_irr = wp.array(np.ascontiguousarray(dl[:, 3:], np.float32), dtype=wp.vec3, device=device)
    c, r = env_sphere(scene)
    L.env_centre = wp.vec3(*c.tolist())
    L.env_radius = float(r)
    L.nrm = sf.nrm
    L.eps = sf.eps
    L.tex = sf.tex
    L.et = sf.et
    return L


@wp.func
def triangle_area(accel: KdAccel, e: int) -> float:
    return 0.5 * wp.length(wp.cross(accel.v1[e] - accel.v0[e], accel.v2[e] - accel.v0[e]))


@wp.func
def light_point(L: VcmLights, accel: KdAccel, e: int, u1: float, u2: float):
    """A uniform point of emitting triangle e: (point, geometric normal, shading normal, 1 / area)."""
    p0 = accel.v0[e]
    p1 = accel.v1[e]
    p2 = accel.v2[e]
    q = sample_triangle(p0, p1, p2, u1, u2)
    ng = geometric_normal(p0, p1, p2)
    return q, ng, shading_normal(L.nrm, e, p0, p1, p2, q, ng), 1.0 / triangle_area(accel, e)


@wp.func
def disk_origin(L: VcmLights, d: wp.vec3, u1: float, u2: float) -> wp.vec3:
    """An infinite light's ray start for direction d: a uniform point (density 1 / (pi R^2)) of
    the disk of the scene's bounding sphere that faces d, behind the scene."""
    r = L.env_radius * wp.sqrt(u1)
    phi = 2.0 * wp.pi * u2
    return L.env_centre - d * L.env_radius + onb_from(d, wp.vec3(r * wp.cos(phi), r * wp.sin(phi), 0.0))


@wp.func
def choose_light(L: VcmLights, u: float):
    """(code, choice probability) of the light chosen by u (in proportion to power)."""
    li = sample_cdf(L.cdf, L.count, u)
    return L.code[li], L.prob[li]


@wp.func
def disk_pdf(L: VcmLights) -> float:
    """disk_origin's density per area, 1 / (pi R^2)."""
    return 1.0 / (wp.pi * L.env_radius * L.env_radius)


@wp.func
def projects(L: VcmLights, k: int) -> bool:
    """Point light k is a projector."""
    if L.et.has_proj != 0:
        return L.et.point_tex[k] >= 0
    return False


@wp.func
def point_emission_pdf(L: VcmLights, k: int, d: wp.vec3) -> float:
    """The density (per solid angle) with which point light k emits towards the unit direction d:
    uniform over the sphere, over a spot's cutoff cone, or over a projector's film (1 / (A cos^3),
    0 outside its frustum), as `emit` samples them."""
    if L.has_spot == 0:
        return INV_4PI
    if projects(L, k):
        f = L.spot_frame[k]
        lz = wp.dot(wp.vec3(f[0, 2], f[1, 2], f[2, 2]), d)
        if lz <= 0.0:
            return 0.0
        tan = L.et.proj_tan[k]
        x = wp.dot(wp.vec3(f[0, 0], f[1, 0], f[2, 0]), d) / (lz * tan[0])
        y = wp.dot(wp.vec3(f[0, 1], f[1, 1], f[2, 1]), d) / (lz * tan[1])
        if wp.abs(x) > 1.0 or wp.abs(y) > 1.0:  # outside its frustum
            return 0.0
        return 1.0 / (4.0 * tan[0] * tan[1] * lz * lz * lz)
    return 1.0 / (2.0 * wp.pi * (1.0 - wp.cos(L.spot_cone[k][0])))


class LightFeatures(NamedTuple):
    """What a scene's lights need compiled into the path kernels (light_funcs): each costs
    every kernel registers where it is compiled in, so a scene's kernels have only its own."""
    spot: bool = True          # spot lights (and projectors) among the point lights
    projector: bool = True
    directional: bool = True
    envmap: bool = True


def light_features(scene) -> LightFeatures:
    dl = getattr(scene, "dir_lights", None)
    pt = getattr(scene, "point_tex", None)
    return LightFeatures(getattr(scene, "spot_frame", None) is not None, pt is not None and bool((pt >= 0).any()),
                         dl is not None and len(dl) > 0, getattr(scene, "env_map", None) is not None)


@functools.cache
def light_funcs(features: LightFeatures = LightFeatures()):
    """(emit, illuminate, radiance_hit) with the code of the lights in `features` only."""
    spot, projector, directional, envmap = (bool(f) for f in features)

    @wp.func
    def emit(L: VcmLights, accel: KdAccel, u_light: float, u1: float, u2: float, u3: float, u4: float):
        """A light subpath's start: (origin, direction, energy, emission pdf per solid angle (times
        the position's per area), direct pdf per area (per solid angle for the environment), the
        cosine at the light, finite (0: the environment, a directional light), delta (1: a point,
        spot or directional light)); the light's choice probability included. throughput = energy
        / emission pdf."""
        code, pick = choose_light(L, u_light)
        o = wp.vec3(0.0)
        d = wp.vec3(0.0, 0.0, 1.0)
        energy = wp.vec3(0.0)
        emission_pdf = float(0.0)
        direct_pdf = float(0.0)
        cos_light = float(1.0)
        finite = int(1)
        delta = int(0)
        disk = disk_pdf(L)
        if code == ENV_CODE:
            pdf_w = INV_4PI
            if wp.static(envmap):
                if L.envmap.has != 0:  # by the map's luminance
                    w_env, pdf_w = envmap_sample(L.envmap, u1, u2)
                    d = -w_env
                    if pdf_w > 0.0:
                        energy = envmap_eval(L.envmap, w_env)
                else:
                    d = -uniform_sphere(u1, u2)
                    energy = L.env
            else:
                d = -uniform_sphere(u1, u2)
                energy = L.env
            o = disk_origin(L, d, u3, u4)
            direct_pdf = pdf_w * pick
            emission_pdf = pdf_w * disk * pick
            finite = 0
        elif code < 0:
            point = int(1)
            if wp.static(directional):
                if code <= DIR_CODE:
                    point = 0
                    k = DIR_CODE - code
                    d = L.dir_dir[k]
                    o = disk_origin(L, d, u3, u4)
                    energy = L.dir_irr[k]
                    emission_pdf = disk * pick
                    finite = 0
            if point != 0:
                k = -1 - code
                o = L.point_pos[k]
                energy = L.point_intensity[k]
                pdf_w = INV_4PI
                if wp.static(spot):
                    if L.has_spot == 0:
                        d = uniform_sphere(u1, u2)
                    else:  # uniform in the spot's cone (the photons' sampling), its falloff in the energy
                        sc = L.spot_cone[k]
                        z = 1.0 - u1 * (1.0 - wp.cos(sc[0]))
                        rr = wp.sqrt(wp.max(0.0, 1.0 - z * z))
                        phi = 2.0 * wp.pi * u2
                        d = L.spot_frame[k] * wp.vec3(rr * wp.cos(phi), rr * wp.sin(phi), z)
                        energy = energy * spot_falloff(sc, z)
                        if wp.static(projector):
                            if projects(L, k):  # uniform over its film (the photons' sampling), its texture / cos^3
                                d, tw = projector_photon(L.et, L.tex, k, L.spot_frame[k], wp.vec2(u1, u2))
                                energy = wp.cw_mul(L.point_intensity[k],
                                                   projector_weight(L.et, L.tex, k, L.spot_frame[k], d))
                    pdf_w = point_emission_pdf(L, k, d)
                else:
                    d = uniform_sphere(u1, u2)
                emission_pdf = pdf_w * pick
            direct_pdf = pick
            delta = 1
        else:
            q, ng, n, inv_area = light_point(L, accel, code, u3, u4)
            local = cosine_hemisphere(u1, u2)
            d = wp.normalize(onb_from(n, local))
            cos_light = local[2]
            energy = emitted_radiance(L.et, L.tex, L.tri_emission, code, accel.v0[code], accel.v1[code], accel.v2[code],
                                      q) * cos_light
            emission_pdf = inv_area * cos_light / wp.pi * pick
            direct_pdf = inv_area * pick
            o = offset_origin(q, ng, d, L.eps)
        return o, d, energy, emission_pdf, direct_pdf, cos_light, finite, delta


    @wp.func
    def illuminate(L: VcmLights, accel: KdAccel, p: wp.vec3, u_light: float, u1: float, u2: float):
        """Next-event sample from point p: (unit direction to the light, distance (3e38: the
        environment, a directional light), radiance (a point light's intensity, a directional
        light's irradiance), direct pdf per solid angle at p (a point light's: the squared
        distance, a directional light's 1), emission pdf of the same ray, cosine at the light,
        delta (point, spot, directional light), the light's choice probability)."""
        code, pick = choose_light(L, u_light)
        wi = wp.vec3(0.0, 0.0, 1.0)
        dist = float(0.0)
        radiance = wp.vec3(0.0)
        direct_pdf = float(0.0)
        emission_pdf = float(0.0)
        cos_light = float(1.0)
        delta = int(0)
        disk = disk_pdf(L)
        if code == ENV_CODE:
            dist = 3.0e38
            wi = uniform_sphere(u1, u2)
            radiance = L.env
            direct_pdf = INV_4PI
            if wp.static(envmap):
                if L.envmap.has != 0:
                    radiance = wp.vec3(0.0)
                    wi, direct_pdf = envmap_sample(L.envmap, u1, u2)
                    if direct_pdf > 0.0:
                        radiance = envmap_eval(L.envmap, wi)
            emission_pdf = direct_pdf * disk
        elif code < 0:
            point = int(1)
            if wp.static(directional):
                if code <= DIR_CODE:
                    point = 0
                    k = DIR_CODE - code
                    wi = -L.dir_dir[k]
                    dist = 3.0e38
                    radiance = L.dir_irr[k]
                    direct_pdf = 1.0
                    emission_pdf = disk
            if point != 0:
                k = -1 - code
                to_l = L.point_pos[k] - p
                dist2 = wp.dot(to_l, to_l)
                dist = wp.sqrt(dist2)
                wi = to_l / dist
                radiance = L.point_intensity[k]
                emission_pdf = INV_4PI
                if wp.static(spot):
                    if L.has_spot != 0:
                        f = L.spot_frame[k]
                        radiance = radiance * spot_falloff(L.spot_cone[k],
                                                           -wp.dot(wp.vec3(f[0, 2], f[1, 2], f[2, 2]), wi))
                        if wp.static(projector):
                            if L.et.has_proj != 0:  # a projector's texture and cos^3 (1 for a spot)
                                radiance = wp.cw_mul(radiance, projector_weight(L.et, L.tex, k, f, -wi))
                    emission_pdf = point_emission_pdf(L, k, -wi)
                direct_pdf = dist2
            delta = 1
        else:
            q, ng, n, inv_area = light_point(L, accel, code, u1, u2)
            to_l = q - p
            dist2 = wp.dot(to_l, to_l)
            dist = wp.sqrt(dist2)
            wi = to_l / dist
            cos_l = -wp.dot(n, wi)
            if cos_l > 0.0:
                radiance = emitted_radiance(L.et, L.tex, L.tri_emission, code, accel.v0[code], accel.v1[code],
                                            accel.v2[code], q)
                direct_pdf = inv_area * dist2 / cos_l
                emission_pdf = inv_area * cos_l / wp.pi
                cos_light = cos_l
        return wi, dist, radiance, direct_pdf, emission_pdf, cos_light, delta, pick


    @wp.func
    def radiance_hit(L: VcmLights, accel: KdAccel, prim: int, q: wp.vec3, d: wp.vec3):
        """What a camera subpath's ray d finds at triangle prim's point q (prim < 0: the
        environment): (radiance, direct pdf per area (per solid angle for the environment), emission
        pdf), both densities with the light's choice probability."""
        radiance = wp.vec3(0.0)
        direct_pdf = float(0.0)
        emission_pdf = float(0.0)
        if prim < 0:
            if L.env_light >= 0:
                pick = L.prob[L.env_light]
                pdf_w = INV_4PI
                radiance = L.env
                if wp.static(envmap):
                    if L.envmap.has != 0:
                        pdf_w = envmap_pdf(L.envmap, d)
                        radiance = envmap_eval(L.envmap, d)
                direct_pdf = pdf_w * pick
                emission_pdf = pdf_w * disk_pdf(L) * pick
            return radiance, direct_pdf, emission_pdf
        li = L.tri_light[prim]
        if li < 0:
            return radiance, direct_pdf, emission_pdf
        p0 = accel.v0[prim]
        p1 = accel.v1[prim]
        p2 = accel.v2[prim]
        n = shading_normal(L.nrm, prim, p0, p1, p2, q, geometric_normal(p0, p1, p2))
        cos_l = -wp.dot(n, d)
        if cos_l > 0.0:
            pick = L.prob[li]
            inv_area = 1.0 / triangle_area(accel, prim)
            radiance = emitted_radiance(L.et, L.tex, L.tri_emission, prim, p0, p1, p2, q)
            direct_pdf = inv_area * pick
            emission_pdf = inv_area * cos_l / wp.pi * pick
        return radiance, direct_pdf, emission_pdf

    return emit, illuminate, radiance_hit


emit, illuminate, radiance_hit = light_funcs()  # every light (the generic kernels: wavefront's starts)
