"""Scenes loaded by Mitsuba itself (scalar_rgb, shapes kept separate), converted to numpy.

The result is a `Scene` of plain arrays (engine/scene/record.py). Analytic spheres, disks and
cylinders become triangles to a stated accuracy (engine/scene/tessellate.py; an emitting one
becomes an area light on its triangles); diffuse reflectance may be a bitmap texture
(engine/scene/textures.py), or a checkerboard, a mesh_attribute or a `volume` texture of a
gridvolume (engine/scene/volume_texture.py: looked up at the hit point through the grid's
to_world); vertex normals are kept where Mitsuba shades with them, and a `normalmap` or `bumpmap` BSDF wrapper on a mesh with
texture coordinates becomes its nested BSDF, the material, and the map on the shape's
triangles, which perturbs their shading normal as Mitsuba's frame does
(engine/scene/normals.py; its flip_invalid_normals and shadowing term are not reproduced, and
are logged where on); a `mask` outermost on a shape's BSDF becomes its nested BSDF and
alpha cut-outs on the shape's triangles (engine/scene/cutouts.py); the other BSDF parameters
that Mitsuba allows a texture (a roughness, a specular reflectance or transmittance, a
plastic's diffuse reflectance, principled's parameters but spec_trans, a blend's
weight) may be a bitmap or a checkerboard on a mesh with uvs, added to the scene's textures
and named by slot in the material's parameters (engine/materials/params.py, looked up at each
hit); a `constant` emitter is the environment. Emitters: area lights (a constant
radiance, or a bitmap or checkerboard one on a mesh with uvs: engine/scene/emission_texture.py,
each triangle's mean radiance kept as its power), point, spot and projector lights (a projector:
a point light with its frame, irradiance texture and frustum), directional lights, `constant`
and `envmap` environments. The conversion refuses
what the renderer cannot reproduce (other analytic shapes, textures other than those above,
maps on analytic or emitting shapes or without uvs, a twosided around a map, a blend inside a
blendbsdf, textures on other parameters (an IOR, a conductor's eta and k, principled's
spec_trans), a mask that is not outermost or on an emitter)
with a message that names the plugin, its id and the file.
"""
from __future__ import annotations

import functools
import logging
import runpy
import time
from pathlib import Path

import numpy as np

from ..camera import Camera
from ..errors import SceneError
from ..mitsuba_util import set_variant
from . import parse
from ..materials import (BLEND, MITSUBA_CLASSES, PLASTIC, PRINCIPLED, ROUGHCONDUCTOR, ROUGHPLASTIC, is_anisotropic,
                         is_textured, make_params, params_from_mitsuba)
from .record import DIELECTRIC, DIFFUSE, MIRROR, Materials, Scene
from .cutouts import convert_mask, is_mask, pack_masks
from .emission_texture import area_radiance_texture, convert_projector, triangle_means
from .envmap import convert_envmap
from .frames import analytic_partials, mesh_partials
from .normals import MAP_CLASSES, convert_surface_map, corner_normals, face_corner_normals, map_effect, pack_maps
from .tessellate import check_rel, default_rel, tessellate_shape
from .textures import attribute_texture, needs_uv, pack_textures
from .volume_texture import pack_volumes

log = logging.getLogger("photonbench")

CONVERTER_VERSION = "13"  # bump when the conversion changes, to invalidate caches (13: dp/du of anisotropic scenes;
#                            12: textured BSDF parameters;
#                            11: masks; 10: textured area-light radiance and projectors; 9: normalmap, bumpmap and
#                            volume textures; 8: mesh_attribute;
#                            7: every BSDF's parameters kept, rough and layered BSDFs converted)


# -- conversion from a loaded Mitsuba scene --------------------------------------------
def _color(params, key: str, what: str) -> np.ndarray:
    if key not in params:
        raise SceneError(f"{what}: only constant colours and (on diffuse) bitmap textures are "
                         f"supported (no '{key}'; other textures are not supported)")
    v = np.array(params[key], dtype=np.float32).reshape(-1)
    return np.broadcast_to(v, (3,)).astype(np.float32) if v.size in (1, 3) else v[:3]


def _where(obj, source: str) -> str:
    return f"{obj.class_name()} (id '{obj.id()}') in {source}"


def _convert_bsdf(mi, bsdf, source: str, textures: list | None = None):
    """-> (kind, albedo, eta, k, twosided, texture or None, params) or SceneError naming the plugin;
    texture: (texels, wrap, filter, to_uv) of a diffuse bitmap reflectance (engine/scene/textures.py);
    params: every parameter of the BSDF (engine/materials: the direct-light renderer's table), its
    other textured parameters (bitmap, checkerboard: engine/materials/params.py) appended to
    `textures` (the scene's texture list) and named by index in the dict's `textures`."""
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
    kind = MITSUBA_CLASSES.get(name)
    if kind is None:
        raise SceneError(f"unsupported plugin: BSDF {_where(bsdf, source)}; supported: diffuse, conductor, "
                         f"roughconductor, dielectric, roughdielectric, thindielectric, plastic, roughplastic, "
                         f"principled, blendbsdf (of two of these, constant weight), twosided")
    what = f"BSDF {_where(bsdf, source)}"
    one, zero = np.ones(3, np.float32), np.zeros(3, np.float32)
    if kind == DIFFUSE:  # a bitmap or checkerboard reflectance; other textures are refused there
        from .textures import convert_diffuse_texture
        tex = convert_diffuse_texture(mi, bsdf, params, prefix, _where(bsdf, source), attributes=True)
        if tex is not None:
            mean = tex[0].reshape(-1, 3).mean(0)
            return kind, mean, one, zero, twosided, tex, make_params(DIFFUSE, diffuse_reflectance=mean)
    def texture(obj, obj_params, obj_prefix, pname, grey):
        from .textures import convert_param_texture
        tex, mean = convert_param_texture(mi, obj, obj_params, obj_prefix, pname, _where(obj, source), grey)
        textures.append(tex)
        return len(textures) - 1, mean

    try:
        p = params_from_mitsuba(mi, bsdf, prefix, name, texture=None if textures is None else texture)
    except ValueError as e:
        raise SceneError(f"{what}: {e}; supported textures: bitmap and checkerboard") from None
    if kind == DIFFUSE:
        return kind, _color(params, prefix + "reflectance.value", what), one, zero, twosided, None, p
    if kind == MIRROR:  # (a textured specular reflectance: its mean, the parameters' constant)
        return (kind, np.asarray(p["specular_reflectance"], np.float32),
                _color(params, prefix + "eta.value", what), _color(params, prefix + "k.value", what), twosided,
                None, p)
    if kind == DIELECTRIC:
        eta = float(params[prefix + "eta"])
        return kind, one, np.full(3, eta, np.float32), zero, twosided, None, p
    # rough, layered, blended and principled BSDFs: the table alone describes them (the benchmark
    # frame's albedo, eta and k aside)

    def frame_values(p: dict):
        """(albedo, eta, k): a plastic's diffuse reflectance, principled's base colour, a blend's
        weighted mean of its two BSDFs' albedos (eta and k of the one with the larger weight),
        otherwise the specular reflectance; a conductor's eta and k, otherwise (eta, eta, eta), 0."""
        kind = p["kind"]
        if kind == BLEND:
            a, b = (frame_values(c) for c in p["children"])
            w = float(np.clip(p["weight"], 0.0, 1.0))
            albedo = (1.0 - w) * np.asarray(a[0], np.float64) + w * np.asarray(b[0], np.float64)
            return (albedo,) + (b if w > 0.5 else a)[1:]
        if kind == PRINCIPLED:
            return p["base_color"], (p["eta"],) * 3, zero
        albedo = p["diffuse_reflectance"] if kind in (DIFFUSE, PLASTIC, ROUGHPLASTIC) else p["specular_reflectance"]
        conductor = kind in (MIRROR, ROUGHCONDUCTOR)
        return albedo, p["conductor_eta"] if conductor else (p["eta"],) * 3, p["conductor_k"] if conductor else zero

    albedo, eta, k = frame_values(p)
    return (kind, np.asarray(albedo, np.float32), np.asarray(eta, np.float32), np.asarray(k, np.float32), twosided,
            None, p)


def _unwrap_mask(mi, bsdf, source: str):
    """(the BSDF below a mask or bsdf itself, the mask or None); SceneError for a mask inside a
    mask."""
    if not is_mask(bsdf):
        return bsdf, None
    from .textures import _child
    nested = _child(mi, bsdf, "nested_bsdf")
    if nested is None or not hasattr(nested, "class_name"):
        raise SceneError(f"BSDF {_where(bsdf, source)}: could not reach its nested BSDF")
    if is_mask(nested):
        raise SceneError(f"unsupported plugin: {_where(nested, source)} inside BSDF {_where(bsdf, source)}; only one "
                         f"mask per BSDF is supported")
    return nested, bsdf


def _unwrap_map(mi, bsdf, source: str):
    """(the BSDF to convert, the normalmap / bumpmap wrapping it or None): a wrapper's nested
    BSDF is the material, the wrapper itself the map (engine/scene/normals.py). SceneError for
    a twosided around a map (its back side mirrors the map's frame, which the kernels cannot)
    and for a map inside a map."""
    from .textures import _child
    name = bsdf.class_name()
    if name == "TwoSidedBRDF":
        inner = _child(mi, bsdf, "brdf_0")
        if inner is not None and hasattr(inner, "class_name") and inner.class_name() in MAP_CLASSES:
            raise SceneError(f"unsupported plugin: twosided around {_where(inner, source)}, BSDF "
                             f"{_where(bsdf, source)}; put the twosided inside the map (a normalmap or bumpmap of a "
                             f"twosided BSDF)")
        return bsdf, None
    if name not in MAP_CLASSES:
        return bsdf, None
    nested = _child(mi, bsdf, "nested_bsdf")
    if nested is None or not hasattr(nested, "class_name"):
        raise SceneError(f"BSDF {_where(bsdf, source)}: could not reach its nested BSDF")
    if nested.class_name() in MAP_CLASSES:
        raise SceneError(f"unsupported plugin: {_where(nested, source)} inside BSDF {_where(bsdf, source)}; "
                         f"only one normal or bump map per BSDF is supported")
    return nested, bsdf


def _convert_map(mi, wrapper, source: str):
    """A normalmap / bumpmap wrapper -> SurfaceMap, with a warning where Mitsuba's flags that
    the renderers do not reproduce are on."""
    m = convert_surface_map(mi, wrapper, _where(wrapper, source))
    if m.shadowing or m.flip:
        dim = map_effect(m)
        flags = (("use_shadowing_function", m.shadowing), ("flip_invalid_normals", m.flip))
        on = " and ".join(x for x, f in flags if f)
        log.warning("BSDF %s: %s (Mitsuba's defaults) not reproduced: the renderers shade with the perturbed normal "
                    "alone%s (engine/scene/normals.py); set them false for Mitsuba to shade as photonbench does",
                    _where(wrapper, source), on,
                    f"; Mitsuba's shadowing term dims light 60 degrees off the surface normal by up to "
                    f"{100 * dim:.1f}% on this map" if m.shadowing and dim is not None else "")
    return m


def convert_mitsuba_scene(mi, scene, name: str, source: str, max_depth: int = 8,
                          tessellation: float | None = None) -> Scene:
    """Mitsuba scene (scalar variant) -> Scene of numpy arrays; analytic shapes are tessellated
    to `tessellation` (relative to the bounding-box diagonal; default: tessellate.default_rel())."""
    t0 = time.perf_counter()
    vs, mats_of_tri, shape_of_tri, emis = [], [], [], []
    mat_index: dict[int, int] = {}
    kinds, albedos, etas, ks, twos, mat_names, shape_names = [], [], [], [], [], [], []
    mat_tex, textures, uvs, normals, bsdf_params = [], [], [], [], []
    attrs = []  # per shape: its triangles' mesh-attribute colours (n,3,3), or None (engine/scene/textures.py)
    maps, map_index, tri_maps, dpdus = [], {}, [], []  # normal and bump maps (engine/scene/normals.py)
    emit_tex = []  # per shape: its triangles' radiance texture, -1: constant (engine/scene/emission_texture.py)
    masks, mask_index, tri_masks = [], {}, []  # alpha cut-outs (engine/scene/cutouts.py)
    alive = []  # the BSDF objects keyed by id() below, kept alive so that no id is reused
    rel = default_rel() if tessellation is None else check_rel(tessellation)
    bb = scene.bbox()
    diag = float(np.linalg.norm(np.array(bb.max, np.float64) - np.array(bb.min, np.float64)))
    tess = {"rel": rel, "tolerance": rel * diag, "shapes": []}
    for si, shape in enumerate(scene.shapes()):
        outer, mask = _unwrap_mask(mi, shape.bsdf(), source)  # a mask: its nested BSDF
        bsdf, wrapper = _unwrap_map(mi, outer, source)  # a normalmap / bumpmap: its nested BSDF
        alive.append((bsdf, wrapper, mask))
        ck = -1  # the shape's mask
        if mask is not None:
            if shape.emitter() is not None:
                raise SceneError(f"shape {_where(shape, source)}: its BSDF {_where(mask, source)} is a mask; masks on "
                                 f"area lights' shapes are not supported")
            if id(mask) not in mask_index:
                mask_index[id(mask)] = len(masks)
                masks.append(convert_mask(mi, mask, _where(mask, source)))
            ck = mask_index[id(mask)]
            if masks[ck].texels is not None and not (shape.is_mesh() and shape.has_vertex_texcoords()):
                raise SceneError(f"shape {_where(shape, source)}: its BSDF {_where(mask, source)} has a textured "
                                 f"opacity, which is supported on meshes with texture coordinates only")
        key = id(bsdf)  # BSDFs shared by reference become one material
        if key not in mat_index:
            n_tex = len(textures)
            kind, alb, eta, k, two, tex, bp = _convert_bsdf(mi, bsdf, source, textures)
            if tex is not None and len(textures) > n_tex:  # (a diffuse texture has no other textures)
                raise SceneError(f"BSDF {_where(bsdf, source)}: unexpected textured parameters")
            mat_index[key] = len(kinds)
            bsdf_params.append(bp)
            kinds.append(kind); albedos.append(alb); etas.append(eta); ks.append(k); twos.append(two)
            mat_names.append(bsdf.id() or f"bsdf{len(kinds)}")
            mat_tex.append(-1 if tex is None else len(textures))
            if tex is not None:
                textures.append(tex)
        tex = textures[mat_tex[mat_index[key]]] if mat_tex[mat_index[key]] >= 0 else None
        # a bitmap or checkerboard (a mesh_attribute or volume needs no uvs), or textured BSDF parameters
        textured = needs_uv(tex) or is_textured([bsdf_params[mat_index[key]]])
        mk = -1  # the shape's normal or bump map
        if wrapper is not None:
            if id(wrapper) not in map_index:
                map_index[id(wrapper)] = len(maps)
                maps.append(_convert_map(mi, wrapper, source))
            mk = map_index[id(wrapper)]
            what = f"shape {_where(shape, source)}: its BSDF {_where(wrapper, source)} has a " \
                   f"{'normal' if maps[mk].kind == 0 else 'bump'} map"
            if shape.emitter() is not None:
                raise SceneError(f"{what}; maps on area lights' shapes are not supported")
            if not shape.is_mesh():
                raise SceneError(f"{what}; maps on analytic shapes are not supported (only on meshes with texture "
                                 f"coordinates)")
            if not shape.has_vertex_texcoords():
                raise SceneError(f"{what} but the mesh has no texture coordinates")
        etex = None  # the area light's radiance texture (bitmap, checkerboard), None: a constant
        if shape.emitter() is not None:
            etex = area_radiance_texture(mi, shape.emitter(), _where(shape.emitter(), source))
            if etex is not None and not (shape.is_mesh() and shape.has_vertex_texcoords()):
                raise SceneError(f"shape {_where(shape, source)}: its area light's radiance is a texture (bitmap, "
                                 f"checkerboard), which is supported on meshes with texture coordinates only")
        dp = None
        if shape.is_mesh():
            pos = np.array(shape.vertex_positions_buffer(), dtype=np.float64).reshape(-1, 3)
            faces = np.array(shape.faces_buffer(), dtype=np.int64).reshape(-1, 3)
            if faces.size == 0:
                continue
            if not np.isfinite(pos).all():
                bad = int((~np.isfinite(pos)).any(1).sum())
                raise SceneError(f"shape {_where(shape, source)}: {bad} vertices are NaN or infinite")
            dp = functools.partial(mesh_partials, shape, pos, faces)  # dp/du, dp/dv in Mitsuba's face order
            if shape.has_flipped_normals():  # Mitsuba negates both normals at the hit: wind the other way
                faces = faces[:, ::-1]
            tri = pos[faces]
            cn = None
            if shape.has_vertex_normals():
                vn = np.array(shape.vertex_normals_buffer(), dtype=np.float64).reshape(-1, 3)
                cn = corner_normals(-vn if shape.has_flipped_normals() else vn, faces, tri)
                if cn is not None:
                    log.info("shape %s: shaded with its interpolated vertex normals", _where(shape, source))
            if textured and not shape.has_vertex_texcoords():
                raise SceneError(f"shape {_where(shape, source)}: its BSDF has a texture (bitmap, checkerboard) but the "
                                 f"mesh has no texture coordinates")
            uv_needed = textured or mk >= 0 or etex is not None or (ck >= 0 and masks[ck].texels is not None)
            uv = (np.array(shape.vertex_texcoords_buffer(), np.float32).reshape(-1, 2)[faces]
                  if uv_needed else np.zeros((len(faces), 3, 2), np.float32))
            attr = attribute_texture(mi, shape, tex, faces, _where(shape, source))
        else:
            attr = attribute_texture(mi, shape, tex, None, _where(shape, source))  # refuses a mesh_attribute
            if textured:
                raise SceneError(f"shape {_where(shape, source)}: bitmap textures on analytic shapes "
                                 f"are not supported (only on meshes with texture coordinates)")
            tri, info, cn = tessellate_shape(mi, shape, tess["tolerance"], _where(shape, source))
            tess["shapes"].append({"name": shape.id(), **info})
            log.info("%s: %s '%s' tessellated into %d triangles, max distance from the surface "
                     "%.3g <= %.3g (%.3g of the scene diagonal)", name, info["kind"], shape.id(),
                     info["triangles"], info["max_error"], tess["tolerance"], rel)
            uv = np.zeros((len(tri), 3, 2), np.float32)
        e = np.zeros(3, np.float32)
        if etex is not None:  # each triangle's mean radiance: its power (engine/scene/emission_texture.py)
            e = triangle_means(etex, uv)
            textures.append(etex)
        elif shape.emitter() is not None:
            em = shape.emitter()
            e = _color(mi.traverse(em), "radiance.value", f"emitter {_where(em, source)}")
        vs.append(tri)
        uvs.append(uv)
        attrs.append(attr)
        normals.append(cn)
        n = len(tri)
        tri_maps.append(np.full(n, mk, np.int32))
        tri_masks.append(np.full(n, ck, np.int32))
        # (computed below, where needed: a mapped mesh, or every shape where some BSDF may be anisotropic)
        dpdus.append((functools.partial(analytic_partials, mi, shape, tri) if dp is None else dp, mk >= 0, n))
        mats_of_tri.append(np.full(n, mat_index[key], np.int32))
        shape_of_tri.append(np.full(n, si, np.int32))
        emis.append(np.broadcast_to(e, (n, 3)))
        emit_tex.append(np.full(n, -1 if etex is None else len(textures) - 1, np.int32))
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
    tri_normals = None
    if any(cn is not None for cn in normals):  # shapes with face normals fill in their own
        tri_normals = np.concatenate([face_corner_normals(v) if cn is None else cn
                                      for v, cn in zip(vs, normals)])[keep].astype(np.float32)
    tri = tri[keep].astype(np.float32)

    pp, pi, spots, dirs, projs = [], [], [], [], []  # projs: per point light (texture index, tan) or None
    env = env_map = None
    for em in scene.emitters():
        cname = em.class_name()
        if cname == "AreaLight":
            continue
        if cname in ("ConstantBackgroundEmitter", "EnvironmentMapEmitter"):
            if env is not None or env_map is not None:
                raise SceneError(f"emitter {_where(em, source)}: only one environment (constant or envmap) is supported")
            if cname == "EnvironmentMapEmitter":
                env_map = convert_envmap(mi, em, _where(em, source))
            else:
                env = _color(mi.traverse(em), "radiance.value", f"emitter {_where(em, source)}")
            continue
        p = mi.traverse(em)
        what = f"emitter {_where(em, source)}"
        if cname == "DirectionalEmitter":
            m = np.array(mi.ScalarTransform4f(p["to_world"]).matrix, np.float64)
            d = m[:3, :3] @ np.array([0.0, 0.0, 1.0])
            dirs.append(np.concatenate([d / np.linalg.norm(d), _color(p, "irradiance.value", what)]))
            continue
        if cname not in ("PointLight", "SpotLight", "Projector"):
            raise SceneError(f"unsupported plugin: emitter {_where(em, source)}; supported: area "
                             f"lights on meshes and analytic shapes, point, spot, projector, directional, constant, "
                             f"envmap")
        if cname == "Projector":  # a point light through a frustum (engine/scene/emission_texture.py)
            pj = convert_projector(mi, em, _where(em, source))
            pp.append(pj["pos"])
            pi.append(pj["intensity"])
            spots.append((pj["frame"], (np.pi, np.pi)))
            textures.append(pj["tex"])
            projs.append((len(textures) - 1, pj["tan"]))
            continue
        projs.append(None)
        if cname == "PointLight":
            pp.append(np.array(p["position"], np.float32).reshape(3))
            pi.append(_color(p, "intensity.value", what))
            spots.append((np.eye(3), (np.pi, np.pi)))
            continue
        if "texture.data" in p:  # a uniform texture is not applied by Mitsuba either
            raise SceneError(f"{what}: a spot light's (bitmap) texture is not supported")
        m = np.array(mi.ScalarTransform4f(p["to_world"]).matrix, np.float64)
        lin = m[:3, :3]
        if not np.allclose(lin.T @ lin, np.eye(3), atol=1e-5):
            raise SceneError(f"{what}: only a rigid to_world (rotation and translation) is supported for spot lights")
        pp.append(m[:3, 3].astype(np.float32))
        pi.append(_color(p, "intensity.value", what))
        spots.append((lin, (np.radians(float(p["cutoff_angle"])), np.radians(float(p["beam_width"])))))
    spot_frame = spot_cone = None
    if any(c != (np.pi, np.pi) for _, c in spots) or any(projs):
        spot_frame = np.array([f for f, _ in spots], np.float32)
        spot_cone = np.array([c for _, c in spots], np.float32)
    proj = {}  # projectors among the point lights: their textures and frustums
    if any(projs):
        proj = dict(point_tex=np.array([-1 if q is None else q[0] for q in projs], np.int32),
                    proj_tan=np.array([np.zeros(2) if q is None else q[1] for q in projs], np.float32))
    tri_emit_tex = np.concatenate(emit_tex)[keep] if (np.concatenate(emit_tex) >= 0).any() else None

    sensors = scene.sensors()
    if not sensors:
        raise SceneError(f"{source}: the scene has no sensor")
    sen = sensors[0]
    kind = {"PerspectiveCamera": "perspective", "OrthographicCamera": "orthographic",  # engine/camera.py's kinds
            "ThinLensCamera": "thinlens"}.get(sen.class_name())
    if kind is None:
        raise SceneError(f"unsupported plugin: sensor {_where(sen, source)}; only perspective, orthographic, thinlens")
    sp = mi.traverse(sen)
    if kind == "perspective" and (float(sp["principal_point_offset_x"]) != 0
                                  or float(sp["principal_point_offset_y"]) != 0):
        raise SceneError(f"sensor {_where(sen, source)}: principal point offsets are not supported")
    w, h = (int(x) for x in sp["film.size"])
    if kind != "perspective" and ([int(x) for x in sp["film.crop_size"]] != [w, h]
                                  or any(int(x) for x in sp["film.crop_offset"])):
        raise SceneError(f"sensor {_where(sen, source)}: film crop windows are not supported")
    to_world = np.array(mi.ScalarTransform4f(sp["to_world"]).matrix, dtype=np.float64)
    if kind == "perspective":
        cam = Camera(to_world, float(sp["x_fov"]), w, h, float(sp["near_clip"]), float(sp["far_clip"]))
    elif kind == "orthographic":
        cam = Camera(to_world, 0.0, w, h, float(sp["near_clip"]), float(sp["far_clip"]), kind)
    else:
        cam = Camera(to_world, float(sp["x_fov"]), w, h, float(sp["near_clip"]), float(sp["far_clip"]), kind,
                     float(sp["aperture_radius"]), float(sp["focus_distance"]))
    # dp/du per triangle (engine/scene/frames.py), kept for normal and bump maps and where some
    # BSDF may be anisotropic (its tangent frame); analytic shapes' from Mitsuba's own
    aniso = is_anisotropic(bsdf_params)
    dpdus = [dp() if aniso or mapped else np.zeros((n, 2, 3), np.float32) for dp, mapped, n in dpdus]
    maps_kw = pack_maps(maps, tri_maps, dpdus, keep)
    if aniso and maps_kw["tri_dpdu"] is None:
        maps_kw["tri_dpdu"] = np.concatenate(dpdus)[keep].astype(np.float32)
    tex_arrays, means = pack_textures(textures, uvs, attrs, keep, np.concatenate(mats_of_tri)[keep], mat_tex)
    if (maps or any(m.texels is not None for m in masks)) and tex_arrays[0] is None:
        # the mapped or masked triangles' uvs, with no texture to bring them
        tex_arrays[0] = np.concatenate(uvs)[keep].astype(np.float32)
    tex_to_local, tex_depth = pack_volumes(textures)
    for i, mean in means.items():  # a mesh_attribute's mean colour, as a bitmap's mean texel
        albedos[i] = mean
        bsdf_params[i] = make_params(DIFFUSE, diffuse_reflectance=mean)
    mats = Materials(np.array(kinds, np.int32), np.array(albedos, np.float32),
                     np.array(etas, np.float32), np.array(ks, np.float32), np.array(twos, bool), mat_names,
                     np.array(mat_tex, np.int32) if textures else None, bsdf_params)
    s = Scene(name, source, tri[:, 0].copy(), tri[:, 1].copy(), tri[:, 2].copy(),
              np.concatenate(mats_of_tri)[keep], np.concatenate(shape_of_tri)[keep],
              np.ascontiguousarray(np.concatenate(emis)[keep], np.float32), mats,
              np.array(pp, np.float32).reshape(-1, 3), np.array(pi, np.float32).reshape(-1, 3),
              cam, shape_names, max_depth, dropped, tess if tess["shapes"] else None, *tex_arrays,
              None if env is None else np.asarray(env, np.float32), tri_normals=tri_normals,
              spot_frame=spot_frame, spot_cone=spot_cone,
              dir_lights=np.array(dirs, np.float32).reshape(-1, 6) if dirs else None,
              env_map=None if env_map is None else env_map[0], env_to_world=None if env_map is None else env_map[1],
              tex_to_local=tex_to_local, tex_depth=tex_depth, **maps_kw,
              tri_emit_tex=tri_emit_tex, **proj, **pack_masks(masks, tri_masks, keep))
    log.info("%s: %d triangles, %d materials, %d point lights, converted in %.2f s", name,
             s.num_triangles, len(kinds), len(pp), time.perf_counter() - t0)
    return s


# -- loading from a spec (built-in name, XML, Python file) ------------------------------
def scene_from_dict(d: dict, name: str, source: str, tessellation: float | None = None) -> Scene:
    """A Mitsuba scene dict, built without its integrator (engine/scene/parse.py), converted."""
    mi = set_variant("scalar_rgb")
    p = parse.load_dict(mi, d, source)
    s = convert_mitsuba_scene(mi, p.scene, name, source, 8 if p.max_depth is None else p.max_depth, tessellation)
    s.ignored_integrators = p.integrators
    return s


def scene_from_xml(path: Path, tessellation: float | None = None, params: dict | None = None) -> Scene:
    """A Mitsuba XML file, built without its integrator, converted. `params`: the values of its
    `$name`s (parse.xml_parameters: the --define values and the harmless ones photonbench
    supplies; None: those with no --define)."""
    if not path.is_file():
        raise SceneError(f"scene file not found: {path}")
    mi = set_variant("scalar_rgb")
    p = parse.load_xml(mi, path, parse.xml_parameters(path) if params is None else params)
    s = convert_mitsuba_scene(mi, p.scene, path.stem, str(path), 8 if p.max_depth is None else p.max_depth,
                              tessellation)
    s.ignored_integrators = p.integrators
    return s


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
