"""The direct-light renderer with every BSDF of engine/materials against Mitsuba's `direct`
integrator, pixel by pixel.

Scene (32x32, box filter): a floor of the BSDF under test seen at a grazing angle (so its
highlight of the lamp fills part of the image), a small ball of the same BSDF (smooth normals),
a diffuse back wall, a rectangular area light and a point light. Both renderers take 256
samples per pixel (light and BSDF samples, power heuristic). Tolerances, measured at these
settings: relMSE against Mitsuba below 0.02 and mean within 3%; and the same comparison with
the BSDF's roughness (or its colour) changed in Mitsuba's scene must be at least twice as far
off, so each test can fail.
"""
import numpy as np
import pytest

from engine.direct import render_direct
from engine.mitsuba_util import set_variant
from engine.scene import scene_from_dict
from engine.tracer import Tracer
from harness.report.metrics import mean_ratio, relmse
from reference.mitsuba import render

RES = 32
SPP = 256


def rgb(*v):
    return {"type": "rgb", "value": list(v)}


BSDFS = {
    "roughconductor-ggx": ({"type": "roughconductor", "material": "Au", "distribution": "ggx", "alpha": 0.2},
                           {"alpha": 0.5}),
    "roughconductor-beckmann-aniso": ({"type": "roughconductor", "material": "Cu", "distribution": "beckmann",
                                       "alpha_u": 0.05, "alpha_v": 0.3}, {"alpha_u": 0.3, "alpha_v": 0.05}),
    "roughdielectric": ({"type": "roughdielectric", "distribution": "ggx", "alpha": 0.15, "int_ior": 1.5},
                        {"alpha": 0.5}),
    "plastic": ({"type": "plastic", "diffuse_reflectance": rgb(0.1, 0.3, 0.6), "int_ior": 1.9},
                {"diffuse_reflectance": rgb(0.6, 0.3, 0.1)}),
    "roughplastic": ({"type": "roughplastic", "distribution": "beckmann", "alpha": 0.1,
                      "diffuse_reflectance": rgb(0.5, 0.2, 0.1)}, {"alpha": 0.4}),
    "conductor": ({"type": "conductor", "material": "Ag"}, {"specular_reflectance": rgb(0.2, 0.2, 0.2)}),
    "dielectric": ({"type": "dielectric", "int_ior": 1.5}, {"int_ior": 2.4}),
    "thindielectric": ({"type": "thindielectric", "int_ior": 1.5}, {"int_ior": 3.0}),
    "twosided-roughconductor": ({"type": "twosided", "bsdf": {"type": "roughconductor", "material": "Al",
                                                               "alpha": 0.1}}, {"bsdf": {"type": "roughconductor",
                                                                                         "material": "Al",
                                                                                         "alpha": 0.4}}),
}


def scene_dict(bsdf: dict, ball: bool = True) -> dict:
    mi = set_variant("scalar_rgb")
    T = mi.ScalarTransform4f
    d = {"type": "scene", "integrator": {"type": "direct"},
            "sensor": {"type": "perspective", "fov": 45, "to_world": T().look_at([0, 1.0, 3.5], [0, -0.4, 0], [0, 1, 0]),
                       "film": {"type": "hdrfilm", "width": RES, "height": RES, "rfilter": {"type": "box"}}},
            "mat": dict(bsdf, id="mat"),
            "floor": {"type": "rectangle", "to_world": T().translate([0, -1, 0]).rotate([1, 0, 0], -90).scale(2),
                      "bsdf": {"type": "ref", "id": "mat"}},
            "ball": {"type": "sphere", "center": [0.5, -0.6, 0.3], "radius": 0.4, "bsdf": {"type": "ref", "id": "mat"}},
            "wall": {"type": "rectangle", "to_world": T().translate([0, 0, -1.5]).scale(2),
                     "bsdf": {"type": "diffuse", "reflectance": rgb(0.6, 0.6, 0.6)}},
            "lamp": {"type": "rectangle", "to_world": T().translate([0, 0.6, -1.4]).rotate([1, 0, 0], 20).scale(0.4),
                     "emitter": {"type": "area", "radiance": rgb(10.0, 10.0, 10.0)}},
            "point": {"type": "point", "position": [-1.0, 1.0, 1.0], "intensity": rgb(3.0, 3.0, 3.0)}}
    if not ball:
        del d["ball"]
    return d


def mitsuba_image(d: dict) -> np.ndarray:
    mi = set_variant("scalar_rgb")
    return render(mi.load_dict(d, parallel=False), spp=SPP, seed=11)[0]


@pytest.mark.parametrize("name", sorted(BSDFS))
def test_direct_light_matches_mitsuba_direct(name):
    bsdf, changed = BSDFS[name]
    d = scene_dict(bsdf)
    s = scene_from_dict(d, name, "test")
    ours, _ = render_direct(Tracer(s, "local-stack", "cpu"), spp=SPP, seed=3)
    ref = mitsuba_image(d)
    other = mitsuba_image(scene_dict({**bsdf, **changed}))
    e, e_other = relmse(ours, ref), relmse(other, ref)
    mr = mean_ratio(ours, ref)
    print(f"{name}: relMSE {e:.5f} (the changed BSDF: {e_other:.5f}), mean ratio {mr:.4f}")
    assert np.isfinite(ours).all()
    assert e < 0.02 and abs(mr - 1) < 0.03
    assert e_other > 2 * e


def test_converted_scene_round_trips_every_bsdf():
    """reference.mitsuba.converted_dict writes each BSDF back: Mitsuba reads the same parameters."""
    from engine.materials import params_from_mitsuba
    from reference.mitsuba import converted_dict
    mi = set_variant("scalar_rgb")
    for name, (bsdf, _) in BSDFS.items():
        s = scene_from_dict(scene_dict(bsdf), name, "test")
        d = converted_dict(s)
        back = [v for k, v in d.items() if k.startswith("material")]
        for i, b in enumerate(back):
            obj = mi.load_dict(b)
            inner = b["bsdf"] if b["type"] == "twosided" else b
            cls = mi.load_dict(inner).class_name()
            p = params_from_mitsuba(mi, obj, "brdf_0." if b["type"] == "twosided" else "", cls)
            want = s.materials.params[i]
            for key in ("kind", "distribution", "alpha_u", "alpha_v", "eta", "conductor_eta", "conductor_k",
                        "diffuse_reflectance", "specular_reflectance"):
                np.testing.assert_allclose(np.asarray(p[key], float), np.asarray(want[key], float), rtol=1e-6,
                                           err_msg=f"{name}: {key}")
