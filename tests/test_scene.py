"""Scene conversion: built-ins, search path, and clear errors for what is not supported."""
import logging

import numpy as np
import pytest

from conftest import have_external
from engine.scene import builtin as scenes
from engine.errors import SceneError
from engine.scene import DIELECTRIC, DIFFUSE, load_scene, scene_from_dict


def test_cornell_box_converts():
    s = load_scene("cornell-box")
    assert s.num_triangles == 36
    assert s.camera.width == 256 and abs(s.camera.x_fov - 39.3077) < 1e-3
    assert (s.materials.kind == DIFFUSE).all()
    emitting = s.tri_emission.max(1) > 0
    assert emitting.sum() == 2  # the light rectangle
    np.testing.assert_allclose(s.tri_emission[emitting][0], [18.387, 13.9873, 6.75357], rtol=1e-5)
    assert len(s.point_pos) == 0


def test_point_and_glass_variants():
    p = load_scene("cornell-box-point")
    assert len(p.point_pos) == 1 and p.tri_emission.max() == 0
    g = load_scene("cornell-glass")
    assert DIELECTRIC in g.materials.kind
    assert abs(g.materials.eta[g.materials.kind == DIELECTRIC][0, 0] - 1.5) < 1e-6


@pytest.mark.parametrize("n", [1, 4, 9])
def test_chairs_triangle_count(n):
    s = load_scene(f"chairs-{n}", 32, 32)
    assert s.num_triangles == n * scenes.CHAIR_TRIANGLES
    assert s.camera.width == 32


def test_resolution_override_and_cache():
    a = load_scene("cornell-box", 20, 10)
    b = load_scene("cornell-box", 20, 10)  # from the on-disk cache
    assert (a.camera.width, a.camera.height) == (20, 10)
    assert a.content_hash() == b.content_hash()
    np.testing.assert_array_equal(a.v0, b.v0)


def test_scenes_listing_mentions_externals():
    names = dict(scenes.available())
    assert "conference" in names and "chairs-N" in names


def test_missing_external_names_file_and_origin(monkeypatch, tmp_path):
    monkeypatch.setenv("PHOTONBENCH_SCENE_PATH", str(tmp_path))
    with pytest.raises(SceneError, match=r"conference/conference.obj.*Conference Room"):
        load_scene("conference")


@pytest.mark.skipif(not have_external("bunny"), reason="bunny.ply not on the scene search path")
def test_bunny_loads():
    assert load_scene("bunny", 16, 16).num_triangles == 69451


def _base(**shapes):
    d = {"type": "scene", "sensor": {"type": "perspective", "film": {"type": "hdrfilm", "width": 8, "height": 8}}}
    d.update(shapes)
    return d


def _curve(tmp_path):
    path = tmp_path / "curve.txt"
    np.savetxt(path, [[0, 0, 0, 0.1], [0, 1, 0, 0.1], [1, 1, 0, 0.1], [1, 2, 0, 0.1]])
    return {"type": "linearcurve", "filename": str(path)}


def test_unsupported_analytic_shape_named(tmp_path):
    """Spheres, disks and cylinders are tessellated (tests/test_scene_shapes.py); others are refused."""
    with pytest.raises(SceneError, match=r"LinearCurve.*id 'thing'.*sphere, disk, cylinder"):
        scene_from_dict(_base(thing=_curve(tmp_path)), "t", "test.py")


@pytest.mark.parametrize("shape, match", [
    ({"type": "rectangle", "bsdf": {"type": "hair"}}, r"BSDF Hair"),
    ({"type": "rectangle", "bsdf": {"type": "diffuse", "reflectance": {"type": "mesh_attribute",
                                                                        "name": "vertex_color"}}}, r"texture"),
])
def test_unsupported_plugins_are_named(shape, match):
    with pytest.raises(SceneError, match=match):
        scene_from_dict(_base(thing=shape), "t", "test.py")


def test_other_emitters_refused():
    """A `constant` environment is supported (tests/test_scene_shapes.py), spot, directional
    lights and envmaps too (tests/test_lights.py, tests/test_envmap.py), projectors and textured
    area lights (tests/test_emitter_textures.py); others are named."""
    with pytest.raises(SceneError, match=r"SunskyEmitter"):
        scene_from_dict(_base(r={"type": "rectangle"}, sky={"type": "sunsky"}), "t", "test.py")
    with pytest.raises(SceneError, match=r"DirectionalArea"):
        scene_from_dict(_base(r={"type": "rectangle", "emitter": {"type": "directionalarea"}}), "t", "test.py")
    s = scene_from_dict(_base(r={"type": "rectangle"}, env={"type": "constant"}), "t", "test.py")
    np.testing.assert_allclose(s.env_radiance, [1, 1, 1])


def test_no_triangles():
    with pytest.raises(SceneError, match="no triangles"):
        scene_from_dict(_base(), "t", "test.py")


def test_degenerate_dropped_with_count(tmp_path, caplog):
    obj = tmp_path / "m.obj"
    obj.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nv 2 0 0\nf 1 2 3\nf 1 2 4\n")
    with caplog.at_level(logging.INFO, logger="photonbench"):
        s = scene_from_dict(_base(m={"type": "obj", "filename": str(obj)}), "t", "test.py")
    assert s.num_triangles == 1 and s.dropped_degenerate == 1
    assert "dropped 1 degenerate" in caplog.text


def test_smooth_vertex_normals_kept(tmp_path, caplog):
    """Mitsuba interpolates the normals it computes for a curved PLY, so the converter keeps them
    (and says so under -v); face_normals=true and flat meshes carry none."""
    from engine.scene.builtin import icosphere
    v, f = icosphere(2)
    ply = tmp_path / "ball.ply"
    scenes.write_ply(ply, v, f)
    flat = tmp_path / "quad.ply"
    scenes.write_ply(flat, np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], np.float32),
                     np.array([[0, 1, 2], [0, 2, 3]]))
    with caplog.at_level(logging.INFO, logger="photonbench"):
        s = scene_from_dict(_base(m={"type": "ply", "filename": str(ply)}), "t", "test.py")
    assert "interpolated vertex normals" in caplog.text and "'m'" in caplog.text
    assert s.tri_normals is not None
    assert np.allclose(np.linalg.norm(s.tri_normals, axis=2), 1, atol=1e-5)
    for shape in ({"type": "ply", "filename": str(ply), "face_normals": True},
                  {"type": "ply", "filename": str(flat)}):
        assert scene_from_dict(_base(m=shape), "t", "test.py").tri_normals is None


def test_builtin_meshes_render_faceted_in_mitsuba_too():
    """The generated meshes (glass sphere, chairs) carry face_normals, so Mitsuba's references see
    the facets photonbench renders, and the benchmark scenes shade with no normals to read."""
    from engine.mitsuba_util import set_variant
    set_variant("scalar_rgb")
    for name in ("cornell-glass", "cornell-chair", "chairs-4", "cornell-box"):
        assert scene_from_dict(scenes.scene_dict(name), name, name).tri_normals is None


def test_nan_vertices(tmp_path):
    ply = tmp_path / "nan.ply"
    scenes.write_ply(ply, np.array([[0, 0, 0], [1, 0, np.nan], [0, 1, 0]], np.float32), np.array([[0, 1, 2]]))
    with pytest.raises(SceneError, match="invalid vertex position|NaN or infinite"):
        scene_from_dict(_base(m={"type": "ply", "filename": str(ply)}), "t", "test.py")


def test_missing_and_malformed_xml(tmp_path):
    with pytest.raises(SceneError, match="not found"):
        load_scene(str(tmp_path / "nope.xml"))
    bad = tmp_path / "bad.xml"
    bad.write_text("<scene version='3.0.0'><shape type='obj'>")
    with pytest.raises(SceneError, match="could not load"):
        load_scene(str(bad))


def test_xml_and_python_scene_files(tmp_path):
    xml = tmp_path / "s.xml"
    xml.write_text("""<scene version="3.0.0">
      <sensor type="perspective"><film type="hdrfilm"><integer name="width" value="8"/><integer name="height" value="6"/></film></sensor>
      <shape type="cube"><bsdf type="diffuse"/></shape>
      <emitter type="point"><point name="position" x="0" y="3" z="0"/></emitter>
    </scene>""")
    s = load_scene(str(xml))
    assert s.num_triangles == 12 and (s.camera.width, s.camera.height) == (8, 6) and len(s.point_pos) == 1
    py = tmp_path / "s.py"
    py.write_text("import mitsuba as mi\nscene = mi.cornell_box()\n")
    assert load_scene(str(py)).num_triangles == 36
