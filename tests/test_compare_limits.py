"""``compare --max NAME=VALUE`` / ``--min NAME=VALUE``: compare as a CI check (issue 30).

Exit 1 and one line per limit exceeded, naming the metric; exit 0 and one line when every
limit holds; a bad limit is one ``error:`` line and exit 2 before any image is read."""
import json
import math

import numpy as np
import pytest

from harness import cli
from harness.report import compare
from engine import imageio


@pytest.fixture(scope="module")
def pair(tmp_path_factory):
    d = tmp_path_factory.mktemp("limits")
    rng = np.random.default_rng(30)
    ref = rng.random((16, 20, 3)).astype(np.float32)
    test = np.clip(ref * 1.05 + rng.normal(0, 0.02, ref.shape), 0, None).astype(np.float32)
    test_exr, _ = imageio.write_image(d / "render.exr", test)
    ref_exr, _ = imageio.write_image(d / "gt.exr", ref)
    return str(test_exr), str(ref_exr), compare.compare_files(test_exr, ref_exr)


def run(capsys, *argv):
    rc = cli.main(["compare", *argv])
    out, err = capsys.readouterr()
    return rc, out.splitlines(), err.splitlines()


def test_limits_met_exit_0(pair, capsys):
    test, ref, m = pair
    rc, out, err = run(capsys, test, ref, "--max", f"relMSE={2 * m['relMSE']}", "--max", f"flip={2 * m['FLIP']}",
                       "--min", f"ssim={m['SSIM'] - 0.1}")
    assert rc == 0, err
    assert [line.split()[0] for line in out[:len(m)]] == list(m)  # the metrics first, as without limits
    assert len(out) == len(m) + 1
    assert out[-1].startswith("compare: all 3 limit(s) held") and "relMSE <=" in out[-1] and "SSIM >=" in out[-1]


def test_limit_exceeded_exit_1_names_the_metric(pair, capsys):
    test, ref, m = pair
    lim = m["relMSE"] / 2
    rc, out, err = run(capsys, test, ref, "--max", f"RELMSE={lim}", "--max", f"FLIP={2 * m['FLIP']}")
    assert rc == 1
    failed = [line for line in out if line.startswith("compare:")]
    assert failed == [f"compare: relMSE {m['relMSE']:.6g} > {lim:.10g} (limit): failed"]  # FLIP held: not listed


def test_min_limit_exceeded(pair, capsys):
    test, ref, m = pair
    rc, out, _ = run(capsys, test, ref, "--min", "SSIM=0.9999")
    assert rc == 1
    assert out[-1] == f"compare: SSIM {m['SSIM']:.6g} < 0.9999 (limit): failed"


def test_mean_ratio_takes_a_band(pair, capsys):
    test, ref, m = pair  # test is ~5% brighter than ref
    assert run(capsys, test, ref, "--min", "mean_ratio=0.9", "--max", "mean_ratio=1.1")[0] == 0
    rc, out, _ = run(capsys, test, ref, "--min", "mean_ratio=0.95", "--max", "mean_ratio=1.01")
    assert rc == 1 and out[-1].startswith("compare: mean_ratio ") and "> 1.01 (limit)" in out[-1]


@pytest.mark.parametrize("arg, words", [
    ("--max=psnr=30", ['"psnr": metric unknown', "relMSE", "FLIP"]),
    ("--max=relMSE=nan", ["finite number"]),
    ("--max=relMSE=inf", ["finite number"]),
    ("--max=relMSE=abc", ["finite number"]),
    ("--max=relMSE", ["NAME=VALUE"]),
    ("--max=ssim=0.9", ["--min SSIM=0.9"]),
    ("--min=flip=0.1", ["--max FLIP=0.1"]),
])
def test_bad_limit_exit_2_before_reading_images(tmp_path, capsys, arg, words):
    missing = str(tmp_path / "missing.exr")  # the limit is refused before the images are looked at
    rc, out, err = run(capsys, missing, missing, arg)
    assert rc == 2 and out == []
    assert len(err) == 1 and err[0].startswith("error: --")
    for w in words:
        assert w in err[0]


def test_json_carries_the_verdict(pair, capsys):
    test, ref, m = pair
    rc, out, err = run(capsys, test, ref, "--json", "--max", f"relmse={m['relMSE'] / 2}", "--min", "SSIM=0.5")
    assert rc == 1
    data = json.loads("\n".join(out))  # stdout stays one JSON object; the lines go to stderr
    assert data["relMSE"] == pytest.approx(m["relMSE"])
    assert data["limits"] == [
        {"metric": "relMSE", "value": pytest.approx(m["relMSE"]), "limit": m["relMSE"] / 2, "kind": "max", "ok": False},
        {"metric": "SSIM", "value": pytest.approx(m["SSIM"]), "limit": 0.5, "kind": "min", "ok": True}]
    assert any(line.startswith("compare: relMSE") and line.endswith("failed") for line in err)
    rc, out, _ = run(capsys, test, ref, "--json")
    assert rc == 0 and "limits" not in json.loads(out[0])  # without limits: the object as before


def test_non_finite_metric_fails_its_limit(tmp_path, capsys):
    # a black reference: mean_ratio is +inf, which exceeds any upper limit (JSON null)
    ref_exr, _ = imageio.write_image(tmp_path / "black.exr", np.zeros((16, 16, 3), np.float32))
    test_exr, _ = imageio.write_image(tmp_path / "grey.exr", np.full((16, 16, 3), 0.5, np.float32))
    rc, out, err = run(capsys, str(test_exr), str(ref_exr), "--json", "--max", "mean_ratio=2")
    assert rc == 1
    assert json.loads(out[0])["limits"][0]["value"] is None
    assert err[-1] == "compare: mean_ratio inf > 2 (limit): failed"
    # NaN meets no limit, either way
    nan = compare.Limit("relMSE", 0.01, "max")
    assert not nan.ok(math.nan) and not compare.Limit("SSIM", 0.5, "min").ok(math.nan)
    v = compare.check_limits({"relMSE": math.nan}, [nan])
    assert v == [{"metric": "relMSE", "value": v[0]["value"], "limit": 0.01, "kind": "max", "ok": False}]


def test_parse_limits_library():
    lims = compare.parse_limits(["RelMse=1e-2", " flip = 0.05 "], ["Ssim=0.9"])
    assert lims == [compare.Limit("relMSE", 0.01, "max"), compare.Limit("FLIP", 0.05, "max"),
                    compare.Limit("SSIM", 0.9, "min")]
