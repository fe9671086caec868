"""Experiments end to end with the real measures (not fakes) at their tiny size on the CPU:
bench -> results.csv without errors -> report README. The two that compile many kernel
variants (scaling, stack-depth) run with PHOTONBENCH_SLOW=1."""
import os

import pandas as pd
import pytest

from harness.cli import main

SLOW = pytest.mark.skipif(not os.environ.get("PHOTONBENCH_SLOW"), reason="~1 min each; set PHOTONBENCH_SLOW=1")


@pytest.mark.parametrize("name", ["table1", "traversal", "traversal-scenes", "stages", "photons", "photon-cells", "split-vs-multipass", "registers",
                                  "build",
                                  pytest.param("scaling", marks=SLOW), pytest.param("stack-depth", marks=SLOW)])
def test_experiment_runs_for_real(name, tmp_path):
    from engine.mitsuba_util import LLVM_HINT, best_variant
    from harness.bench import load_experiment
    if "mitsuba-rays" in load_experiment(name).kinds and best_variant(prefer_cuda=False) == "scalar_rgb":
        pytest.skip(f"{name} has Mitsuba peer rows, which need a vectorised Mitsuba variant: {LLVM_HINT}")
    csv = tmp_path / "results.csv"
    assert main(["bench", name, "--tiny", "--out", str(csv)]) == 0
    df = pd.read_csv(csv)
    assert len(df) > 0
    assert "error" not in df or df["error"].isna().all(), df["error"].dropna().tolist()
    assert main(["report", name, "--results", str(csv), "--tiny", "--out-dir", str(tmp_path / "report")]) == 0
    assert "## Results" in (tmp_path / "report" / "README.md").read_text()


IMAGES = """
[experiment]
name = "frames"
kind = "photons"
description = "a photons point that keeps its frame"
reference = "none"

[fixed]
scene = "cornell-box"
width = 16
height = 16
photons = 2048
passes = 1
device = "cpu"
repeats = 1
image = true

[report]
style = "photons"
"""


def test_image_points_keep_their_frames(tmp_path):
    """`image = true`: the frame is kept as EXR + PNG in images/ beside the results and the
    report shows it; paths inside the project are recorded relative to it."""
    from harness.bench.runner import ROOT, relative_images
    toml = tmp_path / "frames.toml"
    toml.write_text(IMAGES)
    csv = tmp_path / "results.csv"
    assert main(["bench", str(toml), "--out", str(csv)]) == 0
    assert main(["report", str(toml), "--results", str(csv), "--out-dir", str(tmp_path / "report")]) == 0
    pngs = sorted((tmp_path / "images").glob("*.png"))
    assert len(pngs) == 1 and pngs[0].with_suffix(".exr").is_file()
    assert "![frame_image](../images/" in (tmp_path / "report" / "README.md").read_text()
    inside = {"frame_image": str(ROOT / "reports" / "x" / "images" / "a.png"), "fps": 1.0}
    assert relative_images(inside)["frame_image"] == os.path.join("reports", "x", "images", "a.png")
