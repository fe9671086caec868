"""Mitsuba's `blendbsdf` and `principled` in engine/materials against Mitsuba 3 itself
(scalar_rgb): eval / pdf / sample in the local frame for the same inputs (tolerances and the
float32-conditioning escape of tests/test_materials.py, whose helpers are used), the direct-light
renderer against Mitsuba's `direct` integrator on tests/test_direct_bsdfs.py's scene, the
converted scene written back for Mitsuba, and the errors for what cannot be represented.
"""
from __future__ import annotations

import numpy as np
import pytest
import warp as wp
from test_direct_bsdfs import mitsuba_image, scene_dict
from test_materials import ATOL, RTOL, WO_ATOL, _check, _mi_eval, _mi_sample, _run_eval, _run_sample, _si, _sphere

from engine import materials as M
from engine.errors import SceneError
from engine.mitsuba_util import set_variant

wp.set_module_options({"enable_backward": False})

N_PAIRS = 256
N_SAMPLES = 256


def rgb(*v):
    return {"type": "rgb", "value": list(v)}


CONFIGS = {
    "blend_diffuse_roughconductor": {
        "type": "blendbsdf", "weight": 0.3, "bsdf_0": {"type": "diffuse", "reflectance": rgb(0.2, 0.5, 0.8)},
        "bsdf_1": {"type": "roughconductor", "material": "Cu", "distribution": "ggx", "alpha": 0.3}},
    "blend_roughplastic_roughdielectric": {
        "type": "blendbsdf", "weight": 0.6,
        "bsdf_0": {"type": "roughplastic", "distribution": "beckmann", "alpha": 0.2,
                   "diffuse_reflectance": rgb(0.3, 0.5, 0.7)},
        "bsdf_1": {"type": "roughdielectric", "distribution": "ggx", "alpha": 0.25, "int_ior": 1.5}},
    "blend_diffuse_conductor": {   # a Dirac lobe in the mix (Mitsuba mixes its probability with a density)
        "type": "blendbsdf", "weight": 0.5, "bsdf_0": {"type": "diffuse"}, "bsdf_1": {"type": "conductor",
                                                                                      "material": "Au"}},
    "blend_plastic_roughconductor_aniso": {
        "type": "blendbsdf", "weight": 0.8, "bsdf_0": {"type": "plastic", "diffuse_reflectance": rgb(0.7, 0.3, 0.1)},
        "bsdf_1": {"type": "roughconductor", "distribution": "beckmann", "alpha_u": 0.08, "alpha_v": 0.4,
                   "sample_visible": False}},
    "blend_principled_roughconductor": {
        "type": "blendbsdf", "weight": 0.45,
        "bsdf_0": {"type": "principled", "base_color": rgb(0.8, 0.4, 0.2), "spec_trans": 0.5, "roughness": 0.3},
        "bsdf_1": {"type": "roughconductor", "material": "Al", "alpha": 0.15}},
    "principled_default": {"type": "principled"},
    "principled_metallic1": {"type": "principled", "metallic": 1.0, "base_color": rgb(0.9, 0.6, 0.3),
                             "roughness": 0.3},
    "principled_metallic_half": {"type": "principled", "metallic": 0.5, "spec_tint": 0.4, "specular": 0.6,
                                 "roughness": 0.2, "base_color": rgb(0.2, 0.6, 0.4)},
    "principled_spec_trans": {"type": "principled", "spec_trans": 0.7, "eta": 1.45, "roughness": 0.25,
                              "base_color": rgb(0.9, 0.8, 0.6)},
    "principled_clearcoat": {"type": "principled", "clearcoat": 0.8, "clearcoat_gloss": 0.6, "roughness": 0.4,
                             "base_color": rgb(0.1, 0.3, 0.7)},
    "principled_sheen": {"type": "principled", "sheen": 0.7, "sheen_tint": 0.5, "flatness": 0.4, "roughness": 0.6,
                         "base_color": rgb(0.6, 0.2, 0.3)},
    "principled_aniso": {"type": "principled", "anisotropic": 0.6, "roughness": 0.4, "metallic": 0.3,
                         "base_color": rgb(0.7, 0.7, 0.5)},
    "principled_everything": {   # Mitsuba's documentation example, plus flatness and sampling rates
        "type": "principled", "base_color": rgb(1.0, 0.8, 0.6), "metallic": 0.7, "specular": 0.6, "roughness": 0.2,
        "spec_tint": 0.4, "anisotropic": 0.5, "sheen": 0.3, "sheen_tint": 0.2, "clearcoat": 0.6,
        "clearcoat_gloss": 0.3, "spec_trans": 0.4, "flatness": 0.3, "main_specular_sampling_rate": 0.7,
        "clearcoat_sampling_rate": 2.0, "diffuse_reflectance_sampling_rate": 1.5},
}
NAMES = list(CONFIGS)
# transmitting configurations: both transport modes
NON_SYMMETRIC = {"blend_roughplastic_roughdielectric", "blend_principled_roughconductor", "principled_spec_trans",
                 "principled_everything"}


def _modes(name):
    return (0, 1) if name in NON_SYMMETRIC else (0,)


@pytest.fixture(scope="module")
def mi():
    return set_variant("scalar_rgb")


@pytest.fixture(scope="module")
def setup(mi):
    bsdfs = {n: mi.load_dict(d) for n, d in CONFIGS.items()}
    tab = M.upload_bsdf_table([M.params_from_mitsuba(mi, bsdfs[n]) for n in NAMES], "cpu")
    return mi, bsdfs, tab


def _flags(mi, b):
    fl = b.flags()
    return ((not mi.has_flag(fl, mi.BSDFFlags.Smooth)) * 1 + mi.has_flag(fl, mi.BSDFFlags.Diffuse) * 2
            + mi.has_flag(fl, mi.BSDFFlags.Glossy) * 4 + mi.has_flag(fl, mi.BSDFFlags.Delta) * 8)


@pytest.fixture(scope="module")
def eval_data(setup):
    mi, bsdfs, tab = setup
    rng = np.random.default_rng(17)
    rows = {k: [] for k in ("mat", "wi", "wo", "adjoint", "f", "pdf", "flags")}
    for j, name in enumerate(NAMES):
        b = bsdfs[name]
        wi, wo = _sphere(rng, N_PAIRS), _sphere(rng, N_PAIRS)
        for i in range(N_PAIRS // 2):   # half the wo where the lobes are, as Mitsuba samples them
            bs, w = b.sample(mi.BSDFContext(), _si(mi, wi[i]), float(rng.random()), mi.Point2f(*rng.random(2)))
            if np.any(np.asarray(w) > 0) and bs.pdf > 0:
                wo[i] = np.asarray(bs.wo, np.float32)
        for adj in _modes(name):
            for a, c in zip(wi, wo):
                r = _mi_eval(mi, b, adj, a, c)
                rows["f"].append(r[:3])
                rows["pdf"].append(r[3])
            rows["mat"] += [j] * N_PAIRS
            rows["wi"].append(wi)
            rows["wo"].append(wo)
            rows["adjoint"] += [adj] * N_PAIRS
            rows["flags"] += [_flags(mi, b)] * N_PAIRS
    data = {k: np.concatenate(v) if k in ("wi", "wo") else np.array(v) for k, v in rows.items()}
    data["mine"] = _run_eval(tab, data["mat"], data["wi"], data["wo"], data["adjoint"])
    return data


@pytest.fixture(scope="module")
def sample_data(setup):
    mi, bsdfs, tab = setup
    rng = np.random.default_rng(23)
    rows = {k: [] for k in ("mat", "wi", "u1", "u2", "adjoint", "ref")}
    for j, name in enumerate(NAMES):
        for adj in _modes(name):
            wi, u1 = _sphere(rng, N_SAMPLES), rng.random(N_SAMPLES, np.float32)
            u2 = rng.random((N_SAMPLES, 2), np.float32)
            rows["ref"] += [_mi_sample(mi, bsdfs[name], adj, a, s1, s2) for a, s1, s2 in zip(wi, u1, u2)]
            rows["mat"] += [j] * N_SAMPLES
            rows["wi"].append(wi)
            rows["u1"].append(u1)
            rows["u2"].append(u2)
            rows["adjoint"] += [adj] * N_SAMPLES
    data = {k: np.concatenate(v) if k in ("wi", "u1", "u2") else np.array(v) for k, v in rows.items()}
    data["mine"] = _run_sample(tab, data["mat"], data["wi"], data["u1"], data["u2"], data["adjoint"])
    return data


@pytest.mark.parametrize("name", NAMES)
def test_eval_and_pdf_match_mitsuba(setup, eval_data, name):
    mi, bsdfs, _ = setup
    d = eval_data
    sel = d["mat"] == NAMES.index(name)
    f, pdf, flags = (x[sel] for x in d["mine"])
    wi, wo, adj = d["wi"][sel], d["wo"][sel], d["adjoint"][sel]
    ref = np.c_[d["f"][sel], d["pdf"][sel]]
    _check(name, np.c_[f, pdf], ref, RTOL * np.abs(ref) + ATOL, np.c_[wi, wo],
           lambda i, x: _mi_eval(mi, bsdfs[name], adj[i], x[:3], x[3:]),
           lambda i: f"eval/pdf at wi={wi[i]} wo={wo[i]} adjoint={adj[i]}")
    assert np.array_equal(flags, d["flags"][sel]), f"{name}: lobe flags {flags[0]} != Mitsuba's {d['flags'][sel][0]}"
    assert np.count_nonzero(d["f"][sel].max(axis=1) > 1e-3) >= N_PAIRS // 8, "too few inputs in the lobes"
    worst = np.max(np.abs(np.c_[f, pdf] - ref) / (np.abs(ref) + 1e-3))
    print(f"{name}: eval/pdf worst relative difference {worst:.2e}")


@pytest.mark.parametrize("name", NAMES)
def test_sample_matches_mitsuba(setup, sample_data, name):
    """Same (sample1, sample2): same lobe, component and weight; for a valid sample also the
    same wo, pdf and eta (as tests/test_materials.py)."""
    mi, bsdfs, _ = setup
    d = sample_data
    sel = d["mat"] == NAMES.index(name)
    wi, u1, u2, adj = d["wi"][sel], d["u1"][sel], d["u2"][sel], d["adjoint"][sel]
    m = d["mine"]
    mine = np.c_[m["lobe"][sel], m["component"][sel], m["weight"][sel], m["wo"][sel], m["pdf"][sel], m["eta"][sel]]
    ref = d["ref"][sel]
    valid = ref[:, 2:5].max(axis=1) > 0
    assert valid.sum() >= N_SAMPLES // 4, f"{name}: too few valid samples to compare"
    tol = np.c_[np.zeros((len(ref), 2)), RTOL * np.abs(ref[:, 2:5]) + ATOL, np.full((len(ref), 3), WO_ATOL),
                RTOL * np.abs(ref[:, 8:]) + ATOL]
    tol[~valid, 5:] = np.inf
    _check(name, mine, ref, tol, np.c_[wi, u1, u2],
           lambda i, x: _mi_sample(mi, bsdfs[name], adj[i], x[:3], x[3], x[4:]),
           lambda i: f"sample at wi={wi[i]} u1={u1[i]} u2={u2[i]} adjoint={adj[i]} "
                     "(lobe, component, weight, wo, pdf, eta)")
    lobes = set(np.asarray(m["lobe"][sel])[valid])
    print(f"{name}: {valid.sum()} valid samples, lobes {sorted(lobes)}")


@wp.kernel
def _k_transmits(tab: M.BsdfTable, out: wp.array(dtype=wp.int32)):
    i = wp.tid()
    out[i] = wp.where(M.has_transmission(tab, i), 1, 0)


def test_has_transmission_is_mitsubas_transmission_flag(mi):
    configs = dict(CONFIGS, dielectric={"type": "dielectric"}, thindielectric={"type": "thindielectric"},
                   roughdielectric={"type": "roughdielectric"}, roughconductor={"type": "roughconductor"},
                   plastic={"type": "plastic"}, principled_opaque={"type": "principled", "spec_trans": 0.0},
                   blend_opaque={"type": "blendbsdf", "weight": 0.5, "bsdf_0": {"type": "diffuse"},
                                 "bsdf_1": {"type": "roughplastic"}})
    bsdfs = [mi.load_dict(d) for d in configs.values()]
    tab = M.upload_bsdf_table([M.params_from_mitsuba(mi, b) for b in bsdfs], "cpu")
    out = wp.zeros(len(bsdfs), dtype=wp.int32, device="cpu")
    wp.launch(_k_transmits, len(bsdfs), inputs=[tab, out], device="cpu")
    want = [int(mi.has_flag(b.flags(), mi.BSDFFlags.Transmission)) for b in bsdfs]
    assert out.numpy().tolist() == want, dict(zip(configs, zip(out.numpy().tolist(), want)))


def test_every_principled_lobe_is_sampled(sample_data):
    """The configurations above reach each of principled's four components."""
    d = sample_data
    comps = set()
    for name in NAMES:
        if name.startswith("principled"):
            sel = (d["mat"] == NAMES.index(name)) & (d["ref"][:, 2:5].max(axis=1) > 0)
            comps |= set(d["ref"][sel, 1].astype(int))
    assert comps == {0, 1, 2, 3}


# ---------------------------------------------------------------------------------------------
# reading, writing back, refusing

def test_params_from_mitsuba_reads_blend_and_principled(mi):
    p = M.params_from_mitsuba(mi, mi.load_dict(CONFIGS["blend_roughplastic_roughdielectric"]))
    assert p["kind"] == M.BLEND and p["weight"] == pytest.approx(0.6)
    a, b = p["children"]
    assert a["kind"] == M.ROUGHPLASTIC and b["kind"] == M.ROUGHDIELECTRIC and b["distribution"] == M.GGX
    assert a["alpha_u"] == pytest.approx(0.2) and b["eta"] == pytest.approx(1.5 / 1.000277)   # ext_ior: air
    q = M.params_from_mitsuba(mi, mi.load_dict({"type": "principled", "specular": 0.3, "metallic": 0.25}))
    assert q["kind"] == M.PRINCIPLED and q["metallic"] == pytest.approx(0.25) and q["roughness"] == 0.5
    f = np.float32
    assert q["eta"] == float(f(2) / (f(1) - np.sqrt(f(0.08) * f(0.3))) - f(1))
    # with a transmission lobe Mitsuba moves eta = 1 to 1.001 (and specular 0 to 1e-3)
    r = M.params_from_mitsuba(mi, mi.load_dict({"type": "principled", "eta": 1.0, "spec_trans": 0.5}))
    assert r["eta"] == pytest.approx(1.001)
    assert M.make_params(M.PRINCIPLED, eta=1.0, spec_trans=0.5)["eta"] == pytest.approx(1.001)
    assert M.make_params(M.PRINCIPLED, specular=0.0)["eta"] == 1.0


def test_twosided_blend_is_read_through_its_prefix(mi):
    b = mi.load_dict({"type": "twosided", "bsdf": CONFIGS["blend_diffuse_roughconductor"]})
    p = M.params_from_mitsuba(mi, b, "brdf_0.", "BlendBSDF")
    assert p["kind"] == M.BLEND and [c["kind"] for c in p["children"]] == [M.DIFFUSE, M.ROUGHCONDUCTOR]
    assert p["weight"] == pytest.approx(0.3)
    np.testing.assert_allclose(p["children"][0]["diffuse_reflectance"], [0.2, 0.5, 0.8], rtol=1e-6)
    inner = mi.load_dict(CONFIGS["principled_sheen"])
    q = M.params_from_mitsuba(mi, mi.load_dict({"type": "twosided", "bsdf": CONFIGS["principled_sheen"]}),
                              "brdf_0.", "Principled")
    _assert_same_params(M.params_from_mitsuba(mi, inner), q, "twosided principled")


@pytest.mark.parametrize("name", ["blend_roughplastic_roughdielectric", "blend_diffuse_conductor",
                                  "blend_principled_roughconductor", "principled_everything", "principled_default"])
def test_mitsuba_dict_round_trips(mi, name):
    """params -> mitsuba_dict -> Mitsuba -> params gives the same parameters, and the plugin
    Mitsuba builds from it evaluates as the original."""
    orig = mi.load_dict(CONFIGS[name])
    p = M.params_from_mitsuba(mi, orig)
    back = mi.load_dict(M.mitsuba_dict(p))
    assert back.class_name() == orig.class_name()
    q = M.params_from_mitsuba(mi, back)
    _assert_same_params(p, q, name)
    rng = np.random.default_rng(3)
    for wi, wo in zip(_sphere(rng, 32), _sphere(rng, 32)):
        wi[2] = abs(wi[2])
        for adj in (0, 1):
            np.testing.assert_allclose(_mi_eval(mi, back, adj, wi, wo), _mi_eval(mi, orig, adj, wi, wo),
                                       rtol=1e-6, atol=1e-7, err_msg=name)


def _assert_same_params(p, q, what):
    for k, v in p.items():
        if k == "children":
            for a, b in zip(v, q[k]):
                _assert_same_params(a, b, f"{what}.child")
        elif v is None or isinstance(v, str):
            assert q[k] == v, f"{what}: {k}"
        else:
            np.testing.assert_allclose(np.asarray(q[k], float), np.asarray(v, float), rtol=1e-6, err_msg=f"{what}: {k}")


def test_converted_scene_with_a_blend_writes_back_the_same_plugin(mi):
    """A scene converted from Mitsuba (engine/scene/convert.py) and written back through
    mitsuba_dict (reference.mitsuba.converted_dict) gives Mitsuba the same BSDF parameters."""
    from engine.scene import scene_from_dict
    from reference.mitsuba import converted_dict
    for name in ("blend_roughplastic_roughdielectric", "principled_everything"):
        s = scene_from_dict(scene_dict(CONFIGS[name], ball=False), name, "test")
        i = s.materials.names.index("mat")
        assert s.materials.kind[i] == M.MITSUBA_CLASSES[mi.load_dict(CONFIGS[name]).class_name()]
        d = converted_dict(s)
        back = mi.load_dict(d[f"material{i}"])
        _assert_same_params(s.materials.params[i], M.params_from_mitsuba(mi, back), name)
        _assert_same_params(M.params_from_mitsuba(mi, mi.load_dict(CONFIGS[name])),
                            M.params_from_mitsuba(mi, back), name)


@pytest.mark.parametrize("d, match", [
    ({"type": "blendbsdf", "weight": {"type": "checkerboard"}, "bsdf_0": {"type": "diffuse"},
      "bsdf_1": {"type": "conductor"}}, "blendbsdf: parameter 'weight' is a non-constant texture"),
    ({"type": "blendbsdf", "weight": 0.5, "bsdf_0": {"type": "diffuse"},
      "bsdf_1": {"type": "blendbsdf", "weight": 0.5, "bsdf_0": {"type": "diffuse"}, "bsdf_1": {"type": "conductor"}}},
     "nested BSDF 'bsdf_1' is itself a blendbsdf"),
    ({"type": "blendbsdf", "weight": 0.5, "bsdf_0": {"type": "twosided", "bsdf": {"type": "diffuse"}},
      "bsdf_1": {"type": "conductor"}}, r"nested BSDF 'bsdf_0' \(TwoSidedBRDF\) has no Warp counterpart"),
    ({"type": "principled", "roughness": {"type": "checkerboard"}},
     "principled: parameter 'roughness' is a non-constant texture"),
    ({"type": "principled", "base_color": {"type": "checkerboard"}},
     "principled: parameter 'base_color' is a non-constant texture"),
])
def test_unrepresentable_blends_and_principled_are_refused(mi, d, match):
    with pytest.raises(ValueError, match=match):
        M.params_from_mitsuba(mi, mi.load_dict(d))


def test_converter_turns_unsupported_textures_into_one_scene_error(mi):
    """(A bitmap or checkerboard weight, base colour or roughness converts: tests/test_textured_params.py.)"""
    from engine.scene import scene_from_dict
    for bsdf, match in (({"type": "blendbsdf", "weight": {"type": "mesh_attribute", "name": "vertex_color"},
                          "bsdf_0": {"type": "diffuse"}, "bsdf_1": {"type": "roughconductor"}},
                         "MeshAttribute .*as the weight of BSDF BlendBSDF"),
                        ({"type": "principled", "spec_trans": {"type": "checkerboard"}},
                         "Principled .*'spec_trans' is a non-constant texture")):
        with pytest.raises(SceneError, match=match) as e:
            scene_from_dict(scene_dict(bsdf, ball=False), "t", "test")
        assert "\n" not in str(e.value)
    with pytest.raises(ValueError, match="either 'eta' or 'specular'"):
        M.make_params(M.PRINCIPLED, eta=1.5, specular=0.5)
    with pytest.raises(ValueError, match="only one level of blending"):
        M.make_params(M.BLEND, children=[M.make_params(M.DIFFUSE),
                                         M.make_params(M.BLEND, children=[M.make_params(M.DIFFUSE)] * 2)])


# ---------------------------------------------------------------------------------------------
# rendered: the direct-light renderer against Mitsuba's `direct` (tests/test_direct_bsdfs.py)

RENDERS = {
    "blend": ({"type": "blendbsdf", "weight": 0.4,
               "bsdf_0": {"type": "roughplastic", "distribution": "ggx", "alpha": 0.3,
                          "diffuse_reflectance": rgb(0.6, 0.3, 0.1)},
               "bsdf_1": {"type": "roughconductor", "material": "Au", "distribution": "ggx", "alpha": 0.15}},
              {"weight": 0.9}),
    "principled": ({"type": "principled", "base_color": rgb(0.7, 0.4, 0.2), "metallic": 0.3, "roughness": 0.3,
                    "clearcoat": 0.5, "clearcoat_gloss": 0.7, "sheen": 0.4, "spec_tint": 0.3},
                   {"roughness": 0.7}),
    "principled-transmission": ({"type": "principled", "base_color": rgb(0.9, 0.8, 0.7), "spec_trans": 0.8,
                                 "roughness": 0.25, "eta": 1.5}, {"spec_trans": 0.2}),
}


@pytest.mark.parametrize("name", sorted(RENDERS))
def test_direct_light_matches_mitsuba_direct(name):
    from engine.direct import render_direct
    from engine.scene import scene_from_dict
    from engine.tracer import Tracer
    from harness.report.metrics import mean_ratio, relmse
    from test_direct_bsdfs import SPP
    bsdf, changed = RENDERS[name]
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


# ---------------------------------------------------------------------------------------------
# the photon estimators (front-side, non-Dirac blends and principled: stored photons weighed by
# f, bounced by the BSDF's importance sampling) against Mitsuba's path tracer in the mean

PHOTON_FLOORS = {"blend": RENDERS["blend"][0], "principled": RENDERS["principled"][0]}


@pytest.mark.parametrize("estimator", ["direct-vis", "nee"])
@pytest.mark.parametrize("name", sorted(PHOTON_FLOORS))
def test_photon_estimators_match_mitsuba_in_the_mean(name, estimator):
    """tests/test_glossy_photons.py's scene and tolerance (mean within 2%), fewer photons."""
    from test_glossy_photons import pm
    from test_glossy_photons import scene_dict as photon_scene

    from engine.scene import scene_from_dict
    from engine.tracer import Tracer
    from harness.report.metrics import mean_ratio
    from reference.mitsuba import render
    mi = set_variant("scalar_rgb")
    d = photon_scene(PHOTON_FLOORS[name])
    ref = render(mi.load_dict(d, parallel=False), spp=256, seed=1)[0]
    img = pm(Tracer(scene_from_dict(d, name, "test"), "local-stack", "cpu"), estimator, photons=200_000)
    mr = mean_ratio(img, ref)
    print(f"{name} {estimator}: mean ratio {mr:.4f}")
    assert np.isfinite(img).all() and abs(mr - 1) < 0.02
