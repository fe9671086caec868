"""Anisotropic BSDFs in Mitsuba's tangent frame (engine/scene/frames.py): s from the shape's dp/du.

- The frame itself: at hits on a mesh whose uvs are turned by 90 degrees, a mesh without uvs
  (dp/du = p1 - p0) with vertex normals, and a sphere (tessellated; dp/du from Mitsuba's own at
  each triangle's centroid), our s against Mitsuba's si.sh_frame.s.
- Images: a floor mesh with turned uvs in an anisotropic rough conductor (its highlight of the
  lamp stretched along the uvs' u, which runs across the view), rendered by the direct-light
  renderer against Mitsuba's `direct` and by the photon estimators against Mitsuba's path
  tracer (1024 spp), pixel by pixel; each must be at least twice as close to the reference as
  the same scene with alpha_u and alpha_v swapped (what the old frame, coordinate_system of
  the normal, rendered) is. Measured relMSE: direct 0.0019, nee 0.0041, sppm 0.0015,
  final-gather 0.0028, bdpt 0.0054, vcm 0.012 (the swapped scene: 2.0-2.1); limits 0.02 for
  direct light, 0.05 for the estimators.
- Scenes without an anisotropic BSDF keep no dp/du and compile the old frame.
"""
import numpy as np
import pytest
import warp as wp

from engine.direct import render_direct
from engine.materials import ANISOTROPIC, material_kinds
from engine.mitsuba_util import set_variant
from engine.photon import PhotonParams, render_photonmap
from engine.scene import scene_from_dict
from engine.scene.builtin import write_ply
from engine.scene.frames import frame_funcs
from engine.scene.normals import Normals, shading_normal, upload_normals
from engine.tracer import Tracer
from engine.traversal.common import KdAccel, Side, geometric_normal, make_side
from harness.report.metrics import relmse
from reference.mitsuba import render

RES = 32
DEPTH = 4
ANISO = {"type": "roughconductor", "material": "Cu", "distribution": "ggx", "alpha_u": 0.04, "alpha_v": 0.4}


def rgb(*v):
    return {"type": "rgb", "value": list(v)}


def floor_ply(path, turned: bool = True) -> str:
    """A 4 x 4 floor at y = -1 facing +y; its uvs run along x (u) and z (v), or turned: u along z."""
    v = np.array([[-2, -1, -2], [2, -1, -2], [2, -1, 2], [-2, -1, 2]], np.float32)
    a, b = (v[:, 0] + 2) / 4, (v[:, 2] + 2) / 4
    uv = np.stack([b, a] if turned else [a, b], 1)
    write_ply(path, v, np.array([[0, 2, 1], [0, 3, 2]]), uv=uv)
    return str(path)


def bent_ply(path) -> str:
    """Two triangles without uvs, with vertex normals that differ from their faces'."""
    v = np.array([[-1.5, -0.2, 0.0], [-0.5, -0.2, 0.2], [-1.5, 0.8, 0.1], [-0.5, 0.8, 0.4]], np.float32)
    n = np.array([[0.3, 0.0, 1.0], [-0.2, 0.1, 1.0], [0.0, -0.3, 1.0], [0.2, 0.2, 1.0]], np.float32)
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    write_ply(path, v, np.array([[0, 1, 2], [1, 3, 2]]), normals=n)
    return str(path)


def scene_dict(tmp_path, bsdf: dict, integrator: dict, extra: bool = False) -> dict:
    mi = set_variant("scalar_rgb")
    T = mi.ScalarTransform4f
    d = {"type": "scene", "integrator": integrator,
         "sensor": {"type": "perspective", "fov": 45, "to_world": T().look_at([0, 1.0, 3.5], [0, -0.4, 0], [0, 1, 0]),
                    "film": {"type": "hdrfilm", "width": RES, "height": RES, "rfilter": {"type": "box"}}},
         "floor": {"type": "ply", "filename": floor_ply(tmp_path / "floor.ply"), "bsdf": dict(bsdf)},
         "wall": {"type": "rectangle", "to_world": T().translate([0, 0, -1.5]).scale(2),
                  "bsdf": {"type": "diffuse", "reflectance": rgb(0.6, 0.6, 0.6)}},
         "lamp": {"type": "rectangle", "to_world": T().translate([0, 0.6, -1.4]).rotate([1, 0, 0], 20).scale(0.4),
                  "emitter": {"type": "area", "radiance": rgb(10.0, 10.0, 10.0)}}}
    if extra:  # the shapes of the frame test
        # its poles along y: the camera sees its parallels (the frame turns fast near a pole, where a
        # facet's one tangent is furthest from Mitsuba's)
        d["ball"] = {"type": "sphere", "to_world": T().translate([0.5, -0.4, 0.3]).rotate([1, 0, 0], -90).scale(0.5),
                     "bsdf": dict(bsdf)}
        d["bent"] = {"type": "ply", "filename": bent_ply(tmp_path / "bent.ply"), "face_normals": False,
                     "bsdf": dict(bsdf)}
    return d


def swapped(bsdf: dict) -> dict:
    return {**bsdf, "alpha_u": bsdf["alpha_v"], "alpha_v": bsdf["alpha_u"]}


def our_frames(tracer, o: np.ndarray, d: np.ndarray):
    """(hit, shading normal, tangent) of our renderer's closest hits along the rays."""
    walk = tracer.walk("closest")
    F = frame_funcs(True)

    @wp.kernel(module="unique")
    def frames(accel: KdAccel, nm: Normals, side: Side, o: wp.array(dtype=wp.vec3), d: wp.array(dtype=wp.vec3),
               hit: wp.array(dtype=wp.int32), n_out: wp.array(dtype=wp.vec3), s_out: wp.array(dtype=wp.vec3)):
        i = wp.tid()
        t, prim = walk(accel, side, i, o[i], d[i], 0.0, 3.0e38)
        hit[i] = prim
        if prim >= 0:
            p = o[i] + d[i] * t
            a = accel.v0[prim]
            b = accel.v1[prim]
            c = accel.v2[prim]
            n = shading_normal(nm, prim, a, b, c, p, geometric_normal(a, b, c))
            n_out[i] = n
            s_out[i] = F.tangent(nm, prim, n)

    k = len(o)
    hit = wp.zeros(k, dtype=wp.int32, device="cpu")
    n_out = wp.zeros(k, dtype=wp.vec3, device="cpu")
    s_out = wp.zeros(k, dtype=wp.vec3, device="cpu")
    wp.launch(frames, k, inputs=[tracer.accel, upload_normals(tracer.scene, "cpu"), make_side(1, False, 0, "cpu"),
                                 wp.array(o, dtype=wp.vec3, device="cpu"), wp.array(d, dtype=wp.vec3, device="cpu"),
                                 hit, n_out, s_out], device="cpu")
    return hit.numpy(), n_out.numpy(), s_out.numpy()


def test_tangent_is_mitsubas_shading_frame(tmp_path):
    mi = set_variant("scalar_rgb")
    d = scene_dict(tmp_path, ANISO, {"type": "direct"}, extra=True)
    s = scene_from_dict(d, "frames", "test")
    assert ANISOTROPIC in material_kinds(s.materials, s.tri_material) and s.tri_dpdu is not None
    ms = mi.load_dict(d)
    rng = np.random.default_rng(4)
    targets = {"floor": ([-1.8, -1.0, -1.8], [1.8, -1.0, 1.8]), "ball": ([0.2, -0.6, 0.5], [0.8, -0.2, 0.8]),
               "bent": ([-1.4, -0.1, 0.3], [-0.6, 0.7, 0.4])}
    for name, (lo, hi) in targets.items():
        p = rng.uniform(lo, hi, (64, 3))
        o = np.tile([0.0, 1.0, 3.5], (64, 1))
        if name == "floor":
            o = p + [0.0, 2.0, 0.5]  # from above, to every part of the floor
        dirs = p - o
        dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
        hit, n, t = our_frames(Tracer(s, "local-stack", "cpu"), o.astype(np.float32), dirs.astype(np.float32))
        cos_s, cos_n = [], []
        for i in range(64):
            si = ms.ray_intersect(mi.Ray3f(mi.Point3f(*o[i]), mi.Vector3f(*dirs[i])))
            if not si.is_valid() or si.shape.id() != name or hit[i] < 0 or s.shape_names[s.tri_shape[hit[i]]] != name:
                continue
            cos_n.append(float(np.dot(n[i], np.array(si.sh_frame.n))))
            cos_s.append(float(np.dot(t[i], np.array(si.sh_frame.s))))
        assert len(cos_s) > 40, name
        # a mesh's frame is Mitsuba's; a tessellated sphere's within its facets' angle
        tol = 1e-2 if name == "ball" else 1e-4
        print(f"{name}: {len(cos_s)} hits, min cos(s) {min(cos_s):.6f}, min cos(n) {min(cos_n):.6f}")
        assert min(cos_s) > 1 - tol and min(cos_n) > 1 - tol, name


@pytest.fixture(scope="module")
def references(tmp_path_factory):
    """Mitsuba's images of the turned-uv floor: direct and path tracer, and each with the
    roughness swapped (the frame turned by 90 degrees)."""
    mi = set_variant("scalar_rgb")
    tmp = tmp_path_factory.mktemp("aniso")
    out = {}
    for key, integrator in (("direct", {"type": "direct"}), ("path", {"type": "path", "max_depth": DEPTH})):
        for turned, bsdf in (("same", ANISO), ("swapped", swapped(ANISO))):
            d = scene_dict(tmp, bsdf, integrator)
            out[key, turned] = render(mi.load_dict(d, parallel=False), spp=1024, seed=7)[0]
    out["scene"] = scene_from_dict(scene_dict(tmp, ANISO, {"type": "direct"}), "aniso", "test")
    return out


def check(img, references, key, limit):
    e = relmse(img, references[key, "same"])
    e_swapped = relmse(references[key, "swapped"], references[key, "same"])
    print(f"relMSE {e:.5f} (the frame turned: {e_swapped:.5f})")
    assert np.isfinite(img).all()
    assert e < limit and e_swapped > 2 * e


def test_direct_light_in_the_uvs_frame(references):
    img, _ = render_direct(Tracer(references["scene"], "local-stack", "cpu"), spp=256, seed=3)
    check(img, references, "direct", 0.02)


@pytest.mark.parametrize("estimator,settings", [
    ("nee", dict(photons=200_000, radius=0.05)),
    ("sppm", dict(photons=200_000, radius=0.1, passes=4)),
    ("final-gather", dict(photons=100_000, radius=0.1, estimator_params={"gather_rays": 4})),
    ("bdpt", dict(photons=16384)),
    ("vcm", dict(photons=65536, radius=0.05, passes=4)),  # (merging on the glossy floor: 0.08 at one pass)
])
def test_photon_estimators_in_the_uvs_frame(references, estimator, settings):
    p = dict(settings, spp=64, seed=1, max_depth=DEPTH, estimator=estimator)
    img = render_photonmap(Tracer(references["scene"], "local-stack", "cpu"), PhotonParams.from_params(p),
                           progress=False)[0]
    check(img, references, "path", 0.05)


def test_isotropic_scenes_keep_the_old_frame(tmp_path):
    """No anisotropic BSDF (isotropic alpha here): no pseudo-kind, no dp/du kept."""
    iso = {**ANISO, "alpha_v": ANISO["alpha_u"]}
    s = scene_from_dict(scene_dict(tmp_path, iso, {"type": "direct"}), "iso", "test")
    assert ANISOTROPIC not in material_kinds(s.materials, s.tri_material) and s.tri_dpdu is None
    textured = {**ANISO, "alpha_u": {"type": "checkerboard"}}  # a textured roughness may be anisotropic
    s = scene_from_dict(scene_dict(tmp_path, textured, {"type": "direct"}), "tex", "test")
    assert ANISOTROPIC in material_kinds(s.materials, s.tri_material) and s.tri_dpdu is not None


def test_scenes_check_names_the_anisotropic_materials(tmp_path, capsys):
    from harness.cli import main
    xml = tmp_path / "aniso.xml"
    xml.write_text(f"""<scene version="3.0.0">
  <sensor type="perspective"><film type="hdrfilm"><integer name="width" value="16"/>
    <integer name="height" value="16"/></film></sensor>
  <bsdf type="roughconductor" id="brushed"><float name="alpha_u" value="0.05"/><float name="alpha_v" value="0.3"/></bsdf>
  <bsdf type="roughconductor" id="polished"><float name="alpha" value="0.1"/></bsdf>
  <shape type="ply"><string name="filename" value="{floor_ply(tmp_path / 'floor.ply')}"/><ref id="brushed"/></shape>
  <shape type="sphere"><ref id="polished"/></shape>
  <emitter type="constant"/>
</scene>""")
    assert main(["scenes", "--check", str(xml)]) == 0
    rows = [r for r in capsys.readouterr().out.splitlines() if "anisotropic" in r]
    assert len(rows) == 1 and "brushed" in rows[0] and "polished" not in rows[0] and "dp/du" in rows[0]


@pytest.mark.parametrize("estimator", ["nee", "final-gather", "vcm"])
def test_every_layout_renders_the_uber_image(references, estimator):
    """Split, multipass and wavefront (the visible points' tangents through the layouts' eye
    kernels, the bidirectional vertices' frames in wavefront) give the uber image: bit for bit,
    vcm's splats up to the order of their float atomics."""
    tr = Tracer(references["scene"], "local-stack", "cpu")
    p = dict(photons=8192, radius=0.1, passes=2, spp=2, seed=4, max_depth=DEPTH, estimator=estimator,
             estimator_params={"gather_rays": 2} if estimator == "final-gather" else None)
    ref = render_photonmap(tr, PhotonParams.from_params(p), progress=False)[0]
    assert ref.mean() > 0
    for lay in ("split", "multipass", "wavefront"):
        img = render_photonmap(tr, PhotonParams.from_params(dict(p, layout=lay)), progress=False)[0]
        if estimator == "vcm":
            np.testing.assert_allclose(img, ref, rtol=1e-5, atol=0, err_msg=lay)
        else:
            np.testing.assert_array_equal(img, ref, err_msg=lay)
