"""Mitsuba's `checkerboard` texture as a diffuse reflectance (engine/scene/textures.py): the
kernel's lookup and the host-side `lookup` equal Mitsuba's own evaluation, a direct-light
render matches Mitsuba's `direct` integrator, and other non-constant textures are refused."""
import numpy as np
import pytest
import warp as wp

from engine.errors import SceneError
from engine.scene.convert import scene_from_dict
from engine.scene.textures import CHECKERBOARD, Textures, diffuse_albedo, lookup

C0, C1 = [0.8, 0.25, 0.1], [0.1, 0.35, 0.9]


def _mi():
    import mitsuba as mi
    mi.set_variant("scalar_rgb")
    return mi


def _checker(to_uv=None, c0=C0, c1=C1, twosided=True):
    r = {"type": "checkerboard", "color0": {"type": "rgb", "value": c0}, "color1": {"type": "rgb", "value": c1}}
    if to_uv is not None:
        r["to_uv"] = to_uv
    b = {"type": "diffuse", "reflectance": r}
    return {"type": "twosided", "bsdf": b} if twosided else b


def _tiny_scene(bsdf, shape="rectangle"):
    return {"type": "scene", "sensor": {"type": "perspective", "film": {"type": "hdrfilm", "width": 8, "height": 8}},
            "r": {"type": shape, "bsdf": bsdf}}


def _transforms():
    mi = _mi()
    T = mi.ScalarTransform4f
    return {"identity": None,
            "affine": T().translate([0.13, -0.37, 0]).rotate([0, 0, 1], 27).scale([3.3, 1.7, 1])}


def _probe_uvs(to_uv: np.ndarray) -> np.ndarray:
    """Random uvs in and around [0,1]^2, plus points on, and a few ulps and 1e-6..1e-3 off,
    the cell boundaries u' or v' in {k/2} (mapped back through to_uv)."""
    rng = np.random.default_rng(5)
    pts = [rng.uniform(-2.5, 3.5, (300, 2))]
    inv = np.linalg.inv(to_uv)
    b = []
    for k in range(-6, 8):
        for eps in (0.0, 1e-6, -1e-6, 1e-4, -1e-4, 1e-3, -1e-3):
            for other in rng.uniform(-2.5, 3.5, 2):
                b += [(k / 2 + eps, other), (other, k / 2 + eps)]
    b += [(k / 2, m / 2) for k in range(-4, 5) for m in range(-4, 5)]  # the corners
    q = np.array(b, np.float64)
    uv = (q @ inv[:2, :2].T + inv[:2, 2]).astype(np.float32)
    steps = rng.integers(-2, 3, uv.shape)  # a few ulps either side of the mapped-back point
    uv = np.where(steps > 0, np.nextafter(uv, np.float32(np.inf)), uv)
    uv = np.where(steps < 0, np.nextafter(uv, np.float32(-np.inf)), uv)
    pts.append(uv)
    return np.concatenate(pts).astype(np.float32)


@wp.kernel
def _albedo_kernel(tx: Textures, out: wp.array(dtype=wp.vec3)):
    i = wp.tid()
    a = wp.vec3(0.0, 0.0, 0.0)  # p = a: barycentrics (0, 0), so the uv is the first corner's exactly
    out[i] = diffuse_albedo(tx, wp.vec3(-1.0), 0, i, a, wp.vec3(1.0, 0.0, 0.0), wp.vec3(0.0, 1.0, 0.0), a)


def _kernel_lookup(s, uv: np.ndarray) -> np.ndarray:
    """diffuse_albedo of material 0 at the given uvs (one triangle per uv), on the CPU."""
    wp.init()
    dev = "cpu"
    tx = Textures()
    tx.mat_tex = wp.array(np.zeros(1, np.int32), dtype=wp.int32, device=dev)
    tri = np.repeat(np.asarray(uv, np.float32)[:, None], 3, axis=1)
    tri[:, 1:] = 0.0
    tx.tri_uv = wp.array(tri.reshape(-1, 2), dtype=wp.vec2, device=dev)
    tx.texels = wp.array(s.tex_data, dtype=wp.vec3, device=dev)
    tx.info = wp.array(s.tex_info.reshape(-1), dtype=wp.int32, device=dev)
    tx.to_uv = wp.array(s.tex_to_uv.reshape(-1), dtype=wp.float32, device=dev)
    out = wp.zeros(len(uv), dtype=wp.vec3, device=dev)
    wp.launch(_albedo_kernel, len(uv), inputs=[tx, out], device=dev)
    return out.numpy()


def _mitsuba_eval(bsdf_dict, uv: np.ndarray) -> np.ndarray:
    mi = _mi()
    b = mi.load_dict(bsdf_dict)
    si = mi.SurfaceInteraction3f()
    si.wi = mi.Vector3f(0, 0, 1)
    want = np.empty((len(uv), 3))
    for i, (u, v) in enumerate(uv):
        si.uv = mi.Point2f(float(u), float(v))
        want[i] = np.array(b.eval_diffuse_reflectance(si), np.float64).reshape(-1)[:3]
    return want


@pytest.mark.parametrize("xf", ["identity", "affine"])
def test_checkerboard_lookup_matches_mitsuba(xf):
    to_uv = _transforms()[xf]
    bsdf = _checker(to_uv)
    s = scene_from_dict(_tiny_scene(bsdf), "t", "test")
    (off, w, h, wrap, filt), = s.tex_info
    assert (w, h, filt) == (2, 1, CHECKERBOARD)
    np.testing.assert_allclose(s.tex_data[off:off + 2], [C0, C1], rtol=1e-6)
    np.testing.assert_allclose(s.materials.albedo[0], (np.array(C0) + np.array(C1)) / 2, rtol=1e-6)
    a = np.vstack([s.tex_to_uv[0], [0, 0, 1]]).astype(np.float64)
    if xf == "identity":
        np.testing.assert_array_equal(a, np.eye(3))
    uv = _probe_uvs(a)
    want = _mitsuba_eval(bsdf, uv)
    got = _kernel_lookup(s, uv)
    host = lookup(s.tex_data[off:off + 2].reshape(1, 2, 3), uv, int(wrap), int(filt), a)
    assert np.abs(got - want).max() <= 1e-6, np.flatnonzero(np.abs(got - want).max(1) > 1e-6)[:10]
    assert np.abs(host - want).max() <= 1e-6
    # both colours and both cell parities are exercised
    is0 = np.abs(want - C0).max(1) < 1e-6
    assert 0.3 < is0.mean() < 0.7
    if xf == "identity":  # Mitsuba's rule: (low, low) is color0; fract = 0.5 counts as low
        pts = np.array([[0.25, 0.25], [0.75, 0.25], [0.25, 0.75], [0.75, 0.75], [0.5, 0.5],
                        [0.5, 0.75], [1.0, 0.75], [-0.5, 0.25], [-0.25, 0.25]], np.float32)
        exp = np.array([C0, C1, C1, C0, C0, C1, C1, C0, C1], np.float32)
        np.testing.assert_array_equal(_kernel_lookup(s, pts), exp)
        np.testing.assert_array_equal(lookup(s.tex_data[:2].reshape(1, 2, 3), pts, 0, CHECKERBOARD), exp)


def _render_scene(c0=C0, c1=C1):
    mi = _mi()
    T = mi.ScalarTransform4f
    return {"type": "scene", "integrator": {"type": "direct"},
            "sensor": {"type": "perspective", "fov": 50,
                       "to_world": T().look_at(origin=[0.2, -0.6, 3.0], target=[0, 0, 0], up=[0, 1, 0]),
                       "film": {"type": "hdrfilm", "width": 32, "height": 32, "rfilter": {"type": "box"}},
                       "sampler": {"type": "independent", "sample_count": 64}},
            "floor": {"type": "rectangle", "to_world": T().scale([2.5, 2.5, 1]),
                      "bsdf": _checker(T().translate([0.1, 0.2, 0]).rotate([0, 0, 1], 20).scale([3, 4, 1]),
                                       c0, c1, twosided=False)},
            "light": {"type": "point", "position": [0.4, 0.3, 1.8],
                      "intensity": {"type": "rgb", "value": [6.0, 6.0, 6.0]}}}


def test_direct_render_matches_mitsuba():
    from engine.direct import render_direct
    from engine.tracer import Tracer
    from harness.report.metrics import relmse
    from reference.mitsuba import render
    mi = _mi()
    d = _render_scene()
    ours, _ = render_direct(Tracer(scene_from_dict(d, "t", "test"), "local-stack", "cpu"), spp=64)
    ref, _ = render(mi.load_dict(d), spp=64)
    assert ours.shape == ref.shape == (32, 32, 3)
    assert float(ref.mean()) > 0.05
    good = relmse(ours, ref)
    ours_swapped, _ = render_direct(Tracer(scene_from_dict(_render_scene(C1, C0), "t", "test"), "local-stack",
                                           "cpu"), spp=64)
    bad = relmse(ours_swapped, ref)
    print(f"relMSE checkerboard vs Mitsuba direct: {good:.3g}; colours swapped: {bad:.3g}")
    assert good < 0.01
    assert bad > 0.1 and bad > 30 * good


def test_converted_scene_writes_the_checkerboard_back():
    """reference.mitsuba.converted_dict (the references of converted scenes) writes the
    checkerboard back: Mitsuba renders the converted scene as it renders the original."""
    from harness.report.metrics import relmse
    from reference.mitsuba import converted_dict, render, to_mitsuba_transforms
    mi = _mi()
    d = _render_scene()
    back = converted_dict(scene_from_dict(d, "t", "test"))
    back["integrator"] = {"type": "direct"}
    back["sensor"]["to_world"] = mi.ScalarTransform4f(back["sensor"]["to_world"])
    to_mitsuba_transforms(mi, back)
    a, _ = render(mi.load_dict(d), spp=64, seed=1)
    b, _ = render(mi.load_dict(back), spp=64, seed=1)
    assert relmse(b, a) < 0.005


@pytest.mark.parametrize("twosided", [False, True])
def test_other_textures_refused(twosided):
    b = {"type": "diffuse", "reflectance": {"type": "mesh_attribute", "name": "vertex_color"}}
    if twosided:
        b = {"type": "twosided", "bsdf": b}
    with pytest.raises(SceneError, match="MeshAttribute") as e:
        scene_from_dict(_tiny_scene(b), "t", "test")
    assert "\n" not in str(e.value) and "in test" in str(e.value)


def test_checkerboard_of_textures_refused():
    b = _checker()
    b["bsdf"]["reflectance"]["color1"] = {"type": "mesh_attribute", "name": "vertex_color"}
    with pytest.raises(SceneError, match="MeshAttribute.*color1.*checkerboard"):
        scene_from_dict(_tiny_scene(b), "t", "test")


def test_checkerboard_on_analytic_shape_refused():
    with pytest.raises(SceneError, match="analytic shapes"):
        scene_from_dict(_tiny_scene(_checker(), shape="sphere"), "t", "test")
