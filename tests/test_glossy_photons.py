"""The photon estimators with rough and layered BSDFs (engine/materials) against Mitsuba.

Scene (32x32, box filter, max_depth 5): a floor of the BSDF under test under a rectangular area
light, a diffuse ball and a diffuse back wall. Photons are stored on every surface with a
non-Dirac lobe and bounced by the BSDF's own importance-mode sampling; a visible point on a
non-Lambertian surface weighs every photon by f(eye, photon); plastic's smooth coating is
followed like a mirror, with Mitsuba's lobe probability. Reference: Mitsuba's path tracer at
1024 spp (and its particle tracer for the photon bounces). No point light: a path tracer cannot
sample a point light seen through a Dirac lobe (its caustics on the wall), so its image lacks
light that the photons carry (measured: +2.5% with a point light over a smooth-conductor floor).
Tolerances: mean within 2% of the reference (measured 0.1-1.6%, thin glass the largest), finite everywhere.
The bidirectional vcm, bdpt and bpm: 0.1-1.7% at one pass (plastic at 8 passes against a 4096-spp
reference: bdpt 1.0003, vcm 1.0005).
"""
import numpy as np
import pytest

from engine.mitsuba_util import set_variant
from engine.photon import PhotonParams, render_photonmap
from engine.photon.record import caustics_possible
from engine.scene import scene_from_dict
from engine.tracer import Tracer
from harness.report.metrics import mean_ratio
from reference.mitsuba import render

RES = 32
DEPTH = 5


def rgb(*v):
    return {"type": "rgb", "value": list(v)}


FLOORS = {
    "roughconductor": {"type": "roughconductor", "material": "Au", "distribution": "ggx", "alpha": 0.2},
    "roughplastic": {"type": "roughplastic", "distribution": "beckmann", "alpha": 0.1,
                     "diffuse_reflectance": rgb(0.5, 0.2, 0.1)},
    "plastic": {"type": "plastic", "diffuse_reflectance": rgb(0.1, 0.3, 0.6), "int_ior": 1.9},
    "roughdielectric": {"type": "roughdielectric", "distribution": "ggx", "alpha": 0.15, "int_ior": 1.5},
    "thindielectric": {"type": "thindielectric", "int_ior": 1.5},
    "twosided-roughconductor": {"type": "twosided", "bsdf": {"type": "roughconductor", "material": "Al",
                                                             "alpha": 0.3}},
}
SETTINGS = {
    "direct-vis": dict(photons=500_000, radius=0.05),
    "nee": dict(photons=500_000, radius=0.05),
    "final-gather": dict(photons=200_000, radius=0.1, estimator_params={"gather_rays": 8}),
    "sppm": dict(photons=500_000, radius=0.1, passes=8),
    # the bidirectional estimators (engine/photon/vcm): light subpaths (lt cannot see a Dirac
    # floor: tests/test_vcm.py)
    "vcm": dict(photons=65536, radius=0.05),
    "bdpt": dict(photons=65536),
    "bpm": dict(photons=65536, radius=0.05),
}


def scene_dict(floor: dict, integrator: dict | None = None) -> dict:
    mi = set_variant("scalar_rgb")
    T = mi.ScalarTransform4f
    return {"type": "scene", "integrator": integrator or {"type": "path", "max_depth": DEPTH},
            "sensor": {"type": "perspective", "fov": 45, "to_world": T().look_at([0, 1.0, 3.5], [0, -0.4, 0], [0, 1, 0]),
                       "film": {"type": "hdrfilm", "width": RES, "height": RES, "rfilter": {"type": "box"}}},
            "floor": {"type": "rectangle", "to_world": T().translate([0, -1, 0]).rotate([1, 0, 0], -90).scale(2),
                      "bsdf": floor},
            "ball": {"type": "sphere", "center": [0.5, -0.6, 0.3], "radius": 0.4,
                     "bsdf": {"type": "diffuse", "reflectance": rgb(0.7, 0.7, 0.7)}},
            "wall": {"type": "rectangle", "to_world": T().translate([0, 0, -1.5]).scale(2),
                     "bsdf": {"type": "diffuse", "reflectance": rgb(0.6, 0.6, 0.6)}},
            "lamp": {"type": "rectangle", "to_world": T().translate([0, 0.6, -1.4]).rotate([1, 0, 0], 20).scale(0.4),
                     "emitter": {"type": "area", "radiance": rgb(10.0, 10.0, 10.0)}}}


@pytest.fixture(scope="module")
def cases():
    mi = set_variant("scalar_rgb")
    out = {}
    for name, floor in FLOORS.items():
        d = scene_dict(floor)
        out[name] = (Tracer(scene_from_dict(d, name, "test"), "local-stack", "cpu"),
                     render(mi.load_dict(d, parallel=False), spp=1024, seed=1)[0])
    return out


def pm(tracer, estimator, **kw):
    p = dict(SETTINGS[estimator], spp=16, seed=1, max_depth=DEPTH, estimator=estimator)
    p.update(kw)
    return render_photonmap(tracer, PhotonParams.from_params(p), progress=False)[0]


@pytest.mark.parametrize("estimator", sorted(SETTINGS))
@pytest.mark.parametrize("name", sorted(FLOORS))
def test_estimators_match_mitsuba_with_rough_bsdfs(cases, name, estimator):
    tracer, ref = cases[name]
    img = pm(tracer, estimator)
    mr = mean_ratio(img, ref)
    print(f"{name} {estimator}: mean ratio {mr:.4f}")
    assert np.isfinite(img).all()
    assert abs(mr - 1) < 0.02


def test_glossy_photon_bounces_match_mitsubas_particle_tracer():
    """Light reaching the wall and ball after a bounce off the rough floor: the photon map alone
    (direct visualisation) against Mitsuba's particle tracer (light paths splatted to the camera)."""
    mi = set_variant("scalar_rgb")
    d = scene_dict(FLOORS["roughconductor"], {"type": "ptracer", "max_depth": DEPTH})
    ref = render(mi.load_dict(d, parallel=False), spp=1024, seed=2)[0]
    img = pm(Tracer(scene_from_dict(d, "rc", "test"), "local-stack", "cpu"), "direct-vis")
    assert abs(mean_ratio(img, ref) - 1) < 0.02


def test_which_lobes_count_as_specular_for_the_caustic_map():
    """Dirac lobes alone make caustic photons: a rough conductor's bounce is 'diffuse' for the
    photon classes (no caustic map), plastic's smooth coating and thin glass are specular."""
    for name, want in (("roughconductor", False), ("roughplastic", False), ("roughdielectric", False),
                       ("plastic", True), ("thindielectric", True)):
        s = scene_from_dict(scene_dict(FLOORS[name]), name, "test")
        assert caustics_possible(s) is want, name


def test_plastic_caustic_split_has_the_same_mean(cases):
    """nee with the coating's caustics in their own map, and with one map of every bounced
    photon: the same expectation (the maps hold the same photons)."""
    tracer, ref = cases["plastic"]
    a = pm(tracer, "nee", estimator_params={"caustic_map": True})
    b = pm(tracer, "nee", estimator_params={"caustic_map": False})
    assert abs(mean_ratio(a, b) - 1) < 0.01
