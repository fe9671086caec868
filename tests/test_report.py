"""Fits of figure 7 and the report: every experiment's tiny run becomes a README with the
paper's numbers beside ours and its plots; errors and failed validation are shown."""
import math
import re

import numpy as np
import pytest

from engine.errors import PhotonbenchError
from harness import fits, report
from harness.bench import load_experiment, run_experiment
from test_bench import EXPECTED, FAKE_MEASURES, MINIMAL, fake_rays, write_toml

CHAIRS = 1464 * 4 ** np.arange(6)   # the paper's scene sizes
PLOTS = {"table": "fps.png", "stages": "stages.png", "scaling": "scaling.png", "photons": "photons.png",
         "kernels": "registers.png"}


# -- fits -----------------------------------------------------------------------------------
@pytest.mark.parametrize("power", fits.POWERS)
@pytest.mark.parametrize("method", fits.METHODS)
def test_fit_recovers_a_on_exact_data(power, method):
    a = 183.0
    fps = a / np.log(CHAIRS) ** power
    f = fits.fit(CHAIRS, fps, power, method)
    assert f.a == pytest.approx(a, rel=1e-12)
    assert f.r2 == pytest.approx(1.0, abs=1e-12)
    assert f.points == 6
    np.testing.assert_allclose(f.predict(CHAIRS), fps, rtol=1e-12)


def test_anchored_fit_goes_through_the_first_point_in_any_order():
    fps = np.array([25.0, 21.0, 17.5, 14.0, 11.0, 8.0])
    order = np.array([3, 0, 5, 1, 4, 2])
    for power in fits.POWERS:
        f = fits.fit(CHAIRS[order], fps[order], power, "anchored")
        assert f.a == pytest.approx(25.0 * math.log(1464) ** power)
        assert f.predict(1464) == pytest.approx(25.0)
        assert f.r2 < 1.0


def test_lsq_beats_anchored_and_the_right_model_wins():
    rng = np.random.default_rng(1)
    fps = 150.0 / np.log(CHAIRS) * (1 + 0.01 * rng.standard_normal(6))
    by = {(f.power, f.method): f for f in fits.fit_all(CHAIRS, fps)}
    assert len(by) == 4
    for p in fits.POWERS:
        assert by[(p, "lsq")].r2 >= by[(p, "anchored")].r2 - 1e-12
    assert by[(1, "lsq")].r2 > 0.99 > by[(2, "lsq")].r2
    assert by[(1, "lsq")].a == pytest.approx(150.0, rel=0.02)


def test_r2_undefined_for_one_point_and_bad_input_rejected():
    f = fits.fit([1464], [25.0], 1, "anchored")
    assert f.a == pytest.approx(25 * math.log(1464)) and math.isnan(f.r2)
    with pytest.raises(ValueError, match="> 1"):
        fits.fit([1, 100], [3.0, 2.0])
    with pytest.raises(ValueError, match="power"):
        fits.fit(CHAIRS, np.ones(6), 3)
    with pytest.raises(ValueError, match="method"):
        fits.fit(CHAIRS, np.ones(6), 1, "median")
    with pytest.raises(ValueError, match="finite"):
        fits.fit(CHAIRS, [1, 2, 3, 4, 5, math.nan])
    with pytest.raises(ValueError):
        fits.fit(CHAIRS, [1.0, 2.0])


# -- the report -----------------------------------------------------------------------------
def _run(exp, tmp_path, measures=FAKE_MEASURES, **kw):
    out = tmp_path / "results.csv"
    run_experiment(exp, tiny=True, out=out, measures=measures, progress=False, **kw)
    res = report.make_report(exp, out, tmp_path / "report", tiny=True)
    return res, res["readme"].read_text()


@pytest.mark.parametrize("name", sorted(EXPECTED))
def test_every_experiment_reports_end_to_end(name, tmp_path):
    exp = load_experiment(name)
    res, text = _run(exp, tmp_path)
    assert res["readme"] == tmp_path / "report" / "README.md"
    png = tmp_path / "report" / PLOTS[exp.report_style]
    assert png in res["plots"] and png.is_file() and png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert f"]({png.name})" in text
    assert exp.description in text and exp.reference in text
    assert "## Environment" in text and "Fake GPU" in text and "git commit" in text
    assert "## Errors" not in text
    for p in exp.paper_results:   # every paper number is in the report
        for k, v in p.items():
            if isinstance(v, float):
                assert report._fmt(v) in text, (k, v)


def test_table1_puts_ours_beside_the_paper_and_peers(tmp_path):
    _, text = _run(load_experiment("table1"), tmp_path)
    head = next(line for line in text.splitlines() if line.startswith("| configuration | fps (primary)"))
    assert "paper (primary)" in head and "ours/paper (primary)" in head and "ours/paper (primary+shadow)" in head
    row = next(line for line in text.splitlines() if line.startswith("| local-stack / uber |"))
    ours = fake_rays("cornell-box", 32, 32, "local-stack", "uber", "primary")["fps"]
    assert f"| {report._fmt(ours)} | 12.0 | {ours / 12.0:.2f} |" in row
    assert "| [2] | kd-tree | primary | 16.7 |" in text and "| [5] | BVH | primary | 8.00 |" in text
    assert "warp-bvh[builder=lbvh] / uber" in text and "Mitsuba 3" in text


def test_scaling_report_has_fits(tmp_path):
    _, text = _run(load_experiment("scaling"), tmp_path)
    assert "### Fits" in text and "R², 1/log N anchored" in text
    # the fake frame rate is exactly 200 / ln N: a = 200 and R^2 = 1 for the 1/log N fits
    row = next(line for line in text.splitlines() if line.startswith("| local-stack / uber |") and "| 2 |" in line)
    assert row.startswith("| local-stack / uber | 2 | 200 | 1.00 | 200 | 1.00 |")
    assert "paper (figure 7, read off)" in text and "~25.0" in text


def test_stages_report_compares_with_the_paper_split(tmp_path):
    exp = load_experiment("stages")
    out = tmp_path / "results.csv"
    # the full-size grid (conference, chairs-1024) with the fake measure: the paper's rows match
    run_experiment(exp, out=out, measures=FAKE_MEASURES, progress=False)
    text = report.make_report(exp, out, tmp_path / "r")["readme"].read_text()
    row = next(line for line in text.splitlines() if line.startswith("| conference |") and "| primary |" in line)
    cells = [c.strip() for c in row.strip("|").split("|")]
    assert cells[5:8] == ["15.0", "15", "1.00"] and cells[9:12] == ["74.0", "74", "1.00"]


def test_photons_report_shows_paper_fps_and_seconds(tmp_path):
    exp = load_experiment("photons")
    out = tmp_path / "results.csv"
    run_experiment(exp, out=out, measures=FAKE_MEASURES, progress=False)
    text = report.make_report(exp, out, tmp_path / "r")["readme"].read_text()
    assert "10.4 FPS" in text and "25.0 s" in text and "Cornell box with a chair" in text
    row = next(line for line in text.splitlines()
               if line.startswith("| cornell-box | 262,144 | 1 | coherent |"))
    total = fake_photons_total(262144, 1)
    assert f"| {1000 / total / 10.4:.2f} |" in row


def fake_photons_total(photons, passes):
    return FAKE_MEASURES["photons"]("cornell-box", 8, 8, photons, passes)["total_ms"]


def test_report_shows_errors_and_failed_validation(tmp_path):
    def mixed(**kw):
        if kw["layout"] == "multipass":
            raise RuntimeError("multipass layout not built")
        out = fake_rays(**kw)
        if kw["strategy"] == "kd-restart" and kw["layout"] == "split":
            out.update(validated=False, mismatches=17)
        return out

    exp = load_experiment(write_toml(tmp_path, MINIMAL))
    out = tmp_path / "r.csv"
    run_experiment(exp, out=out, measures={"rays": mixed}, progress=False)
    text = report.make_report(exp, out, tmp_path / "rep")["readme"].read_text()
    assert "## Errors" in text and text.count("RuntimeError: multipass layout not built") == 2
    assert "## Failed validation" in text and "| kd-restart / split | cornell-box | primary | 17 |" in text
    assert re.search(r"\| kd-restart / split \| \([0-9.]+\) ✗ \|", text)
    assert (tmp_path / "rep" / "fps.png").is_file()


def test_report_links_images(tmp_path):
    from harness.imageio import write_image

    img = tmp_path / "imgs" / "frame.exr"
    write_image(img, np.full((4, 4, 3), 0.5, np.float32))

    def with_image(**kw):
        return {**fake_rays(**kw), "image": str(img)}

    exp = load_experiment(write_toml(tmp_path, MINIMAL))
    out = tmp_path / "r.csv"
    run_experiment(exp, out=out, measures={"rays": with_image}, progress=False)
    text = report.make_report(exp, out, tmp_path / "rep")["readme"].read_text()
    assert "## Images" in text and "](../imgs/frame.png)" in text


def test_report_shows_configured_images(tmp_path):
    """[[report.images]]: images made by a command (beside the README) with their captions."""
    from harness.imageio import write_image
    write_image(tmp_path / "rep" / "images" / "shot.exr", np.full((4, 4, 3), 0.5, np.float32))
    toml = MINIMAL + '\n[[report.images]]\nfile = "images/shot.exr"\ncaption = "A frame, 16M photons"\n'
    exp = load_experiment(write_toml(tmp_path, toml))
    out = tmp_path / "r.csv"
    run_experiment(exp, out=out, measures={"rays": fake_rays}, progress=False)
    text = report.make_report(exp, out, tmp_path / "rep")["readme"].read_text()
    assert "**A frame, 16M photons**" in text and "](images/shot.png)" in text
    bad = MINIMAL + '\n[[report.images]]\ncaption = "no file"\n'
    with pytest.raises(PhotonbenchError, match="report.images"):
        load_experiment(write_toml(tmp_path, bad))


def test_report_cli_and_errors(tmp_path, capsys):
    exp = load_experiment("stack-depth")
    out = tmp_path / "results.csv"
    run_experiment(exp, tiny=True, out=out, measures=FAKE_MEASURES, progress=False)
    assert report.main(["stack-depth", "--results", str(out), "--out-dir", str(tmp_path / "rep")]) == 0
    assert (tmp_path / "rep" / "README.md").is_file() and "stack-depth" in capsys.readouterr().out
    assert report.main(["stack-depth", "--results", str(tmp_path / "missing.csv"), "--out-dir", str(tmp_path)]) == 2
    assert "no results" in capsys.readouterr().err
    # a results table of another experiment is refused
    assert report.main(["table1", "--results", str(out), "--out-dir", str(tmp_path / "x")]) == 2
    assert "stack-depth" in capsys.readouterr().err


def test_kernel_stage_from_the_engine_kernel_names():
    cases = {("frame_kernel__locals__uber_frame", "uber"): "uber",
             ("traverse_kernel__locals__kd_traverse", "split"): "traversal",
             ("down_kernel__locals__kd_down", "multipass"): "traversal",
             ("kd_up", "multipass"): "traversal",
             ("intersect_kernel__locals__intersect_leaves", "split"): "intersection",
             ("intersect_kernel__locals__mp_intersect", "multipass"): "intersection",
             ("shade_shadow", "split"): "shading",
             ("mp_init", "multipass"): "other"}
    for (kernel, layout), stage in cases.items():
        assert report.kernel_stage({"kernel": kernel, "layout": layout}) == stage, kernel
    assert report.kernel_stage({"kernel": "whatever", "stage": "traversal"}) == "traversal"
