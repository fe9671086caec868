"""Shading normals: a mesh's vertex normals interpolated at the hit, as Mitsuba 3 shades, and the
normals that Mitsuba's `normalmap` and `bumpmap` BSDF wrappers put in their place.

Mitsuba interpolates a mesh's vertex normals (its own, or those it computes when the mesh
has none and `face_normals` is false) with the hit's barycentrics into the shading frame's
normal, and keeps the face's own normal as the geometric one (Mesh::compute_surface_interaction;
`flip_normals` negates both, which the converter folds into the winding and the normals).
The kernels follow Mitsuba's split of duties:
  shading normal    every BSDF frame and cosine (diffuse cosines, mirror reflection, glass
                    refraction, which side a one-sided BSDF or an area light faces);
  geometric normal  where a new ray starts (offset to the side it leaves on, as spawn_ray)
                    and, for photons, the light-leak test and Veach's adjoint correction
                    (Mitsuba's ptracer; engine/photon/tracing.py).
A scene whose meshes all shade with face normals and carry no maps uploads none (`has` 0):
the kernels then take the geometric normal, bit for bit as before.

Normal and bump maps (src/bsdfs/normalmap.cpp, bumpmap.cpp, Mitsuba 3.9.1). Both wrap a
nested BSDF, which Mitsuba evaluates in a perturbed frame; the converter makes the nested BSDF
the material and gives the shape's triangles the map, so `shading_normal` returns the
perturbed normal and every renderer shades with it unchanged. Per triangle the scene keeps
its uvs and Mitsuba's dp/du, dp/dv (from positions and uvs, constant over a triangle; an
arbitrary basis, coordinate_system of the face normal, where the uvs are degenerate). With
n0 the unperturbed shading normal (interpolated or the face's) and s0 = normalize(dp/du -
n0 (n0 . dp/du)), t0 = n0 x s0 Mitsuba's shading frame:
  normalmap  m = 2 rgb - 1 of its bitmap (its texels as Mitsuba reads them: `raw` for the
             usual linear maps), normalized, in that frame: n = s0 mx + t0 my + n0 mz;
  bumpmap    g = scale * the uv gradient of its bitmap (bilinear partials as the bitmap's
             eval_1_grad, luminance of an RGB one; zero for a nearest filter),
             dp/du' = dp/du + n0 (gu - n0 . dp/du), likewise dp/dv', and
             n = normalize(dp/du' x dp/dv'), turned to the geometric normal's side.
What the kernels do not reproduce (the frame is built from the shading normal alone, and the
kernels see no incident direction there):
  - Mitsuba's `flip_invalid_normals` (default on) mirrors the normal's tangential part where
    the incident direction lies below the perturbed tangent plane but above the original one
    (a view or photon grazing a tilted bump): `map_flip` does it, given that direction;
  - every nested BSDF value is zero where the outgoing direction lies on different sides of
    the original and the perturbed tangent plane, and, with `use_shadowing_function`
    (default on), is scaled by Estevez et al.'s terminator term 2 / (1 + sqrt(1 + a2
    tan^2 theta_o)), a2 = min(tan^2 theta_n / 8, 1), both angles measured from n0:
    `map_weight` gives that factor. The converter finds both flags by probing the loaded
    plugin's sample() (Mitsuba keeps them to itself) and logs a warning where they are on.
  - the tangent frame of an anisotropic BSDF under a map: engine/scene/frames.py projects dp/du
    on the perturbed normal in world space, Mitsuba in a mix of frames; isotropic BSDFs see none.
"""
from __future__ import annotations

import logging
from typing import NamedTuple

import numpy as np
import warp as wp

from ..errors import SceneError
from ..sampling import coordinate_system
from .textures import barycentrics, interpolated_uv, texel_gradient, texel_lookup  # noqa: F401  (barycentrics: re-exported)

log = logging.getLogger("photonbench")

# Vertex normals within this angle of every face's own are flat shading: the shape needs none.
FLAT_NORMAL_DEG = 0.05  # (float32 normals of a flat face are off by ~1e-7)

NORMAL_MAP, BUMP_MAP = 0, 1
MAP_CLASSES = {"NormalMap": NORMAL_MAP, "BumpMap": BUMP_MAP}  # Mitsuba's class names
MAP_TEXTURE = {NORMAL_MAP: "normalmap", BUMP_MAP: "nested_texture"}  # the texture's traversal name
LUMINANCE = np.array([0.212671, 0.715160, 0.072169])  # Mitsuba's luminance (a bump map's RGB -> height)


@wp.struct
class Normals:
    has: int                       # 0: every triangle shades with its face normal; else bits 1: vertex
    #                                normals (n), 2: normal or bump maps (the arrays below)
    n: wp.array(dtype=wp.vec3)     # 3 per triangle: its corners' vertex normals (unit)
    tri_map: wp.array(dtype=wp.int32)  # per triangle: its map, -1 for none
    uv: wp.array(dtype=wp.vec2)    # 3 per triangle: its corners' texture coordinates
    dpdu: wp.array(dtype=wp.vec3)  # 2 per triangle: Mitsuba's dp/du, dp/dv (maps; anisotropic BSDFs' frames)
    texels: wp.array(dtype=wp.vec3)  # every map's texels (linear rgb; a bump map: its height 3 times)
    info: wp.array(dtype=wp.int32)   # 5 per map: offset, W, H, wrap, filter (engine/scene/textures.py's)
    to_uv: wp.array(dtype=wp.float32)  # 6 per map: rows 0 and 1 of its bitmap's to_uv
    mode: wp.array(dtype=wp.int32)   # 3 per map: kind (0 normalmap, 1 bumpmap), flip_invalid_normals,
    #                                  use_shadowing_function
    scale: wp.array(dtype=wp.float32)  # per map: a bump map's scale


def upload_normals(scene, device) -> Normals:
    s = Normals()
    tn = getattr(scene, "tri_normals", None)
    tm = getattr(scene, "tri_map", None)
    s.has = int(tn is not None) | (2 if tm is not None else 0)
    data = tn.reshape(-1, 3) if tn is not None else np.zeros((1, 3), np.float32)
    s.n = wp.array(np.ascontiguousarray(data, np.float32), dtype=wp.vec3, device=device)

    def arr(a, dtype, empty):
        return wp.array(np.ascontiguousarray(a if tm is not None else empty), dtype=dtype, device=device)
    s.tri_map = arr(tm, wp.int32, np.full(1, -1, np.int32))
    if tm is not None:
        info = np.asarray(scene.map_info, np.int32).reshape(-1, 8)
        uv = np.asarray(scene.tri_uv, np.float32).reshape(-1, 2)
        texels = np.asarray(scene.map_data, np.float32).reshape(-1, 3)
        to_uv, scale = np.asarray(scene.map_to_uv, np.float32).reshape(-1), np.asarray(scene.map_scale, np.float32)
    else:
        info = uv = texels = to_uv = scale = None
    s.uv = arr(uv, wp.vec2, np.zeros((1, 2), np.float32))
    dpdu = getattr(scene, "tri_dpdu", None)  # maps, and the tangent frames of anisotropic BSDFs (frames.py)
    s.dpdu = wp.array(np.ascontiguousarray(np.zeros((1, 3), np.float32) if dpdu is None else
                                           np.asarray(dpdu, np.float32).reshape(-1, 3)), dtype=wp.vec3, device=device)
    s.texels = arr(texels, wp.vec3, np.zeros((1, 3), np.float32))
    s.info = arr(None if info is None else info[:, :5].reshape(-1), wp.int32, np.zeros(5, np.int32))
    s.mode = arr(None if info is None else info[:, 5:].reshape(-1), wp.int32, np.zeros(3, np.int32))
    s.to_uv = arr(to_uv, wp.float32, np.zeros(6, np.float32))
    s.scale = arr(scale, wp.float32, np.zeros(1, np.float32))
    return s


def corner_normals(vertex_normals: np.ndarray, faces: np.ndarray, tri: np.ndarray) -> np.ndarray | None:
    """(F,3,3) corner normals of a mesh, or None where they all lie within FLAT_NORMAL_DEG of
    their face's normal (flat shading, nothing to interpolate)."""
    cn = np.asarray(vertex_normals, np.float64).reshape(-1, 3)[faces]
    fn = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    length = np.linalg.norm(fn, axis=1)
    ok = length > 0
    if not ok.any():
        return None
    cos = np.einsum("fj,fkj->fk", fn[ok] / length[ok, None], cn[ok])
    if cos.min() >= np.cos(np.radians(FLAT_NORMAL_DEG)):
        return None
    return cn.astype(np.float32)


def face_corner_normals(tri: np.ndarray) -> np.ndarray:
    """(F,3,3): each face's own unit normal at its three corners (zero for degenerate faces)."""
    fn = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    length = np.linalg.norm(fn, axis=1, keepdims=True)
    fn = np.divide(fn, length, out=np.zeros_like(fn), where=length > 0)
    return np.repeat(fn[:, None, :], 3, axis=1).astype(np.float32)


# -- normal and bump maps: conversion -------------------------------------------------------
class SurfaceMap(NamedTuple):
    """A normalmap or bumpmap as the converter holds it: its bitmap (texels (H,W,3) linear; a
    bump map's heights three times), wrap, filter, to_uv (3,3) as engine/scene/textures.py's
    bitmaps, and the wrapper's kind, scale (bump maps; 1 for normal maps) and flags."""
    texels: np.ndarray
    wrap: int
    filt: int
    to_uv: np.ndarray
    kind: int
    scale: float
    flip: bool       # flip_invalid_normals (not reproduced by the kernels; map_flip)
    shadowing: bool  # use_shadowing_function (not reproduced by the kernels; map_weight)


def _coordinate_system_np(n: np.ndarray) -> np.ndarray:
    """(...,3) unit normals -> (...,3) the first tangent of Mitsuba's coordinate_system."""
    sign = np.where(n[..., 2] < 0, -1.0, 1.0)
    a = -1.0 / (sign + n[..., 2])
    b = n[..., 0] * n[..., 1] * a
    return np.stack([1.0 + sign * n[..., 0] ** 2 * a, sign * b, -sign * n[..., 0]], -1)


def uv_partials(tri: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """tri (F,3,3) corners and uv (F,3,2) their texture coordinates, in Mitsuba's face order
    (before the converter reverses a flipped shape's winding) -> (F,2,3) float32 dp/du and
    dp/dv as Mesh::compute_surface_interaction computes them; where the uvs are degenerate
    (det 0), coordinate_system of the face normal."""
    tri, uv = np.asarray(tri, np.float64), np.asarray(uv, np.float32).astype(np.float64)
    dp0, dp1 = tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
    duv0, duv1 = uv[:, 1] - uv[:, 0], uv[:, 2] - uv[:, 0]
    det = duv0[:, 0] * duv1[:, 1] - duv0[:, 1] * duv1[:, 0]
    fn = np.cross(dp0, dp1)
    length = np.linalg.norm(fn, axis=1, keepdims=True)
    fn = np.divide(fn, length, out=np.tile([0.0, 0.0, 1.0], (len(fn), 1)), where=length > 0)
    s = _coordinate_system_np(fn)
    du, dv = s, np.cross(fn, s)
    ok = det != 0
    inv = np.divide(1.0, det, out=np.zeros_like(det), where=ok)[:, None]
    du = np.where(ok[:, None], (duv1[:, 1:2] * dp0 - duv0[:, 1:2] * dp1) * inv, du)
    dv = np.where(ok[:, None], (duv0[:, 0:1] * dp1 - duv1[:, 0:1] * dp0) * inv, dv)
    return np.stack([du, dv], 1).astype(np.float32)


def _texture_eval(mi, tex, uv, kind: int):
    si = mi.SurfaceInteraction3f()
    si.uv = mi.Point2f(float(uv[0]), float(uv[1]))
    if kind == NORMAL_MAP:
        return np.array(tex.eval_3(si), np.float64).reshape(-1)[:3]
    return np.array(tex.eval_1_grad(si), np.float64).reshape(-1)[:2]


def convert_surface_map(mi, wrapper, where: str) -> SurfaceMap:
    """A loaded normalmap or bumpmap BSDF -> SurfaceMap: its bitmap read as Mitsuba reads it,
    the bitmap's wrap and filter found (and a bump map's gradient checked) by Mitsuba's own
    texture evaluation, its flags by probing the plugin's sample(). SceneError naming the
    wrapper where its texture is not a bitmap or Mitsuba's lookup is not reproduced."""
    from .textures import _child, bitmap_probe_uvs, bitmap_texels, fit_bitmap, lookup_gradient
    kind = MAP_CLASSES[wrapper.class_name()]
    name = MAP_TEXTURE[kind]
    what = f"the {'normal' if kind == NORMAL_MAP else 'bump'} map of BSDF {where}"
    tex = _child(mi, wrapper, name)
    params = mi.traverse(wrapper)
    if tex is None or name + ".data" not in params or name + ".to_uv" not in params:
        tname = f"{tex.class_name()} (id '{tex.id()}')" if tex is not None and hasattr(tex, "class_name") else "?"
        raise SceneError(f"unsupported plugin: texture {tname} as {what}; only a bitmap is supported there")
    texels = bitmap_texels(np.array(params[name + ".data"]), "raw = 1" in str(tex))
    h, w = texels.shape[:2]
    to_uv = np.array(mi.ScalarTransform3f(params[name + ".to_uv"]).matrix, np.float64)
    uv = bitmap_probe_uvs(w, h, to_uv)
    si = mi.SurfaceInteraction3f()
    want = np.empty((len(uv), 3))
    try:
        for i, (u, v) in enumerate(uv):
            si.uv = mi.Point2f(float(u), float(v))
            want[i] = (np.array(tex.eval_3(si), np.float64).reshape(-1)[:3] if kind == NORMAL_MAP
                       else float(tex.eval_1(si)))
    except Exception as e:  # noqa: BLE001 - e.g. a one-channel normal map, which Mitsuba cannot evaluate
        raise SceneError(f"{what}: Mitsuba cannot evaluate its bitmap ({type(e).__name__}: "
                         f"{str(e).splitlines()[0] if str(e) else ''})") from None
    scale = 1.0
    if kind == BUMP_MAP:
        raw = np.array(params[name + ".data"])
        texels = np.repeat((texels.astype(np.float64) @ LUMINANCE)[..., None], 3, axis=-1).astype(np.float32) \
            if raw.ndim == 3 and raw.shape[2] >= 3 else texels
        scale = float(np.float32(params["scale"])) if "scale" in params else 1.0
    wrap, filt = fit_bitmap(texels, to_uv, uv, want, what)
    if kind == BUMP_MAP:  # the gradient too, at points off the texel centres
        q = np.random.default_rng(4).uniform(-1.3, 2.3, (32, 2))
        inv = np.linalg.inv(to_uv)
        guv = q @ inv[:2, :2].T + inv[:2, 2]
        gw = np.array([_texture_eval(mi, tex, x, BUMP_MAP) for x in guv])
        err = float(np.abs(lookup_gradient(texels[..., 0], guv, wrap, filt, to_uv) - gw).max())
        if err > 1e-3 * max(1.0, float(np.abs(gw).max())):
            raise SceneError(f"{what}: could not reproduce Mitsuba's bitmap gradient (off by {err:.3g})")
    flip, shadowing = _probe_flags(mi, wrapper, kind, tex, texels, wrap, filt, to_uv, scale, what)
    return SurfaceMap(texels, wrap, filt, to_uv, kind, scale, flip, shadowing)


def _terminator(n: np.ndarray, wo: np.ndarray) -> float:
    """Mitsuba's eval_shadow_terminator(n, wo), both in the unperturbed frame."""
    def tan2(v):
        c2 = v[2] ** 2
        return max(1.0 - c2, 0.0) / c2 if c2 > 0 else np.inf
    a2 = min(0.125 * tan2(n), 1.0)
    return 2.0 / (1.0 + np.sqrt(1.0 + a2 * tan2(wo)))


def _probe_flags(mi, wrapper, kind, tex, texels, wrap, filt, to_uv, scale, what) -> tuple[bool, bool]:
    """(flip_invalid_normals, use_shadowing_function) of a loaded wrapper, which Mitsuba keeps
    to itself: its sample() (direction and weight) at the map's most tilted texel, in a frame
    where local = world, against the nested BSDF's own sample() in the perturbed frame that
    each pair of flags predicts, for an incident direction along the perturbed normal and one
    below its plane. A map with no tilt shades the same either way: (False, False)."""
    from .textures import _child, lookup, lookup_gradient
    nested = _child(mi, wrapper, "nested_bsdf")
    h, w = texels.shape[:2]
    cells = (np.stack(np.meshgrid(np.arange(w), np.arange(h)), -1).reshape(-1, 2) + 0.5) / [w, h]
    inv = np.linalg.inv(to_uv)
    uvs = cells @ inv[:2, :2].T + inv[:2, 2]
    if kind == NORMAL_MAP:
        m = lookup(texels, uvs, wrap, filt, to_uv) * 2 - 1
    else:
        if filt != 0:
            return False, False  # nearest: no gradient, no bump
        g = lookup_gradient(texels[..., 0], uvs + 0.25 / np.array([w, h]) @ inv[:2, :2].T, wrap, filt, to_uv)
        uvs = uvs + 0.25 / np.array([w, h]) @ inv[:2, :2].T
        m = np.concatenate([-scale * g, np.ones((len(g), 1))], 1)
    length = np.linalg.norm(m, axis=1)
    tilt = np.where(length > 0, np.linalg.norm(m[:, :2], axis=1) / np.maximum(np.abs(m[:, 2]), 1e-12), 0)
    best = int(np.argmax(np.where(m[:, 2] > 0, tilt, -1)))
    if tilt[best] < 1e-2 or m[best, 2] <= 0:
        return False, False
    uv = uvs[best]
    si = mi.SurfaceInteraction3f()
    si.uv = mi.Point2f(float(uv[0]), float(uv[1]))
    si.sh_frame = mi.Frame3f(mi.Vector3f(1, 0, 0), mi.Vector3f(0, 1, 0), mi.Vector3f(0, 0, 1))
    si.n = mi.Normal3f(0, 0, 1)
    si.dp_du, si.dp_dv = mi.Vector3f(1, 0, 0), mi.Vector3f(0, 1, 0)
    ev = _texture_eval(mi, tex, uv, kind)  # Mitsuba's own value there (the map, or its gradient)
    mm = ev * 2 - 1 if kind == NORMAL_MAP else np.array([-scale * ev[0], -scale * ev[1], 1.0])
    n1 = mm / np.linalg.norm(mm)
    tdir = n1[:2] / np.linalg.norm(n1[:2])
    e = 0.5 * np.arctan2(np.linalg.norm(n1[:2]), n1[2])  # below the perturbed plane, above the original
    wis = [n1, np.array([-tdir[0] * np.cos(e), -tdir[1] * np.cos(e), np.sin(e)])]
    ctx = mi.BSDFContext()
    results = {}
    try:
        for flip in (True, False):
            for shadow in (True, False):
                ok = True
                for wi in wis:
                    nh = mm.copy()
                    if flip and wi[2] * np.dot(wi, mm) <= 0:
                        nh = np.array([-mm[0], -mm[1], mm[2]])
                    nh = nh / np.linalg.norm(nh)
                    s = np.array([1.0, 0, 0]) - nh * nh[0]
                    s /= np.linalg.norm(s)
                    t = np.cross(nh, s)
                    for s1, s2 in ((0.3, (0.2, 0.6)), (0.8, (0.7, 0.35))):
                        si.wi = mi.Vector3f(*(float(x) for x in wi))
                        bs, wgt = wrapper.sample(ctx, si, s1, mi.Point2f(*s2))
                        wgt = np.array(wgt, np.float64).reshape(-1)
                        sp = mi.SurfaceInteraction3f(si)
                        sp.sh_frame = mi.Frame3f(mi.Vector3f(*s), mi.Vector3f(*t), mi.Vector3f(*nh))
                        sp.wi = mi.Vector3f(*(float(x) for x in (np.dot(wi, s), np.dot(wi, t), np.dot(wi, nh))))
                        bn, wn = nested.sample(ctx, sp, s1, mi.Point2f(*s2))
                        wn = np.array(wn, np.float64).reshape(-1)
                        lwo = np.array(bn.wo, np.float64)
                        wo = s * lwo[0] + t * lwo[1] + nh * lwo[2]
                        if not (np.any(wn != 0) and lwo[2] * wo[2] > 0):
                            wn = np.zeros_like(wn)
                        elif shadow:
                            wn = wn * _terminator(nh, wo)
                        ok &= bool(np.allclose(wn, wgt, rtol=1e-4, atol=1e-6))
                        if np.any(wgt != 0):  # the same direction too
                            ok &= bool(np.allclose(wo, np.array(bs.wo, np.float64), atol=1e-4))
                results[(flip, shadow)] = ok
    except Exception as e:  # noqa: BLE001 - a nested BSDF the probe cannot drive (mesh attributes, ...)
        log.warning("%s: could not probe flip_invalid_normals / use_shadowing_function (%s: %s); taken as "
                    "Mitsuba's defaults (on)", what, type(e).__name__, e)
        return True, True
    found = [k for k, ok in results.items() if ok]
    if not found:
        raise SceneError(f"{what}: could not reproduce Mitsuba's perturbed frame (its sample() matches no "
                         f"setting of flip_invalid_normals / use_shadowing_function)")
    for pref in ((True, True), (True, False), (False, True), (False, False)):  # ambiguous: Mitsuba's defaults
        if pref in found:
            return pref


def map_effect(smap: SurfaceMap) -> float | None:
    """How much Mitsuba's shadowing term dims light 60 degrees off the unperturbed normal at a
    normal map's most tilted texel (1 - the factor; 0 where the term is off), for the
    converter's warning; None for a bump map (its tilt depends on the mesh's dp/du too)."""
    if not smap.shadowing:
        return 0.0
    if smap.kind != NORMAL_MAP:
        return None
    m = smap.texels.reshape(-1, 3).astype(np.float64) * 2 - 1
    tan2 = np.max(np.where(m[:, 2] > 0, (m[:, 0] ** 2 + m[:, 1] ** 2) / np.maximum(m[:, 2] ** 2, 1e-30), 0))
    a2 = min(0.125 * tan2, 1.0)
    return float(1.0 - 2.0 / (1.0 + np.sqrt(1.0 + a2 * 3.0)))


def pack_maps(maps: list, tri_map: list, dpdu: list, keep: np.ndarray) -> dict:
    """The Scene's map arrays (keywords tri_map, tri_dpdu, map_data, map_info, map_to_uv,
    map_scale; all None without maps). maps: SurfaceMaps in map order; tri_map, dpdu: per shape
    (n,) map indices (-1: none) and (n,2,3) dp/du, dp/dv, in triangle order; keep (sum n,)."""
    names = ("tri_map", "tri_dpdu", "map_data", "map_info", "map_to_uv", "map_scale")
    if not maps:
        return dict.fromkeys(names)
    info, parts, off = [], [], 0
    for m in maps:
        parts.append(np.asarray(m.texels, np.float32).reshape(-1, 3))
        h, w = m.texels.shape[:2]
        info.append([off, w, h, m.wrap, m.filt, m.kind, int(m.flip), int(m.shadowing)])
        off += h * w
    return dict(tri_map=np.concatenate(tri_map)[keep].astype(np.int32),
                tri_dpdu=np.concatenate(dpdu)[keep].astype(np.float32),
                map_data=np.concatenate(parts).astype(np.float32), map_info=np.array(info, np.int32),
                map_to_uv=np.array([np.asarray(m.to_uv)[:2] for m in maps], np.float32),
                map_scale=np.array([m.scale for m in maps], np.float32))


# -- device side ------------------------------------------------------------------------------
@wp.func
def _interpolated(nm: Normals, prim: int, a: wp.vec3, b: wp.vec3, c: wp.vec3, p: wp.vec3, ng: wp.vec3) -> wp.vec3:
    w = barycentrics(a, b, c, p)
    n = (nm.n[3 * prim] * (1.0 - w[0] - w[1]) + nm.n[3 * prim + 1] * w[0] + nm.n[3 * prim + 2] * w[1])
    length = wp.length(n)
    if length > 0.0:
        return n / length
    return ng


@wp.func
def _perturbed(nm: Normals, prim: int, k: int, a: wp.vec3, b: wp.vec3, c: wp.vec3, p: wp.vec3, ng: wp.vec3,
               n0: wp.vec3) -> wp.vec3:
    """Map k's normal at point p of triangle prim, whose unperturbed shading normal is n0
    (module docstring: Mitsuba's normalmap / bumpmap frame, without the flip)."""
    uv = interpolated_uv(nm.uv, prim, barycentrics(a, b, c, p))
    dpdu = nm.dpdu[2 * prim]
    if nm.mode[3 * k] == 1:  # bumpmap
        g = texel_gradient(nm.texels, nm.info, nm.to_uv, k, uv) * nm.scale[k]
        dpdv = nm.dpdu[2 * prim + 1]
        du = n0 * (g[0] - wp.dot(n0, dpdu)) + dpdu
        dv = n0 * (g[1] - wp.dot(n0, dpdv)) + dpdv
        cr = wp.cross(du, dv)
        lc = wp.length(cr)
        if lc <= 0.0:
            return n0
        nb = cr / lc
        if wp.dot(ng, nb) < 0.0:
            nb = -nb
        return nb
    m = texel_lookup(nm.texels, nm.info, nm.to_uv, k, uv) * 2.0 - wp.vec3(1.0, 1.0, 1.0)
    lm = wp.length(m)
    if lm <= 0.0:
        return n0
    m = m / lm
    s = dpdu - n0 * wp.dot(n0, dpdu)
    ls = wp.length(s)
    if ls > 0.0:
        s = s / ls
    else:
        s, t0 = coordinate_system(n0)
    t = wp.cross(n0, s)
    return s * m[0] + t * m[1] + n0 * m[2]


@wp.func
def shading_normal(nm: Normals, prim: int, a: wp.vec3, b: wp.vec3, c: wp.vec3, p: wp.vec3, ng: wp.vec3) -> wp.vec3:
    """The shading normal at point p of triangle prim (vertices a, b, c; geometric normal ng):
    its vertex normals interpolated and normalised, or ng where the scene has none, perturbed
    by the triangle's normal or bump map where it has one."""
    if nm.has == 0:
        return ng
    n = ng
    if (nm.has & 1) != 0:
        n = _interpolated(nm, prim, a, b, c, p, ng)
    if (nm.has & 2) != 0:
        k = nm.tri_map[prim]
        if k >= 0:
            return _perturbed(nm, prim, k, a, b, c, p, ng, n)
    return n


@wp.func
def surface_normals(nm: Normals, prim: int, a: wp.vec3, b: wp.vec3, c: wp.vec3, p: wp.vec3, ng: wp.vec3):
    """(n0, n): the unperturbed shading normal (Mitsuba's si.sh_frame.n) and shading_normal's,
    equal where the triangle has no map: map_flip and map_weight take both."""
    n0 = ng
    if (nm.has & 1) != 0:
        n0 = _interpolated(nm, prim, a, b, c, p, ng)
    n = n0
    if (nm.has & 2) != 0:
        k = nm.tri_map[prim]
        if k >= 0:
            n = _perturbed(nm, prim, k, a, b, c, p, ng, n0)
    return n0, n


@wp.func
def map_flip(nm: Normals, prim: int, n0: wp.vec3, n: wp.vec3, wi: wp.vec3) -> wp.vec3:
    """Mitsuba's flip_invalid_normals (where the triangle's map has it): n with its tangential
    part (about n0) mirrored where the incident direction wi (unit, away from the surface)
    meets it from below while above n0's plane, cos(wi, n0) cos(wi, n) <= 0."""
    if (nm.has & 2) == 0:
        return n
    k = nm.tri_map[prim]
    if k < 0 or nm.mode[3 * k + 1] == 0:
        return n
    if wp.dot(wi, n0) * wp.dot(wi, n) <= 0.0:
        return n0 * (2.0 * wp.dot(n0, n)) - n
    return n


@wp.func
def _tan2(c: float) -> float:
    c2 = c * c
    if c2 <= 0.0:
        return 3.0e38
    return wp.max(1.0 - c2, 0.0) / c2


@wp.func
def map_weight(nm: Normals, prim: int, n0: wp.vec3, n: wp.vec3, wo: wp.vec3) -> float:
    """The factor Mitsuba's normalmap / bumpmap puts on its nested BSDF's value (and sampled
    weight) for the outgoing direction wo (unit): 0 where wo lies on different sides of the
    planes of n0 and n (the normal after map_flip), times the shadowing term where the map has
    use_shadowing_function; 1 for a triangle without a map."""
    if (nm.has & 2) == 0:
        return 1.0
    k = nm.tri_map[prim]
    if k < 0:
        return 1.0
    co = wp.dot(wo, n0)
    if co * wp.dot(wo, n) <= 0.0:
        return 0.0
    if nm.mode[3 * k + 2] == 0:
        return 1.0
    a2 = wp.min(0.125 * _tan2(wp.dot(n, n0)), 1.0)
    return 2.0 / (1.0 + wp.sqrt(1.0 + a2 * _tan2(co)))


@wp.func
def offset_origin(p: wp.vec3, n: wp.vec3, d: wp.vec3, eps: float) -> wp.vec3:
    """Push a new ray's origin off the surface along the geometric normal n, to the side the
    ray leaves on (Mitsuba's spawn_ray)."""
    if wp.dot(n, d) < 0.0:
        return p - n * eps
    return p + n * eps
