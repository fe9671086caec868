"""The estimator study (issue 14's Conference goal) runs end to end in tiny mode on the CPU and
writes its table, images, panel and README; its verdict fails a wrong image and an overrun."""
import numpy as np
import pandas as pd
import pytest

from harness.studies import estimator_study as es
from harness.cli import main


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("estimators")
    assert main(["estimator-study", "cornell-box", "--tiny", "--out-dir", str(out)]) == 0
    return out


def test_tiny_files_and_columns(tiny_run):
    from engine.photon.estimators import names
    df = es.read_results(tiny_run)
    assert list(df.columns) == list(es.COLUMNS)
    assert list(df.variant) == list(es.PASS_SETTINGS) and set(df.estimator) == set(names())
    per_pass = [es.PASS_SETTINGS[v]["spp"] for v in df.variant]
    assert set(df.scene) == {"cornell-box"} and (df.spp == df.passes * per_pass).all()
    assert "gather_rays=1" in df.settings[df.variant == "final-gather-1ray-4spp"].iloc[0]
    assert set(df.reference) == {"path_d8_64x64_spp16384_s0"} and set(df.width) == {64} and set(df.max_depth) == {8}
    assert df.tiny.all() and set(df.device) == {"cpu"} and df.git_commit.notna().all() and df.date.notna().all()
    assert (df.passes >= 1).all() and (df.passes <= es.TINY["max_passes"]).all() and (df.seconds > 0).all()
    assert (df.photons == df.passes * es.TINY["photons_per_pass"]).all()
    assert ((df.relMSE > 0) & (df.FLIP > 0) & (df.SSIM <= 1)).all() and (abs(df.mean_ratio - 1) < 0.1).all()
    for _, r in df.iterrows():  # the recorded verdict is the goal's, from the recorded numbers
        met, text = es.goal_verdict(r.relMSE, r.FLIP, r.seconds, r.budget)
        assert bool(r.goal_met) == met and r.verdict == text
        for f in (f"cornell-box-{r.variant}.exr", f"cornell-box-{r.variant}.png"):
            assert (tiny_run / f).stat().st_size > 100
    assert (tiny_run / "cornell-box-panel.png").stat().st_size > 10_000
    text = (tiny_run / "README.md").read_text()
    assert "| estimator | settings |" in text and "![cornell-box](cornell-box-panel.png)" in text
    assert all(f"- **{v}**: " in text for v in df.variant) and "Issue 14's goal (relMSE <= 0.002" in text
    assert not list(tiny_run.glob("*.tmp*"))  # atomic writes leave nothing behind


def test_headline_in_readme_results_only_with_csv(tiny_run, tmp_path):
    from harness.studies.readme import estimator_study_lines as _h_estimator_study
    assert _h_estimator_study(tmp_path) == []
    (tmp_path / "estimators").mkdir()
    (tmp_path / "estimators" / "results.csv").write_text((tiny_run / "results.csv").read_text())
    text = " ".join(" ".join(_h_estimator_study(tmp_path)).split())
    assert text.startswith("- **estimators** (`reports/estimators`; CPU;") and "Issue 14's goal" in text


def test_verdict_fails_a_wrong_image_and_an_overrun():
    """The goal from real metrics: the reference itself meets it, a 30% too bright copy does not
    (and the verdict says by how much), nor does a perfect image over the budget."""
    from engine.imageio import read_exr
    from harness.report.metrics import compute_all
    ref = read_exr(es.ROOT / "reference" / "cornell-box" / "path_d8_64x64_spp16384_s0.exr")
    same = compute_all(ref, ref, ("relMSE", "FLIP"))
    assert es.goal_verdict(same["relMSE"], same["FLIP"], 0.5, 1.0)[0]
    wrong = compute_all(ref * 1.3, ref, ("relMSE", "FLIP"))
    met, text = es.goal_verdict(wrong["relMSE"], wrong["FLIP"], 0.5, 1.0)
    assert not met and "relMSE" in text and "x the goal" in text
    met, text = es.goal_verdict(same["relMSE"], same["FLIP"], 1.2, 1.0)
    assert not met and "GPU time 1.2 s > the 1 s budget (1.20x)" in text
    met, text = es.goal_verdict(0.0019, 0.051, 0.9, 1.0)
    assert not met and "HDR-FLIP 0.051 > 0.05 (1.0x the goal)" in text and "relMSE" not in text
    assert not es.goal_verdict(float("nan"), 0.0, 0.1, 1.0)[0]


def test_unknown_estimator_and_bad_budget(tmp_path, capsys):
    assert main(["estimator-study", "cornell-box", "--tiny", "--out-dir", str(tmp_path), "--estimators", "nee,beams"]) == 2
    err = capsys.readouterr().err
    assert '"beams": estimator variant unknown' in err and "sppm-4spp" in err
    assert main(["estimator-study", "cornell-box", "--tiny", "--out-dir", str(tmp_path), "--budget", "0"]) == 2
    assert main(["estimator-study", "bunny", "--tiny", "--out-dir", str(tmp_path)]) == 2
    assert "no committed path reference" in capsys.readouterr().err
    assert not list(tmp_path.iterdir())


@pytest.mark.parametrize("slow, expect", [
    (1.3, [1, 1, 90, 69]),    # the long render is slower per pass than calibrated: once more, fewer passes
    (0.5, [1, 1, 90, 180]),   # faster (e.g. the progressive radius shrinks): once more, more passes
    (0.95, [1, 1, 90]),       # close enough: kept
])
def test_calibration_fills_the_budget(monkeypatch, slow, expect):
    """Passes = budget x SAFETY / one pass, corrected once by the long render's measured time."""
    import engine.photon as photon

    calls = []

    def fake_render(tracer, p, progress=False):
        calls.append(p.passes)
        per = 0.01 if len(calls) <= 2 else 0.01 * slow
        return np.zeros((1, 1, 3), np.float32), {"eye_s": per * p.passes}

    class Scene:
        bounds = np.array([[0, 0, 0], [1, 1, 1]], np.float32)

    class Tracer:
        scene = Scene()

    monkeypatch.setattr(photon, "render_photonmap", fake_render)
    img, p, st, t1 = es.calibrate_and_render(Tracer(), "nee", 1.0, 8, progress=False)
    assert t1 == pytest.approx(0.01) and calls == expect
    assert p.passes == calls[-1] and st["eye_s"] == pytest.approx(0.01 * slow * p.passes) and st["eye_s"] <= 1.0


def test_calibration_keeps_the_render_that_fit(monkeypatch):
    """Grown after a fast render, the larger one overruns: the first (which fit) is reported."""
    import engine.photon as photon
    times = iter([0.01, 0.01, 0.45, 1.3])

    def fake_render(tracer, p, progress=False):
        return np.full((1, 1, 3), p.passes, np.float32), {"eye_s": next(times)}

    class Tracer:
        scene = type("S", (), {"bounds": np.array([[0, 0, 0], [1, 1, 1]], np.float32)})()

    monkeypatch.setattr(photon, "render_photonmap", fake_render)
    img, p, st, _ = es.calibrate_and_render(Tracer(), "sppm", 1.0, 8, progress=False)
    assert p.passes == 90 and img[0, 0, 0] == 90 and st["eye_s"] == 0.45
