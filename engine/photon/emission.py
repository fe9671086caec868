"""Photon emission (paper section 3): lights chosen by power, photons in coherent groups.

Coherent emission: photons come in groups of GROUP_SIZE = 32 consecutive
ids. A group shares one light sample (the emitter, and for an area light the triangle),
and one base point (u0, v0) of the direction's square sample; photon j of the group uses
    (u, v) = frac((u0, v0) + delta_j),  delta_j = cone * (xi1 - 1/2, (xi2 - 1/2) / (2 pi)),
with its own (xi1, xi2), mapped through the usual warp (cosine hemisphere about the front
normal for area lights, uniform sphere for point lights); its position on the triangle is
its own uniform sample. The directions of a group thus spread over about `cone` radians.
Unbiased: (u0, v0) is uniform on the torus [0,1)^2 and independent of delta_j, so
frac((u0, v0) + delta_j) is exactly uniform for every photon (a Cranley-Patterson rotation),
and the shared light sample has, for every photon, the probability of an independent one;
each photon therefore has exactly the distribution of an independently emitted photon and
the sum over photons has the right expectation; the group only correlates the photons
(more variance, no bias). Diffuse bounces reuse the scheme (paper: "same for reflected
photons", engine/photon/tracing.py): a group draws a fresh base point per generation,
independent of the photons' state, and each photon maps its shifted sample in its own
surface frame.

Emission samples over the render: a group's light sample and base point (coherent), or a
photon's light sample and direction sample (independent), are one point of the render's R3
sequence (engine/photon/qmc.py) with one random shift per render, pass k's units taking points
k x (units per pass) onwards, so the groups of all passes together spread over the lights
and their directions rather than only those of one pass. Each point stays uniform (the shift):
unbiased as before. The photon's own offset, its position on a triangle and every bounce
stay random.
"""
from __future__ import annotations

import numpy as np
import warp as wp

from ..direct import sample_cdf, sample_triangle, spot_falloff, upload_spots
from ..errors import PhotonbenchError
from ..scene.emission_texture import emission_weight, is_projector, projector_photon, projector_power, unit_powers
from ..scene.envmap import EnvMap, envmap_eval, envmap_power, envmap_sample, upload_envmap
from ..scene.normals import shading_normal
from ..traversal.common import KdAccel, geometric_normal
from .bsdf import Surfaces, cosine_hemisphere, offset_origin, onb_from, uniform_sphere
from .qmc import r3_point
from .record import FLIGHT, GROUP, make_flags, with_segments


# -- lights -------------------------------------------------------------------------------
@wp.struct
class PhotonLights:
    cdf: wp.array(dtype=wp.float32)        # emitters chosen in proportion to their power
    prim: wp.array(dtype=wp.int32)         # triangle, or -1 - k for point light k
    power_over_pdf: wp.array(dtype=wp.vec3)  # Phi_e / p_e (divided by the photon count at emission)
    point_pos: wp.array(dtype=wp.vec3)
    count: int
    env_centre: wp.vec3                    # constant environment: the scene's bounding sphere
    env_radius: float
    has_spot: int                          # spot lights among the point lights (engine/direct.py)
    spot_frame: wp.array(dtype=wp.mat33)
    spot_cone: wp.array(dtype=wp.vec2)
    dir_dir: wp.array(dtype=wp.vec3)       # directional lights' travel directions
    envmap: EnvMap                         # an environment map (engine/scene/envmap.py), if any
    env_prob: float                        # the environment's probability among the lights


ENV_CODE = wp.constant(-(1 << 30))         # light code of the constant environment
DIR_CODE = wp.constant(-(1 << 29))         # directional light k: DIR_CODE - k


def env_sphere(scene) -> tuple[np.ndarray, float]:
    """Centre and radius of the sphere that bounds the scene (photons from the environment
    enter through a disk of this radius facing the sphere)."""
    lo, hi = scene.bounds.astype(np.float64)
    return (lo + hi) / 2, float(np.linalg.norm(hi - lo)) / 2 * 1.001 + 1e-6


def light_powers(scene) -> tuple[np.ndarray, np.ndarray]:
    """(prim code, RGB power Phi in W) of every emitter: 4 pi I for point lights (a spot:
    I times its cone's solid angle 2 pi (1 - cos cutoff), the falloff applied per photon; a
    projector: pi scale A times its irradiance's mean over the film, engine/scene/emission_texture.py),
    pi * A * L for area-light triangles (a Lambertian emitter, front side only; a textured one:
    L its mean over the triangle, the photon's power its texture at the point), E pi R^2 for a
    directional light of irradiance E through the bounding sphere's cross-section and, for a
    constant environment L, the flux through that cross-section from all directions,
    4 pi * pi R^2 * L (ENV_CODE)."""
    codes, power = [], []
    env = getattr(scene, "env_radiance", None)
    _, r = env_sphere(scene)
    if env is not None and float(np.max(env)) > 0:
        codes.append(int(ENV_CODE))
        power.append(4 * np.pi * np.pi * r * r * np.asarray(env, np.float64))
    elif getattr(scene, "env_map", None) is not None:  # the map's radiance over the sphere, through pi R^2
        codes.append(int(ENV_CODE))
        power.append(np.pi * r * r * envmap_power(scene))
    cones = getattr(scene, "spot_cone", None)
    for k, inten in enumerate(scene.point_intensity):
        codes.append(-1 - k)
        solid = 4.0 * np.pi if cones is None else 2 * np.pi * (1 - np.cos(np.float64(cones[k, 0])))
        if is_projector(scene, k):  # its film's mean irradiance (engine/scene/emission_texture.py)
            power.append(projector_power(scene, k))
            continue
        power.append(solid * inten.astype(np.float64))
    dl = getattr(scene, "dir_lights", None)
    for k in range(0 if dl is None else len(dl)):
        codes.append(int(DIR_CODE) - k)
        power.append(np.pi * r * r * dl[k, 3:].astype(np.float64))
    emit = np.flatnonzero(scene.tri_emission.max(1) > 0)
    if len(emit):
        e0, e1, e2 = (a[emit].astype(np.float64) for a in (scene.v0, scene.v1, scene.v2))
        area = 0.5 * np.linalg.norm(np.cross(e1 - e0, e2 - e0), axis=1)
        codes.extend(emit.tolist())
        power.extend(list(np.pi * area[:, None] * scene.tri_emission[emit].astype(np.float64)))
    return np.array(codes, np.int32), np.array(power, np.float64).reshape(-1, 3)


def total_power(scene) -> float:
    """Scalar (RGB mean) power of all emitters, W."""
    _, p = light_powers(scene)
    return float(p.mean(1).sum()) if len(p) else 0.0


def upload_lights(scene, device) -> PhotonLights:
    codes, power = light_powers(scene)
    scalar = power.mean(1)
    keep = scalar > 0
    codes, power, scalar = codes[keep], power[keep], scalar[keep]
    if not len(codes):
        raise PhotonbenchError(f"photon mapping: scene '{scene.name}' has no lights (no point light and no "
                               f"emitting triangle with non-zero power)")
    total = scalar.sum()
    cdf = np.cumsum(scalar) / total
    cdf[-1] = 1.0
    lights = PhotonLights()
    lights.cdf = wp.array(cdf.astype(np.float32), dtype=wp.float32, device=device)
    lights.prim = wp.array(codes, dtype=wp.int32, device=device)
    # (a textured light's: per unit of its texture, which the kernel multiplies in: emission_texture.unit_powers)
    lights.power_over_pdf = wp.array((unit_powers(scene, codes, power) / (scalar / total)[:, None]).astype(np.float32),
                                     dtype=wp.vec3, device=device)
    pp = scene.point_pos if len(scene.point_pos) else np.zeros((1, 3), np.float32)
    lights.point_pos = wp.array(np.ascontiguousarray(pp, np.float32), dtype=wp.vec3, device=device)
    lights.count = len(codes)
    c, r = env_sphere(scene)
    lights.env_centre = wp.vec3(*c.tolist())
    lights.env_radius = float(r)
    lights.has_spot, lights.spot_frame, lights.spot_cone = upload_spots(scene, device)
    dl = getattr(scene, "dir_lights", None)
    dd = dl[:, :3] if dl is not None and len(dl) else np.zeros((1, 3), np.float32)
    lights.dir_dir = wp.array(np.ascontiguousarray(dd, np.float32), dtype=wp.vec3, device=device)
    lights.envmap = upload_envmap(scene, device)
    p_env = np.diff(np.concatenate([[0.0], cdf]))[codes == int(ENV_CODE)]
    lights.env_prob = float(p_env[0]) if len(p_env) else 1.0
    return lights

# -- emission -------------------------------------------------------------------------------
@wp.func
def frac01(x: float) -> float:
    f = x - wp.floor(x)
    return wp.min(f, 0.99999994)  # frac of a tiny negative number rounds to 1.0


@wp.func
def square_sample(coherent: int, u0: float, v0: float, cone: float, xi1: float, xi2: float) -> wp.vec2:
    """The (u, v) sample of a direction: the group's base point (u0, v0) shifted by the
    photon's own small offset (coherent), or the photon's own point (xi1, xi2); uniform
    either way. (Random numbers are drawn by the kernels: a wp.func gets a copy of the state.)"""
    if coherent == 0:
        return wp.vec2(xi1, xi2)
    return wp.vec2(frac01(u0 + cone * (xi1 - 0.5)), frac01(v0 + cone * (xi2 - 0.5) / (2.0 * wp.pi)))


@wp.func
def emission_sample(pid: int, seq_first: wp.uint32, seq_seed: int, coherent: int, cone: float, r: wp.vec2) -> wp.vec3:
    """(the emitter's uniform, the direction's (u, v)) of photon pid: point seq_first + unit of
    the render's R3 sequence, the unit being the photon's group (coherent: the group's base
    point shifted by the photon's own offset r) or the photon itself (independent; r unused)."""
    unit = pid
    if coherent != 0:
        unit = pid // GROUP
    u = r3_point(seq_first + wp.uint32(unit), seq_seed, 0)
    if coherent == 0:
        return u
    uv = square_sample(1, u[1], u[2], cone, r[0], r[1])
    return wp.vec3(u[0], uv[0], uv[1])


@wp.kernel
def emit_photons(lights: PhotonLights, accel: KdAccel, sf: Surfaces, id0: int, seed: int, seq_first: wp.uint32,
                 seq_seed: int, coherent: int, cone: float, inv_count: float,
                 pos: wp.array(dtype=wp.vec4), dir: wp.array(dtype=wp.vec3), power: wp.array(dtype=wp.vec3),
                 prim: wp.array(dtype=wp.int32), flags: wp.array(dtype=wp.int32), ids: wp.array(dtype=wp.int32)):
    i = wp.tid()
    pid = id0 + i
    rng = wp.rand_init(seed, pid)
    offset = wp.vec2(0.0)
    if coherent != 0:
        offset = wp.vec2(wp.randf(rng), wp.randf(rng))
    es = emission_sample(pid, seq_first, seq_seed, coherent, cone, offset)
    e = sample_cdf(lights.cdf, lights.count, es[0])
    code = lights.prim[e]
    uv = wp.vec2(es[1], es[2])
    o = wp.vec3(0.0)
    d = wp.vec3(0.0)
    spot_w = float(1.0)
    pw_e = lights.power_over_pdf[e]
    if code == ENV_CODE:
        # Environment: a uniform direction (a map: by its luminance, the photon carrying
        # L pi R^2 / pdf), a uniform point on the disk of the bounding sphere's radius that
        # faces it, behind the scene.
        if lights.envmap.has != 0:
            w_env, pdf_env = envmap_sample(lights.envmap, uv[0], uv[1])
            d = -w_env
            if pdf_env > 0.0:
                pw_e = envmap_eval(lights.envmap, w_env) * (
                    wp.pi * lights.env_radius * lights.env_radius / (pdf_env * lights.env_prob))
            else:
                pw_e = wp.vec3(0.0)
        else:
            d = -uniform_sphere(uv[0], uv[1])
        r = lights.env_radius * wp.sqrt(wp.randf(rng))
        phi = 2.0 * wp.pi * wp.randf(rng)
        o = lights.env_centre - d * lights.env_radius + onb_from(d, wp.vec3(r * wp.cos(phi), r * wp.sin(phi), 0.0))
    elif code <= DIR_CODE:
        # Directional light: its direction, from a uniform point on the disk of the bounding
        # sphere's radius that faces it, behind the scene (as the environment's photons).
        d = lights.dir_dir[DIR_CODE - code]
        r = lights.env_radius * wp.sqrt(uv[0])
        phi = 2.0 * wp.pi * uv[1]
        o = lights.env_centre - d * lights.env_radius + onb_from(d, wp.vec3(r * wp.cos(phi), r * wp.sin(phi), 0.0))
    elif code < 0:
        k = -1 - code
        o = lights.point_pos[k]
        if lights.has_spot == 0:
            d = uniform_sphere(uv[0], uv[1])
        else:
            # uniform in the spot's cone (the full sphere for a plain point light), its falloff
            # in the photon's power
            sc = lights.spot_cone[k]
            z = 1.0 - uv[0] * (1.0 - wp.cos(sc[0]))
            rr = wp.sqrt(wp.max(0.0, 1.0 - z * z))
            phi = 2.0 * wp.pi * uv[1]
            d = lights.spot_frame[k] * wp.vec3(rr * wp.cos(phi), rr * wp.sin(phi), z)
            spot_w = spot_falloff(sc, z)
            if sf.et.has_proj != 0:
                if sf.et.point_tex[k] >= 0:  # a projector: uniform over its film, its texture in the power
                    d, tw = projector_photon(sf.et, sf.tex, k, lights.spot_frame[k], uv)
                    pw_e = wp.cw_mul(pw_e, tw)
                    spot_w = 1.0
    else:
        p0 = accel.v0[code]
        p1 = accel.v1[code]
        p2 = accel.v2[code]
        q = sample_triangle(p0, p1, p2, wp.randf(rng), wp.randf(rng))
        ng = geometric_normal(p0, p1, p2)
        n = shading_normal(sf.nrm, code, p0, p1, p2, q, ng)  # Mitsuba's area light: about the shading normal
        d = wp.normalize(onb_from(n, cosine_hemisphere(uv[0], uv[1])))
        o = offset_origin(q, ng, d, sf.eps)
        if sf.et.has_tri != 0:  # a textured radiance: its value at q (emission_texture.emission_weight)
            pw_e = wp.cw_mul(pw_e, emission_weight(sf.et, sf.tex, sf.tri_emission, code, p0, p1, p2, q))
    pos[i] = with_segments(o, 0)
    dir[i] = d
    power[i] = pw_e * (inv_count * spot_w)
    prim[i] = -1
    flags[i] = make_flags(0, FLIGHT)
    ids[i] = pid
