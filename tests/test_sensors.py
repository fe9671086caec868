"""Mitsuba's `orthographic` and `thinlens` sensors (engine/camera.py), sampled as Mitsuba samples them.

- rays: engine.camera.camera_ray (on the device, float32) and Camera.rays (numpy) at a grid of
  film positions and lens samples equal Mitsuba's sensor.sample_ray origins and directions to
  1e-5 (Mitsuba's position_sample is the film position in [0,1]^2, y down the image as ours);
  the lens sample moves a thinlens ray and nothing else's.
- images: a diffuse floor and a box lit by a point light, 32x32 with a box filter, rendered by the
  photon mapper (200k photons, 16 spp) matches Mitsuba's path tracer (256 spp, max_depth 3) in
  the mean within 3%, and pixel by pixel closer (relMSE) than the same scene seen through the
  perspective sensor is to it by a wide margin, so the test can fail.
- conversion: the camera fields survive the scene cache and enter the content hash; another
  sensor is still refused naming it.
"""
import numpy as np
import pytest
import warp as wp

from engine.camera import Camera, CameraParams, camera_ray
from engine.errors import SceneError
from engine.mitsuba_util import set_variant
from engine.photon import PhotonParams, render_photonmap
from engine.scene import scene_from_dict
from engine.scene.record import Scene
from engine.tracer import Tracer
from harness.report.metrics import mean_ratio, relmse
from reference.mitsuba import render

RES = 32


def sensor_dict(kind, width=RES, height=RES):
    mi = set_variant("scalar_rgb")
    T = mi.ScalarTransform4f
    look = T().look_at(origin=[0.4, 1.6, 3.6], target=[0.0, -0.3, 0.0], up=[0, 1, 0])
    d = {"type": kind, "film": {"type": "hdrfilm", "width": width, "height": height, "rfilter": {"type": "box"}}}
    if kind == "orthographic":
        d.update(to_world=look @ T().scale([1.6, 1.6, 1.0]), near_clip=0.5)
    elif kind == "thinlens":
        d.update(to_world=look, fov=45.0, aperture_radius=0.6, focus_distance=1.5, near_clip=0.3)
    else:
        d.update(to_world=look, fov=45.0)
    return d


def scene_dict(kind):
    mi = set_variant("scalar_rgb")
    T = mi.ScalarTransform4f
    grey = {"type": "diffuse", "reflectance": {"type": "rgb", "value": [0.6, 0.6, 0.6]}}
    return {"type": "scene",
            "integrator": {"type": "path", "max_depth": 3},
            "sensor": sensor_dict(kind),
            "floor": {"type": "rectangle", "to_world": T().translate([0, -1, 0]).rotate([1, 0, 0], -90).scale(3),
                      "bsdf": grey},
            "box": {"type": "cube", "to_world": T().translate([0.3, -0.5, -0.4]).rotate([0, 1, 0], 30).scale(0.5),
                    "bsdf": {"type": "diffuse", "reflectance": {"type": "rgb", "value": [0.7, 0.4, 0.3]}}},
            "point": {"type": "point", "position": [1.5, 2.5, 1.5],
                      "intensity": {"type": "rgb", "value": [15.0, 15.0, 15.0]}}}


def camera_of(sensor, width, height):
    """The converter's camera for a loaded Mitsuba sensor (engine/scene/convert.py)."""
    s = scene_from_dict({"type": "scene", "sensor": sensor, "floor": {"type": "rectangle"}}, "s", "test")
    assert (s.camera.width, s.camera.height) == (width, height)
    return s.camera


@wp.kernel
def _rays(cam: CameraParams, s: wp.array(dtype=wp.vec4), o: wp.array(dtype=wp.vec3), d: wp.array(dtype=wp.vec3)):
    i = wp.tid()
    oi, di = camera_ray(cam, s[i][0], s[i][1], wp.vec2(s[i][2], s[i][3]))
    o[i] = oi
    d[i] = di


def device_rays(cam, samples):
    n = len(samples)
    o = wp.empty(n, dtype=wp.vec3, device="cpu")
    d = wp.empty(n, dtype=wp.vec3, device="cpu")
    wp.launch(_rays, n, inputs=[cam.warp_params(), wp.array(samples.astype(np.float32), dtype=wp.vec4, device="cpu"),
                                o, d], device="cpu")
    return o.numpy(), d.numpy()


def sample_grid():
    """Film positions on a 5x5 grid (corners included) times lens samples on a 4x4 grid
    (centre, edges and the concentric map's diagonals included)."""
    f = np.linspace(0.0, 1.0, 5)
    u = np.array([0.0, 0.3, 0.5, 1.0])
    g = np.stack(np.meshgrid(f, f, u, u, indexing="ij"), -1).reshape(-1, 4)
    return np.concatenate([g, [[0.15, 0.85, 0.9, 0.2], [0.7, 0.2, 0.25, 0.75]]])


@pytest.mark.parametrize("kind", ["orthographic", "thinlens"])
@pytest.mark.parametrize("size", [(48, 32), (30, 40)])
def test_rays_match_mitsuba(kind, size):
    mi = set_variant("scalar_rgb")
    sensor = mi.load_dict(sensor_dict(kind, *size))
    cam = camera_of(sensor_dict(kind, *size), *size)
    assert cam.kind == kind
    s = sample_grid()
    mo, md = [], []
    for sx, sy, u, v in s:
        ray, _ = sensor.sample_ray(0.0, 0.0, [sx, sy], [u, v])
        mo.append(np.array(ray.o))
        md.append(np.array(ray.d))
    mo, md = np.array(mo), np.array(md)
    o, d = device_rays(cam, s)
    np.testing.assert_allclose(o, mo, atol=1e-5)
    np.testing.assert_allclose(d, md, atol=1e-5)
    o64, d64 = cam.rays(s[:, 0], s[:, 1], s[:, 2:])
    np.testing.assert_allclose(o64, mo, atol=1e-5)
    np.testing.assert_allclose(d64, md, atol=1e-5)
    # the test can fail: the lens matters for thinlens only, the film's y runs down the image
    spread = np.abs(o - o[:1]).max()
    if kind == "thinlens":
        assert np.abs(device_rays(cam, s[:, [0, 1, 0, 1]])[0] - mo).max() > 0.05
    else:
        assert np.abs(d - d[:1]).max() < 1e-6 and spread > 1.0
    flipped = device_rays(cam, np.column_stack([s[:, 0], 1 - s[:, 1], s[:, 2:]]))
    assert np.abs(flipped[0] - mo).max() + np.abs(flipped[1] - md).max() > 0.05
    # pixel centres through the lens centre: the benchmark frame's rays
    po, pd = cam.pixel_centre_rays()
    ys, xs = np.mgrid[0:size[1], 0:size[0]]
    c = np.column_stack([(xs.ravel() + 0.5) / size[0], (ys.ravel() + 0.5) / size[1], np.full((xs.size, 2), 0.5)])
    do, dd = device_rays(cam, c)
    np.testing.assert_allclose(po, do, atol=1e-5)
    np.testing.assert_allclose(pd, dd, atol=1e-5)


def test_perspective_rays_unchanged():
    """camera_ray for perspective is (cam.origin, camera_ray_dir) bit for bit, lens ignored."""
    from engine.camera import camera_ray_dir, look_at

    @wp.kernel
    def both(cam: CameraParams, s: wp.array(dtype=wp.vec4), out: wp.array(dtype=wp.int32)):
        i = wp.tid()
        o, d = camera_ray(cam, s[i][0], s[i][1], wp.vec2(s[i][2], s[i][3]))
        d0 = camera_ray_dir(cam, s[i][0], s[i][1])
        same = 1
        for k in range(3):
            if o[k] != cam.origin[k] or d[k] != d0[k]:
                same = 0
        out[i] = same

    cam = Camera(look_at([1, 2, 3], [0, 0.5, -1], [0, 1, 0.2]), 47.0, 64, 48)
    s = np.random.default_rng(3).random((64, 4)).astype(np.float32)
    out = wp.zeros(64, dtype=wp.int32, device="cpu")
    wp.launch(both, 64, inputs=[cam.warp_params(), wp.array(s, dtype=wp.vec4, device="cpu"), out], device="cpu")
    assert out.numpy().all()


@pytest.fixture(scope="module")
def mitsuba_images():
    mi = set_variant("scalar_rgb")
    return {k: render(mi.load_dict(scene_dict(k), parallel=False), spp=256, seed=1)[0]
            for k in ("orthographic", "thinlens", "perspective")}


@pytest.mark.parametrize("kind", ["orthographic", "thinlens"])
def test_render_matches_mitsuba(kind, mitsuba_images):
    scene = scene_from_dict(scene_dict(kind), "t", "test")
    assert scene.camera.kind == kind
    ours = render_photonmap(Tracer(scene, "local-stack", "cpu"), PhotonParams.from_params(
        dict(photons=200000, radius=0.05, spp=16, estimator="nee", max_depth=3)), progress=False)[0]
    ref = mitsuba_images[kind]
    assert ours.shape == ref.shape == (RES, RES, 3)
    ratio = mean_ratio(ours, ref)
    err = relmse(ours, ref)
    other = relmse(mitsuba_images["perspective"], ref)  # the sensor visibly matters
    print(f"{kind}: mean ratio {ratio:.4f}, relMSE ours {err:.4f}, perspective vs {kind} {other:.4f}")
    assert abs(ratio - 1) < 0.03
    assert other > 4 * err


@pytest.mark.parametrize("kind,estimator", [("thinlens", "bdpt"), ("thinlens", "lt"), ("thinlens", "vcm"),
                                            ("orthographic", "bdpt"), ("orthographic", "vcm")])
def test_bidirectional_estimators_match_mitsuba(kind, estimator, mitsuba_images):
    """Through a thin lens, camera subpaths from a uniform aperture point and light tracing to
    one; an orthographic camera (a Dirac in direction) without light tracing (engine/photon/vcm):
    the image in the mean and pixel by pixel, as the photon mapper's above."""
    scene = scene_from_dict(scene_dict(kind), "t", "test")
    settings = {"bdpt": dict(photons=65536, passes=2), "vcm": dict(photons=65536, passes=4, radius=0.05),
                "lt": dict(photons=1 << 20, passes=4)}[estimator]  # (light tracing alone: the noisiest)
    ours = render_photonmap(Tracer(scene, "local-stack", "cpu"), PhotonParams.from_params(
        dict(settings, spp=4, estimator=estimator, max_depth=3)), progress=False)[0]
    ref = mitsuba_images[kind]
    ratio, err = mean_ratio(ours, ref), relmse(ours, ref)
    other = relmse(mitsuba_images["perspective"], ref)
    print(f"{kind} {estimator}: mean ratio {ratio:.4f}, relMSE ours {err:.4f}, perspective vs {kind} {other:.4f}")
    assert abs(ratio - 1) < 0.03
    assert other > 2 * err


def test_bidirectional_thin_lens_in_every_layout():
    """The aperture draws in the same order in every layout: the uber image (vcm's splats up to
    the order of their float atomics)."""
    tr = Tracer(scene_from_dict(scene_dict("thinlens"), "t", "test"), "local-stack", "cpu")
    p = dict(photons=4096, radius=0.1, passes=2, spp=2, seed=4, max_depth=3, estimator="vcm")
    ref = render_photonmap(tr, PhotonParams.from_params(p), progress=False)[0]
    assert ref.mean() > 0
    for lay in ("split", "multipass", "wavefront"):
        img = render_photonmap(tr, PhotonParams.from_params(dict(p, layout=lay)), progress=False)[0]
        np.testing.assert_allclose(img, ref, rtol=1e-5, atol=0, err_msg=lay)


def test_light_tracing_refuses_an_orthographic_camera():
    from engine.errors import PhotonbenchError
    scene = scene_from_dict(scene_dict("orthographic"), "t", "test")
    with pytest.raises(PhotonbenchError, match="cannot reach an orthographic camera") as e:
        render_photonmap(Tracer(scene, "local-stack", "cpu"), PhotonParams.from_params(
            dict(photons=1024, spp=1, estimator="lt", max_depth=3)), progress=False)
    assert "\n" not in str(e.value)


def test_cache_and_hash(tmp_path):
    scenes = {k: scene_from_dict(scene_dict(k), "t", "test") for k in ("orthographic", "thinlens", "perspective")}
    for k, s in scenes.items():
        s.save(tmp_path / f"{k}.npz")
        back = Scene.load(tmp_path / f"{k}.npz")
        assert back.camera.to_dict() == s.camera.to_dict() and back.camera.kind == k
        assert back.content_hash() == s.content_hash()
    t = scenes["thinlens"]
    c = t.camera
    assert (c.aperture_radius, c.focus_distance) == pytest.approx((0.6, 1.5))
    hashes = {t.content_hash()}
    for change in (dict(kind="perspective"), dict(aperture_radius=0.2), dict(focus_distance=3.0),
                   dict(near_clip=0.1)):
        import dataclasses
        hashes.add(dataclasses.replace(t, camera=dataclasses.replace(c, **change)).content_hash())
    assert len(hashes) == 5


def test_old_cache_loads_as_perspective(tmp_path):
    import json
    s = scene_from_dict(scene_dict("perspective"), "t", "test")
    s.save(tmp_path / "p.npz")
    z = dict(np.load(tmp_path / "p.npz"))
    assert len(json.loads(str(z["meta"]))["cam"]) == 5  # a perspective camera's meta as it always was
    back = Scene.load(tmp_path / "p.npz")
    assert back.camera.kind == "perspective" and back.content_hash() == s.content_hash()


def test_other_sensor_refused():
    d = {"type": "scene", "sensor": {"type": "radiancemeter", "origin": [0, 0, 1], "direction": [0, 0, -1],
                                     "film": {"type": "hdrfilm", "width": 1, "height": 1}},
         "floor": {"type": "rectangle"}}
    with pytest.raises(SceneError, match="unsupported plugin: sensor .*radiancemeter|RadianceMeter"):
        scene_from_dict(d, "s", "test")
