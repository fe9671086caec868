"""Mitsuba's `shapegroup` and `instance` (engine/scene/parse.py flattens them): the converted
scene holds each instance's copies of its group's shapes under its transform, the direct-light
renderer matches Mitsuba's `direct` (which traces the instances as instances) pixel by pixel,
XML scenes load the same way, nested instancing and an analytic shape under a shearing or
unevenly scaling instance are refused in one line, and `scenes --check` reports the count."""
import numpy as np
import pytest
from test_direct_bsdfs import mitsuba_image, rgb

from engine.errors import SceneError
from engine.mitsuba_util import set_variant
from engine.scene import scene_from_dict
from engine.tracer import Tracer
from harness.report.metrics import mean_ratio, relmse

RES = 32


def scene_dict() -> dict:
    """A group (a box, a rough ball, a rectangle) instanced three times, turned and scaled, over a
    floor, lit by an area light and a point light."""
    mi = set_variant("scalar_rgb")
    T = mi.ScalarTransform4f
    return {"type": "scene", "integrator": {"type": "direct"},
            "sensor": {"type": "perspective", "fov": 45, "to_world": T().look_at([0, 2.0, 4.5], [0, 0, 0], [0, 1, 0]),
                       "film": {"type": "hdrfilm", "width": RES, "height": RES, "rfilter": {"type": "box"}}},
            "group": {"type": "shapegroup",
                      "box": {"type": "cube", "to_world": T().scale(0.25),
                              "bsdf": {"type": "diffuse", "reflectance": rgb(0.7, 0.3, 0.2)}},
                      "ball": {"type": "sphere", "center": [0, 0.55, 0], "radius": 0.3,
                               "bsdf": {"type": "roughconductor", "material": "Au", "alpha": 0.2}},
                      "card": {"type": "rectangle", "to_world": T().translate([0.5, 0.3, 0]).rotate([0, 1, 0], -60)
                               .scale(0.3), "bsdf": {"type": "twosided", "bsdf": {"type": "diffuse"}}}},
            "i1": {"type": "instance", "shapegroup": {"type": "ref", "id": "group"},
                   "to_world": T().translate([-1.2, -0.75, 0]).rotate([0, 1, 0], 35)},
            "i2": {"type": "instance", "shapegroup": {"type": "ref", "id": "group"},
                   "to_world": T().translate([0.2, -0.6, -0.6]).scale(1.4)},
            "i3": {"type": "instance", "shapegroup": {"type": "ref", "id": "group"},
                   "to_world": T().translate([1.3, -0.8, 0.5]).rotate([1, 0, 0], 20).scale(0.8)},
            "floor": {"type": "rectangle", "to_world": T().translate([0, -1, 0]).rotate([1, 0, 0], -90).scale(3),
                      "bsdf": {"type": "diffuse", "reflectance": rgb(0.5, 0.5, 0.5)}},
            "lamp": {"type": "rectangle", "to_world": T().translate([0, 2.5, 0]).rotate([1, 0, 0], 90).scale(0.8),
                     "emitter": {"type": "area", "radiance": rgb(6.0, 6.0, 6.0)}},
            "point": {"type": "point", "position": [-2.0, 2.0, 2.0], "intensity": rgb(4.0, 4.0, 4.0)}}


def test_instances_become_their_groups_shapes():
    s = scene_from_dict(scene_dict(), "inst", "test")
    assert sorted(n for n in s.shape_names if "/" in n) == sorted(f"i{k}/{n}" for k in (1, 2, 3)
                                                                  for n in ("box", "ball", "card"))
    mi = set_variant("scalar_rgb")
    bb = mi.load_dict(scene_dict()).bbox()  # Mitsuba's own scene with its instances
    # the tessellated balls lie inside the true ones (within the tessellation tolerance)
    np.testing.assert_allclose(s.bounds, [list(bb.min), list(bb.max)], atol=2e-2)
    per = [int((s.tri_shape == s.shape_names.index(f"i{k}/box")).sum()) for k in (1, 2, 3)]
    assert per == [12, 12, 12]
    # one material per BSDF: the copies share the group's
    mats = {s.shape_names[i]: int(s.tri_material[s.tri_shape == i][0]) for i in range(len(s.shape_names))}
    assert mats["i1/ball"] == mats["i2/ball"] == mats["i3/ball"]


def test_direct_light_matches_mitsuba_pixel_by_pixel():
    from engine.direct import render_direct
    d = scene_dict()
    ours, _ = render_direct(Tracer(scene_from_dict(d, "inst", "test"), "local-stack", "cpu"), spp=256, seed=3)
    ref = mitsuba_image(d)
    # the control: one instance moved in Mitsuba's scene must be far worse
    moved = scene_dict()
    moved["i3"]["to_world"] = set_variant("scalar_rgb").ScalarTransform4f().translate([1.0, -0.8, 0.9]).scale(0.8)
    e, e_moved, mr = relmse(ours, ref), relmse(mitsuba_image(moved), ref), mean_ratio(ours, ref)
    print(f"instances: relMSE {e:.4f} (one instance moved: {e_moved:.4f}), mean ratio {mr:.4f}")
    assert e < 0.02 and abs(mr - 1) < 0.03 and e_moved > 2 * e


def test_xml_scene_with_instances_loads(tmp_path):
    from engine.scene.parse import load_xml
    xml = tmp_path / "inst.xml"
    xml.write_text("""<scene version="3.0.0">
  <shape type="shapegroup" id="g">
    <shape type="cube" id="c"><bsdf type="diffuse"/></shape>
  </shape>
  <shape type="instance" id="a"><ref id="g"/><transform name="to_world"><translate x="3"/></transform></shape>
  <shape type="instance" id="b"><ref id="g"/><transform name="to_world"><scale value="2"/></transform></shape>
  <sensor type="perspective"><film type="hdrfilm"><integer name="width" value="8"/>
    <integer name="height" value="8"/></film></sensor>
</scene>""")
    from engine.scene.convert import convert_mitsuba_scene
    mi = set_variant("scalar_rgb")
    p = load_xml(mi, xml)
    assert p.instances == 2
    s = convert_mitsuba_scene(mi, p.scene, "inst", str(xml))
    assert s.num_triangles == 24 and sorted(s.shape_names) == ["a/c", "b/c"]
    np.testing.assert_allclose(s.bounds, [[-2, -2, -2], [4, 2, 2]], atol=1e-6)


@pytest.mark.parametrize("case, match", [
    ("nested", "nested instancing is not supported"),
    ("sheared", "a sphere .* under a transform that shears or scales unevenly"),
])
def test_unsupported_instances_are_refused_in_one_line(case, match):
    mi = set_variant("scalar_rgb")
    T = mi.ScalarTransform4f
    d = {"type": "scene", "sensor": {"type": "perspective"},
         "g": {"type": "shapegroup", "s": {"type": "sphere"}},
         "i": {"type": "instance", "shapegroup": {"type": "ref", "id": "g"}, "to_world": T().scale([1, 2, 1])}}
    if case == "nested":
        d["g2"] = {"type": "shapegroup", "inner": {"type": "instance", "shapegroup": {"type": "ref", "id": "g"}}}
        d["i"] = {"type": "instance", "shapegroup": {"type": "ref", "id": "g2"}}
    with pytest.raises(SceneError, match=match) as e:  # (before Mitsuba's own refusal of nested instancing)
        scene_from_dict(d, "t", "test")
    assert "\n" not in str(e.value)


def test_scenes_check_counts_the_instances(tmp_path, capsys):
    from harness.cli import main
    xml = tmp_path / "inst.xml"
    xml.write_text("""<scene version="3.0.0">
  <shape type="shapegroup" id="g"><shape type="cube"><bsdf type="diffuse"/></shape></shape>
  <shape type="instance"><ref id="g"/></shape>
  <shape type="instance"><ref id="g"/><transform name="to_world"><translate y="3"/></transform></shape>
  <emitter type="constant"/>
  <sensor type="perspective"><film type="hdrfilm"><integer name="width" value="8"/>
    <integer name="height" value="8"/></film></sensor>
</scene>""")
    assert main(["scenes", "--check", str(xml)]) == 0
    out = capsys.readouterr().out
    assert "2 instance(s) flattened" in out and "triangles   24" in out and "loads: yes" in out
