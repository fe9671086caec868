"""`trace` agrees with Mitsuba's ray_intersect on the same camera rays (foundation issue)."""
import numpy as np
import pytest

from harness.bench.agreement import hit_agreement
from conftest import have_external
from engine.scene import load_scene
from engine.tracer import Tracer
from reference.mitsuba import load_mitsuba, ray_intersect

CASES = [("cornell-box", 64), ("cornell-box-point", 64), ("chairs-4", 64),
         pytest.param("bunny", 48, marks=pytest.mark.skipif(not have_external("bunny"), reason="bunny.ply not found"))]


@pytest.mark.parametrize("name, res", CASES)
def test_trace_matches_mitsuba(name, res):
    scene = load_scene(name, res, res)
    hits = Tracer(scene, "local-stack", "cpu").trace_primary()
    o, d = scene.camera.pixel_centre_rays()
    t_ref, _ = ray_intersect(load_mitsuba(name, width=res, height=res), o, d)
    a = hit_agreement(scene, o, d, hits["t"], t_ref)
    assert a["hits"] > 0.2 * res * res
    assert a["hitmiss"] >= 0.999, a
    assert a["t_within"] >= 0.999, a
    assert a["excused"] <= 0.01 * res * res, a  # cracks are rare; many would hide a bug
    # prim, normal are consistent with t
    hit = hits["prim"] >= 0
    assert (np.isfinite(hits["t"]) == hit).all()
    np.testing.assert_allclose(np.linalg.norm(hits["normal"][hit], axis=-1), 1.0, atol=1e-5)
