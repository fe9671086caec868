"""Mitsuba's `mask` BSDF as alpha cut-outs in traversal (engine/scene/cutouts.py,
engine/traversal/cutout.py).

Scene (24x24, box filter): a 4x4-quad "leaf" mesh in front of a diffuse wall, lit by a small
area light (Mitsuba's shadow rays treat a mask as opaque, so a point light, which no BSDF
sample reaches, would cast a mask's whole shadow there, holes included), seen from the front. The leaf is a diffuse BSDF inside a mask whose opacity is a
checkerboard of 1 and 0 aligned with the quads (to_uv scale 2: one cell per quad), so the
cut-out scene is exactly the same scene with the transparent quads deleted. Checks:
- conversion: the mask's triangles and opacities, Mitsuba's own opacity (an RGB bitmap's
  luminance) reproduced at random uvs to 1e-6, refusals one line;
- traversal: for every strategy, closest and any-hit rays through the holes (in-kernel walk and
  trace_cutouts in the split, multipass and wavefront layouts) find what the deleted-quad
  scene's rays find (t to 1e-4, the same triangle);
- direct light: the masked scene's image equals the deleted-quad scene's (same samples) to 1e-5;
- a partly opaque mask (constant opacity 0.5, and a 0.35 / 0.8 checkerboard): nee and bdpt
  against Mitsuba's path tracer on the scene as written, mean within 3%, vcm within 5% (its
  merging's radius bias: 0.975 with an opaque mask in this scene); direct-vis
  (every light from photons, so the photons' 1 / opacity weight at a stored hit: without it
  the leaf's light would be about halved) over the leaf's pixels within 5%;
- the scene written back for Mitsuba (reference/mitsuba.converted_dict) carries the mask.
"""
import numpy as np
import pytest
import warp as wp

from engine.errors import SceneError
from engine.mitsuba_util import set_variant
from engine.scene import scene_from_dict
from engine.scene.builtin import write_ply
from engine.scene.cutouts import opacity_host

RES = 24


def _mi():
    return set_variant("scalar_rgb")


def grid(n=4, z=0.0, half=1.0, keep=None):
    """(vertices, faces, uvs) of an n x n quad grid on [-half, half]^2 at height z facing +z, uvs
    0..1; keep(i, j): which quads to keep (default all)."""
    verts, uvs, faces = [], [], []
    for j in range(n + 1):
        for i in range(n + 1):
            verts.append([-half + 2 * half * i / n, -half + 2 * half * j / n, z])
            uvs.append([i / n, j / n])
    row = n + 1
    for j in range(n):
        for i in range(n):
            if keep is not None and not keep(i, j):
                continue
            a, b, c, d = j * row + i, j * row + i + 1, (j + 1) * row + i, (j + 1) * row + i + 1
            faces += [[a, b, d], [a, d, c]]
    return np.array(verts, float), np.array(faces), np.array(uvs, float)


def opaque_cell(i, j):
    """Mitsuba's checkerboard opacity (to_uv scale 2) at quad (i, j)'s centre: color0 (opaque)
    where fract(u') > 0.5 and fract(v') > 0.5 disagree (a float texture's eval_1, which in
    Mitsuba 3.9.1 swaps the colours of eval's rule)."""
    u, v = 2 * (i + 0.5) / 4, 2 * (j + 0.5) / 4
    return ((u % 1) > 0.5) != ((v % 1) > 0.5)


@pytest.fixture(scope="module")
def assets(tmp_path_factory):
    mi = _mi()
    d = tmp_path_factory.mktemp("cutouts")
    write_ply(d / "leaf.ply", *grid())
    write_ply(d / "leaf-cut.ply", *grid(keep=opaque_cell))
    v, f, uv = grid(n=1, z=-1.0, half=2.0)
    write_ply(d / "wall.ply", v, f, uv)
    rng = np.random.default_rng(4)
    mi.Bitmap(rng.uniform(0, 1, (6, 5, 3)).astype(np.float32)).write(str(d / "opacity.pfm"))
    return d


def leaf_bsdf(opacity=None):
    inner = {"type": "diffuse", "reflectance": {"type": "rgb", "value": [0.7, 0.6, 0.5]}}
    if opacity is None:
        return inner
    return {"type": "mask", "opacity": opacity, "bsdf": inner}


def checker(c0=1.0, c1=0.0):
    mi = _mi()
    return {"type": "checkerboard", "color0": c0, "color1": c1, "to_uv": mi.ScalarTransform4f().scale([2, 2, 1])}


def scene_dict(assets, opacity=None, leaf="leaf.ply", integrator=None) -> dict:
    mi = _mi()
    T = mi.ScalarTransform4f
    d = {"type": "scene",
         "sensor": {"type": "perspective", "fov": 50, "to_world": T().look_at([0.2, 0.3, 3.5], [0, 0, -0.3], [0, 1, 0]),
                    "film": {"type": "hdrfilm", "width": RES, "height": RES, "rfilter": {"type": "box"}}},
         "leaf": {"type": "ply", "filename": str(assets / leaf), "bsdf": leaf_bsdf(opacity), "face_normals": True},
         "wall": {"type": "ply", "filename": str(assets / "wall.ply"), "face_normals": True,
                  "bsdf": {"type": "diffuse", "reflectance": {"type": "rgb", "value": [0.5, 0.5, 0.5]}}},
         "lamp": {"type": "rectangle", "to_world": T().translate([0.4, 0.6, 2.2]).rotate([1, 0, 0], 180).scale(0.3),
                  "emitter": {"type": "area", "radiance": {"type": "rgb", "value": [12.0] * 3}}}}
    if integrator is not None:
        d["integrator"] = integrator
    return d


@pytest.fixture(scope="module")
def pair(assets):
    """(the masked scene, the same with the transparent quads deleted)."""
    return (scene_from_dict(scene_dict(assets, checker()), "cut", "test"),
            scene_from_dict(scene_dict(assets, leaf="leaf-cut.ply"), "deleted", "test"))


# -- conversion -------------------------------------------------------------------------------------
def test_conversion_marks_the_masked_triangles(pair):
    s, _ = pair
    leaf = s.tri_shape == s.shape_names.index("leaf")
    assert (s.tri_mask[leaf] == 0).all() and (s.tri_mask[~leaf] == -1).all()
    assert s.mask_info[0][4] == 2  # the checkerboard
    c = (s.v0 + s.v1 + s.v2) / 3
    prim = np.flatnonzero(leaf)
    w = np.full((len(prim), 2), 1 / 3)
    uv = s.tri_uv[prim, 0] * (1 - w[:, :1] - w[:, 1:]) + s.tri_uv[prim, 1] * w[:, :1] + s.tri_uv[prim, 2] * w[:, 1:]
    i = np.floor((c[prim, 0] + 1) / 0.5).astype(int)
    j = np.floor((c[prim, 1] + 1) / 0.5).astype(int)
    want = np.array([1.0 if opaque_cell(a, b) else 0.0 for a, b in zip(i, j)])
    np.testing.assert_array_equal(opacity_host(s, prim, uv), want)


def test_rgb_bitmap_opacity_is_mitsubas_luminance(assets):
    mi = _mi()
    tex = {"type": "bitmap", "filename": str(assets / "opacity.pfm"), "raw": True}
    d = scene_dict(assets, tex)
    s = scene_from_dict(d, "bitmap", "test")
    mask = mi.load_dict(dict(leaf_bsdf(tex)))
    rng = np.random.default_rng(2)
    uv = rng.uniform(-0.5, 1.5, (200, 2))
    si = mi.SurfaceInteraction3f()
    si.wi = mi.Vector3f(0, 0, 1)
    want = []
    for u, v in uv:
        si.uv = mi.Point2f(float(u), float(v))
        want.append(1.0 - float(np.array(mask.eval_null_transmission(si)).reshape(-1)[0]))
    prim = np.full(len(uv), int(np.flatnonzero(s.tri_mask == 0)[0]))
    np.testing.assert_allclose(opacity_host(s, prim, uv), want, atol=1e-6)


@pytest.mark.parametrize("case,match", [
    ("nested", "MaskBSDF .* inside BSDF MaskBSDF"),
    ("emitter", "masks on area lights' shapes are not supported"),
    ("analytic", "textured opacity, which is supported on meshes with texture coordinates only"),
])
def test_refused_cases(assets, case, match):
    b = leaf_bsdf(checker())
    shape = {"type": "ply", "filename": str(assets / "leaf.ply"), "bsdf": b}
    if case == "nested":
        shape["bsdf"] = {"type": "mask", "opacity": 0.5, "bsdf": b}
    elif case == "emitter":
        shape["emitter"] = {"type": "area"}
    else:
        shape = {"type": "sphere", "bsdf": b}
    with pytest.raises(SceneError, match=match):
        scene_from_dict({"type": "scene", "sensor": {"type": "perspective"}, "s": shape}, "bad", "test")


# -- traversal --------------------------------------------------------------------------------------
def _rays(s, n=600, seed=5):
    """Rays from the camera's side through the leaf (some at the quads' shared edges' sides)
    and shadow segments from the wall to the light."""
    rng = np.random.default_rng(seed)
    o = np.tile([0.2, 0.3, 3.5], (n, 1)) + rng.normal(0, 0.3, (n, 3))
    tgt = np.concatenate([rng.uniform(-1.2, 1.2, (n, 2)), np.full((n, 1), -1.0)], 1)
    d = tgt - o
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    wp_ = np.concatenate([rng.uniform(-1.5, 1.5, (n, 2)), np.full((n, 1), -1.0 + 1e-3)], 1)
    sd = np.array([0.4, 0.6, 2.2]) - wp_
    dist = np.linalg.norm(sd, axis=1)
    return o, d, wp_, sd / dist[:, None], dist * (1 - 1e-4)


def _hit_points(s, prim, o, d, t):
    p = o + d * t[:, None]
    return np.where((prim >= 0)[:, None], p, np.nan)


def _trace_in_kernel(tr, kind, o, d, tm):
    from engine.layouts.uber import rays_kernel
    from engine.traversal.common import make_side
    dev = tr.device
    v3 = lambda a: wp.array(np.ascontiguousarray(a, np.float32), dtype=wp.vec3, device=dev)  # noqa: E731
    n = len(o)
    t = wp.empty(n, dtype=wp.float32, device=dev)
    prim = wp.empty(n, dtype=wp.int32, device=dev)
    k = rays_kernel(tr.walk(kind))
    wp.launch(k, n, inputs=[tr.accel, make_side(1, False, 0, dev), v3(o), v3(d),
                            wp.array(np.asarray(tm, np.float32), dtype=wp.float32, device=dev), t, prim], device=dev)
    return t.numpy(), prim.numpy()


def _trace_layout(tr, layout, kind, o, d, tm):
    from engine.layouts import get_layout
    from engine.timing import StageTimer
    from engine.traversal.cutout import trace_cutouts
    dev = tr.device
    v3 = lambda a: wp.array(np.ascontiguousarray(a, np.float32), dtype=wp.vec3, device=dev)  # noqa: E731
    t, prim = trace_cutouts(get_layout(layout), tr, v3(o), v3(d),
                            wp.array(np.asarray(tm, np.float32), dtype=wp.float32, device=dev), kind,
                            StageTimer(dev, enabled=False))
    return t.numpy(), prim.numpy()


@pytest.mark.parametrize("strategy,layout", [("kd-restart", "uber"), ("short-stack", "uber"), ("local-stack", "uber"),
                                             ("ropes", "uber"), ("warp-bvh", "uber"), ("local-stack", "split"),
                                             ("kd-restart", "multipass"), ("ropes", "wavefront"),
                                             ("warp-bvh", "wavefront")])
def test_rays_pass_through_the_holes(pair, strategy, layout):
    from engine.tracer import Tracer
    s, ref = pair
    cut, deleted = Tracer(s, strategy, "cpu"), Tracer(ref, strategy, "cpu")
    assert cut.cutouts and not deleted.cutouts
    o, d, so, sd, st = _rays(s)
    trace = _trace_in_kernel if layout == "uber" else (lambda tr, k, *a: _trace_layout(tr, layout, k, *a))
    t1, p1 = trace(cut, "closest", o, d, np.full(len(o), 3e38))
    t2, p2 = trace(deleted, "closest", o, d, np.full(len(o), 3e38))
    assert ((p1 >= 0) == (p2 >= 0)).all()
    hit = p1 >= 0
    np.testing.assert_allclose(t1[hit], t2[hit], rtol=1e-4)
    np.testing.assert_array_equal(s.tri_shape[p1[hit]], ref.tri_shape[p2[hit]])
    through = hit & (s.tri_shape[np.maximum(p1, 0)] == s.shape_names.index("wall"))
    assert through.sum() > 100  # many rays do pass through the holes to the wall
    _, a1 = trace(cut, "any", so, sd, st)
    _, a2 = trace(deleted, "any", so, sd, st)
    np.testing.assert_array_equal(a1 >= 0, a2 >= 0)
    assert 0.1 < (a1 >= 0).mean() < 0.9  # both shadowed and lit wall points


def test_walks_without_masks_are_the_plain_walks(pair):
    from engine.tracer import Tracer
    _, ref = pair
    tr = Tracer(ref, "local-stack", "cpu")
    assert tr.walk("closest") is tr.strategy.walk("closest", False)


# -- images -----------------------------------------------------------------------------------------
def test_direct_light_equals_the_deleted_quads(pair):
    from engine.direct import render_direct
    from engine.tracer import Tracer
    s, ref = pair
    a, _ = render_direct(Tracer(s, "local-stack", "cpu"), spp=4, seed=1)
    b, _ = render_direct(Tracer(ref, "local-stack", "cpu"), spp=4, seed=1)
    assert a.mean() > 0
    np.testing.assert_allclose(a, b, atol=1e-5 * float(b.max()))


def _leaf_pixels(s):
    from engine.tracer import Tracer
    prim = Tracer(s, "local-stack", "cpu").trace_primary()["prim"]
    return (prim >= 0) & (s.tri_shape[np.maximum(prim, 0)] == s.shape_names.index("leaf"))


@pytest.fixture(scope="module", params=["constant", "checker"])
def partly(assets, request):
    """A partly opaque leaf (constant 0.5, or a 0.35 / 0.8 checkerboard), as written and its Mitsuba
    path-traced reference (max_depth 12)."""
    from reference.mitsuba import render
    opacity = 0.5 if request.param == "constant" else checker(0.35, 0.8)
    d = scene_dict(assets, opacity, integrator={"type": "path", "max_depth": 12})
    mi = _mi()
    ref = render(mi.load_dict(d, parallel=False), spp=1024, seed=3)[0]
    return request.param, scene_from_dict(d, "partly", "test"), ref


@pytest.mark.parametrize("estimator", ["nee", "direct-vis", "vcm", "bdpt"])
def test_partly_opaque_mask_matches_mitsuba_in_the_mean(partly, estimator):
    from engine.photon import PhotonParams, render_photonmap
    from engine.tracer import Tracer
    case, s, ref = partly
    tr = Tracer(s, "local-stack", "cpu")
    kw = dict(photons=60_000, spp=8, seed=1, max_depth=12, estimator=estimator)
    if estimator in ("vcm", "bdpt"):
        kw.update(photons=8192, spp=2, passes=12)
    img, _ = render_photonmap(tr, PhotonParams.from_params(kw), progress=False)
    m = _leaf_pixels(s)
    whole = float(img.mean() / ref.mean())
    leaf = float(img[m].mean() / ref[m].mean())
    print(f"{case} opacity, {estimator}: mean ratio {whole:.4f}, over the leaf's pixels {leaf:.4f}")
    if estimator == "direct-vis":  # every light from photons (the 1 / opacity weight), the radius's bias
        assert abs(leaf - 1) < 0.05
    else:  # vcm: its merges' radius bias (0.975 here with an opaque mask, measured) and noise
        tol = 0.05 if estimator == "vcm" else 0.03
        assert abs(whole - 1) < tol and abs(leaf - 1) < tol


def test_scene_written_back_carries_the_mask(assets):
    from reference.mitsuba import converted_dict
    s = scene_from_dict(scene_dict(assets, checker(0.35, 0.8)), "back", "test")
    d = converted_dict(s)
    masks = [v["bsdf"] for v in d.values() if isinstance(v, dict) and v.get("type") == "ply"
             and v["bsdf"].get("type") == "mask"]
    assert len(masks) == 1 and masks[0]["opacity"]["type"] == "checkerboard"
    mi = _mi()
    from reference.mitsuba import to_mitsuba_transforms
    d["sensor"]["to_world"] = mi.ScalarTransform4f(d["sensor"]["to_world"])
    to_mitsuba_transforms(mi, d)
    back = scene_from_dict(d, "again", "test")
    np.testing.assert_array_equal(back.tri_mask >= 0, s.tri_mask >= 0)
    np.testing.assert_allclose(back.mask_data, s.mask_data, atol=1e-6)


def test_scene_check_lists_the_cutouts(assets, tmp_path, capsys):
    from harness.cli import main
    xml = tmp_path / "leaf.xml"
    xml.write_text(f"""<scene version="3.0.0">
  <sensor type="perspective"><film type="hdrfilm"><integer name="width" value="16"/>
    <integer name="height" value="16"/></film></sensor>
  <shape type="ply"><string name="filename" value="{assets / 'leaf.ply'}"/>
    <bsdf type="mask"><float name="opacity" value="0.25"/><bsdf type="diffuse"/></bsdf></shape>
  <emitter type="constant"/>
</scene>""")
    assert main(["scenes", "--check", str(xml)]) == 0
    out = capsys.readouterr().out
    assert "cut-outs" in out and "1 mask(s) on 32 triangles (constant opacity 0.25)" in out
