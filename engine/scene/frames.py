"""The BSDF's tangent frame, as Mitsuba builds it: what anisotropic roughness turns with.

Mitsuba's shading frame at a surface hit is (s, t, n) with n the shading normal,
s = normalize(dp/du - n (n . dp/du)) and t = n x s (Gram-Schmidt on the shape's dp/du;
PreliminaryIntersection::compute_surface_interaction). dp/du is the shape's own: a mesh's from
its positions and uvs, per triangle (the edge p1 - p0 without uvs, the uvs being then the
barycentrics), an analytic shape's from its parametrisation (a sphere's runs along its
parallels). An isotropic BSDF does not see s; an anisotropic one (alpha_u != alpha_v,
principled's anisotropic) does: its highlight stretches along s or t.

The kernels take engine/sampling.coordinate_system(n) as the frame, which is Mitsuba's only by
chance (a rectangle's uvs run along its axes). A scene with a possibly anisotropic material
(engine/materials.material_kinds' pseudo-kind ANISOTROPIC) keeps each triangle's dp/du
(Scene.tri_dpdu, uploaded as Normals.dpdu) and its kernels are compiled with `frame_funcs(True)`:
the tangent from dp/du at every BSDF frame (eye paths and their visible points, photon
bounces, next-event and final gathering, the bidirectional vertices, the direct-light
renderer). Every other scene's kernels are compiled with `frame_funcs(False)`, the old frame
bit for bit. The frame's z may be flipped to the side the BSDF is seen from (a two-sided BSDF
from the back): Mitsuba then flips z alone, these kernels the frame's z and t (a mirror in t
that no BSDF of Mitsuba's distinguishes: their microfacet distributions are even in t).
Normal and bump maps: Mitsuba builds the perturbed frame's s from dp/du in a mix of local and
world coordinates (normalmap.cpp frame()); here dp/du is projected on the perturbed normal in
world space, which differs only for an anisotropic BSDF under a map.
"""
from __future__ import annotations

import functools
from typing import NamedTuple

import numpy as np
import warp as wp

from ..sampling import coordinate_system, to_local, to_world
from .normals import Normals, uv_partials


class FrameFuncs(NamedTuple):
    """tangent(nm, prim, n) -> s: the frame's first axis at a hit on triangle prim with (unit)
    frame normal n (a zero vector where the kernels take coordinate_system(n)); basis(n, s) ->
    (s, t); local(v, n, s) and world(v, n, s): v into and out of the frame."""
    tangent: object
    basis: object
    local: object
    world: object


@functools.cache
def frame_funcs(anisotropic: bool) -> FrameFuncs:
    """The frame functions of kernels compiled for an anisotropic scene (Mitsuba's dp/du
    frame) or not (coordinate_system of the normal, the tangent argument unused)."""
    if anisotropic:
        @wp.func
        def tangent(nm: Normals, prim: int, n: wp.vec3) -> wp.vec3:
            du = nm.dpdu[2 * prim]
            s = du - n * wp.dot(n, du)
            length = wp.length(s)
            if length > 1.0e-20:
                return s / length
            fs, ft = coordinate_system(n)  # dp/du along n (a degenerate parametrisation)
            return fs

        @wp.func
        def basis(n: wp.vec3, s: wp.vec3):
            return s, wp.cross(n, s)
    else:
        @wp.func
        def tangent(nm: Normals, prim: int, n: wp.vec3) -> wp.vec3:
            return wp.vec3(0.0)

        @wp.func
        def basis(n: wp.vec3, s: wp.vec3):
            return coordinate_system(n)

    @wp.func
    def local(v: wp.vec3, n: wp.vec3, s: wp.vec3) -> wp.vec3:
        fs, ft = basis(n, s)
        return to_local(v, fs, ft, n, 1.0)

    @wp.func
    def world(v: wp.vec3, n: wp.vec3, s: wp.vec3) -> wp.vec3:
        fs, ft = basis(n, s)
        return to_world(v, fs, ft, n, 1.0)

    return FrameFuncs(tangent, basis, local, world)


# -- host side: dp/du per triangle ------------------------------------------------------------
def mesh_partials(shape, pos: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(F,2,3) Mitsuba's dp/du, dp/dv of a mesh's faces (its own face order): from its uvs, or
    the barycentrics where it has none (p1 - p0, p2 - p0)."""
    if shape.has_vertex_texcoords():
        tc = np.array(shape.vertex_texcoords_buffer(), np.float32).reshape(-1, 2)[faces]
    else:
        tc = np.broadcast_to(np.array([[0, 0], [1, 0], [0, 1]], np.float32), (len(faces), 3, 2))
    return uv_partials(pos[faces], tc)


def analytic_partials(mi, shape, tri: np.ndarray) -> np.ndarray:
    """(F,2,3) dp/du, dp/dv of a tessellated analytic shape: Mitsuba's own at the surface point
    nearest each triangle's centroid (a ray from outside along the face normal, both ways)."""
    tri = np.asarray(tri, np.float64)
    c = tri.mean(1)
    fn = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    length = np.linalg.norm(fn, axis=1, keepdims=True)
    fn = np.divide(fn, length, out=np.tile([0.0, 0.0, 1.0], (len(fn), 1)), where=length > 0)
    edge = np.linalg.norm(tri[:, 1] - tri[:, 0], axis=1) + np.linalg.norm(tri[:, 2] - tri[:, 0], axis=1)
    out = uv_partials(tri, np.zeros((len(tri), 3, 2), np.float32))  # the fallback: coordinate_system
    for i in range(len(tri)):
        for sign in (1.0, -1.0):
            o = c[i] + sign * fn[i] * edge[i]
            si = shape.ray_intersect(mi.Ray3f(mi.Point3f(*o), mi.Vector3f(*(-sign * fn[i]))))
            if si.is_valid():
                out[i, 0] = np.array(si.dp_du, np.float32)
                out[i, 1] = np.array(si.dp_dv, np.float32)
                break
    return out
