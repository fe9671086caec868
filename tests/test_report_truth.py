"""Reports true at HEAD (issue 30): staleness from git over the code that produced the rows, in
every report and on every line of the README's results section; times like for like (the
kernels' GPU time beside the host clock, Mitsuba only on traversal-only rays); "our best" never a
peer; counts that say what they count; the build's timed_from and validation; equal-time points
only where a check passed; the cluster's photon-pass ratio under the ratio rule."""
import pandas as pd
import pytest

from harness import report
from harness.cli import report as report_verb
from harness.studies import readme as study_lines
from harness.report import headlines, staleness
from harness.bench import load_experiment, run_experiment
from test_bench import FAKE_MEASURES, MINIMAL, fake_mitsuba_rays, fake_rays, write_toml
from test_report import _git, repo  # noqa: F401  (the fixture: a git repository with engine/a.py)


def _flat(text) -> str:
    return " ".join(text.split())


def _commit_all(root, msg) -> str:
    _git(root, "add", "-A")
    _git(root, "commit", "-q", "-m", msg)
    return _git(root, "rev-parse", "--short", "HEAD")


def _equal_time_csv(path, commit="abc1234", bad=None, validated=None):
    """An equal-time study of 3 path points and 3 progressive points (relMSE ratios about 0.3);
    ``bad``: (setting, mean ratio) of a progressive point; ``validated``: a validated column."""
    from harness.studies import equal_time
    rows = [dict(scene="box", method="mitsuba path", setting=s, seconds=t, relMSE=e, mean_ratio=1.0, device="cuda:0",
                 device_name="Fake GPU", git_commit=commit, width=8, height=8, max_depth=8)
            for s, t, e in ((1, 0.01, 1.0), (16, 0.1, 0.1), (256, 1.0, 0.01))]
    rows += [dict(rows[0], method=f"{equal_time.PROGRESSIVE} 1M/pass", setting=k, seconds=t, relMSE=e)
             for k, t, e in ((1, 0.01, 0.3), (4, 0.1, 0.03), (16, 1.0, 0.003))]
    if bad:
        next(r for r in rows[3:] if r["setting"] == bad[0])["mean_ratio"] = bad[1]
    if validated is not None:
        for r, v in zip(rows, validated):
            r["validated"] = v
    path.parent.mkdir(parents=True, exist_ok=True)
    pd.DataFrame(rows).to_csv(path, index=False)


def _cluster_csv(path, commit="abc1234", device_pass=(0.302, 0.316, 0.305), cluster_pass=(0.318, 0.308, 0.323),
                 identical=True):
    rows = []
    for i in range(4):  # a warm-up pair, then 3 timed pairs
        for mode, wall, pp in (("device", 0.5, device_pass), ("cluster", 7.3, cluster_pass)):
            rows.append(dict(device_name="Fake GPU", git_commit=commit, scene="conference", width=64, height=64,
                             photons=2000000, passes=8, device="cuda:0", mode=mode, repeat=i - 1, warmup=i == 0,
                             wall_s=wall + 0.01 * i, photon_pass_s=pp[i - 1] if i else 0.9,
                             identical=identical or mode == "device"))
    path.parent.mkdir(parents=True, exist_ok=True)
    pd.DataFrame(rows).to_csv(path, index=False)


# -- 1. staleness from git ---------------------------------------------------------------------
def test_staleness_from_git_in_the_reports_and_every_readme_line(repo, tmp_path, monkeypatch):  # noqa: F811
    """Rows carrying the repository's commit: no warning; a commit touching only docs: still none;
    one touching engine/x.py, then harness/bench/measure.py: every report and README line names the
    rows' commit and the files."""
    root, commit = repo
    monkeypatch.setenv("PHOTONBENCH_GIT_COMMIT", commit)
    reports = tmp_path / "reports"
    exp = load_experiment("table1")
    csv = reports / "table1" / "results.csv"
    run_experiment(exp, tiny=True, out=csv, measures=FAKE_MEASURES, progress=False)
    n_rows = len(pd.read_csv(csv))
    _equal_time_csv(reports / "equal-time" / "box.csv", commit)
    _cluster_csv(reports / "cluster" / "results.csv", commit)

    def now():
        res = report.make_report(exp, csv, tmp_path / "rep", tiny=True, root=root)
        return res["stale"], res["readme"].read_text().split("## Environment")[0], report_verb.readme_results(reports, root)

    stale, head, readme = now()
    assert stale == "" and "Stale" not in head and "- ⚠" not in readme
    assert "**table1**" in readme and "**equal-time, box**" in readme and "**cluster**" in readme

    (root / "README.md").write_text("docs only\n")
    _commit_all(root, "docs")
    stale, head, readme = now()
    assert stale == "" and "Stale" not in head and "- ⚠" not in readme

    (root / "engine" / "x.py").write_text("y = 1\n")
    _commit_all(root, "engine")
    stale, head, readme = now()
    assert "⚠ Stale" in head and "harness/bench/" in head  # the block says what the measured code is
    assert f"commit {commit} ({n_rows} rows): 1 file(s) of the measured code changed since: engine/x.py" in head
    clause = f"- ⚠ stale (measured at {commit}; since changed: engine/x.py)\n  "
    for name in ("**table1**", "**equal-time, box**", "**cluster**"):
        assert clause + name in readme, name
    assert "**reference**" not in readme  # no images here: nothing else is warned

    (root / "harness" / "bench").mkdir(parents=True)
    (root / "harness" / "bench" / "measure.py").write_text("timing = 'cuda-events'\n")
    _commit_all(root, "measure")
    stale, head, readme = now()
    assert "2 file(s) of the measured code changed since: engine/x.py, harness/bench/measure.py" in head
    assert f"- ⚠ stale (measured at {commit}; since changed: harness/bench/measure.py, engine/x.py)\n  **table1**" in readme
    assert "2 file(s) of the measured code changed" in stale


def test_the_readme_follows_head_not_the_working_tree(repo, tmp_path, monkeypatch):  # noqa: F811
    """An uncommitted edit makes the report stale (it stands beside the working tree) but not the
    committed README's section (it must match at HEAD)."""
    root, commit = repo
    monkeypatch.setenv("PHOTONBENCH_GIT_COMMIT", commit)
    reports = tmp_path / "reports"
    _cluster_csv(reports / "cluster" / "results.csv", commit)
    (root / "engine" / "a.py").write_text("x = 2\n")
    assert "- ⚠" not in report_verb.readme_results(reports, root)
    assert report.provenance([{"git_commit": commit}], root)[0]["files"] == ["engine/a.py"]


def test_staleness_unknown_is_said_plainly(repo, tmp_path):  # noqa: F811
    root, _ = repo
    reports = tmp_path / "reports"
    _cluster_csv(reports / "cluster" / "results.csv", "deadbee")
    text = report_verb.readme_results(reports, root)
    assert "- ⚠ staleness unknown (measured at deadbee: commit unknown to git)\n  **cluster**" in text
    plain = tmp_path / "plain"
    plain.mkdir()
    text = report_verb.readme_results(reports, plain)
    assert "⚠ staleness unknown (measured at deadbee: not a git checkout)" in text and str(plain) not in text
    assert set(report.results_commits(reports)) == {"deadbee"}


def test_stale_clause_lists_a_few_files_then_how_many_more():
    files = [f"engine/f{i}.py" for i in range(9)] + ["harness/bench/measure.py"]
    prov = [{"commit": "cb6999e", "rows": 10, "files": files, "problem": "", "stale": True}]
    assert report.stale_clause(prov) == ("⚠ stale (measured at cb6999e; since changed: harness/bench/measure.py, "
                                         "engine/f0.py, engine/f1.py, engine/f2.py, engine/f3.py, engine/f4.py "
                                         "and 4 more)")
    prov += [{"commit": "1111111", "rows": 5, "files": [], "problem": "", "stale": False},
             {"commit": "unknown", "rows": 1, "files": None, "problem": "no commit recorded", "stale": True}]
    text = report.stale_clause(prov)
    assert text.startswith("⚠ stale (measured at cb6999e, 10 of 16 rows; since changed: harness/bench/measure.py")
    assert text.endswith("; staleness unknown (no commit recorded, 1 of 16 rows)") and "1111111" not in text
    assert report.stale_clause(prov[1:2]) == ""


def test_the_committed_readme_test_skips_where_git_cannot_check(monkeypatch):
    import test_report
    monkeypatch.setattr(staleness, "measured_code_changes", lambda c, root=None, against=None:
                        (None, "commit unknown to git"))
    with pytest.raises(pytest.skip.Exception, match="cannot be checked by git"):
        test_report.test_committed_readme_results_match_the_committed_reports()


# -- 2. timing like for like; Mitsuba only on traversal-only rays -------------------------------
def _timed_rays(**kw):
    out = fake_rays(**kw)
    return {**out, "timing": "cuda-events", "wall_median_ms": 1.25 * out["median_ms"],
            "wall_min_ms": 1.2 * out["median_ms"], "wall_p10_ms": 1.2 * out["median_ms"],
            "wall_p90_ms": 1.3 * out["median_ms"]}


def _timed_mitsuba(**kw):
    return {**fake_mitsuba_rays(**kw), "timing": "kernel-history", "wall_median_ms": 4.0, "validation": "hits"}


def test_reports_show_kernel_and_wall_times_and_say_how_each_was_taken(tmp_path):
    exp = load_experiment("table1")
    reports = tmp_path / "reports"
    csv = reports / "table1" / "results.csv"
    run_experiment(exp, tiny=True, out=csv, measures={**FAKE_MEASURES, "rays": _timed_rays,
                                                      "mitsuba-rays": _timed_mitsuba}, progress=False)
    text = report.make_report(exp, csv, tmp_path / "rep", tiny=True)["readme"].read_text()
    det = text.split("### Details")[1]
    head = next(line for line in det.splitlines() if line.startswith("| configuration |"))
    assert "| median_ms |" in head and "| wall_median_ms | wall_mrays_per_s | timing |" in head
    mit = next(line for line in det.splitlines() if line.startswith("| Mitsuba 3") and "| closest |" in line)
    assert "| 4.00 |" in mit and "| kernel-history |" in mit  # 2 ms of kernels, 4 ms by the host clock
    flat = _flat(report_verb.readme_results(reports))
    assert flat.count("Times: ") == 1
    assert ("Times: ours and Warp's BVH by CUDA events (the kernels' GPU time); Mitsuba by Dr.Jit's kernel history "
            "(its kernels' GPU time); Mitsuba's host-clock figure (launch to synchronisation) in brackets.") in flat
    assert "closest 500 FPS [wall clock 250 FPS], any 500 FPS [wall clock 250 FPS]" in flat
    # ratios keep the kernels' time: 500 FPS, not the wall clock's 250
    ours = fake_rays("cornell-box-point", 24, 24, "local-stack", "uber", "closest")["fps"]
    assert f"Best kd-tree / Mitsuba 3: {ours / 500:.2f} (closest" in flat


def test_old_rows_say_the_timing_method_was_not_recorded(tmp_path):
    exp = load_experiment("table1")
    reports = tmp_path / "reports"
    run_experiment(exp, tiny=True, out=reports / "table1" / "results.csv", measures=FAKE_MEASURES, progress=False)
    flat = _flat(report_verb.readme_results(reports))
    assert flat.count("Timing method not recorded (older rows: Mitsuba by host clock).") == 1
    assert "[wall clock" not in flat


RAY = {"scene": "conference", "resolution": "1024x1024", "git_commit": "abc", "validated": True, "mismatches": 0,
       "validation": "hits"}


def _row(kind="rays", strategy="ropes", ray_type="closest", fps=100.0, **kw):
    r = {**RAY, "kind": kind, "ray_type": ray_type, "fps": fps, "mrays_per_s": fps, **kw}
    if kind == "rays":
        r.update(strategy=strategy, layout="uber")
    return r


@pytest.mark.parametrize("pivot", ["ray_type", None, "scene"])
def test_mitsuba_is_compared_on_traversal_only_rays_alone(pivot):
    """A fast Mitsuba primary row (intersection alone) never stands against our frames (which
    shade), whatever the pivot; on closest it is the peer of our closest row."""
    rows = [_row(ray_type="primary", fps=1000.0), _row(ray_type="closest", fps=300.0),
            _row(kind="mitsuba-rays", ray_type="primary", fps=5000.0),
            _row(kind="mitsuba-rays", ray_type="closest", fps=250.0)]
    pvals = {"ray_type": ["primary", "closest"], None: [None], "scene": ["conference"]}[pivot]
    body = report.kd_vs_peers(rows, "fps", pivot, pvals)
    for pv, best, _, m, _, rm in body:
        assert m is None or m["ray_type"] == best["ray_type"] == "closest"
        assert m is None or rm.value == pytest.approx(300.0 / 250.0)
    if pivot == "ray_type":
        assert [pv for pv, *_ in body] == ["closest"]  # primary: no peer at all


def test_table1_headline_sets_no_mitsuba_primary_row_against_a_frame(tmp_path):
    def fast_mitsuba(**kw):
        return {**fake_mitsuba_rays(**kw), "fps": 1e6, "validation": "hits"}
    exp = load_experiment("table1")
    reports = tmp_path / "reports"
    run_experiment(exp, tiny=True, out=reports / "table1" / "results.csv",
                   measures={**FAKE_MEASURES, "mitsuba-rays": fast_mitsuba}, progress=False)
    flat = _flat(report_verb.readme_results(reports))
    mit = flat.split("Best kd-tree / Mitsuba 3: ")[1].split(". ")[0]
    assert "(closest" in mit and "(any" in mit and "primary" not in mit
    assert "traversal only: closest" in flat and "primary 1,000,000" not in flat


# -- 4. "our best" is never a peer ----------------------------------------------------------------
def test_our_best_is_never_warp_bvh_or_mitsuba(tmp_path):
    def bvh_fastest(**kw):
        out = fake_rays(**kw)
        if kw["strategy"] == "warp-bvh":
            out.update(fps=10 * out["fps"], median_ms=out["median_ms"] / 10, mrays_per_s=10 * out["mrays_per_s"])
        return out

    def mitsuba_fastest(**kw):
        return {**fake_mitsuba_rays(**kw), "fps": 1e6, "validation": "hits"}
    exp = load_experiment("table1")
    reports = tmp_path / "reports"
    csv = reports / "table1" / "results.csv"
    run_experiment(exp, tiny=True, out=csv, measures={**FAKE_MEASURES, "rays": bvh_fastest,
                                                      "mitsuba-rays": mitsuba_fastest}, progress=False)
    text = report.make_report(exp, csv, tmp_path / "rep", tiny=True)["readme"].read_text()
    sec = text.split("### The paper's numbers and its peers, with our best configuration")[1].split("###")[0]
    body = [line for line in sec.splitlines() if line.startswith("| this paper") or line.startswith("| [")]
    assert body and all("warp-bvh" not in line and "Mitsuba" not in line for line in body)
    peers = text.split("### Best kd-tree configuration against the peers")[1].split("###")[0]
    assert all("warp-bvh" not in line.split("|")[2] for line in peers.splitlines() if line.startswith("| primary"))
    flat = _flat(report_verb.readme_results(reports))
    assert "Validated uber kernels" in flat and "warp-bvh" not in flat.split("The paper")[0]
    body = report.kd_vs_peers(report.prepare_rows(pd.read_csv(csv))[2])
    assert body and all(best["strategy"] != "warp-bvh" and best["kind"] == "rays" for _, best, *_ in body)


# -- 5. counts say what they count ------------------------------------------------------------------
def test_counts_are_configurations_with_their_rows_and_trials(tmp_path):
    """3 trials of 2 configurations, one failing validation (and one ending in an error): 2
    configurations / 1 failed, not 6 / 3."""
    text = MINIMAL.replace('[grid]\nstrategy = ["local-stack", "kd-restart"]\nlayout = ["uber", "split", "multipass"]\n',
                           '[grid]\nstrategy = ["local-stack", "kd-restart", "short-stack"]\nlayout = ["uber"]\n')
    exp = load_experiment(write_toml(tmp_path, text))

    def measure(**kw):
        if kw["strategy"] == "short-stack":
            raise RuntimeError("not built")
        out = fake_rays(**kw)
        if kw["strategy"] == "kd-restart":
            out.update(validated=False, mismatches=5)
        return out
    out = tmp_path / "r.csv"
    run_experiment(exp, out=out, trials=3, measures={"rays": measure}, progress=False)
    readme = report.make_report(exp, out, tmp_path / "rep")["readme"].read_text()
    assert ("**configurations:** 2 (9 rows over 3 trials), 1 failed validation; 3 rows ended in an error "
            "(1 configuration)") in readme
    assert readme.count("| kd-restart / uber | cornell-box | primary |") == 1  # the failed-validation table
    raw, _, ok = report.prepare_rows(pd.read_csv(out))
    assert "2 configurations (1 validated)" in _flat(" ".join(headlines._h_generic(exp, raw, ok)))
    assert "2 configurations (1 validated)" in _flat(" ".join(headlines._h_traversal(exp, raw, ok)))


# -- 6. build: where the clock started, and the BVH rows' validation ---------------------------------
def _build_rows(timed_from: bool, bvh_validated):
    rows = []
    for scene, n in (("chairs-1", 1464), ("chairs-4", 5856)):
        for b, ms in (("kd-cpu", 10.0), ("kd-gpu", 1.0), ("bvh-sah", 0.5)):
            r = {"experiment": "build", "kind": "build", "scene": scene, "triangles": n, "builder": b,
                 "build_ms": ms * n / 1464, "device_name": "Fake GPU", "git_commit": "abc"}
            if b.startswith("kd"):
                r.update(validated=True, validation="structure")
            elif bvh_validated is not None:
                ok = bvh_validated if scene == "chairs-4" else True
                r.update(validated=ok, validation="hits on a 32x32 frame", mismatches=0 if ok else 7)
            if timed_from:
                r["timed_from"] = "device arrays" if b.startswith("bvh") else "host arrays (upload inside the timed build)"
            rows.append(r)
    return report.prepare_rows(pd.DataFrame(rows))


def test_build_says_where_the_clock_started_and_follows_the_bvh_validation(tmp_path):
    exp = load_experiment("build")
    raw, _, ok = _build_rows(timed_from=True, bvh_validated=True)
    lines, _ = report.STYLES["build"](exp, ok, tmp_path)
    assert ("Where the triangles were when the clock started, as the rows record it: kd-cpu, kd-gpu: host arrays "
            "(upload inside the timed build); bvh-sah: device arrays.") in lines[0]
    assert "were on the device before the clock started" not in " ".join(lines)
    head = _flat(" ".join(headlines._h_build(exp, raw, ok)))
    assert "Warp's bvh-sah 0.5 → 2.00 ms" in head and "not validated" not in head
    assert "kd-gpu / bvh-sah, unvalidated" not in " ".join(lines)  # both sides validated: plain ratios

    raw, _, ok = _build_rows(timed_from=True, bvh_validated=False)
    head = _flat(" ".join(headlines._h_build(exp, raw, ok)))
    assert "Warp's bvh-sah (validated scenes only; left out: chairs-4 failed validation) 0.5 → 0.5 ms" in head

    raw, _, ok = _build_rows(timed_from=False, bvh_validated=None)  # rows from before either column
    lines, _ = report.STYLES["build"](exp, ok, tmp_path)
    assert ("kd-cpu: host arrays (a CPU build); kd-gpu: rows measured before the upload was moved out of the clock: "
            "the upload is inside the timed build; bvh-sah: device arrays") in lines[0]
    head = _flat(" ".join(headlines._h_build(exp, raw, ok)))
    assert "Warp's bvh-sah (time only, not validated)" in head


# -- 7. equal-time points only where a check passed ----------------------------------------------------
def test_equal_time_leaves_out_a_point_whose_mean_is_off(tmp_path):
    _equal_time_csv(tmp_path / "equal-time" / "box.csv", bad=(4, 1.3))
    flat = _flat(" ".join(study_lines.equal_time_lines(tmp_path, root=tmp_path)))
    assert ("Points used: the 5 of 6 that pass the check (finite relMSE and the image's mean within 3% of the "
            "reference's); left out: photon map (progressive) 1M/pass x 4 (mean ratio 1.30).") in flat
    ratios = flat.split("at equal time: ")[1].split(". ")[0]
    assert "at 100 ms" not in ratios and "at 10 ms" in ratios and "at 1000 ms" in ratios
    _equal_time_csv(tmp_path / "equal-time" / "box.csv")
    flat = _flat(" ".join(study_lines.equal_time_lines(tmp_path, root=tmp_path)))
    assert "All 6 points pass the check" in flat and "0.30 at 100 ms" in flat


def test_equal_time_uses_the_studys_own_validated_column(tmp_path):
    _equal_time_csv(tmp_path / "equal-time" / "box.csv", bad=(4, 1.3), validated=[True] * 5 + [False])
    flat = _flat(" ".join(study_lines.equal_time_lines(tmp_path, root=tmp_path)))
    # its own check: the 1.3 mean passed it (as recorded), the last point did not
    assert "left out: photon map (progressive) 1M/pass x 16 (validated false)." in flat
    df = pd.read_csv(tmp_path / "equal-time" / "box.csv")
    df["validated"] = df["validated"].astype(object)
    df.loc[df.index[-2:], "validated"] = None  # rows from before the study checked its points: the check again
    df.to_csv(tmp_path / "equal-time" / "box.csv", index=False)
    flat = _flat(" ".join(study_lines.equal_time_lines(tmp_path, root=tmp_path)))
    assert "left out: photon map (progressive) 1M/pass x 4 (mean ratio 1.30)." in flat


# -- 3. the cluster's photon-pass ratio under the ratio rule ----------------------------------------------
def test_cluster_photon_passes_within_noise_are_not_a_difference(tmp_path):
    _cluster_csv(tmp_path / "cluster" / "results.csv")
    flat = _flat(" ".join(study_lines.cluster_lines(tmp_path, root=tmp_path)))
    assert ("the photon passes themselves: 0.318 (0.308–0.323) s against 0.305 (0.302–0.316) s (≈ 1.04x, within "
            "noise)") in flat
    assert "Overhead of `--cluster local`: +6.800 s per render" in flat and "bit-identical in every run" in flat
    _cluster_csv(tmp_path / "cluster" / "results.csv", cluster_pass=(0.40, 0.41, 0.42))
    flat = _flat(" ".join(study_lines.cluster_lines(tmp_path, root=tmp_path)))
    assert "(1.34x)" in flat and "within noise" not in flat.split("photon passes")[1]
    _cluster_csv(tmp_path / "cluster" / "results.csv", identical=False)
    flat = _flat(" ".join(study_lines.cluster_lines(tmp_path, root=tmp_path)))
    assert "(≈ 1.04x, within noise) ✗ cluster failed validation" in flat and "NOT all bit-identical" in flat


def test_hash_grid_sweep_says_whether_its_best_is_bracketed():
    """Issue 30: the peer's best cell size must be found, not the edge of what was tried."""
    from harness.report.headlines import bracketed
    rows = [{"cell_factor": c, "total_ms": t} for c, t in ((1.0, 5.0), (2.0, 4.5), (4.0, 4.8))]
    assert bracketed(rows, rows[1])
    assert not bracketed(rows[:2], rows[1])           # the best at the top of the sweep
    assert not bracketed(rows, rows[0]) and not bracketed(rows, rows[2])
