"""The photon estimators with blendbsdf and principled where light crosses the surface or a
blend has a Dirac BSDF, against Mitsuba's path tracer in the mean.

tests/test_glossy_photons.py's scene (32x32, box filter, max_depth 5, a rectangular lamp behind
the ball), with
  principled-transmission  the ball a principled BSDF with spec_trans 0.8, lit from behind: photons
                           are stored on its inside (from the back), visible points on it gather
                           them through the transmission lobe, nee's shadow rays take both sides;
  blend-conductor          the floor a blend of diffuse and a smooth conductor: the eye path follows
                           the conductor (the blend's own choice of BSDF, Mitsuba's mixture weight),
                           its photons are caustic photons (caustics_possible);
  blend-dielectric         the ball a blend of diffuse and smooth glass: both sides, Dirac refraction;
  blend-back               a blend of roughplastic and roughdielectric panel between the camera and
                           the lamp, facing the lamp (the camera sees its back).
The comparison is the mean over the image without the directly seen lamp (and a pixel around
it), whose 10x radiance would otherwise hide the surfaces under test: within 3% (measured at
seed 1, the test's: 0.981-1.015; over seeds 1-3: 0.972-1.021; the scene all diffuse gives
0.988-1.006 at these settings; the photon code before it handled these BSDFs gave 0.19-0.91).
Reference: Mitsuba's path tracer at 2048 spp. Also: the split layout's kernel variants give the
uber image bit for bit; caustics_possible and non_lambertian for blends; a Lambertian scene's
kernel variants compile no engine/materials BSDF code (their generated source was compared
with the code before this change: the same, up to names and numbering); and
engine/materials.dispatch(kinds) gives the full dispatch's values bit for bit.
"""
import functools
import re

import numpy as np
import pytest
import warp as wp
from test_glossy_photons import rgb
from test_glossy_photons import scene_dict as glossy_scene

from engine.mitsuba_util import set_variant
from engine.photon import PhotonParams, render_photonmap
from engine.photon.bsdf import non_lambertian
from engine.photon.record import caustics_possible
from engine.scene import scene_from_dict
from engine.tracer import Tracer
from reference.mitsuba import render

DEPTH = 5
SETTINGS = {
    "direct-vis": dict(photons=2_000_000, radius=0.025),
    "nee": dict(photons=2_000_000, radius=0.025),
    "final-gather": dict(photons=500_000, radius=0.05, estimator_params={"gather_rays": 8}),
    "sppm": dict(photons=1_000_000, radius=0.05, passes=16),
}
DIFFUSE = {"type": "diffuse", "reflectance": rgb(0.5, 0.5, 0.5)}
BLEND_BACK = {"type": "blendbsdf", "weight": 0.6,
              "bsdf_0": {"type": "roughplastic", "distribution": "beckmann", "alpha": 0.2,
                         "diffuse_reflectance": rgb(0.3, 0.5, 0.7)},
              "bsdf_1": {"type": "roughdielectric", "distribution": "ggx", "alpha": 0.25, "int_ior": 1.5}}


def scene_dict(name: str, integrator: dict | None = None) -> dict:
    mi = set_variant("scalar_rgb")
    T = mi.ScalarTransform4f
    if name == "blend-conductor":
        return glossy_scene({"type": "blendbsdf", "weight": 0.6,
                             "bsdf_0": {"type": "diffuse", "reflectance": rgb(0.2, 0.5, 0.8)},
                             "bsdf_1": {"type": "conductor", "material": "Au"}}, integrator)
    d = glossy_scene(DIFFUSE, integrator)
    if name == "principled-transmission":
        d["ball"]["bsdf"] = {"type": "principled", "base_color": rgb(0.9, 0.8, 0.7), "spec_trans": 0.8,
                             "roughness": 0.3, "eta": 1.5}
    elif name == "blend-dielectric":
        d["ball"]["bsdf"] = {"type": "blendbsdf", "weight": 0.5,
                             "bsdf_0": {"type": "diffuse", "reflectance": rgb(0.7, 0.3, 0.2)},
                             "bsdf_1": {"type": "dielectric", "int_ior": 1.5}}
    elif name == "blend-back":
        del d["ball"]
        d["panel"] = {"type": "rectangle",   # its normal towards the lamp, away from the camera
                      "to_world": T().translate([0.1, -0.3, 0.4]).rotate([0, 1, 0], 180).rotate([1, 0, 0], -15)
                      .scale(0.6), "bsdf": BLEND_BACK}
    else:
        raise KeyError(name)
    return d


NAMES = ("principled-transmission", "blend-conductor", "blend-dielectric", "blend-back")


@functools.cache
def case(name: str):
    """(tracer, Mitsuba's image, the pixels compared: all but the lamp seen directly and its border)."""
    mi = set_variant("scalar_rgb")
    d = scene_dict(name)
    ref = render(mi.load_dict(d, parallel=False), spp=2048, seed=1)[0]
    lamp = render(mi.load_dict(scene_dict(name, {"type": "path", "max_depth": 1}), parallel=False), spp=16,
                  seed=1)[0].max(axis=2) > 0
    near = lamp.copy()
    near[1:] |= lamp[:-1]
    near[:-1] |= lamp[1:]
    near[:, 1:] |= lamp[:, :-1]
    near[:, :-1] |= lamp[:, 1:]
    return Tracer(scene_from_dict(d, name, "test"), "local-stack", "cpu"), ref, ~near


def masked_ratio(img, ref, mask) -> float:
    return float(img[mask].mean() / ref[mask].mean())


@pytest.mark.parametrize("estimator", sorted(SETTINGS))
@pytest.mark.parametrize("name", NAMES)
def test_estimators_match_mitsuba_through_blends_and_principled(name, estimator):
    tracer, ref, mask = case(name)
    p = dict(SETTINGS[estimator], spp=16, seed=1, max_depth=DEPTH, estimator=estimator)
    img = render_photonmap(tracer, PhotonParams.from_params(p), progress=False)[0]
    mr = masked_ratio(img, ref, mask)
    print(f"{name} {estimator}: mean ratio without the lamp {mr:.4f}")
    assert np.isfinite(img).all()
    assert abs(mr - 1) < 0.03


@pytest.mark.parametrize("estimator", ["nee", "final-gather"])
def test_split_layout_renders_the_same_image(estimator):
    """The split layout's photon-hit, eye-advance and gather-begin kernels (their variants for
    these BSDFs) give the uber kernels' image bit for bit, on a scene with both blends' cases."""
    d = scene_dict("blend-dielectric")
    d["floor"]["bsdf"] = BLEND_BACK
    tracer = Tracer(scene_from_dict(d, "blends", "test"), "local-stack", "cpu")
    p = dict(photons=20_000, passes=2, seed=6, spp=4, radius=0.08, max_depth=DEPTH, estimator=estimator,
             estimator_params={"gather_rays": 2} if estimator == "final-gather" else None)
    ref = render_photonmap(tracer, PhotonParams.from_params(p), progress=False)[0]
    img = render_photonmap(tracer, PhotonParams.from_params(dict(p, layout="split")), progress=False)[0]
    assert ref.max() > 0
    np.testing.assert_array_equal(img, ref)


def test_which_blends_make_caustic_photons_and_kernel_variants():
    """A blend with a Dirac BSDF (smooth conductor, glass; plastic's coating) makes caustic
    photons, a blend of rough BSDFs does not; non_lambertian lists the kinds the kernels are
    compiled for, a blend's nested ones included."""
    from engine import materials as M
    for name, caustics, kinds in (("blend-conductor", True, (M.DIFFUSE, M.CONDUCTOR, M.BLEND)),
                                  ("blend-dielectric", True, (M.DIFFUSE, M.DIELECTRIC, M.BLEND)),
                                  ("blend-back", False, (M.ROUGHDIELECTRIC, M.ROUGHPLASTIC, M.BLEND)),
                                  ("principled-transmission", False, (M.PRINCIPLED,))):
        s = scene_from_dict(scene_dict(name), name, "test")
        assert caustics_possible(s) is caustics, name
        assert non_lambertian(s) == kinds, name
    d = glossy_scene({"type": "blendbsdf", "weight": 0.5, "bsdf_0": {"type": "plastic"},
                      "bsdf_1": {"type": "roughconductor"}})
    assert caustics_possible(scene_from_dict(d, "plastic-blend", "test"))
    assert non_lambertian(scene_from_dict(glossy_scene(DIFFUSE), "diffuse", "test")) == ()


# ---------------------------------------------------------------------------------------------
# a Lambertian scene's kernels: no engine/materials BSDF code compiled in

TABLE_FUNCS = {"has_transmission", "is_delta", "has_delta", "eval_mode", "eval_radiance", "blend_eval_mode",
               "blend_pdf", "blend_sample", "leaf_eval", "leaf_pdf", "leaf_sample", "_leaf_has_transmission",
               "blend_delta_choice", "photon_bsdf", "photon_gathered", "point_sided"}


def _device_functions(kernel) -> set:
    """The device functions in the CUDA source that Warp generates for the kernel's module."""
    m = kernel.module
    try:
        src = m._run_codegen(m.resolve_options(wp.config) | {"output_arch": 90}, False)[0]
    except (AttributeError, TypeError) as e:  # Warp's internal codegen entry point moved
        pytest.skip(f"Warp's module codegen is not reachable here: {e}")
    names = re.findall(r"(?m)^static CUDA_CALLABLE [^\n]*?\b(\w+)_\d+\(\s*$", src)
    return {n.split("__locals__")[-1] for n in names}  # a factory's function: its own name


def _photon_kernels(kinds, walk) -> dict:
    from engine.photon import eye, tracing
    from engine.photon.estimators import final_gather, nee
    from engine.photon.index import hashgrid, kd_cells
    glossy = bool(kinds)
    return {"trace": tracing.trace_kernel(walk, glossy), "apply_hits": tracing.apply_hits_kernel(glossy),
            "bounce": tracing.bounce_kernel(kinds), "eye": eye.eye_kernel(walk, kinds, False),
            "eye_advance": eye.eye_advance_kernel(kinds, True), "nee_setup": nee.shadow_setup_kernel(kinds),
            "fg_begin": final_gather.gather_begin_kernel(kinds),
            "fg_rays": final_gather.gather_rays_kernel(walk, kinds, False),
            "hashgrid_gather": hashgrid.gather_kernels(kinds)[0], "kd_cells_counted": kd_cells.gather_kernels(kinds)[1]}


def test_lambertian_scene_kernels_compile_no_bsdf_table_code():
    """Every check of this file's BSDFs sits in a wp.static branch of the kernel factories: a
    scene of diffuse, mirror and glass (non_lambertian() == ()) compiles none of engine/materials'
    dispatch or flags, a blend scene's variants do (so the test can fail)."""
    from engine.traversal.registry import get_strategy
    walk = get_strategy("local-stack").walk("closest", False)
    lambertian = _photon_kernels((), walk)
    blend = _photon_kernels((0, 1, 8), walk)
    for name, k in lambertian.items():
        found = _device_functions(k) & TABLE_FUNCS
        assert not found, f"{name}: the Lambertian variant compiles {sorted(found)}"
    for name in ("trace", "bounce", "eye", "nee_setup", "fg_begin", "hashgrid_gather"):
        assert _device_functions(blend[name]) & TABLE_FUNCS, name


# ---------------------------------------------------------------------------------------------
# engine/materials.dispatch(kinds): the kernels' BSDF code for a scene's kinds only

@functools.cache
def _dispatch_kernel(kinds: tuple, sample_kinds=None):
    from engine import materials as M
    d = M.dispatch(kinds, sample_kinds)
    eval_mode, pdf, sample, transmits, delta = d.eval_mode, d.pdf, d.sample, d.has_transmission, d.is_delta

    @wp.kernel(module="unique")
    def run(tab: M.BsdfTable, mat: int, wi: wp.array(dtype=wp.vec3), wo: wp.array(dtype=wp.vec3),
            u: wp.array(dtype=wp.vec3), out: wp.array2d(dtype=float)):
        i = wp.tid()
        f = eval_mode(tab, mat, wp.vec2(0.0), wi[i], wo[i], i % 2)
        bs = sample(tab, mat, wp.vec2(0.0), wi[i], u[i][0], wp.vec2(u[i][1], u[i][2]), i % 2)
        vals = wp.vector(f[0], f[1], f[2], pdf(tab, mat, wp.vec2(0.0), wi[i], wo[i]), bs.weight[0], bs.weight[1], bs.weight[2],
                         bs.wo[0], bs.wo[1], bs.wo[2], bs.pdf, float(bs.lobe), wp.where(transmits(tab, mat), 1.0, 0.0),
                         wp.where(delta(tab, mat), 1.0, 0.0), length=14, dtype=float)
        for j in range(14):
            out[i, j] = vals[j]

    return run


def test_dispatch_of_a_materials_kinds_is_the_full_dispatch():
    """eval (both modes), pdf, sample and the flags through dispatch(the material's kinds, a
    blend's nested ones included) give the full dispatch's values bit for bit; with sample_kinds
    the Dirac kinds only (the eye's blends), the samples of a blend's Dirac BSDF too."""
    from engine import materials as M
    mats = [M.make_params(M.ROUGHCONDUCTOR, alpha=0.2),
            M.make_params(M.PRINCIPLED, spec_trans=0.6, roughness=0.3, clearcoat=0.4, sheen=0.3),
            M.make_params(M.BLEND, weight=0.6, children=[M.make_params(M.ROUGHPLASTIC, alpha=0.2),
                                                         M.make_params(M.ROUGHDIELECTRIC, alpha=0.25)]),
            M.make_params(M.BLEND, weight=0.4, children=[M.make_params(M.DIFFUSE), M.make_params(M.CONDUCTOR)]),
            M.make_params(M.BLEND, weight=0.5, children=[M.make_params(M.PLASTIC), M.make_params(M.DIELECTRIC)]),
            M.make_params(M.THINDIELECTRIC)]
    tab = M.upload_bsdf_table(mats, "cpu")
    rng = np.random.default_rng(5)
    n = 256
    wi, wo = rng.normal(size=(2, n, 3)).astype(np.float32)
    wi /= np.linalg.norm(wi, axis=1, keepdims=True)
    wo /= np.linalg.norm(wo, axis=1, keepdims=True)
    u = rng.random((n, 3), np.float32)
    arrays = [wp.array(a, dtype=wp.vec3, device="cpu") for a in (wi, wo, u)]

    def run(mat, kinds, sample_kinds=None):
        out = wp.zeros((n, 14), dtype=float, device="cpu")
        wp.launch(_dispatch_kernel(kinds, sample_kinds), n, inputs=[tab, mat, *arrays, out], device="cpu")
        return out.numpy()

    for mat, p in enumerate(mats):
        kinds = tuple(sorted({p["kind"], *(c["kind"] for c in p.get("children") or [])}))
        full, own = run(mat, M.ALL_KINDS), run(mat, kinds)
        assert np.array_equal(full, own, equal_nan=True), M.KIND_NAMES[p["kind"]]
        assert np.count_nonzero(full[:, 4:7].max(axis=1) > 0) > n // 8  # samples with a weight
    for mat, w in ((3, 0.4), (4, 0.5)):   # u1 <= w: bsdf_1, the Dirac one (conductor, glass)
        kinds = tuple(sorted({M.BLEND, *(c["kind"] for c in mats[mat]["children"])}))
        dirac = u[:, 0] <= w
        a, b = run(mat, M.ALL_KINDS), run(mat, kinds, (M.CONDUCTOR, M.DIELECTRIC, M.THINDIELECTRIC, M.PLASTIC))
        assert np.array_equal(a[dirac], b[dirac]) and np.array_equal(a[:, :4], b[:, :4])
