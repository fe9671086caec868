"""Scenes as people write them for Mitsuba (issue 32): `$name` parameters with --define, the
scene's integrator ignored, and `scenes --check FILE`."""
import logging

import numpy as np
import pytest

from engine.errors import SceneError
from engine.scene import load_scene
from harness.cli import main


def run_cli(*args):
    return main([str(a) for a in args])


def write_scene(path, integrator="", bsdf='<bsdf type="diffuse"/>', size='value="1.5"', defaults=""):
    """A rectangle facing a perspective camera, lit by a point light; the sensor's sample count
    is `$spp` with no <default>, as scenes written for Mitsuba's command line have it."""
    path.write_text(f"""<scene version="3.0.0">
  {defaults}
  {integrator}
  <sensor type="perspective">
    <float name="fov" value="40"/>
    <transform name="to_world"><lookat origin="0, 0, 4" target="0, 0, 0" up="0, 1, 0"/></transform>
    <sampler type="independent"><integer name="sample_count" value="$spp"/></sampler>
    <film type="hdrfilm"><integer name="width" value="16"/><integer name="height" value="12"/></film>
  </sensor>
  <shape type="rectangle" id="panel">
    {bsdf}
    <transform name="to_world"><scale {size}/></transform>
  </shape>
  <emitter type="point"><point name="position" value="0, 0, 2"/></emitter>
</scene>
""")
    return path


def test_sample_count_parameter_needs_no_define(tmp_path):
    s = load_scene(str(write_scene(tmp_path / "spp.xml")), use_cache=False)
    assert s.num_triangles == 2 and (s.camera.width, s.camera.height) == (16, 12)


def test_film_size_parameter_takes_width_and_height(tmp_path):
    p = tmp_path / "res.xml"
    write_scene(p)
    p.write_text(p.read_text().replace('value="16"', 'value="$resx"').replace('value="12"', 'value="$resy"'))
    s = load_scene(str(p), 20, 10, use_cache=False)
    assert (s.camera.width, s.camera.height) == (20, 10)
    assert load_scene(str(p), use_cache=False).camera.width == 768  # hdrfilm's own default


def test_shape_parameter_without_default_is_refused_then_defined(tmp_path, capsys):
    p = write_scene(tmp_path / "w.xml", size='value="$width"')
    with pytest.raises(SceneError, match=r"\$width .*--define width=VALUE"):
        load_scene(str(p), use_cache=False)
    out = tmp_path / "hits.npz"
    argv = ["trace", p, "--device", "cpu", "--out", out]
    assert run_cli(*argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: ") and "$width" in err[0] and "--define width=VALUE" in err[0]
    assert not out.exists()
    assert run_cli(*argv, "--define", "width=2") == 0
    assert np.load(out)["prim"].max() >= 0
    # A <default> in the file serves too, and --define overrides it.
    write_scene(p, size='value="$width"', defaults='<default name="width" value="1"/>')
    assert load_scene(str(p), use_cache=False).num_triangles == 2


def test_define_of_no_parameter_is_refused(tmp_path, capsys):
    p = write_scene(tmp_path / "s.xml")
    assert run_cli("trace", p, "--device", "cpu", "--out", tmp_path / "h.npz", "--define", "colour=red") == 2
    err = capsys.readouterr().err
    assert "--define colour=red" in err and "no parameter $colour" in err
    assert run_cli("trace", "cornell-box", "--device", "cpu", "--out", tmp_path / "h.npz", "-D", "a=1") == 2
    assert "only Mitsuba XML scenes" in capsys.readouterr().err
    assert run_cli("trace", p, "--device", "cpu", "--out", tmp_path / "h.npz", "--define", "oops") == 2
    assert "expected NAME=VALUE" in capsys.readouterr().err


def test_defines_change_the_cache_key(tmp_path):
    p = write_scene(tmp_path / "w.xml", size='value="$width"')
    a = load_scene(str(p), defines={"width": "1"})
    b = load_scene(str(p), defines={"width": "2"})
    assert a.content_hash() != b.content_hash()
    np.testing.assert_allclose(b.bounds, 2 * a.bounds)
    assert load_scene(str(p), defines={"width": "1"}).content_hash() == a.content_hash()  # from the cache


@pytest.mark.parametrize("integrator", ["direct_projective", "path", "stokes"])
def test_scene_integrator_is_ignored(tmp_path, caplog, integrator):
    p = write_scene(tmp_path / f"{integrator}.xml",
                    integrator=f'<integrator type="{integrator}"><integer name="max_depth" value="5"/></integrator>')
    with caplog.at_level(logging.INFO, logger="photonbench"):
        s = load_scene(str(p), use_cache=False)
    assert s.num_triangles == 2 and s.max_depth == 5  # its max_depth is still the scene's
    assert f"integrator '{integrator}' is ignored" in caplog.text


def test_dict_scene_integrator_is_ignored(tmp_path, caplog):
    py = tmp_path / "d.py"
    py.write_text("import mitsuba as mi\nscene = mi.cornell_box()\n"
                  "scene['integrator'] = {'type': 'direct_projective'}\n")
    with caplog.at_level(logging.INFO, logger="photonbench"):
        assert load_scene(str(py), use_cache=False).num_triangles == 36
    assert "integrator 'direct_projective' is ignored" in caplog.text


def test_verbose_note_names_the_integrator(tmp_path, caplog):
    """The note comes with every load, also from the cache (pytest's handler takes it from -v's)."""
    p = write_scene(tmp_path / "dp.xml", integrator='<integrator type="direct_projective"/>')
    for _ in range(2):
        caplog.clear()
        with caplog.at_level(logging.INFO, logger="photonbench"):
            assert run_cli("-v", "trace", p, "--device", "cpu", "--out", tmp_path / "h.npz") == 0
        assert "integrator 'direct_projective' is ignored" in caplog.text


def test_check_lists_contents_of_a_good_scene(tmp_path, capsys):
    p = write_scene(tmp_path / "good.xml", integrator='<integrator type="direct_projective"/>',
                    size='value="$width"')
    assert run_cli("scenes", "--check", p, "--define", "width=2", "--width", 32, "--height", 24) == 0
    out = capsys.readouterr().out
    assert "loads: yes" in out.splitlines()[-1]
    for text in ("rectangle 1", "triangles   2", "diffuse 1", "point 1", "perspective", "film 16x12",
                 "rendered at 32x24", "width=2 (--define)", "spp=1 (sensor sample count", "direct_projective"):
        assert text in out, (text, out)


def test_check_refused_scene(tmp_path, capsys):
    p = write_scene(tmp_path / "hair.xml", bsdf='<bsdf type="hair"/>')
    assert run_cli("scenes", "--check", p) == 2
    cap = capsys.readouterr()
    assert "hair 1" in cap.out and cap.out.splitlines()[-1] == "loads: no"
    err = cap.err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: ") and "unsupported plugin" in err[0] and "Hair" in err[0]
    # A parameter without a value: nothing loads, the same one line.
    assert run_cli("scenes", "--check", write_scene(tmp_path / "w.xml", size='value="$width"')) == 2
    cap = capsys.readouterr()
    assert cap.out.splitlines()[-1] == "loads: no" and "--define width=VALUE" in cap.err
    assert run_cli("scenes", "--define", "a=1") == 2  # options of --check without it
    assert "go with --check" in capsys.readouterr().err


def test_relative_file_names_resolve_against_the_xml_folder(tmp_path, monkeypatch):
    """Mitsuba's parser is given the file's folder, as mi.load_file does, and the resolver is
    left as it was."""
    import mitsuba as mi
    from engine.scene.builtin import box_mesh, write_ply
    (tmp_path / "meshes").mkdir()
    write_ply(tmp_path / "meshes" / "box.ply", *box_mesh([0, 0, 0], [1, 1, 1], 1))
    p = write_scene(tmp_path / "rel.xml", integrator='<integrator type="direct_projective"/>')
    p.write_text(p.read_text().replace(
        "</scene>", '<shape type="ply"><string name="filename" value="meshes/box.ply"/><bsdf type="diffuse"/></shape>\n</scene>'))
    monkeypatch.chdir(tmp_path.parent)
    load_scene(str(p), use_cache=False)  # sets the variant
    fr = mi.file_resolver()
    before = [str(fr[i]) for i in range(len(fr))]
    assert load_scene(str(p), use_cache=False).num_triangles == 2 + 12
    assert [str(fr[i]) for i in range(len(fr))] == before


def test_equal_time_takes_defines(tmp_path, capsys):
    """The equal-time study loads an XML scene with --define for both renderers (Mitsuba's
    reference and the photon mapper); without the value it stops in one line."""
    import pandas as pd
    p = write_scene(tmp_path / "eq.xml", size='value="$width"')
    out = tmp_path / "et"
    assert run_cli("equal-time", str(p), "--tiny", "--device", "cpu", "--out-dir", str(out)) == 2
    assert "--define width=VALUE" in capsys.readouterr().err
    assert run_cli("equal-time", str(p), "--tiny", "--device", "cpu", "--out-dir", str(out), "-D", "width=1.5") == 0
    rows = pd.read_csv(out / "eq.csv")
    assert len(rows) and rows["relMSE"].notna().all()
