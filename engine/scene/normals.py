"""Shading normals: a mesh's vertex normals interpolated at the hit, as Mitsuba 3 shades.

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
A scene whose meshes all shade with face normals uploads none (`has` 0): the kernels then take
the geometric normal, bit for bit as before.
"""
from __future__ import annotations

import numpy as np
import warp as wp

# Vertex normals within this angle of every face's own are flat shading: the shape needs none.
FLAT_NORMAL_DEG = 0.05  # (float32 normals of a flat face are off by ~1e-7)


@wp.struct
class Normals:
    has: int                       # 0: every triangle shades with its face normal
    n: wp.array(dtype=wp.vec3)     # 3 per triangle: its corners' vertex normals (unit)


def upload_normals(scene, device) -> Normals:
    s = Normals()
    tn = getattr(scene, "tri_normals", None)
    s.has = int(tn is not None)
    data = tn.reshape(-1, 3) if tn is not None else np.zeros((1, 3), np.float32)
    s.n = wp.array(np.ascontiguousarray(data, np.float32), dtype=wp.vec3, device=device)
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


@wp.func
def barycentrics(a: wp.vec3, b: wp.vec3, c: wp.vec3, p: wp.vec3) -> wp.vec2:
    """(b1, b2) of point p on triangle (a, b, c): p = a (1 - b1 - b2) + b b1 + c b2 (the hit
    point lies on the triangle up to rounding)."""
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
def shading_normal(nm: Normals, prim: int, a: wp.vec3, b: wp.vec3, c: wp.vec3, p: wp.vec3, ng: wp.vec3) -> wp.vec3:
    """The shading normal at point p of triangle prim (vertices a, b, c; geometric normal ng):
    its vertex normals interpolated and normalised, or ng where the scene has none."""
    if nm.has == 0:
        return ng
    w = barycentrics(a, b, c, p)
    n = (nm.n[3 * prim] * (1.0 - w[0] - w[1]) + nm.n[3 * prim + 1] * w[0] + nm.n[3 * prim + 2] * w[1])
    length = wp.length(n)
    if length > 0.0:
        return n / length
    return ng


@wp.func
def offset_origin(p: wp.vec3, n: wp.vec3, d: wp.vec3, eps: float) -> wp.vec3:
    """Push a new ray's origin off the surface along the geometric normal n, to the side the
    ray leaves on (Mitsuba's spawn_ray)."""
    if wp.dot(n, d) < 0.0:
        return p - n * eps
    return p + n * eps
