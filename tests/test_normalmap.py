"""Mitsuba's `normalmap` and `bumpmap` BSDF wrappers (engine/scene/normals.py): the converter
makes the nested BSDF the material and gives the shape's triangles the map, whose perturbed
normal every renderer shades with.

Scene (32x32, box filter): a uv sphere mesh (vertex normals and uvs) over a uv-mapped floor
(uvs 0..2, so the map repeats), both under one normal map (a 16x16 8-bit PNG of tilted
normals, `raw`) or one bump map (a 10x12 float PFM of heights under a rotated, scaled to_uv),
lit by a point light and a rectangular area light. Checks and tolerances:
- the shading normal at Mitsuba's own hits equals the perturbed normal that Mitsuba's plugin
  evaluates with (recovered from the diffuse nested BSDF's pdf at five directions) to 2e-4,
  and the helpers for what the kernels leave out (map_flip, map_weight) reproduce the
  plugin's eval with its default flags at random directions to 1e-4;
- direct light, pixel by pixel against Mitsuba's `direct` integrator with use_shadowing_function
  and flip_invalid_normals false (which the kernels do not reproduce): relMSE below 0.01 and
  mean within 2% (64 spp each), while the same scene without the map is at least 3 times as
  far off; with Mitsuba's default flags the difference is measured and printed;
- one photon estimator (nee) against Mitsuba's path tracer (max_depth 4): mean over the
  mapped pixels within 3%;
- a scene without maps carries none (the kernels' fast path), and a map on one shape leaves
  the other shapes' shading normals unchanged bit for bit; refusals are one line.
"""
import numpy as np
import pytest
import warp as wp

from engine.errors import SceneError
from engine.mitsuba_util import set_variant
from engine.scene import scene_from_dict
from engine.scene.builtin import write_ply
from engine.scene.normals import Normals, map_flip, map_weight, shading_normal, surface_normals, upload_normals

RES = 32


def _mi():
    return set_variant("scalar_rgb")


def uv_sphere(n_phi=16, n_theta=10, r=0.6, c=(0.0, -0.4, 0.0)):
    """(vertices, faces, uvs, normals) of a lat-long sphere: u = phi / 2 pi, v = theta / pi,
    the seam and poles duplicated (one triangle per segment at each pole, none degenerate)."""
    verts, uvs, faces = [], [], []
    for j in range(n_theta + 1):
        for i in range(n_phi + 1):
            th, ph = np.pi * j / n_theta, 2 * np.pi * i / n_phi
            if j in (0, n_theta):
                ph = 2 * np.pi * (i + 0.5) / n_phi  # a pole vertex per segment
            verts.append([np.sin(th) * np.cos(ph), np.cos(th), np.sin(th) * np.sin(ph)])
            uvs.append([i / n_phi, j / n_theta])
    row = n_phi + 1
    for j in range(n_theta):
        for i in range(n_phi):
            a, b, c2, d = j * row + i, j * row + i + 1, (j + 1) * row + i, (j + 1) * row + i + 1
            if j > 0:
                faces.append([a, b, c2])
            if j < n_theta - 1:
                faces.append([b, d, c2])
    v = np.array(verts)
    return v * r + np.array(c), np.array(faces), np.array(uvs), v


@pytest.fixture(scope="module")
def assets(tmp_path_factory):
    mi = _mi()
    d = tmp_path_factory.mktemp("normalmap")
    v, f, uv, n = uv_sphere()
    write_ply(d / "ball.ply", v, f, uv, n)
    fv = np.array([[-2, -1, -2], [2, -1, -2], [2, -1, 2], [-2, -1, 2]], float)
    write_ply(d / "floor.ply", fv, np.array([[0, 2, 1], [0, 3, 2]]), np.array([[0, 0], [2, 0], [2, 2], [0, 2]], float))
    write_ply(d / "floor-nouv.ply", fv, np.array([[0, 2, 1], [0, 3, 2]]))
    y, x = np.mgrid[0:16, 0:16] + 0.5
    m = np.stack([0.45 * np.sin(2 * np.pi * x / 8), 0.35 * np.cos(2 * np.pi * y / 16 + 0.5 * x / 16), np.ones_like(x)],
                 -1)
    m /= np.linalg.norm(m, axis=-1, keepdims=True)
    mi.Bitmap(np.round((m * 0.5 + 0.5) * 255).astype(np.uint8), pixel_format=mi.Bitmap.PixelFormat.RGB).write(
        str(d / "normals.png"))
    y, x = np.mgrid[0:10, 0:12] + 0.5
    h = (0.5 + 0.5 * np.sin(2 * np.pi * x / 12) * np.cos(2 * np.pi * y / 10)).astype(np.float32)
    mi.Bitmap(h[..., None]).write(str(d / "heights.pfm"))
    return d


def wrapped(assets, kind: str, flags: bool | None = None, inner=None) -> dict:
    """A diffuse (or `inner`) BSDF under the normal map ("normalmap") or bump map ("bumpmap");
    flags: Mitsuba's use_shadowing_function / flip_invalid_normals (None: the defaults)."""
    mi = _mi()
    inner = inner or {"type": "diffuse", "reflectance": {"type": "rgb", "value": [0.6, 0.5, 0.4]}}
    if kind == "none":
        return inner
    if kind == "normalmap":
        b = {"type": "normalmap", "normalmap": {"type": "bitmap", "filename": str(assets / "normals.png"), "raw": True},
             "bsdf": inner}
    else:
        b = {"type": "bumpmap", "scale": 0.25, "bsdf": inner,
             "tex": {"type": "bitmap", "filename": str(assets / "heights.pfm"), "raw": True,
                     "to_uv": mi.ScalarTransform4f().rotate([0, 0, 1], 25).scale([1.5, 1.0, 1.0])}}
    if flags is not None:
        b["use_shadowing_function"] = b["flip_invalid_normals"] = flags
    return b


def scene_dict(assets, kind: str, flags: bool | None = None, integrator=None, flip=False, floor_map=True) -> dict:
    mi = _mi()
    T = mi.ScalarTransform4f
    b = wrapped(assets, kind, flags)
    d = {"type": "scene",
         "sensor": {"type": "perspective", "fov": 45, "to_world": T().look_at([0, 1.4, 3.4], [0, -0.6, 0], [0, 1, 0]),
                    "film": {"type": "hdrfilm", "width": RES, "height": RES, "rfilter": {"type": "box"}}},
         "mat": dict(b, id="mat"),
         "ball": {"type": "ply", "filename": str(assets / "ball.ply"), "flip_normals": flip,
                  "bsdf": {"type": "ref", "id": "mat"}},
         "floor": {"type": "ply", "filename": str(assets / "floor.ply"),
                   "bsdf": {"type": "ref", "id": "mat"} if floor_map else wrapped(assets, "none")},
         "lamp": {"type": "rectangle", "to_world": T().translate([0.3, 3, 0.5]).rotate([1, 0, 0], 90).scale(0.5),
                  "emitter": {"type": "area", "radiance": {"type": "rgb", "value": [8.0, 8.0, 8.0]}}},
         "point": {"type": "point", "position": [1.5, 2.5, 1.8],
                   "intensity": {"type": "rgb", "value": [6.0, 6.0, 6.0]}}}
    if integrator is not None:
        d["integrator"] = integrator
    return d


def mitsuba_image(d, spp, seed=0):
    from reference.mitsuba import render
    mi = _mi()
    return render(mi.load_dict(d, parallel=False), spp=spp, seed=seed)[0]


# -- the frame ------------------------------------------------------------------------------------
@wp.kernel
def _eval(nm: Normals, v0: wp.array(dtype=wp.vec3), v1: wp.array(dtype=wp.vec3), v2: wp.array(dtype=wp.vec3),
          prim: wp.array(dtype=wp.int32), p: wp.array(dtype=wp.vec3), wi: wp.array(dtype=wp.vec3),
          wo: wp.array(dtype=wp.vec3), n_out: wp.array(dtype=wp.vec3), n0_out: wp.array(dtype=wp.vec3),
          nf_out: wp.array(dtype=wp.vec3), w_out: wp.array(dtype=float)):
    i = wp.tid()
    k = prim[i]
    a = v0[k]
    b = v1[k]
    c = v2[k]
    ng = wp.normalize(wp.cross(b - a, c - a))
    n_out[i] = shading_normal(nm, k, a, b, c, p[i], ng)
    n0, n = surface_normals(nm, k, a, b, c, p[i], ng)
    n0_out[i] = n0
    nf = map_flip(nm, k, n0, n, wi[i])
    nf_out[i] = nf
    w_out[i] = map_weight(nm, k, n0, nf, wo[i])


def device_eval(s, prim, p, wi=None, wo=None):
    """(shading_normal, n0, map_flip(wi), map_weight(wo)) on the CPU at points p of triangles prim."""
    dev = "cpu"
    n = len(prim)
    wi = np.tile([0.0, 0.0, 1.0], (n, 1)) if wi is None else wi
    wo = np.tile([0.0, 0.0, 1.0], (n, 1)) if wo is None else wo
    v3 = lambda a: wp.array(np.ascontiguousarray(a, np.float32), dtype=wp.vec3, device=dev)  # noqa: E731
    outs = [wp.zeros(n, dtype=wp.vec3, device=dev) for _ in range(3)] + [wp.zeros(n, dtype=float, device=dev)]
    wp.launch(_eval, n, inputs=[upload_normals(s, dev), v3(s.v0), v3(s.v1), v3(s.v2),
                                wp.array(np.asarray(prim, np.int32), dtype=wp.int32, device=dev), v3(p), v3(wi), v3(wo),
                                *outs], device=dev)
    return [o.numpy() for o in outs]


def mitsuba_hits(s, d, n=160, seed=1):
    """Mitsuba's surface interactions at n points inside the scene's triangles (rays along the
    face normal, from outside), with our index of each hit triangle."""
    mi = _mi()
    ms = mi.load_dict(d, parallel=False, optimize=False)  # shapes kept apart, as the converter keeps them
    rng = np.random.default_rng(seed)
    first = {name: int(np.flatnonzero(s.tri_shape == s.shape_names.index(name))[0]) for name in ("ball", "floor")}
    cand = np.flatnonzero(np.isin(s.tri_shape, [s.shape_names.index("ball"), s.shape_names.index("floor")]))
    ks = rng.choice(cand, n)
    w = rng.uniform(0.15, 0.4, (n, 2))
    p = s.v0[ks] * (1 - w[:, :1] - w[:, 1:]) + s.v1[ks] * w[:, :1] + s.v2[ks] * w[:, 1:]
    ng = np.cross(s.v1[ks] - s.v0[ks], s.v2[ks] - s.v0[ks])
    ng /= np.linalg.norm(ng, axis=1, keepdims=True)
    out = []
    for i in range(n):
        si = ms.ray_intersect(mi.Ray3f((p[i] + 0.05 * ng[i]).tolist(), (-ng[i]).tolist()))
        if not si.is_valid():
            continue
        ours = first[si.shape.id()] + int(si.prim_index)
        out.append((si, ours))
    return ms, out


@pytest.mark.parametrize("kind,flip", [("normalmap", False), ("normalmap", True), ("bumpmap", False),
                                       ("bumpmap", True)])
def test_shading_normal_is_mitsubas_perturbed_normal(assets, kind, flip):
    """At Mitsuba's own hits (ball: vertex normals, uvs round it; floor: uvs 0..2, repeat), our
    shading normal is the normal Mitsuba's plugin shades with: from the nested diffuse BSDF's
    pdf, cos(wo, n) / pi, at five directions around the unperturbed normal."""
    mi = _mi()
    d = scene_dict(assets, kind, flip=flip)
    s = scene_from_dict(d, "nm", "test")
    lamp = s.tri_shape == s.shape_names.index("lamp")
    assert (s.tri_map[~lamp] == 0).all() and (s.tri_map[lamp] == -1).all()
    ms, hits = mitsuba_hits(s, d)
    assert len(hits) > 120
    dirs = np.array([[0, 0, 1], [0.5, 0, 0.866], [0, 0.5, 0.866], [-0.5, 0, 0.866], [0, -0.5, 0.866]])
    ctx = mi.BSDFContext()
    want, tilt = [], []
    for si, _ in hits:
        si.wi = mi.Vector3f(0, 0, 1)
        pdf = np.array([float(si.bsdf().pdf(ctx, si, mi.Vector3f(*x))) for x in dirs]) * np.pi
        nl = np.linalg.lstsq(dirs, pdf, rcond=None)[0]
        want.append(np.array(si.sh_frame.to_world(mi.Vector3f(*nl))))
        tilt.append(np.degrees(np.arccos(np.clip(nl[2] / np.linalg.norm(nl), -1, 1))))
    want = np.array(want)
    prims = np.array([k for _, k in hits])
    p = np.array([np.array(si.p) for si, _ in hits])
    n, n0, _, _ = device_eval(s, prims, p)
    np.testing.assert_allclose(n0, np.array([np.array(si.sh_frame.n) for si, _ in hits]), atol=2e-4)
    err = np.abs(n - want).max()
    print(f"{kind} (flip_normals {flip}): max |n - Mitsuba's| {err:.2e} over {len(hits)} hits, tilts up to "
          f"{max(tilt):.1f} deg (median {np.median(tilt):.1f})")
    assert err < 2e-4
    assert np.median(tilt) > 3  # the maps do tilt


@pytest.mark.parametrize("kind", ["normalmap", "bumpmap"])
def test_flip_and_shadowing_helpers_reproduce_the_plugin(assets, kind):
    """map_flip and map_weight (what the kernels leave out) with the shading normal reproduce
    Mitsuba's eval of the wrapped diffuse BSDF with its default flags at random directions,
    grazing ones included (where the flip and the terminator act)."""
    mi = _mi()
    d = scene_dict(assets, kind)
    s = scene_from_dict(d, "nm", "test")
    assert (s.map_info[:, 6:] == 1).all()  # Mitsuba's defaults, found by the probe
    ms, hits = mitsuba_hits(s, d, n=100, seed=2)
    rng = np.random.default_rng(3)
    ctx = mi.BSDFContext()
    rows = []
    for si, k in hits:
        for _ in range(4):
            wl = rng.normal(size=(2, 3))
            wl[:, 2] = np.abs(wl[:, 2]) * rng.choice([0.05, 1.0], 2)  # some grazing
            wl /= np.linalg.norm(wl, axis=1, keepdims=True)
            si.wi = mi.Vector3f(*wl[0])
            val = float(np.array(si.bsdf().eval(ctx, si, mi.Vector3f(*wl[1])))[0])
            world = [np.array(si.sh_frame.to_world(mi.Vector3f(*x))) for x in wl]
            rows.append((k, np.array(si.p), world[0], world[1], val))
    prims = np.array([r[0] for r in rows])
    n, n0, nf, w = device_eval(s, prims, np.array([r[1] for r in rows]), np.array([r[2] for r in rows]),
                               np.array([r[3] for r in rows]))
    wi, wo = np.array([r[2] for r in rows]), np.array([r[3] for r in rows])
    ci, co = (wi * nf).sum(1), (wo * nf).sum(1)
    pred = np.where((ci > 0) & (co > 0), 0.6 / np.pi * co * w, 0.0)
    got = np.array([r[4] for r in rows])
    edge = (np.abs(ci) < 1e-4) | (np.abs(co) < 1e-4) | (np.abs((wo * n0).sum(1)) < 1e-4)
    bad = (np.abs(pred - got) > 1e-4) & ~edge
    flipped = float((np.abs(nf - n).max(1) > 1e-6).mean())
    shadowed = float(((w < 0.999) & (w > 0)).mean())
    print(f"{kind}: {len(rows)} directions, {bad.sum()} off, flipped {flipped:.1%}, shadowing term < 0.999 "
          f"{shadowed:.1%}, max |pred - Mitsuba| {np.abs(pred - got)[~edge].max():.2e}")
    assert bad.sum() == 0
    assert flipped > 0.02 and shadowed > 0.1  # both do act here


def test_scene_without_maps_is_unchanged_bit_for_bit(assets):
    """No map: no map arrays (has 1 for the ball's vertex normals, the kernels' old path); a map
    on the ball alone leaves the floor's shading normals bit for bit as without it (and with
    no vertex normals anywhere, has stays 0)."""
    d = scene_dict(assets, "none")
    s = scene_from_dict(d, "nm", "test")
    assert s.tri_map is None and s.map_data is None and s.tri_dpdu is None
    assert upload_normals(s, "cpu").has == 1
    d2 = scene_dict(assets, "normalmap")
    d2["floor"]["bsdf"] = wrapped(assets, "none")
    s2 = scene_from_dict(d2, "nm", "test")
    assert upload_normals(s2, "cpu").has == 3
    np.testing.assert_array_equal(s.v0, s2.v0)
    floor = np.flatnonzero(s.tri_shape == s.shape_names.index("floor"))
    ball = np.flatnonzero(s.tri_shape == s.shape_names.index("ball"))
    rng = np.random.default_rng(0)
    prims = np.concatenate([rng.choice(floor, 50), rng.choice(ball, 50)])
    w = rng.uniform(0.1, 0.4, (100, 2))
    p = s.v0[prims] * (1 - w[:, :1] - w[:, 1:]) + s.v1[prims] * w[:, :1] + s.v2[prims] * w[:, 1:]
    a, b = device_eval(s, prims, p)[0], device_eval(s2, prims, p)[0]
    np.testing.assert_array_equal(a[:50], b[:50])
    assert np.abs(a[50:] - b[50:]).max() > 1e-2  # the ball's are perturbed
    flat = {"type": "scene", "sensor": {"type": "perspective"},
            "floor": {"type": "ply", "filename": str(assets / "floor.ply"), "bsdf": wrapped(assets, "none")}}
    assert upload_normals(scene_from_dict(flat, "nm", "test"), "cpu").has == 0


def test_maps_survive_the_scene_cache(assets, tmp_path):
    from engine.scene.record import NEW_ARRAYS, Scene
    s = scene_from_dict(scene_dict(assets, "bumpmap"), "nm", "test")
    s.save(tmp_path / "s.npz")
    t = Scene.load(tmp_path / "s.npz")
    for k in NEW_ARRAYS + ("tri_uv",):
        a, b = getattr(s, k), getattr(t, k)
        assert (a is None) == (b is None), k
        if a is not None:
            np.testing.assert_array_equal(a, b)
    assert t.content_hash() == s.content_hash()


# -- rendering ------------------------------------------------------------------------------------
def _mapped_pixels(tracer):
    prim = tracer.trace_primary()["prim"]
    return prim >= 0


@pytest.mark.parametrize("kind", ["normalmap", "bumpmap"])
def test_direct_light_matches_mitsuba(assets, kind):
    from engine.direct import render_direct
    from engine.tracer import Tracer
    from harness.report.metrics import mean_ratio, relmse
    d = scene_dict(assets, kind, flags=False, integrator={"type": "direct"})
    tr = Tracer(scene_from_dict(d, "nm", "test"), "local-stack", "cpu")
    ours, _ = render_direct(tr, spp=64, seed=2)
    ref = mitsuba_image(d, 64, seed=5)
    flat = mitsuba_image(scene_dict(assets, "none", integrator={"type": "direct"}), 64, seed=5)
    default = mitsuba_image(scene_dict(assets, kind, integrator={"type": "direct"}), 64, seed=5)
    m = _mapped_pixels(tr)
    e, e_flat = relmse(ours[m][None], ref[m][None]), relmse(flat[m][None], ref[m][None])
    e_def = relmse(ours[m][None], default[m][None])
    mr = float(ours[m].mean() / ref[m].mean())
    print(f"direct, {kind}: relMSE {e:.5f} (Mitsuba without the map: {e_flat:.5f}), mean ratio {mr:.4f}, image "
          f"{mean_ratio(ours, ref):.4f}; against Mitsuba's default flags: relMSE {e_def:.5f}, mean ratio "
          f"{float(ours[m].mean() / default[m].mean()):.4f}")
    assert abs(mr - 1) < 0.02 and abs(mean_ratio(ours, ref) - 1) < 0.02
    assert e < 0.01
    assert e_flat > 3 * e


def test_photon_estimator_matches_mitsuba_path_tracer(assets):
    from engine.photon import PhotonParams, render_photonmap
    from engine.tracer import Tracer
    d = scene_dict(assets, "normalmap", flags=False, integrator={"type": "path", "max_depth": 4})
    tr = Tracer(scene_from_dict(d, "nm", "test"), "local-stack", "cpu")
    kw = dict(photons=300_000, radius=0.08, spp=16, seed=1, max_depth=4, estimator="nee")
    img, _ = render_photonmap(tr, PhotonParams.from_params(kw), progress=False)
    ref = mitsuba_image(d, 256, seed=3)
    m = _mapped_pixels(tr)
    mr = float(img[m].mean() / ref[m].mean())
    print(f"nee, normalmap: mean ratio over the mapped pixels {mr:.4f}")
    assert abs(mr - 1) < 0.03


# -- refusals ---------------------------------------------------------------------------------------
def _one_shape(assets, shape: dict) -> dict:
    return {"type": "scene", "sensor": {"type": "perspective"}, "s": shape}


@pytest.mark.parametrize("case,match", [
    ("no-uv", "shape .*'s'.* normal map but the mesh has no texture coordinates"),
    ("analytic", "shape .*'s'.* maps on analytic shapes are not supported"),
    ("emitter", "shape .*'s'.* maps on area lights' shapes are not supported"),
    ("twosided", "twosided around NormalMap"),
    ("texture", "Checkerboard .* as the normal map of BSDF NormalMap"),
    ("nested", "BumpMap .* inside BSDF NormalMap"),
])
def test_refused_cases(assets, case, match):
    nm = wrapped(assets, "normalmap")
    shape = {"type": "ply", "filename": str(assets / "floor.ply"), "bsdf": nm}
    if case == "no-uv":
        shape["filename"] = str(assets / "floor-nouv.ply")
    elif case == "analytic":
        shape = {"type": "sphere", "bsdf": nm}
    elif case == "emitter":
        shape["emitter"] = {"type": "area"}
    elif case == "twosided":
        shape["bsdf"] = {"type": "twosided", "bsdf": nm}
    elif case == "texture":
        nm["normalmap"] = {"type": "checkerboard"}
    elif case == "nested":
        nm["bsdf"] = wrapped(assets, "bumpmap")
    with pytest.raises(SceneError, match=match) as e:
        scene_from_dict(_one_shape(assets, shape), "nm", "test")
    assert "\n" not in str(e.value) and "in test" in str(e.value)
