"""The studies' lines of the README's results section (equal-time, the estimator study, the
cluster overhead): here, above the report whose quantities, formatting and staleness they use;
`report --readme` (harness.cli.report) hands them to harness.report.readme.readme_results."""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from harness.report.fmt import fmt_value, wrap
from harness.report.headlines import commits_text, devices_text
from harness.report import readme as section
from harness.report.readme import readme_stale, warned


def equal_time_checked(df):
    """(the points of an equal-time CSV that pass the study's check, [what was left out and why],
    the check in words): harness.studies.equal_time.check_point, the row's own `validated` where the
    study recorded it (one rule for the study's README and this one)."""
    from harness.studies.equal_time import check_point, checked
    every, good = checked(df)
    left = []
    for _, r in every[~every["validated"]].iterrows():
        rel, mr = float(r.relMSE), float(r.mean_ratio)
        why = ("relMSE not finite" if not np.isfinite(rel) else
               f"mean ratio {fmt_value(mr)}" if not check_point(rel, mr)[0] else "validated false")
        left.append(f"{r.method} x {r.setting} ({why})")
    return good, left, check_point(0.0, 1.0)[1]


def equal_time_lines(reports_dir: Path, root: str | os.PathLike | None = None, cache: dict | None = None) -> list[str]:
    import pandas as pd

    from harness.studies import equal_time
    out = []
    for csv in sorted((reports_dir / "equal-time").glob("*.csv")):
        df = pd.read_csv(csv, dtype={"git_commit": str, "driver_version": str})
        if df.empty:
            continue
        raw = df.to_dict("records")
        good, left, check = equal_time_checked(df)
        sc = df.scene.iloc[0]
        bits = [b for b in (devices_text(raw), commits_text(raw) if "git_commit" in df else "commit not recorded") if b]
        if not check:
            used = (f"Unchecked: the CSV records no mean ratio, so none of its {len(good)} points passed a check "
                    "that can fail.")
        elif left:
            used = (f"Points used: the {len(good)} of {len(df)} that pass the check ({check}); left out: "
                    + ", ".join(left) + ".")
        else:
            used = f"All {len(df)} points pass the check ({check})."
        text = (f"**equal-time, {sc}** (`reports/equal-time`; {'; '.join(bits)}; {df.width.iloc[0]}x{df.height.iloc[0]}, "
                f"max_depth {df.max_depth.iloc[0]}; one run per point): {used}")
        if good.empty:
            text += " No point is left to compare."
        else:
            rs = equal_time.ratios(good)
            text += (" relMSE of the progressive photon map over the path tracer's at equal time: "
                     + ", ".join(f"{v:.2f} at {t * 1e3:.0f} ms" for _, t, v in sorted(rs, key=lambda x: x[1])) + ". "
                     + equal_time.verdict(rs, "The issue-5 target").replace("**", ""))
            for est in equal_time.other_estimators(good):
                er = equal_time.ratios(good, f"{est} ")
                if er:
                    best = min(er, key=lambda x: x[2])
                    text += (f" {est}: best {best[2]:.2f} at {best[1] * 1e3:.0f} ms; "
                             + equal_time.goal_verdict(good, est, f"{est} ").replace("**", ""))
        out += warned(wrap(text), readme_stale(raw, root, cache))
    return out


def estimator_study_lines(reports_dir: Path, root: str | os.PathLike | None = None, cache: dict | None = None) -> list[str]:
    """Issue 14's Conference goal per estimator (reports/estimators/results.csv), if it was run."""
    csv = reports_dir / "estimators" / "results.csv"
    if not csv.is_file():
        return []
    import pandas as pd

    from harness.studies import estimator_study
    df = pd.read_csv(csv, dtype={"git_commit": str, "driver_version": str})
    if df.empty:
        return []
    raw = df.to_dict("records")
    bits = [b for b in (devices_text(raw), commits_text(raw)) if b]
    return warned(wrap(f"**estimators** (`reports/estimators`; {'; '.join(bits)}): " + estimator_study.headline(df)),
                  readme_stale(raw, root, cache))


def cluster_lines(reports_dir: Path, root: str | os.PathLike | None = None, cache: dict | None = None) -> list[str]:
    """Issue 16's overhead of `--cluster local` over one device (reports/cluster/results.csv), if it was run."""
    csv = reports_dir / "cluster" / "results.csv"
    if not csv.is_file():
        return []
    import pandas as pd
    from harness.studies import cluster_overhead
    df = pd.read_csv(csv, dtype={"git_commit": str, "driver_version": str})
    head = cluster_overhead.headline(df) if not df.empty else ""
    if not head:
        return []
    raw = df.to_dict("records")
    bits = [b for b in (devices_text(raw), commits_text(raw)) if b]
    e = df.iloc[0]
    return warned(wrap(f"**cluster** (`reports/cluster`; {'; '.join(bits)}): {e['scene']} {e['width']}x{e['height']}, "
                       f"{int(e['photons']):,} photons in {e['passes']} passes, `--cluster local` (one pass actor per "
                       f"GPU) against `--device {e['device']}`: " + head.replace("**", "")), readme_stale(raw, root, cache))


# The studies' lines of the results section, in its order.
STUDY_LINES = (equal_time_lines, estimator_study_lines, cluster_lines)


def readme_results(reports_dir: str | os.PathLike | None = None, root: str | os.PathLike | None = None) -> str:
    """The results section as ``report --readme`` writes it: the experiments' headlines, the
    studies' lines and the image comparisons (:func:`harness.report.readme.readme_results`)."""
    return section.readme_results(reports_dir, root, STUDY_LINES)


def update_readme(readme: str | os.PathLike | None = None, reports_dir: str | os.PathLike | None = None,
                  root: str | os.PathLike | None = None) -> bool:
    """Rewrite the text between the results markers of the README; True if it changed."""
    return section.update_readme(readme, reports_dir, root, STUDY_LINES)
