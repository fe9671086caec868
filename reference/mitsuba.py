"""Load a photonbench scene spec in Mitsuba (any variant) and cast rays or render with it."""
from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from engine.errors import SceneError
from engine.mitsuba_util import best_variant, set_variant


def converted_dict(scene) -> dict:
    """The converted `Scene` written back as a Mitsuba scene dict: one PLY mesh per source
    shape (its triangles exactly as the engine sees them, with its corner normals where it
    shades smooth, face normals otherwise), its material (inside its mask) and
    area emitter (a textured radiance: its texture, one mesh per texture), the point lights
    (spots, projectors), the camera and a path integrator of the scene's max_depth. The PLY
    files go to the cache, keyed by the scene's content hash."""
    from engine.scene import DIELECTRIC, DIFFUSE, MIRROR, cache_dir
    from engine.scene.record import params_beyond_arrays
    from engine.scene.builtin import write_ply
    from engine.materials import is_textured
    from engine.scene.textures import attribute_reflectance, write_attribute_ply
    m = scene.materials
    folder = cache_dir() / "converted" / scene.content_hash()
    folder.mkdir(parents=True, exist_ok=True)

    def rgb(v):
        return {"type": "rgb", "value": [float(x) for x in v]}

    def bsdf(i):
        if m.params is not None and (m.kind[i] not in (DIFFUSE, MIRROR, DIELECTRIC)
                                     or params_beyond_arrays(m.params[i])):  # (textures, a tinted glass)
            from engine.materials import mitsuba_dict
            b = mitsuba_dict(m.params[i], param_texture)
            return {"type": "twosided", "bsdf": b} if m.twosided[i] else b
        if m.kind[i] == DIFFUSE:
            b = {"type": "diffuse", "reflectance": rgb(m.albedo[i])}
        elif m.kind[i] == MIRROR:
            b = {"type": "conductor", "specular_reflectance": rgb(m.albedo[i]), "eta": rgb(m.eta[i]),
                 "k": rgb(m.k[i])}
        elif m.kind[i] == DIELECTRIC:
            b = {"type": "dielectric", "int_ior": float(m.eta[i, 0]), "ext_ior": 1.0}
        else:
            raise SceneError(f"material {m.names[i]}: kind {m.kind[i]} has no Mitsuba counterpart")
        if m.tex is not None and m.tex[i] >= 0:
            b["reflectance"] = attribute_reflectance(scene, int(m.tex[i])) or bitmap(int(m.tex[i]))
        return {"type": "twosided", "bsdf": b} if m.twosided[i] else b

    def bitmap(k, info=None, data=None, uv_rows=None, name="texture", grey=False):
        """Texture k as a linear float PFM, with the wrap, filter and to_uv the converter found
        (a checkerboard: its two colours and to_uv; grey, for a float parameter: swapped back, as
        Mitsuba's eval_1 swaps them, textures.convert_checkerboard); info, data, uv_rows: another
        table than the scene's textures (its masks' opacities)."""
        from engine.scene.textures import CHECKERBOARD, FILTERS, WRAP_MODES
        info = scene.tex_info if info is None else info
        data = scene.tex_data if data is None else data
        off, w, h, wrap, filt = (int(x) for x in info[k])
        a = (scene.tex_to_uv if uv_rows is None else uv_rows)[k].astype(np.float64)
        to_uv = [[a[0, 0], a[0, 1], 0.0, a[0, 2]], [a[1, 0], a[1, 1], 0.0, a[1, 2]],
                 [0.0, 0.0, 1.0, 0.0], [0.0, 0.0, 0.0, 1.0]]
        if filt == CHECKERBOARD:
            c0, c1 = (data[off + 1], data[off]) if grey else (data[off], data[off + 1])
            return {"type": "checkerboard", "color0": rgb(c0), "color1": rgb(c1), "to_uv": to_uv}
        path = folder / f"{name}{k}.pfm"  # PFM: Mitsuba's EXR writer can deadlock (IlmThread) in a busy process
        if not path.exists():
            import mitsuba as mi
            texels = np.ascontiguousarray(data[off:off + w * h].reshape(h, w, 3), np.float32)
            mi.Bitmap(texels).write(str(path))
        return {"type": "bitmap", "filename": str(path), "raw": True,
                "wrap_mode": {v: n for n, v in WRAP_MODES.items()}[wrap],
                "filter_type": {v: n for n, v in FILTERS.items()}[filt], "to_uv": to_uv}

    def param_texture(k: int, grey: bool) -> dict:
        """A textured BSDF parameter's texture k (engine/materials/params.py)."""
        return bitmap(k, grey=grey)

    tri_mask = getattr(scene, "tri_mask", None)

    def masked(b: dict, k: int) -> dict:
        """b inside mask k (engine/scene/cutouts.py): its constant or textured opacity (grey texels,
        whose luminance Mitsuba reads is the grey)."""
        if scene.mask_info[k][1] == 0:
            return {"type": "mask", "opacity": float(scene.mask_opacity[k]), "bsdf": b}
        return {"type": "mask", "bsdf": b, "opacity": bitmap(k, scene.mask_info, scene.mask_data, scene.mask_to_uv,
                                                            "mask", grey=True)}

    cam = scene.camera
    d = {"type": "scene",
         "integrator": {"type": "path", "max_depth": int(scene.max_depth)},
         "sensor": {"type": "perspective", "fov": float(cam.x_fov), "fov_axis": "x",
                    "near_clip": float(cam.near_clip), "far_clip": float(cam.far_clip),
                    "to_world": np.asarray(cam.to_world, np.float64).tolist(),
                    "film": {"type": "hdrfilm", "width": int(cam.width), "height": int(cam.height),
                             "rfilter": {"type": "box"}},
                    "sampler": {"type": "independent", "sample_count": 16}}}
    for i in range(len(m.kind)):  # shared by reference, as in the source scene
        d[f"material{i}"] = bsdf(i)
    # One mesh per (source shape, material, emission): a shape's triangles share both (a textured
    # radiance's triangles: its texture k, as -1 - k, not their means).
    emission = scene.tri_emission.T.astype(np.float64)
    emit_tex = getattr(scene, "tri_emit_tex", None)
    if emit_tex is not None:
        emission = np.where(emit_tex >= 0, -1.0 - emit_tex, emission)
    groups = np.stack([scene.tri_shape.astype(np.float64), scene.tri_material.astype(np.float64), *emission], 1)
    keys, inv = np.unique(groups, axis=0, return_inverse=True)
    smooth = getattr(scene, "tri_normals", None)  # corner normals where the engine shades smooth
    for g, key in enumerate(keys):
        sel = np.flatnonzero(inv.reshape(-1) == g)
        tri = np.stack([scene.v0[sel], scene.v1[sel], scene.v2[sel]], 1).reshape(-1, 3)
        path = folder / f"mesh{g}.ply"
        mat = int(key[1])
        mask = -1 if tri_mask is None else int(tri_mask[sel[0]])  # a shape's triangles share its mask
        textured = ((m.tex is not None and m.tex[mat] >= 0) or key[2] < 0 or (mask >= 0 and scene.mask_info[mask][1] > 0)
                    or (m.params is not None and is_textured([m.params[mat]])))
        if not path.exists() and not write_attribute_ply(path, scene, sel,  # its mesh-attribute colours
                                                         None if smooth is None else smooth[sel].reshape(-1, 3)):
            write_ply(path, tri, np.arange(len(tri)).reshape(-1, 3),
                      scene.tri_uv[sel].reshape(-1, 2) if textured else None,
                      None if smooth is None else smooth[sel].reshape(-1, 3))
        sname = scene.shape_names[int(key[0])] if int(key[0]) < len(scene.shape_names) else None
        shape = {"type": "ply", "filename": str(path), "face_normals": smooth is None,
                 "bsdf": {"type": "ref", "id": f"material{mat}"}}
        if mask >= 0:
            shape["bsdf"] = masked(shape["bsdf"], mask)
        if key[2:].max() > 0:
            shape["emitter"] = {"type": "area", "radiance": rgb(key[2:])}
        elif key[2] < 0:
            shape["emitter"] = {"type": "area", "radiance": bitmap(int(-1 - key[2]))}
        d[f"mesh{g}-{sname or 'shape'}"] = shape
    if scene.env_radiance is not None:
        d["environment"] = {"type": "constant", "radiance": rgb(scene.env_radiance)}
    if getattr(scene, "env_map", None) is not None:
        path = folder / "envmap.pfm"
        if not path.exists():
            import mitsuba as mi
            mi.Bitmap(np.ascontiguousarray(scene.env_map, np.float32)).write(str(path))
        m = np.eye(4)
        m[:3, :3] = scene.env_to_world
        d["environment"] = {"type": "envmap", "filename": str(path), "to_world": m.tolist()}
    cones = getattr(scene, "spot_cone", None)
    point_tex = getattr(scene, "point_tex", None)
    for i, (pos, inten) in enumerate(zip(scene.point_pos, scene.point_intensity)):
        if point_tex is not None and point_tex[i] >= 0:  # intensity pi scale, the frustum's tan (emission_texture.py)
            m = np.eye(4)
            m[:3, :3], m[:3, 3] = scene.spot_frame[i], pos
            d[f"point{i}"] = {"type": "projector", "to_world": m.tolist(), "irradiance": bitmap(int(point_tex[i])),
                              "scale": float(inten[0]) / np.pi, "fov_axis": "x",
                              "fov": float(np.degrees(2 * np.arctan(float(scene.proj_tan[i, 0]))))}
        elif cones is not None and float(cones[i, 0]) < np.pi:
            m = np.eye(4)
            m[:3, :3], m[:3, 3] = scene.spot_frame[i], pos
            d[f"point{i}"] = {"type": "spot", "to_world": m.tolist(), "intensity": rgb(inten),
                              "cutoff_angle": float(np.degrees(cones[i, 0])),
                              "beam_width": float(np.degrees(cones[i, 1]))}
        else:
            d[f"point{i}"] = {"type": "point", "position": [float(x) for x in pos], "intensity": rgb(inten)}
    dl = getattr(scene, "dir_lights", None)
    for i in range(0 if dl is None else len(dl)):
        d[f"directional{i}"] = {"type": "directional", "direction": [float(x) for x in dl[i, :3]],
                                "irradiance": rgb(dl[i, 3:])}
    return d


def to_mitsuba_transforms(mi, d: dict):
    """Texture `to_uv` (a reflectance, any textured BSDF parameter, an area light's radiance, a
    projector's irradiance, a mask's opacity) and spot-light and projector `to_world` matrices in
    a converted_dict (lists, variant-free) as Mitsuba transforms."""
    def textures(v: dict):
        for x in v.values():
            if isinstance(x, dict):
                if x.get("type") in ("bitmap", "checkerboard") and isinstance(x.get("to_uv"), list):
                    x["to_uv"] = mi.ScalarTransform4f(x["to_uv"])
                textures(x)

    for v in d.values():
        if isinstance(v, dict) and v.get("type") in ("spot", "envmap", "projector") and isinstance(v.get("to_world"),
                                                                                                 list):
            v["to_world"] = mi.ScalarTransform4f(v["to_world"])
    textures(d)


def load_mitsuba(spec: str, variant: str | None = None, width: int | None = None,
                 height: int | None = None, integrator: dict | None = None,
                 as_converted: bool = False, tessellation: float | None = None,
                 defines: dict[str, str] | None = None):
    """The scene `spec` as a Mitsuba scene object in `variant` (default: the best one), its film
    at width x height (where given) with a box filter, rendered by `integrator` (default: path
    at the scene's max_depth) in place of the scene's own; `defines`: an XML scene's `$name`
    values (engine/scene/parse.py).

    `as_converted`: Mitsuba gets the triangles, materials and lights the engine sees
    (:func:`converted_dict` of ``load_scene(spec, tessellation=...)``) instead of the scene
    as written, so that an image comparison measures the renderer and not the conversion.
    """
    from engine.scene import builtin as scenes
    from engine.scene import dict_from_python, parse
    if as_converted:
        from engine.scene import load_scene
        d = converted_dict(load_scene(spec, width, height, tessellation=tessellation, defines=defines))
        mi = set_variant(variant or best_variant())
        if integrator is not None:
            d["integrator"] = integrator
        d["sensor"]["to_world"] = mi.ScalarTransform4f(d["sensor"]["to_world"])
        to_mitsuba_transforms(mi, d)
        return mi.load_dict(d, optimize=False)
    mi = set_variant(variant or best_variant())
    p = Path(spec)
    if integrator is None:
        integrator = lambda depth: {"type": "path", "max_depth": 8 if depth is None else depth}  # noqa: E731
    if defines and p.suffix.lower() != ".xml":
        raise SceneError(f'"{spec}": only Mitsuba XML scenes have $name parameters (--define)')
    if spec in scenes.names() or scenes.parametric(spec):
        d = scenes.scene_dict(spec)
    elif p.suffix.lower() == ".py":
        d = dict_from_python(p)
    elif p.suffix.lower() == ".xml":
        if not p.is_file():
            raise SceneError(f"scene file not found: {p}")
        mi = set_variant(mi.variant())
        return parse.load_xml(mi, p, parse.xml_parameters(p, defines, width, height), integrator,
                              (width, height), flatten=False).scene  # (Mitsuba's own instancing)
    else:
        raise SceneError(f'"{spec}": unknown scene')
    d = dict(d)
    sensor = dict(d["sensor"])
    film = dict(sensor.get("film", {"type": "hdrfilm"}))
    if width:
        film["width"] = int(width)
    if height:
        film["height"] = int(height)
    film["rfilter"] = {"type": "box"}
    sensor["film"] = film
    d["sensor"] = sensor
    return parse.load_dict(mi, d, spec, integrator, flatten=False).scene


def ray_intersect(mscene, o: np.ndarray, d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Mitsuba's closest hit for rays (o, d): distance t (inf for a miss) and the shape index."""
    import mitsuba as mi
    if mi.variant().startswith("scalar"):
        t = np.full(len(o), np.inf, np.float32)
        shape = np.full(len(o), -1, np.int32)
        shapes = list(mscene.shapes())
        for i in range(len(o)):
            si = mscene.ray_intersect(mi.Ray3f(mi.ScalarPoint3f(o[i]), mi.ScalarVector3f(d[i])))
            if si.is_valid():
                t[i] = si.t
                shape[i] = next(k for k, s in enumerate(shapes) if s == si.shape)
        return t, shape
    ray = mi.Ray3f(mi.Point3f(*[np.ascontiguousarray(o[:, k]) for k in range(3)]),
                   mi.Vector3f(*[np.ascontiguousarray(d[:, k]) for k in range(3)]))
    si = mscene.ray_intersect(ray)
    t = np.array(si.t, np.float32)
    t[~np.array(si.is_valid())] = np.inf
    return t, np.full(len(o), -1, np.int32)


def render(mscene, spp: int, seed: int = 0) -> tuple[np.ndarray, float]:
    """Render with the scene's integrator; (rgb (H,W,3) float32, seconds)."""
    import drjit as dr
    import mitsuba as mi
    t0 = time.perf_counter()
    img = mi.render(mscene, spp=spp, seed=seed)
    dr.eval(img)
    arr = np.array(img, np.float32)[..., :3]
    return arr, time.perf_counter() - t0


def render_chunked(mscene, spp: int, chunk_spp: int, seed: int = 0, on_chunk=None,
                   seed_stride: int = 1000003) -> tuple[np.ndarray, np.ndarray, float]:
    """`spp` samples as spp/chunk_spp (>= 2) independent renders, chunk k with seed
    seed*seed_stride + k; returns (mean, variance of the mean, seconds), float32 (H,W,3).

    The variance is the unbiased between-chunk estimate sum_k (c_k - m)^2 / (K (K - 1))
    (for K = 2 chunks a, b: (a - b)^2 / 4), accumulated with Welford's update in float64, so
    it is never negative and the result depends only on the inputs (bit-for-bit repeatable
    on the same variant). `on_chunk(k, chunk_spp)` is called after each chunk.
    """
    if chunk_spp < 1 or spp % chunk_spp or spp // chunk_spp < 2:
        raise ValueError(f"spp {spp} must be a multiple of chunk_spp {chunk_spp}, at least 2 chunks")
    t0 = time.perf_counter()
    mean = m2 = None
    for k in range(spp // chunk_spp):
        img, _ = render(mscene, chunk_spp, seed * seed_stride + k)
        x = img.astype(np.float64)
        if mean is None:
            mean, m2 = x, np.zeros_like(x)
        else:
            delta = x - mean
            mean = mean + delta / (k + 1)
            m2 += delta * (x - mean)
        if on_chunk is not None:
            on_chunk(k, chunk_spp)
    n = spp // chunk_spp
    var = m2 / (n * (n - 1))
    return mean.astype(np.float32), var.astype(np.float32), time.perf_counter() - t0
