"""Experiments end to end with the real measures (not fakes) at their tiny size on the CPU:
bench -> results.csv without errors -> report README. The two that compile many kernel
variants (scaling, stack-depth) run with PHOTONBENCH_SLOW=1."""
import os

import pandas as pd
import pytest

from harness.cli import main

SLOW = pytest.mark.skipif(not os.environ.get("PHOTONBENCH_SLOW"), reason="~1 min each; set PHOTONBENCH_SLOW=1")


@pytest.mark.parametrize("name", ["table1", "stages", "photons", "photon-cells", "split-vs-multipass", "registers",
                                  pytest.param("scaling", marks=SLOW), pytest.param("stack-depth", marks=SLOW)])
def test_experiment_runs_for_real(name, tmp_path):
    csv = tmp_path / "results.csv"
    assert main(["bench", name, "--tiny", "--out", str(csv)]) == 0
    df = pd.read_csv(csv)
    assert len(df) > 0
    assert "error" not in df or df["error"].isna().all(), df["error"].dropna().tolist()
    assert main(["report", name, "--results", str(csv), "--tiny", "--out-dir", str(tmp_path / "report")]) == 0
    text = (tmp_path / "report" / "README.md").read_text()
    assert "## Results" in text
    if name == "photons":  # `image = true` points keep their frame beside the results; the report shows it
        pngs = sorted((tmp_path / "images").glob("*.png"))
        assert pngs and all(p.with_suffix(".exr").is_file() for p in pngs)
        assert "![frame_image](../images/" in text
        from harness.bench import ROOT, _relative_images
        inside = {"frame_image": str(ROOT / "reports" / "x" / "images" / "a.png"), "fps": 1.0}
        assert _relative_images(inside)["frame_image"] == os.path.join("reports", "x", "images", "a.png")
