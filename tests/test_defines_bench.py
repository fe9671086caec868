"""`bench --define` and `estimator-study --define` (issue 32): an XML scene's `$name` parameters
reach every scene load of the bench (ours and Mitsuba's peer rows), the rows record them and
they are part of the points' keys; a parameter left without a value, or a define on a built-in
scene, stops the run in one line before anything is written; the estimator study uses the
defines its committed reference was rendered with and refuses others."""
import json

import pandas as pd
import pytest

from harness.cli import main


def run_cli(*args):
    return main([str(a) for a in args])


def write_scene(path):
    """A rectangle of half-size `$size` (no <default>: a define is needed) and reflectance `$refl`
    (default 0.5) facing a perspective camera at 16x12, lit by a point light; the sensor's sample
    count `$spp` needs no define."""
    path.write_text("""<scene version="3.0.0">
  <default name="refl" value="0.5"/>
  <sensor type="perspective">
    <float name="fov" value="40"/>
    <transform name="to_world"><lookat origin="0, 0, 4" target="0, 0, 0" up="0, 1, 0"/></transform>
    <sampler type="independent"><integer name="sample_count" value="$spp"/></sampler>
    <film type="hdrfilm"><integer name="width" value="16"/><integer name="height" value="12"/></film>
  </sensor>
  <shape type="rectangle">
    <bsdf type="diffuse"><rgb name="reflectance" value="$refl"/></bsdf>
    <transform name="to_world"><scale value="$size"/></transform>
  </shape>
  <emitter type="point"><point name="position" value="0, 0, 2"/></emitter>
</scene>
""")
    return path


def write_experiment(path, scene, mitsuba=False):
    """A tiny `rays` experiment over `scene` (primary+shadow: the shadow rays cast follow the
    rectangle's size), with a Mitsuba peer block where asked."""
    peer = '\n[[grid]]\nkind = "mitsuba-rays"\nray_type = ["primary"]\n' if mitsuba else ""
    path.write_text(f"""[experiment]
name = "defines-mini"
kind = "rays"
description = "bench --define on a tiny XML scene"
reference = "none"

[fixed]
scene = "{scene}"
width = 16
height = 12
device = "cpu"
repeats = 1
warmup = 0

[[grid]]
strategy = ["local-stack"]
layout = ["uber"]
ray_type = ["primary+shadow"]
{peer}
[tiny]
device = "cpu"
""")
    return path


@pytest.fixture
def scene_and_toml(tmp_path):
    from engine.mitsuba_util import best_variant
    scene = write_scene(tmp_path / "panel.xml")
    mitsuba = best_variant(prefer_cuda=False) != "scalar_rgb"  # peer rows need a vectorised variant
    return scene, write_experiment(tmp_path / "mini.toml", scene, mitsuba), mitsuba


def test_bench_rows_record_the_defines_and_measure_the_scene_with_them(scene_and_toml, tmp_path):
    scene, toml, mitsuba = scene_and_toml
    small, large = tmp_path / "small.csv", tmp_path / "large.csv"
    assert run_cli("bench", toml, "--tiny", "--out", small, "--define", "size=0.5") == 0
    assert run_cli("bench", toml, "--tiny", "--out", large, "-D", "size=1.5", "-D", "refl=0.2") == 0
    a, b = pd.read_csv(small, dtype={"defines": str}), pd.read_csv(large, dtype={"defines": str})
    for df, want in ((a, {"size": "0.5"}), (b, {"size": "1.5", "refl": "0.2"})):
        assert len(df) == (2 if mitsuba else 1)
        assert "error" not in df or df["error"].isna().all(), df["error"].dropna().tolist()
        assert [json.loads(d) for d in df["defines"]] == [want] * len(df)
        assert all(json.loads(k)["defines"] == want for k in df["point_key"])  # --resume tells them apart
        assert df["validated"].astype(bool).all()
    ra, rb = (df[df["kind"] == "rays"].iloc[0] for df in (a, b))
    # 192 camera rays either way; a larger rectangle covers more pixels: more shadow rays cast
    assert ra["rays"] - 192 < rb["rays"] - 192 and rb["rays"] == 2 * 192
    if mitsuba:  # Mitsuba loaded the scene with the same defines: its hits agree with ours
        for df in (a, b):
            peer = df[df["kind"] == "mitsuba-rays"].iloc[0]
            assert peer["mismatches"] == 0 and bool(peer["validated"])


def test_bench_without_a_value_stops_before_anything_is_written(scene_and_toml, tmp_path, capsys):
    scene, toml, _ = scene_and_toml
    out = tmp_path / "r.csv"
    assert run_cli("bench", toml, "--tiny", "--out", out) == 2  # $size has no <default>
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: ") and "$size" in err[0] and "--define size=VALUE" in err[0]
    assert not out.exists()
    assert run_cli("bench", toml, "--tiny", "--out", out, "-D", "refl=0.3") == 2  # a default does not serve $size
    assert "--define size=VALUE" in capsys.readouterr().err and not out.exists()
    assert run_cli("bench", toml, "--tiny", "--out", out, "-D", "size=1", "-D", "colour=red") == 2
    err = capsys.readouterr().err
    assert "--define colour=red" in err and "no parameter $colour" in err and not out.exists()
    assert run_cli("bench", toml, "--tiny", "--out", out, "-D", "oops") == 2
    assert "expected NAME=VALUE" in capsys.readouterr().err and not out.exists()


def test_bench_define_on_a_builtin_scene_is_refused(tmp_path, capsys):
    toml = tmp_path / "builtin.toml"
    write_experiment(toml, "cornell-box")
    out = tmp_path / "r.csv"
    assert run_cli("bench", toml, "--tiny", "--out", out, "-D", "size=1") == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "only Mitsuba XML scenes have $name parameters" in err[0]
    assert not out.exists()


def test_bench_list_shows_the_defines(scene_and_toml, capsys):
    _, toml, _ = scene_and_toml
    assert run_cli("bench", toml, "--tiny", "--list", "-D", "size=2") == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert lines and all('defines={"size": "2"}' in line for line in lines)


def test_estimator_study_define_on_a_builtin_scene_is_refused(tmp_path, capsys):
    out = tmp_path / "est"
    assert run_cli("estimator-study", "cornell-box", "--tiny", "--out-dir", out, "-D", "size=1") == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: ") and "only Mitsuba XML scenes have $name parameters" in err[0]
    assert not out.exists()


@pytest.fixture
def committed(tmp_path, monkeypatch):
    """An XML scene with a 16x12 path reference rendered with --define size=1.5 in a reference
    root of its own (reference.store.ROOT pointed there for the study's lookup)."""
    from engine.mitsuba_util import LLVM_HINT, best_variant
    if best_variant(prefer_cuda=False) == "scalar_rgb":
        pytest.skip(f"a reference render in seconds needs a vectorised Mitsuba variant: {LLVM_HINT}")
    from reference import store
    root = tmp_path / "refs"
    scene = write_scene(tmp_path / "panel.xml")
    assert run_cli("reference", scene, "--spp", 4, "--max-depth", 3, "--root", root, "--no-progress",
                   "-D", "size=1.5") == 0
    meta = json.loads(next((root / "panel").glob("*.json")).read_text())
    assert meta["defines"] == {"size": "1.5"}
    monkeypatch.setattr(store, "ROOT", root)
    return scene


def test_estimator_study_refuses_defines_other_than_the_references(committed, tmp_path, capsys):
    out = tmp_path / "est"
    for given, words in (((), "no --define"), (("-D", "size=0.7"), "--define size=0.7"),
                         (("-D", "size=1.5", "-D", "refl=0.2"), "--define refl=0.2 --define size=1.5")):
        assert run_cli("estimator-study", committed, "--tiny", "--out-dir", out, "--estimators", "nee", *given) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith("error: "), err
        assert f"rendered with --define size=1.5, the study is given {words}: give the same" in err[0], err
    assert not out.exists()


def test_estimator_study_runs_with_the_references_defines(committed, tmp_path):
    from harness.studies import estimator_study as es
    out = tmp_path / "est"
    assert run_cli("estimator-study", committed, "--tiny", "--out-dir", out, "--estimators", "nee",
                   "--budget", 0.05, "-D", "size=1.5") == 0
    df = es.read_results(out)
    assert list(df.columns) == list(es.COLUMNS) and list(df.variant) == ["nee"]
    assert json.loads(df.defines.iloc[0]) == {"size": "1.5"} and (df.width == 16).all() and (df.height == 12).all()
    assert df.reference.iloc[0] == "path_d3_16x12_spp4_s0"
    assert (out / "panel-nee.exr").is_file() and (out / "panel-panel.png").is_file()  # named after the file's stem
    text = (out / "README.md").read_text()
    assert "--define size=1.5" in text and "reference/panel/path_d3_16x12_spp4_s0.exr" in text
