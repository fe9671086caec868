"""Analytic Mitsuba shapes (sphere, disk, cylinder) as world-space triangles, to a stated accuracy.

Each shape is read in Mitsuba's own terms: its `to_world` (from `mi.traverse`, scalar_rgb)
maps a canonical shape (unit sphere at the origin; unit disk in z = 0 facing +z; open
cylinder of radius 1 from z = 0 to z = 1, facing outwards) into the world, and
`has_flipped_normals()` turns it inside out. The triangles are inscribed (every vertex lies on
the true surface) and wound so that their geometric normal is Mitsuba's normal, so one-sided
BSDFs, dielectric interiors and area emitters face the same way as in Mitsuba.

Accuracy: `tol` is the largest distance, in world units, between a point of a triangle and
the true surface. The tessellation is the coarsest of its family that meets it:
* sphere: a geodesic icosphere of frequency n (20 n^2 triangles); for an inscribed triangle
  with unit normal m the farthest point from the sphere is at most 1 - |m . v0| (the plane's
  distance from the centre), measured over all triangles, times the radius;
* disk, cylinder: N segments around the rim; an inscribed polygon is at most 1 - cos(pi/N)
  from the circle, times the largest radial scale of `to_world` (a cylinder is exact along
  its axis, one ring of quads).
The scene-level default is `DEFAULT_REL` of the scene's bounding-box diagonal (the
`--tessellation REL` option, or `PHOTONBENCH_TESSELLATION`).
"""
from __future__ import annotations

import math
import os

import numpy as np

from ..errors import SceneError

DEFAULT_REL = 1e-3           # max distance from the true surface / scene bounding-box diagonal
ENV = "PHOTONBENCH_TESSELLATION"
MAX_TRIANGLES = 4_000_000    # per shape; a finer request is refused rather than run out of memory
SHAPES = ("Sphere", "Disk", "Cylinder")


def default_rel() -> float:
    """The relative accuracy to use when none is given: $PHOTONBENCH_TESSELLATION or DEFAULT_REL."""
    v = os.environ.get(ENV)
    return check_rel(float(v) if v else DEFAULT_REL, ENV)


def check_rel(rel: float, what: str = "--tessellation") -> float:
    rel = float(rel)
    if not (0 < rel < 1) or not math.isfinite(rel):
        raise SceneError(f"{what}: relative tessellation accuracy must be in (0, 1), got {rel}")
    return rel


# -- canonical shapes ---------------------------------------------------------------------
_ICOSA_V = None


def _icosahedron() -> tuple[np.ndarray, np.ndarray]:
    t = (1 + 5 ** 0.5) / 2
    v = np.array([(-1, t, 0), (1, t, 0), (-1, -t, 0), (1, -t, 0), (0, -1, t), (0, 1, t), (0, -1, -t),
                  (0, 1, -t), (t, 0, -1), (t, 0, 1), (-t, 0, -1), (-t, 0, 1)], np.float64)
    f = np.array([(0, 11, 5), (0, 5, 1), (0, 1, 7), (0, 7, 10), (0, 10, 11), (1, 5, 9), (5, 11, 4),
                  (11, 10, 2), (10, 7, 6), (7, 1, 8), (3, 9, 4), (3, 4, 2), (3, 2, 6), (3, 6, 8),
                  (3, 8, 9), (4, 9, 5), (2, 4, 11), (6, 2, 10), (8, 6, 7), (9, 8, 1)], np.int64)
    return v / np.linalg.norm(v, axis=1, keepdims=True), f


def geodesic_sphere(n: int) -> tuple[np.ndarray, np.ndarray]:
    """Unit sphere: each icosahedron face cut into an n x n triangular grid and projected;
    (vertices, faces) with 20 n^2 outward-wound faces and shared (watertight) vertices."""
    v, f = _icosahedron()
    ii, jj = np.meshgrid(np.arange(n + 1), np.arange(n + 1), indexing="ij")
    keep = ii + jj <= n
    ii, jj = ii[keep], jj[keep]
    index = -np.ones((n + 1, n + 1), np.int64)
    index[ii, jj] = np.arange(len(ii))
    # Grid triangles of one face, in (i, j) barycentric steps: "up" and "down" ones.
    ui, uj = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
    up = ui + uj <= n - 1
    dn = ui + uj <= n - 2
    tris = np.concatenate([
        np.stack([index[ui[up], uj[up]], index[ui[up] + 1, uj[up]], index[ui[up], uj[up] + 1]], 1),
        np.stack([index[ui[dn] + 1, uj[dn]], index[ui[dn] + 1, uj[dn] + 1], index[ui[dn], uj[dn] + 1]], 1)])
    a, b, c = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    pts = (a[:, None] + (b - a)[:, None] * (ii / n)[None, :, None] + (c - a)[:, None] * (jj / n)[None, :, None])
    pts = pts.reshape(-1, 3)
    faces = (tris[None] + (np.arange(len(f)) * len(ii))[:, None, None]).reshape(-1, 3)
    # Points on shared icosahedron edges are computed once per face, with other rounding:
    # merge them so that neighbouring faces share bit-identical vertices (no cracks).
    key = np.round(pts * (1 << 30)).astype(np.int64)
    _, first, inv = np.unique(key, axis=0, return_index=True, return_inverse=True)
    verts = pts[first]
    verts /= np.linalg.norm(verts, axis=1, keepdims=True)
    return verts, inv.reshape(-1)[faces]


def sphere_error(verts: np.ndarray, faces: np.ndarray) -> float:
    """Upper bound on the distance of a triangle point from the unit sphere: max 1 - |m . v0|."""
    p0, p1, p2 = verts[faces[:, 0]], verts[faces[:, 1]], verts[faces[:, 2]]
    m = np.cross(p1 - p0, p2 - p0)
    m /= np.linalg.norm(m, axis=1, keepdims=True)
    return float((1 - np.abs((m * p0).sum(1))).max())


def unit_disk(segments: int) -> tuple[np.ndarray, np.ndarray]:
    """Unit disk in z = 0, a fan of `segments` triangles around the centre, facing +z."""
    ang = 2 * np.pi * np.arange(segments) / segments
    verts = np.concatenate([[[0.0, 0.0, 0.0]], np.stack([np.cos(ang), np.sin(ang), np.zeros(segments)], 1)])
    i = np.arange(segments)
    return verts, np.stack([np.zeros(segments, np.int64), 1 + i, 1 + (i + 1) % segments], 1)


def unit_cylinder(segments: int) -> tuple[np.ndarray, np.ndarray]:
    """Open cylinder of radius 1 from z = 0 to z = 1, 2 * segments triangles, facing outwards."""
    ang = 2 * np.pi * np.arange(segments) / segments
    ring = np.stack([np.cos(ang), np.sin(ang)], 1)
    verts = np.concatenate([np.c_[ring, np.zeros(segments)], np.c_[ring, np.ones(segments)]])
    i = np.arange(segments)
    j = (i + 1) % segments
    return verts, np.concatenate([np.stack([i, j, segments + j], 1), np.stack([i, segments + j, segments + i], 1)])


def rim_segments(tol_unit: float) -> int:
    """Fewest segments (>= 8) whose inscribed polygon is within tol_unit of the unit circle."""
    if tol_unit >= 1:
        return 8
    return max(8, math.ceil(math.pi / math.acos(1 - tol_unit) - 1e-9))


# -- one Mitsuba shape --------------------------------------------------------------------
def _to_world(mi, shape) -> np.ndarray:
    return np.array(mi.ScalarTransform4f(mi.traverse(shape)["to_world"]).matrix, np.float64)


def tessellate_shape(mi, shape, tol: float, where: str) -> tuple[np.ndarray, dict, np.ndarray | None]:
    """Mitsuba Sphere / Disk / Cylinder -> (world triangles (N,3,3) float64, info, corner
    normals (N,3,3) or None) with every triangle point within `tol` (world units) of the true
    surface; info has the shape's kind, triangle count, tessellation parameter and the error
    bound. The corner normals are Mitsuba's analytic normal at each vertex (sphere, cylinder:
    Mitsuba shades the true surface, so the triangles shade smooth; a disk is flat: None)."""
    kind = shape.class_name()
    if kind not in SHAPES:
        raise SceneError(f"unsupported plugin: shape {where}; supported: meshes (obj, ply, cube, "
                         f"rectangle, serialized) and {', '.join(s.lower() for s in SHAPES)} (tessellated)")
    m = _to_world(mi, shape)
    lin = m[:3, :3]
    if kind == "Sphere":
        scale = float(np.linalg.svd(lin, compute_uv=False).max())
        tol_unit = tol / scale
        n = max(1, math.floor(math.sqrt(0.28 / tol_unit)))  # measured: error ~ 0.29 / n^2
        while True:
            if 20 * n * n > MAX_TRIANGLES:
                raise SceneError(f"shape {where}: tessellation to {tol:.3g} needs more than "
                                 f"{MAX_TRIANGLES:,} triangles; ask for less accuracy (--tessellation)")
            verts, faces = geodesic_sphere(n)
            err = sphere_error(verts, faces)
            if err <= tol_unit:
                break
            n += 1
        param = {"frequency": n}
    else:
        scale = float(np.linalg.svd(lin[:, :2], compute_uv=False).max())  # radial scale
        tol_unit = tol / scale
        segs = rim_segments(tol_unit)
        if segs * 2 > MAX_TRIANGLES:
            raise SceneError(f"shape {where}: tessellation to {tol:.3g} needs more than "
                             f"{MAX_TRIANGLES:,} triangles; ask for less accuracy (--tessellation)")
        verts, faces = (unit_disk if kind == "Disk" else unit_cylinder)(segs)
        err = 1 - math.cos(math.pi / segs)
        param = {"segments": segs}
    # A mirroring to_world flips a mesh's winding but not Mitsuba's analytic normal.
    if (np.linalg.det(lin) < 0) != bool(shape.has_flipped_normals()):
        faces = faces[:, ::-1]
    world = verts @ lin.T + m[:3, 3]
    info = {"kind": kind.lower(), "triangles": int(len(faces)), **param,
            "max_error": float(err * scale), "tolerance": float(tol)}
    normals = None
    if kind != "Disk":
        # outward canonical normals (sphere: the vertex; cylinder: radial) by the inverse transpose
        canon = verts.copy() if kind == "Sphere" else np.c_[verts[:, :2], np.zeros(len(verts))]
        nw = canon @ np.linalg.inv(lin)
        nw /= np.linalg.norm(nw, axis=1, keepdims=True)
        normals = (-nw if shape.has_flipped_normals() else nw)[faces]
    return world[faces], info, normals
