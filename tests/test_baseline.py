"""``bench --baseline OLD.csv [--against NEW.csv]`` (harness.report.baseline, issue 30): a configuration
that got slower beyond the noise band, or stopped validating, fails (exit 1, named); one within
noise passes; environment columns are not part of a configuration; a baseline that cannot be
used is refused (exit 2, one line) before anything is measured. CPU only, CSVs from pandas."""
import json
import sys
import types

import pandas as pd
import pytest

from harness import cli
from harness.cli import bench
from harness.report import baseline

# The column layout of reports/table1/results.csv (a local-stack/uber row of commit cb6999e).
TEMPLATE = {
    "experiment": "table1", "kind": "rays", "scene": "conference", "triangles": 277552, "resolution": "1024x1024",
    "strategy": "local-stack", "layout": "uber", "ray_type": "primary", "photons": None, "passes": None,
    "device_name": "NVIDIA H100 80GB HBM3", "gpu_memory_gb": 79.2, "warp_version": "1.19.0",
    "mitsuba_version": "3.9.1", "driver_version": "13.0", "git_commit": "cb6999e",
    "date": "2026-12-15T15:46:22+00:00", "wall_s": 0.790239, "error": None, "point_key": None, "trial": 0,
    "width": 1024, "height": 1024, "device": "best", "repeats": 10, "warmup": 2, "kd_nodes": 1109061.0,
    "kd_sah_cost": 56.37063906848509, "rays": 1048576, "mismatches": 0, "ties": 0, "misses_vs_reference": 0,
    "shadow_mismatches": 0, "validated": True,
    "validation": "hits vs local-stack/uber on the same rays (t within 1e-05 relative)",
    "median_ms": 0.6960000097751617, "min_ms": 0.6698880195617676, "p10_ms": 0.6815519809722901,
    "p90_ms": 0.7252192258834839, "fps": 1436.7815890161316, "mrays_per_s": 1506.574691484179,
    "repeats_measured": 10, "traversal_ms": None, "intersection_ms": None, "shading_ms": None,
    "nodes": 30.082242965698242, "leaves": 6.159847259521484, "triangles_tested": 12.564617156982422,
    "restarts": 0.0, "overflows": 0.0, "max_depth": 2.4655189514160156, "strategy_params": None,
}


def row(strategy="local-stack", ms=0.696, trial=0, spread=0.02, **kw):
    """A table1-shaped rays row: median ``ms``, p10/p90 at +-``spread`` of it."""
    r = dict(TEMPLATE, strategy=strategy, trial=trial, median_ms=ms, min_ms=ms * (1 - 2 * spread),
             p10_ms=ms * (1 - spread), p90_ms=ms * (1 + spread), fps=1e3 / ms)
    r.update(kw)
    ident = {k: r[k] for k in ("device", "height", "kind", "layout", "ray_type", "scene", "strategy", "width")}
    r["point_key"] = json.dumps(ident, sort_keys=True, separators=(",", ":"))
    return r


def trials(strategy, medians, **kw):
    return [row(strategy, ms, t, **kw) for t, ms in enumerate(medians)]


def write(tmp_path, name, rows):
    p = tmp_path / name
    pd.DataFrame(rows).to_csv(p, index=False)
    return str(p)


def against(capsys, old, new):
    rc = cli.main(["bench", "--baseline", old, "--against", new])
    out, err = capsys.readouterr()
    return rc, out, err


def worse_lines(out):
    """The rows of the "got worse:" table (after its header line, up to the notes and the summary)."""
    lines = out.splitlines()
    if "got worse:" not in lines:
        return []
    rows = lines[lines.index("got worse:") + 2:]
    return [line for line in rows[:next((i for i, x in enumerate(rows) if x.startswith(("  ", "baseline:"))),
                                         len(rows))]]


OLD = trials("local-stack", [0.70, 0.69, 0.71]) + trials("short-stack", [0.90, 0.91, 0.89])


def test_same_results_pass(tmp_path, capsys):
    old = write(tmp_path, "old.csv", OLD)
    # another machine's day and commit: environment columns are not part of a configuration
    new = write(tmp_path, "new.csv", [dict(r, git_commit="abc1234", date="2027-01-02T00:00:00+00:00",
                                           driver_version="13.1", wall_s=2.0) for r in OLD])
    rc, out, err = against(capsys, old, new)
    assert rc == 0, out + err
    assert "none of 2 configurations got worse" in out.splitlines()[-1]
    assert "got worse:" not in out


def test_slower_beyond_noise_fails_naming_it(tmp_path, capsys):
    old = write(tmp_path, "old.csv", OLD)
    new = write(tmp_path, "new.csv",
                trials("local-stack", [0.70, 0.70, 0.71]) + trials("short-stack", [1.2, 1.25, 1.3]))
    rc, out, _ = against(capsys, old, new)
    assert rc == 1
    bad = worse_lines(out)
    assert len(bad) == 1 and "strategy=short-stack" in bad[0] and "median_ms" in bad[0]
    assert "1.39" in bad[0]  # new/old = 1.25 / 0.90
    assert out.splitlines()[-1].startswith("baseline: 1 of 2 configurations got worse beyond the noise band")


def test_slower_within_noise_passes(tmp_path, capsys):
    old = write(tmp_path, "old.csv", OLD)
    # short-stack's median is 4% slower, but its range 0.90-0.96 overlaps the old 0.89-0.91
    new = write(tmp_path, "new.csv",
                trials("local-stack", [0.70, 0.69, 0.71]) + trials("short-stack", [0.90, 0.94, 0.96]))
    rc, out, _ = against(capsys, old, new)
    assert rc == 0 and worse_lines(out) == []
    assert "(2 within noise, 0 faster" in out.splitlines()[-1]


def test_one_trial_uses_p10_p90(tmp_path, capsys):
    old = write(tmp_path, "old.csv", [row("local-stack", 1.0, spread=0.05)])             # 0.95..1.05
    near = write(tmp_path, "near.csv", [row("local-stack", 1.08, spread=0.05)])          # 1.026..1.134: overlaps
    far = write(tmp_path, "far.csv", [row("local-stack", 1.2, spread=0.05)])             # 1.14..1.26: apart
    assert against(capsys, old, near)[0] == 0
    rc, out, _ = against(capsys, old, far)
    assert rc == 1 and "strategy=local-stack" in worse_lines(out)[0]


def test_validated_then_failed_or_error_is_a_failure(tmp_path, capsys):
    old = write(tmp_path, "old.csv", OLD)
    new_rows = trials("local-stack", [0.70, 0.69, 0.71]) + trials("short-stack", [0.90, 0.91, 0.89])
    new_rows[4].update(validated=False, mismatches=12)  # one trial of short-stack disagrees now
    rc, out, _ = against(capsys, old, write(tmp_path, "failed.csv", new_rows))
    assert rc == 1
    bad = worse_lines(out)
    assert len(bad) == 1 and "strategy=short-stack" in bad[0] and "fails validation now" in bad[0]
    assert "1 no longer validated" in out.splitlines()[-1]
    # the measure raised: the row has no numbers, only its error
    crashed = new_rows[:3] + [{**TEMPLATE, "strategy": "short-stack", "point_key": OLD[3]["point_key"],
                                           "trial": t, "error": "RuntimeError: out of memory", "validated": None,
                                           "median_ms": None} for t in range(3)]
    rc, out, _ = against(capsys, old, write(tmp_path, "crashed.csv", crashed))
    assert rc == 1 and "fails to run now: RuntimeError: out of memory" in out


def test_failed_before_is_not_compared(tmp_path, capsys):
    old_rows = [dict(r, validated=False) if r["strategy"] == "short-stack" else r for r in OLD]
    new = trials("local-stack", [0.70, 0.69, 0.71]) + trials("short-stack", [5.0, 5.0, 5.0])
    rc, out, _ = against(capsys, write(tmp_path, "old.csv", old_rows), write(tmp_path, "new.csv", new))
    assert rc == 0  # only validated rows count: a slower short-stack that was not validated is no regression
    assert "not compared: rays strategy=short-stack (failed validation in OLD)" in out


def test_only_in_one_file_is_listed_not_failed(tmp_path, capsys):
    old = write(tmp_path, "old.csv", OLD)
    new = write(tmp_path, "new.csv", trials("local-stack", [0.70, 0.69, 0.71]) + trials("ropes", [0.5, 0.5, 0.5]))
    rc, out, _ = against(capsys, old, new)
    assert rc == 0
    assert f"only in {old}: rays strategy=short-stack" in out and f"only in {new}: rays strategy=ropes" in out


def test_kinds_and_their_time_columns(tmp_path):
    # photons: total_ms, one trial without percentiles -> min_ms..total_ms; build: build_ms; kernels: skipped
    pk = lambda **d: json.dumps(d, sort_keys=True, separators=(",", ":"))  # noqa: E731
    photons = {"kind": "photons", "point_key": pk(kind="photons", scene="cornell-box"), "total_ms": 2.0,
               "min_ms": 1.9, "validated": True, "trial": 0}
    build = {"kind": "build", "point_key": pk(kind="build", builder="kd-gpu"), "build_ms": 40.0, "min_ms": 39.0,
             "p10_ms": 39.5, "p90_ms": 41.0, "validated": True, "trial": 0}
    kern = {"kind": "kernels", "point_key": pk(kind="kernels"), "registers": 80, "trial": 0}
    old = pd.DataFrame([photons, build, kern])
    cfg, skipped = baseline.configurations(old)
    assert skipped == 1 and sorted(c.metric for c in cfg.values()) == ["build_ms", "total_ms"]
    ph = cfg[photons["point_key"]]
    assert (ph.value, ph.lo, ph.hi) == (2.0, 1.9, 2.0)
    new = pd.DataFrame([dict(photons, total_ms=2.5, min_ms=2.4), dict(build, build_ms=40.5)])
    verdicts, info = baseline.compare_tables(old, new)
    assert {v.old.kind: v.outcome for v in verdicts} == {"photons": "slower", "build": "within-noise"}
    assert info["skipped_old"] == 1
    # a photons row without min_ms: its range is unknown; slower, but not judged (no failure)
    verdicts, _ = baseline.compare_tables(pd.DataFrame([dict(photons, min_ms=None)]),
                                          pd.DataFrame([dict(photons, total_ms=9.0, min_ms=None)]))
    assert [v.outcome for v in verdicts] == ["spread-unknown"] and not verdicts[0].worse


@pytest.mark.parametrize("make, words", [
    (lambda p: None, "no such file"),
    (lambda p: p.write_text(""), "cannot read it"),
    (lambda p: p.write_bytes(b"\xff\xfe\x00garbage\x00\n\x01"), "cannot read it"),
    (lambda p: pd.DataFrame([{"kind": "rays", "median_ms": 1.0}]).to_csv(p, index=False), "no column point_key"),
    (lambda p: pd.DataFrame([{k: v for k, v in row().items() if k != "median_ms"}]).to_csv(p, index=False),
     "median_ms (kind rays)"),
])
def test_bad_baseline_exit_2_one_line(tmp_path, capsys, make, words):
    bad = tmp_path / "old.csv"
    make(bad)
    new = write(tmp_path, "new.csv", OLD)
    rc, out, err = against(capsys, str(bad), new)
    assert rc == 2 and out == ""
    assert err.count("\n") == 1 and err.startswith("error: --baseline ") and words in err and "Traceback" not in err


def test_against_needs_baseline_and_no_experiment(tmp_path, capsys):
    new = write(tmp_path, "new.csv", OLD)
    assert cli.main(["bench", "--against", new]) == 2
    assert "needs --baseline" in capsys.readouterr().err
    assert cli.main(["bench", "stages", "--baseline", new, "--against", new]) == 2
    assert "give no EXPERIMENT" in capsys.readouterr().err
    not_results = write(tmp_path, "other.csv", [{"scene": "conference", "fps": 12.0}])
    assert cli.main(["bench", "--baseline", new, "--against", not_results]) == 2
    assert capsys.readouterr().err.startswith(f"error: --against {not_results}: not a bench results table")


def test_different_devices_are_noted(tmp_path, capsys):
    old = write(tmp_path, "old.csv", OLD)
    new = write(tmp_path, "new.csv", [dict(r, device_name="NVIDIA A100-SXM4-40GB") for r in OLD])
    rc, out, _ = against(capsys, old, new)
    assert rc == 0 and "note: measured on NVIDIA H100 80GB HBM3 in" in out and "NVIDIA A100-SXM4-40GB" in out


# -- bench EXPERIMENT --baseline: after the run, before anything when the baseline is bad -----------
def fake_rays_factory(calls, scale=1.0):
    def fake_rays(scene, width, height, strategy, layout, ray_type, device="best", repeats=1, warmup=0, **kw):
        calls.append(scene)
        ms = scale * (2.0 if ray_type == "primary+shadow" else 1.0) * (3.0 if scene == "chairs-4" else 1.0)
        return {"triangles": 36, "rays": width * height, "median_ms": ms, "min_ms": 0.9 * ms, "p10_ms": 0.95 * ms,
                "p90_ms": 1.05 * ms, "fps": 1e3 / ms, "validated": True, "mismatches": 0, "device_name": "Fake CPU"}
    return fake_rays


@pytest.fixture
def fake_measures(monkeypatch):
    monkeypatch.setenv("PHOTONBENCH_GIT_COMMIT", "test123")
    fake = types.ModuleType("harness.bench.measures")
    fake.MEASURES = {}
    monkeypatch.setitem(sys.modules, "harness.bench.measures", fake)
    return fake


def test_bench_experiment_with_baseline(tmp_path, capsys, fake_measures):
    calls = []
    fake_measures.MEASURES["rays"] = fake_rays_factory(calls)
    old = tmp_path / "old.csv"
    assert bench.main(["stages", "--tiny", "--out", str(old)]) == 0
    n = len(calls)
    assert n == len(bench.load_experiment("stages").points(tiny=True))
    # the same speed again: exit 0; the results CSV is written as without --baseline
    assert bench.main(["stages", "--tiny", "--out", str(tmp_path / "same.csv"), "--baseline", str(old)]) == 0
    out = capsys.readouterr().out
    assert "rows (0 with errors)" in out and f"none of {n} configurations got worse" in out
    assert len(pd.read_csv(tmp_path / "same.csv")) == n
    # twice as slow everywhere: exit 1, every configuration named
    fake_measures.MEASURES["rays"] = fake_rays_factory(calls, scale=2.0)
    assert bench.main(["stages", "--tiny", "--out", str(tmp_path / "slow.csv"), "--baseline", str(old)]) == 1
    out = capsys.readouterr().out
    assert len(worse_lines(out)) == n and "scene=chairs-4 ray_type=primary+shadow" in out
    assert f"{n} of {n} configurations got worse" in out.splitlines()[-1]


def test_bench_bad_baseline_refused_before_measuring(tmp_path, capsys, fake_measures):
    calls = []
    fake_measures.MEASURES["rays"] = fake_rays_factory(calls)
    out = tmp_path / "new.csv"
    assert bench.main(["stages", "--tiny", "--out", str(out), "--baseline", str(tmp_path / "nope.csv")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "nope.csv: no such file" in err
    assert calls == [] and not out.exists()
