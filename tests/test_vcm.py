"""The bidirectional estimators (engine/photon/vcm: vcm, bdpt, bpm, lt) on the CPU.

Against the committed Mitsuba references (reference/<scene>/path_d8_64x64_spp16384_s0, box-
downsampled to 32x32 as tests/test_estimators.py does, which also checks every estimator's mean
and relMSE at one pass): the unbiased ones (bdpt, lt) converge as 1 / N in relMSE over passes,
the consistent ones (vcm, bpm: the merging radius shrinks with alpha) reach the reference's
mean within 1% at 64 passes, and light tracing misses exactly the paths it cannot sample (those
seen through glass). The MIS weights are checked against the heuristics written out in
tests/test_vcm_mis.py; here their sum to one shows as every estimator's mean agreeing, and the
balance and power heuristics' agreeing.
"""
import math

import numpy as np
import pytest

from engine.errors import PhotonbenchError
from engine.photon import PhotonParams, render_photonmap
from engine.scene import load_scene
from engine.tracer import Tracer
from harness.report.metrics import mean_ratio, relmse
from reference.store import load_reference

RES = 32
DEPTH = 8


def down(img):
    h, w, _ = img.shape
    return img.reshape(h // 2, 2, w // 2, 2, 3).mean((1, 3))


@pytest.fixture(scope="module")
def refs():
    out = {}
    for name in ("cornell-box", "cornell-box-point", "cornell-glass"):
        img, var, _ = load_reference(name, width=2 * RES, height=2 * RES, spp=16384, max_depth=DEPTH)
        out[name] = (down(img), down(var) / 4)
    return out


@pytest.fixture(scope="module")
def tracers():
    return {name: Tracer(load_scene(name, RES, RES), "local-stack", "cpu")
            for name in ("cornell-box", "cornell-box-point", "cornell-glass")}


def render(tracer, **kw):
    kw.setdefault("max_depth", DEPTH)
    return render_photonmap(tracer, PhotonParams.from_params(kw), progress=False)


def ref_noise(ref, var) -> float:
    """The reference's own expected relMSE (its variance over r^2 + 0.01): what a perfect render
    still measures against it."""
    return float(np.mean(var / (ref.astype(np.float64) ** 2 + 0.01)))


@pytest.mark.parametrize("estimator", ["bdpt", "lt"])
def test_unbiased_error_falls_as_one_over_n(estimator, tracers, refs):
    """relMSE (less the reference's own noise) over 1, 4 and 16 passes: slope -1 +- 0.15 in log-log,
    as an unbiased estimator's variance, with independent light subpaths; measured -1.07 (bdpt)
    and -1.02 (lt). (Coherent groups, the default, correlate a pass's subpaths and spread the
    groups over the passes by a low-discrepancy sequence: -1.19 for bdpt.)"""
    ref, var = refs["cornell-box"]
    n_ref = ref_noise(ref, var)
    passes = (1, 4, 16)
    errs = []
    for k in passes:
        img, _ = render(tracers["cornell-box"], estimator=estimator, photons=4096 * k, passes=k, spp=2, seed=3,
                        photon_groups="independent")
        errs.append(relmse(img, ref) - n_ref)
    slope = np.polyfit(np.log(passes), np.log(errs), 1)[0]
    print(f"{estimator}: relMSE {errs} slope {slope:.3f}")
    assert all(e > 0 for e in errs)
    assert abs(slope + 1) < 0.15


@pytest.mark.parametrize("estimator, per_pass", [("vcm", 2048), ("bpm", 16384)])
def test_merging_is_consistent(estimator, per_pass, tracers, refs):
    """64 passes from a large first radius (0.06, ~1/30 of the box), shrinking with alpha 2/3: the
    merging bias vanishes, the mean within 1% of the reference on the point-lit box (where one
    pass at that radius is ~1.5% off)."""
    ref, _ = refs["cornell-box-point"]
    img, st = render(tracers["cornell-box-point"], estimator=estimator, photons=per_pass * 64, passes=64, spp=1,
                     radius=0.06, seed=5)
    mr = mean_ratio(img, ref)
    print(f"{estimator}: mean ratio {mr:.4f} at 64 passes, last radius {st['radius'][-1]:.4f}")
    # Knaus & Zwicker's r_k^2 = r_0^2 prod (i + alpha) / (i + 1): ~ k^(alpha - 1)
    assert st["radius"][-1] == pytest.approx(0.06 * math.sqrt(math.prod((i + 2 / 3) / (i + 1) for i in range(1, 64))))
    assert abs(mr - 1) < 0.01


def test_light_tracing_misses_only_paths_seen_through_glass(tracers):
    """lt against bdpt on cornell-glass: the same image where the camera sees a non-Dirac surface
    (pixels away from the glass ball), darker where it sees the ball (it cannot connect to the
    camera through glass)."""
    tr = tracers["cornell-glass"]
    lt, _ = render(tr, estimator="lt", photons=262144, spp=16, seed=1)
    bd, _ = render(tr, estimator="bdpt", photons=65536, spp=16, seed=1)
    prim = tr.trace_primary()["prim"]
    glass = np.zeros(prim.shape, bool)
    hit = prim >= 0
    kinds = tr.scene.materials.kind[tr.scene.tri_material[prim[hit]]]
    glass[hit] = kinds == 2  # DIELECTRIC
    near = glass.copy()  # and their neighbours (the pixel-centre ray misses the ball's edge)
    for dy in (-1, 0, 1):
        for dx in (-1, 0, 1):
            near |= np.roll(np.roll(glass, dy, 0), dx, 1)
    assert glass.sum() > 20
    away = ~near
    r_away = lt[away].mean() / bd[away].mean()
    r_ball = lt[glass].mean() / bd[glass].mean()
    print(f"lt / bdpt: {r_away:.4f} away from the ball, {r_ball:.4f} on it")
    assert abs(r_away - 1) < 0.015
    assert r_ball < 0.5


def test_power_and_balance_heuristics_agree(tracers, refs):
    """Different weights, the same expectation (each set sums to one for every path)."""
    tr = tracers["cornell-glass"]
    ref, _ = refs["cornell-glass"]
    a, _ = render(tr, estimator="vcm", photons=65536, spp=16, radius=0.02, seed=2,
                  estimator_params={"heuristic": "power"})
    b, _ = render(tr, estimator="vcm", photons=65536, spp=16, radius=0.02, seed=2,
                  estimator_params={"heuristic": "balance"})
    print(f"power {mean_ratio(a, ref):.4f}, balance {mean_ratio(b, ref):.4f}")
    assert abs(mean_ratio(a, ref) - 1) < 0.02 and abs(mean_ratio(b, ref) - 1) < 0.02
    assert abs(a.mean() / b.mean() - 1) < 0.01


def test_passes_round_robin_over_devices_give_the_same_image(tracers):
    """Two runners (the --device all path, here both on the CPU) sum the passes in pass order:
    the one-runner image."""
    scene = tracers["cornell-box"].scene
    one, _ = render(Tracer(scene, "local-stack", "cpu"), estimator="vcm", photons=4096 * 4, passes=4, spp=1,
                    seed=4)
    two, st = render([Tracer(scene, "local-stack", "cpu"), Tracer(scene, "local-stack", "cpu")], estimator="vcm",
                     photons=4096 * 4, passes=4, spp=1, seed=4)
    assert st["estimator"] == "vcm" and st["light_paths"] == 4096 * 4
    np.testing.assert_allclose(two, one, rtol=1e-6, atol=1e-7)


def test_stats_and_radius(tracers):
    img, st = render(tracers["cornell-box"], estimator="bpm", photons=8192, passes=2, spp=1, radius=0.05)
    assert np.isfinite(img).all() and img.mean() > 0
    assert st["light_paths"] == 8192 and st["camera_paths"] > 0 and st["photons_stored"] > 0
    assert st["radius"][0] == 0.05 and st["radius"][1] == pytest.approx(0.05 * math.sqrt((1 + 2 / 3) / 2))
    assert st["index"]["merge_index"] == "kd-cells" and st["index"]["merge_cells"] > 0


def test_kd_cells_and_hash_grid_merge_the_same_vertices(tracers):
    """The paper's kd-cells index and Warp's hash grid find the same light vertices for every
    merge: the same image up to the order of the sums."""
    tr = tracers["cornell-glass"]
    imgs = []
    for index in ("kd-cells", "hashgrid"):
        img, st = render(tr, estimator="bpm", photons=8192 * 2, passes=2, spp=2, radius=0.05, seed=6,
                         photon_index=index)
        assert st["index"]["merge_index"] == index
        imgs.append(img)
    assert imgs[0].mean() > 0
    np.testing.assert_allclose(imgs[0], imgs[1], rtol=2e-4, atol=1e-6)


@pytest.mark.parametrize("kw, msg", [
    (dict(progressive=True), "shrinks its merging radius itself"),
    (dict(estimator_params={"heuristic": "max"}), "heuristic must be one of"),
    (dict(memory_budget="1M", photons=65536), "over memory_budget"),
])
def test_refusals_are_one_line(kw, msg, tracers):
    with pytest.raises(PhotonbenchError) as e:
        render(tracers["cornell-box"], estimator="vcm", spp=1, **{"photons": 1024, **kw})
    assert msg in str(e.value) and "\n" not in str(e.value)


def test_light_tracing_refuses_an_orthographic_camera():
    from engine.photon.vcm.runner import check_camera
    scene = load_scene("cornell-box", 8, 8)
    scene.camera.kind = "orthographic"
    with pytest.raises(PhotonbenchError, match="cannot reach an orthographic camera"):
        check_camera(scene, "lt")
    check_camera(scene, "bdpt")  # (without light tracing)
