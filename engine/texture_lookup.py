"""Bitmap and checkerboard lookups on the device, shared by the scene's textures
(engine/scene/textures.py: reflectances, emitters, normal and bump maps, masks) and the BSDF
table's textured parameters (engine/materials/params.py).

A table of textures is three arrays: texels (vec3, every texture's back to back, row-major),
info (5 ints per texture: offset, width, height, wrap mode (0 repeat, 1 mirror, 2 clamp),
filter (0 bilinear, 1 nearest, 2 checkerboard: texels color0, color1)) and to_uv (6 floats per
texture: rows 0 and 1 of the 3x3 uv transform). Lookups follow Mitsuba's bitmap and
checkerboard textures (engine/scene/textures.py has their host twins and the conversion).
"""
import warp as wp


@wp.func
def wrap_index(i: int, n: int, mode: int) -> int:
    """Device twin of wrap_indices: index i wrapped into [0, n) by wrap mode `mode`."""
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
def _texel(texels: wp.array(dtype=wp.vec3), off: int, w: int, h: int, mode: int, x: int, y: int) -> wp.vec3:
    return texels[off + wrap_index(y, h, mode) * w + wrap_index(x, w, mode)]


@wp.func
def _affine_row(m0: float, m1: float, m2: float, x: float, y: float) -> float:
    """One row of Mitsuba's float32 transform_affine: fma(m1, y, fma(m0, x, m2)), each fused
    step rounded once to float32 (the products are exact in float64)."""
    t = wp.float32(wp.float64(m0) * wp.float64(x) + wp.float64(m2))
    return wp.float32(wp.float64(m1) * wp.float64(y) + wp.float64(t))


@wp.func
def _bilinear_cell(u: float, v: float, w: int, h: int):
    """(x0, y0, fx, fy): the lower texel of the four a bilinear lookup of a W x H image at
    (u, v) blends, and the weights towards the upper ones."""
    px = u * float(w) - 0.5
    py = v * float(h) - 0.5
    fx0 = wp.floor(px)
    fy0 = wp.floor(py)
    return int(fx0), int(fy0), px - fx0, py - fy0


@wp.func
def texel_lookup(texels: wp.array(dtype=wp.vec3), info: wp.array(dtype=wp.int32), to_uv: wp.array(dtype=wp.float32),
                 k: int, uv: wp.vec2) -> wp.vec3:
    """Texture k of a table (texels, info 5 per texture, to_uv 6 per texture: the Textures
    struct's layout) at the mesh's texture coordinates uv (bitmap or checkerboard, module
    docstring); engine/scene/normals.py looks up normal and bump maps with it too."""
    u = _affine_row(to_uv[6 * k], to_uv[6 * k + 1], to_uv[6 * k + 2], uv[0], uv[1])
    v = _affine_row(to_uv[6 * k + 3], to_uv[6 * k + 4], to_uv[6 * k + 5], uv[0], uv[1])
    off = info[5 * k]
    w = info[5 * k + 1]
    h = info[5 * k + 2]
    mode = info[5 * k + 3]
    filt = info[5 * k + 4]
    if filt == 2:  # CHECKERBOARD: color0 where fract(u') > 0.5 and fract(v') > 0.5 agree
        hu = int(0)
        hv = int(0)
        if u - wp.floor(u) > 0.5:
            hu = 1
        if v - wp.floor(v) > 0.5:
            hv = 1
        if hu == hv:
            return texels[off]
        return texels[off + 1]
    if filt == 1:  # nearest
        return _texel(texels, off, w, h, mode, int(wp.floor(u * float(w))), int(wp.floor(v * float(h))))
    x0, y0, fx, fy = _bilinear_cell(u, v, w, h)
    return (_texel(texels, off, w, h, mode, x0, y0) * ((1.0 - fx) * (1.0 - fy))
            + _texel(texels, off, w, h, mode, x0 + 1, y0) * (fx * (1.0 - fy))
            + _texel(texels, off, w, h, mode, x0, y0 + 1) * ((1.0 - fx) * fy)
            + _texel(texels, off, w, h, mode, x0 + 1, y0 + 1) * (fx * fy))


@wp.func
def texel_gradient(texels: wp.array(dtype=wp.vec3), info: wp.array(dtype=wp.int32),
                   to_uv: wp.array(dtype=wp.float32), k: int, uv: wp.vec2) -> wp.vec2:
    """The uv gradient of bitmap k's first channel at uv, as Mitsuba's eval_1_grad (host
    twin: lookup_gradient): zero for a nearest filter."""
    if info[5 * k + 4] != 0:
        return wp.vec2(0.0, 0.0)
    m00 = to_uv[6 * k]
    m01 = to_uv[6 * k + 1]
    m10 = to_uv[6 * k + 3]
    m11 = to_uv[6 * k + 4]
    u = _affine_row(m00, m01, to_uv[6 * k + 2], uv[0], uv[1])
    v = _affine_row(m10, m11, to_uv[6 * k + 5], uv[0], uv[1])
    off = info[5 * k]
    w = info[5 * k + 1]
    h = info[5 * k + 2]
    mode = info[5 * k + 3]
    x0, y0, fx, fy = _bilinear_cell(u, v, w, h)
    f00 = _texel(texels, off, w, h, mode, x0, y0)[0]
    f10 = _texel(texels, off, w, h, mode, x0 + 1, y0)[0]
    f01 = _texel(texels, off, w, h, mode, x0, y0 + 1)[0]
    f11 = _texel(texels, off, w, h, mode, x0 + 1, y0 + 1)[0]
    gx = (1.0 - fy) * (f10 - f00) + fy * (f11 - f01)
    gy = (1.0 - fx) * (f01 - f00) + fx * (f11 - f10)
    return wp.vec2(float(w) * (m00 * gx + m10 * gy), float(h) * (m01 * gx + m11 * gy))
