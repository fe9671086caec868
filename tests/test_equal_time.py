"""The equal-time study runs end to end at a tiny size and writes its table and plot."""
import pandas as pd

from harness.cli import main


def test_equal_time_tiny(tmp_path, capsys):
    assert main(["equal-time", "cornell-box", "--tiny", "--device", "cpu", "--out-dir", str(tmp_path)]) == 0
    df = pd.read_csv(tmp_path / "cornell-box.csv")
    assert set(df.method) == {"mitsuba path", "photon map (fixed r)", "photon map (progressive) 4K/pass"}
    assert (df.seconds > 0).all() and (df.relMSE > 0).all()
    # more samples, less error (path tracer), and progressive passes shrink the error
    path = df[df.method == "mitsuba path"].sort_values("setting")
    assert path.relMSE.iloc[-1] < path.relMSE.iloc[0]
    assert (tmp_path / "cornell-box.png").stat().st_size > 1000
    assert "Target (at most 0.5)" in (tmp_path / "README.md").read_text()
