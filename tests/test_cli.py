"""CLI: verbs work end to end; bad input gives one line `error: ...`, exit 2, no output file."""
import subprocess
import sys

import numpy as np
import pytest

from conftest import ROOT
from harness.cli import main


def run_cli(*args):
    return main([str(a) for a in args])


def test_scenes_lists(capsys):
    assert run_cli("scenes") == 0
    out = capsys.readouterr().out
    assert "cornell-box" in out and "conference" in out and "chairs-N" in out


def test_trace_writes_npz(tmp_path, capsys):
    out = tmp_path / "hits.npz"
    assert run_cli("trace", "cornell-box", "--device", "cpu", "--width", 24, "--height", 16, "--out", out, "--stats") == 0
    z = np.load(out)
    assert z["t"].shape == (16, 24) and z["t"].dtype == np.float32
    assert z["prim"].shape == (16, 24) and z["prim"].dtype == np.int32
    assert z["normal"].shape == (16, 24, 3)
    assert (np.isinf(z["t"]) == (z["prim"] < 0)).all()
    text = capsys.readouterr().out
    assert "Mrays/s" in text and "nodes" in text


def test_trace_takes_true_false_parameters(tmp_path, capsys):
    """--param values are strings: a true/false parameter takes the command line's words (the
    same hits bit for bit: prefetch and origin_leaf change the walk, not the leaves it visits)."""
    base = ["trace", "cornell-box", "--device", "cpu", "--width", 16, "--height", 16, "--strategy", "ropes"]
    assert run_cli(*base, "--out", tmp_path / "a.npz") == 0
    assert run_cli(*base, "--param", "prefetch=true", "--param", "origin_leaf=off", "--out", tmp_path / "b.npz") == 0
    a, b = np.load(tmp_path / "a.npz"), np.load(tmp_path / "b.npz")
    np.testing.assert_array_equal(a["prim"], b["prim"])
    np.testing.assert_array_equal(a["t"], b["t"])


def test_render_writes_exr_and_png(tmp_path, capsys):
    out = tmp_path / "img.exr"
    assert run_cli("render", "cornell-box-point", "--device", "cpu", "--width", 16, "--height", 16, "--spp", 2, "--out", out) == 0
    assert out.exists() and out.with_suffix(".png").exists()
    from engine.imageio import read_exr
    img = read_exr(out)
    assert img.shape == (16, 16, 3) and img.mean() > 0


def test_render_in_the_split_layout(tmp_path, capsys):
    out = tmp_path / "img.exr"
    assert run_cli("render", "cornell-box", "--strategy", "short-stack/split", "--photons", "20K", "--device", "cpu",
                   "--width", 16, "--height", 16, "--out", out) == 0
    assert "short-stack/split" in capsys.readouterr().out
    from engine.imageio import read_exr
    assert read_exr(out).mean() > 0


BAD = [
    (["trace", "no-such-scene", "--out", "{o}.npz"], "not a built-in scene"),
    (["trace", "{d}/missing.xml", "--out", "{o}.npz"], "not found"),
    (["trace", "{d}/bad.xml", "--out", "{o}.npz"], "could not load"),
    (["trace", "{d}/sphere.py", "--out", "{o}.npz"], "unsupported plugin"),
    (["trace", "cornell-box", "--width", "0", "--out", "{o}.npz"], "resolution must be positive"),
    (["trace", "cornell-box", "--width", "100000", "--height", "100000", "--out", "{o}.npz"], "too large"),
    (["trace", "cornell-box", "--strategy", "bogus", "--out", "{o}.npz"], "strategy unknown"),
    (["trace", "cornell-box", "--device", "tpu:3", "--out", "{o}.npz"], "device unknown"),
    (["trace", "cornell-box", "--device", "cuda:7", "--out", "{o}.npz"], "not available"),
    (["render", "cornell-box", "--out", "{o}.jpg"], "expected a .exr"),
    (["render", "cornell-box", "--device", "cpu", "--width", "8", "--height", "8", "--photons", "0", "--out", "{o}.exr"], "photons must be > 0"),
    (["render", "cornell-box", "--device", "cpu", "--width", "8", "--height", "8", "--radius", "-1", "--out", "{o}.exr"], "radius must be > 0"),
    (["render", "cornell-box", "--device", "cpu", "--width", "8", "--height", "8", "--memory-budget", "100", "--out", "{o}.exr"], "too small for one block"),
    (["render", "{d}/dark.py", "--device", "cpu", "--out", "{o}.exr"], "no lights"),
    (["trace", "cornell-box", "--strategy", "warp-bvh/split", "--out", "{o}.npz"], "does not run in the split layout"),
    (["trace", "cornell-box", "--strategy", "ropes", "--param", "prefetch=maybe", "--out", "{o}.npz"],
     "prefetch must be true or false"),
]


@pytest.mark.parametrize("argv, message", BAD)
def test_bad_input_one_line_error(tmp_path, capsys, argv, message):
    (tmp_path / "bad.xml").write_text("<scene version='3.0.0'><shape type=")
    (tmp_path / "dark.py").write_text(
        "scene = {'type': 'scene', 'box': {'type': 'cube'}, 'sensor': {'type': 'perspective', "
        "'film': {'type': 'hdrfilm', 'width': 8, 'height': 8}}}\n")
    (tmp_path / "sphere.py").write_text(  # spheres are tessellated now; a hair BSDF is not supported
        "scene = {'type': 'scene', 'ball': {'type': 'sphere', 'bsdf': {'type': 'hair'}}, "
        "'sensor': {'type': 'perspective'}}\n")
    argv = [a.format(d=tmp_path, o=tmp_path / "out") for a in argv]
    assert run_cli(*argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: ") and message in err[0], err
    assert not list(tmp_path.glob("out*")), "no partial output"


def test_strategies_and_kernels_verbs(capsys):
    assert run_cli("strategies") == 0
    out = capsys.readouterr().out
    assert "short-stack/split" in out and "warp-bvh/uber" in out and "depth=3" in out
    assert run_cli("kernels", "--strategy", "local-stack/split", "--device", "cpu") == 0
    out = capsys.readouterr().out
    assert "kd_traverse" in out and "intersect_leaves" in out  # registers are NaN on the CPU


def test_module_entry_point_help():
    r = subprocess.run([sys.executable, "-m", "harness", "trace", "--help"], cwd=ROOT, capture_output=True, text=True)
    assert r.returncode == 0 and "--strategy" in r.stdout


def test_kd_builder_option(tmp_path, capsys):
    """--kd-builder gpu: the Warp builder's tree (here on Warp's CPU device), the same hits;
    an unknown builder: one line listing the known ones, exit 2, no file."""
    a, b = tmp_path / "cpu.npz", tmp_path / "gpu.npz"
    for builder, out in (("cpu", a), ("gpu", b)):
        assert run_cli("trace", "cornell-glass", "--device", "cpu", "--width", 24, "--height", 16,
                       "--kd-builder", builder, "--out", out) == 0
    za, zb = np.load(a), np.load(b)
    assert np.array_equal(za["prim"], zb["prim"]) and np.array_equal(za["t"], zb["t"])
    capsys.readouterr()
    bad = tmp_path / "bad.npz"
    assert run_cli("trace", "cornell-box", "--device", "cpu", "--kd-builder", "numpy", "--out", bad) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "kd-tree builder unknown (known: auto, cpu, gpu)" in err and not bad.exists()
