"""Mitsuba 3's `volume` texture as a diffuse reflectance: a grid volume read at the hit point
(engine/scene/textures.py holds the other textures and the `Textures` struct).

Mitsuba's volume texture (src/textures/volume.cpp) evaluates its volume at the hit point;
a `gridvolume` (src/volumes/grid.cpp, Dr.Jit's Texture3f) maps the world point through
to_world's inverse into [0,1]^3 and interpolates its voxels (data[z][y][x], x along X)
trilinearly between the eight around q * res - 0.5, or takes the voxel floor(q * res) with
`filter_type="nearest"`, indices wrapped per axis by its `wrap_mode` (clamp by default); a
1-channel grid is grey, 3 channels RGB (as the reflectance, no sRGB decoding in RGB
variants). The converter reads the voxels from mi.traverse ('volume.data') and the map from
the plugin's printout (six significant digits; rebuilt from its float32 bounding box where
the grid is only scaled and moved), finds the filter and wrap by Mitsuba's own evaluation at
points in and around the grid (convert_volume), and stores the grid as one more block of
texels, (offset, X, Y, wrap, VOLUME or VOLUME_NEAREST) with its depth Z and the 3x4 map in
the Scene's tex_depth and tex_to_local. It needs no uvs: any shape, analytic ones too.

The index wrapping of the wrap modes (wrap_indices here, its device twin wrap_index in
engine/texture_lookup.py) is shared with textures.py's bitmaps.
"""
from __future__ import annotations

import re
from typing import NamedTuple

import numpy as np
import warp as wp

from ..errors import SceneError
from ..texture_lookup import wrap_index

VOLUME = 5          # a `volume` texture of a gridvolume, trilinear: looked up at the hit point's position
VOLUME_NEAREST = 6  # the same with the grid's filter_type "nearest"
VOLUME_FILTERS = (VOLUME, VOLUME_NEAREST)


# -- host side -------------------------------------------------------------------------------
def wrap_indices(i: np.ndarray, n: int, mode: int) -> np.ndarray:
    """Integer indices i wrapped into [0, n) by wrap mode 0 repeat, 1 mirror or 2 clamp
    (textures.WRAP_MODES; a bitmap's and a gridvolume's alike)."""
    if mode == 0:
        return np.mod(i, n)
    if mode == 1:
        i = np.mod(i, 2 * n)
        return np.where(i >= n, 2 * n - 1 - i, i)
    return np.clip(i, 0, n - 1)


def volume_lookup(texels: np.ndarray, q: np.ndarray, wrap: int, filt: int) -> np.ndarray:
    """texels (Z,Y,X,3), q (...,3) points in the grid's own [0,1]^3 (x along X) -> (...,3), as
    Mitsuba's gridvolume (Dr.Jit's Texture3f): trilinear between the eight voxels around
    q * res - 0.5 (VOLUME), or the voxel floor(q * res) (VOLUME_NEAREST), indices wrapped by
    the grid's wrap_mode (repeat, mirror, clamp) per axis."""
    q = np.asarray(q, np.float64)
    res = np.array(texels.shape[2::-1])  # (X, Y, Z)
    if filt == VOLUME_NEAREST:
        i = [wrap_indices(np.floor(q[..., a] * res[a]).astype(np.int64), int(res[a]), wrap) for a in range(3)]
        return texels[i[2], i[1], i[0]].astype(np.float64)
    pos = q * res - 0.5
    i0 = np.floor(pos)
    f = pos - i0
    i0 = i0.astype(np.int64)
    out = np.zeros(q.shape[:-1] + (3,))
    for dz in (0, 1):
        for dy in (0, 1):
            for dx in (0, 1):
                wgt = ((f[..., 0] if dx else 1 - f[..., 0]) * (f[..., 1] if dy else 1 - f[..., 1])
                       * (f[..., 2] if dz else 1 - f[..., 2]))
                ix = [wrap_indices(i0[..., a] + d, int(res[a]), wrap) for a, d in enumerate((dx, dy, dz))]
                out += wgt[..., None] * texels[ix[2], ix[1], ix[0]]
    return out


class VolumeTexture(NamedTuple):
    """A `volume` reflectance as the converter holds it among its textures. The first four
    fields are those of a bitmap's tuple (texels (Z,Y,X,3) linear; wrap; filter VOLUME or
    VOLUME_NEAREST; to_uv the identity, unused); to_local (3,4) the grid's world -> [0,1]^3."""
    texels: np.ndarray
    wrap: int
    filt: int
    to_uv: np.ndarray
    to_local: np.ndarray


def is_volume(tex) -> bool:
    """Whether a converted texture (tuple) is a volume texture (looked up at the hit point)."""
    return tex is not None and int(tex[2]) in VOLUME_FILTERS


# -- conversion from Mitsuba ---------------------------------------------------------------
_FLOAT = r"[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?|[-+]?(?:inf|nan)"


def _grid_to_local(mi, grid, what: str) -> np.ndarray:
    """A gridvolume's world -> [0,1]^3 map (3,4). Mitsuba exposes it only in its printout (six
    significant digits); where its linear part is diagonal (a grid scaled and moved, not
    turned) it is rebuilt from the world bounding box, which Mitsuba keeps in float32."""
    m = re.search(r"to_local = Transform\[\s*matrix=\[(.*?)\]\s*,?\s*inverse_transpose", str(grid), re.S)
    vals = [float(x) for x in re.findall(_FLOAT, m.group(1))] if m else []
    if len(vals) != 16:
        raise SceneError(f"{what}: could not read the grid's to_world")
    a = np.array(vals, np.float64).reshape(4, 4)[:3]
    if np.count_nonzero(a[:, :3] - np.diag(np.diag(a[:, :3]))) == 0 and (np.diag(a[:, :3]) > 0).all():
        bb = grid.bbox()
        lo, hi = np.array(bb.min, np.float64), np.array(bb.max, np.float64)
        if (hi > lo).all():
            a = np.zeros((3, 4))
            a[:, :3] = np.diag(1.0 / (hi - lo))
            a[:, 3] = -lo / (hi - lo)
    return a


def mitsuba_reflectance_at(mi, bsdf, p: np.ndarray) -> np.ndarray:
    """Mitsuba's own diffuse reflectance of a loaded BSDF at world points p (N,3)."""
    want = np.empty((len(p), 3))
    si = mi.SurfaceInteraction3f()
    si.wi = mi.Vector3f(0, 0, 1)
    for i, x in enumerate(p):
        si.p = mi.Point3f(*(float(c) for c in x))
        want[i] = np.array(bsdf.eval_diffuse_reflectance(si), np.float64).reshape(-1)[:3]
    return want


def convert_volume(mi, bsdf, params, prefix: str, what: str, grid) -> VolumeTexture:
    """A diffuse BSDF's `volume` reflectance (a gridvolume of 1 or 3 channels) -> VolumeTexture,
    its wrap and filter found, and the whole checked, by Mitsuba's own evaluation at points
    in and around the grid. grid: the texture's `volume` object as mi.traverse hands it (or
    None); what: the texture as errors name it (textures.convert_diffuse_texture finds both)."""
    base = prefix + "reflectance"
    if grid is None or grid.class_name() != "GridVolume" or base + ".volume.data" not in params:
        kind = grid.class_name() if grid is not None and hasattr(grid, "class_name") else "?"
        raise SceneError(f"unsupported plugin: {what}: a volume texture of a {kind}; only gridvolume is supported")
    data = np.array(params[base + ".volume.data"], np.float32)
    if data.ndim == 3:
        data = data[..., None]
    if data.ndim != 4 or data.shape[3] not in (1, 3):
        raise SceneError(f"{what}: the grid has {data.shape[-1] if data.ndim == 4 else '?'} channels; Mitsuba "
                         f"evaluates a volume texture of 1 or 3 channels only")
    if not np.isfinite(data).all():
        raise SceneError(f"{what}: {int((~np.isfinite(data)).sum())} grid values are NaN or infinite")
    texels = np.ascontiguousarray(np.repeat(data, 3, axis=3) if data.shape[3] == 1 else data, np.float32)
    to_local = _grid_to_local(mi, grid, what)
    z, y, x = texels.shape[:3]
    rng = np.random.default_rng(2)
    res = np.array([x, y, z])
    q = np.concatenate([rng.uniform(-0.7, 1.7, (48, 3)),
                        (np.stack([rng.integers(-res[a], 2 * res[a], 16) for a in range(3)], 1) + 0.5) / res])
    m = np.vstack([to_local, [0, 0, 0, 1]])
    pw = (q - m[:3, 3]) @ np.linalg.inv(m[:3, :3]).T  # the points in world space
    want = mitsuba_reflectance_at(mi, bsdf, pw)
    ql = pw @ to_local[:, :3].T + to_local[:, 3]
    best = None
    for filt in VOLUME_FILTERS:
        for wrap in (0, 1, 2):  # textures.WRAP_MODES: repeat, mirror, clamp
            err = float(np.abs(volume_lookup(texels, ql, wrap, filt) - want).max())
            if best is None or err < best[0]:
                best = (err, wrap, filt)
    err, wrap, filt = best
    if err > 1e-3 * max(1.0, float(np.abs(want).max())):
        raise SceneError(f"{what}: could not reproduce Mitsuba's gridvolume lookup (off by {err:.3g}); "
                         f"supported: trilinear/nearest, repeat/mirror/clamp")
    return VolumeTexture(texels, wrap, filt, np.eye(3), to_local.astype(np.float64))


def pack_volumes(textures: list) -> tuple[np.ndarray | None, np.ndarray | None]:
    """The Scene's (tex_to_local (T,3,4) float32, tex_depth (T,) int32) of the converter's
    textures: a volume texture's world -> [0,1]^3 map and grid depth Z (zero for the others);
    (None, None) without volume textures."""
    if not any(is_volume(t) for t in textures):
        return None, None
    to_local = np.zeros((len(textures), 3, 4), np.float32)
    depth = np.zeros(len(textures), np.int32)
    for i, t in enumerate(textures):
        if is_volume(t):
            to_local[i] = t.to_local
            depth[i] = t.texels.shape[0]
    return to_local, depth


# -- device side ---------------------------------------------------------------------------
@wp.func
def _voxel(texels: wp.array(dtype=wp.vec3), off: int, res: wp.vec3i, mode: int, x: int, y: int, z: int) -> wp.vec3:
    return texels[off + (wrap_index(z, res[2], mode) * res[1] + wrap_index(y, res[1], mode)) * res[0]
                  + wrap_index(x, res[0], mode)]


@wp.func
def volume_rgb(texels: wp.array(dtype=wp.vec3), info: wp.array(dtype=wp.int32), to_local: wp.array(dtype=wp.float32),
               depth: wp.array(dtype=wp.int32), k: int, p: wp.vec3) -> wp.vec3:
    """Volume texture k of a table (textures.Textures' texels, info, to_local and depth) at the
    world point p (host twin: volume_lookup): p through the grid's world -> [0,1]^3 map, then
    trilinear (filter VOLUME) or nearest (VOLUME_NEAREST)."""
    o = 12 * k
    m = to_local
    q = wp.vec3(m[o] * p[0] + m[o + 1] * p[1] + m[o + 2] * p[2] + m[o + 3],
                m[o + 4] * p[0] + m[o + 5] * p[1] + m[o + 6] * p[2] + m[o + 7],
                m[o + 8] * p[0] + m[o + 9] * p[1] + m[o + 10] * p[2] + m[o + 11])
    off = info[5 * k]
    res = wp.vec3i(info[5 * k + 1], info[5 * k + 2], depth[k])
    mode = info[5 * k + 3]
    if info[5 * k + 4] == 6:  # VOLUME_NEAREST
        return _voxel(texels, off, res, mode, int(wp.floor(q[0] * float(res[0]))),
                      int(wp.floor(q[1] * float(res[1]))), int(wp.floor(q[2] * float(res[2]))))
    px = q[0] * float(res[0]) - 0.5
    py = q[1] * float(res[1]) - 0.5
    pz = q[2] * float(res[2]) - 0.5
    fx0 = wp.floor(px)
    fy0 = wp.floor(py)
    fz0 = wp.floor(pz)
    fx = px - fx0
    fy = py - fy0
    fz = pz - fz0
    x0 = int(fx0)
    y0 = int(fy0)
    z0 = int(fz0)
    t = texels
    c0 = ((_voxel(t, off, res, mode, x0, y0, z0) * (1.0 - fx) + _voxel(t, off, res, mode, x0 + 1, y0, z0) * fx)
          * (1.0 - fy)
          + (_voxel(t, off, res, mode, x0, y0 + 1, z0) * (1.0 - fx)
             + _voxel(t, off, res, mode, x0 + 1, y0 + 1, z0) * fx) * fy)
    c1 = ((_voxel(t, off, res, mode, x0, y0, z0 + 1) * (1.0 - fx)
           + _voxel(t, off, res, mode, x0 + 1, y0, z0 + 1) * fx) * (1.0 - fy)
          + (_voxel(t, off, res, mode, x0, y0 + 1, z0 + 1) * (1.0 - fx)
             + _voxel(t, off, res, mode, x0 + 1, y0 + 1, z0 + 1) * fx) * fy)
    return c0 * (1.0 - fz) + c1 * fz
