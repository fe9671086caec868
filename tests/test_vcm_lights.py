"""The bidirectional estimators (vcm, bdpt, bpm, lt) with spot, directional and environment-map
lights (engine/photon/vcm/lights.py) against Mitsuba's path tracer (projectors and textured
area lights: tests/test_emitter_textures.py).

Scenes: tests/test_lights.py's (a diffuse floor, wall and ball under one spot or one
directional light) and tests/test_envmap.py's (under a sky map); reference: Mitsuba's path
tracer at max_depth 4, 1024 spp. bdpt and lt are unbiased: their mean within 2% (3% under the
map, whose reference is noisier), and bdpt's image within a relMSE limit pixel by pixel; vcm and
bpm (consistent) within 3% in the mean. Each light is also checked against a changed one
(another cutoff, direction, rotation of the map): at least twice as far off in relMSE, so the
pixel test can fail.
"""
import numpy as np
import pytest

import test_envmap
import test_lights
from engine.mitsuba_util import set_variant
from engine.photon import PhotonParams, render_photonmap
from engine.scene import scene_from_dict
from engine.tracer import Tracer
from harness.report.metrics import mean_ratio, relmse
from reference.mitsuba import render

DEPTH = 4
PATH = {"type": "path", "max_depth": DEPTH}
SETTINGS = {
    "bdpt": dict(photons=16384, passes=2),
    "lt": dict(photons=65536, passes=2),
    "vcm": dict(photons=16384, radius=0.05, passes=2),
    "bpm": dict(photons=131072, radius=0.05, passes=4),  # (consistent: 0.978 of the map scene at 2 passes)
}


def scene(kind: str, changed: bool = False) -> dict:
    if kind == "envmap":
        return test_envmap.scene_dict(PATH, turn=120.0 if changed else 30.0)
    return test_lights.scene_dict(kind, PATH, changed)


@pytest.fixture(scope="module")
def refs():
    mi = set_variant("scalar_rgb")
    out = {}
    for kind in ("spot", "directional", "envmap"):
        for changed in (False, True):
            out[kind, changed] = render(mi.load_dict(scene(kind, changed), parallel=False), spp=1024, seed=5)[0]
        out[kind] = Tracer(scene_from_dict(scene(kind), kind, "test"), "local-stack", "cpu")
    return out


@pytest.mark.parametrize("estimator", sorted(SETTINGS))
@pytest.mark.parametrize("kind", ["spot", "directional", "envmap"])
def test_bidirectional_estimators_match_mitsuba(refs, kind, estimator):
    p = dict(SETTINGS[estimator], spp=4, seed=1, max_depth=DEPTH, estimator=estimator)
    img = render_photonmap(refs[kind], PhotonParams.from_params(p), progress=False)[0]
    ref = refs[kind, False]
    mr, e, e_other = mean_ratio(img, ref), relmse(img, ref), relmse(refs[kind, True], ref)
    print(f"{kind} {estimator}: mean ratio {mr:.4f}, relMSE {e:.5f} (changed light: {e_other:.5f})")
    assert np.isfinite(img).all()
    tol = 0.02 if estimator in ("bdpt", "lt") and kind != "envmap" else 0.03
    assert abs(mr - 1) < tol
    if estimator == "bdpt":
        assert e < 0.05 and e_other > 2 * e
