"""engine/materials against Mitsuba 3 itself (scalar_rgb): eval, pdf and sample agree with
`bsdf.eval / pdf / sample` for the same inputs, in radiance and (dielectrics) importance mode,
and each BSDF's sampling is consistent with its eval (white-furnace style energy checks).

Tolerances: eval, pdf, sample weight and eta to a relative 1e-4 plus an absolute 1e-6 (for
values near zero); sampled wo to 1e-4 per component; lobe and component exactly. Up to 1 % of
the inputs of a configuration may instead pass as float32-ill-conditioned (`_check`: grazing
wo, tiny shadowing terms, where a 1-ulp change of the input moves Mitsuba's own answer by more
than 1e-4). Energy checks: four standard errors of the Monte Carlo mean plus twice the
quadrature's coarse-fine difference, plus 0.4 % for Beckmann (Mitsuba's smith_g1 fit).
"""
from __future__ import annotations

import numpy as np
import pytest
import warp as wp

from engine import materials as M
from engine.materials import plastic as pl
from engine.mitsuba_util import set_variant

wp.set_module_options({"enable_backward": False})

RTOL, ATOL = 1e-4, 1e-6
WO_ATOL = 1e-4
COND_ULPS, ILL_FRACTION = 16, 0.01
N_PAIRS = 256      # (wi, wo) pairs per configuration
N_SAMPLES = 256    # sample() calls per configuration and transport mode

# name -> Mitsuba dict (scalar_rgb). Both distributions, isotropic and anisotropic, with and
# without visible-normal sampling.
CONFIGS = {"diffuse": {"type": "diffuse", "reflectance": {"type": "rgb", "value": [0.2, 0.5, 0.8]}},
           "conductor": {"type": "conductor", "material": "Au"},
           "conductor_none": {"type": "conductor", "specular_reflectance": {"type": "rgb", "value": [0.9, 0.5, 0.3]}},
           "dielectric": {"type": "dielectric", "int_ior": 1.5, "ext_ior": 1.0,
                          "specular_transmittance": {"type": "rgb", "value": [0.9, 0.8, 0.7]}},
           "thindielectric": {"type": "thindielectric", "int_ior": 1.7,
                              "specular_reflectance": {"type": "rgb", "value": [0.6, 0.7, 0.8]}},
           "plastic": {"type": "plastic", "diffuse_reflectance": {"type": "rgb", "value": [0.2, 0.3, 0.4]}},
           "plastic_nonlinear": {"type": "plastic", "nonlinear": True, "int_ior": 1.8,
                                 "diffuse_reflectance": {"type": "rgb", "value": [0.7, 0.3, 0.1]},
                                 "specular_reflectance": 0.6}}
for _dist in ("beckmann", "ggx"):
    for _sv in (True, False):
        _tag = f"{_dist}_{'vis' if _sv else 'all'}"
        CONFIGS[f"roughconductor_{_tag}_iso"] = {"type": "roughconductor", "material": "Cu", "distribution": _dist,
                                                 "alpha": 0.3, "sample_visible": _sv}
        CONFIGS[f"roughconductor_{_tag}_aniso"] = {
            "type": "roughconductor", "distribution": _dist, "alpha_u": 0.08, "alpha_v": 0.45, "sample_visible": _sv,
            "eta": {"type": "rgb", "value": [0.2, 0.9, 1.4]}, "k": {"type": "rgb", "value": [3.9, 2.4, 1.6]},
            "specular_reflectance": {"type": "rgb", "value": [0.9, 0.8, 0.95]}}
        CONFIGS[f"roughdielectric_{_tag}_iso"] = {"type": "roughdielectric", "distribution": _dist, "alpha": 0.25,
                                                  "sample_visible": _sv, "int_ior": 1.5, "ext_ior": 1.0}
        CONFIGS[f"roughdielectric_{_tag}_aniso"] = {
            "type": "roughdielectric", "distribution": _dist, "alpha_u": 0.35, "alpha_v": 0.1, "sample_visible": _sv,
            "int_ior": 1.33, "ext_ior": 1.0, "specular_reflectance": {"type": "rgb", "value": [0.8, 0.9, 1.0]},
            "specular_transmittance": {"type": "rgb", "value": [0.5, 0.7, 0.9]}}
        CONFIGS[f"roughplastic_{_tag}"] = {"type": "roughplastic", "distribution": _dist, "alpha": 0.2,
                                           "sample_visible": _sv, "nonlinear": not _sv,
                                           "diffuse_reflectance": {"type": "rgb", "value": [0.3, 0.5, 0.7]}}
CONFIGS["roughplastic_specular0"] = {"type": "roughplastic", "distribution": "ggx", "alpha": 0.5, "int_ior": 1.6,
                                     "specular_reflectance": 0.0, "diffuse_reflectance": 0.8}
CONFIGS["roughplastic_inside_ior"] = {"type": "roughplastic", "alpha": 0.15, "int_ior": 1.0, "ext_ior": 1.33}
NAMES = list(CONFIGS)
NON_SYMMETRIC = ("dielectric", "roughdielectric", "thindielectric")


@wp.kernel
def _k_eval(tab: M.BsdfTable, mat: wp.array(dtype=wp.int32), wi: wp.array(dtype=wp.vec3),
            wo: wp.array(dtype=wp.vec3), adjoint: wp.array(dtype=wp.int32), f: wp.array(dtype=wp.vec3),
            pdf: wp.array(dtype=float), flags: wp.array(dtype=wp.int32)):
    i = wp.tid()
    m = mat[i]
    f[i] = M.bsdf_eval_mode(tab, m, wp.vec2(0.0), wi[i], wo[i], adjoint[i])
    pdf[i] = M.bsdf_pdf(tab, m, wp.vec2(0.0), wi[i], wo[i])
    fl = int(0)
    if M.is_delta(tab, m):
        fl = fl | 1
    if M.has_diffuse(tab, m):
        fl = fl | 2
    if M.has_glossy(tab, m):
        fl = fl | 4
    if M.has_delta(tab, m):
        fl = fl | 8
    flags[i] = fl


@wp.kernel
def _k_sample(tab: M.BsdfTable, mat: wp.array(dtype=wp.int32), wi: wp.array(dtype=wp.vec3),
              u1: wp.array(dtype=float), u2: wp.array(dtype=wp.vec2), adjoint: wp.array(dtype=wp.int32),
              wo: wp.array(dtype=wp.vec3), weight: wp.array(dtype=wp.vec3), pdf: wp.array(dtype=float),
              eta: wp.array(dtype=float), lobe: wp.array(dtype=wp.int32), component: wp.array(dtype=wp.int32)):
    i = wp.tid()
    bs = M.bsdf_sample(tab, mat[i], wp.vec2(0.0), wi[i], u1[i], u2[i], adjoint[i])
    wo[i] = bs.wo
    weight[i] = bs.weight
    pdf[i] = bs.pdf
    eta[i] = bs.eta
    lobe[i] = bs.lobe
    component[i] = bs.component


def _run_eval(tab, mat, wi, wo, adjoint):
    n = len(mat)
    arr = lambda a, t: wp.array(np.ascontiguousarray(a), dtype=t, device="cpu")  # noqa: E731
    f, pdf, flags = (wp.zeros(n, dtype=t, device="cpu") for t in (wp.vec3, float, wp.int32))
    wp.launch(_k_eval, n, inputs=[tab, arr(mat, wp.int32), arr(wi, wp.vec3), arr(wo, wp.vec3),
                                  arr(adjoint, wp.int32), f, pdf, flags], device="cpu")
    return f.numpy(), pdf.numpy(), flags.numpy()


def _run_sample(tab, mat, wi, u1, u2, adjoint):
    n = len(mat)
    arr = lambda a, t: wp.array(np.ascontiguousarray(a), dtype=t, device="cpu")  # noqa: E731
    outs = [wp.zeros(n, dtype=t, device="cpu") for t in (wp.vec3, wp.vec3, float, float, wp.int32, wp.int32)]
    wp.launch(_k_sample, n, inputs=[tab, arr(mat, wp.int32), arr(wi, wp.vec3), arr(u1, float), arr(u2, wp.vec2),
                                    arr(adjoint, wp.int32), *outs], device="cpu")
    return dict(zip(("wo", "weight", "pdf", "eta", "lobe", "component"), (o.numpy() for o in outs)))


def _sphere(rng, n):
    v = rng.normal(size=(n, 3))
    return (v / np.linalg.norm(v, axis=1, keepdims=True)).astype(np.float32)


def _ulp_neighbours(x):
    """x with one component moved by one float32 ulp up or down, for every component."""
    for k in range(len(x)):
        for to in (np.float32(np.inf), np.float32(-np.inf)):
            y = x.copy()
            y[k] = np.nextafter(y[k], to)
            yield y


def _check(name, mine, ref, tol, inputs, redo, describe):
    """|mine - ref| <= tol per input (rows). An input that misses may still pass if it is
    ill-conditioned in float32: within COND_ULPS times the change of Mitsuba's own answer when
    one input component moves by one ulp (grazing wo, tiny shadowing terms). At most
    ILL_FRACTION of the inputs may take that way out, so a real discrepancy cannot hide."""
    __tracebackhide__ = True
    err = np.abs(np.asarray(mine, np.float64) - ref)
    bad = np.flatnonzero((err > tol).any(axis=1))
    if len(bad) > max(2, int(ILL_FRACTION * len(ref))):
        i = bad[0]
        raise AssertionError(f"{name}: differs from Mitsuba at {len(bad)} of {len(ref)} inputs; first: "
                             f"{describe(i)}\n  mine    ={mine[i]}\n  mitsuba ={ref[i]}")
    for i in bad:
        spread = np.max([np.abs(redo(i, x) - ref[i]) for x in _ulp_neighbours(inputs[i])], axis=0)
        if np.any(err[i] > tol[i] + COND_ULPS * spread):
            raise AssertionError(f"{name}: differs from Mitsuba beyond float32 conditioning at {describe(i)}"
                                 f"\n  mine    ={mine[i]}\n  mitsuba ={ref[i]}\n  1-ulp spread={spread}")


def _vec(mi, x):
    return mi.Vector3f(*(float(c) for c in x))


def _mi_eval(mi, b, adjoint, wi, wo):
    ctx, si = _ctx(mi, adjoint), _si(mi, wi)
    return np.r_[np.asarray(b.eval(ctx, si, _vec(mi, wo)), np.float64), b.pdf(ctx, si, _vec(mi, wo))]


def _mi_sample(mi, b, adjoint, wi, u1, u2):
    bs, w = b.sample(_ctx(mi, adjoint), _si(mi, wi), float(u1), mi.Point2f(float(u2[0]), float(u2[1])))
    return np.r_[int(bs.sampled_type), int(bs.sampled_component), np.asarray(w, np.float64),
                 np.asarray(bs.wo, np.float64), bs.pdf, bs.eta]


def test_checker_rejects_a_real_difference():
    """_check lets through only what float32 conditioning explains."""
    ref = np.ones((200, 1))
    mine = ref.copy()
    mine[3] = 1.001
    inputs = np.zeros((200, 1), np.float32)
    with pytest.raises(AssertionError, match="beyond float32 conditioning"):
        _check("t", mine, ref, np.full_like(ref, 1e-4), inputs, lambda i, x: ref[i], str)
    _check("t", mine, ref, np.full_like(ref, 1e-4), inputs, lambda i, x: ref[i] + 1e-3 * (x[0] != 0), str)
    mine[:10] = 1.001
    with pytest.raises(AssertionError, match="at 10 of 200"):
        _check("t", mine, ref, np.full_like(ref, 1e-4), inputs, lambda i, x: ref[i] + 1.0, str)


@pytest.fixture(scope="module")
def mi():
    return set_variant("scalar_rgb")


@pytest.fixture(scope="module")
def setup(mi):
    """Every configuration in one table; Mitsuba's answers for the same inputs."""
    bsdfs = {n: mi.load_dict(d) for n, d in CONFIGS.items()}
    tab = M.upload_bsdf_table([M.params_from_mitsuba(mi, bsdfs[n]) for n in NAMES], "cpu")
    return mi, bsdfs, tab


def _si(mi, wi):
    si = mi.SurfaceInteraction3f()
    si.wi = mi.Vector3f(*(float(x) for x in wi))
    si.sh_frame = mi.Frame3f(mi.Vector3f(0, 0, 1))
    return si


def _ctx(mi, adjoint):
    return mi.BSDFContext(mi.TransportMode.Importance) if adjoint else mi.BSDFContext()


def _modes(name):
    return (0, 1) if name.startswith(NON_SYMMETRIC) else (0,)


@pytest.fixture(scope="module")
def eval_data(setup):
    mi, bsdfs, tab = setup
    rng = np.random.default_rng(7)
    rows = {k: [] for k in ("mat", "wi", "wo", "adjoint", "f", "pdf", "flags")}
    for j, name in enumerate(NAMES):
        b = bsdfs[name]
        wi, wo = _sphere(rng, N_PAIRS), _sphere(rng, N_PAIRS)
        for i in range(N_PAIRS // 2):   # half the wo where the lobe is, as Mitsuba samples it
            bs, w = b.sample(mi.BSDFContext(), _si(mi, wi[i]), float(rng.random()), mi.Point2f(*rng.random(2)))
            if np.any(np.asarray(w) > 0) and bs.pdf > 0:
                wo[i] = np.asarray(bs.wo, np.float32)
        fl = b.flags()
        flags = ((not mi.has_flag(fl, mi.BSDFFlags.Smooth)) * 1 + mi.has_flag(fl, mi.BSDFFlags.Diffuse) * 2
                 + mi.has_flag(fl, mi.BSDFFlags.Glossy) * 4 + mi.has_flag(fl, mi.BSDFFlags.Delta) * 8)
        for adj in _modes(name):
            for a, c in zip(wi, wo):
                r = _mi_eval(mi, b, adj, a, c)
                rows["f"].append(r[:3])
                rows["pdf"].append(r[3])
            rows["mat"] += [j] * N_PAIRS
            rows["wi"].append(wi)
            rows["wo"].append(wo)
            rows["adjoint"] += [adj] * N_PAIRS
            rows["flags"] += [flags] * N_PAIRS
    data = {k: np.concatenate(v) if k in ("wi", "wo") else np.array(v) for k, v in rows.items()}
    data["mine"] = _run_eval(tab, data["mat"], data["wi"], data["wo"], data["adjoint"])
    return data


@pytest.fixture(scope="module")
def sample_data(setup):
    mi, bsdfs, tab = setup
    rng = np.random.default_rng(11)
    rows = {k: [] for k in ("mat", "wi", "u1", "u2", "adjoint", "ref")}
    for j, name in enumerate(NAMES):
        for adj in _modes(name):
            wi, u1, u2 = _sphere(rng, N_SAMPLES), rng.random(N_SAMPLES, np.float32), rng.random((N_SAMPLES, 2), np.float32)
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
    assert len(set(adj)) == len(_modes(name))
    assert np.array_equal(flags, d["flags"][sel]), f"{name}: lobe flags {flags[0]} != Mitsuba's {d['flags'][sel][0]}"
    if not name.startswith(("conductor", "dielectric", "thindielectric")):
        assert np.count_nonzero(d["f"][sel].max(axis=1) > 1e-3) >= N_PAIRS // 8, "too few inputs in the lobe"


@pytest.mark.parametrize("name", NAMES)
def test_sample_matches_mitsuba(setup, sample_data, name):
    """Same (sample1, sample2): same lobe, component, weight; and for a valid sample (weight
    > 0) the same wo, pdf and eta. A rejected sample's wo / pdf (wo under the horizon) carry
    no meaning, so they are not compared."""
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


# ---------------------------------------------------------------------------------------------
# energy: the mean sample weight equals the integral of eval over the sphere (quadrature)

ENERGY = {  # name -> (kind, make_params values)
    "diffuse": (M.DIFFUSE, dict(diffuse_reflectance=(0.3, 0.6, 0.9))),
    "conductor": (M.CONDUCTOR, dict(conductor_eta=(0.2, 0.9, 1.4), conductor_k=(3.9, 2.4, 1.6),
                                    specular_reflectance=(0.9, 0.8, 1.0))),
    "dielectric": (M.DIELECTRIC, dict(eta=1.5, specular_transmittance=(0.9, 0.8, 0.7))),
    "thindielectric": (M.THINDIELECTRIC, dict(eta=1.6, specular_reflectance=(0.5, 0.7, 0.9))),
    "roughconductor_ggx_aniso": (M.ROUGHCONDUCTOR, dict(distribution=M.GGX, alpha_u=0.3, alpha_v=0.5,
                                                        conductor_eta=(0.2, 0.9, 1.4), conductor_k=(3.9, 2.4, 1.6))),
    "roughconductor_beckmann_all": (M.ROUGHCONDUCTOR, dict(distribution=M.BECKMANN, alpha_u=0.4, alpha_v=0.4,
                                                           sample_visible=0)),
    "roughdielectric_ggx": (M.ROUGHDIELECTRIC, dict(distribution=M.GGX, alpha_u=0.4, alpha_v=0.4, eta=1.5)),
    "roughdielectric_beckmann_aniso": (M.ROUGHDIELECTRIC, dict(distribution=M.BECKMANN, alpha_u=0.3, alpha_v=0.5,
                                                               eta=1.33, specular_transmittance=(0.5, 0.7, 0.9))),
    # Mitsuba's weight without visible sampling leaves out D / D_widened (see roughdielectric.py),
    # so for this one the check is on eval / pdf of the valid samples instead (a wo is also
    # reached through back-facing normals, whose zero-weight samples pdf() does not count)
    "roughdielectric_beckmann_all": (M.ROUGHDIELECTRIC, dict(distribution=M.BECKMANN, alpha_u=0.4, alpha_v=0.4,
                                                             eta=1.5, sample_visible=0)),
    "plastic": (M.PLASTIC, dict(diffuse_reflectance=(0.7, 0.3, 0.1), nonlinear=1, eta=1.6)),
    "roughplastic": (M.ROUGHPLASTIC, dict(distribution=M.BECKMANN, alpha_u=0.3, alpha_v=0.3,
                                          diffuse_reflectance=(0.3, 0.5, 0.7))),
}
ENERGY_NAMES = list(ENERGY)
ENERGY_WI = np.array([[0.3, 0.0, 0.953939], [0.6, -0.3, 0.741620], [0.9, 0.2, 0.387298],
                      [0.4, 0.2, -0.894427]], np.float32)   # the last from inside (dielectrics)
N_MC = 1 << 16
BECKMANN_G1_FIT = 0.004


def _fresnel_ref(ci, eta):
    """Textbook unpolarised Fresnel reflectance (float64), independent of the engine's."""
    if ci < 0:
        ci, eta = -ci, 1.0 / eta
    st2 = (1.0 - ci * ci) / (eta * eta)
    if st2 >= 1.0:
        return 1.0, eta
    ct = np.sqrt(1.0 - st2)
    rs, rp = (ci - eta * ct) / (ci + eta * ct), (eta * ci - ct) / (eta * ci + ct)
    return 0.5 * (rs * rs + rp * rp), eta


def _fresnel_conductor_ref(ci, eta, k):
    n = np.asarray(eta) + 1j * np.asarray(k)
    ct = np.sqrt(1.0 - (1.0 - ci * ci) / (n * n))
    rs, rp = (ci - n * ct) / (ci + n * ct), (n * ci - ct) / (n * ci + ct)
    return 0.5 * (np.abs(rs) ** 2 + np.abs(rp) ** 2)


def _delta_albedo(kind, p, wi, adjoint):
    """The Dirac lobes' expected sample weight, from the textbook Fresnel formulas."""
    ci = float(wi[2])
    if kind == M.CONDUCTOR:
        return np.asarray(p["specular_reflectance"]) * _fresnel_conductor_ref(ci, p["conductor_eta"], p["conductor_k"])
    if kind == M.PLASTIC:
        return np.asarray(p["specular_reflectance"]) * _fresnel_ref(ci, p["eta"])[0]
    if kind == M.THINDIELECTRIC:   # a slab in one medium: the same from either side
        r = _fresnel_ref(abs(ci), p["eta"])[0]
        r = 2 * r / (1 + r)
        return np.asarray(p["specular_reflectance"]) * r + np.asarray(p["specular_transmittance"]) * (1 - r)
    r, eta_it = _fresnel_ref(ci, p["eta"])
    if kind == M.DIELECTRIC:
        factor = 1.0 if adjoint else 1.0 / eta_it ** 2
        return np.asarray(p["specular_reflectance"]) * r + np.asarray(p["specular_transmittance"]) * (1 - r) * factor
    return np.zeros(3)


def _sphere_grid(n):
    """Midpoints of an equal-area (z, phi) grid over the sphere and their solid angle."""
    z = -1.0 + (np.arange(n) + 0.5) * (2.0 / n)
    phi = (np.arange(2 * n) + 0.5) * (np.pi / n)
    z, phi = np.meshgrid(z, phi, indexing="ij")
    r = np.sqrt(1.0 - z * z)
    d = np.stack([r * np.cos(phi), r * np.sin(phi), z], -1).reshape(-1, 3).astype(np.float32)
    return d, (2.0 / n) * (np.pi / n)


@pytest.fixture(scope="module")
def energy_data():
    params = [M.make_params(k, **v) for k, v in ENERGY.values()]
    tab = M.upload_bsdf_table(params, "cpu")
    fine, dw_fine = _sphere_grid(320)
    coarse, dw_coarse = _sphere_grid(160)
    rng = np.random.default_rng(5)
    out = {}
    for j, name in enumerate(ENERGY_NAMES):
        kind = params[j]["kind"]
        for w, wi in enumerate(ENERGY_WI):
            if wi[2] < 0 and not ENERGY_NAMES[j].startswith(NON_SYMMETRIC):
                continue
            for adj in _modes(name):
                integ = []
                for grid, dw in ((fine, dw_fine), (coarse, dw_coarse)):
                    n = len(grid)
                    f = _run_eval(tab, np.full(n, j), np.tile(wi, (n, 1)), grid, np.full(n, adj))[0]
                    integ.append(f.astype(np.float64).sum(axis=0) * dw)
                u1, u2 = rng.random(N_MC, np.float32), rng.random((N_MC, 2), np.float32)
                s = _run_sample(tab, np.full(N_MC, j), np.tile(wi, (N_MC, 1)), u1, u2, np.full(N_MC, adj))
                weight = s["weight"].astype(np.float64)
                if name == "roughdielectric_beckmann_all":
                    f, pdf, _ = _run_eval(tab, np.full(N_MC, j), np.tile(wi, (N_MC, 1)), s["wo"], np.full(N_MC, adj))
                    ok = (pdf > 0) & (s["weight"].max(axis=1) > 0)
                    weight = np.where(ok[:, None], f / np.maximum(pdf, 1e-30)[:, None], 0.0)
                out[name, w, adj] = dict(kind=kind, p=params[j], wi=wi, fine=integ[0], coarse=integ[1],
                                         mean=weight.mean(axis=0), se=weight.std(axis=0) / np.sqrt(N_MC),
                                         lobes=s["lobe"])
    return out


@pytest.mark.parametrize("name", ENERGY_NAMES)
def test_sample_weights_integrate_eval(energy_data, name):
    """E[weight] = integral of eval (+ the Dirac lobes' analytic albedo), per wi and mode."""
    cases = {k: v for k, v in energy_data.items() if k[0] == name}
    assert cases
    for (_, w, adj), c in cases.items():
        expected = c["fine"] + _delta_albedo(c["kind"], c["p"], c["wi"], adj)
        tol = 4 * c["se"] + 2 * np.abs(c["fine"] - c["coarse"]) + 1e-4
        if c["p"]["distribution"] == M.BECKMANN and c["kind"] in (M.ROUGHCONDUCTOR, M.ROUGHDIELECTRIC, M.ROUGHPLASTIC):
            # Mitsuba's Beckmann smith_g1 is a rational fit (< 0.35 % error) while its sampler
            # draws the exact visible normals: the two disagree by that much by construction
            tol = tol + BECKMANN_G1_FIT * expected
        assert np.all(np.abs(c["mean"] - expected) <= tol), (
            f"{name} wi={c['wi']} adjoint={adj}: mean weight {c['mean']} != expected {expected} "
            f"(integral of eval {c['fine']}, tolerance {tol})")
        assert np.all(c["mean"] > 0.01), f"{name}: no energy at all: {c['mean']}"


# ---------------------------------------------------------------------------------------------
# reading Mitsuba BSDFs

def test_params_from_mitsuba_reads_named_conductor_and_settings(mi):
    b = mi.load_dict({"type": "roughconductor", "material": "Au", "distribution": "ggx", "alpha_u": 0.1,
                      "alpha_v": 0.3, "sample_visible": False})
    p, t = M.params_from_mitsuba(mi, b), mi.traverse(b)
    assert p["kind"] == M.ROUGHCONDUCTOR and p["distribution"] == M.GGX and p["sample_visible"] == 0
    np.testing.assert_allclose(p["conductor_eta"], np.asarray(t["eta.value"]), rtol=1e-6)
    np.testing.assert_allclose(p["conductor_k"], np.asarray(t["k.value"]), rtol=1e-6)
    assert (p["alpha_u"], p["alpha_v"]) == (pytest.approx(0.1), pytest.approx(0.3))
    q = M.params_from_mitsuba(mi, mi.load_dict({"type": "plastic", "nonlinear": True}))
    assert q["kind"] == M.PLASTIC and q["nonlinear"] == 1
    assert q["eta"] == pytest.approx(mi.traverse(mi.load_dict({"type": "plastic"}))["eta"])


@pytest.mark.parametrize("d, plugin", [
    ({"type": "roughconductor", "alpha": {"type": "checkerboard"}}, "roughconductor"),
    ({"type": "plastic", "diffuse_reflectance": {"type": "checkerboard"}}, "plastic"),
    ({"type": "diffuse", "reflectance": {"type": "checkerboard"}}, "diffuse"),
    ({"type": "twosided", "bsdf": {"type": "diffuse"}}, "TwoSided"),
    ({"type": "mask", "opacity": 0.5, "bsdf": {"type": "diffuse"}}, "MaskBSDF"),
])
def test_params_from_mitsuba_refuses_what_it_cannot_represent(mi, d, plugin):
    with pytest.raises(ValueError, match=plugin):
        M.params_from_mitsuba(mi, mi.load_dict(d))


def test_roughplastic_table_is_mitsubas(mi):
    """The host-side precomputation, seen through eval's diffuse part at the table's nodes."""
    d = {"type": "roughplastic", "distribution": "beckmann", "alpha": 0.35, "int_ior": 1.7,
         "specular_reflectance": 0.0, "diffuse_reflectance": 0.5}
    b = mi.load_dict(d)
    p = M.params_from_mitsuba(mi, b)
    t, r_int = p["external_transmittance"], p["internal_reflectance"]
    mu = np.arange(1, pl.ROUGH_TRANSMITTANCE_RES) / (pl.ROUGH_TRANSMITTANCE_RES - 1)
    ref = []
    for c in mu:
        si = _si(mi, [np.sqrt(1 - c * c), 0.0, c])
        ref.append(b.eval(mi.BSDFContext(), si, mi.Vector3f(0, 0, 1))[0])
    mine = 0.5 / (1 - r_int) / np.pi / p["eta"] ** 2 * t[1:] * t[-1]
    np.testing.assert_allclose(mine, ref, rtol=1e-4)
    assert 0.3 < r_int < 0.9 and np.all(np.diff(t[1:]) > -1e-6)   # a real table, not a constant
