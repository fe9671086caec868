"""The ``table`` style: one row per configuration (strategy / layout / parameters, or the
Mitsuba peer), the ``metric`` (default ``fps``) for each value of the ``columns`` parameter
(e.g. ``ray_type``), the paper's value and ``ours/paper`` in their own columns; with
``baseline = {...}`` also the slowdown against the row that matches the baseline (and the
paper's ``slowdown`` where it gives one); a table of every paper/peer number with our best
configuration and the ratio; the best kd-tree configuration against Warp's BVH; a details
table (timing spread, counters, every validation column); a grouped bar plot ``<metric>.png``
(log axis where the paper's numbers are far below ours)."""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from harness.bench import Experiment
from harness.report.fmt import fmt_measured, fmt_spread, fmt_value, md_table
from harness.report.peers import KD_VS_BVH_TARGET, KD_VS_MITSUBA_TARGET, is_ours, kd_vs_peers
from harness.report.plots import HATCH, figure, invalid_legend, savefig
from harness.report.quantities import (HIGHER_IS_BETTER, Ratio, as_float, is_missing, is_valid, q_of, q_paper,
                                       ratio, same_value, spread_of, validation_columns, validation_state)
from harness.report.rows import (MATCH_KEYS, THIS_PAPER, commit_cell, config_label, paper_matches, paper_shown,
                                 paper_value, several_commits, state_cell)


DETAIL_COLUMNS = ("triangles", "rays", "median_ms", "p10_ms", "p90_ms", "mrays_per_s", "wall_median_ms",
                  "wall_mrays_per_s", "timing", "nodes", "leaves", "triangles_tested",
                  "restarts", "overflows", "max_depth", "registers", "local_bytes", "occupancy")


def style(exp: Experiment, ok: list[dict], out_dir: Path) -> tuple[list[str], list[Path]]:
    metric = exp.report.get("metric", "fps")
    pivot = exp.report.get("columns")
    baseline = exp.report.get("baseline")
    higher = metric in HIGHER_IS_BETTER
    pvals = list(dict.fromkeys(r.get(pivot) for r in ok)) if pivot else [None]

    def label(r):
        return config_label(r, omit=pivot)
    configs = list(dict.fromkeys(label(r) for r in ok))
    cell = {(label(r), r.get(pivot) if pivot else None): r for r in ok}
    lines: list[str] = []

    has_paper = any(metric in p for p in exp.paper_results)
    has_paper_sd = any("slowdown" in p for p in exp.paper_results)
    headers = ["configuration"]
    for pv in pvals:
        tag = f" ({pv})" if pivot else ""
        headers += [f"{metric}{tag}"] + ([f"paper{tag}", f"ours/paper{tag}"] if has_paper else [])
        if baseline:
            headers += [f"slowdown{tag}"] + ([f"paper slowdown{tag}"] if has_paper_sd else [])
    rows = []
    for c in configs:
        line = [c]
        for pv in pvals:
            r = cell.get((c, pv))
            if r is None:
                line += ["–"] * (1 + 2 * has_paper + (1 + has_paper_sd) * bool(baseline))
                continue
            pval, prow = paper_value(exp, r, metric)
            line.append(fmt_measured(r, metric))
            if has_paper:
                line += [paper_shown(prow, metric), ratio(q_of(r, metric), q_paper(pval)) if prow else "–"]
            if baseline:
                b = base_row(ok, baseline, pivot, pv)
                line.append("–" if b is None else slowdown(r, b, metric, higher))
                if has_paper_sd:
                    line.append(paper_shown(paper_value(exp, r, "slowdown")[1], "slowdown"))
        rows.append(line)
    if baseline:
        lines.append("Slowdown: time of the row over time of the baseline row ("
                     + ", ".join(f"{k} = {v}" for k, v in baseline.items()) + "); below 1: faster than it.")
        lines.append("")
    lines += md_table(headers, rows)

    # every paper / peer number with our best configuration
    prows = [p for p in exp.paper_results if metric in p]
    ours = [r for r in ok if is_ours(r)]
    if prows:
        lines += ["### The paper's numbers and its peers, with our best configuration", "",
                  "Our best: the fastest validated kd-tree configuration of our own engine (the peers, Warp's BVH "
                  "and Mitsuba, excluded).", ""]
        keys = [k for k in dict.fromkeys(k for p in prows for k in p) if k in MATCH_KEYS]
        hdr = ["work", "structure", *keys, f"{metric} (theirs)", "our best configuration", f"{metric} (ours)",
               "ours/theirs", "note"]
        body = []
        for p in prows:
            cand = [r for r in ours if paper_matches(p, r) and is_valid(r) and not math.isnan(as_float(r.get(metric)))]
            best = (max if higher else min)(cand, key=lambda r: as_float(r.get(metric))) if cand else None
            rt: Ratio | str = "–"
            if best is not None:
                rt = ratio(q_of(best, metric), q_paper(p[metric])) if higher else \
                    ratio(q_paper(p[metric]), q_of(best, metric))
            body.append([p["work"], p.get("structure", ""), *[p.get(k, "") for k in keys],
                         paper_shown(p, metric), config_label(best) if best else "–",
                         fmt_measured(best, metric) if best else "–", rt, p.get("note", p.get("label", ""))])
        lines += md_table(hdr, body)
        if not higher:
            lines += [f"ours/theirs for {metric}: their time over ours (above 1: we are faster).", ""]

    # the kd-tree family against Warp's own BVH (SAH builder), the strategies issue's target
    body = kd_vs_peers(ok, metric, pivot, pvals)
    if body:
        has_m = any(m is not None for *_, m, _, _ in body)
        lines += ["### Best kd-tree configuration against the peers (Warp's BVH, SAH builder"
                  + (", and Mitsuba 3" if has_m else "") + "), same run", "",
                  "Best: the fastest validated kd-tree configuration; ratios are the kd-tree's speed over the "
                  f"peer's (above 1: the kd-tree is faster); issue 12's targets: {KD_VS_BVH_TARGET}x Warp's BVH, "
                  f"{KD_VS_MITSUBA_TARGET}x Mitsuba. A peer row that failed validation gives no plain ratio.", "",
                  *md_table([pivot or "", "best kd-tree configuration", f"{metric} (kd-tree)",
                             f"{metric} (warp-bvh, sah)", "kd-tree / warp-bvh",
                             *([f"{metric} (Mitsuba)", "kd-tree / Mitsuba"] if has_m else [])],
                            [[pv if pivot else "", config_label(k), fmt_measured(k, metric),
                              fmt_measured(b, metric) if b is not None else "–", rb if rb is not None else "–",
                              *([fmt_measured(m, metric) if m is not None else "–", rm if rm is not None else "–"]
                                if has_m else [])]
                             for pv, k, b, m, rb, rm in body])]

    # details
    lines += _details(ok, pivot)

    pngs = []
    if configs:
        pngs.append(_plot_table(exp, ok, out_dir, metric, pivot, pvals, configs, cell, label))
        lines += [f"![{metric}]({metric}.png)", ""]
    return lines, pngs


def base_row(ok, baseline: dict, pivot, pv):
    for r in ok:
        if (pivot is None or same_value(r.get(pivot), pv)) and all(same_value(r.get(k), v) for k, v in baseline.items()):
            return r
    return None


def slowdown(r, b, metric: str, higher: bool):
    """Time of row r over time of the baseline row b (a Ratio; the baseline itself: a string)."""
    if r is b:
        return "1.00 (baseline)"
    if higher:
        return ratio(q_of(b, metric, "baseline"), q_of(r, metric, "row"))
    return ratio(q_of(r, metric, "row"), q_of(b, metric, "baseline"))


def _details(ok: list[dict], pivot: str | None) -> list[str]:
    vcols = validation_columns(dict.fromkeys(k for r in ok for k in r))
    cols = [c for c in DETAIL_COLUMNS if any(not is_missing(r.get(c)) for r in ok)]
    cols += [c for c in vcols if any(not is_missing(r.get(c)) for r in ok)]
    trials = any(r.get("_trials", 1) > 1 for r in ok)
    commits = several_commits(ok)
    hdr = ["configuration", *([pivot] if pivot else []), *cols, "validated", *(["trials"] if trials else []),
           *(["commit"] if commits else [])]
    body = []
    for r in ok:
        body.append([config_label(r), *([r.get(pivot)] if pivot else []),
                     *[fmt_spread(r, c) for c in cols], state_cell(r),
                     *([r.get("_trials", 1)] if trials else []), *([commit_cell(r)] if commits else [])])
    return ["### Details", ""] + md_table(hdr, body)


def _plot_table(exp, ok, out_dir, metric, pivot, pvals, configs, cell, label) -> Path:
    from matplotlib.lines import Line2D
    fig = figure(9, 1.6 + 0.32 * len(configs) * max(1, len(pvals)))
    ax = fig.subplots()
    h = 0.8 / max(1, len(pvals))
    colors = [f"C{i}" for i in range(len(pvals))]
    states, handles, paper_all, ours_all = set(), [], [], []
    for j, pv in enumerate(pvals):
        ys, vals, errs, hatch = [], [], [[], []], []
        for i, c in enumerate(configs):
            r = cell.get((c, pv))
            ys.append(i + (j - (len(pvals) - 1) / 2) * h)
            v = as_float(r.get(metric)) if r is not None else math.nan
            vals.append(v)
            sp = spread_of(r, metric) if r is not None else None
            errs[0].append(v - sp[0] if sp else 0.0)
            errs[1].append(sp[1] - v if sp else 0.0)
            st = validation_state(r) if r is not None else "ok"
            hatch.append(st)
            states.add(st)
        ours_all += [v for v in vals if not math.isnan(v)]
        has_err = any(e > 0 for e in errs[0] + errs[1])
        bars = ax.barh(ys, np.nan_to_num(vals), height=h, color=colors[j],
                       xerr=np.array(errs) if has_err else None, error_kw={"lw": 0.8, "capsize": 2},
                       label=f"{pivot} = {pv}" if pivot else metric)
        handles.append(bars)
        for b, st in zip(bars, hatch):
            if HATCH[st]:
                b.set_hatch(HATCH[st])
                b.set_edgecolor("0.15")
        pv_rows = [r for r in ok if pivot is None or same_value(r.get(pivot), pv)]
        paper_vals = sorted({as_float(p[metric]) for r in pv_rows for p in exp.paper_results
                             if p.get("work") == THIS_PAPER and metric in p and paper_matches(p, r)})
        for v in paper_vals:
            paper_all.append(v)
            ax.axvline(v, color=colors[j], ls="--", lw=1.3)
            ax.annotate(f"paper {fmt_value(v)}" + (f" ({pv})" if pivot else ""), xy=(v, 1.0),
                        xycoords=("data", "axes fraction"), xytext=(3, -3), textcoords="offset points",
                        rotation=90, va="top", ha="left", fontsize=7, color=colors[j],
                        bbox={"fc": "white", "ec": "none", "alpha": 0.85, "pad": 1})
    log = bool(paper_all and ours_all and max(ours_all) / max(min(paper_all), 1e-30) > 20)
    if log:
        ax.set_xscale("log")
        ax.set_xlim(left=min(paper_all + ours_all) / 2)
    ax.set_yticks(range(len(configs)), configs, fontsize=8)
    ax.invert_yaxis()
    ax.set_xlabel(metric + (" (log scale)" if log else ""))
    ax.set_title(f"{exp.name}: {metric}", fontsize=10)
    ax.grid(True, axis="x", which="both", alpha=0.3)
    if paper_all:
        handles.append(Line2D([], [], color="0.3", ls="--", label="the paper's number"))
    handles += invalid_legend(states)
    if any(spread_of(r, metric) for r in ok):
        handles.append(Line2D([], [], color="k", lw=0.8, marker="|", label="min–max over trials"))
    fig.legend(handles=handles, fontsize=8, loc="outside upper center", ncols=min(4, len(handles)))
    return savefig(fig, out_dir / f"{metric}.png")
