"""Bench runner: experiment files parse and run end to end (fake measures, no GPU), rows carry
their metadata (a commit, never "unknown"), trials are interleaved, an interrupted run keeps
its rows and --resume finishes it per (point, trial), bad configs fail with the file, line and
key."""
import json
import math
import re
import sys
import types

import pandas as pd
import pytest

from engine.errors import PhotonbenchError, UnknownNameError
from harness import bench, provenance
from harness.bench import ConfigError, load_experiment, run_experiment
from harness.cli import bench as bench_cli

EXPECTED = {"table1", "stages", "scaling", "split-vs-multipass", "stack-depth", "photons", "photon-cells", "registers",
            "build"}


# -- fake measures: deterministic numbers shaped like harness.bench.measures' -----------------------
def _triangles(scene: str) -> int:
    m = re.fullmatch(r"chairs-(\d+)", scene)
    return 1464 * int(m.group(1)) if m else 36


def fake_rays(scene, width, height, strategy, layout, ray_type, device="best", repeats=1, warmup=0,
              strategy_params=None, kd_params=None, leaf_parts=1, layout_params=None):
    n = _triangles(scene)
    fps = 200.0 / math.log(n) / (2.0 if ray_type == "primary+shadow" else 1.0) / leaf_parts
    ms = 1000.0 / fps
    split = layout == "split"
    return {"triangles": n, "rays": width * height, "median_ms": ms, "min_ms": 0.9 * ms, "p10_ms": 0.95 * ms,
            "p90_ms": 1.05 * ms, "mrays_per_s": width * height / ms / 1e3, "fps": fps, "validated": True,
            "mismatches": 0, "nodes": 10.0, "leaves": 2.0, "triangles_tested": 5.0, "restarts": 0.0,
            "overflows": 0, "max_depth": 12,
            "traversal_ms": 0.15 * ms if split else math.nan, "intersection_ms": 0.74 * ms if split else math.nan,
            "shading_ms": 0.11 * ms if split else math.nan, "device_name": "Fake GPU", "gpu_memory_gb": 80.0,
            "warp_version": "1.19.0", "driver_version": "550.00", "counters": {"nodes_p90": 20}}


def fake_mitsuba_rays(scene, width, height, ray_type, device="best", repeats=1, warmup=0):
    return {"triangles": _triangles(scene), "rays": width * height, "median_ms": 2.0, "fps": 500.0,
            "mrays_per_s": width * height / 2e3, "validated": True, "mismatches": 0, "device_name": "Fake GPU"}


def fake_photons(scene, width, height, photons, passes, strategy=None, layout=None, photon_index=None,
                 photon_groups=None, device="best", repeats=1, seed=0, cell_factor=None, cut_factor=None,
                 image=None, estimator=None, estimator_params=None):
    emit = photons * passes * 1e-5
    d = {"emit_ms": emit, "trace_ms": 2 * emit * (1.1 if photon_groups == "independent" else 1.0),
         "index_ms": emit, "gather_ms": 3 * emit,
         "triangles": _triangles(scene), "photons_stored": 2 * photons * passes, "radius": 0.01,
         "device_name": "Fake GPU", "validated": True, "validation": "image vs the CPU back end, same seeds",
         "validation_relmse": 1e-4, "validation_tolerance": 1e-3}
    d["total_ms"] = d["emit_ms"] + d["trace_ms"] + d["index_ms"] + d["gather_ms"]
    d["fps"] = 1000.0 / d["total_ms"]
    return d


def fake_kernels(strategy, layout, device="best"):
    if layout == "uber":
        ks = [{"kernel": "trace_uber", "stage": "uber", "registers": 40, "local_bytes": 128, "occupancy": 0.5}]
    else:
        ks = [{"kernel": "traverse", "stage": "traversal", "registers": 20, "local_bytes": 256, "occupancy": 0.75},
              {"kernel": "intersect", "stage": "intersection", "registers": 30, "local_bytes": 0, "occupancy": 0.6},
              {"kernel": "shade", "stage": "shading", "registers": 36, "local_bytes": 0, "occupancy": 0.5}]
    return {"kernels": ks, "device_name": "Fake GPU"}


def fake_build(scene, builder, device="best", repeats=1, warmup=0, kd_params=None, compare_cpu=True):
    n = _triangles(scene)
    ms = n * math.log(n) * (1e-4 if builder.startswith("kd-gpu") else 1e-3)
    row = {"triangles": n, "builder": builder, "build_ms": ms, "min_ms": ms, "device_name": "Fake GPU"}
    if builder.startswith("kd-"):
        row.update(sah_cost=20.0, nodes=2 * n, leaves=n, depth=20, memory_mb=n * 1e-5, validated=True,
                   validation="structure", **({"sah_vs_cpu": 1.0} if builder == "kd-gpu" else {}))
    return row


FAKE_MEASURES = {"rays": fake_rays, "mitsuba-rays": fake_mitsuba_rays, "photons": fake_photons,
                 "kernels": fake_kernels, "build": fake_build}


def write_toml(tmp_path, text, name="exp.toml"):
    p = tmp_path / name
    p.write_text(text)
    return p


MINIMAL = """\
[experiment]
name = "mini"
kind = "rays"
description = "a small grid"
reference = "nowhere"

[fixed]
scene = "cornell-box"
width = 8
height = 8
ray_type = "primary"
device = "cpu"
repeats = 1

[grid]
strategy = ["local-stack", "kd-restart"]
layout = ["uber", "split", "multipass"]
"""


# -- the experiment files -------------------------------------------------------------------
def test_all_paper_experiments_exist():
    assert EXPECTED <= set(bench.list_experiments())


@pytest.mark.parametrize("name", sorted(EXPECTED))
def test_experiment_parses_with_tiny_section(name):
    exp = load_experiment(name)
    assert exp.name == name and exp.path.stem == name
    assert exp.description and exp.reference
    full, tiny = exp.points(), exp.points(tiny=True)
    assert full and tiny
    assert exp.tiny, "every experiment needs a [tiny] section"
    for p in tiny:
        assert p.params.get("device") == "cpu"
        if "repeats" in bench.KINDS[p.kind]:
            assert p.params["repeats"] == 1
        if "width" in p.params:
            assert p.params["width"] * p.params["height"] <= 64 * 64
        if "photons" in p.params:
            assert p.params["photons"] <= 4096
        assert p.params.get("scene", "cornell-box") != "conference"
    assert len({p.key for p in full}) == len(full)


@pytest.mark.parametrize("name", sorted(EXPECTED))
def test_experiment_runs_tiny_end_to_end(name, tmp_path):
    exp = load_experiment(name)
    out = tmp_path / "results.csv"
    table = run_experiment(exp, tiny=True, out=out, measures=FAKE_MEASURES, progress=False)
    assert out.is_file()
    disk = pd.read_csv(out)
    assert len(disk) == len(table) >= len(exp.points(tiny=True))
    assert disk["error"].isna().all(), disk["error"].dropna().tolist()
    assert (disk["experiment"] == name).all()


def test_table1_grid_matches_the_paper_table():
    exp = load_experiment("table1")
    pts = exp.points()
    rays = [p for p in pts if p.kind == "rays"]
    pairs = {(p.params["strategy"], p.params["layout"]) for p in rays}
    for s in ("local-stack", "kd-restart", "short-stack"):
        for lay in ("uber", "split", "multipass", "wavefront"):
            assert (s, lay) in pairs
    bvh = [p for p in rays if p.params["strategy"] == "warp-bvh"]
    assert {p.params["layout"] for p in bvh} == {"uber", "wavefront"}   # each algorithm in its best layout
    assert {p.params["strategy_params"]["builder"] for p in bvh} == {"sah", "lbvh"}
    assert {p.params["ray_type"] for p in pts} >= {"primary", "primary+shadow"}
    assert {p.params["ray_type"] for p in pts if p.kind == "mitsuba-rays"} >= {"primary", "primary+shadow"}
    assert all(p.params["scene"] == "conference" and p.params["width"] == p.params["height"] == 1024 for p in pts)
    ours = {r["ray_type"]: r["fps"] for r in exp.paper_results if r["work"] == "this paper"}
    assert ours == {"primary": 12.0, "primary+shadow": 7.1}
    peers = sorted((r["work"], r["fps"]) for r in exp.paper_results if r["work"] != "this paper")
    assert peers == [("[2]", 6.7), ("[2]", 16.7), ("[3]", 6.1), ("[3]", 16.0), ("[4]", 7.0), ("[4]", 15.2), ("[5]", 8.0)]


def test_scaling_scenes_are_the_figure_7_steps():
    exp = load_experiment("scaling")
    scenes = {p.params["scene"] for p in exp.points()}
    assert scenes == {f"chairs-{4 ** k}" for k in range(7)}     # the paper's 1..1,024, and 4,096
    assert {p.params["strategy"] for p in exp.points()} >= {"local-stack", "kd-restart", "short-stack", "warp-bvh"}


def test_photons_paper_numbers():
    exp = load_experiment("photons")
    got = {(r["scene"], r["photons"], r["passes"]): r.get("fps", r.get("seconds"))
           for r in exp.paper_results if r["work"] == "this paper"}
    assert got[("cornell-box", 262144, 1)] == 10.4 and got[("cornell-box", 2097152, 8)] == 5.4
    assert got[("cornell-chair", 1048576, 1)] == 1.8 and got[("cornell-chair", 2097152, 8)] == 9.26
    assert got[("conference", 262144, 1)] == 2.0 and got[("conference", 1048576, 1)] == 1.64
    assert got[("conference", 2097152, 8)] == 25.0


# -- rows -------------------------------------------------------------------------------------
def test_rows_carry_metadata_and_flattened_counters(tmp_path):
    exp = load_experiment(write_toml(tmp_path, MINIMAL))
    table = run_experiment(exp, out=tmp_path / "r.csv", measures=FAKE_MEASURES, progress=False)
    assert len(table) == 6
    for c in bench.META_COLUMNS:
        assert c in table.columns, c
    row = bench.read_results(tmp_path / "r.csv").iloc[0]
    assert row["experiment"] == "mini" and row["scene"] == "cornell-box" and row["triangles"] == 36
    assert row["resolution"] == "8x8" and row["ray_type"] == "primary"
    assert row["device_name"] == "Fake GPU" and row["gpu_memory_gb"] == 80.0
    assert row["warp_version"] == "1.19.0" and row["driver_version"] == "550.00"
    assert isinstance(row["mitsuba_version"], str) and row["mitsuba_version"]
    assert re.fullmatch(r"[0-9a-f]{4,40}", str(row["git_commit"]))
    assert row["date"].endswith("+00:00")
    assert row["trial"] == 0
    assert row["counters.nodes_p90"] == 20
    assert json.loads(row["point_key"])["strategy"] == "local-stack"


def test_kernels_expand_to_one_row_per_kernel(tmp_path):
    exp = load_experiment("registers")
    table = run_experiment(exp, tiny=True, out=tmp_path / "r.csv", measures=FAKE_MEASURES, progress=False)
    n_uber = sum(p.params["layout"] == "uber" for p in exp.points(tiny=True))
    n_other = len(exp.points(tiny=True)) - n_uber
    assert len(table) == n_uber + 3 * n_other
    assert set(table["kernel"]) == {"trace_uber", "traverse", "intersect", "shade"}


def test_a_failing_point_records_its_error_and_the_run_goes_on(tmp_path):
    def flaky(**kw):
        if kw["strategy"] == "kd-restart" and kw["layout"] == "split":
            raise RuntimeError("launch failed:\n  out of registers")
        return fake_rays(**kw)

    exp = load_experiment(write_toml(tmp_path, MINIMAL))
    table = run_experiment(exp, out=tmp_path / "r.csv", measures={"rays": flaky}, progress=False)
    assert len(table) == 6
    errors = table["error"].dropna().tolist()
    assert errors == ["RuntimeError: launch failed: out of registers"]
    assert table["fps"].notna().sum() == 5


def test_interrupted_run_keeps_rows_and_resume_finishes_without_duplicates(tmp_path):
    exp = load_experiment(write_toml(tmp_path, MINIMAL))
    out = tmp_path / "r.csv"
    calls = []

    def interrupted(**kw):
        calls.append(kw)
        if len(calls) == 3:
            raise KeyboardInterrupt
        return fake_rays(**kw)

    with pytest.raises(KeyboardInterrupt):
        run_experiment(exp, out=out, measures={"rays": interrupted}, progress=False)
    kept = pd.read_csv(out)
    assert len(kept) == 2
    assert list(kept["layout"]) == ["uber", "split"] and (kept["strategy"] == "local-stack").all()

    with pytest.raises(PhotonbenchError, match="--resume"):
        run_experiment(exp, out=out, measures=FAKE_MEASURES, progress=False)

    resumed = []

    def counting(**kw):
        resumed.append(kw)
        return fake_rays(**kw)

    table = run_experiment(exp, out=out, resume=True, measures={"rays": counting}, progress=False)
    assert len(resumed) == 4
    assert len(table) == 6 and table["point_key"].is_unique
    final = pd.read_csv(out)
    assert len(final) == 6 and final["point_key"].is_unique and final["error"].isna().all()
    # resuming a finished run measures nothing; --repeats does not change which points are done
    again = run_experiment(exp, out=out, resume=True, repeats=3, measures={"rays": counting}, progress=False)
    assert len(resumed) == 4 and len(again) == 6


def test_resume_runs_failed_points_again(tmp_path):
    exp = load_experiment(write_toml(tmp_path, MINIMAL))
    out = tmp_path / "r.csv"

    def broken(**kw):
        if kw["layout"] == "multipass":
            raise ValueError("not built yet")
        return fake_rays(**kw)

    first = run_experiment(exp, out=out, measures={"rays": broken}, progress=False)
    assert first["error"].notna().sum() == 2
    table = run_experiment(exp, out=out, resume=True, measures=FAKE_MEASURES, progress=False)
    assert len(table) == 6 and table["error"].isna().all() and table["point_key"].is_unique


def test_overwrite_and_command_line_overrides(tmp_path):
    exp = load_experiment(write_toml(tmp_path, MINIMAL))
    out = tmp_path / "r.csv"
    run_experiment(exp, out=out, measures=FAKE_MEASURES, progress=False)
    seen = []

    def record(**kw):
        seen.append(kw)
        return fake_rays(**kw)

    run_experiment(exp, out=out, overwrite=True, device="cuda:0", repeats=7, measures={"rays": record}, progress=False)
    assert len(seen) == 6 and all(k["device"] == "cuda:0" and k["repeats"] == 7 for k in seen)
    assert len(pd.read_csv(out)) == 6


def test_missing_measure_kind_is_a_clear_error(tmp_path):
    exp = load_experiment(write_toml(tmp_path, MINIMAL))
    with pytest.raises(PhotonbenchError, match="no measure for kind"):
        run_experiment(exp, out=tmp_path / "r.csv", measures={"photons": fake_photons}, progress=False)


def test_cli_runs_and_reports_interrupt(tmp_path, monkeypatch, capsys):
    fake = types.ModuleType("harness.bench.measures")
    fake.MEASURES = dict(FAKE_MEASURES)
    monkeypatch.setitem(sys.modules, "harness.bench.measures", fake)
    out = tmp_path / "t.csv"
    assert bench_cli.main(["stages", "--tiny", "--out", str(out)]) == 0
    assert "rows" in capsys.readouterr().out
    assert len(pd.read_csv(out)) == len(load_experiment("stages").points(tiny=True))
    # an existing file without --resume: one-line error, exit 2
    assert bench_cli.main(["stages", "--tiny", "--out", str(out)]) == 2
    assert "--resume" in capsys.readouterr().err

    def stop(**kw):
        raise KeyboardInterrupt

    fake.MEASURES["rays"] = stop
    assert bench_cli.main(["stages", "--tiny", "--out", str(tmp_path / "u.csv")]) == 130
    assert bench_cli.main(["--list", "table1"]) == 0
    assert "mitsuba-rays" in capsys.readouterr().out


# -- malformed configs: one line naming the file, the line and the key ----------------------
def _error(tmp_path, text) -> str:
    with pytest.raises(ConfigError) as ei:
        load_experiment(write_toml(tmp_path, text))
    msg = str(ei.value)
    assert "\n" not in msg
    return msg


def _line_of(text, needle) -> int:
    return next(i for i, line in enumerate(text.splitlines(), 1) if needle in line)


@pytest.mark.parametrize("bad, good", [
    ('strategy = ["local-stack", "kd-restart"', 'strategy = ["local-stack", "kd-restart"]'),  # unclosed array
    ("width = 8 8", "width = 8"),                                                              # junk after a value
    ('description = "a small grid', 'description = "a small grid"'),                           # unclosed string
])
def test_toml_syntax_error_names_the_line(tmp_path, bad, good):
    text = MINIMAL.replace(good, bad)
    msg = _error(tmp_path, text)
    assert "syntax error" in msg
    m = re.search(r"exp\.toml:(\d+):", msg)
    assert m, msg
    assert int(m.group(1)) == _line_of(text, bad)


def test_unknown_key_names_the_key_and_line(tmp_path):
    text = MINIMAL.replace("repeats = 1", "repeats = 1\nrepeat_count = 3")
    msg = _error(tmp_path, text)
    assert f"exp.toml:{_line_of(text, 'repeat_count')}:" in msg and "repeat_count" in msg and "unknown" in msg


def test_unknown_grid_key_in_second_block(tmp_path):
    text = MINIMAL.replace("[grid]", "[[grid]]") + '\n[[grid]]\nstrategy = ["warp-bvh"]\nlayout = ["uber"]\nbuilder = ["sah"]\n'
    msg = _error(tmp_path, text)
    assert f"exp.toml:{_line_of(text, 'builder = ')}:" in msg and "[[grid]] #2 builder" in msg


def test_wrong_type_names_the_key_and_line(tmp_path):
    text = MINIMAL.replace("width = 8", 'width = "8"')
    msg = _error(tmp_path, text)
    assert f"exp.toml:{_line_of(text, 'width = ')}:" in msg and "width" in msg and "integer" in msg


def test_grid_value_not_a_list(tmp_path):
    text = MINIMAL.replace('strategy = ["local-stack", "kd-restart"]', 'strategy = "local-stack"')
    msg = _error(tmp_path, text)
    assert f"exp.toml:{_line_of(text, 'strategy = ')}:" in msg and "list" in msg


def test_missing_required_keys(tmp_path):
    msg = _error(tmp_path, MINIMAL.replace('reference = "nowhere"\n', ""))
    assert "reference" in msg and "[experiment]" in msg and "exp.toml:1:" in msg
    text = MINIMAL.replace('ray_type = "primary"\n', "")
    msg = _error(tmp_path, text)
    assert "ray_type" in msg and f"exp.toml:{_line_of(text, '[grid]')}:" in msg


def test_bad_names_and_combinations(tmp_path):
    msg = _error(tmp_path, MINIMAL.replace('"kd-restart"]', '"kd-restrat"]'))
    assert "kd-restrat" in msg and "strategy unknown" in msg and "local-stack" in msg
    text = MINIMAL.replace('strategy = ["local-stack", "kd-restart"]', 'strategy = ["warp-bvh"]')
    msg = _error(tmp_path, text)
    assert "warp-bvh" in msg and "uber" in msg and f"exp.toml:{_line_of(text, 'layout = ')}:" in msg
    msg = _error(tmp_path, MINIMAL.replace('ray_type = "primary"', 'ray_type = "secondary"'))
    assert "secondary" in msg and "primary+shadow" in msg
    msg = _error(tmp_path, MINIMAL + "strategy_params = [{ depth = 99 }]\n")
    assert "depth" in msg
    msg = _error(tmp_path, MINIMAL + "\n[tiny]\nwidth = [4, 8]\n")
    assert "[tiny] width" in msg and "not a grid axis" in msg
    msg = _error(tmp_path, MINIMAL.replace('"multipass"]', '"mega"]'))
    assert '"mega": layout unknown' in msg and "split" in msg
    msg = _error(tmp_path, MINIMAL.replace('kind = "rays"', 'kind = "rayz"'))
    assert "rayz" in msg and "kind unknown" in msg
    msg = _error(tmp_path, MINIMAL.replace('scene = "cornell-box"', 'scene = "cornel-box"'))
    assert "cornel-box" in msg and "scene unknown" in msg


def test_unknown_experiment_name_lists_the_known():
    with pytest.raises(PhotonbenchError, match="table1"):
        load_experiment("no-such-experiment")


# -- trials: interleaved, resumable per (point, trial) ------------------------------------------
def _recording(calls):
    def measure(**kw):
        calls.append((kw["strategy"], kw["layout"]))
        return fake_rays(**kw)
    return measure


def test_trials_are_interleaved_and_carried_by_every_row(tmp_path):
    exp = load_experiment(write_toml(tmp_path, MINIMAL.replace("repeats = 1", "repeats = 1\ntrials = 3")))
    assert exp.trials() == 3 and "trials" not in exp.fixed
    assert all("trials" not in p.params for p in exp.points())  # not a parameter of the measures
    calls = []
    table = run_experiment(exp, out=tmp_path / "r.csv", measures={"rays": _recording(calls)}, progress=False)
    order = [(p.params["strategy"], p.params["layout"]) for p in exp.points()]
    assert calls == order * 3  # round 1 runs every point once, then round 2, then round 3
    assert len(table) == 18 and list(table["trial"]) == [t for t in range(3) for _ in order]
    assert not table.duplicated(["point_key", "trial"]).any()
    # the command line overrides the experiment
    again = run_experiment(exp, out=tmp_path / "s.csv", trials=1, measures=FAKE_MEASURES, progress=False)
    assert set(again["trial"]) == {0}
    with pytest.raises(PhotonbenchError, match="trials"):
        run_experiment(exp, out=tmp_path / "t.csv", trials=0, measures=FAKE_MEASURES, progress=False)


def test_resume_works_per_point_and_trial(tmp_path):
    exp = load_experiment(write_toml(tmp_path, MINIMAL.replace("repeats = 1", "repeats = 1\ntrials = 2")))
    out = tmp_path / "r.csv"
    calls = []

    def interrupted(**kw):
        if len(calls) == 8:  # stops in the second round
            raise KeyboardInterrupt
        return _recording(calls)(**kw)

    with pytest.raises(KeyboardInterrupt):
        run_experiment(exp, out=out, measures={"rays": interrupted}, progress=False)
    kept = pd.read_csv(out)
    assert len(kept) == 8 and list(kept["trial"]) == [0] * 6 + [1] * 2
    calls.clear()
    table = run_experiment(exp, out=out, resume=True, measures={"rays": _recording(calls)}, progress=False)
    order = [(p.params["strategy"], p.params["layout"]) for p in exp.points()]
    assert calls == order[2:]  # only the (point, trial) pairs not yet done
    assert len(table) == 12 and not table.duplicated(["point_key", "trial"]).any()
    # more trials later: --resume runs only the new rounds
    calls.clear()
    table = run_experiment(exp, out=out, resume=True, trials=3, measures={"rays": _recording(calls)}, progress=False)
    assert calls == order and sorted(set(table["trial"])) == [0, 1, 2]


def test_resume_of_a_table_without_trials_counts_it_as_trial_0(tmp_path):
    exp = load_experiment(write_toml(tmp_path, MINIMAL))
    out = tmp_path / "r.csv"
    run_experiment(exp, out=out, measures=FAKE_MEASURES, progress=False)
    old = pd.read_csv(out).drop(columns=["trial"])  # as written before trials existed
    old.to_csv(out, index=False)
    calls = []
    run_experiment(exp, out=out, resume=True, measures={"rays": _recording(calls)}, progress=False)
    assert calls == []
    table = run_experiment(exp, out=out, resume=True, trials=2, measures={"rays": _recording(calls)}, progress=False)
    assert len(calls) == 6 and sorted(table["trial"].tolist()) == [0] * 6 + [1] * 6


def test_trials_setting_is_checked(tmp_path):
    for bad, what in (("trials = 0", ">= 1"), ('trials = "3"', "integer"), ("trials = [1, 2]", "one value"),
                      ("trials = true", "integer")):
        msg = _error(tmp_path, MINIMAL.replace("repeats = 1", f"repeats = 1\n{bad}"))
        assert "[fixed] trials" in msg and what in msg, msg
    msg = _error(tmp_path, MINIMAL + "trials = [2]\n")
    assert "[grid] trials" in msg and "[fixed]" in msg
    exp = load_experiment(write_toml(tmp_path, MINIMAL.replace("repeats = 1", "repeats = 1\ntrials = 4")
                                     + "\n[tiny]\ntrials = 2\n"))
    assert exp.trials() == 4 and exp.trials(tiny=True) == 2


# -- provenance: every row has a commit, or the run is refused -----------------------------------
def test_rows_take_the_commit_from_the_environment(tmp_path, monkeypatch):
    monkeypatch.setenv("PHOTONBENCH_GIT_COMMIT", "abc1234")
    exp = load_experiment(write_toml(tmp_path, MINIMAL))
    table = run_experiment(exp, out=tmp_path / "r.csv", measures=FAKE_MEASURES, progress=False)
    assert set(table["git_commit"]) == {"abc1234"}
    for c in ("device_name", "warp_version", "mitsuba_version", "driver_version", "git_commit", "date"):
        assert table[c].notna().all() and (table[c].astype(str) != "unknown").all(), c


def test_no_commit_means_no_run(tmp_path, monkeypatch, capsys):
    monkeypatch.delenv("PHOTONBENCH_GIT_COMMIT", raising=False)
    monkeypatch.setattr(provenance, "ROOT", tmp_path)  # a directory that is not a git checkout
    with pytest.raises(PhotonbenchError, match="PHOTONBENCH_GIT_COMMIT"):
        provenance.git_commit()
    assert provenance.git_commit(required=False) is None
    exp = load_experiment(write_toml(tmp_path, MINIMAL))
    out = tmp_path / "r.csv"
    calls = []
    with pytest.raises(PhotonbenchError, match="PHOTONBENCH_GIT_COMMIT"):
        run_experiment(exp, out=out, measures={"rays": _recording(calls)}, progress=False)
    assert calls == [] and not out.exists()
    fake = types.ModuleType("harness.bench.measures")
    fake.MEASURES = dict(FAKE_MEASURES)
    monkeypatch.setitem(sys.modules, "harness.bench.measures", fake)
    assert bench_cli.main([str(tmp_path / "exp.toml"), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "PHOTONBENCH_GIT_COMMIT" in err
    monkeypatch.setenv("PHOTONBENCH_GIT_COMMIT", "unknown")  # not a commit either
    with pytest.raises(PhotonbenchError):
        provenance.git_commit()


def test_kd_builder_applies_to_the_kinds_that_trace(tmp_path):
    """bench --kd-builder: kd_params.builder on every point that traces (part of its key), not on
    build points (their builder is their own axis); an unknown name is one line."""
    exp = load_experiment("table1")
    pts = exp.points(tiny=True, kd_builder="gpu")
    assert all(p.params["kd_params"]["builder"] == "gpu" for p in pts if p.kind in bench.KD_TREE_KINDS)
    kd_keys = {p.key for p in pts if p.kind in bench.KD_TREE_KINDS}
    assert kd_keys and kd_keys.isdisjoint({p.key for p in exp.points(tiny=True)})
    build = load_experiment("build")
    assert all("kd_params" not in p.params for p in build.points(tiny=True, kd_builder="cpu"))
    with pytest.raises(UnknownNameError, match="kd-tree builder unknown"):
        run_experiment(exp, tiny=True, out=tmp_path / "r.csv", measures=FAKE_MEASURES, progress=False,
                       kd_builder="numpy")
    bad = MINIMAL.replace('[fixed]', '[fixed]\nkd_params = {builder = "fast"}')
    with pytest.raises(ConfigError, match="kd-tree builder unknown"):
        load_experiment(write_toml(tmp_path, bad))
    text = """
[experiment]
name = "b"
kind = "build"
description = "d"
reference = "r"

[fixed]
scene = "cornell-box"
kd_params = {builder = "gpu"}

[grid]
builder = ["kd-cpu"]

[tiny]
device = "cpu"
"""
    with pytest.raises(ConfigError, match="builder axis"):
        load_experiment(write_toml(tmp_path, text, "b.toml"))


PHOTONS_MINIMAL = """
[experiment]
name = "ph"
kind = "photons"
description = "estimators"
reference = "nowhere"

[fixed]
scene = "cornell-box"
width = 8
height = 8
photons = 1024
passes = 1

[grid]
estimator = ["direct-vis", "nee"]
"""


def test_estimator_grid_key_is_checked_against_the_registry(tmp_path):
    """The photons experiment's `estimator` key: names and parameters from the estimator registry."""
    exp = load_experiment(write_toml(tmp_path, PHOTONS_MINIMAL))
    assert [p.params["estimator"] for p in exp.points()] == ["direct-vis", "nee"]
    text = PHOTONS_MINIMAL.replace('"nee"]', '"photon-beams"]')
    msg = _error(tmp_path, text)
    assert '"photon-beams": estimator unknown' in msg and "final-gather" in msg and "sppm" in msg
    assert f"exp.toml:{_line_of(text, 'estimator = ')}:" in msg
    msg = _error(tmp_path, PHOTONS_MINIMAL + "estimator_params = [{ gather_rays = 0 }]\n")
    assert "gather_rays" in msg  # direct-vis has no such parameter, nee neither
    text = PHOTONS_MINIMAL.replace('estimator = ["direct-vis", "nee"]',
                                   'estimator = ["final-gather"]\nestimator_params = [{ gather_rays = 0 }]')
    msg = _error(tmp_path, text)
    assert "gather_rays must be in 1.." in msg and f"exp.toml:{_line_of(text, 'estimator_params')}:" in msg
    text = PHOTONS_MINIMAL.replace('estimator = ["direct-vis", "nee"]', 'passes = [2]\nestimator_params = [{ x = 1 }]')
    assert "given without an estimator" in _error(tmp_path, text)


_G2 = MINIMAL.replace("[grid]", "[[grid]]")
SCHEMA_ERRORS = [  # (file text, what follows "exp.toml"): the schema's words for each kind of bad value
    (_G2 + '\n[[grid]]\nkind = 3\nstrategy = ["local-stack"]\n',
     ":20: [[grid]] #2 kind: expected a string (one kind per block), got 3"),
    (_G2 + '\n[[grid]]\nkind = "mitsuba-rays"\nstrategy = ["local-stack"]\n',
     ":21: [[grid]] #2 strategy: unknown parameter for kind mitsuba-rays (known: scene, width, height, ray_type, "
     "ray_order, device, repeats, warmup)"),
    (MINIMAL.replace('strategy = ["local-stack", "kd-restart"]', "strategy = []"),
     ":16: [grid] strategy: empty list (a grid axis needs at least one value)"),
    (MINIMAL + "width = [0]\n", ":18: [grid] width: must be >= 1, got 0"),
    (MINIMAL.replace("width = 8", "width = 8.0"), ":9: [fixed] width: expected an integer, got 8.0"),
    (MINIMAL.replace("[grid]", "[grid]\nwidth = [8]").replace("width = 8\n", 'width = "8"\n'),
     ':9: [fixed] width: expected an integer, got "8"'),   # checked though every block overrides it
    (MINIMAL.replace("repeats = 1", "repeats = 1\nstrategy_params = {a = [1]}"),
     ":14: [fixed] strategy_params: a: expected a scalar, got [1]"),
    (MINIMAL.replace("repeats = 1", "repeats = 1\nstrategy_params = 3"),
     ":14: [fixed] strategy_params: expected a table, got 3"),
    (PHOTONS_MINIMAL.replace("passes = 1", "passes = 1\nphoton_groups = 1.5"),
     ":14: [fixed] photon_groups: expected a string or an integer or true or false, got 1.5"),
    (PHOTONS_MINIMAL.replace("passes = 1", "passes = 1\ncell_factor = true"),
     ":14: [fixed] cell_factor: expected a number, got true"),
    (MINIMAL.replace('name = "mini"', 'name = "Mini!"'),
     ':2: [experiment] name: must match [a-z0-9][a-z0-9_-]* (it names reports/<name>/), got "Mini!"'),
    (MINIMAL.replace('reference = "nowhere"', 'reference = "nowhere"\nauthor = "me"'),
     ":6: [experiment] author: unknown key (known: name, kind, description, reference, notes)"),
    (MINIMAL + "\n[foo]\nx = 1\n", ":19: [foo]: unknown table (known tables: experiment, fixed, grid, paper, report, tiny)"),
    (MINIMAL + "\n[report]\nstyle = 'pie'\n",
     ':20: [report] style: "pie": report style unknown (known: table, stages, scaling, photons, kernels, build)'),
    (MINIMAL + "\n[report]\nbaseline = {strategy = ['a']}\n", ':20: [report] baseline: strategy: expected a scalar, got ["a"]'),
    (MINIMAL + '\n[[report.images]]\nfile = "a.png"\n\n[[report.images]]\nfile = 3\n',
     ':23: [[report.images]] #2 file: expected a table with file (a path) and caption, got {"file": 3}'),
    (MINIMAL + "\n[paper]\nfps = 3\n",
     ":20: [paper] fps: unknown key (known: device, source, notes, results; numbers go in [[paper.results]])"),
    (MINIMAL + "\n[[paper.results]]\nfps = 3\n",
     ":19: [[paper.results]] #1: missing or non-string 'work' (e.g. \"this paper\" or \"[2]\")"),
    (MINIMAL + "\n[[paper.results]]\nwork = 'x'\n\n[[paper.results]]\nwork = 'y'\nnote = 1.5\n",
     ":24: [[paper.results]] #2 note: expected a string, got 1.5"),
]


@pytest.mark.parametrize("text, expected", SCHEMA_ERRORS)
def test_schema_errors_name_the_table_the_key_and_the_line(tmp_path, text, expected):
    """The pydantic models' errors in the file's terms: FILE:LINE: [table] key: problem, the problem
    saying what the value should be and what it is."""
    msg = _error(tmp_path, text)
    assert msg.split("exp.toml", 1)[1] == expected, msg
