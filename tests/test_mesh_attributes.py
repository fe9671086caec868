"""Mitsuba's `mesh_attribute` texture as a diffuse reflectance (engine/scene/textures.py): the
kernel's `diffuse_albedo` at points of Mitsuba's own ray hits equals Mitsuba's
`eval_diffuse_reflectance` there, for per-vertex colours (blended with the hit's barycentrics)
and per-face colours (constant per triangle), float and 8-bit PLY properties, `scale`,
flipped normals, two-sided BSDFs and BSDFs shared by several meshes; what Mitsuba could not
evaluate is refused; the converted_dict helpers write meshes Mitsuba evaluates alike.

The converter's part (engine/scene/convert.py calling attribute_texture per shape and
pack_textures at the end) is reproduced here by `_convert`, line for line as proposed for
convert.py; `test_converter_agrees` compares it with the converter itself once the converter
passes attributes=True (skipped before)."""
from types import SimpleNamespace

import numpy as np
import pytest
import warp as wp

from engine.errors import SceneError
from engine.scene.textures import (FACE_ATTRIBUTE, VERTEX_ATTRIBUTE, MeshAttributeTexture, Textures,
                                   attribute_lookup, attribute_reflectance, attribute_texture,
                                   convert_diffuse_texture, diffuse_albedo, needs_uv, pack_textures,
                                   triangle_barycentrics, upload_textures, write_attribute_ply)


def _mi():
    import mitsuba as mi
    mi.set_variant("scalar_rgb")
    return mi


def load(mi, d):
    """As the converter's parser loads a scene: meshes kept apart (no merging of meshes that
    share a BSDF), in the dict's order."""
    return mi.load_dict(d, optimize=False)


# -- PLY files written here ----------------------------------------------------------------
def write_ply(path, verts, faces, vprops=(), vvals=None, fprops=(), fvals=None):
    """Binary PLY: float x y z, then per vertex the properties vprops [(type, name)] with values
    vvals (V, len(vprops)), per face the list of 3 int indices then fprops / fvals."""
    np_type = {"float": "<f4", "uchar": "u1"}
    vdt = [(n, "<f4") for n in "xyz"] + [(n, np_type[t]) for t, n in vprops]
    v = np.zeros(len(verts), vdt)
    for i, n in enumerate("xyz"):
        v[n] = verts[:, i]
    for j, (_, n) in enumerate(vprops):
        v[n] = vvals[:, j]
    fdt = [("n", "u1"), ("i", "<i4", (3,))] + [(n, np_type[t]) for t, n in fprops]
    f = np.zeros(len(faces), fdt)
    f["n"], f["i"] = 3, faces
    for j, (_, n) in enumerate(fprops):
        f[n] = fvals[:, j]
    head = (f"ply\nformat binary_little_endian 1.0\nelement vertex {len(v)}\n"
            + "".join(f"property float {n}\n" for n in "xyz") + "".join(f"property {t} {n}\n" for t, n in vprops)
            + f"element face {len(f)}\nproperty list uchar int vertex_indices\n"
            + "".join(f"property {t} {n}\n" for t, n in fprops) + "end_header\n")
    path.write_bytes(head.encode() + v.tobytes() + f.tobytes())
    return str(path)


def heightfield(n=4, seed=0, degenerate=False):
    """An n x n grid of quads over [0,1]^2 with a gentle random height, 2 n^2 triangles (plus
    one of zero area, whose three corners are one vertex, where `degenerate`)."""
    rng = np.random.default_rng(seed)
    x, y = np.meshgrid(np.linspace(0, 1, n + 1), np.linspace(0, 1, n + 1))
    v = np.stack([x.ravel(), y.ravel(), 0.08 * rng.standard_normal(x.size)], 1).astype(np.float32)
    i = np.arange((n + 1) ** 2).reshape(n + 1, n + 1)
    a, b, c, d = i[:-1, :-1].ravel(), i[:-1, 1:].ravel(), i[1:, :-1].ravel(), i[1:, 1:].ravel()
    f = np.concatenate([np.stack([a, b, d], 1), np.stack([a, d, c], 1)])
    if degenerate:
        f = np.concatenate([f[:3], [[5, 5, 5]], f[3:]])
    return v, f.astype(np.int32)


RGB_F = [("float", "r"), ("float", "g"), ("float", "b")]
RGB_U8 = [("uchar", "red"), ("uchar", "green"), ("uchar", "blue")]


def colours(count, u8, seed):
    rng = np.random.default_rng(seed)
    return rng.integers(0, 256, (count, 3)) if u8 else rng.uniform(0.02, 0.98, (count, 3)).astype(np.float32)


def attr_bsdf(name, scale=None, twosided=False):
    r = {"type": "mesh_attribute", "name": name}
    if scale is not None:
        r["scale"] = scale
    b = {"type": "diffuse", "reflectance": r}
    return {"type": "twosided", "bsdf": b} if twosided else b


def _to_world(mi):
    return mi.ScalarTransform4f().translate([0.3, -1.2, 0.7]).rotate([1, 2, 0.5], 35).scale([2.0, 1.3, 1.0])


# -- the converter's part, as proposed for engine/scene/convert.py -------------------------
def _convert(mi, mscene):
    """A loaded Mitsuba scene of meshes -> a Scene-like namespace (v0, v1, v2, tri_material,
    materials.tex / .kind / .albedo, tri_uv, tex_data, tex_info, tex_to_uv), the global index of
    each (shape id, face) and pack_textures' means, converted as convert_mitsuba_scene with the
    proposed lines (materials per BSDF, flipped winding, degenerate triangles dropped)."""
    mat_index, mat_tex, textures, albedos = {}, [], [], []
    vs, uvs, attrs, mats_of_tri, starts = [], [], [], [], {}
    for shape in mscene.shapes():
        bsdf = shape.bsdf()
        key = id(bsdf)
        if key not in mat_index:
            prefix = "brdf_0." if bsdf.class_name() == "TwoSidedBRDF" else ""
            params = mi.traverse(bsdf)
            tex = convert_diffuse_texture(mi, bsdf, params, prefix, bsdf.id(), attributes=True)
            mat_index[key] = len(mat_tex)
            mat_tex.append(-1 if tex is None else len(textures))
            albedos.append(np.broadcast_to(np.array(params[prefix + "reflectance.value"], np.float32).reshape(-1), 3)
                           if tex is None else tex[0].reshape(-1, 3).mean(0))
            if tex is not None:
                textures.append(tex)
        k = mat_tex[mat_index[key]]
        tex = textures[k] if k >= 0 else None
        pos = np.array(shape.vertex_positions_buffer(), np.float64).reshape(-1, 3)
        faces = np.array(shape.faces_buffer(), np.int64).reshape(-1, 3)
        if shape.has_flipped_normals():
            faces = faces[:, ::-1]
        uv = (np.array(shape.vertex_texcoords_buffer(), np.float32).reshape(-1, 2)[faces]
              if needs_uv(tex) else np.zeros((len(faces), 3, 2), np.float32))
        attr = attribute_texture(mi, shape, tex, faces, shape.id())
        starts[shape.id()] = sum(len(t) for t in vs)
        vs.append(pos[faces])
        uvs.append(uv)
        attrs.append(attr)
        mats_of_tri.append(np.full(len(faces), mat_index[key], np.int32))
    tri = np.concatenate(vs)
    keep = np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1) > 0
    tri_material = np.concatenate(mats_of_tri)[keep]
    (tri_uv, tex_data, tex_info, tex_to_uv), means = pack_textures(textures, uvs, attrs, keep, tri_material, mat_tex)
    for i, mean in means.items():
        albedos[i] = mean
    new_index = np.cumsum(keep) - 1
    tri = tri[keep].astype(np.float32)
    mats = SimpleNamespace(kind=np.zeros(len(mat_tex), np.int32), tex=np.array(mat_tex, np.int32) if textures else None,
                           albedo=np.array(albedos, np.float32))
    s = SimpleNamespace(v0=tri[:, 0].copy(), v1=tri[:, 1].copy(), v2=tri[:, 2].copy(), tri_material=tri_material,
                        materials=mats, tri_uv=tri_uv, tex_data=tex_data, tex_info=tex_info, tex_to_uv=tex_to_uv)
    return s, lambda sid, f: int(new_index[starts[sid] + f]), means, keep


@wp.kernel
def _albedo_kernel(tx: Textures, v0: wp.array(dtype=wp.vec3), v1: wp.array(dtype=wp.vec3),
                   v2: wp.array(dtype=wp.vec3), mat: wp.array(dtype=wp.int32), albedo: wp.array(dtype=wp.vec3),
                   prim: wp.array(dtype=wp.int32), p: wp.array(dtype=wp.vec3), out: wp.array(dtype=wp.vec3)):
    i = wp.tid()
    t = prim[i]
    out[i] = diffuse_albedo(tx, albedo[mat[t]], mat[t], t, v0[t], v1[t], v2[t], p[i])


def kernel_albedo(s, prims, points) -> np.ndarray:
    """diffuse_albedo on the CPU at points (n,3) of triangles prims (n,) of the converted s."""
    dev = "cpu"
    tx = upload_textures(s, dev)
    arr = [wp.array(np.ascontiguousarray(a, np.float32), dtype=wp.vec3, device=dev) for a in (s.v0, s.v1, s.v2)]
    out = wp.zeros(len(prims), dtype=wp.vec3, device=dev)
    inputs = [tx, *arr, wp.array(s.tri_material, dtype=wp.int32, device=dev),
              wp.array(s.materials.albedo, dtype=wp.vec3, device=dev),
              wp.array(np.asarray(prims, np.int32), dtype=wp.int32, device=dev),
              wp.array(np.asarray(points, np.float32), dtype=wp.vec3, device=dev), out]
    wp.launch(_albedo_kernel, len(prims), inputs=inputs, device=dev)
    return out.numpy().astype(np.float64)


def mitsuba_hits(mi, mscene, count=120, seed=7):
    """Mitsuba's own surface interactions at random barycentric points of random faces of every
    shape (and near its corners and edges): rays along each face's normal from above onto the
    point. -> [(si, shape id)]"""
    rng = np.random.default_rng(seed)
    hits = []
    for shape in mscene.shapes():
        pos = np.array(shape.vertex_positions_buffer(), np.float64).reshape(-1, 3)
        faces = np.array(shape.faces_buffer(), np.int64).reshape(-1, 3)
        for j in range(count):
            f = int(rng.integers(len(faces)))
            tri = pos[faces[f]]
            n = np.cross(tri[1] - tri[0], tri[2] - tri[0])
            if np.linalg.norm(n) == 0:
                continue
            n /= np.linalg.norm(n)
            w = rng.dirichlet((1.0, 1.0, 1.0)) if j % 3 else np.array([1 - 2e-4, 1e-4, 1e-4])[rng.permutation(3)]
            if j % 7 == 0:  # near an edge
                w = np.array([rng.uniform(0.01, 0.99), 0.0, 0.0]); w[1] = 1 - w[0] - 1e-5; w[2] = 1e-5
            p = w @ tri
            si = mscene.ray_intersect(mi.Ray3f(mi.Point3f(*(p + 0.05 * n)), mi.Vector3f(*(-n))))
            assert si.is_valid()
            hits.append((si, si.shape.id()))
    return hits


def compare_with_mitsuba(mi, mscene, exact_faces=True):
    """diffuse_albedo at Mitsuba's hits against its eval_diffuse_reflectance: max relative error."""
    s, index, means, _ = _convert(mi, mscene)
    hits = mitsuba_hits(mi, mscene)
    prims = [index(sid, si.prim_index) for si, sid in hits]
    points = np.array([np.array(si.p, np.float64).reshape(3) for si, _ in hits])
    want = np.array([np.array(si.shape.bsdf().eval_diffuse_reflectance(si), np.float64).reshape(-1)[:3]
                     for si, _ in hits])
    got = kernel_albedo(s, prims, points)
    err = np.abs(got - want) / np.maximum(1.0, np.abs(want))
    # the host-side reference agrees as well
    for i, (si, _) in enumerate(hits[:40]):
        k = s.materials.tex[s.tri_material[prims[i]]]
        if k < 0:
            continue
        off, filt = int(s.tex_info[k][0]), int(s.tex_info[k][4])
        corners = s.tex_data[off + 3 * prims[i]:off + 3 * prims[i] + 3]
        bary = triangle_barycentrics(s.v0[prims[i]], s.v1[prims[i]], s.v2[prims[i]], points[i])
        host = attribute_lookup(corners, bary, filt)
        assert np.abs(host - want[i]).max() <= 1e-5 * max(1.0, np.abs(want[i]).max())
    face = np.array([s.materials.tex[s.tri_material[p]] >= 0 and s.tex_info[s.materials.tex[s.tri_material[p]]][4]
                     == FACE_ATTRIBUTE for p in prims])
    if exact_faces and face.any():  # a face colour times scale: bit for bit
        np.testing.assert_array_equal(got[face], want[face])
    return float(err.max()), s, means, hits, want


# -- tests ---------------------------------------------------------------------------------
@pytest.mark.parametrize("u8, scale, flip, twosided", [
    (False, None, False, False), (False, 0.7, True, False), (True, None, False, True), (True, 0.003, True, True)])
def test_vertex_colours_match_mitsuba(tmp_path, u8, scale, flip, twosided):
    mi = _mi()
    v, f = heightfield()
    path = write_ply(tmp_path / "m.ply", v, f, RGB_U8 if u8 else RGB_F, colours(len(v), u8, 1))
    shape = {"type": "ply", "filename": path, "to_world": _to_world(mi), "flip_normals": flip,
             "bsdf": attr_bsdf("vertex_color", scale, twosided)}
    mscene = load(mi, {"type": "scene", "m": shape})
    if u8:  # Mitsuba 3.9.1 keeps 8-bit PLY colours as they are, 0..255
        assert np.array(mscene.shapes()[0].attribute_buffer("vertex_color")).max() > 100
    err, s, means, hits, want = compare_with_mitsuba(mi, mscene)
    assert err <= 1e-5, err
    (off, n, h, wrap, filt), = s.tex_info
    assert (off, n, h, filt) == (0, len(f), 3, VERTEX_ATTRIBUTE) and len(s.tex_data) == 3 * len(f)
    assert len(np.unique(np.round(want, 4), axis=0)) > 0.6 * len(want)  # genuinely interpolated
    buf = np.array(mscene.shapes()[0].attribute_buffer("vertex_color"), np.float64).reshape(-1, 3)
    np.testing.assert_allclose(means[0], buf[f].mean((0, 1)) * (1 if scale is None else scale), rtol=1e-5)


@pytest.mark.parametrize("u8, scale", [(False, None), (True, 0.002)])
def test_face_colours_match_mitsuba(tmp_path, u8, scale):
    mi = _mi()
    v, f = heightfield(seed=2)
    path = write_ply(tmp_path / "m.ply", v, f, fprops=RGB_U8 if u8 else RGB_F, fvals=colours(len(f), u8, 3))
    mscene = load(mi, {"type": "scene", "m": {"type": "ply", "filename": path, "to_world": _to_world(mi),
                                                  "bsdf": attr_bsdf("face_color", scale)}})
    err, s, _, hits, want = compare_with_mitsuba(mi, mscene)  # (bit for bit, inside)
    assert err == 0.0
    assert s.tex_info[0][4] == FACE_ATTRIBUTE
    by_face = {}
    for (si, _), w in zip(hits, want):  # constant over each triangle
        by_face.setdefault(si.prim_index, []).append(w)
    assert any(len(x) > 1 for x in by_face.values())
    assert all(np.ptp(np.array(x), 0).max() == 0 for x in by_face.values())


def test_one_channel_attribute_is_grey(tmp_path):
    mi = _mi()
    v, f = heightfield(seed=4)
    vals = np.random.default_rng(5).uniform(0.1, 0.9, (len(v), 1)).astype(np.float32)
    path = write_ply(tmp_path / "m.ply", v, f, [("float", "w_0")], vals)
    mscene = load(mi, {"type": "scene", "m": {"type": "ply", "filename": path,
                                                  "bsdf": attr_bsdf("vertex_w", 0.5)}})
    err, _, _, _, want = compare_with_mitsuba(mi, mscene)
    assert err <= 1e-5 and np.ptp(want, 1).max() == 0


def test_shared_bsdf_several_meshes_with_other_textures(tmp_path):
    """Two meshes sharing one vertex_color BSDF (each its own colours, one with a triangle of
    zero area that the converter drops), a face_color mesh, a constant and a checkerboard
    rectangle: one attribute table after the checkerboard's texels, every lookup as Mitsuba's."""
    mi = _mi()
    T = mi.ScalarTransform4f
    v, f = heightfield(degenerate=True)
    v2, f2 = heightfield(3, seed=9)
    a = write_ply(tmp_path / "a.ply", v, f, RGB_F, colours(len(v), False, 11))
    b = write_ply(tmp_path / "b.ply", v2, f2, RGB_U8, colours(len(v2), True, 12))
    c = write_ply(tmp_path / "c.ply", v2, f2, fprops=RGB_F, fvals=colours(len(f2), False, 13))
    checker = {"type": "diffuse", "reflectance": {"type": "checkerboard", "to_uv": T().scale([3, 3, 1])}}
    mscene = load(mi, {
        "type": "scene", "shared": attr_bsdf("vertex_color", 0.9),
        "a": {"type": "ply", "filename": a, "bsdf": {"type": "ref", "id": "shared"}},
        "k": {"type": "rectangle", "to_world": T().translate([5, 0, 0]), "bsdf": checker},
        "b": {"type": "ply", "filename": b, "to_world": T().translate([2, 0, 0]),
              "bsdf": {"type": "ref", "id": "shared"}},
        "r": {"type": "rectangle", "to_world": T().translate([-3, 0, 0]), "bsdf": {"type": "diffuse"}},
        "c": {"type": "ply", "filename": c, "to_world": T().translate([0, 3, 0]), "flip_normals": True,
              "bsdf": attr_bsdf("face_color", 1.5, twosided=True)}})
    err, s, means, hits, _ = compare_with_mitsuba(mi, mscene)
    assert err <= 1e-5, err
    n = len(s.v0)
    assert n == 2 * 16 + 2 * 18 + 2 * 2  # the degenerate triangle dropped
    assert {si.shape.id() for si, _ in hits} == {"a", "b", "c", "k", "r"}
    info = s.tex_info
    assert [int(x) for x in info[:, 4]] == [VERTEX_ATTRIBUTE, 2, FACE_ATTRIBUTE]  # texture order: materials' order
    assert info[1, 0] == 0 and info[0, 0] == info[2, 0] == 2 and (info[[0, 2], 1] == n).all()
    assert len(s.tex_data) == 2 + 3 * n  # the table stored once
    assert sorted(means) == [0, 3]  # materials: shared, checker, constant, face


def test_pack_textures_as_the_converter_without_attributes():
    """Without mesh attributes pack_textures gives the converter's arrays exactly."""
    mi = _mi()
    from engine.scene.convert import scene_from_dict
    T = mi.ScalarTransform4f
    checker = {"type": "diffuse", "reflectance": {"type": "checkerboard", "to_uv": T().scale([2, 5, 1])}}
    bitmap = {"type": "diffuse", "reflectance": {"type": "bitmap", "bitmap": mi.Bitmap(
        np.random.default_rng(1).uniform(0, 1, (3, 5, 3)).astype(np.float32)), "raw": True}}
    d = {"type": "scene", "sensor": {"type": "perspective", "film": {"type": "hdrfilm", "width": 8, "height": 8}},
         "a": {"type": "rectangle", "bsdf": checker}, "b": {"type": "cube", "bsdf": {"type": "diffuse"}},
         "c": {"type": "rectangle", "to_world": T().translate([3, 0, 0]), "bsdf": bitmap}}
    ref = scene_from_dict(d, "t", "test")
    s, _, means, _ = _convert(mi, load(mi, d))
    assert means == {}
    for k in ("tri_uv", "tex_data", "tex_info", "tex_to_uv"):
        np.testing.assert_array_equal(getattr(s, k), getattr(ref, k))
    np.testing.assert_array_equal(s.materials.tex, ref.materials.tex)


def test_refused(tmp_path):
    mi = _mi()
    v, f = heightfield()
    rgba = write_ply(tmp_path / "rgba.ply", v, f, RGB_F + [("float", "a")],
                     np.random.default_rng(0).uniform(0, 1, (len(v), 4)).astype(np.float32))
    plain = write_ply(tmp_path / "plain.ply", v, f)

    def convert(shape):
        return _convert(mi, load(mi, {"type": "scene", "m": shape}))

    with pytest.raises(SceneError, match=r"MeshAttribute.*'vertex_color'.*1 or 3 channels"):
        convert({"type": "ply", "filename": rgba, "bsdf": attr_bsdf("vertex_color")})  # Mitsuba: error at eval
    with pytest.raises(SceneError, match=r"MeshAttribute.*no attribute 'face_color'.*vertex_color"):
        convert({"type": "ply", "filename": rgba, "bsdf": attr_bsdf("face_color")})
    with pytest.raises(SceneError, match=r"MeshAttribute.*no attribute 'vertex_color'.*none"):
        convert({"type": "ply", "filename": plain, "bsdf": attr_bsdf("vertex_color")})
    with pytest.raises(SceneError, match=r"MeshAttribute.*no attribute"):
        convert({"type": "rectangle", "bsdf": attr_bsdf("vertex_color")})  # a mesh in Mitsuba 3.9.1
    # an analytic shape (tessellated by the converter): refused before tessellation
    sphere = mi.load_dict({"type": "sphere", "bsdf": attr_bsdf("vertex_color")})
    tex = convert_diffuse_texture(mi, sphere.bsdf(), mi.traverse(sphere.bsdf()), "", "b", attributes=True)
    assert isinstance(tex, MeshAttributeTexture) and tex.name == "vertex_color" and tex.scale == 1.0
    with pytest.raises(SceneError, match=r"shape s in x.*MeshAttribute.*only meshes") as e:
        attribute_texture(mi, sphere, tex, None, "s in x")
    assert "\n" not in str(e.value)
    assert attribute_texture(mi, sphere, None, None, "s") is None  # no texture: nothing to read
    # a converter that does not call attribute_texture keeps refusing it, naming the plugin
    b = mi.load_dict(attr_bsdf("vertex_color", twosided=True))
    with pytest.raises(SceneError, match=r"unsupported plugin: texture MeshAttribute.*bitmap, checkerboard"):
        convert_diffuse_texture(mi, b, mi.traverse(b), "brdf_0.", "b")


def test_converted_dict_meshes_evaluate_alike(tmp_path):
    """write_attribute_ply + attribute_reflectance (for reference/mitsuba.py's converted_dict):
    Mitsuba evaluates the written meshes as the engine does."""
    mi = _mi()
    v, f = heightfield(seed=6)
    a = write_ply(tmp_path / "a.ply", v, f, RGB_U8, colours(len(v), True, 21))
    c = write_ply(tmp_path / "c.ply", v, f, fprops=RGB_F, fvals=colours(len(f), False, 22))
    T = mi.ScalarTransform4f
    mscene = load(mi, {"type": "scene",
                           "a": {"type": "ply", "filename": a, "flip_normals": True,
                                 "bsdf": attr_bsdf("vertex_color", 0.004)},
                           "c": {"type": "ply", "filename": c, "to_world": T().translate([2, 0, 0]),
                                 "bsdf": attr_bsdf("face_color", 0.5, twosided=True)}})
    s, _, _, _ = _convert(mi, mscene)
    d = {"type": "scene"}
    for mat in range(len(s.materials.tex)):
        sel = np.flatnonzero(s.tri_material == mat)
        path = tmp_path / f"mesh{mat}.ply"
        assert write_attribute_ply(path, s, sel)
        refl = attribute_reflectance(s, int(s.materials.tex[mat]))
        assert refl["name"] == ("vertex_color" if mat == 0 else "face_color")
        d[f"mesh{mat}"] = {"type": "ply", "filename": str(path), "face_normals": True,
                           "bsdf": {"type": "diffuse", "reflectance": refl}}
    back = load(mi, d)
    hits = mitsuba_hits(mi, back, 60, seed=3)
    s2, index2, _, _ = _convert(mi, back)
    for k in ("v0", "v1", "v2", "tex_data"):
        np.testing.assert_array_equal(getattr(s2, k), getattr(s, k))
    want = np.array([np.array(si.shape.bsdf().eval_diffuse_reflectance(si), np.float64).reshape(-1)[:3]
                     for si, _ in hits])
    got = kernel_albedo(s, [index2(sid, si.prim_index) for si, sid in hits],
                        np.array([np.array(si.p).reshape(3) for si, _ in hits]))
    assert (np.abs(got - want) / np.maximum(1.0, np.abs(want))).max() <= 1e-5
    # a material without a mesh attribute: nothing written
    s.materials.tex = np.array([-1, s.materials.tex[1]], np.int32)
    assert not write_attribute_ply(tmp_path / "none.ply", s, np.flatnonzero(s.tri_material == 0))
    assert not (tmp_path / "none.ply").exists()


def test_converter_agrees(tmp_path):
    """Once engine/scene/convert.py calls attribute_texture and pack_textures (the lines in this
    module's `_convert`), its Scene equals `_convert`'s."""
    mi = _mi()
    from engine.scene.convert import scene_from_dict
    v, f = heightfield(degenerate=True)
    a = write_ply(tmp_path / "a.ply", v, f, RGB_F, colours(len(v), False, 31))
    c = write_ply(tmp_path / "c.ply", v, f, fprops=RGB_F, fvals=colours(len(f), False, 32))
    T = mi.ScalarTransform4f
    d = {"type": "scene", "sensor": {"type": "perspective", "film": {"type": "hdrfilm", "width": 8, "height": 8}},
         "a": {"type": "ply", "filename": a, "flip_normals": True, "bsdf": attr_bsdf("vertex_color", 0.8)},
         "k": {"type": "rectangle", "to_world": T().translate([3, 0, 0]),
               "bsdf": {"type": "diffuse", "reflectance": {"type": "checkerboard"}}},
         "c": {"type": "ply", "filename": c, "to_world": T().translate([0, 3, 0]), "bsdf": attr_bsdf("face_color")}}
    try:
        ref = scene_from_dict(d, "t", "test")
    except SceneError as e:
        if "MeshAttribute" in str(e):
            pytest.skip("engine/scene/convert.py does not convert mesh_attribute yet")
        raise
    s, _, means, _ = _convert(mi, load(mi, d))
    for k in ("v0", "v1", "v2", "tri_material", "tri_uv", "tex_data", "tex_info", "tex_to_uv"):
        np.testing.assert_array_equal(getattr(ref, k), getattr(s, k))
    np.testing.assert_array_equal(ref.materials.tex, s.materials.tex)
    np.testing.assert_allclose(ref.materials.albedo, s.materials.albedo, rtol=1e-6)
    for i, mean in means.items():
        np.testing.assert_allclose(ref.materials.params[i]["diffuse_reflectance"], mean, rtol=1e-6)


# -- once the converter converts mesh_attribute (skipped before) ---------------------------
def _render_scene(mi, tmp_path, swap=False):
    T = mi.ScalarTransform4f
    v, f = heightfield(8, seed=41)
    v[:, 2] *= 0.5
    cv, cf = colours(len(v), False, 42), colours(len(f), False, 43)
    if swap:  # the same colours on the other vertices / faces
        cv, cf = cv[::-1].copy(), cf[::-1].copy()
    a = write_ply(tmp_path / f"a{int(swap)}.ply", v, f, RGB_F, cv)
    c = write_ply(tmp_path / f"c{int(swap)}.ply", v, f, fprops=RGB_U8, fvals=(cf * 255).astype(np.uint8))
    return {"type": "scene", "integrator": {"type": "direct"},
            "sensor": {"type": "perspective", "fov": 50,
                       "to_world": T().look_at(origin=[1.0, -0.4, 2.6], target=[1.0, 0.5, 0], up=[0, 1, 0]),
                       "film": {"type": "hdrfilm", "width": 32, "height": 32, "rfilter": {"type": "box"}},
                       "sampler": {"type": "independent", "sample_count": 64}},
            "a": {"type": "ply", "filename": a, "bsdf": attr_bsdf("vertex_color", 0.9)},
            "c": {"type": "ply", "filename": c, "to_world": T().translate([1.05, 0, 0]),
                  "bsdf": attr_bsdf("face_color", 1 / 255, twosided=True)},
            "light": {"type": "point", "position": [1.0, 0.4, 1.8], "intensity": {"type": "rgb", "value": [10.0] * 3}}}


def _converted(d):
    from engine.scene.convert import scene_from_dict
    try:
        return scene_from_dict(d, "t", "test")
    except SceneError as e:
        if "MeshAttribute" in str(e):
            pytest.skip("engine/scene/convert.py does not convert mesh_attribute yet")
        raise


def test_direct_render_matches_mitsuba(tmp_path):
    from engine.direct import render_direct
    from engine.tracer import Tracer
    from harness.report.metrics import relmse
    from reference.mitsuba import render
    mi = _mi()
    d = _render_scene(mi, tmp_path)
    ours, _ = render_direct(Tracer(_converted(d), "local-stack", "cpu"), spp=64)
    ref, _ = render(load(mi, d), spp=64)
    assert float(ref.mean()) > 0.05
    good = relmse(ours, ref)
    swapped, _ = render_direct(Tracer(_converted(_render_scene(mi, tmp_path, swap=True)), "local-stack", "cpu"), spp=64)
    bad = relmse(swapped, ref)
    print(f"relMSE mesh_attribute vs Mitsuba direct: {good:.3g}; colours moved: {bad:.3g}")
    assert good < 0.01 and bad > 30 * good


def test_converted_dict_renders_alike(tmp_path):
    """reference.mitsuba.converted_dict writes the attributes back: Mitsuba renders the
    converted scene as the original (skipped until converted_dict writes mesh_attribute)."""
    from harness.report.metrics import relmse
    from reference.mitsuba import converted_dict, render, to_mitsuba_transforms
    mi = _mi()
    d = _render_scene(mi, tmp_path)
    back = converted_dict(_converted(d))
    if "mesh_attribute" not in str(back):
        pytest.skip("reference/mitsuba.py's converted_dict does not write mesh_attribute yet")
    back["integrator"] = {"type": "direct"}
    back["sensor"]["to_world"] = mi.ScalarTransform4f(back["sensor"]["to_world"])
    to_mitsuba_transforms(mi, back)
    a, _ = render(load(mi, d), spp=64, seed=1)
    b, _ = render(mi.load_dict(back), spp=64, seed=1)
    assert relmse(b, a) < 0.005
