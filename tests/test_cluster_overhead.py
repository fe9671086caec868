"""harness/cluster_overhead.py in its tiny mode on the CPU (one local Ray instance per cluster
run): the CSV has a device and a cluster row with bit-identical images, and the report writes
README.md and the plot from it."""
import pandas as pd
import pytest

pytest.importorskip("ray")

from harness import cluster_overhead as co  # noqa: E402


def test_tiny_cpu_run_and_report(tmp_path):
    csv = tmp_path / "cluster" / "results.csv"
    assert co.main(["run", "--tiny", "--out", str(csv)]) == 0
    df = pd.read_csv(csv)
    assert list(df["mode"]) == ["device", "cluster"]
    assert df["identical"].astype(bool).all()
    for col in ("device_name", "warp_version", "ray_version", "git_commit", "date", "wall_s", "photon_pass_s"):
        assert col in df.columns and df[col].notna().all(), col
    assert (df["wall_s"] > 0).all() and (df["photon_pass_s"] > 0).all()
    assert co.main(["report", str(csv)]) == 0
    text = (tmp_path / "cluster" / "README.md").read_text()
    assert "Overhead of `--cluster local`" in text and "bit-identical in every run" in text
    assert (tmp_path / "cluster" / "cluster_overhead.png").stat().st_size > 1000
