"""Textured emitters: area lights whose `radiance` is a texture, and Mitsuba's `projector`.

Area lights. Mitsuba's `area` emitter evaluates its radiance texture at the surface point's
uv (src/emitters/area.cpp `eval`: radiance->eval(si), on the front side only). A bitmap or
checkerboard radiance is converted by engine/scene/textures.py's own converters (probed
against the emitter's `eval`) into the scene's texture table, beside the diffuse ones; each of
the light's triangles keeps its texture (Scene.tri_emit_tex, -1: a constant radiance, the
scene's tri_emission) and the mesh's uvs (tri_uv). tri_emission holds, for a textured
triangle, its mean radiance over the triangle, sampled on the host (triangle_means): the power
pi A L_mean by which the photons and the bidirectional estimators choose it. What is seen and
what a light sample carries is the texture at the point (emitted_radiance); a photon leaving
a textured triangle carries pi A L(uv) / p (its share pi A L_mean / p scaled by
L(uv) / L_mean: upload_lights stores pi A / p, unit_powers, the kernel multiplies by L(uv)),
which keeps the estimate unbiased whatever the mean's accuracy. Only meshes with texture
coordinates (rectangles included) take a textured radiance.

Projectors (src/emitters/projector.cpp): a point light at the origin of its to_world that
projects its `irradiance` texture through a perspective frustum; a direction with local
coordinates l (z along the axis) falls on the film at
    u = 1/2 - l_x / (2 l_z tan_x),  v = 1/2 - l_y / (2 l_z tan_y)
(tan_x = tan(x_fov / 2), tan_y = tan_x / aspect, the aspect the texture's resolution W / H,
1 for a constant or a checkerboard), and its radiant intensity there is
    I = pi scale T(u, v) / cos^3(theta)   (0 outside [0, 1]^2 or behind),
which is sample_direction's pi scale T / (z_local^2 cos theta) = I / dist^2. Its power is
pi scale A mean(T) over the film of area A = 4 tan_x tan_y at z = 1; a photon leaves uniformly
over the film (a direction of density 1 / (A cos^3)) with power pi scale A T(uv) / p. The light is
a point light of the scene (point_pos; point_intensity = pi scale) with the projector's rigid
frame in spot_frame (spot_cone (pi, pi): no falloff), its texture in point_tex (-1: a point or
spot light) and (tan_x, tan_y) in proj_tan. A constant irradiance is stored as a 1x1 texture.

The kernels see an `EmitterTextures` struct whose flags (has_tri, has_proj) are 0 for a scene
without these emitters: the functions then return the constant radiance (vec3(1) for the
projector's factor) after one test of the flag, and the values stay bit for bit.
"""
from __future__ import annotations

import re

import numpy as np
import warp as wp

from ..errors import SceneError
from .textures import (CHECKERBOARD, FILTERS, WRAP_MODES, Textures, _child, barycentrics, convert_diffuse_texture,
                       interpolated_uv, lookup, texture_eval, texture_rgb)

MEAN_GRID = 8     # a triangle's mean radiance: MEAN_GRID^2 stratified points, uniform over its area
MEAN_FLOOR = 1e-3  # ... at least this fraction of the texture's largest texel (per channel), so that
#                    no triangle whose few samples missed its bright texels is taken for black


# -- conversion from Mitsuba -----------------------------------------------------------------
def area_radiance_texture(mi, emitter, where: str):
    """An area emitter's radiance: None for a constant (the converter reads it), else the
    texture tuple of engine/scene/textures.py (a bitmap or a checkerboard of constant colours),
    checked against the emitter's own eval; SceneError naming any other texture."""
    return convert_diffuse_texture(mi, emitter, mi.traverse(emitter), "", where, slot="radiance",
                                   evaluate=texture_eval(mi, emitter), owner="emitter")


def triangle_means(tex, uv: np.ndarray) -> np.ndarray:
    """(n,3) float32: the mean of texture `tex` (the converter's tuple) over each triangle of
    uvs (n,3,2), from MEAN_GRID^2 stratified points uniform over the triangle's area (the warp
    of engine/direct.sample_triangle), at least MEAN_FLOOR of the texture's largest texel."""
    texels, wrap, filt, to_uv = tex[0], int(tex[1]), int(tex[2]), np.asarray(tex[3], np.float64)
    g = (np.arange(MEAN_GRID) + 0.5) / MEAN_GRID
    u1, u2 = (a.reshape(-1) for a in np.meshgrid(g, g, indexing="ij"))
    su = np.sqrt(u1)
    w = np.stack([1 - su, su * (1 - u2), su * u2], 1)  # (M,3) barycentrics
    uv = np.asarray(uv, np.float64).reshape(-1, 3, 2)
    out = np.empty((len(uv), 3))
    for s in range(0, len(uv), 4096):
        pts = np.einsum("mk,nkd->nmd", w, uv[s:s + 4096])
        out[s:s + 4096] = lookup(np.asarray(texels, np.float32), pts, wrap, filt, to_uv).mean(1)
    floor = MEAN_FLOOR * np.asarray(texels, np.float64).reshape(-1, 3).max(0)
    return np.maximum(out, floor).astype(np.float32)


def convert_projector(mi, em, where: str) -> dict:
    """A `projector` emitter -> {pos (3,), frame (3,3) (columns: local x, y, z = the axis),
    intensity (3,) (pi scale), tex (the texture tuple; a constant irradiance as a 1x1 texture),
    tan (tan_x, tan_y)}, its frustum and values checked against Mitsuba's sample_direction."""
    p = mi.traverse(em)
    what = f"emitter {where}"
    m = np.array(mi.ScalarTransform4f(p["to_world"]).matrix, np.float64)
    lin, pos = m[:3, :3], m[:3, 3]
    if not np.allclose(lin.T @ lin, np.eye(3), atol=1e-5):
        raise SceneError(f"{what}: only a rigid to_world (rotation and translation) is supported for projectors")
    tex = convert_diffuse_texture(mi, em, p, "", where, slot="irradiance",
                                  evaluate=texture_eval(mi, _child(mi, em, "irradiance")), owner="emitter")
    if tex is None:  # a constant irradiance: one texel, nearest, clamped
        v = np.array(p["irradiance.value"], np.float32).reshape(-1)
        tex = (np.broadcast_to(v if v.size == 3 else v[:1], (1, 1, 3)).astype(np.float32), WRAP_MODES["clamp"],
               FILTERS["nearest"], np.eye(3))
    scale = float(p["scale"])
    # The frustum: the film uv of the local points (1, 0, 1) and (0, 1, 1), as Mitsuba maps them.
    tans = []
    for k in (0, 1):
        it = mi.Interaction3f()
        it.p = mi.Point3f(*(float(x) for x in lin @ np.eye(3)[k] + lin[:, 2] + pos))
        ds, _ = em.sample_direction(it, mi.Point2f(0.5, 0.5))
        tans.append(1.0 / (2.0 * (0.5 - float(np.array(ds.uv)[k]))))
    tan = np.array(tans, np.float64)
    fov = re.search(r"x_fov = ([-+0-9.eE]+)", str(em))  # what it prints, 6 digits: a check only
    x_fov = float(fov.group(1)) if fov else float("nan")
    if not ((tan > 0).all() and abs(np.degrees(2 * np.arctan(tan[0])) - x_fov) <= 1e-3 * max(1.0, x_fov)):
        raise SceneError(f"{what}: could not read the projector's frustum (x_fov {x_fov}, tan {tan.tolist()})")
    out = dict(pos=pos.astype(np.float32), frame=lin.astype(np.float32),
               intensity=np.full(3, np.pi * scale, np.float32), tex=tex, tan=tan.astype(np.float32))
    _check_projector(mi, em, out, what)
    return out


def projector_intensity(proj: dict, d_local: np.ndarray) -> np.ndarray:
    """(N,3) radiant intensity of a converted projector towards local directions (N,3) (host
    twin of projector_weight: I = intensity T(uv) / cos^3, 0 outside the frustum)."""
    d = np.asarray(d_local, np.float64)
    d = d / np.linalg.norm(d, axis=-1, keepdims=True)
    tx, ty = (float(x) for x in proj["tan"])
    z = np.where(d[:, 2] > 0, d[:, 2], 1.0)
    uv = np.stack([0.5 - d[:, 0] / (2 * z * tx), 0.5 - d[:, 1] / (2 * z * ty)], 1)
    inside = (d[:, 2] > 0) & (uv >= 0).all(1) & (uv <= 1).all(1)
    tex = proj["tex"]
    val = lookup(np.asarray(tex[0], np.float32), uv, int(tex[1]), int(tex[2]), np.asarray(tex[3], np.float64))
    return np.where(inside[:, None], proj["intensity"] * val / z[:, None] ** 3, 0.0)


def _check_projector(mi, em, proj: dict, what: str):
    """Mitsuba's sample_direction (I / dist^2) at points in the frustum against ours."""
    rng = np.random.default_rng(7)
    tx, ty = (float(x) for x in proj["tan"])
    local = np.stack([rng.uniform(-0.9, 0.9, 24) * tx, rng.uniform(-0.9, 0.9, 24) * ty, np.ones(24)], 1)
    local *= rng.uniform(0.5, 3.0, (24, 1))
    lin, pos = proj["frame"].astype(np.float64), proj["pos"].astype(np.float64)
    ours = projector_intensity(proj, local) / (local ** 2).sum(1, keepdims=True)
    worst = 0.0
    for i, loc in enumerate(local):
        it = mi.Interaction3f()
        it.p = mi.Point3f(*(float(x) for x in lin @ loc + pos))
        _, spec = em.sample_direction(it, mi.Point2f(0.5, 0.5))
        want = np.array(spec, np.float64).reshape(-1)[:3]
        worst = max(worst, float(np.abs(ours[i] - want).max()) / max(1e-6, float(np.abs(want).max())))
    if worst > 1e-3:
        raise SceneError(f"{what}: could not reproduce Mitsuba's projector (off by {worst:.3g})")


# -- host side: the lights' powers -------------------------------------------------------------
def texture_mean(scene, k: int) -> np.ndarray:
    """(3,) float64: the mean texel of texture k of a converted scene (a projector's film mean,
    for the choice of lights by power only)."""
    off, w, h = (int(x) for x in scene.tex_info[k][:3])
    n = 2 if int(scene.tex_info[k][4]) == CHECKERBOARD else w * h  # a checkerboard: its two colours
    return scene.tex_data[off:off + n].astype(np.float64).mean(0)


def projector_power(scene, k: int) -> np.ndarray:
    """(3,) float64 power of projector k: intensity (pi scale) x film area x mean irradiance."""
    tx, ty = (float(x) for x in scene.proj_tan[k])
    return scene.point_intensity[k].astype(np.float64) * 4.0 * tx * ty * texture_mean(scene, int(scene.point_tex[k]))


def is_projector(scene, k: int) -> bool:
    pt = getattr(scene, "point_tex", None)
    return pt is not None and int(pt[k]) >= 0


def unit_powers(scene, codes: np.ndarray, power: np.ndarray) -> np.ndarray:
    """The emitters' powers (engine/photon/emission.light_powers' codes and rows) with each
    textured one's replaced by its power per unit of texture value: pi A for a textured
    triangle, pi scale A for a projector (the photon kernel multiplies by the value at the
    photon's point or film uv). The others' rows as they are (the same array if none)."""
    codes = np.asarray(codes, np.int64)
    tt, pt = getattr(scene, "tri_emit_tex", None), getattr(scene, "point_tex", None)
    tri = (codes >= 0) & (tt[np.maximum(codes, 0)] >= 0) if tt is not None else np.zeros(len(codes), bool)
    k = -1 - codes  # point light k (other negative codes: the environment, directional lights)
    proj = ((codes < 0) & (k < len(pt)) & (pt[np.clip(k, 0, len(pt) - 1)] >= 0) if pt is not None
            else np.zeros(len(codes), bool))
    if not tri.any() and not proj.any():
        return power
    out = np.array(power, np.float64)
    e0, e1, e2 = (a[codes[tri]].astype(np.float64) for a in (scene.v0, scene.v1, scene.v2))
    out[tri] = (np.pi * 0.5 * np.linalg.norm(np.cross(e1 - e0, e2 - e0), axis=1))[:, None]
    for i in np.flatnonzero(proj):
        j = -1 - int(codes[i])
        tx, ty = (float(x) for x in scene.proj_tan[j])
        out[i] = scene.point_intensity[j].astype(np.float64) * 4.0 * tx * ty
    return out


# -- device side ---------------------------------------------------------------------------------
@wp.struct
class EmitterTextures:
    has_tri: int                          # some area light's radiance is a texture
    tri_tex: wp.array(dtype=wp.int32)     # per triangle: its radiance's texture, -1: tri_emission
    has_proj: int                         # some point light is a projector
    point_tex: wp.array(dtype=wp.int32)   # per point light: its irradiance texture, -1: point or spot
    proj_tan: wp.array(dtype=wp.vec2)     # per point light: tan of the frustum's half angles (x, y)


def upload_emitter_textures(scene, device) -> EmitterTextures:
    et = EmitterTextures()
    tt = getattr(scene, "tri_emit_tex", None)
    et.has_tri = int(tt is not None and bool((tt >= 0).any()))
    et.tri_tex = wp.array(np.ascontiguousarray(tt, np.int32) if et.has_tri else np.full(1, -1, np.int32),
                          dtype=wp.int32, device=device)
    pt = getattr(scene, "point_tex", None)
    et.has_proj = int(pt is not None and bool((pt >= 0).any()))
    et.point_tex = wp.array(np.ascontiguousarray(pt, np.int32) if et.has_proj else np.full(1, -1, np.int32),
                            dtype=wp.int32, device=device)
    et.proj_tan = wp.array(np.ascontiguousarray(scene.proj_tan, np.float32) if et.has_proj
                           else np.zeros((1, 2), np.float32), dtype=wp.vec2, device=device)
    return et


@wp.func
def emitted_radiance(et: EmitterTextures, tx: Textures, tri_emission: wp.array(dtype=wp.vec3), prim: int,
                     a: wp.vec3, b: wp.vec3, c: wp.vec3, p: wp.vec3) -> wp.vec3:
    """The radiance that emitting triangle prim (vertices a, b, c) emits at its point p (front
    side; the caller tests the side): its texture at the interpolated uv, else the constant
    tri_emission[prim] (0 for a triangle that does not emit)."""
    if et.has_tri != 0:
        k = et.tri_tex[prim]
        if k >= 0:
            return texture_rgb(tx, k, interpolated_uv(tx.tri_uv, prim, barycentrics(a, b, c, p)))
    return tri_emission[prim]


@wp.func
def emission_weight(et: EmitterTextures, tx: Textures, tri_emission: wp.array(dtype=wp.vec3), prim: int,
                    a: wp.vec3, b: wp.vec3, c: wp.vec3, p: wp.vec3) -> wp.vec3:
    """What a photon emitted at point p of triangle prim multiplies its light's power_over_pdf
    by: the radiance there for a textured triangle (power_over_pdf being pi A / p, unit_powers),
    1 for any other."""
    if et.has_tri != 0:
        if et.tri_tex[prim] >= 0:
            return emitted_radiance(et, tx, tri_emission, prim, a, b, c, p)
    return wp.vec3(1.0)


@wp.func
def projector_weight(et: EmitterTextures, tx: Textures, k: int, frame: wp.mat33, d: wp.vec3) -> wp.vec3:
    """Point light k's radiant intensity towards the unit direction d (from the light), relative
    to point_intensity: T(uv) / cos^3 inside a projector's frustum, 0 outside it or behind;
    1 for a point or spot light."""
    if et.has_proj != 0:
        t = et.point_tex[k]
        if t >= 0:
            lz = wp.dot(wp.vec3(frame[0, 2], frame[1, 2], frame[2, 2]), d)
            if lz <= 0.0:
                return wp.vec3(0.0)
            tan = et.proj_tan[k]
            u = 0.5 - wp.dot(wp.vec3(frame[0, 0], frame[1, 0], frame[2, 0]), d) / (2.0 * lz * tan[0])
            v = 0.5 - wp.dot(wp.vec3(frame[0, 1], frame[1, 1], frame[2, 1]), d) / (2.0 * lz * tan[1])
            if u < 0.0 or u > 1.0 or v < 0.0 or v > 1.0:
                return wp.vec3(0.0)
            return texture_rgb(tx, t, wp.vec2(u, v)) / (lz * lz * lz)
    return wp.vec3(1.0)


@wp.func
def projector_photon(et: EmitterTextures, tx: Textures, k: int, frame: wp.mat33, uv: wp.vec2):
    """Projector k's photon direction through film point uv (uniform over the film: density
    1 / (A cos^3) per solid angle) and what its power_over_pdf (pi scale A / p) is multiplied by,
    the irradiance texture there."""
    tan = et.proj_tan[k]
    d = wp.normalize(frame * wp.vec3(tan[0] * (1.0 - 2.0 * uv[0]), tan[1] * (1.0 - 2.0 * uv[1]), 1.0))
    return d, texture_rgb(tx, et.point_tex[k], uv)
