"""Built-in scenes, each a Mitsuba scene dict loaded through Mitsuba like any other.

Generated meshes (the glass sphere, the chairs) are written as PLY files to the cache and
referenced from the dict. External meshes (Conference, Sponza, bunny) are looked up on the
search path `PHOTONBENCH_SCENE_PATH` (default: `scenes/` then `../shared/scenes`, relative
to the project root); a missing file gives an error naming the file and its origin.
"""
from __future__ import annotations

import hashlib
import inspect
import os
import re
from pathlib import Path

import numpy as np

from ..camera import look_at
from ..errors import SceneError
from ..mitsuba_util import set_variant
from .convert import scene_from_dict
from .paths import cache_dir

ROOT = Path(__file__).resolve().parents[2]

# Where each external mesh comes from (shown when it is missing).
EXTERNAL = {
    "conference": ("conference/conference.obj",
                   "Greg Ward's Conference Room, from Morgan McGuire's Computer Graphics Archive "
                   "(https://casual-effects.com/data), public domain"),
    "sponza": ("sponza/sponza.obj", "Dabrovic Sponza (Marko Dabrovic), from Morgan McGuire's "
               "Computer Graphics Archive (https://casual-effects.com/data)"),
    "bunny": ("bunny/bunny.ply", "Stanford bunny, Stanford 3D Scanning Repository "
              "(https://graphics.stanford.edu/data/3Dscanrep/), as used by Mitsuba's tests"),
}

CHAIR_TRIANGLES = 1464  # the paper's chair


def search_path() -> list[Path]:
    env = os.environ.get("PHOTONBENCH_SCENE_PATH")
    if env:
        return [Path(p) for p in env.split(os.pathsep) if p]
    return [ROOT / "scenes", ROOT.parent / "shared" / "scenes"]


def find_external(name: str) -> Path:
    rel, origin = EXTERNAL[name]
    for d in search_path():
        p = d / rel
        if p.is_file():
            return p
    where = ", ".join(str(d) for d in search_path())
    raise SceneError(f"scene '{name}' needs {rel}, not found on the scene search path ({where}; "
                     f"set PHOTONBENCH_SCENE_PATH); it comes from: {origin}")


# -- small mesh generators ----------------------------------------------------------------
def write_ply(path: Path, vertices: np.ndarray, faces: np.ndarray, uv: np.ndarray | None = None,
              normals: np.ndarray | None = None):
    """Binary little-endian PLY (float xyz [nx ny nz] [u v], int32 faces), written atomically."""
    from ..cache import atomic_write_bytes
    v = np.ascontiguousarray(vertices, "<f4")
    if normals is not None:
        v = np.ascontiguousarray(np.concatenate([v, np.asarray(normals, "<f4").reshape(-1, 3)], 1))
    if uv is not None:
        v = np.ascontiguousarray(np.concatenate([v, np.asarray(uv, "<f4").reshape(-1, 2)], 1))
    f = np.empty((len(faces), 13), np.uint8)
    f[:, 0] = 3
    f[:, 1:] = np.ascontiguousarray(faces, "<i4").view(np.uint8).reshape(-1, 12)
    head = (f"ply\nformat binary_little_endian 1.0\nelement vertex {len(v)}\n"
            "property float x\nproperty float y\nproperty float z\n"
            + ("property float nx\nproperty float ny\nproperty float nz\n" if normals is not None else "")
            + ("property float u\nproperty float v\n" if uv is not None else "") +
            f"element face {len(faces)}\nproperty list uchar int vertex_indices\nend_header\n")
    atomic_write_bytes(path, head.encode() + v.tobytes() + f.tobytes())


def icosphere(subdiv: int) -> tuple[np.ndarray, np.ndarray]:
    """Unit icosphere: 20 * 4^subdiv triangles, outward winding."""
    t = (1 + 5 ** 0.5) / 2
    v = [(-1, t, 0), (1, t, 0), (-1, -t, 0), (1, -t, 0), (0, -1, t), (0, 1, t), (0, -1, -t), (0, 1, -t),
         (t, 0, -1), (t, 0, 1), (-t, 0, -1), (-t, 0, 1)]
    f = [(0, 11, 5), (0, 5, 1), (0, 1, 7), (0, 7, 10), (0, 10, 11), (1, 5, 9), (5, 11, 4), (11, 10, 2),
         (10, 7, 6), (7, 1, 8), (3, 9, 4), (3, 4, 2), (3, 2, 6), (3, 6, 8), (3, 8, 9), (4, 9, 5),
         (2, 4, 11), (6, 2, 10), (8, 6, 7), (9, 8, 1)]
    verts = np.array(v, np.float64)
    faces = np.array(f, np.int64)
    for _ in range(subdiv):
        e = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
        e.sort(axis=1)
        uniq, inv = np.unique(e, axis=0, return_inverse=True)
        mids = len(verts) + np.arange(len(uniq))
        verts = np.concatenate([verts, (verts[uniq[:, 0]] + verts[uniq[:, 1]]) / 2])
        n = len(faces)
        a, b, c = mids[inv[:n]], mids[inv[n:2 * n]], mids[inv[2 * n:]]
        i0, i1, i2 = faces.T
        faces = np.concatenate([np.stack(x, 1) for x in ((i0, a, c), (i1, b, a), (i2, c, b), (a, b, c))])
    verts /= np.linalg.norm(verts, axis=1, keepdims=True)
    return verts, faces


def box_mesh(lo, hi, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Axis-aligned box with each face cut into an n x n grid: 12 n^2 triangles, outward."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    verts, faces = [], []
    g = np.linspace(0, 1, n + 1)
    uu, vv = np.meshgrid(g, g, indexing="ij")
    for axis in range(3):
        for side in (0, 1):
            a1, a2 = (axis + 1) % 3, (axis + 2) % 3
            p = np.zeros((n + 1, n + 1, 3))
            p[..., axis] = (lo, hi)[side][axis]
            p[..., a1] = lo[a1] + uu * (hi[a1] - lo[a1])
            p[..., a2] = lo[a2] + vv * (hi[a2] - lo[a2])
            base = sum(len(x) for x in verts)
            idx = np.arange((n + 1) ** 2).reshape(n + 1, n + 1) + base
            q0, q1, q2, q3 = idx[:-1, :-1], idx[1:, :-1], idx[1:, 1:], idx[:-1, 1:]
            t = np.concatenate([np.stack([q0, q1, q2], -1).reshape(-1, 3), np.stack([q0, q2, q3], -1).reshape(-1, 3)])
            if side == 0:
                t = t[:, ::-1]
            verts.append(p.reshape(-1, 3))
            faces.append(t)
    return np.concatenate(verts), np.concatenate(faces)


def _tube(p0, p1, radius: float, segments: int, rings: int) -> tuple[np.ndarray, np.ndarray]:
    """Open cylinder from p0 to p1: 2 * segments * rings triangles."""
    p0, p1 = np.asarray(p0, float), np.asarray(p1, float)
    axis = p1 - p0
    a = axis / np.linalg.norm(axis)
    u = np.cross(a, [1, 0, 0] if abs(a[0]) < 0.9 else [0, 1, 0])
    u /= np.linalg.norm(u)
    w = np.cross(a, u)
    ang = np.linspace(0, 2 * np.pi, segments, endpoint=False)
    h = np.linspace(0, 1, rings + 1)
    ring = radius * (np.cos(ang)[:, None] * u + np.sin(ang)[:, None] * w)
    verts = (p0 + h[:, None, None] * axis + ring[None]).reshape(-1, 3)
    i = np.arange(rings)[:, None] * segments
    j = np.arange(segments)[None]
    jn = (j + 1) % segments
    q0, q1, q2, q3 = i + j, i + jn, i + segments + jn, i + segments + j
    faces = np.concatenate([np.stack([q0, q1, q2], -1).reshape(-1, 3), np.stack([q0, q2, q3], -1).reshape(-1, 3)])
    return verts, faces


def chair_mesh() -> tuple[np.ndarray, np.ndarray]:
    """A procedurally generated chair of exactly 1,464 triangles (the paper's count).

    Seat and back are boxes cut 4x4 per face (192 triangles each); four legs and two back
    posts are tubes of 15 segments x 6 rings (180 each): 2*192 + 6*180 = 1464. Units: metres,
    y up, seat 0.45 m high, footprint 0.45 x 0.45.
    """
    parts = [box_mesh([-0.225, 0.42, -0.225], [0.225, 0.47, 0.225], 4),
             box_mesh([-0.225, 0.75, 0.19], [0.225, 0.95, 0.225], 4)]
    for x in (-0.2, 0.2):
        for z in (-0.2, 0.2):
            parts.append(_tube([x, 0.0, z], [x, 0.42, z], 0.018, 15, 6))
        parts.append(_tube([x, 0.47, 0.207], [x, 0.75, 0.207], 0.015, 15, 6))
    verts, faces, base = [], [], 0
    for v, f in parts:
        verts.append(v)
        faces.append(f + base)
        base += len(v)
    v, f = np.concatenate(verts), np.concatenate(faces)
    assert len(f) == CHAIR_TRIANGLES, len(f)
    return v, f


# -- the built-in scene dicts ---------------------------------------------------------------
def _gen_path(stem: str, version_src: str) -> Path:
    h = hashlib.sha256(version_src.encode()).hexdigest()[:12]
    return cache_dir() / "meshes" / f"{stem}-{h}.ply"


def _perspective(origin, target, up, fov, width, height, fov_axis="x"):
    import mitsuba as mi
    return {"type": "perspective", "fov": fov, "fov_axis": fov_axis, "near_clip": 0.01,
            "far_clip": 1e4, "to_world": mi.ScalarTransform4f(look_at(origin, target, up).tolist()),
            "film": {"type": "hdrfilm", "width": width, "height": height, "rfilter": {"type": "box"}},
            "sampler": {"type": "independent", "sample_count": 16}}


def _diffuse(rgb):
    return {"type": "diffuse", "reflectance": {"type": "rgb", "value": list(rgb)}}


def _point(pos, intensity):
    return {"type": "point", "position": list(pos), "intensity": {"type": "rgb", "value": list(intensity)}}


def cornell_box() -> dict:
    import mitsuba as mi
    d = mi.cornell_box()
    d["sensor"]["film"]["rfilter"] = {"type": "box"}  # pixel-box footprint, as our renderer samples
    return d


def cornell_box_point() -> dict:
    """The same box, the area light replaced by a point light just under the ceiling."""
    d = cornell_box()
    del d["light"]
    # Same total power as the area light (Phi = pi * A * L for a Lambertian emitter, and
    # I = Phi / (4 pi) for an isotropic point light).
    area = 0.23 * 0.19 * 4
    radiance = np.array([18.387, 13.9873, 6.75357])
    d["light"] = _point([0.0, 0.9, 0.0], (radiance * np.pi * area / (4 * np.pi)).tolist())
    return d


def cornell_glass() -> dict:
    """Cornell box with the small box replaced by a glass sphere (1,280 triangles), for caustics."""
    v, f = icosphere(3)
    centre, radius = np.array([0.33, -0.62, 0.33]), 0.38
    path = _gen_path("glass-sphere", inspect.getsource(icosphere) + repr((centre, radius)))
    if not path.exists():
        write_ply(path, v * radius + centre, f)
    d = cornell_box()
    del d["small-box"]
    # face_normals: Mitsuba would interpolate normals it computes for the PLY, a smooth sphere
    # whose caustic and highlights differ from the faceted one photonbench renders.
    d["glass-sphere"] = {"type": "ply", "filename": str(path), "face_normals": True,
                         "bsdf": {"type": "dielectric", "int_ior": 1.5, "ext_ior": 1.0}}
    return d


def cornell_chair() -> dict:
    """Cornell box with the boxes replaced by one chair (1,464 triangles): the paper's
    "Cornell box with a chair" of its photon-mapping results."""
    v, f = chair_mesh()
    rot = np.array([[np.cos(0.5), 0, np.sin(0.5)], [0, 1, 0], [-np.sin(0.5), 0, np.cos(0.5)]])
    v = (v * 1.3) @ rot.T + np.array([0.0, -1.0, 0.0])
    path = _gen_path("cornell-chair", inspect.getsource(chair_mesh) + "cornell-chair v1")
    if not path.exists():
        write_ply(path, v, f)
    d = cornell_box()
    del d["small-box"], d["large-box"]
    d["chair"] = {"type": "ply", "filename": str(path), "face_normals": True, "bsdf": {"type": "ref", "id": "white"}}
    return d


def chairs(n: int, width: int = 1024, height: int = 1024) -> dict:
    """n chairs (1,464 triangles each) on a square grid, seen from above at an angle so that
    every chair is visible and the grid fills the screen (the paper's figure 7)."""
    if n < 1:
        raise SceneError("chairs-N needs N >= 1")
    v, f = chair_mesh()
    side = int(np.ceil(np.sqrt(n)))
    spacing = 0.6
    ij = np.stack(np.unravel_index(np.arange(n), (side, side)), 1).astype(float)
    offs = np.zeros((n, 3))
    offs[:, 0] = (ij[:, 1] - (side - 1) / 2) * spacing
    offs[:, 2] = (ij[:, 0] - (side - 1) / 2) * spacing
    path = _gen_path(f"chairs-{n}", inspect.getsource(chair_mesh) + repr((n, spacing)))
    if not path.exists():
        verts = (v[None] + offs[:, None]).reshape(-1, 3)
        faces = (f[None] + (np.arange(n) * len(v))[:, None, None]).reshape(-1, 3)
        write_ply(path, verts, faces)
    extent = side * spacing
    # Look down at 55 degrees from the +z side, far enough for the grid to fill the view.
    dist = extent * 1.05
    target = np.array([0.0, 0.3, 0.0])
    origin = target + dist * np.array([0.0, np.sin(np.radians(55)), np.cos(np.radians(55))])
    return {"type": "scene",
            "integrator": {"type": "path", "max_depth": 8},
            "sensor": _perspective(origin, target, [0, 1, 0], 50.0, width, height),
            "chairs": {"type": "ply", "filename": str(path), "face_normals": True, "bsdf": _diffuse([0.6, 0.5, 0.4])},
            "light": _point(origin + np.array([0, extent, 0]), [extent ** 2 * 2] * 3)}


def conference() -> dict:
    """Conference room (331K triangles, ~cm, scaled to metres), four point lights under the
    ceiling, camera inside the room looking over the table, as in the paper's figure."""
    path = find_external("conference")
    import mitsuba as mi
    s = 0.003
    lights = {f"light{i}": _point([x * s, 560 * s, z * s], [1.5, 1.5, 1.5])
              for i, (x, z) in enumerate([(-500, -600), (-500, 300), (1100, -600), (1100, 300)])}
    return {"type": "scene",
            "integrator": {"type": "path", "max_depth": 8},
            "sensor": _perspective([-900 * s, 420 * s, 500 * s], [600 * s, 150 * s, -400 * s],
                                   [0, 1, 0], 70.0, 1024, 1024),
            "room": {"type": "obj", "filename": str(path), "face_normals": True,
                     "to_world": mi.ScalarTransform4f().scale(s), "bsdf": _diffuse([0.6, 0.6, 0.6])},
            **lights}


def sponza() -> dict:
    path = find_external("sponza")
    return {"type": "scene",
            "integrator": {"type": "path", "max_depth": 8},
            "sensor": _perspective([-12.0, 2.5, 0.0], [10.0, 5.0, 0.0], [0, 1, 0], 70.0, 1024, 1024),
            "atrium": {"type": "obj", "filename": str(path), "face_normals": True,
                       "bsdf": _diffuse([0.6, 0.6, 0.6])},
            "sun": _point([0.0, 12.0, 0.0], [150.0, 140.0, 120.0])}


def bunny() -> dict:
    path = find_external("bunny")
    centre = np.array([-0.017, 0.110, -0.0015])
    return {"type": "scene",
            "integrator": {"type": "path", "max_depth": 8},
            "sensor": _perspective(centre + [0.0, 0.02, 0.33], centre, [0, 1, 0], 40.0, 512, 512),
            "bunny": {"type": "ply", "filename": str(path), "face_normals": True,
                      "bsdf": {"type": "twosided", "bsdf": _diffuse([0.7, 0.7, 0.7])}},
            "key": _point(centre + [0.2, 0.3, 0.3], [0.05, 0.05, 0.05])}


BUILTIN = {"cornell-box": cornell_box, "cornell-box-point": cornell_box_point,
           "cornell-glass": cornell_glass, "cornell-chair": cornell_chair, "conference": conference, "sponza": sponza, "bunny": bunny}
_CHAIRS = re.compile(r"^chairs-(\d+)$")


def names() -> list[str]:
    return list(BUILTIN)


def parametric(spec: str) -> bool:
    return _CHAIRS.match(spec) is not None


def available() -> list[tuple[str, str]]:
    """(name, status) for `harness scenes`: built-ins and the external ones found or missing."""
    out = []
    for n in BUILTIN:
        if n in EXTERNAL:
            try:
                out.append((n, f"external, needs {EXTERNAL[n][0]}: found {find_external(n)}"))
            except SceneError:
                out.append((n, f"external, needs {EXTERNAL[n][0]}: MISSING (not on the scene search "
                               f"path; see PHOTONBENCH_SCENE_PATH)"))
        else:
            out.append((n, "built-in"))
    out.append(("chairs-N", f"built-in: N chairs of {CHAIR_TRIANGLES} triangles on a grid (e.g. chairs-4, chairs-1024)"))
    return out


def cache_key(spec: str) -> str:
    """What a built-in scene's conversion depends on: its generator code and input files."""
    m = _CHAIRS.match(spec)
    src = inspect.getsource(chairs) + inspect.getsource(chair_mesh) if m else inspect.getsource(BUILTIN[spec])
    src += inspect.getsource(cornell_box)
    if spec in EXTERNAL:
        p = find_external(spec)
        st = p.stat()
        src += f"|{p.resolve()}:{st.st_size}:{st.st_mtime_ns}"
    return f"{spec}|{hashlib.sha256(src.encode()).hexdigest()}"


def scene_dict(spec: str) -> dict:
    """The Mitsuba dict of a built-in scene (for the current Mitsuba variant)."""
    m = _CHAIRS.match(spec)
    return chairs(int(m.group(1))) if m else BUILTIN[spec]()


def make(spec: str, tessellation: float | None = None):
    set_variant("scalar_rgb")
    s = scene_from_dict(scene_dict(spec), spec, f"built-in scene '{spec}'", tessellation)
    s.ignored_integrators = []  # ours only carries max_depth: no note on every load
    return s
