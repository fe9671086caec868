"""EXR/PNG I/O, atomic writes, ``compare`` (library + CLI verb) and the imagecheck helper."""

from __future__ import annotations

import argparse
import json
import math
import os
import re

import numpy as np
import pytest

from harness.cli import compare as compare_verb
from harness.cli import main as cli_main
from harness.report import compare
from engine import imageio
from engine.imageio import ImageError
from harness.report.metrics import METRICS, MetricError

from imagecheck import assert_image_close


def no_temp_files(directory) -> bool:
    return not [p for p in os.listdir(directory) if p.endswith(".tmp")]


@pytest.fixture
def pair(tmp_path):
    rng = np.random.default_rng(3)
    ref = rng.random((16, 20, 3)).astype(np.float32)
    test = np.clip(ref * 1.05 + rng.normal(0, 0.02, ref.shape), 0, None).astype(np.float32)
    test_exr, _ = imageio.write_image(tmp_path / "render.exr", test)
    ref_exr, _ = imageio.write_image(tmp_path / "gt.exr", ref)
    return test_exr, ref_exr, test, ref


def cli(argv):
    parser = argparse.ArgumentParser(prog="photonbench")
    sub = parser.add_subparsers(dest="verb", required=True)
    compare_verb.add_parser(sub)
    args = parser.parse_args(argv)
    return args.func(args)


# --------------------------------------------------------------------------- imageio


def test_write_image_round_trip(tmp_path):
    rgb = np.random.default_rng(0).random((5, 7, 3)).astype(np.float32) * 4
    rgb[0, 0] = [np.nan, np.inf, -1.0]  # EXR keeps whatever the renderer produced
    exr, png = imageio.write_image(tmp_path / "sub" / "dir" / "img.exr", rgb)
    assert exr == tmp_path / "sub" / "dir" / "img.exr"
    assert png == exr.with_suffix(".png")
    back = imageio.read_exr(exr)
    assert back.dtype == np.float32 and back.shape == (5, 7, 3)
    np.testing.assert_array_equal(back, rgb)

    from PIL import Image

    with Image.open(png) as im:
        assert im.mode == "RGB" and im.size == (7, 5)
        np.testing.assert_array_equal(np.asarray(im), imageio.to_srgb8(rgb))
    assert sorted(os.listdir(exr.parent)) == ["img.exr", "img.png"]


def test_write_image_suffixless_and_half(tmp_path):
    rgb = np.full((2, 3, 3), 0.5, dtype=np.float32)
    exr, png = imageio.write_image(tmp_path / "plain", rgb, half=True)
    assert exr.name == "plain.exr" and png.name == "plain.png"
    np.testing.assert_array_equal(imageio.read_exr(exr), rgb)  # 0.5 is exact in half
    with pytest.raises(ImageError, match=r"\.exr path"):
        imageio.write_image(tmp_path / "x.png", rgb)


def test_to_srgb8_known_values():
    lin = np.array([[[0.0, 1.0, 0.5], [2.0, -1.0, 0.0031308]]], dtype=np.float32)
    # 0.5 -> 1.055 * 0.5**(1/2.4) - 0.055 = 0.7354 -> 187.5 -> 188; 0.0031308 -> 0.04045 -> 10
    assert imageio.to_srgb8(lin).tolist() == [[[0, 255, 188], [255, 0, 10]]]
    assert imageio.to_srgb8(lin, exposure=1.0)[0, 0, 2] == 255  # 0.5 * 2 = 1
    assert imageio.to_srgb8(np.full((1, 1, 3), np.nan))[0, 0].tolist() == [0, 0, 0]


def test_write_image_rejects_bad_arrays_and_writes_nothing(tmp_path):
    for bad in (np.zeros((4, 4)), np.zeros((4, 4, 4)), np.zeros((4, 4, 3), dtype=np.uint8)):
        with pytest.raises(ImageError):
            imageio.write_image(tmp_path / "bad.exr", bad)
    assert os.listdir(tmp_path) == []


def test_write_image_encode_failure_leaves_no_files(tmp_path, monkeypatch):
    def boom(_):
        raise RuntimeError("png encoder exploded")

    monkeypatch.setattr(imageio, "_encode_png", boom)
    with pytest.raises(RuntimeError, match="exploded"):
        imageio.write_image(tmp_path / "img.exr", np.zeros((2, 2, 3), np.float32))
    assert os.listdir(tmp_path) == []


def test_atomic_helpers(tmp_path):
    target = tmp_path / "a" / "b.json"
    assert imageio.write_atomic_text(target, '{"x": 1}\n') == target
    assert target.read_text() == '{"x": 1}\n'
    imageio.write_atomic_bytes(target, b"\x00\x01")
    assert target.read_bytes() == b"\x00\x01"
    assert os.listdir(target.parent) == ["b.json"]
    assert (target.stat().st_mode & 0o777) == (0o666 & ~_umask())

    # An error while writing keeps the old content and leaves no temp file.
    with pytest.raises(RuntimeError):
        with imageio.atomic_output(target, "w") as fh:
            fh.write("partial")
            raise RuntimeError("disk on fire")
    assert target.read_bytes() == b"\x00\x01"
    assert os.listdir(target.parent) == ["b.json"]


def _umask() -> int:
    old = os.umask(0)
    os.umask(old)
    return old


def test_read_exr_errors(tmp_path):
    missing = tmp_path / "nope.exr"
    with pytest.raises(ImageError, match=r"not found: .*nope\.exr"):
        imageio.read_exr(missing)

    text = tmp_path / "notes.exr"
    text.write_text("hello, not an image\n")
    with pytest.raises(ImageError, match=r"not an OpenEXR file .*notes\.exr"):
        imageio.read_exr(text)

    _, png = imageio.write_image(tmp_path / "img.exr", np.zeros((2, 2, 3), np.float32))
    with pytest.raises(ImageError, match="not an OpenEXR file"):
        imageio.read_exr(png)

    data = (tmp_path / "img.exr").read_bytes()
    trunc = tmp_path / "trunc.exr"
    trunc.write_bytes(data[: len(data) // 2])
    with pytest.raises(ImageError, match="cannot read EXR"):
        imageio.read_exr(trunc)

    import OpenEXR

    y_only = tmp_path / "lum.exr"
    OpenEXR.File({"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage},
                 {"Y": np.zeros((2, 2), np.float32)}).write(str(y_only))
    with pytest.raises(ImageError, match=r"has no R/G/B channel\(s\) \(found: Y\)"):
        imageio.read_exr(y_only)
    assert issubclass(ImageError, ValueError)


def test_read_exr_mitsuba_style_layout(tmp_path):
    """Half-float R,G,B + A + AOV layers, the layout of a Mitsuba hdrfilm with AOVs."""
    import OpenEXR

    rng = np.random.default_rng(1)
    planes = {c: rng.random((3, 4)).astype(np.float16) for c in "RGBA"}
    planes |= {f"albedo.{c}": np.full((3, 4), 0.25, np.float16) for c in "RGB"}
    planes["depth.T"] = np.ones((3, 4), np.float16)
    path = tmp_path / "mitsuba.exr"
    # (OpenEXR.File replaces the values of the dict it is given by Channel objects: pass a copy.)
    OpenEXR.File({"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage},
                 dict(planes)).write(str(path))
    rgb = imageio.read_exr(path)
    assert rgb.dtype == np.float32 and rgb.shape == (3, 4, 3)
    np.testing.assert_array_equal(rgb, np.stack([planes[c] for c in "RGB"], -1).astype(np.float32))
    np.testing.assert_array_equal(imageio.read_exr(path, layer="albedo"), np.full((3, 4, 3), 0.25))


def test_read_exr_real_mitsuba_output(tmp_path):
    mi = pytest.importorskip("mitsuba")
    rgba = np.random.default_rng(2).random((3, 5, 4)).astype(np.float32)
    bmp = mi.Bitmap(rgba, mi.Bitmap.PixelFormat.RGBA)
    for fmt, tol in ((mi.Struct.Type.Float32, 0), (mi.Struct.Type.Float16, 1e-3)):
        path = tmp_path / f"mi_{fmt.name}.exr"
        bmp.convert(mi.Bitmap.PixelFormat.RGBA, fmt, False).write(str(path))
        np.testing.assert_allclose(imageio.read_exr(path), rgba[..., :3], atol=tol)


# --------------------------------------------------------------------------- compare_files


def test_compare_files_metrics_and_panel(pair, tmp_path):
    test_exr, ref_exr, test, ref = pair
    out = tmp_path / "cmp"
    got = compare.compare_files(test_exr, ref_exr, out_dir=out)
    assert list(got) == list(METRICS)
    assert got["relMSE"] > 0 and got["mean_ratio"] == pytest.approx(test.mean() / ref.mean(), rel=1e-6)
    panel = out / "render_vs_gt.png"
    assert compare.panel_path(test_exr, ref_exr, out) == panel
    assert panel.is_file() and panel.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert os.listdir(out) == ["render_vs_gt.png"]

    same = compare.compare_files(ref_exr, ref_exr)
    assert same["relMSE"] == 0 and same["SSIM"] == pytest.approx(1.0)


def test_compare_files_errors(pair, tmp_path):
    test_exr, ref_exr, test, _ = pair
    with pytest.raises(ImageError, match=r"not found: .*missing\.exr"):
        compare.compare_files(tmp_path / "missing.exr", ref_exr)
    junk = tmp_path / "junk.exr"
    junk.write_bytes(b"P6 not really")
    with pytest.raises(ImageError, match="not an OpenEXR file"):
        compare.compare_files(test_exr, junk)

    small, _ = imageio.write_image(tmp_path / "small.exr", test[:8])
    with pytest.raises(MetricError, match=r"size mismatch: test is 20x8, reference is 20x16.*small\.exr"):
        compare.compare_files(small, ref_exr)

    nan_img = test.copy()
    nan_img[4, 9, 0] = np.nan
    bad, _ = imageio.write_image(tmp_path / "nan.exr", nan_img)
    with pytest.raises(MetricError, match=r"1 non-finite pixel.*x=9, y=4"):
        compare.compare_files(bad, ref_exr, out_dir=tmp_path / "never")
    assert not (tmp_path / "never").exists()


# --------------------------------------------------------------------------- CLI verb


def test_cli_text_output(pair, capsys):
    test_exr, ref_exr, _, _ = pair
    assert cli(["compare", str(test_exr), str(ref_exr)]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert [line.split()[0] for line in lines] == list(METRICS)
    expected = compare.compare_files(test_exr, ref_exr)
    for line in lines:
        name, value = line.split(" ")
        assert re.fullmatch(r"-?[0-9.e+-]+|inf|nan", value)
        assert value == f"{expected[name]:.6g}"


def test_cli_json_and_out(pair, tmp_path, capsys):
    test_exr, ref_exr, _, _ = pair
    out = tmp_path / "panels"
    assert cli(["compare", str(test_exr), str(ref_exr), "--json", "--out", str(out)]) == 0
    captured = capsys.readouterr()
    data = json.loads(captured.out)
    assert list(data) == list(METRICS)
    assert all(isinstance(v, float) for v in data.values())
    assert (out / "render_vs_gt.png").is_file()
    assert "render_vs_gt.png" in captured.err
    assert no_temp_files(out)


def test_cli_json_non_finite_is_null():
    assert json.loads(compare.format_metrics({"mean_ratio": math.inf, "RMSE": 0.5}, as_json=True)) == {
        "mean_ratio": None, "RMSE": 0.5}


def test_cli_errors_propagate_as_value_errors(pair, tmp_path):
    _, ref_exr, _, _ = pair
    with pytest.raises(ValueError, match="not found"):
        cli(["compare", str(tmp_path / "missing.exr"), str(ref_exr)])


def test_cli_main(pair, tmp_path, capsys):
    test_exr, ref_exr, _, _ = pair
    assert cli_main(["compare", str(test_exr), str(ref_exr)]) == 0
    assert capsys.readouterr().out.startswith("relMSE ")
    assert cli_main(["compare", str(tmp_path / "missing.exr"), str(ref_exr)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: image file not found") and err.count("\n") == 1


# --------------------------------------------------------------------------- imagecheck


def test_assert_image_close_passes_quietly(tmp_path):
    ref = np.full((4, 4, 3), 0.5, np.float32)  # smaller than SSIM's window: reported as NaN
    got = assert_image_close(ref * 1.01, ref, name="ok", relmse_max=1e-3, mean_ratio_tol=0.02,
                             out_dir=tmp_path / "ev")
    assert got["relMSE"] == pytest.approx(0.005**2 / 0.26, rel=1e-4)
    assert math.isnan(got["SSIM"])
    assert not (tmp_path / "ev").exists()


def test_assert_image_close_failure_writes_evidence(tmp_path):
    ref = np.full((12, 12, 3), 0.5, np.float32)
    test = ref * 1.2
    with pytest.raises(AssertionError) as info:
        assert_image_close(test, ref, name="cornell/pm", relmse_max=1e-3, mean_ratio_tol=0.05,
                           out_dir=tmp_path)
    msg = str(info.value)
    assert re.search(r"relMSE 0\.03846\d* > 0\.001", msg)  # 0.1^2 / 0.26 (float32 0.6)
    assert "mean_ratio 1.2 outside 1 +/- 0.05" in msg
    assert "FLIP=" in msg and "CIEDE2000=" in msg
    expected = {f"cornell_pm_{s}" for s in
                ("test.exr", "test.png", "ref.exr", "ref.png", "relerr.exr", "relerr.png", "panel.png")}
    assert set(os.listdir(tmp_path)) == expected
    for name in expected:
        assert str(tmp_path / name) in msg
    np.testing.assert_array_equal(imageio.read_exr(tmp_path / "cornell_pm_test.exr"), test)


def test_assert_image_close_nan_and_shape(tmp_path):
    ref = np.ones((4, 4, 3), np.float32)
    bad = ref.copy()
    bad[1, 2] = np.nan
    with pytest.raises(AssertionError, match=r"non-finite pixel.*x=2, y=1"):
        assert_image_close(bad, ref, name="nan", out_dir=tmp_path)
    assert (tmp_path / "nan_panel.png").is_file()
    with pytest.raises(AssertionError, match="size mismatch"):
        assert_image_close(ref[:2], ref, name="size", out_dir=tmp_path)
    assert (tmp_path / "size_test.exr").is_file() and not (tmp_path / "size_panel.png").exists()
