"""Direct-light renderer (point lights, sampled area lights and environment, BSDF samples).

Matches Mitsuba's `direct` integrator with a box pixel filter: `spp` uniform samples per
pixel, emission seen directly, and at every hit, for any BSDF of engine/materials (diffuse,
rough and smooth conductors and dielectrics, plastics; the diffuse albedo may be a bitmap
texture, engine/scene/textures.py), light samples and one BSDF sample combined by the power
heuristic as Mitsuba's `direct` does: one shadow ray per point light (a spot's falloff, a
projector's texture over cos^3: engine/scene/emission_texture.py), `light_samples`
area-light samples (triangles chosen by area, uniform on the triangle; a textured radiance
looked up at the point, as wherever emission is seen) and, under a constant
environment, `light_samples` cosine-weighted shadow rays to it; the BSDF sample adds the
emission (area light or environment) where it lands, with weight 1 for a Dirac lobe (a
mirror's or glass's reflection of a light is seen only this way). Frames are the shading
normal's (engine/scene/normals.py) with Mitsuba's tangents (engine/scene/frames.py: dp/du where
a BSDF may be anisotropic).
"""
from __future__ import annotations

import functools
import time

import numpy as np
import warp as wp

from .camera import THINLENS, CameraParams, camera_ray
from .materials import (ALL_KINDS, ANISOTROPIC, BLEND, ROUGHDIELECTRIC, TEXTURED, THINDIELECTRIC, BsdfTable, dispatch,
                        is_delta, lobe_is_delta, material_kinds, upload_bsdf_table)
from .sampling import cosine_hemisphere, onb_from, to_local, to_world
from .scene import DIELECTRIC, DIFFUSE
from .scene.emission_texture import EmitterTextures, emitted_radiance, projector_weight, upload_emitter_textures
from .scene.envmap import EnvMap, env_radiance, envmap_eval, envmap_pdf, envmap_sample, upload_envmap
from .scene.frames import frame_funcs
from .scene.normals import Normals, offset_origin, shading_normal, upload_normals
from .scene.textures import Textures, diffuse_albedo, hit_uv, texture_table, upload_textures
from .traversal.common import KdAccel, Side, geometric_normal, make_side


@wp.struct
class SceneShading:
    tri_material: wp.array(dtype=wp.int32)
    tri_emission: wp.array(dtype=wp.vec3)
    mat_kind: wp.array(dtype=wp.int32)
    mat_albedo: wp.array(dtype=wp.vec3)
    mat_twosided: wp.array(dtype=wp.int32)
    point_pos: wp.array(dtype=wp.vec3)
    point_intensity: wp.array(dtype=wp.vec3)
    num_points: int
    emit_tris: wp.array(dtype=wp.int32)
    emit_cdf: wp.array(dtype=wp.float32)  # normalised cumulative area of emit_tris
    num_emit: int
    emit_area: float
    eps: float                            # shadow-ray offset, relative to the scene size
    tex: Textures                         # bitmap diffuse reflectance (engine/textures.py)
    env: wp.vec3                          # constant environment radiance
    has_env: int
    envmap: EnvMap                        # an environment map (engine/scene/envmap.py), if any
    nrm: Normals                          # shading normals (engine/scene/normals.py)
    bsdf: BsdfTable                       # every material's BSDF (engine/materials)
    has_spot: int                         # some point light is a spot: its frame and cone
    spot_frame: wp.array(dtype=wp.mat33)  # world from the spot's frame (column 2: the beam's axis)
    spot_cone: wp.array(dtype=wp.vec2)    # (cutoff, beam width), radians
    num_dir: int                          # directional lights: travel direction, irradiance
    dir_dir: wp.array(dtype=wp.vec3)
    dir_irr: wp.array(dtype=wp.vec3)
    et: EmitterTextures                   # textured area lights, projectors (engine/scene/emission_texture.py)


def upload_shading(scene, device) -> SceneShading:
    s = SceneShading()
    m = scene.materials
    s.tri_material = wp.array(scene.tri_material, dtype=wp.int32, device=device)
    s.tri_emission = wp.array(scene.tri_emission, dtype=wp.vec3, device=device)
    s.mat_kind = wp.array(m.kind, dtype=wp.int32, device=device)
    s.mat_albedo = wp.array(m.albedo, dtype=wp.vec3, device=device)
    s.mat_twosided = wp.array(m.twosided.astype(np.int32), dtype=wp.int32, device=device)
    pp = scene.point_pos if len(scene.point_pos) else np.zeros((1, 3), np.float32)
    pi = scene.point_intensity if len(scene.point_intensity) else np.zeros((1, 3), np.float32)
    s.point_pos = wp.array(pp, dtype=wp.vec3, device=device)
    s.point_intensity = wp.array(pi, dtype=wp.vec3, device=device)
    s.num_points = len(scene.point_pos)
    emit = np.flatnonzero(scene.tri_emission.max(1) > 0).astype(np.int32)
    area = 0.5 * np.linalg.norm(np.cross(scene.v1[emit] - scene.v0[emit], scene.v2[emit] - scene.v0[emit]), axis=1)
    cdf = np.cumsum(area, dtype=np.float64)
    s.emit_area = float(cdf[-1]) if len(cdf) else 0.0
    cdf = (cdf / cdf[-1]).astype(np.float32) if len(cdf) else np.ones(1, np.float32)
    s.emit_tris = wp.array(emit if len(emit) else np.zeros(1, np.int32), dtype=wp.int32, device=device)
    s.emit_cdf = wp.array(cdf, dtype=wp.float32, device=device)
    s.num_emit = len(emit)
    s.eps = float(1e-5 * max(1.0, float(np.abs(scene.bounds).max())))
    s.tex = upload_textures(scene, device)
    s.has_env = int(scene.env_radiance is not None and float(np.max(scene.env_radiance)) > 0)
    s.env = wp.vec3(*(scene.env_radiance if s.has_env else np.zeros(3)).tolist())
    s.envmap = upload_envmap(scene, device)
    s.has_env = int(s.has_env or s.envmap.has)
    s.nrm = upload_normals(scene, device)
    s.bsdf = upload_bsdf_table(scene.materials.bsdf_params(), device, texture_table(scene))
    s.has_spot, s.spot_frame, s.spot_cone = upload_spots(scene, device)
    dl = getattr(scene, "dir_lights", None)
    s.num_dir = 0 if dl is None else len(dl)
    dl = dl if s.num_dir else np.zeros((1, 6), np.float32)
    s.dir_dir = wp.array(np.ascontiguousarray(dl[:, :3]), dtype=wp.vec3, device=device)
    s.dir_irr = wp.array(np.ascontiguousarray(dl[:, 3:]), dtype=wp.vec3, device=device)
    s.et = upload_emitter_textures(scene, device)
    return s


def upload_spots(scene, device):
    """(has_spot, frames, cones) of the point lights (engine/scene/record.py)."""
    fr = getattr(scene, "spot_frame", None)
    if fr is None:
        return 0, wp.zeros(1, dtype=wp.mat33, device=device), wp.zeros(1, dtype=wp.vec2, device=device)
    return (1, wp.array(np.ascontiguousarray(fr, np.float32), dtype=wp.mat33, device=device),
            wp.array(np.ascontiguousarray(scene.spot_cone, np.float32), dtype=wp.vec2, device=device))


@wp.func
def spot_falloff(cone: wp.vec2, cos_theta: float) -> float:
    """Mitsuba's spot falloff at angle acos(cos_theta) off the beam's axis: 1 inside the beam
    width, 0 beyond the cutoff, linear in the angle between."""
    if cos_theta <= wp.cos(cone[0]):
        return 0.0
    if cos_theta >= wp.cos(cone[1]):
        return 1.0
    return (cone[0] - wp.acos(cos_theta)) / (cone[0] - cone[1])


@wp.func
def sample_cdf(cdf: wp.array(dtype=wp.float32), n: int, u: float) -> int:
    lo = int(0)
    hi = n - 1
    while lo < hi:
        mid = (lo + hi) // 2
        if cdf[mid] < u:
            lo = mid + 1
        else:
            hi = mid
    return lo


@wp.func
def sample_triangle(p0: wp.vec3, p1: wp.vec3, p2: wp.vec3, u1: float, u2: float) -> wp.vec3:
    su = wp.sqrt(u1)
    return p0 * (1.0 - su) + p1 * (su * (1.0 - u2)) + p2 * (su * u2)


def light_slots(sh: SceneShading, light_samples: int) -> int:
    """Shadow rays per shading point: one per point (or spot) light and per directional light,
    light_samples for the area lights (if any) and light_samples for the constant environment
    (if any)."""
    return (sh.num_points + sh.num_dir + (light_samples if sh.num_emit else 0)
            + (light_samples if sh.has_env else 0))


@wp.func
def receiver_cos(n: wp.vec3, wi: wp.vec3, both_sides: int) -> float:
    """The shading point's cosine towards a light; both_sides: its magnitude (a BSDF that transmits)."""
    c = wp.dot(n, wi)
    if both_sides != 0:
        return wp.abs(c)
    return c


@wp.func
def light_sample_at(accel: KdAccel, sh: SceneShading, slot: int, light_samples: int, po: wp.vec3, n: wp.vec3,
                    u: wp.vec3, both_sides: int):
    """Shadow-ray sample `slot` of the shading point po (already offset) with normal n, from the
    uniforms u in [0, 1)^3: (direction, t_max of its shadow ray (0: no contribution), radiance
    term le, scalar weight w, and the strategy's solid-angle pdf of the direction (0 for a point
    light) for multiple importance sampling). A diffuse point receives f * le * w if the shadow
    ray is unoccluded (w holds the cosine at the point: another BSDF takes f cos * le * w / |cos|).
    Slots: point light k (u unused; a spot's falloff in le), directional light k, then
    area-light samples (a triangle by area from u[0], a point uniformly on it from u[1], u[2]),
    then environment samples (cosine-weighted about n
    from u[0], u[1]: f cos / pdf = albedo). both_sides: lights behind n count too (a BSDF that
    transmits)."""
    wi = wp.vec3(0.0, 0.0, 1.0)
    t_max = float(0.0)
    le = wp.vec3(0.0)
    w = float(0.0)
    pdf = float(0.0)
    n_area = int(0)
    if sh.num_emit > 0:
        n_area = light_samples
    if slot < sh.num_points:
        to_l = sh.point_pos[slot] - po
        dist2 = wp.dot(to_l, to_l)
        dist = wp.sqrt(dist2)
        wi = to_l / dist
        cos_s = receiver_cos(n, wi, both_sides)
        if cos_s > 0.0:
            t_max = dist * (1.0 - 1.0e-5)
            le = sh.point_intensity[slot]
            if sh.has_spot != 0:
                axis = wp.vec3(sh.spot_frame[slot][0, 2], sh.spot_frame[slot][1, 2], sh.spot_frame[slot][2, 2])
                le = le * spot_falloff(sh.spot_cone[slot], -wp.dot(axis, wi))
                if sh.et.has_proj != 0:  # a projector's texture and cos^3 (engine/scene/emission_texture.py)
                    le = wp.cw_mul(le, projector_weight(sh.et, sh.tex, slot, sh.spot_frame[slot], -wi))
            w = cos_s / dist2
    elif slot < sh.num_points + sh.num_dir:
        k = slot - sh.num_points
        wi = -sh.dir_dir[k]
        cos_s = receiver_cos(n, wi, both_sides)
        if cos_s > 0.0:
            t_max = 3.0e38
            le = sh.dir_irr[k]
            w = cos_s
    elif slot < sh.num_points + sh.num_dir + n_area:
        e = sh.emit_tris[sample_cdf(sh.emit_cdf, sh.num_emit, u[0])]
        q0 = accel.v0[e]
        q1 = accel.v1[e]
        q2 = accel.v2[e]
        q = sample_triangle(q0, q1, q2, u[1], u[2])
        nl = shading_normal(sh.nrm, e, q0, q1, q2, q, geometric_normal(q0, q1, q2))  # as Mitsuba samples it
        to_l = q - po
        dist2 = wp.dot(to_l, to_l)
        dist = wp.sqrt(dist2)
        wi = to_l / dist
        cos_s = receiver_cos(n, wi, both_sides)
        cos_l = -wp.dot(nl, wi)
        if cos_s > 0.0 and cos_l > 0.0:
            t_max = dist * (1.0 - 1.0e-4)
            le = emitted_radiance(sh.et, sh.tex, sh.tri_emission, e, q0, q1, q2, q)
            w = cos_s * cos_l / dist2 * sh.emit_area / float(light_samples)
            pdf = dist2 / (cos_l * sh.emit_area)
    elif sh.envmap.has != 0:
        # the environment map, importance-sampled by luminance (engine/scene/envmap.py)
        wi, pdf = envmap_sample(sh.envmap, u[0], u[1])
        cos_s = receiver_cos(n, wi, both_sides)
        if cos_s > 0.0 and pdf > 0.0:
            t_max = 3.0e38
            le = envmap_eval(sh.envmap, wi)
            w = cos_s / (pdf * float(light_samples))
    else:
        wi = wp.normalize(onb_from(n, cosine_hemisphere(u[0], u[1])))
        t_max = 3.0e38
        le = sh.env
        w = wp.pi / float(light_samples)
        pdf = wp.max(wp.dot(n, wi), 0.0) / wp.pi
    return wi, t_max, le, w, pdf


@wp.func
def light_sample(accel: KdAccel, sh: SceneShading, slot: int, light_samples: int, po: wp.vec3, n: wp.vec3,
                 rng: wp.uint32, both_sides: int):
    """light_sample_at with its uniforms from rng: (direction, t_max, le, w, pdf, the random state)."""
    u = wp.vec3(0.0)
    if slot >= sh.num_points:
        u = wp.vec3(wp.randf(rng), wp.randf(rng), wp.randf(rng))
    wi, t_max, le, w, pdf = light_sample_at(accel, sh, slot, light_samples, po, n, u, both_sides)
    return wi, t_max, le, w, pdf, rng


@wp.func
def power_heuristic(n_a: float, pdf_a: float, n_b: float, pdf_b: float) -> float:
    """Veach's power heuristic (beta 2) for strategy a with n_a samples against b with n_b."""
    a = n_a * pdf_a
    b = n_b * pdf_b
    if a <= 0.0:
        return 0.0
    return a * a / (a * a + b * b)


@wp.func
def seen_emission(accel: KdAccel, sh: SceneShading, prim: int, q: wp.vec3, d: wp.vec3) -> wp.vec3:
    """What a ray along d finds where it reaches point q of triangle prim (prim < 0: it escapes):
    an area light's radiance on its front side (of the shading normal, as Mitsuba's area light),
    the environment, or nothing."""
    if prim < 0:
        return env_radiance(sh.envmap, sh.env, d)
    a = accel.v0[prim]
    b = accel.v1[prim]
    c = accel.v2[prim]
    if wp.dot(shading_normal(sh.nrm, prim, a, b, c, q, geometric_normal(a, b, c)), d) < 0.0:
        return emitted_radiance(sh.et, sh.tex, sh.tri_emission, prim, a, b, c, q)
    return wp.vec3(0.0)


@wp.func
def emitter_pdf(accel: KdAccel, sh: SceneShading, light_samples: int, p: wp.vec3, d: wp.vec3, t: float, prim: int,
                nf: wp.vec3) -> float:
    """Solid-angle pdf (times its sample count) with which the light samples of the point p
    (normal nf) would have chosen direction d, which reaches triangle prim at t (< 0: nothing,
    the environment): the BSDF sample's partner in the power heuristic."""
    if prim < 0:
        if sh.has_env == 0:
            return 0.0
        if sh.envmap.has != 0:
            return float(light_samples) * envmap_pdf(sh.envmap, d)
        return float(light_samples) * wp.max(wp.dot(nf, d), 0.0) / wp.pi
    q = p + d * t
    q0 = accel.v0[prim]
    q1 = accel.v1[prim]
    q2 = accel.v2[prim]
    nl = shading_normal(sh.nrm, prim, q0, q1, q2, q, geometric_normal(q0, q1, q2))
    cos_l = -wp.dot(nl, d)
    if cos_l <= 0.0 or sh.emit_area <= 0.0:
        return 0.0
    return float(light_samples) * t * t / (cos_l * sh.emit_area)


@functools.cache
def _direct_kernel(closest, any_hit, kinds: tuple = ALL_KINDS):
    # the BSDF dispatch of the scene's kinds (engine/materials.material_kinds: the full one would
    # cost every scene the registers and local memory of every kind); with textured parameters
    # read at the hit's uv where a scene has them
    D = dispatch(kinds)
    textured = TEXTURED in kinds
    F = frame_funcs(ANISOTROPIC in kinds)  # Mitsuba's dp/du tangents where a BSDF may be anisotropic
    bsdf_eval, bsdf_pdf, bsdf_sample = D.eval, D.pdf, D.sample

    @wp.kernel(module="unique")
    def render_direct(accel: KdAccel, sh: SceneShading, cam: CameraParams, spp: int, light_samples: int,
                      slots: int, seed: int, side: Side, out: wp.array(dtype=wp.vec3),
                      ray_count: wp.array(dtype=wp.int64)):
        i = wp.tid()
        x = i % cam.width
        y = i // cam.width
        rng = wp.rand_init(seed, i)
        acc = wp.vec3(0.0)
        rays = int(0)
        n_area = float(0.0)
        if sh.num_emit > 0:
            n_area = float(light_samples)
        for s in range(spp):
            sx = (float(x) + wp.randf(rng)) / float(cam.width)
            sy = (float(y) + wp.randf(rng)) / float(cam.height)
            lens = wp.vec2(0.5, 0.5)
            if cam.kind == THINLENS:  # the aperture sample, after the pixel position
                lens = wp.vec2(wp.randf(rng), wp.randf(rng))
            o, d = camera_ray(cam, sx, sy, lens)
            t, prim = closest(accel, side, i, o, d, 0.0, 3.0e38)
            rays += 1
            if prim < 0:
                acc += env_radiance(sh.envmap, sh.env, d)  # the environment seen directly
                continue
            p = o + d * t
            ng = geometric_normal(accel.v0[prim], accel.v1[prim], accel.v2[prim])
            n = shading_normal(sh.nrm, prim, accel.v0[prim], accel.v1[prim], accel.v2[prim], p, ng)
            front = wp.dot(n, d) < 0.0  # the shading side, as Mitsuba's BSDFs and area lights see it
            if front:
                acc += emitted_radiance(sh.et, sh.tex, sh.tri_emission, prim, accel.v0[prim], accel.v1[prim],
                                        accel.v2[prim], p)  # area lights emit on their front side
            mat = sh.tri_material[prim]
            kind = sh.mat_kind[mat]
            # The BSDF's frame: the shading normal, its z flipped for a two-sided BSDF seen from
            # the back (Mitsuba's twosided); a one-sided one is black there (its own test).
            zs = float(1.0)
            if not front and sh.mat_twosided[mat] != 0:
                zs = -1.0
            nf = n * zs
            fs, ft = F.basis(n, F.tangent(sh.nrm, prim, n))
            wi_l = to_local(-d, fs, ft, n, zs)
            # (blendbsdf, principled: kinds >= BLEND, may transmit; their BSDFs give 0 where they do not)
            if (wi_l[2] <= 0.0 and kind != DIELECTRIC and kind != ROUGHDIELECTRIC and kind != THINDIELECTRIC
                    and kind < BLEND):
                continue
            alb = wp.vec3(0.0)
            if kind == DIFFUSE:
                alb = diffuse_albedo(sh.tex, sh.mat_albedo[mat], mat, prim, accel.v0[prim], accel.v1[prim],
                                     accel.v2[prim], p)
            tuv = wp.vec2(0.0)  # the hit's texture coordinates, where BSDF parameters are textured
            if wp.static(textured):
                tuv = hit_uv(sh.tex, prim, accel.v0[prim], accel.v1[prim], accel.v2[prim], p)
            both = int(0)
            if kind == ROUGHDIELECTRIC or kind >= BLEND:
                both = 1
            po = offset_origin(p, ng, -d, sh.eps)  # the eye's side
            # Light samples (point lights, area lights, environment), MIS-weighted against the
            # BSDF sample below (Mitsuba's direct: emitter and BSDF sampling, power heuristic).
            if not is_delta(sh.bsdf, mat):
                for slot in range(slots):
                    wi, t_max, le, w, pdf_e, rng = light_sample(accel, sh, slot, light_samples, po, nf, rng, both)
                    if t_max > 0.0:
                        wo_l = to_local(wi, fs, ft, n, zs)
                        fcos = wp.vec3(0.0)
                        pdf_b = float(0.0)
                        if kind == DIFFUSE:
                            if wo_l[2] > 0.0:
                                fcos = alb * (wo_l[2] / wp.pi)
                                pdf_b = wo_l[2] / wp.pi
                        else:
                            fcos = bsdf_eval(sh.bsdf, mat, tuv, wi_l, wo_l)
                            pdf_b = bsdf_pdf(sh.bsdf, mat, tuv, wi_l, wo_l)
                        if wp.max(fcos[0], wp.max(fcos[1], fcos[2])) > 0.0:
                            ts, ps = any_hit(accel, side, i, offset_origin(p, ng, wi, sh.eps), wi, 0.0, t_max)
                            rays += 1
                            if ps < 0:
                                mis = float(1.0)
                                n_strat = n_area
                                if slot >= sh.num_points + sh.num_dir + int(n_area):
                                    n_strat = float(light_samples)  # the environment's samples
                                if pdf_e > 0.0:
                                    mis = power_heuristic(n_strat, pdf_e, 1.0, pdf_b)
                                acc += wp.cw_mul(fcos, le) * (w / wp.abs(wp.dot(nf, wi)) * mis)
            # One BSDF sample: emission where it lands (delta lobes: the only way to see a light).
            u1 = wp.randf(rng)
            u2 = wp.vec2(wp.randf(rng), wp.randf(rng))
            bs = bsdf_sample(sh.bsdf, mat, tuv, wi_l, u1, u2, 0)
            wt = bs.weight
            if kind == DIFFUSE:
                wt = alb
            if bs.pdf > 0.0 and wp.max(wt[0], wp.max(wt[1], wt[2])) > 0.0:
                wo = to_world(bs.wo, fs, ft, n, zs)
                tb, pb = closest(accel, side, i, offset_origin(p, ng, wo, sh.eps), wo, 0.0, 3.0e38)
                rays += 1
                le = seen_emission(accel, sh, pb, p + wo * tb, wo)
                if wp.max(le[0], wp.max(le[1], le[2])) > 0.0:
                    mis = float(1.0)
                    if not lobe_is_delta(bs.lobe):
                        pe = emitter_pdf(accel, sh, light_samples, p, wo, tb, pb, nf)
                        mis = power_heuristic(1.0, bs.pdf, 1.0, pe)
                    acc += wp.cw_mul(wt, le) * mis
        out[i] = acc / float(spp)
        wp.atomic_add(ray_count, 0, wp.int64(rays))
    return render_direct


def render_direct(tracer, spp: int = 16, light_samples: int = 1, seed: int = 0) -> tuple[np.ndarray, dict]:
    """Render the tracer's scene with direct light; returns (rgb (H,W,3) float32, stats)."""
    from .tracer import check_resolution
    scene = tracer.scene
    cam = scene.camera
    check_resolution(cam.width, cam.height)
    n = cam.width * cam.height
    dev = tracer.device
    with wp.ScopedDevice(dev):
        sh = upload_shading(scene, dev)
        out = wp.zeros(n, dtype=wp.vec3)
        side = make_side(1, False, 0, dev)
        ray_count = wp.zeros(1, dtype=wp.int64)
        k = _direct_kernel(tracer.walk("closest"), tracer.walk("any"),
                           material_kinds(scene.materials, scene.tri_material))
        inputs = [tracer.accel, sh, cam.warp_params(), int(spp), int(light_samples),
                  light_slots(sh, int(light_samples)), int(seed), side, out, ray_count]
        t0 = time.perf_counter()
        wp.load_module(k.module, device=dev)
        compile_s = time.perf_counter() - t0
        t0 = time.perf_counter()
        wp.launch(k, n, inputs=inputs)
        wp.synchronize_device(dev)
        render_s = time.perf_counter() - t0
    rays = int(ray_count.numpy()[0])  # primary + shadow rays actually cast
    img = out.numpy().reshape(cam.height, cam.width, 3)
    return img, dict(compile_s=compile_s, render_s=render_s, rays=rays,
                     mrays_per_s=rays / render_s / 1e6 if render_s > 0 else float("nan"))
