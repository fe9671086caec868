"""Mitsuba's own scenes: analytic shapes (sphere, disk, cylinder) become triangles to a stated
accuracy, bitmap textures on diffuse reflectance, a constant environment; Mitsuba on the
converted scene (`load_mitsuba(..., as_converted=True)`) is the ground truth.

The scene: Mitsuba's Cornell box written as XML with a mirror and a glass `type="sphere"`
(radius 0.32) in place of the boxes. Default accuracy: 1e-3 of the bounding-box diagonal
(3.46e-3 here), met by geodesic spheres of frequency 6 (720 triangles, bound 2.5e-3).
Bounds, at 32x32 with 1M photons, radius 0.02, 64 eye spp, max_depth 8, against Mitsuba's
path tracer on the converted scene with 8192 spp: mean within 2% (measured 1.005), relMSE
under 0.01 (measured 0.002-0.005 over seeds 1-5, mean 0.997-1.006; two 8192-spp Mitsuba renders differ by 0.0007). Mitsuba on
the scene as written (smooth analytic spheres) is ~1.7% brighter than on the faceted
triangles, which is why the comparison uses the converted scene.
"""
import json

import numpy as np
import pytest

from engine.errors import SceneError
from engine.scene import DIELECTRIC, MIRROR, load_scene, scene_from_dict
from engine.scene.tessellate import DEFAULT_REL, geodesic_sphere, sphere_error
from harness.bench.agreement import hit_agreement
from harness.report.metrics import mean_ratio, relmse
from reference.mitsuba import converted_dict, load_mitsuba, ray_intersect, render

RES = 32
DEPTH = 8
SPHERES = {"mirrorsphere": ((-0.42, -0.68, -0.25), 0.32), "glasssphere": ((0.42, -0.68, 0.3), 0.32)}


def _matrix(t) -> str:
    import mitsuba as mi
    return " ".join(f"{x:.9g}" for x in np.array(mi.ScalarTransform4f(t).matrix, np.float64).reshape(-1))


def write_cbox_spheres(path, res=RES, depth=DEPTH):
    """Mitsuba's Cornell box walls and light as XML, with a mirror and a glass sphere."""
    import mitsuba as mi
    mi.set_variant("scalar_rgb")
    d = mi.cornell_box()
    s = d["sensor"]
    out = ['<scene version="3.0.0">',
           f'<integrator type="path"><integer name="max_depth" value="{depth}"/></integrator>',
           f'<sensor type="perspective"><float name="fov" value="{s["fov"]}"/>'
           f'<string name="fov_axis" value="smaller"/><float name="near_clip" value="0.001"/>'
           f'<transform name="to_world"><matrix value="{_matrix(s["to_world"])}"/></transform>'
           f'<film type="hdrfilm"><integer name="width" value="{res}"/><integer name="height" value="{res}"/>'
           f'<rfilter type="box"/></film></sensor>']
    for name in ("white", "red", "green"):
        v = " ".join(str(x) for x in d[name]["reflectance"]["value"])
        out.append(f'<bsdf type="diffuse" id="{name}"><rgb name="reflectance" value="{v}"/></bsdf>')
    for name in ("floor", "ceiling", "back", "green-wall", "red-wall", "light"):
        sh = d[name]
        body = (f'<transform name="to_world"><matrix value="{_matrix(sh["to_world"])}"/></transform>'
                f'<ref id="{sh["bsdf"]["id"]}"/>')
        if "emitter" in sh:
            v = " ".join(str(x) for x in sh["emitter"]["radiance"]["value"])
            body += f'<emitter type="area"><rgb name="radiance" value="{v}"/></emitter>'
        out.append(f'<shape type="rectangle" id="{name}">{body}</shape>')
    for name, bsdf in (("mirrorsphere", "conductor"), ("glasssphere", "dielectric")):
        (x, y, z), r = SPHERES[name]
        out.append(f'<shape type="sphere" id="{name}"><point name="center" x="{x}" y="{y}" z="{z}"/>'
                   f'<float name="radius" value="{r}"/><bsdf type="{bsdf}"/></shape>')
    out.append("</scene>")
    path.write_text("\n".join(out))
    return path


@pytest.fixture(scope="module")
def cbox(tmp_path_factory):
    return str(write_cbox_spheres(tmp_path_factory.mktemp("cbox") / "cbox.xml"))


def _sphere_tris(scene, name):
    si = scene.shape_names.index(name)
    sel = scene.tri_shape == si
    return np.stack([scene.v0[sel], scene.v1[sel], scene.v2[sel]], 1).astype(np.float64)


def test_cbox_spheres_loads(cbox):
    s = load_scene(cbox)
    t = s.tessellation
    assert t["rel"] == DEFAULT_REL
    assert [x["name"] for x in t["shapes"]] == ["mirrorsphere", "glasssphere"]
    assert all(x["kind"] == "sphere" and x["max_error"] <= t["tolerance"] for x in t["shapes"])
    assert s.num_triangles == 12 + sum(x["triangles"] for x in t["shapes"])
    kinds = {s.shape_names[i]: s.materials.kind[s.tri_material[s.tri_shape == i][0]]
             for i in range(len(s.shape_names))}
    assert kinds["mirrorsphere"] == MIRROR and kinds["glasssphere"] == DIELECTRIC
    # the cache keeps the tessellation record
    assert load_scene(cbox).tessellation == t


@pytest.mark.parametrize("rel", [1e-2, DEFAULT_REL, 1e-4])
def test_tessellation_error_below_accuracy(cbox, rel):
    """Every point of a sphere's triangles is within rel * diagonal of the analytic sphere,
    and the tessellation is the coarsest geodesic sphere that meets it."""
    s = load_scene(cbox, tessellation=rel)
    tol = s.tessellation["tolerance"]
    bb = s.bounds
    assert abs(tol - rel * np.linalg.norm(bb[1] - bb[0])) < 1e-3 * tol
    rng = np.random.default_rng(0)
    for name, (c, r) in SPHERES.items():
        tri = _sphere_tris(s, name)
        u = rng.random((len(tri), 64, 2))
        u = np.where(u.sum(-1, keepdims=True) > 1, 1 - u, u)  # uniform on each triangle
        p = tri[:, None, 0] + u[..., :1] * (tri[:, None, 1] - tri[:, None, 0]) + u[..., 1:] * (tri[:, None, 2] - tri[:, None, 0])
        centroid = tri.mean(1)[:, None]
        pts = np.concatenate([p, tri, centroid], 1)
        err = np.abs(np.linalg.norm(pts - np.array(c), axis=-1) - r).max()
        assert err <= tol, (name, err, tol)
        info = next(x for x in s.tessellation["shapes"] if x["name"] == name)
        assert err <= info["max_error"] * (1 + 1e-4) + 1e-6  # the logged bound holds
        n = info["frequency"]
        assert n == 1 or sphere_error(*geodesic_sphere(n - 1)) * r > tol  # coarsest that meets it
        print(f"rel {rel}: {name} frequency {n}, {len(tri)} triangles, measured {err:.3g} <= bound "
              f"{info['max_error']:.3g} <= tolerance {tol:.3g}")


def test_geodesic_sphere_is_watertight():
    v, f = geodesic_sphere(7)
    e = np.sort(np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]), 1)
    _, counts = np.unique(e, axis=0, return_counts=True)
    assert len(f) == 20 * 49 and (counts == 2).all()  # every edge shared by exactly two faces


def test_bad_tessellation_refused(cbox, monkeypatch):
    with pytest.raises(SceneError, match="tessellation"):
        load_scene(cbox, tessellation=0)
    monkeypatch.setenv("PHOTONBENCH_TESSELLATION", "0.01")
    assert load_scene(cbox).tessellation["rel"] == 0.01


def _scene(**shapes):
    d = {"type": "scene", "sensor": {"type": "perspective", "film": {"type": "hdrfilm", "width": 8, "height": 8}}}
    d.update(shapes)
    return d


def _orientation_cases():
    import mitsuba as mi
    mi.set_variant("scalar_rgb")
    T = mi.ScalarTransform4f
    emit = {"type": "area", "radiance": {"type": "rgb", "value": [1.0, 2.0, 3.0]}}
    return {
        "sphere": {"type": "sphere", "center": [0.2, 0.1, -0.3], "radius": 0.7},
        "sphere-flipped-emitter": {"type": "sphere", "radius": 0.5, "flip_normals": True, "emitter": emit},
        "disk": {"type": "disk", "to_world": T().translate([0, 1, 0]).rotate([1, 0, 0], 60).scale([2, 1, 1])},
        "disk-mirrored": {"type": "disk", "to_world": T().scale([-1, 1, 1]), "emitter": emit},
        "disk-flipped": {"type": "disk", "flip_normals": True},
        "cylinder": {"type": "cylinder", "p0": [0, 0, 0], "p1": [0.3, 1.0, 0.2], "radius": 0.25},
        "cylinder-flipped": {"type": "cylinder", "radius": 0.5, "flip_normals": True},
    }


@pytest.mark.parametrize("case", list(_orientation_cases()))
def test_shapes_face_like_mitsuba(case):
    """Our triangles' geometric normals point where Mitsuba's analytic normals point (so
    one-sided BSDFs, dielectrics and emitters face the same way), disks and cylinders have
    their rim vertices on the true rim, and an emitting shape emits from all its triangles."""
    import mitsuba as mi
    shape = _orientation_cases()[case]
    s = scene_from_dict(_scene(thing=shape), case, "test.py")
    info = s.tessellation["shapes"][0]
    tol = s.tessellation["tolerance"]
    assert info["max_error"] <= tol and info["triangles"] == s.num_triangles
    ms = mi.load_dict(_scene(thing=shape), optimize=False)
    tri = np.stack([s.v0, s.v1, s.v2], 1).astype(np.float64)
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    c = tri.mean(1)
    for i in np.linspace(0, len(tri) - 1, 40).astype(int):
        # from just behind the triangle along its normal: the true surface is right there
        o = c[i] - 5 * tol * n[i]
        si = ms.ray_intersect(mi.Ray3f(mi.ScalarPoint3f(o), mi.ScalarVector3f(n[i])))
        assert si.is_valid() and si.t < 10 * tol, (case, i)
        assert np.dot(np.array(si.n), n[i]) > 0.9, (case, i, np.array(si.n), n[i])
    emits = "emitter" in shape
    assert (s.tri_emission.max(1) > 0).all() == emits
    if emits:
        np.testing.assert_allclose(s.tri_emission[0], [1, 2, 3], rtol=1e-6)
    if info["kind"] != "sphere":  # the fewest rim segments (>= 8) that meet the tolerance
        segs = info["segments"]
        radial = info["max_error"] / (1 - np.cos(np.pi / segs))
        assert segs == 8 or radial * (1 - np.cos(np.pi / (segs - 1))) > tol


def test_converted_dict_round_trips(cbox):
    """Mitsuba's view of the converted scene converts back to the same arrays."""
    import mitsuba as mi
    s = load_scene(cbox, RES, RES)
    d = converted_dict(s)
    mi.set_variant("scalar_rgb")
    d["sensor"]["to_world"] = mi.ScalarTransform4f(d["sensor"]["to_world"])
    t = scene_from_dict(d, "back", "converted")
    assert t.tessellation is None  # meshes only now
    key = lambda x: np.lexsort(np.concatenate([x.v0, x.v1, x.v2], 1).T)  # noqa: E731
    a, b = key(s), key(t)
    for f in ("v0", "v1", "v2", "tri_emission"):
        np.testing.assert_array_equal(getattr(s, f)[a], getattr(t, f)[b])
    for f in ("kind", "albedo", "eta", "k", "twosided"):
        np.testing.assert_array_equal(getattr(s.materials, f)[s.tri_material[a]],
                                      getattr(t.materials, f)[t.tri_material[b]])
    np.testing.assert_allclose(t.camera.to_world, s.camera.to_world, atol=1e-6)
    assert (t.camera.x_fov, t.camera.width, t.max_depth) == pytest.approx((s.camera.x_fov, RES, DEPTH))


def test_trace_matches_mitsuba_on_converted(cbox):
    from engine.tracer import Tracer
    res = 48
    scene = load_scene(cbox, res, res)
    hits = Tracer(scene, "local-stack", "cpu").trace_primary()
    o, d = scene.camera.pixel_centre_rays()
    t_ref, _ = ray_intersect(load_mitsuba(cbox, width=res, height=res, as_converted=True), o, d)
    a = hit_agreement(scene, o, d, hits["t"], t_ref)
    assert a["hits"] > 0.5 * res * res
    assert a["hitmiss"] >= 0.999, a
    assert a["t_within"] >= 0.999, a
    assert a["excused"] <= 0.01 * res * res, a


def photonmap_and_reference(spec, ref_spp: int, spp: int):
    """(photon map, Mitsuba path reference on the converted scene, tracer, scene) at RES x RES,
    max_depth DEPTH: 1M photons, radius 0.02, `spp` eye samples; reference seed 3."""
    from engine.photon import PhotonParams, render_photonmap
    from engine.tracer import Tracer
    scene = load_scene(spec, RES, RES)
    ms = load_mitsuba(spec, width=RES, height=RES, as_converted=True,
                      integrator={"type": "path", "max_depth": DEPTH})
    ref, _ = render(ms, spp=ref_spp, seed=3)
    tracer = Tracer(scene, "local-stack", "cpu")
    img, _ = render_photonmap(tracer, PhotonParams.from_params(dict(photons="1M", radius=0.02, spp=spp, seed=1,
                                                                    max_depth=DEPTH)), progress=False)
    return img, ref, tracer, scene


def test_photonmap_matches_mitsuba_on_converted(cbox):
    img, ref, _, _ = photonmap_and_reference(cbox, 8192, 64)
    mr, e = mean_ratio(img, ref), relmse(img, ref)
    print(f"cbox spheres: mean ratio {mr:.4f}, relMSE {e:.4f}")
    assert abs(mr - 1) < 0.02
    assert e < 0.01


def test_reference_as_converted(cbox, tmp_path):
    from reference.render import make_reference
    paths, meta = make_reference(cbox, spp=4, width=8, height=8, root=tmp_path, progress=False,
                                 as_converted=True)
    assert paths["image"].parent.name == "cbox+converted"
    side = json.loads(paths["sidecar"].read_text())
    assert side["scene_as"] == "converted" and "--as-converted" in side["command"]
    assert [x["name"] for x in side["tessellation"]["shapes"]] == ["mirrorsphere", "glasssphere"]
    # the store finds it as the converted reference, and only as that
    from reference.store import MissingReferenceError, load_reference
    img, var, m = load_reference(cbox, width=8, height=8, spp=4, root=tmp_path, as_converted=True)
    assert img.shape == (8, 8, 3) and m["scene_as"] == "converted"
    with pytest.raises(MissingReferenceError, match="--as-converted"):
        load_reference(cbox, width=8, height=8, spp=8, root=tmp_path, as_converted=True)
    with pytest.raises(MissingReferenceError):
        load_reference(cbox, width=8, height=8, spp=4, root=tmp_path)
    paths, meta = make_reference(cbox, spp=4, width=8, height=8, root=tmp_path, progress=False)
    assert paths["image"].parent.name == "cbox" and meta["scene_as"] == "written"


# -- bitmap textures on diffuse reflectance ------------------------------------------------
CHECKER = [(200, 60, 40), (40, 120, 220)]  # sRGB 8-bit


def write_checker(path, n=8):
    import mitsuba as mi
    mi.set_variant("scalar_rgb")
    ij = np.add.outer(np.arange(n), np.arange(n)) % 2
    img = np.array(CHECKER, np.uint8)[ij]
    img[0, 0] = (250, 250, 250)  # marks the first row / column: catches a flipped v or u
    mi.Bitmap(img).write(str(path))
    return path


@pytest.fixture(scope="module")
def checker_box(tmp_path_factory):
    """The empty Cornell box (point light, so the direct renderer converges fast) with a 4x4
    checkerboard bitmap on the floor, repeated 1.5 times by to_uv, as a Python scene file."""
    d = tmp_path_factory.mktemp("checker")
    png = write_checker(d / "checker.png", n=4)
    py = d / "checker_box.py"
    py.write_text(f"""import mitsuba as mi
from engine.scene.builtin import cornell_box_point
scene = cornell_box_point()
scene["floor"]["bsdf"] = {{"type": "diffuse", "reflectance": {{"type": "bitmap", "filename": {str(png)!r},
                          "to_uv": mi.ScalarTransform4f().scale([1.5, 1.5, 1])}}}}
del scene["small-box"], scene["large-box"]
""")
    return str(py)


@pytest.mark.parametrize("wrap", ["repeat", "mirror", "clamp"])
@pytest.mark.parametrize("filt", ["bilinear", "nearest"])
def test_bitmap_modes_found_and_lookup_matches_mitsuba(tmp_path, wrap, filt):
    import mitsuba as mi
    from engine.scene.textures import FILTERS, WRAP_MODES, lookup
    png = write_checker(tmp_path / "c.png", n=5)
    bsdf = {"type": "twosided", "bsdf": {"type": "diffuse", "reflectance": {
        "type": "bitmap", "filename": str(png), "wrap_mode": wrap, "filter_type": filt,
        "to_uv": mi.ScalarTransform4f().translate([0.1, -0.3, 0]).scale([1.5, 2.5, 1])}}}
    s = scene_from_dict(_scene(r={"type": "rectangle", "bsdf": bsdf}), "t", "test.py")
    (off, w, h, wr, fi), = s.tex_info
    assert (w, h, wr, fi) == (5, 5, WRAP_MODES[wrap], FILTERS[filt])
    texels = s.tex_data[off:off + w * h].reshape(h, w, 3)
    ms = mi.load_dict(_scene(r={"type": "rectangle", "bsdf": bsdf}), optimize=False)
    b = ms.shapes()[0].bsdf()
    uv = np.random.default_rng(2).uniform(-1.5, 2.5, (200, 2))
    si = mi.SurfaceInteraction3f()
    want = []
    for u, v in uv:
        si.uv = mi.Point2f(float(u), float(v))
        want.append(np.array(b.eval_diffuse_reflectance(si)))
    a = np.vstack([s.tex_to_uv[0], [0, 0, 1]])
    np.testing.assert_allclose(lookup(texels, uv, wr, fi, a), np.array(want), atol=2e-5)


def test_textured_floor_converts(checker_box):
    import mitsuba as mi
    from engine.scene.textures import srgb_to_linear
    s = load_scene(checker_box, RES, RES)
    assert s.tex_info is not None and len(s.tex_info) == 1
    floor = s.shape_names.index("floor")
    mat = s.tri_material[s.tri_shape == floor][0]
    assert s.materials.tex[mat] == 0 and (s.materials.tex[np.arange(len(s.materials.kind)) != mat] == -1).all()
    np.testing.assert_allclose(s.tex_data[1], srgb_to_linear(np.array(CHECKER[1]) / 255), rtol=1e-5)
    np.testing.assert_allclose(s.tex_to_uv[0], [[1.5, 0, 0], [0, 1.5, 0]])
    # the rectangle's uvs span [0, 1]^2
    uv = s.tri_uv[s.tri_shape == floor].reshape(-1, 2)
    assert uv.min() == 0 and uv.max() == 1
    # Mitsuba's view of the converted scene converts back to the same textures and uvs
    d = converted_dict(s)
    mi.set_variant("scalar_rgb")
    d["sensor"]["to_world"] = mi.ScalarTransform4f(d["sensor"]["to_world"])
    from reference.mitsuba import to_mitsuba_transforms
    to_mitsuba_transforms(mi, d)
    t = scene_from_dict(d, "back", "converted")
    np.testing.assert_allclose(t.tex_data, s.tex_data, atol=1e-6)
    np.testing.assert_array_equal(t.tex_info, s.tex_info)
    np.testing.assert_allclose(t.tex_to_uv, s.tex_to_uv)
    key = lambda x: np.lexsort(np.concatenate([x.v0, x.v1, x.v2], 1).T)  # noqa: E731
    np.testing.assert_array_equal(s.tri_uv[key(s)], t.tri_uv[key(t)])


def _floor_pixels(tracer, scene):
    prim = tracer.trace_primary()["prim"].reshape(scene.camera.height, scene.camera.width)
    return (prim >= 0) & (scene.tri_shape[np.maximum(prim, 0)] == scene.shape_names.index("floor"))


def test_textured_floor_direct_matches_mitsuba(checker_box):
    """The direct-light renderer's textured floor against Mitsuba's direct integrator on the
    scene as written, on the floor's pixels (324 of 48x48): relMSE under 1e-3 (measured
    1.1e-5; with v flipped 7.3e-3, u flipped 7.9e-3, the texture's mean as a constant albedo
    3.3e-3) and the mean within 2%; the whole image as for the untextured box."""
    from engine.direct import render_direct
    from engine.tracer import Tracer
    res = 48
    scene = load_scene(checker_box, res, res)
    tracer = Tracer(scene, "local-stack", "cpu")
    ours, _ = render_direct(tracer, spp=64, seed=3)
    ref, _ = render(load_mitsuba(checker_box, width=res, height=res, integrator={"type": "direct"}), spp=256, seed=7)
    fl = _floor_pixels(tracer, scene)
    mr, e = mean_ratio(ours[fl][None], ref[fl][None]), relmse(ours[fl][None], ref[fl][None])
    print(f"checker floor, direct: {fl.sum()} floor pixels, mean ratio {mr:.4f}, relMSE {e:.2e}")
    assert fl.sum() > 200
    assert abs(mr - 1) < 0.02
    assert e < 1e-3
    assert abs(mean_ratio(ours, ref) - 1) < 0.02 and relmse(ours, ref) < 0.01


def test_textured_floor_photonmap_matches_mitsuba(checker_box):
    """Photon map (1M photons, 16 spp, 32x32) against Mitsuba's path tracer on the converted
    scene (8192 spp): the whole image as for the spheres; the floor's pixels (138) mean
    within 4% and relMSE under 6e-3. Measured at 4096 spp over seeds: floor mean 1.016-1.030,
    relMSE 1.6e-3-2.4e-3, where two Mitsuba renders differ by 1.6% / 1.3e-3; with v flipped
    the floor's relMSE is 3.8e-2, with the texture's mean as a constant albedo 1.6e-2."""
    img, ref, tracer, scene = photonmap_and_reference(checker_box, 8192, 16)
    mr, e = mean_ratio(img, ref), relmse(img, ref)
    fl = _floor_pixels(tracer, scene)
    fmr, fe = mean_ratio(img[fl][None], ref[fl][None]), relmse(img[fl][None], ref[fl][None])
    print(f"checker floor, photon map: mean ratio {mr:.4f}, relMSE {e:.4f}; floor ({fl.sum()} pixels) "
          f"{fmr:.4f}, {fe:.2e}")
    assert abs(mr - 1) < 0.02
    assert e < 0.01
    assert abs(fmr - 1) < 0.04
    assert fe < 6e-3


def test_texture_on_analytic_shape_refused(tmp_path):
    png = write_checker(tmp_path / "c.png", n=2)
    bsdf = {"type": "diffuse", "reflectance": {"type": "bitmap", "filename": str(png)}}
    with pytest.raises(SceneError, match=r"Sphere.*bitmap textures on analytic shapes"):
        scene_from_dict(_scene(ball={"type": "sphere", "bsdf": bsdf}), "t", "test.py")


# -- constant environment emitter -------------------------------------------------------------
@pytest.fixture(scope="module")
def env_scene(tmp_path_factory):
    """A floor and a box under a constant sky, nothing else: every light comes from it."""
    py = tmp_path_factory.mktemp("env") / "env_scene.py"
    py.write_text("""import mitsuba as mi
T = mi.ScalarTransform4f
scene = {"type": "scene", "integrator": {"type": "path", "max_depth": 8},
         "sensor": {"type": "perspective", "fov": 45.0,
                    "to_world": T().look_at(origin=[0, 2.5, 4], target=[0, 0.2, 0], up=[0, 1, 0]),
                    "film": {"type": "hdrfilm", "width": 32, "height": 32, "rfilter": {"type": "box"}}},
         "floor": {"type": "rectangle", "to_world": T().rotate([1, 0, 0], -90).scale(2.0),
                   "bsdf": {"type": "diffuse", "reflectance": {"type": "rgb", "value": [0.6, 0.6, 0.6]}}},
         "box": {"type": "cube", "to_world": T().translate([0, 0.4, 0]).rotate([0, 1, 0], 30).scale(0.4),
                 "bsdf": {"type": "diffuse", "reflectance": {"type": "rgb", "value": [0.7, 0.3, 0.2]}}},
         "sky": {"type": "constant", "radiance": {"type": "rgb", "value": [0.8, 0.9, 1.0]}}}
""")
    return str(py)


def test_env_converts(env_scene):
    s = load_scene(env_scene, RES, RES)
    np.testing.assert_allclose(s.env_radiance, [0.8, 0.9, 1.0], rtol=1e-6)
    assert s.tri_emission.max() == 0 and len(s.point_pos) == 0
    assert converted_dict(s)["environment"]["radiance"]["value"] == pytest.approx([0.8, 0.9, 1.0])


def test_env_direct_matches_mitsuba(env_scene):
    """Direct light (4 cosine-weighted environment samples per hit, 64 spp) against Mitsuba's
    direct integrator (1024 spp): mean within 2% (measured 1.0006), relMSE under 0.01
    (measured 4.3e-4)."""
    from engine.direct import render_direct
    from engine.tracer import Tracer
    scene = load_scene(env_scene, RES, RES)
    ours, _ = render_direct(Tracer(scene, "local-stack", "cpu"), spp=64, light_samples=4, seed=3)
    ref, _ = render(load_mitsuba(env_scene, width=RES, height=RES, integrator={"type": "direct"}), spp=1024, seed=7)
    mr, e = mean_ratio(ours, ref), relmse(ours, ref)
    print(f"constant env, direct: mean ratio {mr:.4f}, relMSE {e:.2e}")
    assert abs(mr - 1) < 0.02
    assert e < 0.01


def test_env_photonmap_matches_mitsuba(env_scene):
    """Photons from a disk facing the bounding sphere (1M, radius 0.02, 16 spp, 32x32) against
    Mitsuba's path tracer on the converted scene (4096 spp): mean within 2%, relMSE under
    0.01 (measured over seeds 1-3: 0.992-1.002, 4.8e-3-5.5e-3); on the pixels that see the
    floor or the box (622) mean within 3% (measured 0.986-1.009, relMSE 7.8e-3-8.9e-3)."""
    img, ref, tracer, _ = photonmap_and_reference(env_scene, 4096, 16)
    mr, e = mean_ratio(img, ref), relmse(img, ref)
    g = tracer.trace_primary()["prim"].reshape(RES, RES) >= 0
    gmr = mean_ratio(img[g][None], ref[g][None])
    print(f"constant env, photon map: mean ratio {mr:.4f}, relMSE {e:.2e}; geometry {gmr:.4f}")
    assert abs(mr - 1) < 0.02
    assert e < 0.01
    assert abs(gmr - 1) < 0.03
