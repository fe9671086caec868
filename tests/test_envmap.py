"""Environment maps (Mitsuba's `envmap`, engine/scene/envmap.py) in every renderer.

Map: a 32x16 synthetic sky (a blue gradient and a bright sun blob), rotated by its to_world.
Tolerances: the kernel lookup equals Mitsuba's eval to 1e-5; the sampler's pdf equals the pdf
function at its own samples, and its estimate of the map's integral matches the host's within
2%; the direct-light renderer matches Mitsuba's `direct` pixel by pixel (relMSE below 0.01 at
256 spp; a map rotated by 90 degrees must be at least five times as far off) and the photon
estimators its path tracer in the mean (within 3%, 1024 spp reference).
"""
import numpy as np
import pytest
import warp as wp

from engine.direct import render_direct
from engine.mitsuba_util import set_variant
from engine.photon import PhotonParams, render_photonmap
from engine.scene import scene_from_dict
from engine.scene.envmap import EnvMap, envmap_eval, envmap_pdf, envmap_power, envmap_sample, upload_envmap
from engine.tracer import Tracer
from harness.report.metrics import mean_ratio, relmse
from reference.mitsuba import converted_dict, render, to_mitsuba_transforms

RES = 32


def sky() -> np.ndarray:
    h, w = 16, 32
    y, x = np.mgrid[0:h, 0:w]
    img = np.stack([0.2 + 0.3 * y / h, 0.3 + 0.3 * y / h, 0.9 - 0.4 * y / h], -1)
    img += 40.0 * np.exp(-((x - 8) ** 2 + (y - 4) ** 2) / 3.0)[..., None] * np.array([1.0, 0.9, 0.7])
    return img.astype(np.float32)


def scene_dict(integrator: dict, turn: float = 30.0) -> dict:
    mi = set_variant("scalar_rgb")
    T = mi.ScalarTransform4f
    return {"type": "scene", "integrator": integrator,
            "sensor": {"type": "perspective", "fov": 45, "to_world": T().look_at([0, 1.0, 3.5], [0, -0.4, 0], [0, 1, 0]),
                       "film": {"type": "hdrfilm", "width": RES, "height": RES, "rfilter": {"type": "box"}}},
            "floor": {"type": "rectangle", "to_world": T().translate([0, -1, 0]).rotate([1, 0, 0], -90).scale(2),
                      "bsdf": {"type": "diffuse", "reflectance": {"type": "rgb", "value": [0.6, 0.6, 0.6]}}},
            "ball": {"type": "sphere", "center": [0.0, -0.5, 0.0], "radius": 0.5,
                     "bsdf": {"type": "roughconductor", "material": "Al", "alpha": 0.2}},
            "sky": {"type": "envmap", "bitmap": mi.Bitmap(sky()), "scale": 0.5,
                    "to_world": T().rotate([0, 1, 0], turn)}}


@wp.kernel
def _probe(e: EnvMap, d: wp.array(dtype=wp.vec3), u: wp.array(dtype=wp.vec2), val: wp.array(dtype=wp.vec3),
           sd: wp.array(dtype=wp.vec3), sp: wp.array(dtype=float), sp2: wp.array(dtype=float),
           sval: wp.array(dtype=wp.vec3)):
    i = wp.tid()
    val[i] = envmap_eval(e, d[i])
    w, p = envmap_sample(e, u[i][0], u[i][1])
    sd[i] = w
    sp[i] = p
    sp2[i] = envmap_pdf(e, w)
    sval[i] = envmap_eval(e, w)


def test_lookup_and_sampling():
    mi = set_variant("scalar_rgb")
    d = scene_dict({"type": "direct"})
    s = scene_from_dict(d, "env", "test")
    em = [e for e in mi.load_dict(d, parallel=False).emitters() if e.class_name() == "EnvironmentMapEmitter"][0]
    n = 4096
    rng = np.random.default_rng(3)
    dirs = rng.normal(size=(n, 3))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    u = rng.random((n, 2))
    arr = {k: wp.empty(n, dtype=t, device="cpu") for k, t in
           (("val", wp.vec3), ("sd", wp.vec3), ("sp", float), ("sp2", float), ("sval", wp.vec3))}
    wp.launch(_probe, n, inputs=[upload_envmap(s, "cpu"), wp.array(dirs.astype(np.float32), dtype=wp.vec3, device="cpu"),
                                 wp.array(u.astype(np.float32), dtype=wp.vec2, device="cpu"), *arr.values()],
              device="cpu")
    got = {k: a.numpy() for k, a in arr.items()}
    for i in range(0, n, 16):
        si = mi.SurfaceInteraction3f()
        si.wi = mi.Vector3f(*(-dirs[i]).tolist())
        np.testing.assert_allclose(got["val"][i], np.array(em.eval(si)), rtol=1e-5, atol=1e-5)
    ok = got["sp"] > 0
    np.testing.assert_allclose(got["sp2"][ok], got["sp"][ok], rtol=1e-3)
    est = (got["sval"][ok] / got["sp"][ok, None]).sum(0) / n
    np.testing.assert_allclose(est, envmap_power(s), rtol=0.02)


def test_direct_light_matches_mitsuba_direct():
    mi = set_variant("scalar_rgb")
    d = scene_dict({"type": "direct"})
    ours, _ = render_direct(Tracer(scene_from_dict(d, "env", "test"), "local-stack", "cpu"), spp=256, seed=1)
    ref = render(mi.load_dict(d, parallel=False), spp=256, seed=2)[0]
    other = render(mi.load_dict(scene_dict({"type": "direct"}, turn=120.0), parallel=False), spp=256, seed=2)[0]
    e, e_other = relmse(ours, ref), relmse(other, ref)
    print(f"envmap direct: relMSE {e:.5f} (rotated map: {e_other:.5f}), mean ratio {mean_ratio(ours, ref):.4f}")
    assert e < 0.01 and e_other > 5 * e and abs(mean_ratio(ours, ref) - 1) < 0.02


@pytest.mark.parametrize("estimator", ["direct-vis", "nee", "sppm"])
def test_photon_estimators_match_mitsuba(estimator):
    mi = set_variant("scalar_rgb")
    d = scene_dict({"type": "path", "max_depth": 4})
    tr = Tracer(scene_from_dict(d, "env", "test"), "local-stack", "cpu")
    kw = dict(photons=500_000, radius=0.05, spp=16, seed=1, max_depth=4, estimator=estimator)
    if estimator == "sppm":
        kw.update(passes=8, radius=0.1)
    img = render_photonmap(tr, PhotonParams.from_params(kw), progress=False)[0]
    ref = render(mi.load_dict(d, parallel=False), spp=1024, seed=4)[0]
    mr = mean_ratio(img, ref)
    print(f"envmap {estimator}: mean ratio {mr:.4f}")
    assert np.isfinite(img).all() and abs(mr - 1) < 0.03


def test_converted_scene_writes_the_map_back():
    mi = set_variant("scalar_rgb")
    d = scene_dict({"type": "direct"})
    back = converted_dict(scene_from_dict(d, "env", "test"))
    back["integrator"] = {"type": "direct"}
    back["sensor"]["to_world"] = mi.ScalarTransform4f(back["sensor"]["to_world"])
    to_mitsuba_transforms(mi, back)
    a = render(mi.load_dict(d, parallel=False), spp=64, seed=5)[0]
    b = render(mi.load_dict(back, parallel=False), spp=64, seed=5)[0]
    assert relmse(b, a) < 0.01
