"""GPU-only checks (marked `gpu`: skipped, with the reason shown, where Warp sees no CUDA device).

They use only the GPU and Mitsuba (the GPU machine's Warp may lack the CPU back end):
every pair on the GPU against local-stack/uber on the GPU, local-stack on the GPU against
Mitsuba's ray_intersect, the photon map on the GPU against Mitsuba's path tracer, and the
photon map's bit-for-bit guarantees (same seed; one device summing passes on the device
versus the host summing them).
"""
import numpy as np
import pytest

from harness.bench.agreement import hit_agreement
from engine.layouts import valid_pairs
from engine.scene import load_scene
from engine.tracer import Tracer

pytestmark = pytest.mark.gpu
GPU = "cuda:0"


@pytest.fixture(scope="module")
def chairs():
    scene = load_scene("chairs-4", 64, 64)
    return scene, Tracer(scene, "local-stack", GPU).trace_primary_layout("uber")


@pytest.mark.parametrize("algo, layout", valid_pairs())
def test_gpu_pair_equals_reference_pair(chairs, algo, layout):
    scene, ref = chairs
    out = Tracer(scene, algo, GPU).trace_primary_layout(layout)
    same = out["prim"] == ref["prim"]
    if algo == "warp-bvh":  # a different structure and triangle test: listed in the CPU tests, loose here
        assert same.mean() >= 0.99
    else:  # the same triangle test on the same device: only exact ties may pick another triangle
        assert same.mean() >= 0.999
    both = same & (ref["prim"] >= 0)
    np.testing.assert_allclose(out["t"][both], ref["t"][both], rtol=1e-5)


@pytest.mark.parametrize("name", ["cornell-box", "chairs-4"])
def test_gpu_trace_matches_mitsuba(name):
    from reference.mitsuba import load_mitsuba, ray_intersect
    res = 64
    scene = load_scene(name, res, res)
    hits = Tracer(scene, "local-stack", GPU).trace_primary()
    o, d = scene.camera.pixel_centre_rays()
    t_ref, _ = ray_intersect(load_mitsuba(name, width=res, height=res), o, d)
    a = hit_agreement(scene, o, d, hits["t"], t_ref)
    assert a["hitmiss"] >= 0.999, a
    assert a["t_within"] >= 0.999, a
    assert a["excused"] <= 0.01 * res * res, a


def test_kernel_attributes_on_gpu():
    from harness.bench.kernels import measure_kernels
    rows = measure_kernels("local-stack", "split", GPU)["kernels"]
    assert all(r["registers"] > 0 and 0 < r["occupancy"] <= 1 for r in rows)


def test_photon_map_gpu_matches_mitsuba_path():
    """The CPU test's scene, photons and thresholds (tests/test_photons.py), on the GPU."""
    from engine.photon import render_photonmap
    from harness.report.metrics import mean_ratio, relmse
    from reference.mitsuba import load_mitsuba, render
    res, depth = 24, 8
    scene = load_scene("cornell-box", res, res)
    ref, _ = render(load_mitsuba("cornell-box", width=res, height=res,
                                 integrator={"type": "path", "max_depth": depth}), spp=2048, seed=11)
    img, st = render_photonmap(Tracer(scene, "local-stack", GPU),
                               dict(photons="1M", radius=0.02, spp=64, seed=1, max_depth=depth), progress=False)
    assert abs(mean_ratio(img, ref) - 1) < 0.02
    assert relmse(img, ref) < 0.01
    assert st["photons_stored"] > st["photons_emitted"]


def test_photon_map_gpu_bit_for_bit():
    """Same seed: the same image. Passes summed on the device (one tracer) equal passes summed
    on the host in pass order (a list of tracers), bit for bit."""
    from engine.photon import render_photonmap
    scene = load_scene("cornell-box", 32, 32)
    p = dict(photons=300_000, passes=3, seed=5, radius=0.05)
    t = Tracer(scene, "local-stack", GPU)
    a, _ = render_photonmap(t, p, progress=False)
    b, _ = render_photonmap(t, p, progress=False)
    c, _ = render_photonmap([t, Tracer(scene, "local-stack", GPU)], p, progress=False)
    assert a.max() > 0
    np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(a, c)


@pytest.mark.parametrize("layout", ["split", "multipass"])
def test_photon_map_gpu_layouts_agree(layout):
    """Photon and eye rays through the split and multipass layouts on the GPU: the uber
    layout's image (exactly on the CPU; here up to FMA contraction in other kernels)."""
    from engine.photon import render_photonmap
    from harness.report.metrics import mean_ratio
    scene = load_scene("cornell-glass", 32, 32)
    p = dict(photons=200_000, seed=2, radius=0.05, spp=4, max_depth=6)
    ref, _ = render_photonmap(Tracer(scene, "local-stack", GPU), p, progress=False)
    img, _ = render_photonmap(Tracer(scene, "local-stack", GPU), dict(p, layout=layout), progress=False)
    assert abs(mean_ratio(img, ref) - 1) < 1e-3
    assert np.mean(np.isclose(img, ref, rtol=1e-3, atol=1e-6)) > 0.99
