"""A material preview as people write one: a smooth rough-conductor ball over a checkerboard floor
under an environment map, rendered by the photon estimators and matched to Mitsuba's path tracer.

Everything the scene uses is converted, none of it approximated: the analytic sphere shades with
its true normal (engine/scene/normals.py), the ball is GGX gold (engine/materials), the floor a
diffuse checkerboard (engine/scene/textures.py), the sky a rotated envmap importance-sampled by
luminance (engine/scene/envmap.py). 48x48, max_depth 6; Mitsuba `path` at 1024 spp. Tolerance
(the issue's): mean within 3%; measured in the test's output.
"""
import numpy as np
import pytest

from engine.mitsuba_util import set_variant
from engine.photon import PhotonParams, render_photonmap
from engine.scene import scene_from_dict
from engine.tracer import Tracer
from harness.report.metrics import mean_ratio
from reference.mitsuba import render

RES = 48
DEPTH = 6


def sky() -> np.ndarray:
    h, w = 32, 64
    y, x = np.mgrid[0:h, 0:w]
    img = np.stack([0.25 + 0.3 * y / h, 0.35 + 0.3 * y / h, 1.0 - 0.5 * y / h], -1)
    img[y > h // 2] *= 0.3  # a darker ground half
    img += 60.0 * np.exp(-((x - 20) ** 2 + (y - 8) ** 2) / 4.0)[..., None] * np.array([1.0, 0.92, 0.8])
    return img.astype(np.float32)


def preview_dict() -> dict:
    mi = set_variant("scalar_rgb")
    T = mi.ScalarTransform4f
    return {"type": "scene", "integrator": {"type": "path", "max_depth": DEPTH},
            "sensor": {"type": "perspective", "fov": 35,
                       "to_world": T().look_at([0.0, 1.2, 4.0], [0.0, -0.3, 0.0], [0, 1, 0]),
                       "film": {"type": "hdrfilm", "width": RES, "height": RES, "rfilter": {"type": "box"}}},
            "ball": {"type": "sphere", "center": [0.0, -0.2, 0.0], "radius": 0.8,
                     "bsdf": {"type": "roughconductor", "material": "Au", "distribution": "ggx", "alpha": 0.15}},
            "floor": {"type": "rectangle", "to_world": T().translate([0, -1, 0]).rotate([1, 0, 0], -90).scale(4),
                      "bsdf": {"type": "diffuse", "reflectance": {
                          "type": "checkerboard", "color0": {"type": "rgb", "value": [0.8, 0.8, 0.8]},
                          "color1": {"type": "rgb", "value": [0.2, 0.2, 0.2]},
                          "to_uv": T().scale([8, 8, 1])}}},
            "sky": {"type": "envmap", "bitmap": mi.Bitmap(sky()), "to_world": T().rotate([0, 1, 0], 60)}}


@pytest.fixture(scope="module")
def preview():
    mi = set_variant("scalar_rgb")
    d = preview_dict()
    return Tracer(scene_from_dict(d, "preview", "test"), "local-stack", "cpu"), \
        render(mi.load_dict(d, parallel=False), spp=1024, seed=1)[0]


@pytest.mark.parametrize("estimator", ["nee", "sppm"])
def test_material_preview_matches_mitsuba(preview, estimator):
    tracer, ref = preview
    kw = dict(photons=500_000, radius=0.05, spp=16, seed=2, max_depth=DEPTH, estimator=estimator)
    if estimator == "sppm":
        kw.update(passes=8, radius=0.1)
    img = render_photonmap(tracer, PhotonParams.from_params(kw), progress=False)[0]
    mr = mean_ratio(img, ref)
    print(f"material preview, {estimator}: mean ratio {mr:.4f}")
    assert tracer.scene.tri_normals is not None and tracer.scene.env_map is not None
    assert np.isfinite(img).all() and abs(mr - 1) < 0.03
