"""Bitmap, checkerboard, mesh-attribute and volume textures on diffuse reflectance, looked up
as Mitsuba 3's `bitmap`, `checkerboard`, `mesh_attribute` and `volume` textures do (the
`volume` texture, a grid read at the hit point: engine/scene/volume_texture.py).

Mitsuba's lookup (scalar_rgb): uv' = to_uv * uv (the mesh's per-vertex texture coordinates,
interpolated with the hit's barycentrics); texel space x = u' W - 0.5, y = v' H - 0.5 (row 0
is the image's first, top, row); bilinear weights between the four texels around (x, y)
(or the nearest texel with `filter_type="nearest"`); indices outside [0, W) x [0, H) are
wrapped by `wrap_mode` (repeat, mirror, clamp); interpolation is on linear values (8-bit
images are sRGB-decoded first unless `raw`). Mitsuba keeps the wrap and filter modes to
itself, so the converter reads the texels through `mi.traverse`, decodes them, and then
finds the (wrap, filter) pair that reproduces Mitsuba's own `eval_diffuse_reflectance` at
probe points in and around the image; a texture it cannot reproduce is refused.

Mitsuba's checkerboard (src/textures/checkerboard.cpp, `eval`): uv' = to_uv * uv; with
hu = fract(u') > 0.5 and hv = fract(v') > 0.5 (fract(x) = x - floor(x), float32, strict
">": fract = 0.5 is low), the colour is color0 where hu == hv (the (low, low) cell
[0, 0.5]^2 and the (high, high) one) and color1 elsewhere. Only constant colours are
converted. It is stored as a 2x1 texture (texel 0: color0, texel 1: color1) whose filter
code is CHECKERBOARD (wrap unused, 0).

In both, to_uv is applied as Mitsuba's `transform_affine` does in float32:
u' = fma(m01, v, fma(m00, u, m02)) (each fused step rounded once to float32), which matters
only for which side of a cell or texel boundary a point falls on.

Mitsuba's mesh_attribute (src/textures/mesh_attribute.cpp; Mesh::eval_attribute in
src/render/mesh.cpp) evaluates the shape's own attribute `name` times `scale`: a `vertex_*`
attribute blended over the hit triangle's three vertices with barycentrics that Mesh::
barycentric_coordinates recomputes from the hit point (least squares in the triangle's
plane), a `face_*` one constant over the triangle; attributes of 1 channel are grey, other
channel counts are an error at render time. The PLY loader (3.9.1) groups properties r,g,b
(or red,green,blue) of the vertex (face) element into `vertex_color` (`face_color`),
`{p}_r,{p}_g,{p}_b` into `vertex_{p}_color`, `{p}_x,...` or `{p}_0,...` into `vertex_{p}`,
and stores the values as they are (8-bit colours stay in 0..255; it warns). The converter reads
`shape.attribute_buffer(name)` per mesh (attribute_texture) and keeps, scene-global like the
uvs, three colours (times `scale`) per triangle: its corners' vertex values, or its face
value three times. They are one more block of texels, stored once after every other
texture's; each mesh_attribute texture's info points at it, (offset, N, 3, 0, filter) with N
the scene's triangle count and filter VERTEX_ATTRIBUTE (blend the corners with the hit's
barycentrics) or FACE_ATTRIBUTE (corner 0). A scene without them stores nothing more, and
the kernels take no new branch for untextured materials.

The kernels see a `Textures` struct: per material a texture index (-1: constant albedo),
per triangle three uvs, the texels of every texture back to back (linear RGB) and, per
texture, (offset, W, H, wrap, filter), the 2x3 affine `to_uv` and a volume's map and depth.
`texel_lookup` and `texel_gradient` (engine/texture_lookup.py) read any such table
(engine/scene/normals.py's maps, engine/materials' textured parameters too).
"""
from __future__ import annotations

import logging
import re
from typing import NamedTuple

import numpy as np
import warp as wp

from ..errors import SceneError
from ..texture_lookup import texel_gradient, texel_lookup  # noqa: F401  (texel_gradient: re-exported)
from .volume_texture import VOLUME_FILTERS, convert_volume, is_volume, volume_rgb, wrap_indices

WRAP_MODES = {"repeat": 0, "mirror": 1, "clamp": 2}
FILTERS = {"bilinear": 0, "nearest": 1}  # Mitsuba's bitmap filter_type
CHECKERBOARD = 2  # the filter code of a checkerboard texture (texels: color0, color1)
VERTEX_ATTRIBUTE = 3  # a mesh_attribute of a vertex_* attribute: 3 corner colours per triangle, blended
FACE_ATTRIBUTE = 4    # a mesh_attribute of a face_* attribute: its triangle's colour (stored 3 times)
ATTRIBUTE_FILTERS = (VERTEX_ATTRIBUTE, FACE_ATTRIBUTE)

log = logging.getLogger("photonbench")


# Mitsuba's luminance (linear sRGB): what eval_1 of an RGB texture returns (a mask's opacity)
LUMINANCE = np.array([0.212671, 0.715160, 0.072169], np.float64)


def grey_texels(texels: np.ndarray) -> np.ndarray:
    """(...,3) linear RGB -> (...,3) float32, its luminance three times (Mitsuba's eval_1)."""
    lum = (np.asarray(texels, np.float64) @ LUMINANCE).astype(np.float32)
    return np.repeat(lum[..., None], 3, axis=-1)


def srgb_to_linear(x: np.ndarray) -> np.ndarray:
    x = np.asarray(x, np.float64)
    return np.where(x <= 0.04045, x / 12.92, ((x + 0.055) / 1.055) ** 2.4)


# -- host-side lookup (the reference for the kernel and for the probes) ------------------
def to_uv_f32(uv: np.ndarray, to_uv: np.ndarray | None) -> np.ndarray:
    """uv (...,2) -> float32 (...,2) through the 3x3 affine to_uv, rounded as Mitsuba's float32
    transform_affine: fma(m01, v, fma(m00, u, m02)) (the products are exact in float64)."""
    uv = np.asarray(uv, np.float32).astype(np.float64)
    m = np.eye(3) if to_uv is None else np.asarray(to_uv, np.float32).astype(np.float64)
    rows = []
    for r in (0, 1):
        t = (m[r, 0] * uv[..., 0] + m[r, 2]).astype(np.float32).astype(np.float64)
        rows.append((m[r, 1] * uv[..., 1] + t).astype(np.float32))
    return np.stack(rows, -1)


def checkerboard(color0, color1, uv: np.ndarray, to_uv: np.ndarray | None = None) -> np.ndarray:
    """uv (...,2) -> (...,3) float32, as Mitsuba's checkerboard texture (module docstring)."""
    q = to_uv_f32(uv, to_uv)
    high = (q - np.floor(q)) > np.float32(0.5)
    same = (high[..., 0] == high[..., 1])[..., None]
    return np.where(same, np.asarray(color0, np.float32), np.asarray(color1, np.float32))


def lookup(texels: np.ndarray, uv: np.ndarray, wrap: int, filt: int, to_uv: np.ndarray | None = None) -> np.ndarray:
    """texels (H,W,3) linear, uv (...,2) -> (...,3), as Mitsuba's bitmap texture (or, with
    filt == CHECKERBOARD, its checkerboard of colours texels[0, 0] and texels[0, 1])."""
    if filt in ATTRIBUTE_FILTERS:
        raise ValueError("a mesh_attribute texture is looked up per triangle: attribute_lookup")
    if filt in VOLUME_FILTERS:
        raise ValueError("a volume texture is looked up at the hit point: volume_lookup")
    if filt == CHECKERBOARD:
        c = np.asarray(texels).reshape(-1, 3)
        return checkerboard(c[0], c[1], uv, to_uv)
    uv = np.asarray(uv, np.float64)
    if to_uv is not None:
        uv = uv @ np.asarray(to_uv, np.float64)[:2, :2].T + np.asarray(to_uv, np.float64)[:2, 2]
    h, w = texels.shape[:2]
    if filt == 1:
        x = wrap_indices(np.floor(uv[..., 0] * w).astype(np.int64), w, wrap)
        y = wrap_indices(np.floor(uv[..., 1] * h).astype(np.int64), h, wrap)
        return texels[y, x]
    px, py = uv[..., 0] * w - 0.5, uv[..., 1] * h - 0.5
    x0, y0 = np.floor(px), np.floor(py)
    fx, fy = (px - x0)[..., None], (py - y0)[..., None]
    x0, y0 = x0.astype(np.int64), y0.astype(np.int64)
    xa, xb = wrap_indices(x0, w, wrap), wrap_indices(x0 + 1, w, wrap)
    ya, yb = wrap_indices(y0, h, wrap), wrap_indices(y0 + 1, h, wrap)
    return ((1 - fx) * (1 - fy) * texels[ya, xa] + fx * (1 - fy) * texels[ya, xb]
            + (1 - fx) * fy * texels[yb, xa] + fx * fy * texels[yb, xb])


def lookup_gradient(heights: np.ndarray, uv: np.ndarray, wrap: int, filt: int,
                    to_uv: np.ndarray | None = None) -> np.ndarray:
    """heights (H,W), uv (...,2) -> (...,2): the uv gradient of a scalar bitmap as Mitsuba's
    bitmap eval_1_grad computes it (src/textures/bitmap.cpp; a bumpmap's perturbation): zero
    for a nearest filter; else the bilinear partials in texel space, df/dx = w0y (f10 - f00) +
    w1y (f11 - f01) and df/dy = w0x (f01 - f00) + w1x (f11 - f10), taken through the transpose
    of to_uv's linear part and then scaled by the resolution, (W (m00 fx + m10 fy), H (m01 fx +
    m11 fy)) (Mitsuba's order: the true chain rule scales fx by W and fy by H before the
    transpose; the two agree for the identity or a square image)."""
    uv = np.asarray(uv, np.float64)
    if filt != 0:
        return np.zeros(uv.shape[:-1] + (2,))
    m = np.eye(3) if to_uv is None else np.asarray(to_uv, np.float64)
    q = to_uv_f32(uv, m).astype(np.float64)
    h, w = heights.shape[:2]
    f = np.asarray(heights, np.float64).reshape(h, w)
    px, py = q[..., 0] * w - 0.5, q[..., 1] * h - 0.5
    x0, y0 = np.floor(px), np.floor(py)
    fx, fy = px - x0, py - y0
    x0, y0 = x0.astype(np.int64), y0.astype(np.int64)
    xa, xb = wrap_indices(x0, w, wrap), wrap_indices(x0 + 1, w, wrap)
    ya, yb = wrap_indices(y0, h, wrap), wrap_indices(y0 + 1, h, wrap)
    f00, f10, f01, f11 = f[ya, xa], f[ya, xb], f[yb, xa], f[yb, xb]
    gx = (1 - fy) * (f10 - f00) + fy * (f11 - f01)
    gy = (1 - fx) * (f01 - f00) + fx * (f11 - f10)
    return np.stack([w * (m[0, 0] * gx + m[1, 0] * gy), h * (m[0, 1] * gx + m[1, 1] * gy)], -1)


def triangle_barycentrics(a: np.ndarray, b: np.ndarray, c: np.ndarray, p: np.ndarray) -> np.ndarray:
    """(...,2) (b1, b2) of points p on triangles (a, b, c), by Mitsuba's least squares
    (Mesh::barycentric_coordinates; here in float64)."""
    a, b, c, p = (np.asarray(x, np.float64) for x in (a, b, c, p))
    du, dv, rel = b - a, c - a, p - a
    b1, b2 = (du * rel).sum(-1), (dv * rel).sum(-1)
    a11, a12, a22 = (du * du).sum(-1), (du * dv).sum(-1), (dv * dv).sum(-1)
    inv_det = 1.0 / (a11 * a22 - a12 * a12)
    return np.stack([(a22 * b1 - a12 * b2) * inv_det, (a11 * b2 - a12 * b1) * inv_det], -1)


def attribute_lookup(corners: np.ndarray, bary: np.ndarray, filt: int) -> np.ndarray:
    """corners (...,3,3) a triangle's three stored colours, bary (...,2) the point's (b1, b2)
    -> (...,3), as Mesh::eval_attribute: c0 (1 - b1 - b2) + c1 b1 + c2 b2 (VERTEX_ATTRIBUTE)
    or the face's colour, corner 0 (FACE_ATTRIBUTE)."""
    corners = np.asarray(corners, np.float64)
    if filt == FACE_ATTRIBUTE:
        return corners[..., 0, :]
    bary = np.asarray(bary, np.float64)
    b1, b2 = bary[..., :1], bary[..., 1:2]
    return corners[..., 0, :] * (1.0 - b1 - b2) + corners[..., 1, :] * b1 + corners[..., 2, :] * b2


# -- conversion from Mitsuba ---------------------------------------------------------------
def mitsuba_reflectance(mi, bsdf, uv: np.ndarray) -> np.ndarray:
    """Mitsuba's own diffuse reflectance of a loaded BSDF at texture coordinates uv (N,2): the
    probes every converted texture is checked against."""
    want = np.empty((len(uv), 3))
    si = mi.SurfaceInteraction3f()
    si.wi = mi.Vector3f(0, 0, 1)
    for i, (u, v) in enumerate(uv):
        si.uv = mi.Point2f(float(u), float(v))
        want[i] = np.array(bsdf.eval_diffuse_reflectance(si), np.float64).reshape(-1)[:3]
    return want


def bitmap_texels(data: np.ndarray, raw: bool) -> np.ndarray:
    """A bitmap texture's stored data (H,W[,C]) -> its linear texels (H,W,3) float32, as Mitsuba
    reads them: 8/16-bit values scaled to [0, 1] and sRGB-decoded unless `raw`, luminance (and
    alpha) images made grey."""
    data = np.asarray(data)
    if data.ndim == 2:
        data = data[..., None]
    c = data.shape[2]
    if np.issubdtype(data.dtype, np.integer):
        x = data.astype(np.float64) / np.iinfo(data.dtype).max
        x = x if raw else srgb_to_linear(x)
    else:
        x = data.astype(np.float64)
    if c == 1 or c == 2:  # luminance (+ alpha)
        x = np.repeat(x[..., :1], 3, axis=-1)
    return x[..., :3].astype(np.float32)


def bitmap_probe_uvs(w: int, h: int, to_uv: np.ndarray) -> np.ndarray:
    """(64,2) points in the mesh's uv space, in and around a W x H image under to_uv: where a
    converted bitmap is checked against Mitsuba's own evaluation."""
    rng = np.random.default_rng(1)
    q = np.concatenate([rng.uniform(-1.7, 2.7, (48, 2)),
                        (np.stack([rng.integers(-2 * w, 3 * w, 16), rng.integers(-2 * h, 3 * h, 16)], 1) + 0.5)
                        / [w, h]])  # texel centres, where bilinear = nearest = the texel
    inv = np.linalg.inv(to_uv)
    return q @ inv[:2, :2].T + inv[:2, 2]


def fit_bitmap(texels: np.ndarray, to_uv: np.ndarray, uv: np.ndarray, want: np.ndarray, what: str) -> tuple[int, int]:
    """The (wrap, filter) whose lookup of texels at uv reproduces Mitsuba's values `want`
    (Mitsuba keeps both modes to itself); SceneError naming `what` where none does."""
    best = None
    for fname, filt in FILTERS.items():
        for wname, wrap in WRAP_MODES.items():
            err = float(np.abs(lookup(texels, uv, wrap, filt, to_uv) - want).max())
            if best is None or err < best[0]:
                best = (err, wrap, filt)
    err, wrap, filt = best
    if err > 1e-3 * max(1.0, float(np.abs(want).max())):
        raise SceneError(f"{what}: could not reproduce Mitsuba's bitmap lookup "
                         f"(off by {err:.3g}); supported: bitmap with repeat/mirror/clamp, bilinear/nearest")
    return wrap, filt


def convert_bitmap(mi, bsdf, params, prefix: str, where: str, slot: str = "reflectance", evaluate=None,
                   owner: str = "BSDF", grey: bool = False) -> tuple[np.ndarray, int, int, np.ndarray]:
    """A diffuse BSDF's bitmap reflectance -> (texels (H,W,3) float32 linear, wrap, filter,
    to_uv (3,3)), checked against Mitsuba's own evaluation. (Another plugin's texture: its
    parameter `slot`, `evaluate(uv (N,2))` Mitsuba's values there, `owner` its kind in messages;
    engine/scene/emission_texture.py's emitters; `grey`: a float texture, read as its luminance.)"""
    tex_obj = _texture_object(mi, bsdf, prefix + slot)  # its own `raw` (another bitmap of the BSDF may differ)
    texels = bitmap_texels(np.array(params[prefix + slot + ".data"]), "raw = 1" in str(bsdf if tex_obj is None
                                                                                       else tex_obj))
    if grey:
        texels = grey_texels(texels)
    h, w = texels.shape[:2]
    to_uv = np.array(mi.ScalarTransform3f(params[prefix + slot + ".to_uv"]).matrix, np.float64)
    # Probe Mitsuba at points in and around the image (in the mesh's uv space).
    uv = bitmap_probe_uvs(w, h, to_uv)
    want = mitsuba_reflectance(mi, bsdf, uv) if evaluate is None else evaluate(uv)
    wrap, filt = fit_bitmap(texels, to_uv, uv, want, f"texture of {owner} {where}")
    return texels, wrap, filt, to_uv


def _child(mi, obj, name: str):
    """The object `name` that obj hands to mi.traverse (a BSDF's texture, ...), or None."""
    found = []

    class _Find(mi.TraversalCallback):
        def put(self, n, value, *rest):  # (name, object or value, flags[, type info])
            if n == name:
                found.append(value)

        def put_object(self, n, value, *rest):
            self.put(n, value)

        def put_value(self, n, value, *rest):
            self.put(n, value)

    try:
        obj.traverse(_Find())
    except Exception:  # noqa: BLE001 - only used to name what is refused
        return None
    return found[0] if found else None


def _texture_object(mi, bsdf, path: str):
    """The texture at `path` ("reflectance", "brdf_0.reflectance", ...) below bsdf, or None."""
    obj = bsdf
    for name in path.split("."):
        obj = _child(mi, obj, name) if obj is not None else None
    return obj


def _texture_name(mi, bsdf, path: str) -> str:
    """e.g. "MeshAttribute (id 'reflectance')", from the object or else from str(bsdf)."""
    t = _texture_object(mi, bsdf, path)
    if t is not None and hasattr(t, "class_name"):
        return f"{t.class_name()} (id '{t.id()}')"
    text = str(bsdf)
    last = path.rsplit(".", 1)[-1]
    if f"{last} = " in text:
        return text.split(f"{last} = ", 1)[1].split("[", 1)[0].strip()
    return "?"


def _constant_rgb(params, key: str):
    v = np.array(params[key], np.float64).reshape(-1)
    return np.broadcast_to(v, (3,)) if v.size == 1 else v[:3]


def convert_checkerboard(mi, bsdf, params, prefix: str, where: str, slot: str = "reflectance", evaluate=None,
                         owner: str = "BSDF", grey: bool = False) -> tuple[np.ndarray, int, int, np.ndarray]:
    """A diffuse BSDF's checkerboard reflectance -> (texels (1,2,3) float32: color0, color1;
    wrap 0; CHECKERBOARD; to_uv (3,3)), checked against Mitsuba's own evaluation (slot,
    evaluate, owner: as convert_bitmap's)."""
    base = prefix + slot + "."
    cols = []
    for c in ("color0", "color1"):
        if base + c + ".value" not in params:
            raise SceneError(f"unsupported plugin: texture {_texture_name(mi, bsdf, base + c)} as {c} of the "
                             f"checkerboard {slot} of {owner} {where}; only constant colours are supported there")
        cols.append(_constant_rgb(params, base + c + ".value"))
    to_uv = np.array(mi.ScalarTransform3f(params[base + "to_uv"]).matrix, np.float64)
    if grey:  # Mitsuba 3.9.1's checkerboard eval_1 (a float texture) takes color1 where eval takes color0
        cols = cols[::-1]
    texels = np.stack(cols)[None].astype(np.float32)
    if grey:
        texels = grey_texels(texels)
    # Probe Mitsuba at points in and around [0, 1]^2 of the checkerboard's own uv space.
    rng = np.random.default_rng(1)
    q = rng.uniform(-1.7, 2.7, (64, 2))
    try:
        inv = np.linalg.inv(to_uv)
    except np.linalg.LinAlgError:
        raise SceneError(f"texture of {owner} {where}: the checkerboard's to_uv is singular") from None
    uv = q @ inv[:2, :2].T + inv[:2, 2]
    want = mitsuba_reflectance(mi, bsdf, uv) if evaluate is None else evaluate(uv)
    err = float(np.abs(lookup(texels, uv, 0, CHECKERBOARD, to_uv) - want).max())
    if err > 1e-5 * max(1.0, float(np.abs(want).max())):
        raise SceneError(f"texture of {owner} {where}: could not reproduce Mitsuba's checkerboard lookup "
                         f"(off by {err:.3g})")
    return texels, 0, CHECKERBOARD, to_uv


def convert_diffuse_texture(mi, bsdf, params, prefix: str, where: str, attributes: bool = False,
                            slot: str = "reflectance", evaluate=None, owner: str = "BSDF", grey: bool = False):
    """A diffuse BSDF's reflectance: None where it is a constant (read as such by the caller),
    the texture tuple (texels (H,W,3), wrap, filter, to_uv (3,3)) of a bitmap or checkerboard,
    with `attributes` (a converter that calls attribute_texture per shape and packs with
    pack_textures and volume_texture.pack_volumes) a MeshAttributeTexture for a mesh_attribute and a
    VolumeTexture for a volume texture, or SceneError naming any other texture. (slot, evaluate,
    owner, grey: another plugin's texture, as convert_bitmap's.)"""
    base = prefix + slot
    if base + ".value" in params or not any(k.startswith(base + ".") for k in params.keys()):
        return None
    if base + ".data" in params:
        return convert_bitmap(mi, bsdf, params, prefix, where, slot, evaluate, owner, grey)
    name = _texture_name(mi, bsdf, base)
    if name.startswith("Checkerboard") and base + ".to_uv" in params:
        return convert_checkerboard(mi, bsdf, params, prefix, where, slot, evaluate, owner, grey)
    if attributes and name.startswith("MeshAttribute"):
        return convert_mesh_attribute(mi, bsdf, params, prefix, where)
    if attributes and name.startswith("VolumeAdapter"):
        return convert_volume(mi, bsdf, params, prefix, f"texture {name} as the reflectance of BSDF {where}",
                              _child(mi, _texture_object(mi, bsdf, base), "volume"))
    raise SceneError(f"unsupported plugin: texture {name} as the {slot} of {owner} {where}; "
                     f"supported there: constant colours, bitmap, checkerboard (of constant colours)"
                     + (", mesh_attribute, volume (of a gridvolume)" if attributes else ""))


def texture_eval(mi, obj, grey: bool = False):
    """uv (N,2) -> (N,3): Mitsuba's own `obj.eval` (an emitter's, a texture's) at those uvs, seen
    from the front (wi = +z); grey: a texture's eval_1 (a float parameter's value) in every channel."""
    def evaluate(uv):
        out = np.empty((len(uv), 3))
        si = mi.SurfaceInteraction3f()
        si.wi = mi.Vector3f(0, 0, 1)
        for i, (u, v) in enumerate(uv):
            si.uv = mi.Point2f(float(u), float(v))
            out[i] = (float(np.array(obj.eval_1(si)).reshape(-1)[0]) if grey
                      else np.array(obj.eval(si), np.float64).reshape(-1)[:3])
        return out
    return evaluate


def convert_param_texture(mi, obj, params, prefix: str, name: str, where: str, grey: bool):
    """A BSDF parameter `name` (below `prefix` of the loaded BSDF obj) that is a bitmap or a
    checkerboard -> (its texture tuple as convert_bitmap's, its mean: an RGB triple, or a float
    where grey), checked against the texture's own eval (RGB) or eval_1 (grey: a float
    parameter such as a roughness or a blend weight, the luminance of an RGB image); SceneError
    naming any other texture."""
    tex_obj = _texture_object(mi, obj, prefix + name)
    if tex_obj is None:
        raise SceneError(f"BSDF {where}: could not reach the texture of its parameter '{name}'")
    tex = convert_diffuse_texture(mi, obj, params, prefix, where, slot=name, evaluate=texture_eval(mi, tex_obj, grey),
                                  grey=grey)
    if tex is None:
        raise SceneError(f"BSDF {where}: could not read the texture of its parameter '{name}'")
    mean = np.asarray(tex[0], np.float64).reshape(-1, 3).mean(0)
    return tex, (float(mean[0]) if grey else [float(x) for x in mean])


# -- mesh attributes -------------------------------------------------------------------------
class MeshAttributeTexture(NamedTuple):
    """A mesh_attribute reflectance as the converter holds it among its textures. The first
    four fields are those of a bitmap's tuple (texels: a (1,1,3) stand-in, until pack_textures
    puts the scene's attribute table in its place; wrap 0; filter VERTEX_ATTRIBUTE or
    FACE_ATTRIBUTE; to_uv the identity, unused); `name` the mesh attribute, `scale` Mitsuba's."""
    texels: np.ndarray
    wrap: int
    filt: int
    to_uv: np.ndarray
    name: str
    scale: float


def is_attribute(tex) -> bool:
    """Whether a converted texture (tuple) is a mesh_attribute."""
    return tex is not None and int(tex[2]) in ATTRIBUTE_FILTERS


def needs_uv(tex) -> bool:
    """Whether a material's converted texture (None: none) is looked up at the mesh's uvs."""
    return tex is not None and not is_attribute(tex) and not is_volume(tex)


def convert_mesh_attribute(mi, bsdf, params, prefix: str, where: str) -> MeshAttributeTexture:
    """A diffuse BSDF's mesh_attribute reflectance -> MeshAttributeTexture (its attribute's
    values are read per shape by attribute_texture)."""
    base = prefix + "reflectance"
    t = _texture_object(mi, bsdf, base)
    m = re.search(r'MeshAttribute\[\s*name = "([^"]*)"', str(t) if t is not None else str(bsdf))
    if m is None:
        raise SceneError(f"texture {_texture_name(mi, bsdf, base)} of BSDF {where}: could not read the name of "
                         f"its mesh attribute")
    name = m.group(1)
    if not name.startswith(("vertex_", "face_")):  # no mesh can carry it: Mitsuba fails at render time
        raise SceneError(f"texture {_texture_name(mi, bsdf, base)} of BSDF {where}: mesh attribute '{name}' "
                         f"names neither a vertex_* nor a face_* attribute")
    scale = float(np.float32(params[base + ".scale"])) if base + ".scale" in params else 1.0
    filt = VERTEX_ATTRIBUTE if name.startswith("vertex_") else FACE_ATTRIBUTE
    return MeshAttributeTexture(np.full((1, 1, 3), 0.5, np.float32), 0, filt, np.eye(3), name, scale)


def _mesh_attribute_names(mi, shape) -> list[str]:
    skip = {"vertex_positions", "vertex_normals", "vertex_texcoords"}
    try:
        keys = mi.traverse(shape).keys()
    except Exception:  # noqa: BLE001 - only used to name what is there
        return []
    return sorted(k for k in keys if k.startswith(("vertex_", "face_")) and k not in skip)


def attribute_texture(mi, shape, tex, faces: np.ndarray | None, where: str) -> np.ndarray | None:
    """The colours of a shape's triangles under its material's texture `tex` (the converter's
    tuple, or None): None unless `tex` is a mesh_attribute; else (F,3,3) float32, per face of
    `faces` (the mesh's faces as the converter keeps them, (F,3), in Mitsuba's face order,
    winding reversed where it flips normals; None for a shape the converter tessellates) its
    three corners' colours times the texture's scale (a face attribute: its colour three
    times), checked against Mitsuba's own evaluation at points on a few faces. SceneError
    where Mitsuba could not evaluate it (no such attribute, not 1 or 3 channels, not a mesh)."""
    if not is_attribute(tex):
        return None
    what = f"the reflectance of shape {where}, texture MeshAttribute (mesh_attribute '{tex.name}')"
    if faces is None or not shape.is_mesh():
        raise SceneError(f"{what}: only meshes (with that vertex or face attribute) are supported there")
    faces = np.asarray(faces, np.int64).reshape(-1, 3)
    vertex = tex.filt == VERTEX_ATTRIBUTE
    if not bool(shape.has_attribute(tex.name)):
        have = ", ".join(_mesh_attribute_names(mi, shape)) or "none"
        raise SceneError(f"{what}: the mesh has no attribute '{tex.name}' (its attributes: {have})")
    try:
        buf = np.array(shape.attribute_buffer(tex.name), np.float32).reshape(-1)
    except Exception as e:  # noqa: BLE001 - a texture attribute, not a mesh attribute
        raise SceneError(f"{what}: could not read the mesh attribute ({type(e).__name__}: {e})") from None
    count = int(shape.vertex_count() if vertex else shape.face_count())
    dim = buf.size // count if count else 0
    if not count or dim * count != buf.size or dim not in (1, 3):
        raise SceneError(f"{what}: the attribute has {buf.size} values for {count} "
                         f"{'vertices' if vertex else 'faces'}; Mitsuba evaluates attributes of 1 or 3 channels only")
    if not vertex and count != len(faces):
        raise SceneError(f"{what}: {count} face values for {len(faces)} faces")
    if not np.isfinite(buf).all():
        raise SceneError(f"{what}: {int((~np.isfinite(buf)).sum())} attribute values are NaN or infinite")
    vals = buf.reshape(count, dim)
    if dim == 1:
        vals = np.repeat(vals, 3, axis=1)
    vals = (vals * np.float32(tex.scale)).astype(np.float32)  # Mitsuba: eval_attribute(...) * scale, float32
    corners = vals[faces] if vertex else np.repeat(vals[:, None, :], 3, axis=1)
    if float(vals.max(initial=0.0)) > 1.0:
        log.warning("%s: reflectance up to %.3g (above 1; Mitsuba takes the attribute's values as they are, "
                    "8-bit PLY colours as 0..255)", what, float(vals.max()))
    _check_attribute(mi, shape, tex, corners, faces, what)
    return np.ascontiguousarray(corners, np.float32)


def _check_attribute(mi, shape, tex, corners: np.ndarray, faces: np.ndarray, what: str):
    """Mitsuba's eval_diffuse_reflectance at points of a few faces against attribute_lookup."""
    pos = np.array(shape.vertex_positions_buffer(), np.float32).reshape(-1, 3)
    mfaces = np.array(shape.faces_buffer(), np.int64).reshape(-1, 3)  # Mitsuba's own winding
    rng = np.random.default_rng(3)
    fs = np.unique(np.concatenate([[0, len(faces) - 1], rng.integers(0, len(faces), 14)]))
    bsdf = shape.bsdf()
    si = mi.SurfaceInteraction3f()
    si.wi = mi.Vector3f(0, 0, 1)
    si.shape = shape
    worst = 0.0
    for f in fs:
        tri = pos[faces[f]].astype(np.float64)
        if np.linalg.norm(np.cross(tri[1] - tri[0], tri[2] - tri[0])) == 0:
            continue  # never hit (the converter drops it)
        w = rng.dirichlet((1.0, 1.0, 1.0))
        p = (w[:, None] * pos[mfaces[f]].astype(np.float64)).sum(0).astype(np.float32)
        si.p = mi.Point3f(*(float(x) for x in p))
        si.prim_index = int(f)
        want = np.array(bsdf.eval_diffuse_reflectance(si), np.float64).reshape(-1)[:3]
        got = attribute_lookup(corners[f], triangle_barycentrics(tri[0], tri[1], tri[2], p), tex.filt)
        worst = max(worst, float(np.abs(got - want).max()) / max(1.0, float(np.abs(want).max())))
    if worst > 1e-4:
        raise SceneError(f"{what}: could not reproduce Mitsuba's mesh_attribute lookup (off by {worst:.3g})")


def pack_textures(textures: list, uvs: list, attrs: list, keep: np.ndarray, tri_material: np.ndarray,
                  mat_tex: list) -> tuple[list, dict]:
    """The Scene's texture arrays [tri_uv (N,3,2), tex_data (K,3), tex_info (T,5), tex_to_uv
    (T,2,3)] (four None without textures), and {material: mean colour} for the materials with
    a mesh_attribute. textures: the converter's tuples, in texture order; uvs, attrs: per
    shape (n,3,2) uvs and attribute_texture's (n,3,3) or None, in triangle order; keep: (sum n,)
    the triangles kept; tri_material (N,) the kept triangles' materials; mat_tex: per material
    its texture index (-1: none). Bitmaps and checkerboards are packed as the converter always
    did; the attribute table (N,3,3) follows them, once, shared by every mesh_attribute."""
    if not textures:
        return [None] * 4, {}
    n = int(np.count_nonzero(keep))
    offs, parts, off = [], [], 0
    for t in textures:
        offs.append(None if is_attribute(t) else off)
        if not is_attribute(t):
            parts.append(np.asarray(t[0], np.float32).reshape(-1, 3))
            off += parts[-1].shape[0]  # H*W texels of an image, Z*Y*X of a volume
    means = {}
    if any(is_attribute(t) for t in textures):
        table = np.concatenate([np.zeros((len(u), 3, 3), np.float32) if a is None else np.asarray(a, np.float32)
                                for u, a in zip(uvs, attrs)])[keep]
        parts.append(table.reshape(-1, 3))
        tri_tex = np.asarray(mat_tex, np.int64)[np.asarray(tri_material, np.int64)]
        for i, k in enumerate(mat_tex):
            sel = tri_tex == k
            if k >= 0 and is_attribute(textures[k]) and sel.any():
                means[i] = table[sel].reshape(-1, 3).mean(0, dtype=np.float64).astype(np.float32)
    info = np.array([[off, n, 3, 0, t[2]] if o is None else [o, t[0].shape[-2], t[0].shape[-3], t[1], t[2]]
                     for t, o in zip(textures, offs)], np.int32)  # a volume's W, H: its X, Y (Z: pack_volumes)
    return [np.concatenate(uvs)[keep].astype(np.float32), np.concatenate(parts).astype(np.float32), info,
            np.array([np.asarray(t[3])[:2] for t in textures], np.float32)], means


def attribute_reflectance(scene, k: int) -> dict | None:
    """For converted_dict: texture k of a converted Scene as a Mitsuba mesh_attribute dict
    (the colours written by write_attribute_ply, scale folded in), or None if it is no
    mesh_attribute; SceneError for a volume texture, which converted_dict cannot write."""
    filt = int(scene.tex_info[k][4])
    if filt in VOLUME_FILTERS:  # it would need a .vol file and a Mitsuba transform, which converted_dict lacks
        raise SceneError(f"{scene.source}: a converted scene with a volume texture cannot be written back to Mitsuba "
                         f"(render the scene as written)")
    if filt not in ATTRIBUTE_FILTERS:
        return None
    return {"type": "mesh_attribute", "name": "vertex_color" if filt == VERTEX_ATTRIBUTE else "face_color"}


def write_attribute_ply(path, scene, sel: np.ndarray, normals: np.ndarray | None = None) -> bool:
    """For converted_dict: where the triangles `sel` of a converted Scene (one material) have a
    mesh_attribute, write them as a binary PLY of 3 vertices per triangle (float x y z
    [nx ny nz]) with float r g b per vertex (Mitsuba's vertex_color) or per face (face_color)
    and return True; else write nothing and return False."""
    m = scene.materials
    sel = np.asarray(sel, np.int64)
    if m.tex is None or not len(sel):
        return False
    k = int(m.tex[int(scene.tri_material[sel[0]])])
    if k < 0 or int(scene.tex_info[k][4]) not in ATTRIBUTE_FILTERS:
        return False
    from ..cache import atomic_write_bytes
    off, filt = int(scene.tex_info[k][0]), int(scene.tex_info[k][4])
    cols = scene.tex_data[off + 3 * sel[:, None] + np.arange(3)]  # (n,3,3)
    v = np.stack([scene.v0[sel], scene.v1[sel], scene.v2[sel]], 1).reshape(-1, 3).astype("<f4")
    vprops = ["x", "y", "z"]
    if normals is not None:
        v = np.concatenate([v, np.asarray(normals, "<f4").reshape(-1, 3)], 1)
        vprops += ["nx", "ny", "nz"]
    if filt == VERTEX_ATTRIBUTE:
        v = np.concatenate([v, cols.reshape(-1, 3).astype("<f4")], 1)
        vprops += ["r", "g", "b"]
    f = np.zeros((len(sel), 13 + (12 if filt == FACE_ATTRIBUTE else 0)), np.uint8)
    f[:, 0] = 3
    f[:, 1:13] = np.arange(3 * len(sel), dtype="<i4").view(np.uint8).reshape(-1, 12)
    if filt == FACE_ATTRIBUTE:
        f[:, 13:] = np.ascontiguousarray(cols[:, 0], "<f4").view(np.uint8).reshape(-1, 12)
    head = ("ply\nformat binary_little_endian 1.0\n" f"element vertex {len(v)}\n"
            + "".join(f"property float {p}\n" for p in vprops)
            + f"element face {len(sel)}\nproperty list uchar int vertex_indices\n"
            + ("property float r\nproperty float g\nproperty float b\n" if filt == FACE_ATTRIBUTE else "")
            + "end_header\n")
    atomic_write_bytes(path, head.encode() + np.ascontiguousarray(v, "<f4").tobytes() + f.tobytes())
    return True


# -- device side ---------------------------------------------------------------------------
@wp.struct
class Textures:
    mat_tex: wp.array(dtype=wp.int32)     # per material: texture index, -1 for a constant albedo
    tri_uv: wp.array(dtype=wp.vec2)       # 3 per triangle
    texels: wp.array(dtype=wp.vec3)       # every texture's texels, row-major, back to back
    info: wp.array(dtype=wp.int32)        # 5 per texture: offset, W, H, wrap, filter (2: checkerboard,
    #                                       3 / 4: vertex / face attribute, texels 3 per triangle,
    #                                       5 / 6: volume trilinear / nearest, W, H its X, Y)
    to_uv: wp.array(dtype=wp.float32)     # 6 per texture: rows 0 and 1 of the 3x3 to_uv
    to_local: wp.array(dtype=wp.float32)  # 12 per texture: a volume's world -> [0,1]^3 (3 rows of 4)
    depth: wp.array(dtype=wp.int32)       # per texture: a volume's Z


def texture_table(scene):
    """(tex_data, tex_info, tex_to_uv) of a Scene with textures, else None: the table that
    engine/materials' textured parameters index (upload_bsdf_table)."""
    if scene.tex_info is None or not len(scene.tex_info):
        return None
    return scene.tex_data, scene.tex_info, scene.tex_to_uv


def upload_textures(scene, device) -> Textures:
    t = Textures()
    m = scene.materials
    mat_tex = m.tex if m.tex is not None else np.full(len(m.kind), -1, np.int32)
    t.mat_tex = wp.array(mat_tex.astype(np.int32), dtype=wp.int32, device=device)
    has = scene.tri_uv is not None and scene.tex_info is not None and len(scene.tex_info)
    uv = scene.tri_uv.reshape(-1, 2) if has else np.zeros((1, 2), np.float32)
    t.tri_uv = wp.array(np.ascontiguousarray(uv, np.float32), dtype=wp.vec2, device=device)
    t.texels = wp.array(scene.tex_data if has else np.zeros((1, 3), np.float32), dtype=wp.vec3, device=device)
    t.info = wp.array(scene.tex_info.reshape(-1) if has else np.zeros(5, np.int32), dtype=wp.int32, device=device)
    t.to_uv = wp.array(scene.tex_to_uv.reshape(-1) if has else np.zeros(6, np.float32), dtype=wp.float32,
                       device=device)
    vol = has and getattr(scene, "tex_to_local", None) is not None
    t.to_local = wp.array(np.ascontiguousarray(scene.tex_to_local, np.float32).reshape(-1) if vol
                          else np.zeros(12, np.float32), dtype=wp.float32, device=device)
    t.depth = wp.array(np.ascontiguousarray(scene.tex_depth, np.int32) if vol else np.zeros(1, np.int32),
                       dtype=wp.int32, device=device)
    return t


@wp.func
def barycentrics(a: wp.vec3, b: wp.vec3, c: wp.vec3, p: wp.vec3) -> wp.vec2:
    """(b1, b2) of point p on triangle (a, b, c): p = a (1 - b1 - b2) + b b1 + c b2 (the hit
    point lies on the triangle up to rounding). (Also engine/scene/normals.py's.)"""
    e0 = b - a
    e1 = c - a
    vp = p - a
    d00 = wp.dot(e0, e0)
    d01 = wp.dot(e0, e1)
    d11 = wp.dot(e1, e1)
    d20 = wp.dot(vp, e0)
    d21 = wp.dot(vp, e1)
    den = d00 * d11 - d01 * d01
    return wp.vec2((d11 * d20 - d01 * d21) / den, (d00 * d21 - d01 * d20) / den)


@wp.func
def interpolated_uv(tri_uv: wp.array(dtype=wp.vec2), prim: int, bc: wp.vec2) -> wp.vec2:
    """Triangle prim's texture coordinates (3 per triangle in tri_uv) at barycentrics bc."""
    return tri_uv[3 * prim] * (1.0 - bc[0] - bc[1]) + tri_uv[3 * prim + 1] * bc[0] + tri_uv[3 * prim + 2] * bc[1]


@wp.func
def hit_uv(tx: Textures, prim: int, a: wp.vec3, b: wp.vec3, c: wp.vec3, p: wp.vec3) -> wp.vec2:
    """The texture coordinates at point p of triangle prim (vertices a, b, c): what a textured
    BSDF parameter is looked up at (engine/materials/params.py)."""
    return interpolated_uv(tx.tri_uv, prim, barycentrics(a, b, c, p))


@wp.func
def texture_rgb(tx: Textures, k: int, uv: wp.vec2) -> wp.vec3:
    """Texture k at the mesh's texture coordinates uv (bitmap or checkerboard, module docstring)."""
    return texel_lookup(tx.texels, tx.info, tx.to_uv, k, uv)


@wp.func
def diffuse_albedo(tx: Textures, albedo: wp.vec3, mat: int, prim: int, a: wp.vec3, b: wp.vec3, c: wp.vec3,
                   p: wp.vec3) -> wp.vec3:
    """The diffuse reflectance at point p of triangle prim (vertices a, b, c): the material's
    constant albedo, its texture (bitmap or checkerboard) looked up at the interpolated uv, its
    mesh attribute (the triangle's corner colours blended, or its face colour), or its volume
    texture looked up at p."""
    k = tx.mat_tex[mat]
    if k < 0:
        return albedo
    filt = tx.info[5 * k + 4]
    if filt >= 5:  # VOLUME, VOLUME_NEAREST: at the point itself
        return volume_rgb(tx.texels, tx.info, tx.to_local, tx.depth, k, p)
    if filt == 4:  # FACE_ATTRIBUTE: the triangle's colour
        return tx.texels[tx.info[5 * k] + 3 * prim]
    bc = barycentrics(a, b, c, p)
    b1 = bc[0]
    b2 = bc[1]
    if filt == 3:  # VERTEX_ATTRIBUTE: its corners' colours blended as Mesh::eval_attribute
        o = tx.info[5 * k] + 3 * prim
        return tx.texels[o] * (1.0 - b1 - b2) + tx.texels[o + 1] * b1 + tx.texels[o + 2] * b2
    return texture_rgb(tx, k, interpolated_uv(tx.tri_uv, prim, bc))
