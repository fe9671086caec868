"""Environment maps (Mitsuba's `envmap`): looked up as Mitsuba does, importance-sampled by luminance.

Lookup (Mitsuba's EnvironmentMapEmitter::eval, scalar_rgb): the direction d towards the
environment in the map's frame, v = to_world^-1 d; u = atan2(v.x, -v.z) / 2 pi,
w = acos(v.y) / pi; then u -= 0.5 / W, both wrapped to [0, 1); texel space x = u W (the
columns wrap), y = w (H - 1) (rows clamp at the last pair); bilinear between the four texels;
times `scale`. The converter reads the texels through `mi.traverse` and checks this lookup
against Mitsuba's own eval at probe directions (a map it cannot reproduce is refused).

Sampling (ours; any density that is positive wherever the map is lights the same image): a
piecewise-constant density over W x H cells of (u, w) in [0, 1)^2, each weighed by the map's
luminance at its centre times sin(theta) (plus a small floor, so that bilinear light between
dark texels is never left unsampled); a cell by its row's marginal and then its column's
conditional CDF, a point uniformly in it; pdf(d) = p_cell W H / (2 pi^2 sin theta). The same
density serves next-event shadow rays (with MIS against BSDF samples in the direct-light
renderer) and the photons the environment emits.
"""
from __future__ import annotations

import weakref

import numpy as np
import warp as wp

from ..errors import SceneError

FLOOR = 1e-3  # of the mean cell weight: the sampling density's floor


# -- host side ----------------------------------------------------------------------------------
def local_uv(v: np.ndarray) -> np.ndarray:
    """(..., 3) directions in the map's frame -> (..., 2) (u, w) before Mitsuba's half-texel shift."""
    u = np.arctan2(v[..., 0], -v[..., 2]) / (2 * np.pi)
    w = np.arccos(np.clip(v[..., 1], -1, 1)) / np.pi
    return np.stack([u - np.floor(u), w - np.floor(w)], -1)


def lookup(texels: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """texels (H,W,3), (u, w) (..., 2) -> (..., 3): Mitsuba's bilinear lookup."""
    h, w = texels.shape[:2]
    u = uv[..., 0] - 0.5 / w
    u = u - np.floor(u)
    x = u * w
    y = (uv[..., 1] - np.floor(uv[..., 1])) * (h - 1)
    x0 = np.minimum(x.astype(np.int64), w - 1)
    y0 = np.minimum(y.astype(np.int64), h - 2)
    fx, fy = (x - x0)[..., None], (y - y0)[..., None]
    x1 = (x0 + 1) % w
    return ((1 - fy) * ((1 - fx) * texels[y0, x0] + fx * texels[y0, x1])
            + fy * ((1 - fx) * texels[y0 + 1, x0] + fx * texels[y0 + 1, x1]))


def sampling_weights(texels: np.ndarray) -> np.ndarray:
    """(H, W) cell weights: luminance at the cell centre times sin(theta), plus the floor."""
    h, w = texels.shape[:2]
    uu, ww = np.meshgrid((np.arange(w) + 0.5) / w, (np.arange(h) + 0.5) / h)
    rgb = lookup(texels.astype(np.float64), np.stack([uu, ww], -1))
    lum = np.maximum(rgb @ np.array([0.2126, 0.7152, 0.0722]), 0.0) * np.sin(np.pi * ww)
    return lum + FLOOR * max(float(lum.mean()), 1e-12)


def convert_envmap(mi, em, where: str) -> tuple[np.ndarray, np.ndarray]:
    """A loaded Mitsuba envmap -> (texels (H,W,3) float32 times its scale, to_world (3,3)),
    checked against Mitsuba's own eval at probe directions."""
    p = mi.traverse(em)
    data = np.array(p["data"], np.float32)
    scale = float(p["scale"])
    m = np.array(mi.ScalarTransform4f(p["to_world"]).matrix, np.float64)[:3, :3]
    if not np.allclose(m.T @ m, np.eye(3), atol=1e-5):
        raise SceneError(f"emitter {where}: only a rotation is supported as an environment map's to_world")
    h = data.shape[0]
    # Mitsuba keeps the map with a wrapped column on each side (3.9: W + 2 columns)
    texels = np.ascontiguousarray(data[:, 1:-1, :3] * scale) if data.shape[1] > 2 else data[..., :3] * scale
    if h < 2 or texels.shape[1] < 1:
        raise SceneError(f"emitter {where}: the environment map is too small ({data.shape[1]}x{h})")
    rng = np.random.default_rng(7)
    d = rng.normal(size=(64, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    ours = lookup(texels.astype(np.float64), local_uv(d @ np.linalg.inv(m).T))
    want = np.array([np.array(em.eval(_si(mi, x))) for x in d], np.float64)
    err = float(np.abs(ours - want).max())
    if err > 1e-4 * max(1.0, float(np.abs(want).max())):
        raise SceneError(f"emitter {where}: could not reproduce Mitsuba's environment-map lookup (off by {err:.3g})")
    return texels.astype(np.float32), m.astype(np.float32)


def _si(mi, d):
    si = mi.SurfaceInteraction3f()
    si.wi = mi.Vector3f(*(-d).tolist())
    return si


# -- device side ----------------------------------------------------------------------------------
@wp.struct
class EnvMap:
    has: int                                # 0: no map (a constant environment, or none)
    w: int
    h: int
    texels: wp.array(dtype=wp.vec3)         # row-major, times the scale
    to_world: wp.mat33
    to_local: wp.mat33
    row_cdf: wp.array(dtype=wp.float32)     # h: marginal CDF of the rows
    col_cdf: wp.array(dtype=wp.float32)     # h * w: each row's conditional CDF
    cell_p: wp.array(dtype=wp.float32)      # h * w: each cell's probability


def upload_envmap(scene, device) -> EnvMap:
    """The scene's map on the device, built once per (scene, device): the direct-light renderer,
    the eye paths and the photon lights share it (its CDFs are host work on every texel)."""
    key = (id(scene), str(device))  # not on the scene itself: it is pickled for the cluster
    if key not in _UPLOADS:
        _UPLOADS[key] = _upload_envmap(scene, device)
        weakref.finalize(scene, _UPLOADS.pop, key, None)
    return _UPLOADS[key]


_UPLOADS: dict = {}


def _upload_envmap(scene, device) -> EnvMap:
    e = EnvMap()
    tex = getattr(scene, "env_map", None)
    e.has = int(tex is not None)
    if tex is None:
        e.w = e.h = 1
        one = np.ones(1, np.float32)
        e.texels = wp.zeros(1, dtype=wp.vec3, device=device)
        e.to_world = e.to_local = wp.mat33(np.eye(3, dtype=np.float32))
        e.row_cdf = e.col_cdf = e.cell_p = wp.array(one, dtype=wp.float32, device=device)
        return e
    h, w = tex.shape[:2]
    e.w, e.h = w, h
    e.texels = wp.array(np.ascontiguousarray(tex.reshape(-1, 3), np.float32), dtype=wp.vec3, device=device)
    m = np.asarray(scene.env_to_world, np.float64)
    e.to_world = wp.mat33(m.astype(np.float32))
    e.to_local = wp.mat33(np.linalg.inv(m).astype(np.float32))
    wgt = sampling_weights(tex)
    rows = wgt.sum(1)
    row_cdf = np.cumsum(rows) / rows.sum()
    col_cdf = np.cumsum(wgt, 1) / rows[:, None]
    row_cdf[-1] = 1.0
    col_cdf[:, -1] = 1.0
    e.row_cdf = wp.array(row_cdf.astype(np.float32), dtype=wp.float32, device=device)
    e.col_cdf = wp.array(col_cdf.reshape(-1).astype(np.float32), dtype=wp.float32, device=device)
    e.cell_p = wp.array((wgt / wgt.sum()).reshape(-1).astype(np.float32), dtype=wp.float32, device=device)
    return e


def envmap_power(scene) -> np.ndarray:
    """RGB integral of the map's radiance over the sphere (W / m^2 / sr * sr), for choosing
    the environment among the photon lights."""
    tex = scene.env_map.astype(np.float64)
    h, w = tex.shape[:2]
    nu, nw = 2 * w, 2 * h  # the midpoint rule at twice the map's resolution: O(texels), not O(max side^2)
    uu, ww = np.meshgrid((np.arange(nu) + 0.5) / nu, (np.arange(nw) + 0.5) / nw)
    rgb = lookup(tex, np.stack([uu, ww], -1))
    d_omega = (2 * np.pi / nu) * (np.pi / nw) * np.sin(np.pi * ww)
    return (rgb * d_omega[..., None]).sum((0, 1))


@wp.func
def _find(cdf: wp.array(dtype=wp.float32), first: int, n: int, u: float) -> int:
    lo = int(0)
    hi = n - 1
    while lo < hi:
        mid = (lo + hi) // 2
        if cdf[first + mid] < u:
            lo = mid + 1
        else:
            hi = mid
    return lo


@wp.func
def envmap_eval(e: EnvMap, d: wp.vec3) -> wp.vec3:
    """Radiance arriving from direction d (world, pointing towards the environment)."""
    v = e.to_local * d
    u = wp.atan2(v[0], -v[2]) / (2.0 * wp.pi)
    ww = wp.acos(wp.clamp(v[1], -1.0, 1.0)) / wp.pi
    u = u - 0.5 / float(e.w)
    u = u - wp.floor(u)
    ww = ww - wp.floor(ww)
    x = u * float(e.w)
    y = ww * float(e.h - 1)
    x0 = wp.min(int(x), e.w - 1)
    y0 = wp.min(int(y), e.h - 2)
    fx = x - float(x0)
    fy = y - float(y0)
    x1 = (x0 + 1) % e.w
    r0 = y0 * e.w
    r1 = r0 + e.w
    return ((e.texels[r0 + x0] * (1.0 - fx) + e.texels[r0 + x1] * fx) * (1.0 - fy)
            + (e.texels[r1 + x0] * (1.0 - fx) + e.texels[r1 + x1] * fx) * fy)


@wp.func
def envmap_sample(e: EnvMap, u1: float, u2: float):
    """(direction towards the environment, its solid-angle pdf) from uniforms in [0, 1)^2."""
    j = _find(e.row_cdf, 0, e.h, u1)
    lo = float(0.0)
    if j > 0:
        lo = e.row_cdf[j - 1]
    su = wp.clamp((u1 - lo) / wp.max(e.row_cdf[j] - lo, 1.0e-12), 0.0, 0.99999994)
    i = _find(e.col_cdf, j * e.w, e.w, u2)
    clo = float(0.0)
    if i > 0:
        clo = e.col_cdf[j * e.w + i - 1]
    sv = wp.clamp((u2 - clo) / wp.max(e.col_cdf[j * e.w + i] - clo, 1.0e-12), 0.0, 0.99999994)
    u = (float(i) + sv) / float(e.w)
    ww = (float(j) + su) / float(e.h)
    theta = ww * wp.pi
    phi = u * 2.0 * wp.pi
    st = wp.sin(theta)
    v = wp.vec3(st * wp.sin(phi), wp.cos(theta), -st * wp.cos(phi))
    pdf = float(0.0)
    if st > 0.0:
        pdf = e.cell_p[j * e.w + i] * float(e.w * e.h) / (2.0 * wp.pi * wp.pi * st)
    return wp.normalize(e.to_world * v), pdf


@wp.func
def envmap_pdf(e: EnvMap, d: wp.vec3) -> float:
    """envmap_sample's solid-angle density of direction d."""
    v = wp.normalize(e.to_local * d)
    st = wp.sqrt(v[0] * v[0] + v[2] * v[2])
    if st <= 0.0:
        return 0.0
    u = wp.atan2(v[0], -v[2]) / (2.0 * wp.pi)
    u = u - wp.floor(u)
    ww = wp.acos(wp.clamp(v[1], -1.0, 1.0)) / wp.pi
    i = wp.min(int(u * float(e.w)), e.w - 1)
    j = wp.min(int(ww * float(e.h)), e.h - 1)
    return e.cell_p[j * e.w + i] * float(e.w * e.h) / (2.0 * wp.pi * wp.pi * st)


@wp.func
def env_radiance(e: EnvMap, env: wp.vec3, d: wp.vec3) -> wp.vec3:
    """What a ray leaving the scene along d sees: the constant environment env, or the map."""
    if e.has != 0:
        return envmap_eval(e, d)
    return env
