"""The scene record: plain arrays that the kernels read, and its on-disk form.

A `Scene` holds world-space triangles, a material per triangle, the materials, emitters and
the camera; engine/scene/convert.py makes one from a Mitsuba scene, engine/scene/loader.py
caches it on disk (`save` / `load`).
"""
from __future__ import annotations

import functools
import hashlib
import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..camera import Camera

# Material kinds as the kernels see them; the rough and layered ones are engine/materials' codes
# 3-7 (roughconductor, roughdielectric, plastic, roughplastic, thindielectric).
DIFFUSE, MIRROR, DIELECTRIC = 0, 1, 2
MATERIAL_KINDS = {"SmoothDiffuse": DIFFUSE, "SmoothConductor": MIRROR, "SmoothDielectric": DIELECTRIC}


def params_beyond_arrays(p: dict) -> bool:
    """Whether a diffuse, mirror or glass material's parameters hold more than the Materials arrays
    (textured parameters, a tinted glass): the content hash then takes them in, and
    reference/mitsuba.converted_dict writes the material from them."""
    return bool(p.get("textures")) or (p.get("kind") == DIELECTRIC and any(
        float(x) != 1.0 for k in ("specular_reflectance", "specular_transmittance") for x in p.get(k, (1.0,))))


def _params_json(params: list) -> str:
    return json.dumps(params, sort_keys=True, default=lambda a: np.asarray(a).tolist())


# Optional arrays added after env_to_world (volume textures, normal and bump maps): saved,
# loaded and hashed where present, by name.
NEW_ARRAYS = ("tex_to_local", "tex_depth", "tri_map", "tri_dpdu", "map_data", "map_info", "map_to_uv", "map_scale",
              "tri_emit_tex", "point_tex", "proj_tan", "tri_mask", "mask_opacity", "mask_info", "mask_data",
              "mask_to_uv")


@dataclass
class Materials:
    kind: np.ndarray         # int32 (M,)   DIFFUSE / MIRROR / DIELECTRIC
    albedo: np.ndarray       # float32 (M,3) diffuse reflectance or specular reflectance
    eta: np.ndarray          # float32 (M,3) dielectric: int_ior/ext_ior (all channels); conductor: eta
    k: np.ndarray            # float32 (M,3) conductor extinction (0 otherwise)
    twosided: np.ndarray     # bool (M,)
    names: list = field(default_factory=list)
    tex: np.ndarray | None = None  # int32 (M,) bitmap texture of the diffuse albedo, -1: none
    # Every parameter of each BSDF (engine/materials.make_params dicts; the direct-light
    # renderer's table); None: built from kind/albedo/eta/k (scenes made in code).
    params: list | None = None

    def bsdf_params(self) -> list:
        """The per-material parameter dicts of engine/materials (made from the arrays if absent)."""
        if self.params is not None:
            return self.params
        from ..materials import make_params
        out = []
        for kind, alb, eta, k in zip(self.kind, self.albedo, self.eta, self.k):
            if kind == DIFFUSE:
                out.append(make_params(DIFFUSE, diffuse_reflectance=alb))
            elif kind == MIRROR:
                out.append(make_params(MIRROR, specular_reflectance=alb, conductor_eta=eta, conductor_k=k))
            else:
                out.append(make_params(int(kind), eta=float(eta[0])))
        return out


@dataclass
class Scene:
    name: str
    source: str
    v0: np.ndarray            # float32 (N,3)
    v1: np.ndarray
    v2: np.ndarray
    tri_material: np.ndarray  # int32 (N,)
    tri_shape: np.ndarray     # int32 (N,)
    tri_emission: np.ndarray  # float32 (N,3) area-light radiance (0 where not emitting; textured: its mean)
    materials: Materials
    point_pos: np.ndarray     # float32 (P,3)
    point_intensity: np.ndarray  # float32 (P,3) radiant intensity (W/sr)
    camera: Camera
    shape_names: list
    max_depth: int = 8
    dropped_degenerate: int = 0
    # Analytic shapes made triangles: {"rel", "tolerance", "shapes": [{"name", "kind",
    # "triangles", "max_error", ...}]} (engine/scene/tessellate.py); None when there were none.
    tessellation: dict | None = None
    # Bitmap textures (engine/scene/textures.py); None when no material has one.
    tri_uv: np.ndarray | None = None     # float32 (N,3,2) per-vertex texture coordinates
    tex_data: np.ndarray | None = None   # float32 (K,3) every texture's linear texels, back to back
    tex_info: np.ndarray | None = None   # int32 (T,5) offset, width, height, wrap, filter (0 bilinear,
    #                                      1 nearest, 2 checkerboard, 3 vertex / 4 face mesh_attribute)
    tex_to_uv: np.ndarray | None = None  # float32 (T,2,3) rows 0 and 1 of the uv transform
    env_radiance: np.ndarray | None = None  # float32 (3,) `constant` environment emitter; None: none
    ignored_integrators: list = field(default_factory=list)  # the scene's integrators, dropped unbuilt
    # Shading normals (engine/scene/normals.py): per-corner vertex normals; None: face normals.
    tri_normals: np.ndarray | None = None  # float32 (N,3,3)
    # Spot lights among the point lights (Mitsuba's `spot`): per point light its frame (columns:
    # local x, y, z = the beam's axis, in world space) and (cutoff, beam width) in radians; a
    # plain point light has the identity and (pi, pi). None: no spot light.
    spot_frame: np.ndarray | None = None   # float32 (P,3,3)
    spot_cone: np.ndarray | None = None    # float32 (P,2)
    # Directional lights (Mitsuba's `directional`): travel direction (unit) and irradiance.
    dir_lights: np.ndarray | None = None   # float32 (K,6)
    # An environment map (Mitsuba's `envmap`, engine/scene/envmap.py): texels times its scale,
    # and its rotation; None: none (env_radiance may still hold a constant environment).
    env_map: np.ndarray | None = None      # float32 (H,W,3)
    env_to_world: np.ndarray | None = None  # float32 (3,3)
    # Volume textures (engine/scene/volume_texture.py): per texture the grid's world -> [0,1]^3 map and
    # its depth Z (zeros for other textures); None: no volume texture.
    tex_to_local: np.ndarray | None = None  # float32 (T,3,4)
    tex_depth: np.ndarray | None = None     # int32 (T,)
    # Normal and bump maps (Mitsuba's normalmap / bumpmap, engine/scene/normals.py); None: none.
    # tri_uv then holds the uvs of the mapped triangles too.
    tri_map: np.ndarray | None = None       # int32 (N,) the triangle's map, -1: none
    tri_dpdu: np.ndarray | None = None      # float32 (N,2,3) Mitsuba's dp/du, dp/dv
    map_data: np.ndarray | None = None      # float32 (K,3) every map's texels (bump maps: height x3)
    map_info: np.ndarray | None = None      # int32 (M,8) offset, W, H, wrap, filter, kind (0 normalmap,
    #                                         1 bumpmap), flip_invalid_normals, use_shadowing_function
    map_to_uv: np.ndarray | None = None     # float32 (M,2,3) rows 0 and 1 of its bitmap's to_uv
    map_scale: np.ndarray | None = None     # float32 (M,) a bump map's scale (1 for normal maps)
    # Textured emitters (engine/scene/emission_texture.py); None: none. An area light's radiance
    # texture per triangle (tri_emission then holds its mean over the triangle); projectors among
    # the point lights (Mitsuba's `projector`: point_intensity pi scale, its frame in spot_frame):
    # the irradiance texture and the frustum's tan(half angle) in x and y.
    tri_emit_tex: np.ndarray | None = None  # int32 (N,) texture index, -1: constant radiance
    point_tex: np.ndarray | None = None     # int32 (P,) texture index, -1: a point or spot light
    proj_tan: np.ndarray | None = None      # float32 (P,2)
    # Alpha cut-outs (Mitsuba's mask, engine/scene/cutouts.py); None: none. tri_uv then holds the
    # uvs of the triangles with a textured mask too.
    tri_mask: np.ndarray | None = None      # int32 (N,) the triangle's mask, -1: none
    mask_opacity: np.ndarray | None = None  # float32 (M,) constant opacity (a texture's mean)
    mask_info: np.ndarray | None = None     # int32 (M,5) offset, W (0: constant), H, wrap, filter
    mask_data: np.ndarray | None = None     # float32 (K,3) the mask textures' grey texels
    mask_to_uv: np.ndarray | None = None    # float32 (M,2,3)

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
        for a in (self.materials.tex, self.tri_uv, self.tex_data, self.tex_info, self.tex_to_uv, self.env_radiance,
                  self.tri_normals, self.spot_frame, self.spot_cone, self.dir_lights, self.env_map, self.env_to_world,
                  *(getattr(self, k, None) for k in NEW_ARRAYS)):
            if a is not None:
                h.update(np.ascontiguousarray(a).tobytes())
        if self.materials.params is not None and ((self.materials.kind > DIELECTRIC).any()
                                                  or any(params_beyond_arrays(p) for p in self.materials.params)):
            h.update(_params_json(self.materials.params).encode())
        c = self.camera  # a perspective camera's hash is what it always was
        lens = () if c.kind == "perspective" else (c.kind, c.near_clip, c.aperture_radius, c.focus_distance)
        h.update(repr((c.x_fov, c.width, c.height, self.max_depth) + lens).encode())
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
        from ..camera import look_at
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
                     ("tex_info", self.tex_info), ("tex_to_uv", self.tex_to_uv), ("env_radiance", self.env_radiance),
                     ("tri_normals", self.tri_normals), ("spot_frame", self.spot_frame),
                     ("spot_cone", self.spot_cone), ("dir_lights", self.dir_lights), ("env_map", self.env_map),
                     ("env_to_world", self.env_to_world), *((k, getattr(self, k, None)) for k in NEW_ARRAYS)):
            if a is not None:
                arrays[k] = a
        meta = dict(name=self.name, source=self.source, shape_names=self.shape_names,
                    mat_names=m.names, max_depth=self.max_depth,
                    mat_params=None if m.params is None else json.loads(_params_json(m.params)),
                    dropped_degenerate=self.dropped_degenerate, tessellation=self.tessellation,
                    ignored_integrators=self.ignored_integrators,
                    cam=[self.camera.x_fov, self.camera.width, self.camera.height,
                         self.camera.near_clip, self.camera.far_clip]
                    + ([] if self.camera.kind == "perspective" else
                       [self.camera.kind, self.camera.aperture_radius, self.camera.focus_distance]))
        from ..cache import atomic_save_npz
        atomic_save_npz(path, meta=np.array(json.dumps(meta)), **arrays)

    @classmethod
    def load(cls, path: Path) -> "Scene":
        z = np.load(path, allow_pickle=False)
        meta = json.loads(str(z["meta"]))
        x_fov, w, h, near, far, *lens = meta["cam"]  # lens: [kind, aperture, focus]; none: perspective
        opt = {k: (z[k] if k in z.files else None)
               for k in ("mat_tex", "tri_uv", "tex_data", "tex_info", "tex_to_uv", "env_radiance", "tri_normals",
                         "spot_frame", "spot_cone", "dir_lights", "env_map", "env_to_world", *NEW_ARRAYS)}
        mats = Materials(z["mat_kind"], z["mat_albedo"], z["mat_eta"], z["mat_k"], z["mat_twosided"],
                         meta["mat_names"], opt["mat_tex"], meta.get("mat_params"))
        return cls(meta["name"], meta["source"], z["v0"], z["v1"], z["v2"], z["tri_material"],
                   z["tri_shape"], z["tri_emission"], mats, z["point_pos"], z["point_intensity"],
                   Camera(z["cam_to_world"], x_fov, int(w), int(h), near, far, *lens), meta["shape_names"],
                   meta["max_depth"], meta["dropped_degenerate"], meta.get("tessellation"),
                   opt["tri_uv"], opt["tex_data"], opt["tex_info"], opt["tex_to_uv"], opt["env_radiance"],
                   meta.get("ignored_integrators", []), opt["tri_normals"], opt["spot_frame"], opt["spot_cone"],
                   opt["dir_lights"], opt["env_map"], opt["env_to_world"], **{k: opt[k] for k in NEW_ARRAYS})
