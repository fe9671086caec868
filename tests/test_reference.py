"""Mitsuba ground truth: the `reference` verb, the store (stale/missing refusal) and bit-for-bit
regeneration of the committed CI references."""
import argparse
import json
import os
import shlex
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from engine.errors import PhotonbenchError
from engine.mitsuba_util import LLVM_HINT, variant_works
from engine.scene import load_scene
from harness.cli import reference as refverb
from engine.imageio import read_exr
from reference import store
from reference.render import photonbench_version
from reference.store import MissingReferenceError, Settings, StaleReferenceError, load_reference

ROOT = Path(__file__).resolve().parents[1]
TINY = ["cornell-box", "--width", "16", "--height", "16", "--spp", "4"]
TINY_NAME = "path_d8_16x16_spp4_s0"


def cli(argv):
    parser = argparse.ArgumentParser(prog="photonbench")
    sub = parser.add_subparsers(dest="verb", required=True)
    refverb.add_parser(sub)
    args = parser.parse_args(["reference", *map(str, argv)])
    return args.func(args)


@pytest.fixture(scope="module")
def tiny_root(tmp_path_factory):
    root = tmp_path_factory.mktemp("refs")
    assert cli([*TINY, "--root", root, "--no-progress"]) == 0
    return root


def fresh_copy(tiny_root, tmp_path) -> Path:
    root = tmp_path / "refs"
    shutil.copytree(tiny_root, root)
    return root


def edit_sidecar(root, **changes):
    p = root / "cornell-box" / f"{TINY_NAME}.json"
    meta = json.loads(p.read_text())
    meta.update(changes)
    p.write_text(json.dumps(meta))


def one_line_with_command(msg: str, *args):
    assert "\n" not in msg
    assert "python -m harness reference cornell-box" in msg
    for a in args:
        assert a in msg, (a, msg)


# -- the verb end to end ----------------------------------------------------------------------
def test_verb_writes_reference_set(tiny_root, capsys):
    d = tiny_root / "cornell-box"
    names = sorted(p.name for p in d.iterdir())
    assert names == sorted(f"{TINY_NAME}{s}" for s in (".exr", "_var.exr", ".png", ".json"))
    img, var, meta = load_reference("cornell-box", width=16, height=16, spp=4, root=tiny_root)
    assert img.shape == var.shape == (16, 16, 3)
    assert img.dtype == var.dtype == np.float32
    assert np.isfinite(img).all() and np.isfinite(var).all()
    assert (var >= 0).all() and var.max() > 0 and img.mean() > 0
    # spp=None picks the one on disk
    assert load_reference("cornell-box", width=16, height=16, root=tiny_root)[2]["spp"] == 4


def test_sidecar_contents(tiny_root):
    import drjit as dr
    import mitsuba as mi
    meta = json.loads((tiny_root / "cornell-box" / f"{TINY_NAME}.json").read_text())
    assert meta["mitsuba_version"] == mi.__version__ == "3.9.1"
    assert meta["drjit_version"] == dr.__version__
    assert meta["variant"] in ("cuda_ad_rgb", "llvm_ad_rgb", "scalar_rgb")
    assert (meta["integrator"], meta["max_depth"], meta["spp"], meta["seed"]) == ("path", 8, 4, 0)
    assert (meta["width"], meta["height"]) == (16, 16) and meta["resolution"] == [16, 16]
    assert meta["chunks"] * meta["chunk_spp"] == 4 and meta["chunks"] >= 2
    assert meta["render_seconds"] > 0
    assert meta["scene_hash"] == load_scene("cornell-box", 16, 16).content_hash()
    assert meta["photonbench_version"] == photonbench_version() != "unknown"
    from harness.provenance import git_commit  # the verb passes the code's commit in
    assert meta["git_commit"] == git_commit(required=False)
    assert meta["settings"] == TINY_NAME
    assert meta["files"]["image"]["sha256"] == store.file_sha256(tiny_root / "cornell-box" / f"{TINY_NAME}.exr")
    assert meta["command"].startswith("python -m harness reference cornell-box --integrator path --max-depth 8 "
                                      "--width 16 --height 16 --spp 4 --seed 0 --chunk-spp 2 --variant ")


def test_variance_is_between_chunk_estimate(tiny_root):
    """Two chunks a, b (seeds 0 and 1): image (a+b)/2, variance (a-b)^2/4."""
    from reference.mitsuba import load_mitsuba, render
    img, var, meta = load_reference("cornell-box", width=16, height=16, spp=4, root=tiny_root)
    ms = load_mitsuba("cornell-box", meta["variant"], 16, 16, {"type": "path", "max_depth": 8})
    a, _ = render(ms, 2, 0)
    b, _ = render(ms, 2, 1)
    a, b = a.astype(np.float64), b.astype(np.float64)
    np.testing.assert_allclose(img, (a + b) / 2, rtol=1e-6, atol=1e-7)
    np.testing.assert_allclose(var, (a - b) ** 2 / 4, rtol=1e-5, atol=1e-9)


def test_render_twice_is_bit_for_bit(tiny_root, tmp_path):
    assert cli([*TINY, "--root", tmp_path, "--no-progress"]) == 0
    for suffix in (".exr", "_var.exr"):
        a = read_exr(tiny_root / "cornell-box" / f"{TINY_NAME}{suffix}")
        b = read_exr(tmp_path / "cornell-box" / f"{TINY_NAME}{suffix}")
        assert np.array_equal(a, b)


def test_direct_integrator_and_chunks(tmp_path):
    assert cli(["cornell-box-point", "--integrator", "direct", "--width", "8", "--height", "8", "--spp", "8",
                "--chunk-spp", "2", "--root", tmp_path]) == 0
    img, var, meta = load_reference("cornell-box-point", integrator="direct", width=8, height=8, root=tmp_path)
    assert meta["settings"] == "direct_8x8_spp8_s0" and meta["max_depth"] is None
    assert meta["chunks"] == 4 and img.shape == (8, 8, 3) and (var >= 0).all()


@pytest.mark.parametrize("argv, message", [
    ([*TINY, "--spp", "1"], "--spp must be >= 2"),
    ([*TINY, "--chunk-spp", "3"], "--chunk-spp 3 must divide"),
    ([*TINY, "--chunk-spp", "4"], "at least 2 chunks"),
    ([*TINY, "--max-depth", "0"], "--max-depth must be"),
    ([*TINY, "--integrator", "direct", "--max-depth", "3"], "path integrator only"),
    ([*TINY, "--variant", "bogus_rgb"], "variant unknown"),
    ([*TINY, "--seed", "-1"], "--seed must be"),
    (["no-such-scene"], "not a built-in scene"),
])
def test_bad_input(tmp_path, argv, message):
    with pytest.raises(PhotonbenchError, match=message):
        cli([*argv, "--root", tmp_path])
    assert not any(tmp_path.rglob("*"))


def test_registered_in_harness_cli(tmp_path, capsys):
    from harness import cli as hcli
    sub = next(a for a in hcli.build_parser()._actions if isinstance(a, argparse._SubParsersAction))
    if "reference" not in sub.choices:
        pytest.skip("harness.cli does not register the reference verb yet")
    assert hcli.main(["reference", *TINY, "--root", str(tmp_path)]) == 0
    assert (tmp_path / "cornell-box" / f"{TINY_NAME}_var.exr").is_file()
    assert hcli.main(["reference", *TINY, "--spp", "1", "--root", str(tmp_path)]) == 2
    assert capsys.readouterr().err.startswith("error: --spp must be >= 2")


def test_cli_main_error_line(tmp_path, capsys):
    from harness.cli import main
    assert main(["reference", *TINY, "--spp", "1", "--root", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: --spp must be >= 2") and err.count("\n") == 1


# -- atomic output ----------------------------------------------------------------------------
def test_interrupt_leaves_no_file(tmp_path, monkeypatch):
    import engine.imageio as imageio

    def boom(*a, **k):
        raise KeyboardInterrupt
    monkeypatch.setattr(imageio, "write_png", boom)
    with pytest.raises(KeyboardInterrupt):
        cli([*TINY, "--root", tmp_path])
    assert [p for p in tmp_path.rglob("*") if p.is_file()] == []


def test_interrupt_during_render_keeps_old_reference(tiny_root, tmp_path, monkeypatch):
    import reference.mitsuba as rm
    root = fresh_copy(tiny_root, tmp_path)
    before = {p.name: p.read_bytes() for p in (root / "cornell-box").iterdir()}

    def boom(*a, **k):
        raise KeyboardInterrupt
    monkeypatch.setattr(rm, "render", boom)
    with pytest.raises(KeyboardInterrupt):
        cli([*TINY, "--root", root])
    after = {p.name: p.read_bytes() for p in (root / "cornell-box").iterdir()}
    assert after == before


# -- the store: stale / missing ---------------------------------------------------------------
def test_reference_path_and_settings_string(tmp_path):
    p = store.reference_path("cornell-box", integrator="path", max_depth=8, width=256, height=256, spp=1024,
                             root=tmp_path)
    assert p == tmp_path / "cornell-box" / "path_d8_256x256_spp1024_s0.exr"
    assert store.variance_path(p).name == "path_d8_256x256_spp1024_s0_var.exr"
    s = Settings("direct", None, 64, 32, 16, 3)
    assert s.string() == "direct_64x32_spp16_s3" and store.parse_settings(s.string()) == s
    assert store.parse_settings("path_dinf_8x8_spp2_s0").max_depth == -1
    assert store.reference_path("cornell-box", s).parent == store.ROOT / "cornell-box"


def test_missing_reference(tiny_root):
    with pytest.raises(MissingReferenceError) as e:
        load_reference("cornell-box", width=16, height=16, spp=64, root=tiny_root)
    one_line_with_command(str(e.value), "no reference for cornell-box/path_d8_16x16_spp64_s0",
                          "--spp 64", "--width 16 --height 16", f"--root {tiny_root}", f"found: {TINY_NAME}")
    with pytest.raises(MissingReferenceError) as e:
        load_reference("cornell-box", width=16, height=16, root=tiny_root / "nowhere")
    one_line_with_command(str(e.value), "--spp 1024")


def test_incomplete_reference(tiny_root, tmp_path):
    root = fresh_copy(tiny_root, tmp_path)
    (root / "cornell-box" / f"{TINY_NAME}_var.exr").unlink()
    with pytest.raises(MissingReferenceError) as e:
        load_reference("cornell-box", width=16, height=16, spp=4, root=root)
    one_line_with_command(str(e.value), "incomplete reference", "_var.exr")


@pytest.mark.parametrize("field, value", [("spp", 8), ("max_depth", 5), ("width", 32), ("seed", 1),
                                          ("integrator", "direct")])
def test_stale_settings(tiny_root, tmp_path, field, value):
    root = fresh_copy(tiny_root, tmp_path)
    edit_sidecar(root, **{field: value, **({"max_depth": None} if value == "direct" else {})})
    with pytest.raises(StaleReferenceError) as e:
        load_reference("cornell-box", width=16, height=16, spp=4, root=root)
    one_line_with_command(str(e.value), "stale reference", f"{field} ", "--spp 4 --seed 0")


def test_stale_scene_hash(tiny_root, tmp_path):
    root = fresh_copy(tiny_root, tmp_path)
    edit_sidecar(root, scene_hash="0123456789abcdef0123")
    with pytest.raises(StaleReferenceError) as e:
        load_reference("cornell-box", width=16, height=16, spp=4, root=root)
    one_line_with_command(str(e.value), "the scene changed", "0123456789abcdef0123", "--chunk-spp 2 --variant")
    # check_hash=False lets a caller look at it anyway
    assert load_reference("cornell-box", width=16, height=16, spp=4, root=root, check_hash=False)[0].shape == (16, 16, 3)


def test_inconsistent_files(tiny_root, tmp_path):
    from engine.imageio import write_exr
    root = fresh_copy(tiny_root, tmp_path)
    write_exr(root / "cornell-box" / f"{TINY_NAME}_var.exr", np.zeros((16, 16, 3), np.float32))
    with pytest.raises(StaleReferenceError) as e:
        load_reference("cornell-box", width=16, height=16, spp=4, root=root)
    one_line_with_command(str(e.value), "inconsistent reference", "_var.exr")


# -- the committed CI references -------------------------------------------------------------
COMMITTED = [("cornell-box", "path_d8_64x64_spp16384_s0"),
             ("cornell-box-point", "path_d8_64x64_spp16384_s0"),
             ("cornell-box-point", "direct_64x64_spp16384_s0"),
             ("cornell-glass", "path_d8_64x64_spp16384_s0"),
             ("cornell-glass", "path_d8_32x32_spp256_s0")]


def committed(scene, name):
    s = store.parse_settings(name)
    return s, load_reference(scene, integrator=s.integrator, max_depth=s.max_depth, width=s.width,
                             height=s.height, spp=s.spp, seed=s.seed)


@pytest.mark.parametrize("scene, name", COMMITTED)
def test_committed_reference_is_current(scene, name):
    """Fails (with the regenerate command) when a scene change made a committed reference stale."""
    s, (img, var, meta) = committed(scene, name)
    assert img.shape == var.shape == (s.height, s.width, 3)
    assert (var >= 0).all() and np.isfinite(img).all() and img.mean() > 0


def check_regenerates(scene, name, tmp_path):
    s, (img, var, meta) = committed(scene, name)
    if not variant_works(meta["variant"]):
        pytest.skip(f"reference rendered on {meta['variant']}, which does not work here: {LLVM_HINT}")
    # The recorded command, in a fresh process, as a user would run it.
    cmd = shlex.split(meta["command"])
    assert cmd[:3] == ["python", "-m", "harness"], meta["command"]
    r = subprocess.run([sys.executable, *cmd[1:], "--root", str(tmp_path), "--no-progress"], cwd=ROOT,
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-2000:]
    exr = store.reference_path(scene, s, root=tmp_path)
    paths = {"image": exr, "variance": store.variance_path(exr)}
    new = json.loads(store.sidecar_path(exr).read_text())
    new_img, new_var = read_exr(paths["image"]), read_exr(paths["variance"])
    same = np.array_equal(new_img, img) and np.array_equal(new_var, var)
    # Dr.Jit's LLVM packet width follows the CPU's vector extension (host.simd; sidecars written
    # before it was recorded say nothing, so they compare only where the renders agree).
    key = lambda m: (m["host"]["cpu"], m["host"].get("simd", "unrecorded"), m["mitsuba_version"])
    if not same and key(new) != key(meta):
        pytest.skip(f"not comparable bit for bit: rendered on {' / '.join(key(meta))}, this is "
                    f"{' / '.join(key(new))} (CPU / vector extension / Mitsuba)")
    assert same, (f"{scene}/{name} did not regenerate bit for bit: {meta['command']}; "  # what differs, for a rare failure
                  f"{int((new_img != img).any(-1).sum())} pixels differ (max {float(np.abs(new_img - img).max()):.3g}), "
                  f"variance in {int((new_var != var).any(-1).sum())}")
    assert new["files"] == meta["files"]  # the EXR bytes too


@pytest.mark.parametrize("scene, name", [("cornell-glass", "path_d8_32x32_spp256_s0"),
                                         ("cornell-box-point", "direct_64x64_spp16384_s0")])
def test_committed_reference_regenerates_bit_for_bit(scene, name, tmp_path):
    check_regenerates(scene, name, tmp_path)


@pytest.mark.slow
@pytest.mark.skipif(not os.environ.get("PHOTONBENCH_SLOW"), reason="~2 min on 2 cores; set PHOTONBENCH_SLOW=1")
@pytest.mark.parametrize("scene, name", [c for c in COMMITTED if c[1].startswith("path_d8_64x64")])
def test_committed_64x64_path_reference_regenerates_bit_for_bit(scene, name, tmp_path):
    check_regenerates(scene, name, tmp_path)
