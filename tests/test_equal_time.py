"""The equal-time study runs end to end at a tiny size and writes its table and plot."""
import pandas as pd

from harness.studies import equal_time
from harness.cli import main


def test_equal_time_tiny(tmp_path, capsys):
    assert main(["equal-time", "cornell-box", "--tiny", "--device", "cpu", "--out-dir", str(tmp_path)]) == 0
    df = pd.read_csv(tmp_path / "cornell-box.csv")
    assert set(df.method) == {"mitsuba path", "photon map (fixed r)", "photon map (progressive) 4K/pass"}
    assert (df.seconds > 0).all() and (df.relMSE > 0).all()
    assert set(df.estimator.dropna()) == {"direct-vis"} and df[df.method == "mitsuba path"].estimator.isna().all()
    # more samples, less error (path tracer), and progressive passes shrink the error
    path = df[df.method == "mitsuba path"].sort_values("setting")
    assert path.relMSE.iloc[-1] < path.relMSE.iloc[0]
    assert (tmp_path / "cornell-box.png").stat().st_size > 1000
    text = (tmp_path / "README.md").read_text()
    assert "Target (at most 0.5)" in text and "gather_rays=1" not in text  # no such curve in this study


def test_equal_time_every_estimator(tmp_path):
    """--estimators all: one curve per estimator (the paper's direct visualisation keeps its
    fixed-radius and progressive curves), an estimator column, one chart per scene."""
    assert main(["equal-time", "cornell-glass", "--tiny", "--device", "cpu", "--out-dir", str(tmp_path),
                 "--estimators", "all"]) == 0
    df = pd.read_csv(tmp_path / "cornell-glass.csv")
    for col in ("scene", "method", "setting", "seconds", "relMSE", "mean_ratio", "device", "git_commit", "estimator"):
        assert col in df
    assert set(df.estimator.dropna()) == {"direct-vis", "nee", "final-gather", "sppm", "vcm", "bdpt", "bpm", "lt"}
    for est in ("vcm", "bdpt", "bpm", "lt"):  # their own series: light subpaths, camera subpaths per pixel
        rows = df[df.estimator == est]
        assert list(rows.method.unique()) == [f"{est} 1K/pass, radius x1", f"{est} 1K/pass, 4 spp, radius x1"]
        assert list(rows.setting) == [1, 2] * 2 and (rows.relMSE > 0).all()
    for est in ("nee", "final-gather", "sppm"):
        rows = df[df.estimator == est]
        # the 1-eye-sample series, then the eye series (fewer photons, more eye samples per pass),
        # then final gathering's own: one gather ray per eye sample
        own = ([f"{est} 1K/pass, 4 spp, gather_rays=1", f"{est} 1K/pass, 4 spp, gather_rays=1, radius x1"]
               if est == "final-gather" else [])
        assert list(rows.method.unique()) == [f"{est} 4K/pass", f"{est} 1K/pass, 4 spp", f"{est} 1K/pass, 4 spp, radius x1",
                                              *own]
        assert list(rows.setting) == [1, 2] * (3 + len(own))
        assert (rows.relMSE > 0).all() and (rows.seconds > 0).all()
    assert (tmp_path / "cornell-glass.png").stat().st_size > 1000
    # every curve of the chart drawn apart: colour per estimator, line per series, marker per variant
    styles, seen = [], 0
    for method, g in df.groupby("method", sort=False):
        est = g.estimator.iloc[0]
        st = equal_time.curve_style(method, est, seen)
        styles.append((st["color"], st["ls"], st["marker"]))
        seen += est == "direct-vis"
    assert len(set(styles)) == len(styles) == df.method.nunique()
    text = (tmp_path / "README.md").read_text()
    assert "Estimator sppm over the path tracer at equal time" in text
    assert "one gather ray per eye sample (`gather_rays=1`" in text


def test_equal_time_unknown_estimator(tmp_path, capsys):
    assert main(["equal-time", "cornell-box", "--tiny", "--device", "cpu", "--out-dir", str(tmp_path),
                 "--estimators", "nee,beams"]) == 2
    err = capsys.readouterr().err
    assert '"beams": estimator unknown' in err and "sppm" in err and not list(tmp_path.iterdir())


def test_goal_verdict_says_where_and_by_how_much():
    """Issue 14's goal per estimator: met or missed at each compared budget, by how much, and the
    slopes that explain the trend."""
    import pandas as pd

    rows = [dict(scene="cornell-glass", method="mitsuba path", setting=s, seconds=t, relMSE=e)
            for s, t, e in ((1, 0.01, 0.1), (4, 0.04, 0.025), (16, 0.16, 0.00625))]
    rows += [dict(scene="cornell-glass", method="nee 1M/pass", setting=s, seconds=t, relMSE=e)
             for s, t, e in ((1, 0.01, 0.02), (4, 0.04, 0.01), (16, 0.16, 0.005))]
    df = pd.DataFrame(rows)
    text = equal_time.goal_verdict(df, "nee", "nee ")
    # ratios 0.2, 0.4, 0.8: the last misses the 0.5 goal by 1.6x
    assert "not met" in text and "0.80 at 160 ms (1.6x the goal)" in text
    assert "nee 1M/pass (10 to 160 ms): 0.80 at 160 ms" in text
    assert "time^-0.50 (the path tracer's time^-1.00)" in text and "grows" in text
    # A second curve of the same estimator (more eye samples per pass) that stays within the goal
    # meets it; the first curve's miss is still listed.
    rows2 = [dict(scene="cornell-glass", method="nee 256K/pass, 8 spp", setting=s, seconds=t, relMSE=e)
             for s, t, e in ((1, 0.012, 0.02), (4, 0.05, 0.005), (16, 0.15, 0.002))]
    two = pd.concat([df, pd.DataFrame(rows2)], ignore_index=True)
    text = equal_time.goal_verdict(two, "nee", "nee ")
    assert "met** by nee 256K/pass, 8 spp at every budget" in text and "nee 1M/pass (10 to 160 ms): 0.80 at 160 ms" in text
    assert "nee 256K/pass, 8 spp (12 to 150 ms): within the goal" in text
    df.loc[df.method == "nee 1M/pass", "relMSE"] *= 0.5
    assert "met** by nee 1M/pass at every budget compared" in equal_time.goal_verdict(df, "nee", "nee ")
    assert equal_time.estimator_method("nee", 1 << 18, 8) == "nee 256K/pass, 8 spp"
    assert equal_time.estimator_method("final-gather", 1 << 18, 8, {"gather_rays": 1}) == \
        "final-gather 256K/pass, 8 spp, gather_rays=1"
    assert equal_time.estimator_method("final-gather", 1 << 18, 8, {"gather_rays": 1}, 1.0) == \
        "final-gather 256K/pass, 8 spp, gather_rays=1, radius x1"


def test_goal_verdict_compares_at_the_path_tracers_points_too():
    """A curve whose own points avoid the budget where the path tracer catches up does not meet the
    goal there: the ratio is taken at both curves' points (each interpolated log-log), as in the
    H100 cornell-glass run where nee 256K/pass, 8 spp had points at 29 and 104 ms (ratios 0.3) and
    the next at 402 ms, past the path tracer's last point (380 ms), where the two had met."""
    import pandas as pd

    rows = [dict(scene="cornell-glass", method="mitsuba path", setting=s, seconds=t, relMSE=e)
            for s, t, e in ((16, 0.01, 0.1), (64, 0.03, 0.03), (256, 0.1, 0.008), (1024, 0.38, 0.0025))]
    rows += [dict(scene="cornell-glass", method="nee 256K/pass, 8 spp", setting=s, seconds=t, relMSE=e)
             for s, t, e in ((4, 0.029, 0.0052), (16, 0.104, 0.0028), (64, 0.402, 0.0024))]
    df = pd.DataFrame(rows)
    rs, span = equal_time.curve_ratios(df, "nee 256K/pass, 8 spp", *equal_time.GOAL_BUDGETS)
    assert span == (0.029, 0.38) and [t for t, _ in rs] == [0.029, 0.03, 0.1, 0.104, 0.38]
    assert all(v < 0.5 for t, v in rs if t < 0.2) and rs[-1][1] > 0.9  # caught up at 380 ms
    # The curve's own points alone (the old rule) would all be within the goal.
    assert all(v <= 0.5 for _, _, v in equal_time.ratios(df, "nee 256K/pass, 8 spp"))
    text = equal_time.goal_verdict(df, "nee", "nee ")
    assert "not met" in text and "at 380 ms" in text and "(29 to 380 ms)" in text


def test_points_are_checked_and_the_check_can_fail():
    """Issue 30: a point counts only with a finite relMSE and its mean within MEAN_TOLERANCE."""
    from harness.studies.equal_time import MEAN_TOLERANCE, check_point
    assert check_point(0.01, 1.0 + MEAN_TOLERANCE / 2)[0]
    assert not check_point(0.01, 1.3)[0]
    assert not check_point(float("nan"), 1.0)[0] and not check_point(float("inf"), 1.0)[0]
    assert not check_point(0.01, float("nan"))[0]
    assert "mean" in check_point(0.01, 1.0)[1]


def test_readme_leaves_unchecked_points_out_of_the_ratios(tmp_path):
    rows = [dict(scene="cornell-box", method="mitsuba path", setting=s, seconds=0.01 * s, relMSE=0.1 / s,
                 mean_ratio=1.0, width=8, height=8, max_depth=8, device="cpu", device_name="cpu") for s in (1, 4, 16)]
    rows += [dict(rows[0], method=f"{equal_time.PROGRESSIVE} 4K/pass", setting=k, seconds=0.02 * k, relMSE=0.01,
                  mean_ratio=m) for k, m in ((1, 1.0), (2, 1.3))]
    pd.DataFrame(rows).to_csv(tmp_path / "cornell-box.csv", index=False)
    equal_time.write_readme(tmp_path)
    text = (tmp_path / "README.md").read_text()
    assert "4 of 5 points pass" in text and "| 1.3000 | ✗ |" in text
    assert "x 2 passes" not in text and "x 1 passes" in text   # the failing point is in no ratio
