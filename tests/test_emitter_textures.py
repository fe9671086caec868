"""Textured emitters (engine/scene/emission_texture.py) in every renderer: area lights whose
radiance is a bitmap or a checkerboard, and Mitsuba's `projector`.

Scenes (32x32, box filter): tests/test_lights.py's diffuse floor, back wall and ball, lit by
  area-bitmap     a tilted rectangular lamp (a mesh with uvs) of a 6x4 bitmap radiance (bilinear,
                  a dark band on its left third);
  area-checker    the same lamp with a checkerboard radiance (to_uv: 3 x 2 cells);
  projector       a projector of the 6x4 bitmap (fov 50 about the y axis: the x fov follows the
                  texture's aspect 6/4), scale 3, looking down at the floor and the ball;
  projector-rgb   a projector of a constant irradiance (fov 40).
Each has a changed twin: the bitmap mirrored, the checkerboard's colours swapped, the constant
projector's fov 55.
Tolerances, as tests/test_lights.py states its own: the direct-light renderer against Mitsuba's
`direct` pixel by pixel (area lights 256 spp each, projectors 64, a delta light: only the pixel
samples differ): relMSE below 0.002, and the same comparison against the changed twin at least
ten times as far off; the photon estimators (nee, direct-vis) and the bidirectional vcm and bdpt against
Mitsuba's path tracer (max_depth 4, 1024 spp) in the mean within 2%, and closer to it pixel by
pixel than the changed twin's path-traced image is (relMSE at most a tenth of the twin's).
Measured (CPU): direct relMSE 0.00003-0.00035 (the twins 0.028-0.31); photon mean ratios
0.996-1.002, relMSE 0.00003-0.0015 (the twins' 0.030-0.32).
Also: the emitted photons carry the lights' power (integrated on a fine grid: within 1%,
measured 0.5%; a projector's photons all inside its frustum); converted_dict writes both back
(Mitsuba renders the written scene as the original, relMSE below 0.002); the scene cache keeps
them; a scene without them has no emitter-texture arrays and its kernels see both flags off,
and with both flags forced on (every triangle's texture -1, no projector) the direct-light
renderer and the photon estimators give the same images bit for bit (the code before this
change rendered the same images bit for bit too: direct, nee, direct-vis, final-gather, sppm
and vcm on two such scenes, compared once on the CPU); what stays unsupported is refused in
one line.
"""
import numpy as np
import pytest
import warp as wp

from engine.direct import render_direct
from engine.errors import SceneError
from engine.mitsuba_util import set_variant
from engine.photon import PhotonParams, render_photonmap
from engine.scene import scene_from_dict
from engine.tracer import Tracer
from harness.report.metrics import mean_ratio, relmse
from reference.mitsuba import converted_dict, render, to_mitsuba_transforms

RES = 32
KINDS = ("area-bitmap", "area-checker", "projector", "projector-rgb")


def rgb(*v):
    return {"type": "rgb", "value": list(v)}


@pytest.fixture(scope="module")
def bitmaps(tmp_path_factory):
    """(the 6x4 radiance bitmap, its mirror image) as PFM paths."""
    mi = set_variant("scalar_rgb")
    rng = np.random.default_rng(3)
    tex = rng.uniform(0.2, 1.0, (4, 6, 3)).astype(np.float32)
    tex[:, :2] *= 0.1
    folder = tmp_path_factory.mktemp("emitter-textures")
    paths = []
    for name, t in (("radiance", tex), ("mirrored", tex[:, ::-1])):
        # PFM, not EXR: Mitsuba's EXR reader (IlmThread) can deadlock in a busy process (seen
        # after a vectorised reference render in the same process; reference/mitsuba.py too)
        mi.Bitmap(np.ascontiguousarray(t)).write(str(folder / f"{name}.pfm"))
        paths.append(str(folder / f"{name}.pfm"))
    return paths


def light(kind: str, bitmaps, changed: bool = False) -> dict:
    mi = set_variant("scalar_rgb")
    T = mi.ScalarTransform4f
    bitmap = {"type": "bitmap", "filename": bitmaps[1 if changed else 0]}
    if kind.startswith("area"):
        c0, c1 = rgb(1.0, 0.7, 0.3), rgb(0.1, 0.3, 1.0)  # (Mitsuba: a checkerboard's colours are reflectances)
        radiance = bitmap if kind == "area-bitmap" else {
            "type": "checkerboard", "color0": c1 if changed else c0, "color1": c0 if changed else c1,
            "to_uv": mi.ScalarTransform4f().scale([1.5, 1.0, 1.0])}
        return {"type": "rectangle", "emitter": {"type": "area", "radiance": radiance},
                "to_world": T().translate([0.2, 0.9, -0.2]).rotate([1, 0, 0], 70).scale([0.8, 0.5, 1]),
                "bsdf": {"type": "diffuse", "reflectance": rgb(0.0, 0.0, 0.0)}}
    to_world = T().look_at([0.8, 1.5, 1.5], [0.0, -0.8, -0.5], [0, 1, 0])
    if kind == "projector":
        return {"type": "projector", "irradiance": bitmap, "fov": 50, "fov_axis": "y", "scale": 3.0,
                "to_world": to_world}
    return {"type": "projector", "irradiance": rgb(0.6, 0.5, 0.3), "fov": 55 if changed else 40, "to_world": to_world}


def scene_dict(kind: str, bitmaps, integrator: dict, changed: bool = False) -> dict:
    mi = set_variant("scalar_rgb")
    T = mi.ScalarTransform4f
    return {"type": "scene", "integrator": integrator,
            "sensor": {"type": "perspective", "fov": 45,
                       "to_world": T().look_at([0, 1.0, 3.5], [0, -0.4, 0], [0, 1, 0]),
                       "film": {"type": "hdrfilm", "width": RES, "height": RES, "rfilter": {"type": "box"}}},
            "floor": {"type": "rectangle", "to_world": T().translate([0, -1, 0]).rotate([1, 0, 0], -90).scale(2),
                      "bsdf": {"type": "diffuse", "reflectance": rgb(0.6, 0.6, 0.6)}},
            "wall": {"type": "rectangle", "to_world": T().translate([0, 0, -1.5]).scale(2),
                     "bsdf": {"type": "diffuse", "reflectance": rgb(0.5, 0.6, 0.4)}},
            "ball": {"type": "sphere", "center": [-0.4, -0.6, 0.2], "radius": 0.4,
                     "bsdf": {"type": "diffuse", "reflectance": rgb(0.7, 0.3, 0.3)}},
            "light": light(kind, bitmaps, changed)}


def mitsuba(d: dict, spp: int, seed: int = 0) -> np.ndarray:
    mi = set_variant("scalar_rgb")
    return render(mi.load_dict(d, parallel=False), spp=spp, seed=seed)[0]


@pytest.mark.parametrize("kind", KINDS)
def test_direct_light_matches_mitsuba_direct(kind, bitmaps):
    spp = 256 if kind.startswith("area") else 64
    d = scene_dict(kind, bitmaps, {"type": "direct"})
    s = scene_from_dict(d, kind, "test")
    assert (s.tri_emit_tex is not None) == kind.startswith("area") and (s.point_tex is not None) != kind.startswith(
        "area")
    ours, _ = render_direct(Tracer(s, "local-stack", "cpu"), spp=spp, seed=1)
    ref = mitsuba(d, spp, 3)
    other = mitsuba(scene_dict(kind, bitmaps, {"type": "direct"}, changed=True), spp, 3)
    e, e_other = relmse(ours, ref), relmse(other, ref)
    print(f"{kind}: relMSE {e:.5f} (changed light: {e_other:.5f}), mean ratio {mean_ratio(ours, ref):.4f}")
    assert e < 0.002 and e_other > 10 * e


@pytest.fixture(scope="module")
def path_refs(bitmaps):
    """Mitsuba's path-traced images (max_depth 4, 1024 spp) of each scene and of its changed twin, rendered once."""
    cache = {}

    def get(kind: str, changed: bool = False) -> np.ndarray:
        if (kind, changed) not in cache:
            d = scene_dict(kind, bitmaps, {"type": "path", "max_depth": 4}, changed)
            cache[kind, changed] = mitsuba(d, 1024, 2)
        return cache[kind, changed]
    return get


@pytest.mark.parametrize("estimator", ["nee", "direct-vis", "vcm", "bdpt"])
@pytest.mark.parametrize("kind", KINDS)
def test_photon_estimators_match_mitsuba(kind, estimator, bitmaps, path_refs):
    d = scene_dict(kind, bitmaps, {"type": "path", "max_depth": 4})
    tr = Tracer(scene_from_dict(d, kind, "test"), "local-stack", "cpu")
    kw = dict(photons=500_000, radius=0.05, spp=16, seed=1, max_depth=4, estimator=estimator)
    img = render_photonmap(tr, PhotonParams.from_params(kw), progress=False)[0]
    ref, other = path_refs(kind), path_refs(kind, True)
    mr, e, e_other = mean_ratio(img, ref), relmse(img, ref), relmse(other, ref)
    print(f"{kind} {estimator}: mean ratio {mr:.4f}, relMSE {e:.5f} (changed light: {e_other:.5f})")
    assert np.isfinite(img).all() and abs(mr - 1) < 0.02 and e <= 0.1 * e_other


@pytest.mark.parametrize("kind", KINDS)
def test_converted_scene_writes_the_emitter_back(kind, bitmaps):
    mi = set_variant("scalar_rgb")
    d = scene_dict(kind, bitmaps, {"type": "direct"})
    back = converted_dict(scene_from_dict(d, kind, "test"))
    back["integrator"] = {"type": "direct"}
    back["sensor"]["to_world"] = mi.ScalarTransform4f(back["sensor"]["to_world"])
    to_mitsuba_transforms(mi, back)
    want = "projector" if kind.startswith("projector") else "area"
    assert any(isinstance(v, dict) and (v.get("type") == want or v.get("emitter", {}).get("type") == want)
               for v in back.values())
    spp = 256 if kind.startswith("area") else 64
    assert relmse(mitsuba(back, spp, 3), mitsuba(d, spp, 3)) < 0.002


@pytest.mark.parametrize("kind", ["area-bitmap", "projector"])
def test_textured_emitters_survive_the_scene_cache(kind, bitmaps, tmp_path):
    from engine.scene.record import Scene
    s = scene_from_dict(scene_dict(kind, bitmaps, {"type": "direct"}), kind, "test")
    s.save(tmp_path / "s.npz")
    t = Scene.load(tmp_path / "s.npz")
    for name in ("tri_emit_tex", "point_tex", "proj_tan", "tri_emission", "tex_data", "spot_frame"):
        a, b = getattr(s, name), getattr(t, name)
        assert (a is None) == (b is None) and (a is None or np.array_equal(a, b)), name
    assert s.content_hash() == t.content_hash()


def _texture(s, k: int):
    """Texture k of a converted scene as the converter's tuple (texels (H,W,3), wrap, filter, to_uv)."""
    off, w, h, wrap, filt = (int(x) for x in s.tex_info[k])
    n = 2 if filt == 2 else w * h
    to_uv = np.eye(3)
    to_uv[:2] = s.tex_to_uv[k]
    return s.tex_data[off:off + n].reshape(h, w, 3), wrap, filt, to_uv


@pytest.mark.parametrize("kind", KINDS)
def test_photons_carry_the_textured_lights_power(kind, bitmaps, monkeypatch):
    """The emitted photons' powers sum to the light's power, integrated here on a fine grid (an area
    light: pi A L over each triangle; a projector: pi scale A T over its film), within 1% (2^16
    photons, coherent); a projector's photons all leave through its frustum."""
    from engine.photon.bsdf import upload_surfaces
    from engine.photon.emission import emit_photons, upload_lights
    from engine.photon.record import PhotonBlock
    from engine.scene import emission_texture
    from engine.scene.textures import lookup
    s = scene_from_dict(scene_dict(kind, bitmaps, {"type": "direct"}), kind, "test")
    if kind.startswith("area"):
        monkeypatch.setattr(emission_texture, "MEAN_GRID", 96)
        sel = np.flatnonzero(s.tri_emit_tex >= 0)
        mean = emission_texture.triangle_means(_texture(s, int(s.tri_emit_tex[sel[0]])), s.tri_uv[sel])
        area = 0.5 * np.linalg.norm(np.cross(s.v1[sel] - s.v0[sel], s.v2[sel] - s.v0[sel]), axis=1)
        want = (np.pi * area[:, None] * mean).sum(0)
    else:
        g = (np.arange(512) + 0.5) / 512
        uv = np.stack(np.meshgrid(g, g, indexing="ij"), -1).reshape(-1, 2)
        tex = _texture(s, int(s.point_tex[0]))
        tx, ty = (float(x) for x in s.proj_tan[0])
        want = s.point_intensity[0] * 4 * tx * ty * lookup(tex[0], uv, tex[1], tex[2], tex[3]).mean(0)
    t = Tracer(s, "local-stack", "cpu")
    n = 1 << 16
    blk = PhotonBlock(n, "cpu")
    wp.launch(emit_photons, n, device="cpu", inputs=[
        upload_lights(s, "cpu"), t.accel, upload_surfaces(s, "cpu"), 0, 1, wp.uint32(0), 2, 1, 0.05, 1.0 / n,
        blk.pos, blk.dir, blk.power, blk.prim, blk.flags, blk.id])
    rec = blk.numpy(n)
    got = rec["power"].astype(np.float64).sum(0)
    print(f"{kind}: photon power {got} / integrated {want}")
    np.testing.assert_allclose(got, want, rtol=0.01)
    if not kind.startswith("area"):
        local = rec["dir"].astype(np.float64) @ s.spot_frame[0].astype(np.float64)
        assert (local[:, 2] > 0).all()
        assert (np.abs(local[:, 0] / local[:, 2]) <= tx * (1 + 1e-5)).all()
        assert (np.abs(local[:, 1] / local[:, 2]) <= ty * (1 + 1e-5)).all()


# -- scenes without textured emitters ------------------------------------------------------------
def plain_dict(light_kind: str) -> dict:
    """tests/test_lights.py's scene with a constant rectangular lamp and a spot (or a point) light."""
    mi = set_variant("scalar_rgb")
    T = mi.ScalarTransform4f
    d = scene_dict("area-bitmap", ["unused", "unused"], {"type": "path", "max_depth": 4})
    d["light"]["emitter"] = {"type": "area", "radiance": rgb(4.0, 3.0, 2.0)}
    d["lamp"] = ({"type": "spot", "intensity": rgb(20.0, 18.0, 15.0), "cutoff_angle": 25.0, "beam_width": 15.0,
                  "to_world": T().look_at([0.8, 1.5, 1.0], [0.0, -1.0, 0.0], [0, 1, 0])} if light_kind == "spot" else
                 {"type": "point", "position": [-0.8, 0.6, 0.8], "intensity": rgb(2.0, 2.0, 2.0)})
    return d


def _renders(tr, estimators) -> list:
    imgs = [render_direct(tr, spp=4, seed=1)[0]]
    for est in estimators:
        kw = dict(photons=50_000, radius=0.1, spp=2, seed=1, max_depth=4, estimator=est)
        imgs.append(render_photonmap(tr, PhotonParams.from_params(kw), progress=False)[0])
    return imgs


@pytest.mark.parametrize("light_kind", ["spot", "point"])
def test_scene_without_textured_emitters_is_unchanged_bit_for_bit(light_kind, monkeypatch):
    """No emitter-texture arrays and both flags off; forcing the flags on (every triangle's texture
    -1, every point light no projector) leaves the images bit for bit as they are."""
    import engine.direct
    import engine.photon.bsdf
    from engine.scene import emission_texture as et_mod
    s = scene_from_dict(plain_dict(light_kind), light_kind, "test")
    assert s.tri_emit_tex is None and s.point_tex is None and s.proj_tan is None
    et = et_mod.upload_emitter_textures(s, "cpu")
    assert et.has_tri == 0 and et.has_proj == 0
    assert (s.spot_frame is not None) == (light_kind == "spot")
    tr = Tracer(s, "local-stack", "cpu")
    estimators = ["nee", "direct-vis"] + (["vcm"] if light_kind == "point" else [])
    before = _renders(tr, estimators)
    real = et_mod.upload_emitter_textures

    def forced(scene, device):
        t = real(scene, device)
        t.has_tri, t.has_proj = 1, 1
        t.tri_tex = wp.array(np.full(scene.num_triangles, -1, np.int32), dtype=wp.int32, device=device)
        t.point_tex = wp.array(np.full(max(1, len(scene.point_pos)), -1, np.int32), dtype=wp.int32, device=device)
        t.proj_tan = wp.zeros(max(1, len(scene.point_pos)), dtype=wp.vec2, device=device)
        return t
    for mod in (engine.direct, engine.photon.bsdf):  # (the bidirectional lights share Surfaces' textures)
        monkeypatch.setattr(mod, "upload_emitter_textures", forced)
    assert engine.direct.upload_shading(s, "cpu").et.has_proj == 1
    after = _renders(tr, estimators)
    for name, a, b in zip(["direct"] + estimators, before, after):
        assert a.tobytes() == b.tobytes(), name


# -- refusals ---------------------------------------------------------------------------------------
def _refused(d: dict, match: str):
    with pytest.raises(SceneError, match=match) as e:
        scene_from_dict(d, "refused", "test")
    assert "\n" not in str(e.value)
    return str(e.value)


def test_unsupported_textured_emitters_are_refused_in_one_line(bitmaps):
    mi = set_variant("scalar_rgb")
    d = scene_dict("area-bitmap", bitmaps, {"type": "direct"})
    d["light"] = {"type": "sphere", "center": [0, 0.8, 0], "radius": 0.2,
                  "emitter": {"type": "area", "radiance": {"type": "bitmap", "filename": bitmaps[0]}}}
    _refused(d, "meshes with texture coordinates only")
    d["light"] = {"type": "cube", "to_world": mi.ScalarTransform4f().translate([0, 0.8, 0]).scale(0.1),
                  "emitter": {"type": "area", "radiance": {"type": "mesh_attribute", "name": "vertex_color"}}}
    _refused(d, "unsupported plugin: texture .* as the radiance of emitter")
    d = scene_dict("projector", bitmaps, {"type": "direct"})
    d["light"]["to_world"] = mi.ScalarTransform4f().scale(2.0)
    _refused(d, "rigid to_world")
    d = scene_dict("area-checker", bitmaps, {"type": "direct"})
    d["light"]["emitter"]["radiance"]["color0"] = {"type": "bitmap", "filename": bitmaps[0]}
    _refused(d, "only constant colours are supported there")
