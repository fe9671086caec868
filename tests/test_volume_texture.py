"""Mitsuba's `volume` texture (src/textures/volume.cpp) of a `gridvolume` as a diffuse
reflectance (engine/scene/textures.py, filter codes VOLUME / VOLUME_NEAREST): looked up at the
hit point through the grid's to_world, trilinear or nearest, wrapped as the grid's wrap_mode.

Scene (32x32, box filter): a rectangle floor and an analytic sphere (tessellated here), both
of one diffuse BSDF whose reflectance is a 5x4x3 RGB grid (a .vol file written by the test)
under a turned, scaled and moved to_world that covers part of the scene (the rest is wrapped),
a point light and a rectangular area light. Tolerances:
- the kernels' diffuse_albedo at Mitsuba's own hits equals Mitsuba's eval_diffuse_reflectance
  to 1e-4 for every wrap mode and both filters (and a one-channel grid given as a tensor in
  the dict, grey);
- direct light, pixel by pixel against Mitsuba's `direct` integrator: relMSE below 0.01 and
  mean within 2% (64 spp each), while the grid mirrored along x is at least 3 times as far off;
- one photon estimator (nee) against Mitsuba's path tracer (max_depth 4): mean within 3%.
"""
import numpy as np
import pytest
import warp as wp

from engine.errors import SceneError
from engine.mitsuba_util import set_variant
from engine.scene import scene_from_dict
from engine.scene.textures import Textures, diffuse_albedo, upload_textures
from engine.scene.volume_texture import VOLUME, VOLUME_NEAREST, volume_lookup

RES = 32


def _mi():
    return set_variant("scalar_rgb")


def grid_values(flip_x=False) -> np.ndarray:
    g = np.random.default_rng(7).uniform(0.1, 0.9, (3, 4, 5, 3)).astype(np.float32)  # (Z, Y, X, channels)
    return g[:, :, ::-1].copy() if flip_x else g


@pytest.fixture(scope="module")
def vol(tmp_path_factory):
    mi = _mi()
    d = tmp_path_factory.mktemp("volume")
    mi.VolumeGrid(grid_values()).write(str(d / "grid.vol"))
    mi.VolumeGrid(grid_values(flip_x=True)).write(str(d / "grid-flipped.vol"))
    return d


def reflectance(vol, wrap="clamp", filt="trilinear", file="grid.vol", data=None) -> dict:
    mi = _mi()
    g = {"type": "gridvolume", "wrap_mode": wrap, "filter_type": filt,
         "to_world": mi.ScalarTransform4f().translate([-1.4, -1.2, -1.3]).rotate([0, 1, 0], 30).rotate([1, 0, 0], 10)
         .scale([2.4, 1.5, 2.1])}
    if data is None:
        g["filename"] = str(vol / file)
    else:
        g["data"], g["raw"] = mi.TensorXf(data), True
    return {"type": "volume", "volume": g}


def scene_dict(vol, integrator=None, **kw) -> dict:
    mi = _mi()
    T = mi.ScalarTransform4f
    d = {"type": "scene",
         "sensor": {"type": "perspective", "fov": 45, "to_world": T().look_at([0, 1.4, 3.4], [0, -0.6, 0], [0, 1, 0]),
                    "film": {"type": "hdrfilm", "width": RES, "height": RES, "rfilter": {"type": "box"}}},
         "mat": {"type": "diffuse", "id": "mat", "reflectance": reflectance(vol, **kw)},
         "floor": {"type": "rectangle", "to_world": T().translate([0, -1, 0]).rotate([1, 0, 0], -90).scale(2),
                   "bsdf": {"type": "ref", "id": "mat"}},
         "ball": {"type": "sphere", "center": [0.0, -0.4, 0.0], "radius": 0.6, "bsdf": {"type": "ref", "id": "mat"}},
         "lamp": {"type": "rectangle", "to_world": T().translate([0.3, 3, 0.5]).rotate([1, 0, 0], 90).scale(0.5),
                  "emitter": {"type": "area", "radiance": {"type": "rgb", "value": [8.0, 8.0, 8.0]}}},
         "point": {"type": "point", "position": [1.5, 2.5, 1.8],
                   "intensity": {"type": "rgb", "value": [6.0, 6.0, 6.0]}}}
    if integrator is not None:
        d["integrator"] = integrator
    return d


@wp.kernel
def _albedo_kernel(tx: Textures, mat: wp.array(dtype=wp.int32), v0: wp.array(dtype=wp.vec3),
                   v1: wp.array(dtype=wp.vec3), v2: wp.array(dtype=wp.vec3), prim: wp.array(dtype=wp.int32),
                   p: wp.array(dtype=wp.vec3), out: wp.array(dtype=wp.vec3)):
    i = wp.tid()
    t = prim[i]
    out[i] = diffuse_albedo(tx, wp.vec3(-1.0), mat[t], t, v0[t], v1[t], v2[t], p[i])


def kernel_albedo(s, prim, p) -> np.ndarray:
    dev = "cpu"
    v3 = lambda a: wp.array(np.ascontiguousarray(a, np.float32), dtype=wp.vec3, device=dev)  # noqa: E731
    i32 = lambda a: wp.array(np.ascontiguousarray(a, np.int32), dtype=wp.int32, device=dev)  # noqa: E731
    out = wp.zeros(len(prim), dtype=wp.vec3, device=dev)
    wp.launch(_albedo_kernel, len(prim), inputs=[upload_textures(s, dev), i32(s.tri_material), v3(s.v0), v3(s.v1),
                                                  v3(s.v2), i32(prim), v3(p), out], device=dev)
    return out.numpy()


def mitsuba_hits(s, d, n=300, seed=1):
    """(Mitsuba's scene, its hits at n points of the floor and the ball (rays towards points of
    our triangles), our triangle there, the hit points)."""
    mi = _mi()
    ms = mi.load_dict(d, parallel=False, optimize=False)
    rng = np.random.default_rng(seed)
    cand = np.flatnonzero(np.isin(s.tri_shape, [s.shape_names.index("floor"), s.shape_names.index("ball")]))
    ks = rng.choice(cand, n)
    w = rng.uniform(0.15, 0.4, (n, 2))
    p = s.v0[ks] * (1 - w[:, :1] - w[:, 1:]) + s.v1[ks] * w[:, :1] + s.v2[ks] * w[:, 1:]
    ng = np.cross(s.v1[ks] - s.v0[ks], s.v2[ks] - s.v0[ks])
    ng /= np.linalg.norm(ng, axis=1, keepdims=True)
    hits, prims, pts = [], [], []
    for i in range(n):
        si = ms.ray_intersect(mi.Ray3f((p[i] + 0.05 * ng[i]).tolist(), (-ng[i]).tolist()))
        if si.is_valid():
            hits.append(si)
            prims.append(ks[i])  # the tessellated sphere: our triangle there (the albedo reads p only)
            pts.append(np.array(si.p))
    return ms, hits, np.array(prims), np.array(pts)  # ms: the hits point into it


@pytest.mark.parametrize("filt", ["trilinear", "nearest"])
@pytest.mark.parametrize("wrap", ["clamp", "repeat", "mirror"])
def test_lookup_matches_mitsuba(vol, wrap, filt):
    d = scene_dict(vol, wrap=wrap, filt=filt)
    s = scene_from_dict(d, "vol", "test")
    k = int(s.materials.tex[s.tri_material[0]])
    off, w, h, mode, code = (int(x) for x in s.tex_info[k])
    assert (w, h, int(s.tex_depth[k])) == (5, 4, 3)
    assert code == (VOLUME if filt == "trilinear" else VOLUME_NEAREST)
    assert mode == {"repeat": 0, "mirror": 1, "clamp": 2}[wrap]
    np.testing.assert_array_equal(s.tex_data[off:off + 60].reshape(3, 4, 5, 3), grid_values())
    ms, hits, prims, pts = mitsuba_hits(s, d)
    assert len(hits) > 250
    want = np.array([np.array(si.bsdf().eval_diffuse_reflectance(si)) for si in hits])
    got = kernel_albedo(s, prims, pts)
    ql = pts @ s.tex_to_local[k][:, :3].T.astype(np.float64) + s.tex_to_local[k][:, 3]
    host = volume_lookup(grid_values(), ql, mode, code)
    outside = float(((ql < 0) | (ql > 1)).any(1).mean())
    err, herr = np.abs(got - want).max(), np.abs(host - want).max()
    print(f"{wrap}/{filt}: max |kernel - Mitsuba| {err:.2e}, host {herr:.2e}, {outside:.0%} of the hits outside the "
          f"grid (wrapped)")
    assert err < 1e-4 and herr < 1e-4
    assert 0.2 < outside < 0.9


def test_grid_given_as_a_tensor(vol):
    """A one-channel grid given in the dict (gridvolume `data`): grey, the same lookup."""
    g = grid_values()[..., :1]
    d = scene_dict(vol, data=g)
    s = scene_from_dict(d, "vol", "test")
    k = int(s.materials.tex[s.tri_material[0]])
    off = int(s.tex_info[k][0])
    np.testing.assert_array_equal(s.tex_data[off:off + 60], np.repeat(g.reshape(-1, 1), 3, 1))
    ms, hits, prims, pts = mitsuba_hits(s, d, n=80)
    want = np.array([np.array(si.bsdf().eval_diffuse_reflectance(si)) for si in hits])
    assert np.abs(kernel_albedo(s, prims, pts) - want).max() < 1e-4


def test_volume_textures_survive_the_scene_cache(vol, tmp_path):
    from engine.scene.record import Scene
    s = scene_from_dict(scene_dict(vol, wrap="mirror"), "vol", "test")
    s.save(tmp_path / "s.npz")
    t = Scene.load(tmp_path / "s.npz")
    np.testing.assert_array_equal(s.tex_to_local, t.tex_to_local)
    np.testing.assert_array_equal(s.tex_depth, t.tex_depth)
    assert s.content_hash() == t.content_hash()


def test_direct_light_matches_mitsuba(vol):
    from engine.direct import render_direct
    from engine.tracer import Tracer
    from harness.report.metrics import mean_ratio, relmse
    from reference.mitsuba import render
    mi = _mi()
    d = scene_dict(vol, integrator={"type": "direct"}, wrap="repeat")
    ours, _ = render_direct(Tracer(scene_from_dict(d, "vol", "test"), "local-stack", "cpu"), spp=64, seed=2)
    ref = render(mi.load_dict(d, parallel=False), spp=64, seed=5)[0]
    other = render(mi.load_dict(scene_dict(vol, integrator={"type": "direct"}, wrap="repeat", file="grid-flipped.vol"),
                                parallel=False), spp=64, seed=5)[0]
    e, e_other, mr = relmse(ours, ref), relmse(other, ref), mean_ratio(ours, ref)
    print(f"direct, volume texture: relMSE {e:.5f} (the grid mirrored: {e_other:.5f}), mean ratio {mr:.4f}")
    assert e < 0.01 and abs(mr - 1) < 0.02
    assert e_other > 3 * e


def test_photon_estimator_matches_mitsuba_path_tracer(vol):
    from engine.photon import PhotonParams, render_photonmap
    from engine.tracer import Tracer
    from reference.mitsuba import render
    mi = _mi()
    d = scene_dict(vol, integrator={"type": "path", "max_depth": 4}, wrap="mirror")
    tr = Tracer(scene_from_dict(d, "vol", "test"), "local-stack", "cpu")
    kw = dict(photons=300_000, radius=0.08, spp=16, seed=1, max_depth=4, estimator="nee")
    img, _ = render_photonmap(tr, PhotonParams.from_params(kw), progress=False)
    ref = render(mi.load_dict(d, parallel=False), spp=256, seed=3)[0]
    m = tr.trace_primary()["prim"] >= 0
    mr = float(img[m].mean() / ref[m].mean())
    print(f"nee, volume texture: mean ratio {mr:.4f}")
    assert abs(mr - 1) < 0.03


def test_converted_dict_refuses_volume_textures(vol):
    """reference.mitsuba.converted_dict cannot write a volume texture back: one line, not a KeyError."""
    from reference.mitsuba import converted_dict
    with pytest.raises(SceneError, match="volume texture cannot be written back") as e:
        converted_dict(scene_from_dict(scene_dict(vol), "vol", "test"))
    assert "\n" not in str(e.value)


@pytest.mark.parametrize("case,match", [
    ("channels", "the grid has 6 channels; Mitsuba evaluates a volume texture of 1 or 3 channels only"),
    ("constvolume", "a volume texture of a ConstVolume; only gridvolume is supported"),
])
def test_refused_cases(vol, case, match):
    mi = _mi()
    r = reflectance(vol)
    if case == "channels":
        r["volume"] = {"type": "gridvolume", "data": mi.TensorXf(np.full((2, 2, 2, 6), 0.5, np.float32)), "raw": True}
    else:
        r["volume"] = {"type": "constvolume", "value": 0.5}
    d = {"type": "scene", "sensor": {"type": "perspective"},
         "s": {"type": "rectangle", "bsdf": {"type": "diffuse", "reflectance": r}}}
    with pytest.raises(SceneError, match=match) as e:
        scene_from_dict(d, "vol", "test")
    assert "\n" not in str(e.value) and "in test" in str(e.value)
