"""The radiance estimators (engine/photon/estimators) on the CPU, against the committed references.

References: reference/<scene>/path_d8_64x64_spp16384_s0 (Mitsuba 3 `path`, max_depth 8, 64x64,
16,384 spp, box pixel filter; with the per-pixel variance of that mean). We render at 32x32 and
box-downsample the reference 2x2: a box-filtered 32x32 pixel is exactly the mean of its four
64x64 pixels, so both estimate the same image; the downsampled variance is the mean of the four
variances / 4. Same max_depth (8) as the references.

Thresholds:
- mean radiance within 2% of the reference's, every pixel included; 64 eye samples per pixel (an
  8x8 jittered grid) because the area light is a few pixels of the image and its edge would
  otherwise move the mean by 1-3% (measured at 16 spp).
- relMSE (harness.report.metrics.relmse: mean (t - r)^2 / (r^2 + 0.01)) below the error that Mitsuba's
  own path tracer would reach at K = 32 spp. Derivation from the reference's noise: the
  reference r is the mean of S = 16,384 independent samples per pixel and v (its variance map)
  the variance of that mean, so one path-tracer sample has variance S v, and a K-spp render,
  independent of the reference, has E[relMSE against r] = mean((S v / K + v) / (r^2 + 0.01))
  = n_ref (S / K + 1), where n_ref = mean(v / (r^2 + 0.01)) is the reference's own noise in
  relMSE (1e-5 to 5e-5 here, after the downsampling). The photon mapper at these settings must
  be worth at least 32 spp of path tracing. Measured (seed 1) in the test's output.
"""
import copy

import numpy as np
import pytest

from engine.errors import PhotonbenchError, UnknownNameError
from engine.photon import PhotonParams, render_photonmap
from engine.photon.estimators import ESTIMATORS, estimator_params, get_estimator
from engine.scene import load_scene
from engine.tracer import Tracer
from harness.report.metrics import mean_ratio, relmse
from reference.store import load_reference

RES = 32
DEPTH = 8
SCENES = ("cornell-box", "cornell-box-point", "cornell-glass")
PATH_SPP_EQUIVALENT = 32  # K above
# Per estimator: photons, radius (first radius for sppm) and parameters (~2-5 s each on 2 cores).
SETTINGS = {
    "direct-vis": dict(photons=1_000_000, radius=0.02),
    "nee": dict(photons=1_000_000, radius=0.02),
    "final-gather": dict(photons=400_000, radius=0.04, estimator_params={"gather_rays": 16}),
    "sppm": dict(photons=1_000_000, passes=16, radius=0.04),
    # the bidirectional estimators (engine/photon/vcm): light subpaths, the merging radius
    "vcm": dict(photons=262144, radius=0.02),
    "bdpt": dict(photons=65536),
    "bpm": dict(photons=262144, radius=0.02),
    "lt": dict(photons=262144),
}
# Light tracing cannot sample a path whose first camera vertex is a Dirac surface (the glass
# ball seen directly): tests/test_vcm.py checks it against bdpt everywhere else.
UNSAMPLED = {("cornell-glass", "lt")}
DEFAULT_SETTINGS = dict(photons=1_000_000, radius=0.02)  # an estimator registered later


def down(img):
    h, w, _ = img.shape
    return img.reshape(h // 2, 2, w // 2, 2, 3).mean((1, 3))


@pytest.fixture(scope="module")
def references():
    out = {}
    for name in SCENES:
        img, var, meta = load_reference(name, width=2 * RES, height=2 * RES, spp=16384, max_depth=DEPTH)
        assert meta["max_depth"] == DEPTH and meta["integrator"] == "path"
        out[name] = (down(img), down(var) / 4, meta["spp"])
    return out


@pytest.fixture(scope="module")
def tracers():
    return {name: Tracer(load_scene(name, RES, RES), "local-stack", "cpu") for name in SCENES}


def pm(tracer, **kw):
    kw.setdefault("max_depth", DEPTH)
    return render_photonmap(tracer, PhotonParams.from_params(kw), progress=False)


def relmse_threshold(ref, var, spp_ref, k=PATH_SPP_EQUIVALENT) -> float:
    n_ref = float(np.mean(var / (ref.astype(np.float64) ** 2 + 0.01)))
    return n_ref * (spp_ref / k + 1)


# -- against Mitsuba -------------------------------------------------------------------------
@pytest.mark.parametrize("estimator", sorted(ESTIMATORS))
@pytest.mark.parametrize("scene", SCENES)
def test_estimator_matches_mitsuba(scene, estimator, tracers, references):
    if (scene, estimator) in UNSAMPLED:
        pytest.skip(f"{estimator} cannot sample {scene}'s paths seen through glass (tests/test_vcm.py)")
    ref, var, spp_ref = references[scene]
    img, st = pm(tracers[scene], spp=64, seed=1, estimator=estimator, **SETTINGS.get(estimator, DEFAULT_SETTINGS))
    assert img.shape == ref.shape and img.dtype == np.float32 and np.isfinite(img).all()
    mr, e, limit = mean_ratio(img, ref), relmse(img, ref), relmse_threshold(ref, var, spp_ref)
    print(f"{scene} {estimator}: mean ratio {mr:.4f}, relMSE {e:.5f} (limit {limit:.5f}, a {PATH_SPP_EQUIVALENT}-spp "
          f"path tracer; worth ~{spp_ref * (limit / (spp_ref / PATH_SPP_EQUIVALENT + 1)) / e:.0f} spp)")
    assert st["estimator"] == estimator
    assert abs(mr - 1) < 0.02
    assert e < limit


# -- progressive estimators ---------------------------------------------------------------------
@pytest.mark.parametrize("scene", ["cornell-box-point", "cornell-glass"])
@pytest.mark.parametrize("mode", ["progressive", "sppm"])
def test_progressive_error_falls(mode, scene, tracers, references):
    """Same photons per pass, 1 / 4 / 16 passes: the global radius (progressive, Knaus & Zwicker)
    or the per-pixel radii (sppm, Hachisuka & Jensen) shrink, and the error falls each time
    (measured ~3x per step, from a deliberately large first radius)."""
    ref = references[scene][0]
    kw = dict(progressive=True) if mode == "progressive" else dict(estimator="sppm")
    errs, radii = [], []
    for passes in (1, 4, 16):
        img, st = pm(tracers[scene], photons=20_000 * passes, passes=passes, radius=0.1, spp=4, seed=1, **kw)
        errs.append(relmse(img, ref))
        radii.append(st.get("sppm_radius_mean", st["radius"][-1]))
    print(f"{scene} {mode}: relMSE over 1, 4, 16 passes {errs}, radius {radii}")
    assert errs[0] > errs[1] > errs[2]
    assert errs[0] > 3 * errs[2]
    # progressive: the last pass's radius; sppm: the mean per-slot radius after the last update
    assert radii[0] == pytest.approx(0.1 if mode == "progressive" else 0.1 * (2 / 3) ** 0.5, rel=0.05)
    assert radii[0] > radii[1] > radii[2]


def test_sppm_statistics_are_per_pixel(tracers):
    """The per-slot radii shrink where photons arrive: bright, well-lit slots more than dark ones."""
    t = tracers["cornell-box-point"]
    _, st = pm(t, photons=80_000, passes=8, radius=0.1, spp=1, seed=3, estimator="sppm")
    runner = next(r for r in t.__dict__["_photon_runners"].values()
                  if r.estimator.name == "sppm" and r.params.spp == 1 and r.params.photons == 80_000)
    r = runner.estimator.radius.numpy()
    n = runner.estimator.count.numpy()
    seen = n > 0
    assert seen.mean() > 0.8 and r[seen].max() < 0.1 and np.ptp(r[seen]) > 0.005
    np.testing.assert_allclose(st["sppm_radius_min"], r[seen].min(), rtol=1e-6)
    assert (r[~seen] == pytest.approx(0.1))  # no photon yet: R_0


# -- caustic and global maps ---------------------------------------------------------------------
def test_caustic_and_global_maps_equal_the_single_map(tracers):
    """nee with a caustic map (light -> specular -> diffuse) and a global map (the rest) against
    nee with one map of every bounced photon: the same photons (same seed), the same image up
    to float order at the same radius, and the same mean at half the radius for the caustics."""
    t = tracers["cornell-glass"]
    p = dict(photons=200_000, radius=0.03, spp=16, seed=2, estimator="nee")
    one, s1 = pm(t, **p, estimator_params={"caustic_map": False})
    two, s2 = pm(t, **p, estimator_params={"caustic_map": True, "caustic_radius": 1.0})
    half, s3 = pm(t, **p)  # the default: caustic_radius 0.5
    m1, m2 = s1["maps"], s2["maps"]
    assert set(m1) == {"global"} and set(m2) == {"global", "caustic"}
    assert m1["global"]["classes"] == ["caustic", "indirect"]
    assert m2["caustic"]["classes"] == ["caustic"] and m2["global"]["classes"] == ["indirect"]
    assert m2["caustic"]["photons_stored"] > 1000  # the glass sphere focuses light on the floor
    assert m2["caustic"]["photons_stored"] + m2["global"]["photons_stored"] == m1["global"]["photons_stored"]
    assert s3["maps"] == m2
    np.testing.assert_allclose(two, one, rtol=1e-4, atol=1e-6)
    mr = mean_ratio(half, one)
    print(f"caustic map at half the radius over one map: mean ratio {mr:.5f}")
    assert abs(mr - 1) < 0.005
    assert not np.array_equal(half, one)  # the caustics are gathered at their own radius
    _, sb = pm(tracers["cornell-box"], photons=50_000, radius=0.03, spp=1, estimator="nee")
    assert set(sb["maps"]) == {"global"}  # no specular surface, no caustic photon: no caustic map


@pytest.mark.parametrize("estimator", ["nee", "final-gather"])
def test_no_caustic_map_without_a_specular_surface(monkeypatch, estimator):
    """A scene without mirrors or glass (cornell-box) has no caustic photon, so nee and
    final-gather leave the caustic map and its gathers out: the same image as with the (empty)
    map kept, and as many photons stored."""
    from engine.photon import record
    from engine.photon.estimators import final_gather, nee
    scene = load_scene("cornell-box", 12, 12)
    assert not record.caustics_possible(scene) and record.caustics_possible(load_scene("cornell-glass", 4, 4))
    p = dict(photons=20_000, passes=2, progressive=True, radius=0.05, spp=2, seed=3, estimator=estimator,
             estimator_params={"gather_rays": 2} if estimator == "final-gather" else None)
    without, s0 = pm(Tracer(scene, "local-stack", "cpu"), **p)
    for module in (nee, final_gather):
        monkeypatch.setattr(module, "caustics_possible", lambda scene: True)
    kept, s1 = pm(Tracer(scene, "local-stack", "cpu"), **p)
    assert set(s0["maps"]) == {"global"} and set(s1["maps"]) == {"global", "caustic"}
    assert s1["maps"]["caustic"]["photons_stored"] == 0
    assert s0["maps"]["global"]["photons_stored"] == s1["maps"]["global"]["photons_stored"] > 0
    assert without.max() > 0
    np.testing.assert_array_equal(without, kept)


def test_maps_hold_the_same_photons_for_every_estimator(tracers):
    """Photon tracing does not depend on the estimator: with one seed, direct-vis's one map and
    final-gather's global + caustic maps hold the same stored photons, and nee's leave out
    exactly the direct ones (stored at their first hit: at least one per emitted photon that
    reached a diffuse surface)."""
    t = tracers["cornell-glass"]
    p = dict(photons=50_000, radius=0.05, spp=1, seed=4)
    _, dv = pm(t, **p)
    _, fg = pm(t, **p, estimator="final-gather", estimator_params={"gather_rays": 1})
    _, ne = pm(t, **p, estimator="nee")
    assert dv["photons_emitted"] == fg["photons_emitted"] == ne["photons_emitted"] == 50_000
    assert fg["photons_stored"] == dv["photons_stored"] == dv["maps"]["global"]["photons_stored"]
    assert sum(m["photons_stored"] for m in fg["maps"].values()) == dv["photons_stored"]
    direct = dv["photons_stored"] - ne["photons_stored"]
    assert 0.5 * 50_000 < direct <= 50_000


@pytest.mark.parametrize("estimator", ["nee", "final-gather", "sppm"])
def test_estimators_in_every_index_and_layout(estimator):
    """Two photon maps in one sort: kd-cells and hashgrid gather the same photons; shadow and
    gather rays through the split and multipass layouts: the uber image, bit for bit."""
    scene = load_scene("cornell-glass", 16, 16)
    p = dict(photons=20_000, passes=2, seed=6, spp=4, radius=0.08, max_depth=6, estimator=estimator)
    ref, sr = pm(Tracer(scene, "local-stack", "cpu"), **p)
    assert ref.max() > 0
    hg, sh = pm(Tracer(scene, "local-stack", "cpu"), **p, photon_index="hashgrid")
    assert sh["maps"] == sr["maps"]
    np.testing.assert_allclose(hg, ref, rtol=1e-4, atol=1e-6)
    for layout in ("split", "multipass"):
        img, st = pm(Tracer(scene, "local-stack", "cpu"), **p, layout=layout)
        np.testing.assert_array_equal(img, ref)
        assert st["rays"] == sr["rays"]


# -- determinism --------------------------------------------------------------------------------
@pytest.mark.parametrize("estimator", sorted(ESTIMATORS))
def test_same_seed_same_image_bit_for_bit(estimator, tracers):
    t = tracers["cornell-glass"]
    p = dict(photons=30_000, passes=2, spp=4, radius=0.05, estimator=estimator)
    a, _ = pm(t, seed=5, **p)
    b, _ = pm(t, seed=5, **p)
    c, _ = pm(t, seed=6, **p)
    assert np.array_equal(a, b)
    assert not np.array_equal(a, c)


def test_passes_on_several_devices_equal_one(tracers):
    """Estimators without per-pixel state run their passes on several tracers (summed in pass
    order): the one-device image; sppm keeps per-pixel statistics on one device and refuses."""
    t = tracers["cornell-glass"]
    p = dict(photons=15_000, passes=3, spp=1, radius=0.05, seed=8, estimator="final-gather",
             estimator_params={"gather_rays": 4})
    single, _ = pm(t, **p)
    pair, st = pm([t, Tracer(t.scene, "local-stack", "cpu")], **p)
    assert st["devices"] == ["cpu", "cpu"] and np.array_equal(single, pair)
    with pytest.raises(PhotonbenchError, match="one device"):
        pm([t, t], **dict(p, estimator="sppm", estimator_params=None))


# -- parameters ---------------------------------------------------------------------------------
def test_estimator_parameters_have_one_home():
    """Each estimator's Params owns its defaults, converts CLI strings and rejects unknown keys."""
    assert set(ESTIMATORS) == {"direct-vis", "nee", "final-gather", "sppm", "vcm", "bdpt", "bpm", "lt"}
    assert PhotonParams().estimator == "direct-vis"
    fg = estimator_params("final-gather", {"gather_rays": "25", "caustic_radius": "0.25"})
    assert (fg.gather_rays, fg.caustic_radius, fg.light_samples) == (25, 0.25, 1)
    assert estimator_params("nee", {"caustic_map": "false"}).caustic_map is False
    assert estimator_params("sppm", {}).nee is True
    assert get_estimator("nee").params == estimator_params("nee", None)
    assert PhotonParams(estimator="final-gather").estimator_config().as_dict() == dict(
        gather_rays=16, caustic_radius=0.5, light_samples=1, mis=True)
    bad = [("final-gather", {"gather_rays": 0}), ("final-gather", {"gather_rays": 1.5}), ("nee", {"light_samples": 0}),
           ("nee", {"caustic_map": "maybe"}), ("nee", {"caustic_radius": 0.0}), ("direct-vis", {"gather_rays": 4}),
           ("sppm", {"radius": 1})]
    for name, d in bad:
        with pytest.raises(PhotonbenchError) as e:
            PhotonParams.from_params(dict(estimator=name, estimator_params=d))
        assert str(e.value).startswith(f"estimator {name}: ") and "\n" not in str(e.value)
    with pytest.raises(UnknownNameError, match="final-gather, lt, nee, sppm, vcm"):
        PhotonParams.from_params(dict(estimator="photon-beams"))
    with pytest.raises(PhotonbenchError, match="sppm shrinks its own"):
        PhotonParams.from_params(dict(estimator="sppm", progressive=True))


def test_cli_estimator_flags(tmp_path, capsys):
    from harness.cli import main
    out = tmp_path / "fg.exr"
    assert main(["render", "cornell-glass", "--device", "cpu", "--width", "16", "--height", "16", "--photons", "20K",
                 "--spp", "1", "--estimator", "final-gather", "--estimator-param", "gather_rays=4",
                 "--estimator-param", "caustic_radius=0.25", "--quiet", "--out", str(out)]) == 0
    assert out.exists()
    assert "photon map (final-gather: gather_rays=4, caustic_radius=0.25, light_samples=1, mis=True)" in capsys.readouterr().out
    assert main(["render", "cornell-glass", "--device", "cpu", "--estimator", "nee", "--estimator-param", "bogus=1",
                 "--out", str(tmp_path / "x.exr")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "bogus" in err and "caustic_map" in err
    assert not (tmp_path / "x.exr").exists()


@pytest.mark.parametrize("estimator", ["vcm", "bdpt", "bpm", "lt"])
def test_cli_renders_the_bidirectional_estimators(estimator, tmp_path, capsys):
    """`render --estimator vcm` (and the others) writes the image and a summary of its subpaths."""
    from harness.cli import main
    out = tmp_path / "b.exr"
    assert main(["render", "cornell-box", "--device", "cpu", "--width", "16", "--height", "16", "--photons", "8K",
                 "--spp", "1", "--estimator", estimator, "--quiet", "--out", str(out)]) == 0
    assert out.exists() and out.with_suffix(".png").exists()
    assert "8,000 light and 256 camera subpaths in 1 pass(es)" in capsys.readouterr().out  # (8K: 8,000)


def test_measure_photons_runs_every_estimator():
    """The bench's photons measure takes the estimator (and its parameters) and validates the
    frame against Mitsuba by its mean radiance, as for direct-vis."""
    from engine.mitsuba_util import best_variant
    from harness.bench.photons import measure_photons
    if best_variant(prefer_cuda=False).startswith("scalar"):
        pytest.skip("needs a vectorised Mitsuba variant for the validation render")
    for est, ep in (("nee", None), ("final-gather", {"gather_rays": 4}), ("sppm", None)):
        row = measure_photons("cornell-box", 16, 16, photons=20_000, passes=2, device="cpu", repeats=1, warmup=0,
                              estimator=est, estimator_params=ep, spp=4)
        assert row["validated"], (est, row["validation_mean_ratio"])
        assert row["map_global_photons"] > 0 and row["total_ms"] > 0


def test_no_light_still_refused(tracers):
    t = copy.copy(tracers["cornell-box"])
    dark = copy.copy(t.scene)
    dark.tri_emission = np.zeros_like(dark.tri_emission)
    dark.point_pos = np.zeros((0, 3), np.float32)
    dark.point_intensity = np.zeros((0, 3), np.float32)
    t.scene = dark
    for est in ESTIMATORS:
        with pytest.raises(PhotonbenchError, match="no lights"):
            render_photonmap(t, PhotonParams(photons=1000, estimator=est), progress=False)
