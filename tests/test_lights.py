"""Spot and directional lights (Mitsuba's `spot` and `directional`) in every renderer.

Scene (32x32, box filter): a diffuse floor and back wall and a diffuse ball, lit by one spot
light (cutoff 25 degrees, beam width 15: its falloff ring crosses the floor) or one directional
light at an angle. Tolerances: the direct-light renderer against Mitsuba's `direct` pixel by
pixel (64 spp each: only the pixel samples differ, the lights being deltas): relMSE below 0.002,
and the same comparison against a changed light (another cutoff, another direction) at least
ten times as far off; the photon estimators against Mitsuba's path tracer (max_depth 4,
1024 spp) in the mean within 2%.
"""
import numpy as np
import pytest

from engine.direct import render_direct
from engine.mitsuba_util import set_variant
from engine.photon import PhotonParams, render_photonmap
from engine.scene import scene_from_dict
from engine.tracer import Tracer
from harness.report.metrics import mean_ratio, relmse
from reference.mitsuba import converted_dict, render, to_mitsuba_transforms

RES = 32


def rgb(*v):
    return {"type": "rgb", "value": list(v)}


def light(kind: str, changed: bool = False) -> dict:
    mi = set_variant("scalar_rgb")
    if kind == "spot":
        return {"type": "spot", "intensity": rgb(20.0, 18.0, 15.0), "cutoff_angle": 35.0 if changed else 25.0,
                "beam_width": 15.0,
                "to_world": mi.ScalarTransform4f().look_at([0.8, 1.5, 1.0], [0.0, -1.0, 0.0], [0, 1, 0])}
    return {"type": "directional", "irradiance": rgb(2.0, 2.0, 1.8),
            "direction": [0.2, -1.0, 0.3] if changed else [-0.5, -1.0, -0.4]}


def scene_dict(kind: str, integrator: dict, changed: bool = False) -> dict:
    mi = set_variant("scalar_rgb")
    T = mi.ScalarTransform4f
    return {"type": "scene", "integrator": integrator,
            "sensor": {"type": "perspective", "fov": 45, "to_world": T().look_at([0, 1.0, 3.5], [0, -0.4, 0], [0, 1, 0]),
                       "film": {"type": "hdrfilm", "width": RES, "height": RES, "rfilter": {"type": "box"}}},
            "floor": {"type": "rectangle", "to_world": T().translate([0, -1, 0]).rotate([1, 0, 0], -90).scale(2),
                      "bsdf": {"type": "diffuse", "reflectance": rgb(0.6, 0.6, 0.6)}},
            "wall": {"type": "rectangle", "to_world": T().translate([0, 0, -1.5]).scale(2),
                     "bsdf": {"type": "diffuse", "reflectance": rgb(0.5, 0.6, 0.4)}},
            "ball": {"type": "sphere", "center": [-0.4, -0.6, 0.2], "radius": 0.4,
                     "bsdf": {"type": "diffuse", "reflectance": rgb(0.7, 0.3, 0.3)}},
            "light": light(kind, changed)}


def mitsuba(d: dict, spp: int, seed: int = 0) -> np.ndarray:
    mi = set_variant("scalar_rgb")
    return render(mi.load_dict(d, parallel=False), spp=spp, seed=seed)[0]


@pytest.mark.parametrize("kind", ["spot", "directional"])
def test_direct_light_matches_mitsuba_direct(kind):
    d = scene_dict(kind, {"type": "direct"})
    ours, _ = render_direct(Tracer(scene_from_dict(d, kind, "test"), "local-stack", "cpu"), spp=64, seed=1)
    ref = mitsuba(d, 64, 3)
    other = mitsuba(scene_dict(kind, {"type": "direct"}, changed=True), 64, 3)
    e, e_other = relmse(ours, ref), relmse(other, ref)
    print(f"{kind}: relMSE {e:.5f} (changed light: {e_other:.5f}), mean ratio {mean_ratio(ours, ref):.4f}")
    assert e < 0.002 and e_other > 10 * e


@pytest.mark.parametrize("estimator", ["direct-vis", "nee", "sppm"])
@pytest.mark.parametrize("kind", ["spot", "directional"])
def test_photon_estimators_match_mitsuba(kind, estimator):
    d = scene_dict(kind, {"type": "path", "max_depth": 4})
    tr = Tracer(scene_from_dict(d, kind, "test"), "local-stack", "cpu")
    kw = dict(photons=500_000, radius=0.05, spp=16, seed=1, max_depth=4, estimator=estimator)
    if estimator == "sppm":
        kw.update(passes=8, radius=0.1)
    img = render_photonmap(tr, PhotonParams.from_params(kw), progress=False)[0]
    ref = mitsuba(d, 1024, 2)
    mr = mean_ratio(img, ref)
    print(f"{kind} {estimator}: mean ratio {mr:.4f}")
    assert np.isfinite(img).all() and abs(mr - 1) < 0.02


@pytest.mark.parametrize("kind", ["spot", "directional"])
def test_converted_scene_writes_the_light_back(kind):
    mi = set_variant("scalar_rgb")
    d = scene_dict(kind, {"type": "direct"})
    back = converted_dict(scene_from_dict(d, kind, "test"))
    back["integrator"] = {"type": "direct"}
    back["sensor"]["to_world"] = mi.ScalarTransform4f(back["sensor"]["to_world"])
    to_mitsuba_transforms(mi, back)
    assert relmse(mitsuba(back, 64, 3), mitsuba(d, 64, 3)) < 0.002


def test_scaled_spot_refused_in_one_line():
    from engine.errors import SceneError
    mi = set_variant("scalar_rgb")
    d = scene_dict("spot", {"type": "direct"})
    d["light"]["to_world"] = mi.ScalarTransform4f().scale(2.0)
    with pytest.raises(SceneError, match="rigid to_world"):
        scene_from_dict(d, "s", "test")
