"""Next-event estimation with MIS (engine/photon/estimators/nee.py, ShadowRays): one BSDF-sampled
ray per visible point besides the light samples, the two combined by the power heuristic, in
nee, final-gather and sppm (`mis=true`, the default).

Scene (32x32): a near-specular copper floor (roughconductor, alpha 0.05) alone under a constant
environment (so that its light is direct light: a diffuse object reflected in so sharp a lobe
would be the photon gather's noise, not next-event's), where the light samples (cosine-distributed for the environment)
rarely meet the floor's lobe. Against Mitsuba's path tracer (1024 spp): with MIS the mean within
1% and relMSE below 0.01 (measured 0.9997 and 0.00008-0.00015); the light samples alone
(`mis=false`) at least 100x worse in relMSE (measured 2.2-4.3: the same mean in expectation, but
a few samples that meet the lobe carry the whole highlight). Also: the same
mean with and without MIS on the Cornell box, and the split layout's image equal to uber's.
"""
import functools

import numpy as np
import pytest

from engine.mitsuba_util import set_variant
from engine.photon import PhotonParams, render_photonmap
from engine.scene import load_scene, scene_from_dict
from engine.tracer import Tracer
from harness.report.metrics import mean_ratio, relmse

RES, DEPTH = 32, 6


def rgb(*v):
    return {"type": "rgb", "value": list(v)}


def scene_dict() -> dict:
    mi = set_variant("scalar_rgb")
    T = mi.ScalarTransform4f
    return {"type": "scene", "integrator": {"type": "path", "max_depth": DEPTH},
            "sensor": {"type": "perspective", "fov": 45, "to_world": T().look_at([0, 1.0, 3.5], [0, -0.4, 0], [0, 1, 0]),
                       "film": {"type": "hdrfilm", "width": RES, "height": RES, "rfilter": {"type": "box"}}},
            "floor": {"type": "rectangle", "to_world": T().translate([0, -1, 0]).rotate([1, 0, 0], -90).scale(2),
                      "bsdf": {"type": "roughconductor", "material": "Cu", "alpha": 0.05}},
            "sky": {"type": "constant", "radiance": rgb(1.0, 0.9, 0.8)}}


@functools.cache
def case():
    from reference.mitsuba import render
    mi = set_variant("scalar_rgb")
    d = scene_dict()
    return Tracer(scene_from_dict(d, "copper", "test"), "local-stack", "cpu"), \
        render(mi.load_dict(d, parallel=False), spp=1024, seed=7)[0]


def params(estimator: str, mis: bool, seed: int = 3, **kw) -> PhotonParams:
    p = dict(photons=100_000, radius=0.05, spp=16, seed=seed, max_depth=DEPTH, estimator=estimator,
             estimator_params={"mis": mis})
    if estimator == "sppm":
        p.update(passes=2, radius=0.1)
    if estimator == "final-gather":
        p["estimator_params"]["gather_rays"] = 4
    p.update(kw)
    return PhotonParams.from_params(p)


@pytest.mark.parametrize("estimator", ["nee", "final-gather", "sppm"])
def test_mis_tames_a_sharp_glossy_floor_under_an_environment(estimator):
    tracer, ref = case()
    img = render_photonmap(tracer, params(estimator, True), progress=False)[0]
    alone = render_photonmap(tracer, params(estimator, False), progress=False)[0]
    e, e_alone, mr = relmse(img, ref), relmse(alone, ref), mean_ratio(img, ref)
    print(f"{estimator}: with MIS relMSE {e:.5f}, mean ratio {mr:.4f}; light samples alone relMSE {e_alone:.3f}")
    assert abs(mr - 1) < 0.01 and e < 0.01
    assert e_alone > 100 * e


def test_mis_is_the_default_and_keeps_the_mean_on_the_cornell_box():
    from engine.photon.estimators import estimator_params
    for name in ("nee", "final-gather", "sppm"):
        assert estimator_params(name, None).mis is True
    tracer = Tracer(load_scene("cornell-box", 32, 32), "local-stack", "cpu")
    a = render_photonmap(tracer, params("nee", True, photons=50_000, max_depth=8), progress=False)[0]
    b = render_photonmap(tracer, params("nee", False, photons=50_000, max_depth=8), progress=False)[0]
    assert abs(mean_ratio(a, b) - 1) < 0.01 and relmse(a, b) < 0.01


def test_split_layout_renders_the_uber_image():
    tracer, _ = case()
    ref = render_photonmap(tracer, params("nee", True, photons=10_000, spp=2), progress=False)[0]
    img = render_photonmap(tracer, params("nee", True, photons=10_000, spp=2, layout="split"), progress=False)[0]
    assert ref.mean() > 0
    np.testing.assert_array_equal(img, ref)
