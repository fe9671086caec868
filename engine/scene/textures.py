"""Bitmap and checkerboard textures on diffuse reflectance, looked up as Mitsuba 3's `bitmap`
and `checkerboard` textures do.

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

The kernels see a `Textures` struct: per material a texture index (-1: constant albedo),
per triangle three uvs, the texels of every texture back to back (linear RGB) and, per
texture, (offset, W, H, wrap, filter) and the 2x3 affine `to_uv`.
"""
from __future__ import annotations

import numpy as np
import warp as wp

from ..errors import SceneError
from .normals import barycentrics

WRAP_MODES = {"repeat": 0, "mirror": 1, "clamp": 2}
FILTERS = {"bilinear": 0, "nearest": 1}  # Mitsuba's bitmap filter_type
CHECKERBOARD = 2  # the filter code of a checkerboard texture (texels: color0, color1)


def srgb_to_linear(x: np.ndarray) -> np.ndarray:
    x = np.asarray(x, np.float64)
    return np.where(x <= 0.04045, x / 12.92, ((x + 0.055) / 1.055) ** 2.4)


# -- host-side lookup (the reference for the kernel and for the probes) ------------------
def _wrap(i: np.ndarray, n: int, mode: int) -> np.ndarray:
    if mode == 0:
        return np.mod(i, n)
    if mode == 1:
        i = np.mod(i, 2 * n)
        return np.where(i >= n, 2 * n - 1 - i, i)
    return np.clip(i, 0, n - 1)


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
    if filt == CHECKERBOARD:
        c = np.asarray(texels).reshape(-1, 3)
        return checkerboard(c[0], c[1], uv, to_uv)
    uv = np.asarray(uv, np.float64)
    if to_uv is not None:
        uv = uv @ np.asarray(to_uv, np.float64)[:2, :2].T + np.asarray(to_uv, np.float64)[:2, 2]
    h, w = texels.shape[:2]
    if filt == 1:
        x = _wrap(np.floor(uv[..., 0] * w).astype(np.int64), w, wrap)
        y = _wrap(np.floor(uv[..., 1] * h).astype(np.int64), h, wrap)
        return texels[y, x]
    px, py = uv[..., 0] * w - 0.5, uv[..., 1] * h - 0.5
    x0, y0 = np.floor(px), np.floor(py)
    fx, fy = (px - x0)[..., None], (py - y0)[..., None]
    x0, y0 = x0.astype(np.int64), y0.astype(np.int64)
    xa, xb = _wrap(x0, w, wrap), _wrap(x0 + 1, w, wrap)
    ya, yb = _wrap(y0, h, wrap), _wrap(y0 + 1, h, wrap)
    return ((1 - fx) * (1 - fy) * texels[ya, xa] + fx * (1 - fy) * texels[ya, xb]
            + (1 - fx) * fy * texels[yb, xa] + fx * fy * texels[yb, xb])


# -- conversion from Mitsuba ---------------------------------------------------------------
def convert_bitmap(mi, bsdf, params, prefix: str, where: str) -> tuple[np.ndarray, int, int, np.ndarray]:
    """A diffuse BSDF's bitmap reflectance -> (texels (H,W,3) float32 linear, wrap, filter,
    to_uv (3,3)), checked against Mitsuba's own evaluation."""
    data = np.array(params[prefix + "reflectance.data"])
    if data.ndim == 2:
        data = data[..., None]
    h, w, c = data.shape
    to_uv = np.array(mi.ScalarTransform3f(params[prefix + "reflectance.to_uv"]).matrix, np.float64)
    raw = "raw = 1" in str(bsdf)
    if np.issubdtype(data.dtype, np.integer):
        x = data.astype(np.float64) / np.iinfo(data.dtype).max
        x = x if raw else srgb_to_linear(x)
    else:
        x = data.astype(np.float64)
    if c == 1 or c == 2:  # luminance (+ alpha)
        x = np.repeat(x[..., :1], 3, axis=-1)
    texels = x[..., :3].astype(np.float32)
    # Probe Mitsuba at points in and around the image (in the mesh's uv space).
    rng = np.random.default_rng(1)
    q = np.concatenate([rng.uniform(-1.7, 2.7, (48, 2)),
                        (np.stack([rng.integers(-2 * w, 3 * w, 16), rng.integers(-2 * h, 3 * h, 16)], 1) + 0.5)
                        / [w, h]])  # texel centres, where bilinear = nearest = the texel
    inv = np.linalg.inv(to_uv)
    uv = q @ inv[:2, :2].T + inv[:2, 2]
    want = np.empty((len(uv), 3))
    si = mi.SurfaceInteraction3f()
    si.wi = mi.Vector3f(0, 0, 1)
    for i, (u, v) in enumerate(uv):
        si.uv = mi.Point2f(float(u), float(v))
        want[i] = np.array(bsdf.eval_diffuse_reflectance(si), np.float64).reshape(-1)[:3]
    best = None
    for fname, filt in FILTERS.items():
        for wname, wrap in WRAP_MODES.items():
            err = float(np.abs(lookup(texels, uv, wrap, filt, to_uv) - want).max())
            if best is None or err < best[0]:
                best = (err, wrap, filt)
    err, wrap, filt = best
    if err > 1e-3 * max(1.0, float(np.abs(want).max())):
        raise SceneError(f"texture of BSDF {where}: could not reproduce Mitsuba's bitmap lookup "
                         f"(off by {err:.3g}); supported: bitmap with repeat/mirror/clamp, bilinear/nearest")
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


def convert_checkerboard(mi, bsdf, params, prefix: str, where: str) -> tuple[np.ndarray, int, int, np.ndarray]:
    """A diffuse BSDF's checkerboard reflectance -> (texels (1,2,3) float32: color0, color1;
    wrap 0; CHECKERBOARD; to_uv (3,3)), checked against Mitsuba's own evaluation."""
    base = prefix + "reflectance."
    cols = []
    for c in ("color0", "color1"):
        if base + c + ".value" not in params:
            raise SceneError(f"unsupported plugin: texture {_texture_name(mi, bsdf, base + c)} as {c} of the "
                             f"checkerboard reflectance of BSDF {where}; only constant colours are supported there")
        cols.append(_constant_rgb(params, base + c + ".value"))
    to_uv = np.array(mi.ScalarTransform3f(params[base + "to_uv"]).matrix, np.float64)
    texels = np.stack(cols)[None].astype(np.float32)
    # Probe Mitsuba at points in and around [0, 1]^2 of the checkerboard's own uv space.
    rng = np.random.default_rng(1)
    q = rng.uniform(-1.7, 2.7, (64, 2))
    try:
        inv = np.linalg.inv(to_uv)
    except np.linalg.LinAlgError:
        raise SceneError(f"texture of BSDF {where}: the checkerboard's to_uv is singular") from None
    uv = q @ inv[:2, :2].T + inv[:2, 2]
    want = np.empty((len(uv), 3))
    si = mi.SurfaceInteraction3f()
    si.wi = mi.Vector3f(0, 0, 1)
    for i, (u, v) in enumerate(uv):
        si.uv = mi.Point2f(float(u), float(v))
        want[i] = np.array(bsdf.eval_diffuse_reflectance(si), np.float64).reshape(-1)[:3]
    err = float(np.abs(lookup(texels, uv, 0, CHECKERBOARD, to_uv) - want).max())
    if err > 1e-5 * max(1.0, float(np.abs(want).max())):
        raise SceneError(f"texture of BSDF {where}: could not reproduce Mitsuba's checkerboard lookup "
                         f"(off by {err:.3g})")
    return texels, 0, CHECKERBOARD, to_uv


def convert_diffuse_texture(mi, bsdf, params, prefix: str, where: str):
    """A diffuse BSDF's reflectance: None where it is a constant (read as such by the caller),
    the texture tuple (texels (H,W,3), wrap, filter, to_uv (3,3)) of a bitmap or checkerboard,
    or SceneError naming any other texture."""
    base = prefix + "reflectance"
    if base + ".value" in params or not any(k.startswith(base + ".") for k in params.keys()):
        return None
    if base + ".data" in params:
        return convert_bitmap(mi, bsdf, params, prefix, where)
    name = _texture_name(mi, bsdf, base)
    if name.startswith("Checkerboard") and base + ".to_uv" in params:
        return convert_checkerboard(mi, bsdf, params, prefix, where)
    raise SceneError(f"unsupported plugin: texture {name} as the reflectance of BSDF {where}; "
                     f"supported there: constant colours, bitmap, checkerboard (of constant colours)")


# -- device side ---------------------------------------------------------------------------
@wp.struct
class Textures:
    mat_tex: wp.array(dtype=wp.int32)     # per material: texture index, -1 for a constant albedo
    tri_uv: wp.array(dtype=wp.vec2)       # 3 per triangle
    texels: wp.array(dtype=wp.vec3)       # every texture's texels, row-major, back to back
    info: wp.array(dtype=wp.int32)        # 5 per texture: offset, W, H, wrap, filter (2: checkerboard)
    to_uv: wp.array(dtype=wp.float32)     # 6 per texture: rows 0 and 1 of the 3x3 to_uv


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
    return t


@wp.func
def _wrap_index(i: int, n: int, mode: int) -> int:
    if mode == 0:
        r = i % n
        if r < 0:
            r += n
        return r
    if mode == 1:
        r = i % (2 * n)
        if r < 0:
            r += 2 * n
        if r >= n:
            r = 2 * n - 1 - r
        return r
    return wp.clamp(i, 0, n - 1)


@wp.func
def _texel(tx: Textures, off: int, w: int, h: int, mode: int, x: int, y: int) -> wp.vec3:
    return tx.texels[off + _wrap_index(y, h, mode) * w + _wrap_index(x, w, mode)]


@wp.func
def _affine_row(m0: float, m1: float, m2: float, x: float, y: float) -> float:
    """One row of Mitsuba's float32 transform_affine: fma(m1, y, fma(m0, x, m2)), each fused
    step rounded once to float32 (the products are exact in float64)."""
    t = wp.float32(wp.float64(m0) * wp.float64(x) + wp.float64(m2))
    return wp.float32(wp.float64(m1) * wp.float64(y) + wp.float64(t))


@wp.func
def texture_rgb(tx: Textures, k: int, uv: wp.vec2) -> wp.vec3:
    """Texture k at the mesh's texture coordinates uv (bitmap or checkerboard, module docstring)."""
    u = _affine_row(tx.to_uv[6 * k], tx.to_uv[6 * k + 1], tx.to_uv[6 * k + 2], uv[0], uv[1])
    v = _affine_row(tx.to_uv[6 * k + 3], tx.to_uv[6 * k + 4], tx.to_uv[6 * k + 5], uv[0], uv[1])
    off = tx.info[5 * k]
    w = tx.info[5 * k + 1]
    h = tx.info[5 * k + 2]
    mode = tx.info[5 * k + 3]
    filt = tx.info[5 * k + 4]
    if filt == 2:  # CHECKERBOARD: color0 where fract(u') > 0.5 and fract(v') > 0.5 agree
        hu = int(0)
        hv = int(0)
        if u - wp.floor(u) > 0.5:
            hu = 1
        if v - wp.floor(v) > 0.5:
            hv = 1
        if hu == hv:
            return tx.texels[off]
        return tx.texels[off + 1]
    if filt == 1:  # nearest
        return _texel(tx, off, w, h, mode, int(wp.floor(u * float(w))), int(wp.floor(v * float(h))))
    px = u * float(w) - 0.5
    py = v * float(h) - 0.5
    fx0 = wp.floor(px)
    fy0 = wp.floor(py)
    fx = px - fx0
    fy = py - fy0
    x0 = int(fx0)
    y0 = int(fy0)
    return (_texel(tx, off, w, h, mode, x0, y0) * ((1.0 - fx) * (1.0 - fy))
            + _texel(tx, off, w, h, mode, x0 + 1, y0) * (fx * (1.0 - fy))
            + _texel(tx, off, w, h, mode, x0, y0 + 1) * ((1.0 - fx) * fy)
            + _texel(tx, off, w, h, mode, x0 + 1, y0 + 1) * (fx * fy))


@wp.func
def diffuse_albedo(tx: Textures, albedo: wp.vec3, mat: int, prim: int, a: wp.vec3, b: wp.vec3, c: wp.vec3,
                   p: wp.vec3) -> wp.vec3:
    """The diffuse reflectance at point p of triangle prim (vertices a, b, c): the material's
    constant albedo, or its texture (bitmap or checkerboard) looked up at the interpolated uv."""
    k = tx.mat_tex[mat]
    if k < 0:
        return albedo
    bc = barycentrics(a, b, c, p)
    b1 = bc[0]
    b2 = bc[1]
    uv = tx.tri_uv[3 * prim] * (1.0 - b1 - b2) + tx.tri_uv[3 * prim + 1] * b1 + tx.tri_uv[3 * prim + 2] * b2
    return texture_rgb(tx, k, uv)
