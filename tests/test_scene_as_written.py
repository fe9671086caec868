"""A Mitsuba XML scene with what the tutorials' LEGO scene uses (that scene is not on the scene
search path, and this machine has no network to fetch it), written as people write them, loaded
from the file and matched to Mitsuba's path tracer in the mean by the photon estimators:

- `$resx` / `$resy` with defaults, `$spp` without one, the scene's own `path` integrator (dropped;
  its max_depth kept);
- an `envmap` of a PFM next to the file, rotated;
- the Stanford bunny PLY (../shared/scenes, through the scene search path) without
  `face_normals`: Mitsuba computes and interpolates vertex normals, so do we;
- its reflectance a `volume` texture of a `gridvolume` (.vol next to the file), instanced twice
  through a `shapegroup`;
- a floor of a blendbsdf whose weight is a checkerboard, between a roughplastic with a bitmap
  diffuse reflectance and a rough conductor with a checkerboard roughness.

32x32, max_depth 6; Mitsuba `path` at 1024 spp; the mean within 3% (the issue's tolerance;
measured over seeds 3-6: nee 0.995-1.004, sppm 0.993-1.003). (The bidirectional estimators refuse environment maps; a
sharp glossy floor under an environment: tests/test_nee_mis.py.)
"""
import numpy as np
import pytest

from engine.mitsuba_util import set_variant
from engine.photon import PhotonParams, render_photonmap
from engine.scene import load_scene
from engine.scene.builtin import find_external
from engine.tracer import Tracer
from harness.report.metrics import mean_ratio

DEPTH = 6


def _have_bunny() -> bool:
    try:
        find_external("bunny")
        return True
    except Exception:  # noqa: BLE001 - SceneError: not on the search path
        return False


pytestmark = pytest.mark.skipif(not _have_bunny(), reason="bunny.ply not on the scene search path")


@pytest.fixture(scope="module")
def scene_file(tmp_path_factory):
    mi = set_variant("scalar_rgb")
    d = tmp_path_factory.mktemp("as-written")
    h, w = 16, 32
    y, x = np.mgrid[0:h, 0:w]
    sky = np.stack([0.3 + 0.4 * y / h, 0.4 + 0.3 * y / h, 0.9 - 0.4 * y / h], -1)
    sky += 40.0 * np.exp(-((x - 9) ** 2 + (y - 4) ** 2) / 3.0)[..., None]
    mi.Bitmap(sky.astype(np.float32)).write(str(d / "sky.pfm"))
    rng = np.random.default_rng(5)
    mi.Bitmap(rng.uniform(0.1, 0.7, (8, 8, 3)).astype(np.float32)).write(str(d / "wood.pfm"))
    grid = np.stack(np.meshgrid(np.linspace(0.2, 0.8, 4), np.linspace(0.8, 0.3, 3), np.linspace(0.3, 0.6, 5),
                                indexing="ij"), -1).transpose(2, 1, 0, 3).astype(np.float32)  # (Z, Y, X, 3)
    mi.VolumeGrid(np.ascontiguousarray(grid)).write(str(d / "colour.vol"))
    bunny = find_external("bunny")
    (d / "scene.xml").write_text(f"""<scene version="3.0.0">
  <default name="resx" value="32"/>
  <default name="resy" value="32"/>
  <integrator type="path"><integer name="max_depth" value="{DEPTH}"/></integrator>
  <sensor type="perspective">
    <float name="fov" value="40"/>
    <transform name="to_world"><lookat origin="0, 0.25, 0.45" target="0, 0.08, 0" up="0, 1, 0"/></transform>
    <sampler type="independent"><integer name="sample_count" value="$spp"/></sampler>
    <film type="hdrfilm"><integer name="width" value="$resx"/><integer name="height" value="$resy"/>
      <rfilter type="box"/></film>
  </sensor>
  <emitter type="envmap">
    <string name="filename" value="sky.pfm"/>
    <transform name="to_world"><rotate y="1" angle="40"/></transform>
  </emitter>
  <bsdf type="diffuse" id="clay">
    <texture type="volume" name="reflectance">
      <volume type="gridvolume" name="volume">
        <string name="filename" value="colour.vol"/>
        <transform name="to_world"><translate x="-0.1" y="0.03" z="-0.08"/><scale x="0.2" y="0.17" z="0.16"/></transform>
      </volume>
    </texture>
  </bsdf>
  <shape type="shapegroup" id="bunnies">
    <shape type="ply"><string name="filename" value="{bunny}"/><ref id="clay"/></shape>
  </shape>
  <shape type="instance"><ref id="bunnies"/></shape>
  <shape type="instance"><ref id="bunnies"/>
    <transform name="to_world"><rotate y="1" angle="-50"/><scale value="0.6"/><translate x="0.12" z="-0.05"/></transform>
  </shape>
  <shape type="rectangle">
    <transform name="to_world"><rotate x="1" angle="-90"/><scale value="0.4"/><translate y="0.034"/></transform>
    <bsdf type="blendbsdf">
      <texture type="checkerboard" name="weight">
        <rgb name="color0" value="0.2"/><rgb name="color1" value="0.9"/>
        <transform name="to_uv"><scale x="6" y="6"/></transform>
      </texture>
      <bsdf type="roughplastic">
        <float name="alpha" value="0.2"/>
        <texture type="bitmap" name="diffuse_reflectance">
          <string name="filename" value="wood.pfm"/><boolean name="raw" value="true"/>
        </texture>
      </bsdf>
      <bsdf type="roughconductor">
        <string name="material" value="Cu"/>
        <texture type="checkerboard" name="alpha">
          <rgb name="color0" value="0.25"/><rgb name="color1" value="0.5"/>
        </texture>
      </bsdf>
    </bsdf>
  </shape>
</scene>""")
    return d / "scene.xml"


@pytest.fixture(scope="module")
def case(scene_file):
    from reference.mitsuba import load_mitsuba, render
    s = load_scene(str(scene_file))
    ref = render(load_mitsuba(str(scene_file), "scalar_rgb"), spp=1024, seed=1)[0]
    return s, ref


def test_the_scene_loads_as_written(case):
    s, ref = case
    assert (s.camera.width, s.camera.height) == (32, 32) and s.max_depth == DEPTH
    assert s.tri_normals is not None and s.env_map is not None and s.tex_depth is not None
    assert s.num_triangles == 2 * 69451 + 2
    assert ref.shape == (32, 32, 3) and ref.mean() > 0


@pytest.mark.parametrize("estimator", ["nee", "sppm"])
def test_photon_estimators_match_mitsuba_in_the_mean(case, estimator):
    s, ref = case
    tracer = Tracer(s, "local-stack", "cpu")
    kw = dict(photons=300_000, radius=0.004, spp=32, seed=2, max_depth=DEPTH, estimator=estimator)
    if estimator == "sppm":
        kw.update(passes=8, radius=0.008, spp=16)
    img = render_photonmap(tracer, PhotonParams.from_params(kw), progress=False)[0]
    mr = mean_ratio(img, ref)
    print(f"the scene as written, {estimator}: mean ratio {mr:.4f}")
    assert np.isfinite(img).all() and abs(mr - 1) < 0.03, mr
