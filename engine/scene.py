"""Scenes: loaded by Mitsuba itself (scalar_rgb, shapes kept separate), converted to numpy.

A `Scene` is plain arrays: world-space triangles, a material per triangle, materials,
emitters and the camera. Analytic spheres, disks and cylinders become triangles to a stated
accuracy (engine/tessellate.py; an emitting one becomes an area light on its triangles);
diffuse reflectance may be a bitmap texture (engine/textures.py); a `constant` emitter is the
environment. The conversion refuses what the renderer cannot reproduce (other analytic
shapes and textures, rough BSDFs, environment maps) with a message that names the plugin,
its id and the file.
"""
from __future__ import annotations

import functools
import hashlib
import logging
import os
import runpy
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .camera import Camera
from .errors import SceneError
from .mitsuba_util import set_variant

log = logging.getLogger("photonbench")

# Material kinds as the kernels see them.
DIFFUSE, MIRROR, DIELECTRIC = 0, 1, 2
MATERIAL_KINDS = {"SmoothDiffuse": DIFFUSE, "SmoothConductor": MIRROR, "SmoothDielectric": DIELECTRIC}

CONVERTER_VERSION = "4"  # bump when the conversion changes, to invalidate caches


@dataclass
class Materials:
    kind: np.ndarray         # int32 (M,)   DIFFUSE / MIRROR / DIELECTRIC
    albedo: np.ndarray       # float32 (M,3) diffuse reflectance or specular reflectance
    eta: np.ndarray          # float32 (M,3) dielectric: int_ior/ext_ior (all channels); conductor: eta
    k: np.ndarray            # float32 (M,3) conductor extinction (0 otherwise)
    twosided: np.ndarray     # bool (M,)
    names: list = field(default_factory=list)
    tex: np.ndarray | None = None  # int32 (M,) bitmap texture of the diffuse albedo, -1: none


@dataclass
class Scene:
    name: str
    source: str
    v0: np.ndarray            # float32 (N,3)
    v1: np.ndarray
    v2: np.ndarray
    tri_material: np.ndarray  # int32 (N,)
    tri_shape: np.ndarray     # int32 (N,)
    tri_emission: np.ndarray  # float32 (N,3) area-light radiance (0 where not emitting)
    materials: Materials
    point_pos: np.ndarray     # float32 (P,3)
    point_intensity: np.ndarray  # float32 (P,3) radiant intensity (W/sr)
    camera: Camera
    shape_names: list
    max_depth: int = 8
    dropped_degenerate: int = 0
    # Analytic shapes made triangles: {"rel", "tolerance", "shapes": [{"name", "kind",
    # "triangles", "max_error", ...}]} (engine/tessellate.py); None when there were none.
    tessellation: dict | None = None
    # Bitmap textures (engine/textures.py); None when no material has one.
    tri_uv: np.ndarray | None = None     # float32 (N,3,2) per-vertex texture coordinates
    tex_data: np.ndarray | None = None   # float32 (K,3) every texture's linear texels, back to back
    tex_info: np.ndarray | None = None   # int32 (T,5) offset, width, height, wrap, filter
    tex_to_uv: np.ndarray | None = None  # float32 (T,2,3) rows 0 and 1 of the uv transform
    env_radiance: np.ndarray | None = None  # float32 (3,) `constant` environment emitter; None: none

    @property
    def num_triangles(self) -> int:
        return int(self.v0.shape[0])

    @functools.cached_property
    def bounds(self) -> np.ndarray:
        """(min, max) corners; cached (per frame it would cost ~0.1 s on Conference)."""
        lo = np.minimum(np.minimum(self.v0.min(0), self.v1.min(0)), self.v2.min(0))
        hi = np.maximum(np.maximum(self.v0.max(0), self.v1.max(0)), self.v2.max(0))
        return np.stack([lo, hi])

    def geometry_hash(self) -> str:
        """Content hash of the triangles: the key of the kd-tree cache."""
        h = hashlib.sha256()
        for a in (self.v0, self.v1, self.v2):
            h.update(np.ascontiguousarray(a, np.float32).tobytes())
        return h.hexdigest()[:20]

    def content_hash(self) -> str:
        """Hash of everything the renderer reads (geometry, materials, lights, camera)."""
        h = hashlib.sha256(self.geometry_hash().encode())
        for a in (self.tri_material, self.tri_emission, self.materials.kind, self.materials.albedo,
                  self.materials.eta, self.materials.k, self.materials.twosided, self.point_pos,
                  self.point_intensity, self.camera.to_world):
            h.update(np.ascontiguousarray(a).tobytes())
        for a in (self.materials.tex, self.tri_uv, self.tex_data, self.tex_info, self.tex_to_uv, self.env_radiance):
            if a is not None:
                h.update(np.ascontiguousarray(a).tobytes())
        h.update(repr((self.camera.x_fov, self.camera.width, self.camera.height, self.max_depth)).encode())
        return h.hexdigest()[:20]

    def with_resolution(self, width: int | None, height: int | None) -> "Scene":
        import copy
        s = copy.copy(self)
        cam = copy.copy(self.camera)
        cam.width = int(cam.width if width is None else width)
        cam.height = int(cam.height if height is None else height)
        s.camera = cam
        return s

    @classmethod
    def from_triangles(cls, tris: np.ndarray, name: str = "triangles", albedo=(0.5, 0.5, 0.5)) -> "Scene":
        """A diffuse scene straight from triangles (N,3,3), for tests and synthetic benchmarks;
        the camera looks at the scene from +z."""
        from .camera import look_at
        tris = np.asarray(tris, np.float32)
        n = len(tris)
        lo, hi = tris.reshape(-1, 3).min(0), tris.reshape(-1, 3).max(0)
        c, r = (lo + hi) / 2, float(np.linalg.norm(hi - lo)) / 2 + 1e-6
        mats = Materials(np.zeros(1, np.int32), np.array([albedo], np.float32), np.ones((1, 3), np.float32),
                         np.zeros((1, 3), np.float32), np.zeros(1, bool), ["diffuse"])
        cam = Camera(look_at(c + [0, 0, 3 * r], c, [0, 1, 0]), 40.0, 32, 32)
        return cls(name, name, tris[:, 0].copy(), tris[:, 1].copy(), tris[:, 2].copy(), np.zeros(n, np.int32),
                   np.zeros(n, np.int32), np.zeros((n, 3), np.float32), mats,
                   (c + [0, 2 * r, 0]).astype(np.float32)[None], np.ones((1, 3), np.float32), cam, [name])

    # -- on-disk cache -------------------------------------------------------------
    def save(self, path: Path):
        m = self.materials
        arrays = dict(v0=self.v0, v1=self.v1, v2=self.v2, tri_material=self.tri_material,
                      tri_shape=self.tri_shape, tri_emission=self.tri_emission,
                      mat_kind=m.kind, mat_albedo=m.albedo, mat_eta=m.eta, mat_k=m.k,
                      mat_twosided=m.twosided, point_pos=self.point_pos,
                      point_intensity=self.point_intensity, cam_to_world=self.camera.to_world)
        for k, a in (("mat_tex", m.tex), ("tri_uv", self.tri_uv), ("tex_data", self.tex_data),
                     ("tex_info", self.tex_info), ("tex_to_uv", self.tex_to_uv), ("env_radiance", self.env_radiance)):
            if a is not None:
                arrays[k] = a
        meta = dict(name=self.name, source=self.source, shape_names=self.shape_names,
                    mat_names=m.names, max_depth=self.max_depth,
                    dropped_degenerate=self.dropped_degenerate, tessellation=self.tessellation,
                    cam=[self.camera.x_fov, self.camera.width, self.camera.height,
                         self.camera.near_clip, self.camera.far_clip])
        import json
        from .cache import atomic_save_npz
        atomic_save_npz(path, meta=np.array(json.dumps(meta)), **arrays)

    @classmethod
    def load(cls, path: Path) -> "Scene":
        import json
        z = np.load(path, allow_pickle=False)
        meta = json.loads(str(z["meta"]))
        x_fov, w, h, near, far = meta["cam"]
        opt = {k: (z[k] if k in z.files else None)
               for k in ("mat_tex", "tri_uv", "tex_data", "tex_info", "tex_to_uv", "env_radiance")}
        mats = Materials(z["mat_kind"], z["mat_albedo"], z["mat_eta"], z["mat_k"], z["mat_twosided"],
                         meta["mat_names"], opt["mat_tex"])
        return cls(meta["name"], meta["source"], z["v0"], z["v1"], z["v2"], z["tri_material"],
                   z["tri_shape"], z["tri_emission"], mats, z["point_pos"], z["point_intensity"],
                   Camera(z["cam_to_world"], x_fov, int(w), int(h), near, far), meta["shape_names"],
                   meta["max_depth"], meta["dropped_degenerate"], meta.get("tessellation"),
                   opt["tri_uv"], opt["tex_data"], opt["tex_info"], opt["tex_to_uv"], opt["env_radiance"])


# -- conversion from a loaded Mitsuba scene --------------------------------------------
def _color(params, key: str, what: str) -> np.ndarray:
    if key not in params:
        raise SceneError(f"{what}: only constant colours and (on diffuse) bitmap textures are "
                         f"supported (no '{key}'; other textures are not supported)")
    v = np.array(params[key], dtype=np.float32).reshape(-1)
    return np.broadcast_to(v, (3,)).astype(np.float32) if v.size in (1, 3) else v[:3]


def _where(obj, source: str) -> str:
    return f"{obj.class_name()} (id '{obj.id()}') in {source}"


def _convert_bsdf(mi, bsdf, source: str):
    """-> (kind, albedo, eta, k, twosided, texture or None) or SceneError naming the plugin;
    texture: (texels, wrap, filter, to_uv) of a diffuse bitmap reflectance (engine/textures.py)."""
    twosided = False
    name = bsdf.class_name()
    params = mi.traverse(bsdf)
    prefix = ""
    if name == "TwoSidedBRDF":
        twosided = True
        keys = list(params.keys())
        inner = {k.split(".", 1)[0] for k in keys}
        if inner - {"brdf_0"}:
            raise SceneError(f"unsupported plugin: twosided with two different BSDFs, {_where(bsdf, source)}")
        prefix = "brdf_0."
        name = str(bsdf).split("brdf[0] = ")[-1].split("[", 1)[0].strip() if "brdf[0]" in str(bsdf) else "SmoothDiffuse"
    kind = MATERIAL_KINDS.get(name)
    if kind is None:
        raise SceneError(f"unsupported plugin: BSDF {_where(bsdf, source)}; supported: diffuse, "
                         f"conductor (smooth), dielectric (smooth), twosided")
    what = f"BSDF {_where(bsdf, source)}"
    one, zero = np.ones(3, np.float32), np.zeros(3, np.float32)
    if kind == DIFFUSE:
        if prefix + "reflectance.data" in params:
            from .textures import convert_bitmap
            tex = convert_bitmap(mi, bsdf, params, prefix, _where(bsdf, source))
            return kind, tex[0].reshape(-1, 3).mean(0), one, zero, twosided, tex
        return kind, _color(params, prefix + "reflectance.value", what), one, zero, twosided, None
    if kind == MIRROR:
        return (kind, _color(params, prefix + "specular_reflectance.value", what),
                _color(params, prefix + "eta.value", what), _color(params, prefix + "k.value", what), twosided,
                None)
    eta = float(params[prefix + "eta"])
    return kind, one, np.full(3, eta, np.float32), zero, twosided, None


# Interpolated normals more than this far from a face's own are "smooth shading" (flat meshes
# written with vertex normals stay quiet).
SMOOTH_NORMAL_DEG = 1.0


def _warn_smooth_normals(shape, source: str, tri: np.ndarray, faces: np.ndarray):
    """photonbench shades with face normals; Mitsuba interpolates a mesh's vertex normals (its
    own, or ones it computes when face_normals is false). Say so where the two differ."""
    vn = np.array(shape.vertex_normals_buffer(), dtype=np.float64).reshape(-1, 3)
    fn = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    length = np.linalg.norm(fn, axis=1)
    ok = length > 0
    cos = np.abs(np.einsum("fj,fkj->fk", fn[ok] / length[ok, None], vn[faces[ok]]))
    worst = float(np.degrees(np.arccos(np.clip(cos.min(), -1.0, 1.0)))) if cos.size else 0.0
    if worst > SMOOTH_NORMAL_DEG:
        log.warning("shape %s: Mitsuba interpolates its vertex normals (up to %.1f degrees from the "
                    "faces) where photonbench shades with face normals, so the two renderers differ on "
                    "it; give the shape face_normals=true to compare like with like",
                    _where(shape, source), worst)


def convert_mitsuba_scene(mi, scene, name: str, source: str, max_depth: int = 8,
                          tessellation: float | None = None) -> Scene:
    """Mitsuba scene (scalar variant) -> Scene of numpy arrays; analytic shapes are tessellated
    to `tessellation` (relative to the bounding-box diagonal; default: tessellate.default_rel())."""
    from . import tessellate
    t0 = time.perf_counter()
    vs, mats_of_tri, shape_of_tri, emis = [], [], [], []
    mat_index: dict[int, int] = {}
    kinds, albedos, etas, ks, twos, mat_names, shape_names = [], [], [], [], [], [], []
    mat_tex, textures, uvs = [], [], []
    rel = tessellate.default_rel() if tessellation is None else tessellate.check_rel(tessellation)
    bb = scene.bbox()
    diag = float(np.linalg.norm(np.array(bb.max, np.float64) - np.array(bb.min, np.float64)))
    tess = {"rel": rel, "tolerance": rel * diag, "shapes": []}
    for si, shape in enumerate(scene.shapes()):
        bsdf = shape.bsdf()
        key = id(bsdf)  # BSDFs shared by reference become one material
        if key not in mat_index:
            kind, alb, eta, k, two, tex = _convert_bsdf(mi, bsdf, source)
            mat_index[key] = len(kinds)
            kinds.append(kind); albedos.append(alb); etas.append(eta); ks.append(k); twos.append(two)
            mat_names.append(bsdf.id() or f"bsdf{len(kinds)}")
            mat_tex.append(-1 if tex is None else len(textures))
            if tex is not None:
                textures.append(tex)
        textured = mat_tex[mat_index[key]] >= 0
        if shape.is_mesh():
            pos = np.array(shape.vertex_positions_buffer(), dtype=np.float64).reshape(-1, 3)
            faces = np.array(shape.faces_buffer(), dtype=np.int64).reshape(-1, 3)
            if faces.size == 0:
                continue
            if not np.isfinite(pos).all():
                bad = int((~np.isfinite(pos)).any(1).sum())
                raise SceneError(f"shape {_where(shape, source)}: {bad} vertices are NaN or infinite")
            tri = pos[faces]
            if shape.has_vertex_normals():
                _warn_smooth_normals(shape, source, tri, faces)
            if textured and not shape.has_vertex_texcoords():
                raise SceneError(f"shape {_where(shape, source)}: its BSDF has a bitmap texture but the "
                                 f"mesh has no texture coordinates")
            uv = (np.array(shape.vertex_texcoords_buffer(), np.float32).reshape(-1, 2)[faces]
                  if textured else np.zeros((len(faces), 3, 2), np.float32))
        else:
            if textured:
                raise SceneError(f"shape {_where(shape, source)}: bitmap textures on analytic shapes "
                                 f"are not supported (only on meshes with texture coordinates)")
            tri, info = tessellate.tessellate_shape(mi, shape, tess["tolerance"], _where(shape, source))
            tess["shapes"].append({"name": shape.id(), **info})
            log.info("%s: %s '%s' tessellated into %d triangles, max distance from the surface "
                     "%.3g <= %.3g (%.3g of the scene diagonal)", name, info["kind"], shape.id(),
                     info["triangles"], info["max_error"], tess["tolerance"], rel)
            uv = np.zeros((len(tri), 3, 2), np.float32)
        e = np.zeros(3, np.float32)
        if shape.emitter() is not None:
            em = shape.emitter()
            e = _color(mi.traverse(em), "radiance.value", f"emitter {_where(em, source)}")
        vs.append(tri)
        uvs.append(uv)
        n = len(tri)
        mats_of_tri.append(np.full(n, mat_index[key], np.int32))
        shape_of_tri.append(np.full(n, si, np.int32))
        emis.append(np.broadcast_to(e, (n, 3)))
        shape_names.append(shape.id())
    if not vs:
        raise SceneError(f"{source}: the scene has no triangles")
    tri = np.concatenate(vs)
    # Zero-area triangles can never be hit; drop them (Conference has ~57K).
    area2 = np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    keep = area2 > 0
    dropped = int((~keep).sum())
    if dropped:
        log.info("%s: dropped %d degenerate (zero-area) triangles", name, dropped)
    if not keep.any():
        raise SceneError(f"{source}: the scene has no triangles with non-zero area")
    tri = tri[keep].astype(np.float32)

    pp, pi = [], []
    env = None
    for em in scene.emitters():
        cname = em.class_name()
        if cname == "AreaLight":
            continue
        if cname == "ConstantBackgroundEmitter":
            if env is not None:
                raise SceneError(f"emitter {_where(em, source)}: only one constant environment is supported")
            env = _color(mi.traverse(em), "radiance.value", f"emitter {_where(em, source)}")
            continue
        if cname != "PointLight":
            raise SceneError(f"unsupported plugin: emitter {_where(em, source)}; supported: area "
                             f"lights on meshes and analytic shapes, point lights, constant")
        p = mi.traverse(em)
        pp.append(np.array(p["position"], np.float32).reshape(3))
        pi.append(_color(p, "intensity.value", f"emitter {_where(em, source)}"))

    sensors = scene.sensors()
    if not sensors:
        raise SceneError(f"{source}: the scene has no sensor")
    sen = sensors[0]
    if sen.class_name() != "PerspectiveCamera":
        raise SceneError(f"unsupported plugin: sensor {_where(sen, source)}; only perspective")
    sp = mi.traverse(sen)
    if float(sp["principal_point_offset_x"]) != 0 or float(sp["principal_point_offset_y"]) != 0:
        raise SceneError(f"sensor {_where(sen, source)}: principal point offsets are not supported")
    w, h = (int(x) for x in sp["film.size"])
    cam = Camera(np.array(mi.ScalarTransform4f(sp["to_world"]).matrix, dtype=np.float64),
                 float(sp["x_fov"]), w, h, float(sp["near_clip"]), float(sp["far_clip"]))
    mats = Materials(np.array(kinds, np.int32), np.array(albedos, np.float32),
                     np.array(etas, np.float32), np.array(ks, np.float32), np.array(twos, bool), mat_names,
                     np.array(mat_tex, np.int32) if textures else None)
    tex_arrays = [None] * 4
    if textures:
        sizes = [t[0].shape[0] * t[0].shape[1] for t in textures]
        offs = np.concatenate([[0], np.cumsum(sizes)[:-1]])
        tex_arrays = [np.concatenate(uvs)[keep].astype(np.float32),
                      np.concatenate([t[0].reshape(-1, 3) for t in textures]).astype(np.float32),
                      np.array([[o, t[0].shape[1], t[0].shape[0], t[1], t[2]] for o, t in zip(offs, textures)],
                               np.int32),
                      np.array([t[3][:2] for t in textures], np.float32)]
    s = Scene(name, source, tri[:, 0].copy(), tri[:, 1].copy(), tri[:, 2].copy(),
              np.concatenate(mats_of_tri)[keep], np.concatenate(shape_of_tri)[keep],
              np.ascontiguousarray(np.concatenate(emis)[keep], np.float32), mats,
              np.array(pp, np.float32).reshape(-1, 3), np.array(pi, np.float32).reshape(-1, 3),
              cam, shape_names, max_depth, dropped, tess if tess["shapes"] else None, *tex_arrays,
              None if env is None else np.asarray(env, np.float32))
    log.info("%s: %d triangles, %d materials, %d point lights, converted in %.2f s", name,
             s.num_triangles, len(kinds), len(pp), time.perf_counter() - t0)
    return s


# -- loading from a spec (built-in name, XML, Python file) ------------------------------
def _mitsuba_load(mi, loader, source: str):
    try:
        return loader()
    except SceneError:
        raise
    except Exception as e:  # Mitsuba raises RuntimeError with a multi-line message
        msg = " ".join(str(e).split())
        raise SceneError(f"{source}: Mitsuba could not load the scene: {msg[:400]}") from None


def _max_depth_of(d: dict) -> int:
    integ = d.get("integrator") if isinstance(d, dict) else None
    if isinstance(integ, dict):
        return int(integ.get("max_depth", 8))
    return 8


def scene_from_dict(d: dict, name: str, source: str, tessellation: float | None = None) -> Scene:
    mi = set_variant("scalar_rgb")
    s = _mitsuba_load(mi, lambda: mi.load_dict(d, optimize=False), source)
    return convert_mitsuba_scene(mi, s, name, source, _max_depth_of(d), tessellation)


def scene_from_xml(path: Path, tessellation: float | None = None) -> Scene:
    if not path.is_file():
        raise SceneError(f"scene file not found: {path}")
    mi = set_variant("scalar_rgb")
    s = _mitsuba_load(mi, lambda: mi.load_file(str(path), optimize=False), str(path))
    depth = 8
    try:
        import xml.etree.ElementTree as ET
        for el in ET.parse(path).getroot().iter("integrator"):
            for c in el:
                if c.get("name") == "max_depth":
                    depth = int(c.get("value"))
    except Exception:
        pass
    return convert_mitsuba_scene(mi, s, path.stem, str(path), depth, tessellation)


def dict_from_python(path: Path) -> dict:
    """A Python scene file exposes `scene` (a dict) or `scene()` returning one."""
    if not path.is_file():
        raise SceneError(f"scene file not found: {path}")
    set_variant("scalar_rgb")
    try:
        ns = runpy.run_path(str(path))
    except Exception as e:
        raise SceneError(f"{path}: error while running the scene file: {type(e).__name__}: {e}") from None
    obj = ns.get("scene")
    if callable(obj):
        obj = obj()
    if not isinstance(obj, dict):
        raise SceneError(f"{path}: must define `scene` as a Mitsuba scene dict (or a function returning one)")
    return obj


def cache_dir() -> Path:
    d = Path(os.environ.get("PHOTONBENCH_CACHE", Path.home() / ".cache" / "photonbench"))
    d.mkdir(parents=True, exist_ok=True)
    return d


def load_scene(spec: str, width: int | None = None, height: int | None = None,
               use_cache: bool = True, tessellation: float | None = None) -> Scene:
    """Load a built-in scene name, a Mitsuba XML file or a Python file exposing a dict.

    The converted scene is cached on disk, keyed by a hash of the spec, the files it reads
    and the tessellation accuracy; width/height override the film size. `tessellation`: the
    largest distance of a triangle from an analytic shape's surface, relative to the scene's
    bounding-box diagonal (default: $PHOTONBENCH_TESSELLATION, else 1e-3).
    """
    from . import scenes as builtin
    from .tessellate import check_rel, default_rel
    rel = default_rel() if tessellation is None else check_rel(tessellation)
    p = Path(spec)
    if spec in builtin.names() or builtin.parametric(spec):
        key_src, maker = builtin.cache_key(spec), (lambda: builtin.make(spec, rel))
    elif p.suffix.lower() == ".xml":
        key_src, maker = _file_key(p), (lambda: scene_from_xml(p, rel))
    elif p.suffix.lower() == ".py":
        key_src, maker = _file_key(p), (lambda: scene_from_dict(dict_from_python(p), p.stem, str(p), rel))
    else:
        raise SceneError(f'"{spec}": not a built-in scene, .xml or .py file '
                         f'(built-in: {", ".join(builtin.names())}, chairs-N)')
    if use_cache:
        key = hashlib.sha256(f"{CONVERTER_VERSION}|{rel!r}|{key_src}".encode()).hexdigest()[:20]
        path = cache_dir() / f"scene-{key}.npz"
        s = None
        if path.exists():
            try:
                s = Scene.load(path)
            except Exception:
                path.unlink(missing_ok=True)
        if s is None:
            s = maker()
            s.save(path)
    else:
        s = maker()
    _log_tessellation(s)
    return s.with_resolution(width, height)


def _log_tessellation(s: Scene):
    t = s.tessellation
    if t:
        log.info("%s: %d analytic shapes as %d triangles, max distance from the true surface %.3g "
                 "<= %.3g (%.3g of the bounding-box diagonal)", s.name, len(t["shapes"]),
                 sum(x["triangles"] for x in t["shapes"]), max(x["max_error"] for x in t["shapes"]),
                 t["tolerance"], t["rel"])


def _file_key(p: Path) -> str:
    if not p.is_file():
        raise SceneError(f"scene file not found: {p}")
    h = hashlib.sha256(p.read_bytes())
    # Files it references (meshes next to the XML) enter through their size and mtime.
    for q in sorted(p.parent.glob("*")):
        if q.is_file() and q != p:
            st = q.stat()
            h.update(f"{q.name}:{st.st_size}:{st.st_mtime_ns}".encode())
    return f"{p.resolve()}|{h.hexdigest()}"
