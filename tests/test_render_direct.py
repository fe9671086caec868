"""Direct-light render of cornell-box-point matches Mitsuba's `direct` integrator."""
import numpy as np

from engine.direct import render_direct
from engine.scene import load_scene
from engine.tracer import Tracer
from harness.report.metrics import mean_ratio, relmse
from imagecheck import assert_image_close
from reference.mitsuba import load_mitsuba, render

RES = 48


def test_direct_matches_mitsuba_direct(tmp_path):
    scene = load_scene("cornell-box-point", RES, RES)
    ours, _ = render_direct(Tracer(scene, "local-stack", "cpu"), spp=64, seed=3)
    ms = load_mitsuba("cornell-box-point", width=RES, height=RES, integrator={"type": "direct"})
    ref, _ = render(ms, spp=64, seed=7)
    assert ours.shape == ref.shape
    assert_image_close(ours, ref, name="direct-cornell-box-point", relmse_max=0.01, out_dir=tmp_path)
    assert abs(mean_ratio(ours, ref) - 1) < 0.03
    assert relmse(ours, ref) < 0.01


def test_direct_area_light_mean():
    """The area-lit box: mean radiance within a few percent of Mitsuba's direct integrator."""
    scene = load_scene("cornell-box", RES, RES)
    ours, st = render_direct(Tracer(scene, "local-stack", "cpu"), spp=32, seed=1)
    ref, _ = render(load_mitsuba("cornell-box", width=RES, height=RES, integrator={"type": "direct"}), spp=64)
    assert abs(mean_ratio(ours, ref) - 1) < 0.03
    assert st["rays"] > RES * RES * 32
    assert np.isfinite(ours).all()
