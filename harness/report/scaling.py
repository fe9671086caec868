"""The ``scaling`` style: FPS against triangles for each configuration, fits ``a / log N`` and
``a / log^2 N`` (anchored at the first point as in figure 7, and least squares) with R^2
(harness.report.fits) over the validated points, the paper's points and its curves;
``scaling.png`` (log x; one panel per fit method, each curve over its own data range)."""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from harness.bench import Experiment
from harness.report import fits
from harness.report.fmt import fmt_measured, md_table
from harness.report.plots import figure, savefig
from harness.report.quantities import (as_float, is_missing, is_valid, q_of, q_paper, ratio, same_value,
                                       validation_state)
from harness.report.rows import THIS_PAPER, config_label, paper_shown


def scaling_series(ok: list[dict], metric: str = "fps") -> dict[str, list[dict]]:
    """Rows with a triangle count and the metric, by configuration, in order of size."""
    series: dict[str, list[dict]] = {}
    for r in ok:
        if not math.isnan(as_float(r.get("triangles"))) and not math.isnan(as_float(r.get(metric))):
            series.setdefault(config_label(r), []).append(r)
    for s in series.values():
        s.sort(key=lambda r: as_float(r["triangles"]))
    return series


def style(exp: Experiment, ok: list[dict], out_dir: Path) -> tuple[list[str], list[Path]]:
    metric = exp.report.get("metric", "fps")
    lines: list[str] = []
    series = scaling_series(ok, metric)
    scenes = sorted({(r.get("scene"), as_float(r.get("triangles"))) for r in ok if not is_missing(r.get("scene"))},
                    key=lambda t: (math.isnan(t[1]), t[1]))
    paper_pts = [p for p in exp.paper_results if p.get("work") == THIS_PAPER and metric in p]

    hdr = ["scene", "triangles", f"paper {metric}"]
    for c in series:
        hdr += [c, "ours/paper"]
    body = []
    for scene, tri in scenes:
        prow = next((p for p in paper_pts if same_value(p.get("scene"), scene)), None)
        line = [scene, tri, paper_shown(prow, metric)]
        for c, rs in series.items():
            r = next((x for x in rs if same_value(x.get("scene"), scene)), None)
            line += [fmt_measured(r, metric) if r else "–",
                     ratio(q_of(r, metric), q_paper(prow[metric])) if (r and prow) else "–"]
        body.append(line)
    lines += [f"{metric} against scene size (paper values read off figure 7 are marked ~).", ""]
    lines += md_table(hdr, body)

    # fits, over the validated points only
    fit_rows, curves = [], {}
    paper_xy = []
    for p in paper_pts:
        tri = as_float(p.get("triangles"))
        if math.isnan(tri):
            tri = next((t for s, t in scenes if same_value(s, p.get("scene"))), math.nan)
        if not math.isnan(tri):
            paper_xy.append((tri, as_float(p[metric])))
    paper_xy.sort()
    sets = []
    for c, rs in series.items():
        good = [r for r in rs if is_valid(r)]
        sets.append((c, [as_float(r["triangles"]) for r in good], [as_float(r[metric]) for r in good], len(rs) - len(good)))
    if paper_xy:
        sets.append(("paper (figure 7, read off)", [x for x, _ in paper_xy], [y for _, y in paper_xy], 0))
    for c, n, y, dropped in sets:
        note = f"{dropped} unvalidated point(s) left out" if dropped else ""
        try:
            fs = fits.fit_all(n, y)
        except ValueError as e:
            fit_rows.append([c, len(n)] + ["–"] * 8 + ["; ".join(x for x in (note, str(e)) if x)])
            continue
        curves[c] = fs
        fit_rows.append([c, len(n)] + [x for f in fs for x in (f.a, f.r2)] + [note])
    if fit_rows:
        hdr = ["configuration", "points"]
        for p in fits.POWERS:
            for m in fits.METHODS:
                curve = "1/log N" if p == 1 else "1/log² N"
                hdr += [f"a, {curve} {m}", f"R², {curve} {m}"]
        lines += ["### Fits FPS(N) = a / ln(N)^p", "",
                  "anchored: a = FPS₁ · ln(N₁)^p from the smallest scene (the paper's figure 7); "
                  "lsq: a by least squares. Only validated points are fitted. "
                  "R² is undefined (–) with fewer than two distinct values.", ""]
        lines += md_table(hdr + ["note"], fit_rows)

    pngs = []
    if series or paper_xy:
        pngs.append(_plot_scaling(exp, metric, series, sets, curves, out_dir))
        lines += ["![scaling](scaling.png)", ""]
    return lines, pngs


def _plot_scaling(exp, metric, series, sets, curves, out_dir: Path) -> Path:
    from matplotlib.lines import Line2D
    fig = figure(11, 5)
    axes = fig.subplots(1, 2, sharey=True)
    titles = {"anchored": "fits anchored at the first point (figure 7)", "lsq": "least-squares fits"}
    states = set()
    for ax, method in zip(axes, fits.METHODS):
        for i, (c, n, y, _) in enumerate(sets):
            is_paper = c.startswith("paper")
            col = "k" if is_paper else f"C{i}"
            ax.plot(n, y, "*" if is_paper else "o", color=col, label=c, ms=9 if is_paper else 5)
            if not is_paper:  # points that failed or lack validation: hollow, not fitted
                bad = [r for r in series.get(c, []) if not is_valid(r)]
                states |= {validation_state(r) for r in bad}
                if bad:
                    ax.plot([as_float(r["triangles"]) for r in bad], [as_float(r[metric]) for r in bad], "o", mfc="none",
                            mec=col, ms=7, mew=1.2)
            if c in curves and len(n) > 1 and min(n) < max(n):
                grid = np.geomspace(min(n), max(n), 60)   # over the data's own range only
                fa = {(f.power, f.method): f for f in curves[c]}
                ax.plot(grid, fa[(1, method)].predict(grid), "-", color=col, lw=1, alpha=0.85)
                ax.plot(grid, fa[(2, method)].predict(grid), "--", color=col, lw=1, alpha=0.85)
        ax.set_xscale("log")
        ax.set_xlabel("triangles")
        ax.set_title(titles[method], fontsize=9)
        ax.grid(True, which="both", alpha=0.3)
    ys = [v for _, _, y, _ in sets for v in y if v > 0]
    if ys and max(ys) / min(ys) > 20:  # the paper's numbers far below ours: log axis, so both show
        axes[0].set_yscale("log")
    axes[0].set_ylabel(metric + (" (log scale)" if axes[0].get_yscale() == "log" else ""))
    handles, _ = axes[0].get_legend_handles_labels()
    handles = handles[:len(sets)]
    handles += [Line2D([], [], color="0.3", ls="-", label="a / log N"),
                Line2D([], [], color="0.3", ls="--", label="a / log² N")]
    if states:
        handles.append(Line2D([], [], ls="", marker="o", mfc="none", mec="0.3", ms=7,
                              label="failed / not validated (not fitted)"))
    fig.suptitle(f"{exp.name}: {metric} against triangles", fontsize=10)
    fig.legend(handles=handles, fontsize=7, loc="outside right upper")
    return savefig(fig, out_dir / "scaling.png")
