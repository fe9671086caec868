"""Ray cluster (harness/bench/cluster.py) on the CPU: a two-node cluster started here (Ray's
cluster_utils.Cluster, one CPU a node); photon passes on it equal the single-process image bit
for bit, with or without a worker killed mid-pass; an experiment through it gives the rows of a
local run; an unreachable address, a missing GPU and a worker with other package versions each
end with one line `error: ...`, exit code 2 and no output file."""
import pandas as pd
import pytest

ray = pytest.importorskip("ray")
from ray.cluster_utils import Cluster  # noqa: E402

from engine.photon import PhotonParams, render_photonmap  # noqa: E402
from engine.scene import load_scene  # noqa: E402
from engine.tracer import Tracer  # noqa: E402
from harness.bench import cluster as hc  # noqa: E402
from harness.bench import load_experiment, read_results, run_experiment  # noqa: E402
from harness.cli import main  # noqa: E402
from engine.imageio import read_exr  # noqa: E402

RES = 16
PARAMS = dict(photons=4000, passes=4, spp=1, seed=3, max_depth=4)
RENDER_ARGS = ["cornell-box", "--estimator", "direct-vis", "--device", "cpu", "--width", RES, "--height", RES, "--photons", 4000,
               "--passes", 4, "--spp", 1, "--seed", 3, "--max-depth", 4, "--quiet"]


@pytest.fixture(scope="module")
def address():
    """Two nodes of one CPU each: two pass workers, on different nodes."""
    c = Cluster(initialize_head=True, head_node_args={"num_cpus": 1, "include_dashboard": False})
    c.add_node(num_cpus=1)
    c.wait_for_nodes()
    yield c.address
    if ray.is_initialized():
        ray.shutdown()
    c.shutdown()


@pytest.fixture(scope="module")
def single():
    """The single-process image of the same render."""
    tr = Tracer(load_scene("cornell-box", RES, RES), "local-stack", "cpu")
    img, _ = render_photonmap(tr, PhotonParams.from_params(PARAMS), progress=False)
    return img


def cli(*args):
    return main([str(a) for a in args])


def test_cluster_image_equals_single_process(address, single, tmp_path, capsys):
    out = tmp_path / "c.exr"
    assert cli("render", *RENDER_ARGS, "--cluster", address, "--out", out) == 0
    img = read_exr(out)
    assert img.tobytes() == single.tobytes()
    assert "/cpu" in capsys.readouterr().out  # the workers' host/device


def test_library_render_two_workers(address, single):
    scene = load_scene("cornell-box", RES, RES)
    with hc.connect(address):
        img, st = hc.render(scene, "local-stack", "cpu", None, PhotonParams.from_params(PARAMS), progress=False)
    assert img.tobytes() == single.tobytes()
    assert st["workers"] == 2 and st["passes"] == 4 and st["photons_emitted"] == 4000


def test_bidirectional_passes_on_the_cluster(address):
    """vcm's pass runner (engine/photon/vcm) on the workers: the single-process image bit for bit."""
    scene = load_scene("cornell-box", RES, RES)
    p = PhotonParams.from_params(dict(PARAMS, estimator="vcm"))
    local, _ = render_photonmap(Tracer(scene, "local-stack", "cpu"), p, progress=False)
    with hc.connect(address):
        img, st = hc.render(scene, "local-stack", "cpu", None, p, progress=False)
    assert img.tobytes() == local.tobytes()
    assert st["workers"] == 2 and st["estimator"] == "vcm" and st["light_paths"] == 4000


def test_worker_killed_mid_pass_same_image(address, single, tmp_path, monkeypatch):
    marker = tmp_path / "killed"
    monkeypatch.setenv(hc.KILL_ENV, f"1:{marker}")
    out = tmp_path / "k.exr"
    assert cli("render", *RENDER_ARGS, "--cluster", address, "--out", out) == 0
    assert marker.exists()  # pass 1's first attempt did kill its worker
    assert read_exr(out).tobytes() == single.tobytes()


EXPERIMENT = """
[experiment]
name = "cluster-tiny"
kind = "rays"
description = "three strategies on a tiny frame"
reference = "test"

[fixed]
scene = "cornell-box"
width = 16
height = 16
device = "cpu"
repeats = 1
warmup = 0
ray_type = "primary"
layout = "uber"

[[grid]]
strategy = ["local-stack", "kd-restart", "short-stack"]
"""
# Measured values that do not depend on timing.
DETERMINISTIC = ("point_key", "trial", "kind", "strategy", "triangles", "rays", "validated", "mismatches",
                 "git_commit", "warp_version", "mitsuba_version", "error")


def test_experiment_rows_equal_local(address, tmp_path):
    path = tmp_path / "cluster-tiny.toml"
    path.write_text(EXPERIMENT)
    exp = load_experiment(path)
    local = run_experiment(exp, out=tmp_path / "local.csv", progress=False)
    remote = run_experiment(exp, out=tmp_path / "remote.csv", progress=False, cluster=address)
    assert len(remote) == 3 and remote["error"].isna().all()
    cols = [c for c in DETERMINISTIC if c in local.columns] + sorted(c for c in local.columns if c.startswith("counters."))
    key = ["point_key", "trial"]
    a = local[cols].sort_values(key).reset_index(drop=True)
    b = read_results(tmp_path / "remote.csv")[cols].sort_values(key).reset_index(drop=True)
    pd.testing.assert_frame_equal(a.astype(str), b.astype(str))
    # --resume skips the finished (point, trial) rows and runs the one taken out
    kept = pd.read_csv(tmp_path / "remote.csv").iloc[:2]
    kept.to_csv(tmp_path / "remote.csv", index=False)
    again = run_experiment(exp, out=tmp_path / "remote.csv", progress=False, resume=True, cluster=address)
    assert len(again) == 3 and again["error"].isna().all()
    assert sorted(again["point_key"]) == sorted(local["point_key"])
    assert list(pd.read_csv(tmp_path / "remote.csv")["wall_s"].iloc[:2]) == list(kept["wall_s"])


def _fails(capsys, *args, out=None):
    assert cli(*args) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: "), err
    if out is not None:
        assert not out.exists() and not out.with_suffix(".png").exists()
    return err[0]


@pytest.mark.parametrize("where", ["127.0.0.1:1", "ray://127.0.0.1:1"])
def test_unreachable_address(where, tmp_path, capsys):
    out = tmp_path / "u.exr"
    msg = _fails(capsys, "render", *RENDER_ARGS, "--cluster", where, "--out", out, out=out)
    assert "cannot reach" in msg and where in msg


def test_no_gpu_when_cuda_asked(address, tmp_path, capsys):
    out = tmp_path / "g.exr"
    args = [a if a != "cpu" else "cuda:0" for a in RENDER_ARGS]
    msg = _fails(capsys, "render", *args, "--cluster", address, "--out", out, out=out)
    assert "no GPU" in msg
    path = tmp_path / "cluster-tiny.toml"
    path.write_text(EXPERIMENT)
    csv = tmp_path / "g.csv"
    msg = _fails(capsys, "bench", path, "--device", "cuda:0", "--out", csv, "--cluster", address, out=csv)
    assert "no GPU" in msg


def test_worker_with_other_versions(address, tmp_path, capsys, monkeypatch):
    real = hc.driver_versions()
    monkeypatch.setattr(hc, "driver_versions", lambda: {**real, "warp-lang": "0.0.0"})
    out = tmp_path / "v.exr"
    msg = _fails(capsys, "render", *RENDER_ARGS, "--cluster", address, "--out", out, out=out)
    assert "warp-lang" in msg and "0.0.0" in msg
