"""The bidirectional estimators in every kernel layout (engine/photon/vcm/wavefront.py) on the CPU.

Split, multipass and wavefront cut the subpaths at every ray and trace the rays in the layout's
own kernels; the blocks and the random numbers are the uber kernels', so each layout gives the
uber render: the camera subpaths' colours bit for bit, and light tracing's splats (vcm, bdpt,
lt) up to the order of their float atomics (the uber kernel adds a light subpath's splats
one subpath after another, the others one segment of every subpath after another), so the image
within rtol 1e-5 (measured: 3e-7, one or two ulps); bpm, with no splats, bit for bit.
"""
import numpy as np
import pytest

from engine.errors import PhotonbenchError
from engine.layouts import names
from engine.photon import PhotonParams, render_photonmap
from engine.scene import load_scene
from engine.tracer import Tracer
from engine.traversal import STRATEGIES

RES = 16
SCENES = ("cornell-box", "cornell-glass")


@pytest.fixture(scope="module")
def tracers():
    return {name: Tracer(load_scene(name, RES, RES), "local-stack", "cpu") for name in SCENES}


def render(tracer, **kw):
    """(image, stats, (the last pass's camera subpath colours, its splat))."""
    p = dict(photons=2048, passes=2, spp=2, seed=7, max_depth=8)
    p.update(kw)
    params = PhotonParams.from_params(p)
    img, st = render_photonmap(tracer, params, progress=False)
    [r] = [r for r in tracer.__dict__["_photon_runners"].values() if r.params is params]
    return img, st, (r.colors.numpy().copy(), r.splat.numpy().copy()), r


@pytest.mark.parametrize("scene", SCENES)
@pytest.mark.parametrize("estimator", ["vcm", "bdpt", "bpm", "lt"])
def test_every_layout_renders_the_uber_image(scene, estimator, tracers):
    tr = tracers[scene]
    layouts = [lay for lay in tr.strategy.layouts if lay != "uber"]
    assert set(layouts) == {"split", "multipass", "wavefront"}
    ref, ref_st, (ref_colors, ref_splat), _ = render(tr, estimator=estimator, layout="uber")
    assert ref.mean() > 0
    for lay in layouts:
        img, st, (colors, splat), _ = render(tr, estimator=estimator, layout=lay)
        print(f"{scene} {estimator} {lay}: max rel. difference "
              f"{np.max(np.abs(img - ref) / np.maximum(ref, 1e-30)):.2e}")
        for key in ("rays", "photons_stored", "light_paths", "camera_paths"):
            assert st[key] == ref_st[key], (lay, key)
        assert np.array_equal(colors, ref_colors), lay
        if estimator == "bpm":  # no light tracing: no splats
            assert not splat.any() and np.array_equal(img, ref), lay
        else:  # the splats' float atomics in another order
            assert splat.any()
            np.testing.assert_allclose(splat, ref_splat, rtol=1e-5, atol=0)
            np.testing.assert_allclose(img, ref, rtol=1e-5, atol=0)


@pytest.mark.parametrize("estimator, budget", [("lt", 16384), ("bdpt", 450000)])
def test_chunks_render_the_same_image(estimator, budget, tracers):
    """A memory budget that cuts the pass's subpaths into chunks (lt: 11 light and 8 camera
    chunks; bdpt, whose light vertices take more than its chunks would: 2 camera chunks): the
    unchunked image (the same subpaths, the splats in another order)."""
    tr = tracers["cornell-box"]
    whole, _, (colors, splat), _ = render(tr, estimator=estimator, photons=1024, passes=1, spp=4, layout="wavefront")
    cut, _, (cut_colors, cut_splat), r = render(tr, estimator=estimator, photons=1024, passes=1, spp=4,
                                                 layout="wavefront", memory_budget=budget)
    assert r.wave.chunk["camera"] < r.n_camera
    if estimator == "lt":
        assert r.wave.chunk["light"] < 1024
    assert np.array_equal(cut_colors, colors)
    np.testing.assert_allclose(cut_splat, splat, rtol=1e-5, atol=0)
    np.testing.assert_allclose(cut, whole, rtol=1e-5, atol=0)


def test_a_layout_the_strategy_does_not_run_in_is_refused():
    algo, lay = next((a, lay) for a in sorted(STRATEGIES) for lay in names() if lay not in STRATEGIES[a].layouts)
    tr = Tracer(load_scene("cornell-box", 8, 8), algo, "cpu")
    with pytest.raises(PhotonbenchError) as e:
        render(tr, estimator="vcm", photons=1024, spp=1, layout=lay)
    msg = str(e.value)
    assert f"strategy {algo} does not run in the {lay} layout" in msg and "\n" not in msg
