"""``photonbench report``: tables and plots of an experiment's results, beside the paper's.

Reads ``reports/<name>/results.csv`` (written by ``photonbench bench``; ``--tiny`` reads
``reports/<name>/tiny/results.csv``; or ``--results CSV``) and the experiment's TOML (for its
``[paper]`` numbers and ``[report]`` settings), and writes into ``reports/<name>/`` (or
``--out-dir``) a ``README.md`` and PNG plots (matplotlib, no display needed).

Report styles (``[report] style``; the default follows the kind):

* ``table``: one row per configuration (strategy / layout / parameters, or the Mitsuba peer),
  the ``metric`` (default ``fps``) for each value of the ``columns`` parameter (e.g.
  ``ray_type``), the paper's value and ``ours/paper`` in their own columns; with
  ``baseline = {...}`` also the slowdown against the row that matches the baseline (and the
  paper's ``slowdown`` where it gives one); a table of every paper/peer number with our best
  configuration and the ratio; a details table (timing spread, counters, validation); a
  grouped bar plot ``<metric>.png``.
* ``stages``: traversal / intersection / rest (shading) as a share of their sum, beside the
  paper's ``traversal_pct`` / ``intersection_pct`` / ``rest_pct``; ``stages.png``.
* ``scaling``: FPS against triangles for each configuration, fits ``a / log N`` and
  ``a / log^2 N`` (anchored at the first point as in figure 7, and least squares) with R^2
  (harness.fits), the paper's points and its anchored curves; ``scaling.png`` (log x).
* ``photons``: emit / trace / index / gather / total per scene, photon count and passes,
  FPS and seconds beside the paper's (``fps`` or ``seconds``) and the speed-up;
  ``photons.png`` (stacked stage bars, one panel per scene).
* ``kernels``: registers, local memory and occupancy of every kernel, the paper's numbers
  matched on ``stage``; ``registers.png``.

Every report also lists the environment (GPU, memory, Warp / Mitsuba / driver versions, git
commit, dates), rows whose hits disagree with the reference (``validated`` false: their
numbers are shown in parentheses with a cross and get no ratio), the rows that failed with
their ``error``, the paper's numbers as given, and any images the results reference (columns
whose name contains ``image``, holding .png paths or .exr paths with a .png beside).

A paper result (``[[paper.results]]``) applies to our rows that agree with it on every key
that is a parameter name (``scene``, ``ray_type``, ``photons``, ``layout``, ...) or ``stage``
/ ``kernel``; its other numeric keys are metrics. ``work = "this paper"`` is the paper's own
number; other works are peers.
"""
from __future__ import annotations

import argparse
import io
import json
import math
import os
import sys
from pathlib import Path

import numpy as np

from engine.errors import PhotonbenchError
from harness import fits as _fits
from harness.bench import KINDS, REPORTS_DIR, ROOT, Experiment, default_results_path, load_experiment, read_results
from harness.imageio import write_atomic_bytes, write_atomic_text

__all__ = ["make_report", "default_report_dir", "config_label", "kernel_stage", "paper_matches", "add_parser",
           "run", "main"]

THIS_PAPER = "this paper"
MATCH_KEYS = {k for spec in KINDS.values() for k in spec} | {"stage", "kernel"}
TEXT_KEYS = ("work", "label", "structure", "note", "device", "approx")
HIGHER_IS_BETTER = ("fps", "mrays_per_s")
STAGES = (("traversal", "traversal_ms"), ("intersection", "intersection_ms"), ("rest", "shading_ms"))
PHOTON_STAGES = ("eye_ms", "emit_ms", "trace_ms", "index_ms", "gather_ms")
DETAIL_COLUMNS = ("triangles", "median_ms", "p10_ms", "p90_ms", "mrays_per_s", "nodes", "leaves",
                  "triangles_tested", "restarts", "overflows", "max_depth", "mismatches", "shadow_mismatches")
# Counts: shown as integers even where a missing value made the CSV column float.
INT_COLUMNS = ("triangles", "rays", "photons", "passes", "photons_stored", "leaf_parts", "mismatches", "shadow_mismatches",
               "overflows", "max_depth", "registers", "local_bytes", "shared_bytes", "repeats", "warmup",
               "width", "height", "seed")
ENV_COLUMNS = ("device_name", "gpu_memory_gb", "warp_version", "mitsuba_version", "driver_version", "git_commit")


def default_report_dir(exp: Experiment, tiny: bool = False) -> Path:
    return REPORTS_DIR / exp.name / "tiny" if tiny else REPORTS_DIR / exp.name


# -- values and formatting ---------------------------------------------------------------
def _missing(v) -> bool:
    if v is None:
        return True
    try:
        return bool(isinstance(v, float) and math.isnan(v)) or (hasattr(v, "dtype") and bool(np.isnan(v)))
    except (TypeError, ValueError):
        return False


def _num(v) -> float:
    if _missing(v) or isinstance(v, (bool, np.bool_)):
        return math.nan
    try:
        return float(v)
    except (TypeError, ValueError):
        return math.nan


def _same(a, b) -> bool:
    """Equality across CSV round trips: numbers as numbers, the rest as strings."""
    if _missing(a) or _missing(b):
        return _missing(a) and _missing(b)
    if isinstance(a, (bool, np.bool_)) or isinstance(b, (bool, np.bool_)):
        return str(a).lower() == str(b).lower()
    fa, fb = _num(a), _num(b)
    if not (math.isnan(fa) or math.isnan(fb)):
        return fa == fb
    return str(a) == str(b)


def _fmt(v) -> str:
    if _missing(v):
        return "–"
    if isinstance(v, (bool, np.bool_)):
        return "yes" if v else "no"
    if isinstance(v, str):
        return v
    if isinstance(v, (int, np.integer)):
        return f"{int(v):,}"
    f = _num(v)
    if math.isnan(f):
        return str(v)
    if math.isinf(f):
        return "∞" if f > 0 else "-∞"
    if f.is_integer() and abs(f) >= 1000:
        return f"{int(f):,}"
    if abs(f) >= 100:
        return f"{f:,.0f}"
    if abs(f) >= 10:
        return f"{f:.1f}"
    if abs(f) >= 1 or f == 0:
        return f"{f:.2f}"
    return f"{f:.3g}"


def _ratio(a, b) -> str:
    a, b = _num(a), _num(b)
    if math.isnan(a) or math.isnan(b) or b == 0:
        return "–"
    return f"{a / b:.2f}"


def _md(headers: list[str], rows: list[list]) -> list[str]:
    def cell(x):
        s = x if isinstance(x, str) else _fmt(x)
        return s.replace("|", "\\|").replace("\n", " ")
    out = ["| " + " | ".join(cell(h) for h in headers) + " |",
           "|" + "|".join("---" for _ in headers) + "|"]
    out += ["| " + " | ".join(cell(x) for x in r) + " |" for r in rows]
    return out + [""]


def _params_of(row, key="strategy_params") -> dict:
    v = row.get(key)
    if _missing(v) or v in ("", "{}"):
        return {}
    if isinstance(v, dict):
        return v
    try:
        d = json.loads(v)
        return d if isinstance(d, dict) else {}
    except (TypeError, ValueError):
        return {}


def config_label(row, omit: str | None = None) -> str:
    """``strategy[params] / layout`` (+ ``, n leaf parts``); the Mitsuba peer by name.
    ``omit="layout"`` leaves the layout out (when it is a column of the table)."""
    if row.get("kind") == "mitsuba-rays":
        dev = str(row.get("device_name") or row.get("device") or "")
        return "Mitsuba 3 (OptiX)" if "cuda" in dev.lower() or "nvidia" in dev.lower() or "h100" in dev.lower() \
            else "Mitsuba 3 (ray_intersect_preliminary)"
    s = str(row.get("strategy")) if not _missing(row.get("strategy")) else str(row.get("kind", "?"))
    sp = _params_of(row)
    if sp:
        s += "[" + ", ".join(f"{k}={v}" for k, v in sp.items()) + "]"
    kp = _params_of(row, "kd_params")
    if kp:
        s += " kd[" + ", ".join(f"{k}={v}" for k, v in kp.items()) + "]"
    if not _missing(row.get("layout")) and omit != "layout":
        s += f" / {row['layout']}"
    lp = _num(row.get("leaf_parts"))
    if not math.isnan(lp) and lp != 1:
        s += f", {int(lp)} leaf parts"
    return s


def _valid(row) -> bool:
    v = row.get("validated")
    if _missing(v):
        return True
    return str(v).strip().lower() not in ("false", "0", "no")


def _shown(row, col) -> str:
    """A measured value; an invalid row's value in parentheses with a cross."""
    v = row.get(col)
    return _fmt(v) if _valid(row) else f"({_fmt(v)}) ✗"


def paper_matches(prow: dict, row) -> bool:
    for k, v in prow.items():
        if k in MATCH_KEYS and not _same(row.get(k), v):
            return False
    return True


def _paper_value(exp: Experiment, row, metric: str, work: str = THIS_PAPER):
    for p in exp.paper_results:
        if p.get("work") == work and metric in p and paper_matches(p, row):
            return p[metric], p
    return None, None


def _paper_shown(p: dict | None, metric: str) -> str:
    if p is None:
        return "–"
    s = _fmt(p[metric])
    return f"~{s}" if p.get("approx") else s


def _records(df) -> list[dict]:
    rows = df.to_dict("records")
    for r in rows:
        for k in INT_COLUMNS:
            f = _num(r.get(k))
            if not math.isnan(f) and f.is_integer():
                r[k] = int(f)
    return rows


def _savefig(fig, path: Path) -> Path:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    return write_atomic_bytes(path, buf.getvalue())


def _figure(w, h):
    from matplotlib.figure import Figure
    return Figure(figsize=(w, h), layout="constrained")


# -- styles -------------------------------------------------------------------------------
def _style_table(exp: Experiment, ok: list[dict], out_dir: Path) -> tuple[list[str], list[Path]]:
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

    def base_row(pv):
        for r in ok:
            if (pivot is None or _same(r.get(pivot), pv)) and all(_same(r.get(k), v) for k, v in baseline.items()):
                return r
        return None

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
            pval, prow = _paper_value(exp, r, metric)
            line.append(_shown(r, metric))
            if has_paper:
                line += [_paper_shown(prow, metric), _ratio(r.get(metric), pval) if _valid(r) else "–"]
            if baseline:
                b = base_row(pv)
                sd = "–"
                if b is not None and _valid(r):
                    sd = _ratio(b.get(metric), r.get(metric)) if higher else _ratio(r.get(metric), b.get(metric))
                line.append(sd)
                if has_paper_sd:
                    line.append(_paper_shown(_paper_value(exp, r, "slowdown")[1], "slowdown"))
        rows.append(line)
    if baseline:
        lines.append("Slowdown: time of the row over time of the baseline row ("
                     + ", ".join(f"{k} = {v}" for k, v in baseline.items()) + ").")
        lines.append("")
    lines += _md(headers, rows)

    # every paper / peer number with our best configuration
    prows = [p for p in exp.paper_results if metric in p]
    ours = [r for r in ok if r.get("kind") != "mitsuba-rays"]  # Mitsuba is a peer, not ours
    if prows:
        lines += ["### The paper's numbers and its peers, with our best configuration", "",
                  "Our best: the fastest validated configuration of our own engine (Mitsuba excluded).", ""]
        keys = [k for k in dict.fromkeys(k for p in prows for k in p) if k in MATCH_KEYS]
        hdr = ["work", "structure", *keys, f"{metric} (theirs)", "our best configuration", f"{metric} (ours)", "ours/theirs", "note"]
        body = []
        for p in prows:
            cand = [r for r in ours if paper_matches(p, r) and _valid(r) and not math.isnan(_num(r.get(metric)))]
            best = (max if higher else min)(cand, key=lambda r: _num(r.get(metric))) if cand else None
            ratio = "–"
            if best is not None:
                ratio = _ratio(best.get(metric), p[metric]) if higher else _ratio(p[metric], best.get(metric))
            body.append([p["work"], p.get("structure", ""), *[p.get(k, "") for k in keys],
                         _paper_shown(p, metric), config_label(best) if best else "–",
                         best.get(metric) if best else "–", ratio, p.get("note", p.get("label", ""))])
        lines += _md(hdr, body)
        if not higher:
            lines += [f"ours/theirs for {metric}: their time over ours (above 1: we are faster).", ""]

    # the kd-tree family against Warp's own BVH (SAH builder), the target ratio
    kd = [r for r in ours if r.get("strategy") != "warp-bvh" and _valid(r)]
    bvh = [r for r in ours if r.get("strategy") == "warp-bvh" and _params_of(r).get("builder", "sah") == "sah"]
    if kd and bvh:
        body = []
        for pv in pvals:
            k = [r for r in kd if pivot is None or _same(r.get(pivot), pv)]
            b = [r for r in bvh if pivot is None or _same(r.get(pivot), pv)]
            if not k or not b:
                continue
            best = (max if higher else min)(k, key=lambda r: _num(r.get(metric)))
            ratio = _ratio(best.get(metric), b[0].get(metric)) if higher else _ratio(b[0].get(metric), best.get(metric))
            body.append([pv if pivot else "", config_label(best), best.get(metric), b[0].get(metric), ratio])
        if body:
            lines += ["### Best kd-tree configuration against Warp's BVH (SAH builder), same run", "",
                      *_md([pivot or "", "best kd-tree configuration", f"{metric} (kd-tree)",
                            f"{metric} (warp-bvh, sah)", "kd-tree / warp-bvh"], body)]

    # details
    cols = [c for c in DETAIL_COLUMNS if any(not _missing(r.get(c)) for r in ok)]
    if cols:
        lines += ["### Details", ""]
        hdr = ["configuration"] + ([pivot] if pivot else []) + cols + ["validated"]
        body = [[config_label(r)] + ([r.get(pivot)] if pivot else []) + [r.get(c) for c in cols]
                + ["yes" if _valid(r) else "✗ no"] for r in ok]
        lines += _md(hdr, body)

    # plot: grouped horizontal bars, the paper's value as a dashed line
    pngs = []
    if configs:
        fig = _figure(8, 1.2 + 0.32 * len(configs) * max(1, len(pvals)) ** 0.6)
        ax = fig.subplots()
        h = 0.8 / len(pvals)
        colors = [f"C{i}" for i in range(len(pvals))]
        for j, pv in enumerate(pvals):
            ys, vals, hatch = [], [], []
            for i, c in enumerate(configs):
                r = cell.get((c, pv))
                ys.append(i + (j - (len(pvals) - 1) / 2) * h)
                vals.append(_num(r.get(metric)) if r is not None else math.nan)
                hatch.append(r is not None and not _valid(r))
            bars = ax.barh(ys, np.nan_to_num(vals), height=h, color=colors[j],
                           label=f"{pivot} = {pv}" if pivot else metric)
            for b, bad in zip(bars, hatch):
                if bad:
                    b.set_hatch("xx")
            pv_rows = [r for r in ok if pivot is None or _same(r.get(pivot), pv)]
            paper_vals = {p[metric] for r in pv_rows for p in exp.paper_results
                          if p.get("work") == THIS_PAPER and metric in p and paper_matches(p, r)}
            for v in paper_vals:
                ax.axvline(_num(v), color=colors[j], ls="--", lw=1)
        ax.set_yticks(range(len(configs)), configs, fontsize=8)
        ax.invert_yaxis()
        ax.set_xlabel(metric + ("  (dashed: the paper's)" if any(metric in p for p in exp.paper_results) else ""))
        ax.set_title(f"{exp.name}: {metric}", fontsize=10)
        if pivot:
            fig.legend(fontsize=8, loc="outside upper center", ncols=len(pvals))
        pngs.append(_savefig(fig, out_dir / f"{metric}.png"))
        lines += [f"![{metric}]({metric}.png)", ""]
    return lines, pngs


def _style_stages(exp: Experiment, ok: list[dict], out_dir: Path) -> tuple[list[str], list[Path]]:
    lines: list[str] = ["Share of traversal, intersection and the rest (shading) in their sum.", ""]
    hdr = ["scene", "triangles", "configuration", "ray type"]
    for name, _ in STAGES:
        hdr += [f"{name} ms", f"{name} %", "paper %", "ours/paper"]
    body, bars, labels = [], [], []
    for r in ok:
        ms = [_num(r.get(c)) for _, c in STAGES]
        total = sum(ms)
        line = [r.get("scene"), r.get("triangles"), config_label(r), r.get("ray_type")]
        if math.isnan(total) or total <= 0:
            line += ["–"] * (4 * len(STAGES))
            body.append(line)
            continue
        pct = [100 * m / total for m in ms]
        for (name, _), m, p in zip(STAGES, ms, pct):
            pv, prow = _paper_value(exp, r, f"{name}_pct")
            line += [m, p, _paper_shown(prow, f"{name}_pct"), _ratio(p, pv)]
        body.append(line)
        bars.append(pct)
        labels.append(f"{r.get('scene')} · {r.get('ray_type')} (ours)")
    lines += _md(hdr, body)
    if any(math.isnan(_num(r.get("traversal_ms"))) for r in ok):
        lines += ["–: this layout cannot time the stages apart.", ""]
    # the paper's splits, once per scene
    for p in exp.paper_results:
        if p.get("work") == THIS_PAPER and any(f"{n}_pct" in p for n, _ in STAGES):
            vals = [_num(p.get(f"{n}_pct")) for n, _ in STAGES]
            bars.append(vals)
            labels.append(f"{p.get('scene', '')} (paper)")
    pngs = []
    if bars:
        fig = _figure(8, 1.2 + 0.4 * len(bars))
        ax = fig.subplots()
        left = np.zeros(len(bars))
        for i, (name, _) in enumerate(STAGES):
            v = np.nan_to_num(np.array([b[i] for b in bars], dtype=float))
            ax.barh(range(len(bars)), v, left=left, color=f"C{i}", label=name)
            left += v
        ax.set_yticks(range(len(bars)), labels, fontsize=8)
        ax.invert_yaxis()
        ax.set_xlim(0, 100)
        ax.set_xlabel("% of traversal + intersection + rest")
        fig.legend(fontsize=8, loc="outside upper center", ncols=len(STAGES))
        ax.set_title(f"{exp.name}: time split", fontsize=10)
        pngs.append(_savefig(fig, out_dir / "stages.png"))
        lines += ["![stages](stages.png)", ""]
    return lines, pngs


def _style_scaling(exp: Experiment, ok: list[dict], out_dir: Path) -> tuple[list[str], list[Path]]:
    metric = exp.report.get("metric", "fps")
    lines: list[str] = []
    series: dict[str, list[dict]] = {}
    for r in ok:
        if _valid(r) and not math.isnan(_num(r.get("triangles"))) and not math.isnan(_num(r.get(metric))):
            series.setdefault(config_label(r), []).append(r)
    for s in series.values():
        s.sort(key=lambda r: _num(r["triangles"]))
    scenes = sorted({(r.get("scene"), _num(r.get("triangles"))) for r in ok if not _missing(r.get("scene"))},
                    key=lambda t: (math.isnan(t[1]), t[1]))
    paper_pts = [p for p in exp.paper_results if p.get("work") == THIS_PAPER and metric in p]

    hdr = ["scene", "triangles", f"paper {metric}"]
    for c in series:
        hdr += [c, "ours/paper"]
    body = []
    for scene, tri in scenes:
        prow = next((p for p in paper_pts if _same(p.get("scene"), scene)), None)
        line = [scene, tri, _paper_shown(prow, metric)]
        for c, rs in series.items():
            r = next((x for x in rs if _same(x.get("scene"), scene)), None)
            v = r.get(metric) if r else None
            line += [v if r else "–", _ratio(v, prow[metric]) if (r and prow) else "–"]
        body.append(line)
    lines += [f"{metric} against scene size (paper values read off figure 7 are marked ~).", ""]
    lines += _md(hdr, body)

    # fits
    fit_rows, curves = [], {}
    paper_xy = []
    for p in paper_pts:
        tri = _num(p.get("triangles"))
        if math.isnan(tri):
            tri = next((t for s, t in scenes if _same(s, p.get("scene"))), math.nan)
        if not math.isnan(tri):
            paper_xy.append((tri, _num(p[metric])))
    paper_xy.sort()
    named = list(series.items())
    sets = [(c, [_num(r["triangles"]) for r in rs], [_num(r[metric]) for r in rs]) for c, rs in named]
    if paper_xy:
        sets.append(("paper (figure 7, read off)", [x for x, _ in paper_xy], [y for _, y in paper_xy]))
    for c, n, y in sets:
        try:
            fs = _fits.fit_all(n, y)
        except ValueError as e:
            fit_rows.append([c, len(n)] + ["–"] * 8 + [str(e)])
            continue
        curves[c] = fs
        fit_rows.append([c, len(n)] + [x for f in fs for x in (f.a, f.r2)] + [""])
    if fit_rows:
        hdr = ["configuration", "points"]
        for p in _fits.POWERS:
            for m in _fits.METHODS:
                curve = "1/log N" if p == 1 else "1/log² N"
                hdr += [f"a, {curve} {m}", f"R², {curve} {m}"]
        lines += ["### Fits FPS(N) = a / ln(N)^p", "",
                  "anchored: a = FPS₁ · ln(N₁)^p from the smallest scene (the paper's figure 7); "
                  "lsq: a by least squares. R² is undefined (–) with fewer than two distinct values.", ""]
        lines += _md(hdr + ["note"], fit_rows)

    pngs = []
    if series or paper_xy:
        fig = _figure(8, 5)
        ax = fig.subplots()
        all_n = [x for _, n, _ in sets for x in n]
        grid = np.geomspace(min(all_n), max(all_n), 100) if all_n and min(all_n) > 1 else None
        for i, (c, n, y) in enumerate(sets):
            is_paper = c.startswith("paper")
            col = "k" if is_paper else f"C{i}"
            ax.plot(n, y, "x" if is_paper else "o", color=col, label=c, ms=7 if is_paper else 5)
            if c in curves and grid is not None:
                fa = {(f.power, f.method): f for f in curves[c]}
                ax.plot(grid, fa[(1, "anchored")].predict(grid), "-", color=col, lw=1, alpha=0.8)
                ax.plot(grid, fa[(2, "anchored")].predict(grid), "--", color=col, lw=1, alpha=0.8)
        ax.set_xscale("log")
        ax.set_xlabel("triangles")
        ax.set_ylabel(metric)
        ax.set_title(f"{exp.name}: {metric} vs triangles (solid a/log N, dashed a/log² N, anchored at the first point)",
                     fontsize=9)
        fig.legend(fontsize=7, loc="outside right upper")
        ax.grid(True, which="both", alpha=0.3)
        pngs.append(_savefig(fig, out_dir / "scaling.png"))
        lines += ["![scaling](scaling.png)", ""]
    return lines, pngs


def _style_photons(exp: Experiment, ok: list[dict], out_dir: Path) -> tuple[list[str], list[Path]]:
    lines: list[str] = ["Times are for the whole frame (every pass), until the image is in GPU memory; "
                        "readback_ms (copying it to the host) is beside it, not in it. "
                        "speed-up = the paper's time over ours.", ""]
    stages = [c for c in PHOTON_STAGES if any(not _missing(r.get(c)) for r in ok)]
    varying = [c for c in ("strategy", "layout", "photon_index", "cell_factor", "cut_factor")
               if len({str(r.get(c)) for r in ok if not _missing(r.get(c))}) > 1]
    extra = varying + [c for c in ("photons_stored", "radius") if any(not _missing(r.get(c)) for r in ok)]
    after = [c for c in ("readback_ms",) if any(not _missing(r.get(c)) for r in ok)]
    hdr = ["scene", "photons", "passes", "photon groups", *extra, *stages, "total_ms", "FPS", "s", *after,
           "paper", "speed-up", "paper's scene"]
    body = []
    for r in ok:
        total = _num(r.get("total_ms"))
        fps = 1000.0 / total if total > 0 else math.nan
        pf, prf = _paper_value(exp, r, "fps")
        ps, prs = _paper_value(exp, r, "seconds")
        if prf is not None:
            paper, speed, label = f"{_paper_shown(prf, 'fps')} FPS", _ratio(fps, pf), prf.get("label", "")
        elif prs is not None:
            paper, speed, label = f"{_paper_shown(prs, 'seconds')} s", _ratio(ps, total / 1000.0), prs.get("label", "")
        else:
            paper, speed, label = "–", "–", ""
        body.append([r.get("scene"), r.get("photons"), r.get("passes"), r.get("photon_groups"),
                     *[r.get(c) for c in extra], *[r.get(c) for c in stages], total, fps, total / 1000.0,
                     *[r.get(c) for c in after], paper, speed if _valid(r) else "–", label])
    lines += _md(hdr, body)
    pngs = []
    scenes = list(dict.fromkeys(r.get("scene") for r in ok))
    if ok and stages:
        fig = _figure(9, 1.0 + sum(0.3 * sum(1 for r in ok if r.get("scene") == s) + 0.6 for s in scenes))
        axes = fig.subplots(len(scenes), 1, squeeze=False)[:, 0]
        for ax, s in zip(axes, scenes):
            rs = [r for r in ok if r.get("scene") == s]
            left = np.zeros(len(rs))
            for i, c in enumerate(stages):
                v = np.nan_to_num(np.array([_num(r.get(c)) for r in rs]))
                ax.barh(range(len(rs)), v, left=left, color=f"C{i}", label=c.removesuffix("_ms"))
                left += v
            ax.set_yticks(range(len(rs)), [f"{_fmt(r.get('photons'))} × {_fmt(r.get('passes'))} pass, "
                                           f"{r.get('photon_groups', '')}"
                                           + "".join(f", {c} {_fmt(r.get(c))}" for c in varying) for r in rs],
                          fontsize=7)
            ax.invert_yaxis()
            ax.set_title(str(s), fontsize=9)
            ax.set_xlabel("ms", fontsize=8)
        fig.legend(*axes[0].get_legend_handles_labels(), fontsize=7, loc="outside upper center", ncols=len(stages))
        pngs.append(_savefig(fig, out_dir / "photons.png"))
        lines += ["![photons](photons.png)", ""]
    return lines, pngs


def _kernel_name(r) -> str:
    for k in ("kernel", "name"):
        if not _missing(r.get(k)):
            return str(r[k])
    return "?"


def kernel_stage(r) -> str:
    """The part of the frame a kernel does: the row's ``stage`` if the measure gives one, else
    from the kernel's name (kd_down / kd_up / kd_traverse: traversal, *intersect*:
    intersection, shade*: shading, the uber layout's frame kernel: uber; set-up kernels such
    as camera_rays or init_rays: other)."""
    if not _missing(r.get("stage")):
        return str(r["stage"])
    name = _kernel_name(r).lower()
    if "uber" in name or (r.get("layout") == "uber" and ("frame" in name or "trace" in name)):
        return "uber"
    if "trav" in name or "kd_down" in name or "kd_up" in name:
        return "traversal"
    if "intersect" in name or "isect" in name:
        return "intersection"
    if "shade" in name:
        return "shading"
    return "other"


def _style_kernels(exp: Experiment, ok: list[dict], out_dir: Path) -> tuple[list[str], list[Path]]:
    ok = [{**r, "stage": kernel_stage(r)} for r in ok]
    cols = [c for c in ("registers", "local_bytes", "shared_bytes", "occupancy") if any(not _missing(r.get(c)) for r in ok)]
    hdr = ["strategy", "layout", "kernel", "stage", *cols, "paper registers", "ours/paper", "paper occupancy"]
    body = []
    for r in ok:
        preg, prr = _paper_value(exp, r, "registers")
        _, pro = _paper_value(exp, r, "occupancy")
        body.append([r.get("strategy"), r.get("layout"), _kernel_name(r), r["stage"],
                     *[r.get(c) for c in cols], _paper_shown(prr, "registers"), _ratio(r.get("registers"), preg),
                     _paper_shown(pro, "occupancy")])
    lines = _md(hdr, body)
    pngs = []
    regs = [(f"{r.get('strategy')} / {r.get('layout')}: {_kernel_name(r)}", _num(r.get("registers")),
             str(r.get("stage", ""))) for r in ok]
    if regs:
        stages = list(dict.fromkeys(s for _, _, s in regs))
        fig = _figure(8, 1.2 + 0.25 * len(regs))
        ax = fig.subplots()
        for i, (lab, v, st) in enumerate(regs):
            ax.barh(i, 0 if math.isnan(v) else v, color=f"C{stages.index(st) % 10}",
                    label=st if st not in [s for _, _, s in regs[:i]] else None)
        ax.set_yticks(range(len(regs)), [lab for lab, _, _ in regs], fontsize=7)
        ax.invert_yaxis()
        ax.set_xlabel("registers per thread")
        fig.legend(fontsize=7, loc="outside right upper")
        ax.set_title(f"{exp.name}: registers per kernel", fontsize=10)
        pngs.append(_savefig(fig, out_dir / "registers.png"))
        lines += ["![registers](registers.png)", ""]
    return lines, pngs


STYLES = {"table": _style_table, "stages": _style_stages, "scaling": _style_scaling,
          "photons": _style_photons, "kernels": _style_kernels}


# -- the report -----------------------------------------------------------------------------
def _dedupe(df):
    """The last row of each point (and kernel): a resumed or repeated run may leave several."""
    if "point_key" not in df.columns:
        return df
    keys = ["point_key"] + [k for k in ("kernel", "name") if k in df.columns]
    return df.drop_duplicates(subset=keys, keep="last")


def _images(rows: list[dict], out_dir: Path) -> list[str]:
    lines = []
    for r in rows:
        for k, v in r.items():
            if "image" not in k or not isinstance(v, str):
                continue
            p = Path(v)
            if not p.is_absolute():  # recorded relative to the project (harness/bench.py)
                p = ROOT / p
            if p.suffix.lower() == ".exr":
                p = p.with_suffix(".png")
            if p.suffix.lower() not in (".png", ".jpg", ".jpeg") or not p.is_file():
                continue
            try:
                rel = os.path.relpath(p.resolve(), out_dir.resolve())
            except ValueError:
                rel = str(p.resolve())
            what = (f", {_fmt(r.get('photons'))} photons x {_fmt(r.get('passes'))} passes, {r.get('photon_groups')}"
                    if not _missing(r.get("photons")) else "")
            lines += [f"**{config_label(r)}**, {r.get('scene', '')}{what}:", "", f"![{k}]({rel})", ""]
    return lines


def make_report(exp: Experiment, results: str | os.PathLike | None = None,
                out_dir: str | os.PathLike | None = None, tiny: bool = False) -> dict:
    """Write ``README.md`` and the plots; returns ``{"readme": Path, "plots": [Path, ...]}``."""
    results = Path(results) if results is not None else default_results_path(exp, tiny)
    out_dir = Path(out_dir) if out_dir is not None else default_report_dir(exp, tiny)
    df = read_results(results)
    if not df.empty and "experiment" in df.columns:
        others = set(df["experiment"].dropna().astype(str)) - {exp.name}
        if others:
            raise PhotonbenchError(f"{results} holds results of experiment(s) {', '.join(sorted(others))}, not {exp.name}")
    df = _dedupe(df)
    out_dir.mkdir(parents=True, exist_ok=True)
    rows = _records(df)
    failed = [r for r in rows if not _missing(r.get("error"))]
    ok = [r for r in rows if _missing(r.get("error"))]
    invalid = [r for r in ok if not _valid(r)]

    try:
        res_rel = os.path.relpath(results.resolve(), out_dir.resolve())
    except ValueError:
        res_rel = str(results)
    L = [f"# {exp.name}{' (tiny run)' if tiny else ''}", "", exp.description, "",
         f"**Paper:** {exp.reference}.  ", f"**Kind:** {', '.join(exp.kinds)}; "
         f"**rows:** {len(rows)} ({len(failed)} failed, {len(invalid)} failed validation); "
         f"**results:** [{res_rel}]({res_rel}).", ""]
    if tiny:
        L += ["*A --tiny run (small scenes, CPU, one repeat) checks that the experiment runs end to "
              "end; its timings and ratios to the paper mean nothing.*", ""]
    if exp.notes:
        L += [exp.notes, ""]

    env = []
    for c in ENV_COLUMNS:
        vals = [str(v) for v in dict.fromkeys(r.get(c) for r in rows) if not _missing(v)]
        if vals:
            env.append([c.replace("_", " "), ", ".join(vals)])
    dates = sorted(str(r["date"]) for r in rows if not _missing(r.get("date")))
    if dates:
        env.append(["date (UTC)", dates[0] if dates[0] == dates[-1] else f"{dates[0]} … {dates[-1]}"])
    if exp.paper.get("device"):
        env.append(["the paper's hardware", exp.paper["device"]])
    if env:
        L += ["## Environment", ""] + _md(["", "value"], env)

    L += ["## Results", ""]
    pngs: list[Path] = []
    if ok:
        lines, pngs = STYLES[exp.report_style](exp, ok, out_dir)
        L += lines
    else:
        L += ["No successful rows yet.", ""]

    if invalid:
        L += ["## Failed validation", "",
              "Hits of these rows disagree with the reference strategy; their numbers are shown "
              "in parentheses with ✗ and get no ratio.", ""]
        L += _md(["configuration", "scene", "ray type", "mismatches"],
                 [[config_label(r), r.get("scene"), r.get("ray_type"), r.get("mismatches")] for r in invalid])

    if failed:
        L += ["## Errors", ""]
        L += _md(["configuration", "scene", "ray type / photons", "error"],
                 [[config_label(r), r.get("scene"), r.get("ray_type") if not _missing(r.get("ray_type")) else r.get("photons"),
                   str(r.get("error"))] for r in failed])

    imgs = _images(ok, out_dir)
    for im in exp.report.get("images", []):  # [[report.images]]: made by a command the caption names
        p = out_dir / im["file"]
        png = p.with_suffix(".png") if p.suffix.lower() == ".exr" else p
        if png.is_file():
            imgs += [f"**{im.get('caption', im['file'])}**", "", f"![{png.stem}]({png.relative_to(out_dir)})", ""]
    if imgs:
        L += ["## Images", ""] + imgs

    if exp.paper_results or exp.paper.get("notes"):
        L += ["## The paper's numbers", ""]
        for k in ("source", "notes"):
            if exp.paper.get(k):
                L += [exp.paper[k], ""]
        if exp.paper_results:
            cols = list(dict.fromkeys(k for p in exp.paper_results for k in p))
            cols = ["work"] + [c for c in cols if c not in ("work", "note")] + (["note"] if "note" in cols else [])
            L += _md(cols, [[p.get(c, "") for c in cols] for p in exp.paper_results])

    readme = write_atomic_text(out_dir / "README.md", "\n".join(L).rstrip() + "\n")
    return {"readme": readme, "plots": pngs}


# -- CLI --------------------------------------------------------------------------------------
def add_parser(subparsers) -> argparse.ArgumentParser:
    """Register ``report EXPERIMENT [--results CSV] [--tiny] [--out-dir DIR]``."""
    p = subparsers.add_parser(
        "report", help="tables (README.md) and plots of an experiment's results beside the paper's",
        description="Write reports/<name>/README.md and PNG plots from the experiment's results.csv.")
    p.add_argument("experiment", metavar="EXPERIMENT", help="a name in experiments/ or a .toml path")
    p.add_argument("--results", metavar="CSV", default=None, help="results file (default reports/<name>/results.csv)")
    p.add_argument("--tiny", action="store_true", help="the --tiny run: reports/<name>/tiny/")
    p.add_argument("--out-dir", metavar="DIR", default=None, help="where README.md and plots go (default reports/<name>/)")
    p.set_defaults(func=run)
    return p


def run(args: argparse.Namespace) -> int:
    exp = load_experiment(args.experiment)
    out = make_report(exp, args.results, args.out_dir, tiny=args.tiny)
    print(f"{exp.name}: {out['readme']}" + (f" + {len(out['plots'])} plot(s)" if out["plots"] else ""))
    return 0


def main(argv: list[str] | None = None) -> int:
    """Standalone entry point (``python -m harness.report``): the CLI verb, with its error handling."""
    from harness.cli import main as cli_main
    return cli_main(["report", *(sys.argv[1:] if argv is None else argv)])


if __name__ == "__main__":
    sys.exit(main())
