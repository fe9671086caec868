"""harness/studies/cluster_overhead.py in its tiny mode on the CPU (one local Ray instance per cluster
run): the CSV has a device and a cluster row with bit-identical images, and the report writes
README.md and the plot from it."""
import pandas as pd
import pytest

pytest.importorskip("ray")

from harness.studies import cluster_overhead as co  # noqa: E402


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


def test_headline_from_the_committed_gpu_rows(tmp_path):
    """The README's results section quotes the cluster report's headline (medians of the timed
    rows, warm-ups left out), and says so when an image was not bit-identical."""
    from pathlib import Path

    from harness.studies import readme as study_lines
    committed = Path(__file__).resolve().parents[1] / "reports" / "cluster" / "results.csv"
    if not committed.is_file():
        pytest.skip("no committed cluster results")
    df = pd.read_csv(committed, dtype={"git_commit": str})
    timed = df[~df["warmup"].astype(bool)]
    over = (timed[timed["mode"] == "cluster"]["wall_s"].median() - timed[timed["mode"] == "device"]["wall_s"].median())
    head = co.headline(df)
    assert f"{over:+.3f} s per render" in head and "bit-identical in every run" in head
    (tmp_path / "cluster").mkdir()
    bad = df.copy()
    bad.loc[bad.index[-1], "identical"] = False
    bad.to_csv(tmp_path / "cluster" / "results.csv", index=False)
    lines = " ".join(" ".join(study_lines.cluster_lines(tmp_path)).split())  # wrapped lines, one space apart
    assert "**cluster** (`reports/cluster`;" in lines and "NOT all bit-identical" in lines
    assert co.headline(df[df["mode"] == "device"]) == ""


def test_headline_applies_the_ratio_rule():
    """Issue 30: overlapping ranges of the photon passes read ≈ (the committed H100 rows: 0.302-0.316 s
    against 0.308-0.323 s), ranges apart a plain ratio, and a mode with a differing image no ratio."""
    rows = []
    for mode, walls, passes in (("device", (1.0, 1.1, 1.2), (0.30, 0.31, 0.32)),
                                ("cluster", (2.0, 2.1, 2.2), (0.31, 0.32, 0.33))):
        rows += [dict(mode=mode, warmup=False, wall_s=w, photon_pass_s=p, identical=True) for w, p in zip(walls, passes)]
    df = pd.DataFrame(rows)
    head = co.headline(df)
    assert "(≈ 1.03x, within noise)" in head and "(1.91x the device's wall time" in head
    far = df.copy()
    far.loc[far["mode"] == "cluster", "photon_pass_s"] *= 2
    assert "(2.06x)" in co.headline(far)
    bad = df.copy()
    bad.loc[bad.index[-1], "identical"] = False
    assert "failed validation" in co.headline(bad) and "NOT all bit-identical" in co.headline(bad)
