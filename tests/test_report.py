"""Fits of figure 7 and the report: every experiment's tiny run becomes a README with the
paper's numbers beside ours and its plots; errors and failed validation are shown; the rules of
every report: a ratio only between validated rows, every validation column, the noise band of
trials, stale results against the measured code, and the top-level README's generated results
section (tests/test_report_truth.py: staleness from git, like-for-like timing and peers, counts)."""
import math
import re
import subprocess

import numpy as np
import pytest

from engine.errors import PhotonbenchError
from harness import report
from harness.cli import main as cli_main
from harness.cli import report as report_verb
from harness.report import fits, headlines, staleness
from harness.bench import load_experiment, run_experiment
from test_bench import EXPECTED, FAKE_MEASURES, MINIMAL, fake_kernels, fake_rays, write_toml

CHAIRS = 1464 * 4 ** np.arange(6)   # the paper's scene sizes
PLOTS = {"table": "fps.png", "stages": "stages.png", "scaling": "scaling.png", "photons": "{name}.png",
         "kernels": "registers.png", "build": "build.png"}  # photons style: named after the experiment (photons.png, photon-cells.png)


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
    png = tmp_path / "report" / PLOTS[exp.report_style].format(name=name)
    assert png in res["plots"] and png.is_file() and png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert f"]({png.name})" in text
    assert exp.description in text and exp.reference in text
    assert "## Environment" in text and "Fake GPU" in text and "git commit" in text
    assert "## Errors" not in text
    for p in exp.paper_results:   # every paper number is in the report
        for k, v in p.items():
            if isinstance(v, float):
                assert report.fmt_value(v) in text, (k, v)


def test_table1_puts_ours_beside_the_paper_and_peers(tmp_path):
    _, text = _run(load_experiment("table1"), tmp_path)
    head = next(line for line in text.splitlines() if line.startswith("| configuration | fps (primary)"))
    assert "paper (primary)" in head and "ours/paper (primary)" in head and "ours/paper (primary+shadow)" in head
    row = next(line for line in text.splitlines() if line.startswith("| local-stack / uber |"))
    ours = fake_rays("cornell-box", 32, 32, "local-stack", "uber", "primary")["fps"]
    assert f"| {report.fmt_value(ours)} | 12.0 | {ours / 12.0:.2f} |" in row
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
    assert "| configuration | scene | ray type / photons | mismatches |" in text
    assert re.search(r"\| kd-restart / split \| \([0-9.]+\) ✗ \|", text)
    assert (tmp_path / "rep" / "fps.png").is_file()


def test_report_links_images(tmp_path):
    from engine.imageio import write_image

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
    from engine.imageio import write_image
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


def report_cli(args) -> int:
    """`photonbench report ARGS` with the CLI's error handling (one line, exit 2)."""
    return cli_main(["report", *args])


def test_report_cli_and_errors(tmp_path, capsys):
    exp = load_experiment("stack-depth")
    out = tmp_path / "results.csv"
    run_experiment(exp, tiny=True, out=out, measures=FAKE_MEASURES, progress=False)
    assert report_cli(["stack-depth", "--results", str(out), "--out-dir", str(tmp_path / "rep")]) == 0
    assert (tmp_path / "rep" / "README.md").is_file() and "stack-depth" in capsys.readouterr().out
    assert report_cli(["stack-depth", "--results", str(tmp_path / "missing.csv"), "--out-dir", str(tmp_path)]) == 2
    assert "no results" in capsys.readouterr().err
    # a results table of another experiment is refused
    assert report_cli(["table1", "--results", str(out), "--out-dir", str(tmp_path / "x")]) == 2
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


# -- the ratio rule: a ratio only between validated rows ---------------------------------------
def test_ratio_is_plain_only_between_validated_sides():
    good, bad = report.Q(100.0, name="kd-tree"), report.Q(80.0, state="failed", name="warp-bvh")
    r = report.ratio(good, report.Q(50.0, name="baseline"))
    assert r.ok and r.plain() == "2.00" and r.flagged() == ""
    r = report.ratio(good, bad)
    assert not r.ok and r.plain() == "–" and r.flagged() == "(1.25) ✗ warp-bvh failed validation"
    r = report.ratio(report.Q(3.0, state="unchecked"), report.q_paper(1.5))
    assert r.plain() == "–" and r.flagged() == "(2.00) ? row not validated"
    assert report.ratio(good, report.Q(0.0)).plain() == "–"


def _table_exp(tmp_path, grid, baseline=None, extra=""):
    text = MINIMAL.replace('[grid]\nstrategy = ["local-stack", "kd-restart"]\nlayout = ["uber", "split", "multipass"]\n',
                           grid)
    text += '\n[report]\nstyle = "table"\nmetric = "fps"\n' + (f"baseline = {baseline}\n" if baseline else "") + extra
    return load_experiment(write_toml(tmp_path, text))


def _lines(text, start):
    return [line for line in text.splitlines() if line.startswith(start)]


def test_a_failing_baseline_gets_no_plain_ratio(tmp_path):
    exp = _table_exp(tmp_path, '[grid]\nstrategy = ["local-stack", "kd-restart"]\nlayout = ["uber"]\n',
                     baseline='{ strategy = "local-stack" }')

    def base_fails(**kw):
        out = fake_rays(**kw)
        if kw["strategy"] == "local-stack":
            out.update(validated=False, shadow_mismatches=2)
        return out
    out = tmp_path / "r.csv"
    run_experiment(exp, out=out, measures={"rays": base_fails}, progress=False)
    text = report.make_report(exp, out, tmp_path / "rep")["readme"].read_text()
    head = _lines(text, "| configuration | fps | slowdown")[0]
    assert "| slowdown | slowdown, unvalidated |" in head
    row = _lines(text, "| kd-restart / uber |")[0]
    assert "| – | (1.00) ✗ baseline failed validation |" in row
    assert "| local-stack / uber | (" in text and ") ✗ | 1.00 (baseline) |" in text


def test_kd_tree_against_a_failing_warp_bvh_is_labelled_not_plain(tmp_path):
    def bvh_fails(**kw):
        out = fake_rays(**kw)
        if kw["strategy"] == "warp-bvh":
            out.update(validated=False, mismatches=1, shadow_mismatches=12)
        return out
    exp = load_experiment("table1")
    res, text = _run(exp, tmp_path, measures={**FAKE_MEASURES, "rays": bvh_fails})
    sec = text.split("### Best kd-tree configuration against the peers")[1].split("###")[0]
    assert "| kd-tree / warp-bvh | kd-tree / warp-bvh, unvalidated |" in sec
    for row in _lines(sec, "| primary"):
        # Mitsuba is compared on the traversal-only ray types alone: "–" for primary rows
        assert re.search(r"\| – \| \([0-9.]+\) ✗ warp-bvh failed validation \| – \| – \|$", row), row
    # with a validated BVH the same table gives the plain ratio
    res, text = _run(exp, tmp_path / "ok")
    sec = text.split("### Best kd-tree configuration against the peers")[1].split("###")[0]
    assert "unvalidated" not in sec and re.search(r"\| primary \| .* \| [0-9]\.[0-9]{2} \| – \| – \|$", sec, re.M)
    assert re.search(r"\| closest \| .* \| [0-9]\.[0-9]{2} \| [0-9,]+ \| [0-9]\.[0-9]{2} \|$", sec, re.M)


def test_failed_validation_lists_every_validation_column(tmp_path):
    def shadow_fails(**kw):
        out = fake_rays(**kw)
        out.update(ties=4, misses_vs_reference=0, shadow_mismatches=0, validation="hits vs local-stack / uber")
        if kw["strategy"] == "kd-restart" and kw["layout"] == "uber":
            out.update(validated=False, shadow_mismatches=3, validation_mean_ratio=0.98)
        return out
    exp = load_experiment(write_toml(tmp_path, MINIMAL))
    out = tmp_path / "r.csv"
    run_experiment(exp, out=out, measures={"rays": shadow_fails}, progress=False)
    text = report.make_report(exp, out, tmp_path / "rep")["readme"].read_text()
    sec = text.split("## Failed validation")[1].split("##")[0]
    assert ("| configuration | scene | ray type / photons | mismatches | ties | misses_vs_reference | "
            "shadow_mismatches | validation | validation_mean_ratio |") in sec
    assert "| kd-restart / uber | cornell-box | primary | 0 | 4 | 0 | 3 | hits vs local-stack / uber | 0.98 |" in sec
    assert "shadow_mismatches" in text.split("### Details")[1]


def test_rows_without_evidence_of_a_check_are_not_validated(tmp_path):
    def mitsuba_unchecked(scene, width, height, ray_type, **kw):
        return {"triangles": 36, "rays": width * height, "median_ms": 2.0, "fps": 500.0, "validated": True,
                "device_name": "Fake GPU"}
    exp = load_experiment("table1")
    res, text = _run(exp, tmp_path, measures={**FAKE_MEASURES, "mitsuba-rays": mitsuba_unchecked})
    row = _lines(text, "| Mitsuba 3")[0]
    assert "(500) ?" in row and "row not validated" in row
    n_mitsuba = sum(p.kind == "mitsuba-rays" for p in exp.points(tiny=True))
    assert "## Not validated" in text and f"{n_mitsuba} not validated" in text
    assert report.validation_state({"kind": "kernels"}) == "ok"
    assert report.validation_state({"kind": "rays", "validated": True, "mismatches": 0}) == "ok"
    assert report.validation_state({"kind": "photons", "validated": True}) == "unchecked"
    assert report.validation_state({"kind": "photons", "validated": True, "validation_relmse": 0.1}) == "ok"
    assert report.validation_state({"kind": "photons", "validated": False, "validation_relmse": 0.1}) == "failed"


def test_scaling_shows_failing_rows_with_a_cross(tmp_path):
    def bvh_fails(**kw):
        out = fake_rays(**kw)
        if kw["strategy"] == "warp-bvh" and kw["scene"] == "chairs-4":
            out.update(validated=False, mismatches=1)
        return out
    exp = load_experiment("scaling")
    res, text = _run(exp, tmp_path, measures={**FAKE_MEASURES, "rays": bvh_fails})
    row = _lines(text, "| chairs-4 |")[0]
    assert re.search(r"\| \([0-9.,]+\) ✗ \|", row)
    fit = _lines(text, "| warp-bvh / uber | 1 |")
    assert fit and "1 unvalidated point(s) left out" in fit[0]


def test_kernel_variants_are_all_kept(tmp_path):
    def variants(strategy, layout, device="best", **kw):
        out = fake_kernels(strategy, layout, device)
        if layout != "uber":
            out["kernels"] += [{"kernel": "intersect", "stage": "intersection", "registers": 62, "local_bytes": 0,
                                "occupancy": 0.5},
                               {"kernel": "shade", "stage": "shading", "registers": 36, "local_bytes": 0,
                                "occupancy": 0.5}]  # identical to one already there: merged
        return out
    exp = load_experiment("registers")
    res, text = _run(exp, tmp_path, measures={**FAKE_MEASURES, "kernels": variants})
    rows = _lines(text, "| local-stack | split |")
    assert len(rows) == 4  # traverse, intersect (30 registers), intersect (62), shade (x2)
    assert any("| intersect | intersection | 30 |" in r for r in rows)
    assert any("| intersect | intersection | 62 |" in r for r in rows)
    assert any("| shade | shading | 36 |" in r and "| 2 |" in r for r in rows)


# -- noise: trials, spreads, the overlap test ---------------------------------------------------
def test_overlap_test():
    a = report.Q(100.0, 95.0, 105.0)
    assert report.within_noise(a, report.Q(104.0, 103.0, 110.0)) is True
    assert report.within_noise(a, report.Q(120.0, 110.0, 130.0)) is False
    assert report.within_noise(a, report.Q(104.0)) is None  # one trial: unknown
    assert report.ratio(a, report.Q(104.0, 103.0, 110.0)).plain() == "≈ 0.96 (within noise)"
    assert report.ratio(a, report.Q(120.0, 110.0, 130.0)).plain() == "0.83"
    assert report.ratio(a, report.q_paper(50.0)).plain() == "2.00"  # the paper has no spread


def _noisy(values):
    """A rays measure whose fps for (strategy, trial) comes from values."""
    seen = {}

    def measure(**kw):
        k = kw["strategy"]
        seen[k] = seen.get(k, -1) + 1
        out = fake_rays(**kw)
        fps = values[k][seen[k]]
        out.update(fps=fps, median_ms=1000.0 / fps)
        return out
    return measure


def test_trials_show_median_and_spread_and_overlap_is_not_a_difference(tmp_path):
    exp = _table_exp(tmp_path, '[grid]\nstrategy = ["local-stack", "kd-restart", "short-stack"]\nlayout = ["uber"]\n',
                     baseline='{ strategy = "local-stack" }')
    out = tmp_path / "r.csv"
    values = {"local-stack": [1000.0, 1100.0, 1050.0], "kd-restart": [1080.0, 1120.0, 1090.0],
              "short-stack": [1500.0, 1550.0, 1520.0]}
    run_experiment(exp, out=out, trials=3, measures={"rays": _noisy(values)}, progress=False)
    text = report.make_report(exp, out, tmp_path / "rep")["readme"].read_text()
    assert "**configurations:** 3 (9 rows over 3 trials), 0 failed validation" in text
    assert "Trials: 3 per configuration" in text
    assert _lines(text, "| local-stack / uber | 1,050 (1,000–1,100) |")
    kd = _lines(text, "| kd-restart / uber |")[0]
    assert "1,090 (1,080–1,120)" in kd and "≈ 0.96 (within noise)" in kd
    ss = _lines(text, "| short-stack / uber |")[0]
    assert "1,520 (1,500–1,550)" in ss and "| 0.69 |" in ss and "within noise" not in ss
    assert "| trials |" in text.split("### Details")[1]


def test_one_trial_reports_say_noise_is_unknown(tmp_path):
    _, text = _run(load_experiment("stack-depth"), tmp_path)
    assert "Trials: one per configuration" in text and "no ratio between two configurations" in text


def test_old_tables_without_trial_still_report(tmp_path):
    import pandas as pd
    exp = load_experiment(write_toml(tmp_path, MINIMAL))
    out = tmp_path / "r.csv"
    run_experiment(exp, out=out, measures=FAKE_MEASURES, progress=False)
    pd.read_csv(out).drop(columns=["trial"]).to_csv(out, index=False)
    text = report.make_report(exp, out, tmp_path / "rep")["readme"].read_text()
    assert "Trials: one per configuration" in text and "| local-stack / uber |" in text


# -- provenance: stale results ----------------------------------------------------------------
def _git(cwd, *args):
    return subprocess.run(["git", "-c", "user.name=t", "-c", "user.email=t@t", *args], cwd=cwd, check=True,
                          capture_output=True, text=True).stdout.strip()


@pytest.fixture
def repo(tmp_path):
    """A git repository with engine/a.py committed; returns (root, commit)."""
    root = tmp_path / "proj"
    (root / "engine").mkdir(parents=True)
    (root / "engine" / "a.py").write_text("x = 1\n")
    (root / "README.md").write_text("hi\n")
    _git(root, "init", "-q")
    _git(root, "add", ".")
    _git(root, "commit", "-q", "-m", "one")
    return root, _git(root, "rev-parse", "--short", "HEAD")


def test_measured_code_changes_against_the_working_tree(repo, tmp_path):
    root, commit = repo
    changes = report.measured_code_changes
    assert changes(commit, root) == ([], "")
    (root / "README.md").write_text("changed, but not the measured code\n")
    (root / "harness" / "report").mkdir(parents=True)
    (root / "harness" / "report" / "make.py").write_text("the report does not measure\n")
    assert changes(commit, root) == ([], "")
    (root / "engine" / "a.py").write_text("x = 2\n")
    (root / "engine" / "b.py").write_text("new\n")
    (root / "harness" / "bench").mkdir()
    (root / "harness" / "bench" / "measure.py").write_text("new\n")
    assert changes(commit, root) == (["engine/a.py", "engine/b.py (untracked)", "harness/bench/measure.py (untracked)"], "")
    assert changes(commit, root, against="HEAD") == ([], "")  # nothing committed since
    assert changes("deadbeef", root) == (None, "commit unknown to git")
    assert changes("unknown", root) == (None, "no commit recorded")
    plain = tmp_path / "plain"
    plain.mkdir()
    files, why = changes(commit, plain)
    assert files is None and "not a git checkout" in why and report.git_cannot_tell(why)
    assert not report.git_cannot_tell("no commit recorded")


def test_stale_results_are_marked_and_strict_refuses(repo, tmp_path, monkeypatch):
    root, commit = repo
    monkeypatch.setenv("PHOTONBENCH_GIT_COMMIT", commit)
    exp = load_experiment(write_toml(tmp_path, MINIMAL))
    out = tmp_path / "r.csv"
    run_experiment(exp, out=out, measures=FAKE_MEASURES, progress=False)
    res = report.make_report(exp, out, tmp_path / "fresh", root=root)
    assert res["stale"] == "" and "Stale" not in res["readme"].read_text()
    (root / "engine" / "a.py").write_text("x = 2\n")
    res = report.make_report(exp, out, tmp_path / "stale", root=root)
    text = res["readme"].read_text()
    assert "1 file(s) of the measured code changed" in res["stale"]
    head = text.split("## Environment")[0]
    assert "⚠ Stale" in head and "harness/bench/" in head  # the block says what the measured code is
    assert f"commit {commit} (6 rows): 1 file(s) of the measured code changed since: engine/a.py" in head
    with pytest.raises(PhotonbenchError, match="stale"):
        report.make_report(exp, out, tmp_path / "strict", root=root, strict=True)
    assert not (tmp_path / "strict" / "README.md").exists()


def test_report_cli_warns_on_stale_results_and_strict_exits_2(tmp_path, monkeypatch, capsys):
    exp = load_experiment(write_toml(tmp_path, MINIMAL))
    out = tmp_path / "r.csv"
    run_experiment(exp, out=out, measures=FAKE_MEASURES, progress=False)
    monkeypatch.setattr(staleness, "measured_code_changes", lambda c, root=None, against=None: (["engine/tracer.py"], ""))
    args = [str(tmp_path / "exp.toml"), "--results", str(out), "--out-dir", str(tmp_path / "rep")]
    assert report_cli(args) == 0
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("warning: mini: stale results")
    assert "1 file(s) of the measured code" in err
    assert report_cli(args + ["--strict"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("error: mini: stale results")


def test_several_commits_say_which_rows_came_from_which(tmp_path, monkeypatch):
    exp = load_experiment(write_toml(tmp_path, MINIMAL))
    out = tmp_path / "r.csv"
    monkeypatch.setenv("PHOTONBENCH_GIT_COMMIT", "1111111")
    run_experiment(exp, out=out, measures={"rays": lambda **kw: fake_rays(**kw) if kw["strategy"] == "local-stack"
                                            else (_ for _ in ()).throw(RuntimeError("later"))}, progress=False)
    monkeypatch.setenv("PHOTONBENCH_GIT_COMMIT", "2222222")
    run_experiment(exp, out=out, resume=True, measures=FAKE_MEASURES, progress=False)
    text = report.make_report(exp, out, tmp_path / "rep")["readme"].read_text()
    assert "1111111 (3 rows), 2222222 (3 rows)" in text
    det = text.split("### Details")[1]
    assert "| commit |" in det and _lines(det, "| local-stack / uber |")[0].endswith("| 1111111 |")
    assert _lines(det, "| kd-restart / uber |")[0].endswith("| 2222222 |")


# -- plots ------------------------------------------------------------------------------------
def test_plots_are_written_with_their_names(tmp_path):
    for name, png in (("photons", "photons.png"), ("photon-cells", "photon-cells.png"), ("table1", "fps.png"),
                      ("scaling", "scaling.png"), ("registers", "registers.png"), ("stages", "stages.png")):
        res, text = _run(load_experiment(name), tmp_path / name)
        p = tmp_path / name / "report" / png
        assert p.is_file() and p.stat().st_size > 1000 and f"]({png})" in text, name
    assert not (tmp_path / "photon-cells" / "report" / "photons.png").exists()


def test_equal_time_readme_has_provenance_and_a_correct_verdict(tmp_path, monkeypatch):
    import pandas as pd

    from harness.studies import equal_time
    rows = [dict(scene="box", method="mitsuba path", setting=s, seconds=t, relMSE=e, mean_ratio=1.0, device="cuda:0",
                 device_name="Fake GPU", git_commit="abc1234", width=8, height=8, max_depth=8)
            for s, t, e in ((1, 0.01, 1.0), (16, 0.1, 0.1), (256, 1.0, 0.01))]
    rows += [dict(rows[0], method=f"{equal_time.PROGRESSIVE} 1M/pass", setting=k, seconds=t, relMSE=e)
             for k, t, e in ((1, 0.01, 0.3), (4, 0.1, 0.08), (16, 1.0, 0.02))]
    pd.DataFrame(rows).to_csv(tmp_path / "box.csv", index=False)
    monkeypatch.setattr(staleness, "measured_code_changes", lambda c, root=None, against=None: ([], ""))
    equal_time.write_readme(tmp_path)
    text = (tmp_path / "README.md").read_text()
    assert "not recorded in box.csv: warp_version, mitsuba_version, driver_version, date" in text
    assert "At most 0.5 at 10 ms." in text and "Between 0.5 and 1 (the photon mapper ahead" in text
    assert "1 or above (the path tracer ahead) at 1000 ms." in text
    monkeypatch.setattr(staleness, "measured_code_changes", lambda c, root=None, against=None: (["engine/gather.py"], ""))
    equal_time.write_readme(tmp_path)
    assert "⚠ Stale" in (tmp_path / "README.md").read_text().split("## box")[0]


# -- the top-level README's results section -----------------------------------------------------
def test_committed_readme_results_match_the_committed_reports():
    """README.md's results section is what `report --readme` makes of the committed CSVs and git
    at HEAD (its stale warnings): rerun `python -m harness report --readme` after new results or
    a commit that touches the measured code. Skipped where git cannot check the rows' commits
    (a shallow clone without them): the warnings could not be told there."""
    for c in report.results_commits():
        _, why = staleness.measured_code_changes(c, against="HEAD")
        if report.git_cannot_tell(why):
            pytest.skip(f"the rows' commit {c} cannot be checked by git in this checkout ({why})")
    assert report.readme_section() == report_verb.readme_results()


def _fake_reports(tmp_path, measures):
    reports = tmp_path / "reports"
    for name in ("table1", "photons"):
        exp = load_experiment(name)
        run_experiment(exp, out=reports / name / "results.csv", measures=measures, progress=False)
    return reports


def test_readme_results_follow_the_rules(tmp_path, monkeypatch):
    monkeypatch.setenv("PHOTONBENCH_GIT_COMMIT", "abc1234")

    def bvh_fails(**kw):
        out = fake_rays(**kw)
        if kw["strategy"] == "warp-bvh":
            out.update(validated=False, mismatches=1)
        return out
    text = report_verb.readme_results(_fake_reports(tmp_path / "a", {**FAKE_MEASURES, "rays": bvh_fails}))
    assert "**table1** (`reports/table1`; Fake GPU; commit abc1234; " in text
    flat = " ".join(text.split())
    assert "no ratio is claimed (primary: warp-bvh failed validation" in flat
    assert "cannot be judged" in flat
    assert re.search(r"warp-bvh\[builder=sah\] / uber \(primary, primary\+shadow[a-z, ]*: failed validation\)", flat)
    assert "**photons**" in flat and "target at most 3.3 ms" in flat
    assert "photon trace time of independent photons over coherent groups: cornell-box 1.10x" in flat
    text = report_verb.readme_results(_fake_reports(tmp_path / "b", FAKE_MEASURES))
    flat = " ".join(text.split())
    assert re.search(r"Best kd-tree / Warp's BVH \(SAH\): [0-9]\.[0-9]{2} \(primary", flat)
    assert "The target of at least 1.5x (issue 12): not reached" in flat


def test_update_readme_rewrites_only_between_the_markers(tmp_path, monkeypatch):
    monkeypatch.setenv("PHOTONBENCH_GIT_COMMIT", "abc1234")
    reports = _fake_reports(tmp_path, FAKE_MEASURES)
    readme = tmp_path / "README.md"
    readme.write_text(f"# x\n\nbefore\n{report.RESULTS_BEGIN}\nold claims\n{report.RESULTS_END}\nafter\n")
    assert report_verb.update_readme(readme, reports) is True
    text = readme.read_text()
    assert text.startswith("# x\n\nbefore\n") and text.endswith(f"{report.RESULTS_END}\nafter\n")
    assert "old claims" not in text and report.readme_section(readme) == report_verb.readme_results(reports)
    assert report_verb.update_readme(readme, reports) is False
    readme.write_text("no markers\n")
    with pytest.raises(PhotonbenchError, match="results:begin"):
        report_verb.update_readme(readme, reports)


def test_config_label_names_layout_parameters_and_ray_order():
    """Rows that differ only in launch configuration or ray order get different labels (else the
    summary table would merge them into one configuration)."""
    base = {"kind": "rays", "strategy": "local-stack", "layout": "uber"}
    a = report.config_label(base)
    b = report.config_label({**base, "layout_params": '{"block_dim": 64}'})
    c = report.config_label({**base, "ray_order": "rows"})
    assert a == "local-stack / uber" and b == "local-stack / uber[block_dim=64]" and c == "local-stack / uber, rows order"
    assert report.config_label({**base, "ray_order": "tiles"}) == a


def test_build_report_ratios_and_headline(tmp_path):
    """The build style: every builder's time per scene, kd-cpu over kd-gpu as a plain ratio
    (both validated), kd-gpu over Warp's BVH only as unvalidated (its rows check nothing), the
    kd-trees' table; the README headline quotes kd-gpu and the speed-up."""
    import pandas as pd
    exp = load_experiment("build")
    res, text = _run(exp, tmp_path)
    head = next(line for line in text.splitlines() if line.startswith("| scene | triangles |"))
    assert "kd-cpu / kd-gpu (speed-up)" in head and "kd-gpu / bvh-sah, unvalidated" in head
    row = next(line for line in text.splitlines() if line.startswith("| chairs-1 |"))
    assert "| 10.00 |" in row and "? bvh-sah not validated" in row
    assert "### The kd-trees" in text
    raw, _, ok = report.prepare_rows(pd.read_csv(tmp_path / "results.csv"))
    line = " ".join(x.strip() for x in headlines._h_build(exp, raw, ok))
    assert "kd-gpu chairs-1" in line and "speed-up over kd-cpu 10.00x" in line and "SAH cost over kd-cpu's 1;" in line


def test_kd_vs_peers_takes_the_faster_mitsuba_run_of_the_same_commit():
    """Mitsuba measured on the same rays in two experiments of one commit: the target is judged
    against its faster run (conservative), and the headline says where that run comes from."""
    base = {"scene": "conference", "resolution": "1024x1024", "ray_type": "closest", "git_commit": "abc",
            "validated": True, "mismatches": 0, "validation": "hits", "mrays_per_s": 100.0}
    kd = {**base, "kind": "rays", "strategy": "ropes", "layout": "uber", "mrays_per_s": 130.0}
    slow = {**base, "kind": "mitsuba-rays", "mrays_per_s": 90.0}
    fast = {**base, "kind": "mitsuba-rays", "mrays_per_s": 120.0, "_experiment": "table1"}
    (_, _, _, m, _, rm), = report.kd_vs_peers([kd, slow], "mrays_per_s", "ray_type", ["closest"], [fast])
    assert m is fast and rm.value == pytest.approx(130 / 120)
    other_commit = {**fast, "git_commit": "def", "mrays_per_s": 200.0}
    (_, _, _, m, _, _), = report.kd_vs_peers([kd, slow], "mrays_per_s", "ray_type", ["closest"], [other_commit])
    assert m is slow
    text = " ".join(headlines._peers_text([kd, slow], "mrays_per_s", "ray_type", ["closest"], [fast]))
    assert "1.08 (closest, ropes / uber; Mitsuba as measured in table1, its faster run)" in text and "not reached" in text


def test_a_run_cut_short_is_reported_as_incomplete(tmp_path):
    """A results table missing some (grid point, trial) pairs says so at the top of its README."""
    import pandas as pd
    exp = load_experiment("table1")
    res, text = _run(exp, tmp_path)
    assert "Incomplete" not in text
    csv = tmp_path / "results.csv"
    df = pd.read_csv(csv)
    df.iloc[: len(df) // 2].to_csv(csv, index=False)
    text = report.make_report(exp, csv, tmp_path / "cut", tiny=True)["readme"].read_text()
    assert f"**Incomplete:** {len(df) // 2} of {len(df)} (grid point, trial) measurements" in text
