"""Textured BSDF parameters (engine/materials/params.py): a bitmap or checkerboard on a
roughness, a specular reflectance, a plastic's or principled's colour, principled's roughness,
metallic and other float parameters (spec_trans aside), a blend's weight, in every renderer.

- The direct-light renderer against Mitsuba's `direct` pixel by pixel on tests/test_direct_bsdfs.py's
  scene (the floor, a rectangle with uvs, of the textured BSDF; 32x32, 256 spp): relMSE below
  0.02 and mean within 3% (measured 0.0009-0.0024 and 1.005-1.008, eight cases); on the floor's
  pixels Mitsuba's image of the scene with every texture replaced by its mean must be at least
  twice as far off (measured 15x-2500x), so each case can fail.
- The photon estimators against Mitsuba's path tracer (1024 spp) on tests/test_glossy_photons.py's
  scene, its floor a blend of a textured roughplastic and a textured roughconductor by a textured
  weight (every slot kind at once, a blend's nested BSDFs' own textures included): mean within
  3% (measured 0.9999-1.0013 for nee, sppm, final-gather, vcm, bdpt) and relMSE at most half
  that against Mitsuba's image of the textures' means (measured 0.0005-0.0064 against
  0.0117-0.0190; the means' image is only 0.6% off in the mean).
- A smooth conductor's textured specular reflectance and a smooth dielectric's tint in the
  photon estimators' own Dirac paths (eye paths, photons).
- A texture of one constant texel (nearest) renders bit for bit as the constant in the
  direct-light renderer and in the photon estimators (the gathers' and shadow rays' uv path).
- Split, multipass and wavefront render the uber image.
- Conversion (the dict's `textures`, the means as constants), the one-line refusals, the
  write-back for --as-converted references and `scenes --check`'s row.
"""
import functools

import numpy as np
import pytest
from test_direct_bsdfs import mitsuba_image, rgb
from test_direct_bsdfs import scene_dict as direct_scene
from test_glossy_photons import scene_dict as glossy_scene

from engine import materials as M
from engine.errors import SceneError
from engine.mitsuba_util import set_variant
from engine.scene import scene_from_dict
from engine.tracer import Tracer
from harness.report.metrics import mean_ratio, relmse


def grey(v: float) -> dict:
    return {"type": "rgb", "value": [v, v, v]}


@functools.cache
def images() -> dict:
    """Bitmaps written once per test session: an 8x8 RGB and its first channel, linear."""
    import tempfile
    mi = set_variant("scalar_rgb")
    rng = np.random.default_rng(3)
    img = rng.uniform(0.05, 0.6, (8, 8, 3)).astype(np.float32)
    folder = tempfile.mkdtemp(prefix="textured-params-")
    out = {}
    for name, data in (("rgb", img), ("grey", np.ascontiguousarray(img[..., :1])),
                       ("one", np.full((1, 1, 3), 0.3, np.float32))):
        out[name] = f"{folder}/{name}.pfm"
        mi.Bitmap(data).write(out[name])
    return out


def bitmap(name: str, **kw) -> dict:
    return {"type": "bitmap", "filename": images()[name], "raw": True, **kw}


def checker(a, b, scale: float = 1.0) -> dict:
    d = {"type": "checkerboard", "color0": grey(a) if np.isscalar(a) else rgb(*a),
         "color1": grey(b) if np.isscalar(b) else rgb(*b)}
    if scale != 1.0:
        d["to_uv"] = set_variant("scalar_rgb").ScalarTransform4f().scale([scale, scale, 1.0])
    return d


CASES = {
    "roughconductor-alpha": lambda: {"type": "roughconductor", "material": "Au", "distribution": "ggx",
                                     "alpha": checker(0.05, 0.4)},
    "roughconductor-specular": lambda: {"type": "roughconductor", "material": "Cu", "alpha": 0.2,
                                        "specular_reflectance": bitmap("rgb")},
    "roughplastic-diffuse": lambda: {"type": "roughplastic", "alpha": 0.15, "diffuse_reflectance": bitmap("rgb")},
    "plastic-diffuse": lambda: {"type": "plastic", "diffuse_reflectance": checker((0.7, 0.1, 0.1), (0.1, 0.1, 0.6))},
    "blend-weight": lambda: {"type": "blendbsdf", "weight": checker(0.0, 1.0),
                             "bsdf_0": {"type": "diffuse", "reflectance": rgb(0.6, 0.2, 0.2)},
                             "bsdf_1": {"type": "roughconductor", "material": "Al", "alpha": 0.1}},
    "principled": lambda: {"type": "principled", "base_color": bitmap("rgb"), "roughness": checker(0.2, 0.7),
                           "metallic": bitmap("grey")},
    "principled-others": lambda: {"type": "principled", "base_color": rgb(0.02, 0.02, 0.02), "roughness": 0.6,
                                  "specular": 0.0, "clearcoat": checker(0.0, 1.0, 4), "clearcoat_gloss": bitmap("grey"),
                                  "sheen": checker(1.0, 0.0, 4), "sheen_tint": 0.5, "anisotropic": bitmap("grey"),
                                  "spec_tint": checker(0.0, 1.0), "flatness": bitmap("grey")},
    "conductor-specular": lambda: {"type": "conductor", "material": "Ag",
                                   "specular_reflectance": checker((0.9, 0.3, 0.2), (0.2, 0.5, 0.9))},
}


def untextured(s) -> dict:
    """The converted material `mat` written back with each texture's mean in its place (its constant)."""
    return M.mitsuba_dict(s.materials.params[s.materials.names.index("mat")])


@pytest.mark.parametrize("name", sorted(CASES))
def test_direct_light_matches_mitsuba_pixel_by_pixel(name):
    from engine.direct import render_direct
    bsdf = CASES[name]()
    d = direct_scene(bsdf, ball=False)
    s = scene_from_dict(d, name, "test")
    assert M.is_textured(s.materials.params)
    tracer = Tracer(s, "local-stack", "cpu")
    ours, _ = render_direct(tracer, spp=256, seed=3)
    ref = mitsuba_image(d)
    flat = mitsuba_image(direct_scene(untextured(s), ball=False))  # the textures' means
    e, mr = relmse(ours, ref), mean_ratio(ours, ref)
    prim = tracer.trace_primary()["prim"]
    floor = ((prim >= 0) & (s.tri_shape[np.maximum(prim, 0)] == s.shape_names.index("floor")))
    e_floor, e_flat = relmse(ours[floor][None], ref[floor][None]), relmse(flat[floor][None], ref[floor][None])
    print(f"{name}: relMSE {e:.4f}, mean ratio {mr:.4f}; on the floor {e_floor:.5f} (the means: {e_flat:.5f})")
    assert np.isfinite(ours).all()
    assert e < 0.02 and abs(mr - 1) < 0.03
    assert e_flat > 2 * e_floor, "the textures must matter for the test to mean anything"


FLOOR = lambda: {"type": "blendbsdf", "weight": checker(0.25, 0.8),  # noqa: E731
                 "bsdf_0": {"type": "roughplastic", "distribution": "beckmann", "alpha": 0.2,
                            "diffuse_reflectance": bitmap("rgb")},
                 "bsdf_1": {"type": "roughconductor", "material": "Au", "distribution": "ggx",
                            "alpha": checker(0.05, 0.3), "specular_reflectance": bitmap("rgb")}}
DEPTH = 5
PHOTONS = {
    "nee": dict(photons=500_000, radius=0.05),
    "sppm": dict(photons=500_000, radius=0.1, passes=8),
    "final-gather": dict(photons=200_000, radius=0.1, estimator_params={"gather_rays": 8}),
    "vcm": dict(photons=65536, radius=0.05),
    "bdpt": dict(photons=65536),
}


@functools.cache
def glossy_case():
    """(tracer, Mitsuba's path tracer on the scene, the same with each texture's mean in its place)."""
    from reference.mitsuba import render
    mi = set_variant("scalar_rgb")
    d = glossy_scene(FLOOR())
    s = scene_from_dict(d, "floor", "test")
    floor = s.tri_material[s.tri_shape == s.shape_names.index("floor")][0]
    flat = glossy_scene(M.mitsuba_dict(s.materials.params[floor]))
    return (Tracer(s, "local-stack", "cpu"), render(mi.load_dict(d, parallel=False), spp=1024, seed=1)[0],
            render(mi.load_dict(flat, parallel=False), spp=1024, seed=1)[0])


@pytest.mark.parametrize("estimator", sorted(PHOTONS))
def test_photon_estimators_match_mitsuba_in_the_mean(estimator):
    from engine.photon import PhotonParams, render_photonmap
    tracer, ref, flat = glossy_case()
    p = dict(PHOTONS[estimator], spp=16, seed=1, max_depth=DEPTH, estimator=estimator)
    img = render_photonmap(tracer, PhotonParams.from_params(p), progress=False)[0]
    mr, e, e_flat = mean_ratio(img, ref), relmse(img, ref), relmse(img, flat)
    print(f"textured blend floor, {estimator}: mean ratio {mr:.4f}, relMSE {e:.4f} (against the means' image "
          f"{e_flat:.4f})")
    assert np.isfinite(img).all()
    assert abs(mr - 1) < 0.03
    # the means' image is 0.6% off in the mean only: the textures show in the pixels
    assert e < 0.5 * e_flat


@pytest.mark.parametrize("estimator", ["nee", "vcm"])
def test_textured_mirror_floor_in_photon_paths(estimator):
    """A smooth conductor's textured specular reflectance where eye paths and photons follow
    its Dirac lobe (engine/photon/eye.py, tracing.py): Mitsuba's path tracer in the mean and
    closer than its image of the texture's mean."""
    from engine.photon import PhotonParams, render_photonmap
    from reference.mitsuba import render
    mi = set_variant("scalar_rgb")
    d = glossy_scene(CASES["conductor-specular"]())
    s = scene_from_dict(d, "mirror", "test")
    ref = _mitsuba(d)
    floor = s.tri_material[s.tri_shape == s.shape_names.index("floor")][0]
    flat = render(mi.load_dict(glossy_scene(M.mitsuba_dict(s.materials.params[floor])), parallel=False),
                  spp=1024, seed=1)[0]
    p = dict(photons=200_000 if estimator == "nee" else 65536, radius=0.05, spp=16, seed=1, max_depth=DEPTH,
             estimator=estimator)
    img = render_photonmap(Tracer(s, "local-stack", "cpu"), PhotonParams.from_params(p), progress=False)[0]
    mr, e, e_flat = mean_ratio(img, ref), relmse(img, ref), relmse(img, flat)
    print(f"textured mirror floor, {estimator}: mean ratio {mr:.4f}, relMSE {e:.4f} (the mean's image {e_flat:.4f})")
    assert abs(mr - 1) < 0.03 and e < 0.5 * e_flat


@functools.cache
def _mitsuba_cached(key):
    from reference.mitsuba import render
    mi = set_variant("scalar_rgb")
    return render(mi.load_dict(_DICTS[key], parallel=False), spp=1024, seed=1)[0]


_DICTS = {}


def _mitsuba(d: dict):
    key = repr(d)
    _DICTS[key] = d
    return _mitsuba_cached(key)


def _ball_pixels(s):
    prim = Tracer(s, "local-stack", "cpu").trace_primary()["prim"]
    return (prim >= 0) & (s.tri_shape[np.maximum(prim, 0)] == s.shape_names.index("ball"))


@pytest.mark.parametrize("estimator", ["nee", "sppm", "vcm"])
def test_tinted_glass_in_eye_paths_and_photons(estimator):
    """A smooth dielectric's specular_transmittance (a tint, not a texture), which the eye paths
    and photons through its Dirac lobes take as Mitsuba's dielectric does (until 2026-12-20 they
    ignored it: the eye saw through a tinted ball as through clear glass): the ball under a
    constant environment (what the eye sees through it) on its pixels, and the floor lit through
    it by the lamp (the photons' caustic), against Mitsuba's path tracer."""
    from engine.photon import PhotonParams, render_photonmap
    tint = {"type": "dielectric", "int_ior": 1.5, "specular_transmittance": rgb(0.3, 0.6, 0.9)}
    env = glossy_scene({"type": "diffuse"})
    for k in ("floor", "wall", "lamp"):
        del env[k]
    env["sky"] = {"type": "constant", "radiance": rgb(1.0, 1.0, 1.0)}
    env["ball"]["bsdf"] = tint
    lit = glossy_scene({"type": "diffuse"})
    lit["ball"]["bsdf"] = tint
    p = dict(photons=200_000 if estimator != "vcm" else 65536, radius=0.05, spp=16, seed=1, max_depth=DEPTH,
             estimator=estimator, passes=4 if estimator == "sppm" else 1)
    for name, d in (("seen through", env), ("lit through", lit)):
        s = scene_from_dict(d, "tint", "test")
        ref = _mitsuba(d)
        img = render_photonmap(Tracer(s, "local-stack", "cpu"), PhotonParams.from_params(p), progress=False)[0]
        if name == "seen through":
            m = _ball_pixels(s)
        else:
            prim = Tracer(s, "local-stack", "cpu").trace_primary()["prim"]
            m = (prim >= 0) & (s.tri_shape[np.maximum(prim, 0)] == s.shape_names.index("floor"))
        ratio = img[m].mean(0) / ref[m].mean(0)
        print(f"tinted glass {name}, {estimator}: mean ratio per channel {np.round(ratio, 4)}")
        assert np.abs(ratio - 1).max() < 0.04  # measured 0.987-1.030 (ignoring the tint: 4.5x in red)


def _one_texel(bsdf_const: dict, bsdf_tex: dict, estimator: str | None):
    """(image with the constant, image with a 1x1 nearest texture of the same value)."""
    from engine.direct import render_direct
    from engine.photon import PhotonParams, render_photonmap
    out = []
    for b in (bsdf_const, bsdf_tex):
        s = scene_from_dict(glossy_scene(b), "one", "test")
        tr = Tracer(s, "local-stack", "cpu")
        if estimator is None:
            out.append(render_direct(tr, spp=4, seed=2)[0])
        else:
            p = dict(photons=20_000, radius=0.1, spp=2, seed=2, max_depth=DEPTH, estimator=estimator)
            out.append(render_photonmap(tr, PhotonParams.from_params(p), progress=False)[0])
    return out


@pytest.mark.parametrize("estimator", [None, "nee", "final-gather", "vcm"])
def test_a_one_texel_texture_renders_as_its_constant(estimator):
    """The textured kernels (uv at every hit, the visible points' uv, the gathers', shadow rays'
    and bidirectional vertices' lookups) give the constant's image bit for bit."""
    one = bitmap("one", filter_type="nearest")
    const = {"type": "roughconductor", "material": "Au", "alpha": 0.3,
             "specular_reflectance": grey(0.3)}
    tex = dict(const, specular_reflectance=one)
    a, b = _one_texel({"type": "roughplastic", "alpha": 0.2, "diffuse_reflectance": grey(0.3)} if estimator == "nee"
                      else const,
                      {"type": "roughplastic", "alpha": 0.2, "diffuse_reflectance": one} if estimator == "nee"
                      else tex, estimator)
    assert a.max() > 0
    np.testing.assert_array_equal(a, b)


def test_conversion_records_each_textured_slot_and_its_mean():
    s = scene_from_dict(glossy_scene(FLOOR()), "floor", "test")
    p = s.materials.params[s.tri_material[s.tri_shape == s.shape_names.index("floor")][0]]
    assert p["kind"] == M.BLEND and set(p["textures"]) == {"weight"}
    plastic, conductor = p["children"]
    assert set(plastic["textures"]) == {"reflectance"}
    assert set(conductor["textures"]) == {"alpha_u", "alpha_v", "specular_reflectance"}
    assert conductor["textures"]["alpha_u"] == conductor["textures"]["alpha_v"]
    assert p["weight"] == pytest.approx((0.25 + 0.8) / 2)  # a checkerboard's mean
    assert conductor["alpha_u"] == pytest.approx((0.05 + 0.3) / 2)
    k = plastic["textures"]["reflectance"]
    off, w, h = (int(x) for x in s.tex_info[k][:3])
    assert (w, h) == (8, 8)
    np.testing.assert_allclose(plastic["diffuse_reflectance"], s.tex_data[off:off + 64].mean(0), rtol=1e-5)
    from engine.photon.bsdf import non_lambertian
    assert non_lambertian(s)[-1] == M.TEXTURED
    plain = scene_from_dict(glossy_scene({"type": "roughconductor", "alpha": 0.2}), "plain", "test")
    assert M.TEXTURED not in non_lambertian(plain)


@pytest.mark.parametrize("bsdf, match", [
    ({"type": "principled", "spec_trans": checker(0.2, 0.8)}, "parameter 'spec_trans' is a non-constant texture"),
    ({"type": "roughconductor", "eta": checker(0.2, 0.8)}, "parameter 'eta' is a non-constant texture"),
    ({"type": "roughconductor", "specular_reflectance": {"type": "mesh_attribute", "name": "vertex_color"}},
     "MeshAttribute .*as the specular_reflectance of BSDF RoughConductor"),
])
def test_unsupported_textures_are_refused_in_one_line(bsdf, match):
    with pytest.raises(SceneError, match=match) as e:
        scene_from_dict(glossy_scene(bsdf), "t", "test")
    assert "\n" not in str(e.value) and "in test" in str(e.value)


def test_textured_parameters_on_an_analytic_shape_are_refused():
    d = glossy_scene({"type": "diffuse"})
    d["ball"]["bsdf"] = CASES["roughconductor-alpha"]()
    with pytest.raises(SceneError, match="analytic shapes"):
        scene_from_dict(d, "t", "test")


def test_written_back_scene_renders_as_the_original():
    """converted_dict (--as-converted references) writes each textured parameter back: Mitsuba
    renders it as the scene as written."""
    from reference.mitsuba import converted_dict, render, to_mitsuba_transforms
    mi = set_variant("scalar_rgb")
    d = direct_scene(FLOOR(), ball=False)
    s = scene_from_dict(d, "back", "test")
    back = converted_dict(s)
    back["sensor"]["to_world"] = mi.ScalarTransform4f(back["sensor"]["to_world"])
    back["integrator"] = d["integrator"]
    to_mitsuba_transforms(mi, back)
    mats = [v for v in back.values() if isinstance(v, dict) and v.get("type") == "blendbsdf"]
    assert len(mats) == 1 and mats[0]["weight"]["type"] == "checkerboard"
    assert mats[0]["bsdf_1"]["alpha_u"]["type"] == "checkerboard"
    assert mats[0]["bsdf_0"]["diffuse_reflectance"]["type"] == "bitmap"
    a = render(mi.load_dict(d, parallel=False), spp=64, seed=5)[0]
    b = render(mi.load_dict(back, parallel=False), spp=64, seed=5)[0]
    assert relmse(b, a) < 0.01 and abs(mean_ratio(b, a) - 1) < 0.01


def test_scenes_check_names_the_textured_parameters(tmp_path, capsys):
    from harness.cli.scenes import _textured_parameters
    s = scene_from_dict(glossy_scene(FLOOR()), "floor", "test")
    rows = _textured_parameters(s)
    assert len(rows) == 3
    assert any("(blendbsdf): weight (checkerboard)" in r for r in rows)
    assert any("/bsdf_0 (roughplastic): reflectance (bitmap 8x8)" in r for r in rows)
    assert any("/bsdf_1 (roughconductor): alpha_u (checkerboard), alpha_v (checkerboard), "
               "specular_reflectance (bitmap 8x8)" in r for r in rows)


@pytest.mark.parametrize("estimator", ["nee", "final-gather", "sppm", "vcm"])
def test_every_layout_renders_the_uber_image(estimator):
    """Split, multipass and wavefront (the visible points' uv through the layouts' eye kernels,
    the bidirectional vertices' in wavefront) give the uber image: bit for bit, vcm's splats up
    to the order of their float atomics (tests/test_vcm_layouts.py)."""
    from engine.photon import PhotonParams, render_photonmap
    tr = Tracer(scene_from_dict(glossy_scene(FLOOR()), "floor", "test"), "local-stack", "cpu")
    p = dict(photons=8192, radius=0.1, passes=2, spp=2, seed=4, max_depth=DEPTH, estimator=estimator,
             estimator_params={"gather_rays": 2} if estimator == "final-gather" else None)
    ref = render_photonmap(tr, PhotonParams.from_params(p), progress=False)[0]
    assert ref.mean() > 0
    layouts = ["split", "multipass", "wavefront"]
    for lay in layouts:
        img = render_photonmap(tr, PhotonParams.from_params(dict(p, layout=lay)), progress=False)[0]
        if estimator == "vcm":
            np.testing.assert_allclose(img, ref, rtol=1e-5, atol=0, err_msg=lay)
        else:
            np.testing.assert_array_equal(img, ref, err_msg=lay)


def test_each_bitmap_keeps_its_own_raw_flag(tmp_path):
    """Two 8-bit bitmaps of one BSDF, one `raw` and one sRGB-encoded: each is read as Mitsuba
    reads it (checked against its own evaluation at load), not as the other."""
    from engine.scene.textures import convert_param_texture
    mi = set_variant("scalar_rgb")
    img = (np.random.default_rng(1).uniform(0, 1, (4, 4, 3)) * 255).astype(np.uint8)
    mi.Bitmap(img).write(str(tmp_path / "u8.png"))
    b = mi.load_dict({"type": "roughplastic",
                      "diffuse_reflectance": {"type": "bitmap", "filename": str(tmp_path / "u8.png"), "raw": True},
                      "specular_reflectance": {"type": "bitmap", "filename": str(tmp_path / "u8.png")}})
    params = mi.traverse(b)
    raw, _ = convert_param_texture(mi, b, params, "", "diffuse_reflectance", "test", False)
    srgb, _ = convert_param_texture(mi, b, params, "", "specular_reflectance", "test", False)
    np.testing.assert_allclose(raw[0], img / 255.0, atol=1e-6)
    assert (srgb[0] < raw[0] + 1e-6).all() and (srgb[0] < raw[0] - 0.01).any()  # sRGB decoded: darker


@pytest.mark.parametrize("estimator", ["nee", "sppm", "vcm"])
def test_hashgrid_index_gathers_as_kd_cells(estimator):
    """The hash grid's gathers (and vcm's merges) read the visible points' uv as kd-cells' do: the
    same image up to the order of the float sums (measured 2e-7)."""
    from engine.photon import PhotonParams, render_photonmap
    tr = Tracer(scene_from_dict(glossy_scene(FLOOR()), "floor", "test"), "local-stack", "cpu")
    p = dict(photons=20_000, radius=0.1, spp=2, seed=4, max_depth=DEPTH, estimator=estimator)
    a = render_photonmap(tr, PhotonParams.from_params(p), progress=False)[0]
    b = render_photonmap(tr, PhotonParams.from_params(dict(p, photon_index="hashgrid")), progress=False)[0]
    assert a.mean() > 0
    np.testing.assert_allclose(b, a, rtol=1e-5, atol=1e-7 * float(a.max()))
