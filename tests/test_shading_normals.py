"""Shading normals (engine/scene/normals.py): the converter keeps a mesh's vertex normals where
Mitsuba interpolates them, and every renderer shades with them as Mitsuba does.

Scene: a coarse icosphere (80 faces, so facets and smooth shading differ by up to ~20 degrees)
over a floor, lit by a point light and an area light, 32x32. Tolerances:
- direct light, pixel by pixel against Mitsuba's `direct` integrator on the same dict: relMSE
  below 0.01 and mean within 2% (64 spp each; the same comparison with facets on one side
  only is measured in the test and must be far outside it, so the test can fail);
- the photon estimators against Mitsuba's path tracer (max_depth 4), in the mean over the
  sphere's pixels within 3% and in relMSE below the faceted image's.
"""
import numpy as np
import pytest
import warp as wp

from engine.direct import render_direct
from engine.mitsuba_util import set_variant
from engine.photon import PhotonParams, render_photonmap
from engine.scene import scene_from_dict
from engine.scene.builtin import icosphere, write_ply
from engine.scene.normals import Normals, shading_normal, upload_normals
from engine.tracer import Tracer
from harness.report.metrics import mean_ratio, relmse
from reference.mitsuba import render

RES = 32
N_BALL = 80  # the ball's faces, first in the scene


@pytest.fixture(scope="module")
def ball(tmp_path_factory):
    v, f = icosphere(1)
    assert len(f) == N_BALL
    path = tmp_path_factory.mktemp("normals") / "ball.ply"
    write_ply(path, v, f)  # no normals in the file: Mitsuba computes them (face_normals false)
    return path


def scene_dict(ball, face_normals=False, integrator=None, flip=False, lamp=True):
    mi = set_variant("scalar_rgb")
    T = mi.ScalarTransform4f
    d = {"type": "scene",
         "sensor": {"type": "perspective", "fov": 40, "to_world": T().look_at([0, 0.6, 4], [0, -0.2, 0], [0, 1, 0]),
                    "film": {"type": "hdrfilm", "width": RES, "height": RES, "rfilter": {"type": "box"}}},
         "ball": {"type": "ply", "filename": str(ball), "face_normals": face_normals, "flip_normals": flip,
                  "bsdf": {"type": "diffuse", "reflectance": {"type": "rgb", "value": [0.7, 0.6, 0.5]}}},
         "floor": {"type": "rectangle", "to_world": T().translate([0, -1, 0]).rotate([1, 0, 0], -90).scale(3),
                   "bsdf": {"type": "diffuse", "reflectance": {"type": "rgb", "value": [0.5, 0.5, 0.5]}}},
         "lamp": {"type": "rectangle", "to_world": T().translate([0, 3, 0]).rotate([1, 0, 0], 90).scale(0.5),
                  "emitter": {"type": "area", "radiance": {"type": "rgb", "value": [6.0, 6.0, 6.0]}}},
         "point": {"type": "point", "position": [2.0, 2.5, 2.0], "intensity": {"type": "rgb", "value": [8.0, 8.0, 8.0]}}}
    if integrator is not None:
        d["integrator"] = integrator
    if not lamp:
        del d["lamp"]
    return d


def mitsuba_image(d, spp, seed=0):
    mi = set_variant("scalar_rgb")
    return render(mi.load_dict(d, parallel=False), spp=spp, seed=seed)[0]


# -- conversion ----------------------------------------------------------------------------------
@wp.kernel
def _eval_normals(nm: Normals, v0: wp.array(dtype=wp.vec3), v1: wp.array(dtype=wp.vec3), v2: wp.array(dtype=wp.vec3),
                  prim: wp.array(dtype=wp.int32), p: wp.array(dtype=wp.vec3), out: wp.array(dtype=wp.vec3)):
    i = wp.tid()
    k = prim[i]
    a = v0[k]
    b = v1[k]
    c = v2[k]
    out[i] = shading_normal(nm, k, a, b, c, p[i], wp.normalize(wp.cross(b - a, c - a)))


@pytest.mark.parametrize("flip", [False, True])
def test_interpolated_normals_are_mitsubas(ball, flip):
    """At points inside the ball's faces, our shading normal is Mitsuba's sh_frame.n and our
    geometric normal (the winding) its si.n, flip_normals included."""
    mi = set_variant("scalar_rgb")
    d = scene_dict(ball, flip=flip)
    del d["floor"]  # rays from below reach the ball unobstructed
    s = scene_from_dict(d, "ball", "test")
    assert s.tri_normals is not None and s.tri_normals.shape == (s.num_triangles, 3, 3)
    ms = mi.load_dict(d, parallel=False)
    rng = np.random.default_rng(1)
    k = rng.choice(N_BALL, 200).astype(np.int32)
    w = rng.uniform(0.2, 0.4, (200, 2))
    p = s.v0[k] * (1 - w[:, :1] - w[:, 1:]) + s.v1[k] * w[:, :1] + s.v2[k] * w[:, 1:]
    ng = np.cross(s.v1[k] - s.v0[k], s.v2[k] - s.v0[k])
    ng /= np.linalg.norm(ng, axis=1, keepdims=True)
    dev = "cpu"
    out = wp.zeros(200, dtype=wp.vec3, device=dev)
    arr = lambda a, t=wp.vec3: wp.array(np.ascontiguousarray(a, np.float32 if t is wp.vec3 else np.int32), dtype=t, device=dev)  # noqa: E731
    wp.launch(_eval_normals, 200, inputs=[upload_normals(s, dev), arr(s.v0), arr(s.v1), arr(s.v2), arr(k, wp.int32),
                                          arr(p), out], device=dev)
    ours = out.numpy()
    sign = -1.0 if flip else 1.0  # flip_normals: the winding turns inwards
    for i in range(200):
        out_dir = sign * ng[i]  # the ball's outside
        si = ms.ray_intersect(mi.Ray3f((p[i] + 0.5 * out_dir).tolist(), (-out_dir).tolist()))
        assert si.is_valid()
        np.testing.assert_allclose(np.array(si.sh_frame.n), ours[i], atol=2e-4)
        np.testing.assert_allclose(np.array(si.n), ng[i], atol=2e-4)
    assert (sign * np.einsum("ij,ij->i", ng, p) > 0).all()  # outward unless flipped


def test_face_normals_and_flat_meshes_need_none(ball):
    """face_normals=true, and flat meshes written with normals (the rectangles), shade with the
    faces: the scene carries no normals and the kernels take the fast path."""
    s = scene_from_dict(scene_dict(ball, face_normals=True), "ball", "test")
    assert s.tri_normals is None


def test_tessellated_sphere_shades_with_the_true_normal():
    """An analytic sphere is triangles here but Mitsuba shades the true sphere: the corners carry
    its normal (outward; inward with flip_normals)."""
    for flip in (False, True):
        d = {"type": "scene", "sensor": {"type": "perspective"},
             "s": {"type": "sphere", "center": [1.0, 2.0, 3.0], "radius": 0.5, "flip_normals": flip}}
        s = scene_from_dict(d, "s", "test")
        corners = np.stack([s.v0, s.v1, s.v2], 1)
        want = (corners - np.array([1.0, 2.0, 3.0])) / 0.5 * (-1 if flip else 1)
        np.testing.assert_allclose(s.tri_normals, want, atol=1e-5)


# -- rendering ------------------------------------------------------------------------------------
@pytest.mark.parametrize("lamp", [False, True])
def test_direct_light_matches_mitsuba_with_smooth_normals(ball, lamp):
    """Pixel by pixel over the ball (point light alone: only the pixel samples differ), and in
    the mean with the area light too."""
    d = scene_dict(ball, integrator={"type": "direct"}, lamp=lamp)
    tr = Tracer(scene_from_dict(d, "ball", "test"), "local-stack", "cpu")
    ours, _ = render_direct(tr, spp=64, seed=2)
    ref = mitsuba_image(d, 64, seed=5)
    faceted = mitsuba_image(scene_dict(ball, face_normals=True, integrator={"type": "direct"}, lamp=lamp), 64, seed=5)
    m = _ball_pixels(tr)
    e, e_faceted = relmse(ours[m][None], ref[m][None]), relmse(faceted[m][None], ref[m][None])
    mr = float(ours[m].mean() / ref[m].mean())
    print(f"direct (lamp {lamp}): ball relMSE {e:.5f} (faceted Mitsuba against smooth Mitsuba: {e_faceted:.5f}), "
          f"mean ratio {mr:.4f}, image {mean_ratio(ours, ref):.4f}")
    assert abs(mr - 1) < 0.02 and abs(mean_ratio(ours, ref) - 1) < 0.02
    assert e < (0.002 if not lamp else 0.01)
    assert e_faceted > (5 if not lamp else 2) * e


@pytest.mark.parametrize("estimator", ["direct-vis", "nee", "sppm"])
def test_photon_estimators_match_mitsuba_with_smooth_normals(ball, estimator):
    """Photons stored with cos_s / cos_g and bounced with Veach's adjoint correction (Mitsuba's
    ptracer) give Mitsuba's path-traced image of the smooth ball: in the mean over its pixels
    and, pixel by pixel, closer than the faceted ball's path-traced image."""
    d = scene_dict(ball, integrator={"type": "path", "max_depth": 4})
    s = scene_from_dict(d, "ball", "test")
    tr = Tracer(s, "local-stack", "cpu")
    kw = dict(photons=1_000_000, radius=0.05, spp=32, seed=1, max_depth=4, estimator=estimator)
    if estimator == "sppm":
        kw.update(passes=8, radius=0.1)
    img, _ = render_photonmap(tr, PhotonParams.from_params(kw), progress=False)
    ref = mitsuba_image(d, 1024, seed=3)
    faceted = mitsuba_image(scene_dict(ball, face_normals=True, integrator={"type": "path", "max_depth": 4}), 1024,
                            seed=3)
    m = _ball_pixels(tr)
    mr = float(img[m].mean() / ref[m].mean())
    e, e_faceted = relmse(img[m][None], ref[m][None]), relmse(faceted[m][None], ref[m][None])
    print(f"{estimator}: ball mean ratio {mr:.4f}, relMSE {e:.5f} (faceted: {e_faceted:.5f})")
    assert abs(mr - 1) < 0.03
    if estimator != "direct-vis":  # its photon noise hides the facets
        assert e < e_faceted


def _ball_pixels(tracer) -> np.ndarray:
    """Pixels whose centre ray hits the ball (the scene's first triangles)."""
    prim = tracer.trace_primary()["prim"]
    return (prim >= 0) & (prim < N_BALL)
