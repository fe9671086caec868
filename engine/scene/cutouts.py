"""Alpha cut-outs: Mitsuba's `mask` BSDF as holes that rays pass through.

Mitsuba's mask (src/bsdfs/mask.cpp) with opacity a (a constant, or a bitmap's or
checkerboard's `eval_1`: the luminance of an RGB texture) is a BSDF: a times its nested BSDF,
plus a null lobe that carries the ray on unchanged with probability 1 - a. photonbench tests
it in traversal, as pbrt-v4 tests alpha: a ray that hits a masked triangle where a < 1 passes
through with probability 1 - a (a hash of the ray and the triangle decides; a = 0 and a = 1
are exact), and a hit that stays is shaded by the nested BSDF alone. The image's expectation
is Mitsuba's; what differs (README, known limitations):
- shadow rays (next-event, connections) pass through the holes, where Mitsuba's ray_test
  treats a mask as opaque and reaches that light only by BSDF sampling (less noise, the same
  mean);
- a pass through a hole is not a bounce, where Mitsuba's null lobe counts toward max_depth;
- photons (and merged light vertices) are stored where a hit stays, so the density estimate at
  a partly opaque point is divided by a: the eye's hit stays there with probability a as well.
The traversal benchmarks trace geometry as Mitsuba's ray_intersect does, without cut-outs.

The conversion: a mask outermost on a shape's BSDF (around a twosided, a normal or bump map
or any supported BSDF) becomes the nested BSDF as the material and the mask on the shape's
triangles: `tri_mask` (N,) the mask (-1: none), per mask its constant opacity or a texture of
its own table (grey texels: the luminance Mitsuba reads), looked up at the interpolated uv as
engine/scene/textures.py looks up a reflectance, checked against Mitsuba's own
eval_null_transmission at probe points.
"""
from __future__ import annotations

from typing import NamedTuple

import numpy as np
import warp as wp

from ..errors import SceneError
from .textures import barycentrics, convert_diffuse_texture, interpolated_uv, lookup, texel_lookup

class Mask(NamedTuple):
    opacity: float                       # the constant opacity (a texture's: its mean, for reports)
    texels: np.ndarray | None            # (H,W,3) grey opacities, or None for a constant
    wrap: int = 0
    filt: int = 0
    to_uv: np.ndarray | None = None      # (3,3)


def is_mask(bsdf) -> bool:
    return bsdf.class_name() == "MaskBSDF"


def _mitsuba_opacity(mi, mask, uv: np.ndarray) -> np.ndarray:
    """Mitsuba's opacity of a loaded mask at texture coordinates uv (N,2), as a grey triple."""
    out = np.empty((len(uv), 3))
    si = mi.SurfaceInteraction3f()
    si.wi = mi.Vector3f(0, 0, 1)
    for i, (u, v) in enumerate(uv):
        si.uv = mi.Point2f(float(u), float(v))
        out[i] = 1.0 - float(np.array(mask.eval_null_transmission(si)).reshape(-1)[0])
    return out


def convert_mask(mi, mask, where: str) -> Mask:
    """A loaded `mask` -> Mask: its constant opacity, or its bitmap / checkerboard opacity as grey
    texels (the luminance of RGB ones), checked against Mitsuba's own opacity; SceneError naming
    the plugin for any other texture."""
    params = mi.traverse(mask)
    if "opacity.value" in params:
        return Mask(float(np.clip(float(np.array(params["opacity.value"]).reshape(-1)[0]), 0.0, 1.0)), None)
    # the texture as a reflectance would be read, made grey (Mitsuba's eval_1: luminance)
    tex = convert_diffuse_texture(mi, mask, params, "", where, slot="opacity",
                                  evaluate=lambda uv: _mitsuba_opacity(mi, mask, uv), owner="mask", grey=True)
    if tex is None:
        raise SceneError(f"BSDF {where}: could not read the mask's opacity")
    texels, wrap, filt, to_uv = tex
    return Mask(float(texels[..., 0].mean()), texels, wrap, filt, to_uv)


def pack_masks(masks: list, tri_mask: list, keep: np.ndarray) -> dict:
    """The Scene's mask arrays (keywords tri_mask, mask_opacity, mask_info, mask_data,
    mask_to_uv; all None without masks). masks: Masks in mask order; tri_mask: per shape (n,)
    mask indices (-1: none), in triangle order; keep (sum n,) the triangles kept."""
    names = ("tri_mask", "mask_opacity", "mask_info", "mask_data", "mask_to_uv")
    if not masks:
        return dict.fromkeys(names)
    info, parts, off = [], [np.zeros((1, 3), np.float32)], 1
    for m in masks:
        if m.texels is None:
            info.append([0, 0, 0, 0, 0])   # W = 0: the constant opacity
            continue
        parts.append(np.asarray(m.texels, np.float32).reshape(-1, 3))
        h, w = m.texels.shape[:2]
        info.append([off, w, h, m.wrap, m.filt])
        off += h * w
    eye = np.eye(3)
    return dict(tri_mask=np.concatenate(tri_mask)[keep].astype(np.int32),
                mask_opacity=np.array([m.opacity for m in masks], np.float32),
                mask_info=np.array(info, np.int32), mask_data=np.concatenate(parts).astype(np.float32),
                mask_to_uv=np.array([np.asarray(eye if m.to_uv is None else m.to_uv)[:2] for m in masks],
                                    np.float32))


def has_cutouts(scene) -> bool:
    return getattr(scene, "tri_mask", None) is not None


def opacity_host(scene, prim: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """The opacity of triangles prim (N,) at interpolated uvs (N,2), as the kernels read it (1
    where a triangle has no mask): for tests and the scene report."""
    prim = np.asarray(prim, np.int64)
    out = np.ones(len(prim), np.float64)
    if not has_cutouts(scene):
        return out
    m = scene.tri_mask[prim]
    for k in np.unique(m[m >= 0]):
        sel = m == k
        off, w, h, wrap, filt = (int(x) for x in scene.mask_info[k])
        if w == 0:
            out[sel] = float(scene.mask_opacity[k])
            continue
        texels = scene.mask_data[off:off + w * h].reshape(h, w, 3)
        to_uv = np.vstack([scene.mask_to_uv[k].astype(np.float64), [0.0, 0.0, 1.0]])
        out[sel] = lookup(texels, uv[sel], wrap, filt, to_uv)[:, 0]
    return out


# -- device side ------------------------------------------------------------------------------
@wp.struct
class Cutouts:
    tri_mask: wp.array(dtype=wp.int32)     # per triangle: its mask, -1: opaque (1 dummy without masks)
    opacity: wp.array(dtype=float)         # per mask: the constant opacity
    info: wp.array(dtype=wp.int32)         # 5 per mask: offset, W (0: constant), H, wrap, filter
    texels: wp.array(dtype=wp.vec3)        # every mask texture's grey texels
    to_uv: wp.array(dtype=wp.float32)      # 6 per mask
    tri_uv: wp.array(dtype=wp.vec2)        # 3 per triangle (1 dummy without textured masks)
    eps: float                             # the origin offset of a ray continued past a hole
    has: int                               # 0: the scene has no masks (a uniform branch in the kernels)


def upload_cutouts(scene, device) -> Cutouts:
    """The scene's masks on the device (dummies for a scene without, or None)."""
    c = Cutouts()
    has = scene is not None and has_cutouts(scene)
    c.tri_mask = wp.array(scene.tri_mask if has else np.full(1, -1, np.int32), dtype=wp.int32, device=device)
    c.opacity = wp.array(scene.mask_opacity if has else np.ones(1, np.float32), dtype=float, device=device)
    c.info = wp.array(scene.mask_info.reshape(-1) if has else np.zeros(5, np.int32), dtype=wp.int32, device=device)
    c.texels = wp.array(scene.mask_data if has else np.zeros((1, 3), np.float32), dtype=wp.vec3, device=device)
    c.to_uv = wp.array(scene.mask_to_uv.reshape(-1) if has else np.zeros(6, np.float32), dtype=wp.float32,
                       device=device)
    uv = scene.tri_uv.reshape(-1, 2) if has and scene.tri_uv is not None else np.zeros((1, 2), np.float32)
    c.tri_uv = wp.array(np.ascontiguousarray(uv, np.float32), dtype=wp.vec2, device=device)
    c.eps = float(1e-5 * max(1.0, float(np.abs(scene.bounds).max()))) if has else 1e-5
    c.has = int(has)
    return c


@wp.func
def opacity_at(c: Cutouts, prim: int, a: wp.vec3, b: wp.vec3, cc: wp.vec3, p: wp.vec3) -> float:
    """The opacity of triangle prim (vertices a, b, cc) at its point p: 1 without a mask."""
    m = c.tri_mask[prim]
    if m < 0:
        return 1.0
    if c.info[5 * m + 1] == 0:
        return c.opacity[m]
    uv = interpolated_uv(c.tri_uv, prim, barycentrics(a, b, cc, p))
    return texel_lookup(c.texels, c.info, c.to_uv, m, uv)[0]


@wp.func
def stay_weight(c: Cutouts, prim: int, a: wp.vec3, b: wp.vec3, cc: wp.vec3, p: wp.vec3) -> float:
    """1 / opacity at a hit that stayed (1 without a mask): a photon's or merged light vertex's
    weight, as the eye's hit stays there with the same probability (module docstring)."""
    if c.has == 0:
        return 1.0
    if c.tri_mask[prim] < 0:
        return 1.0
    alpha = opacity_at(c, prim, a, b, cc, p)
    if alpha <= 0.0:
        return 0.0
    return 1.0 / alpha
