"""The ``build`` style: the ``metric`` (default ``build_ms``) of every builder per scene, the gpu
kd-tree builder's speed-up over the cpu one and its time over Warp's BVH constructors; the
kd-trees' SAH cost (and over the cpu builder's), nodes, leaves, depth, references and memory;
``build.png`` (time against triangles, log-log, with an N log N guide through each builder's
smallest scene)."""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from harness.bench import Experiment
from harness.report.fmt import fmt_measured, md_table
from harness.report.plots import figure, savefig
from harness.report.quantities import as_float, is_missing, is_valid, q_of, ratio, validation_state
from harness.report.rows import build_label
from harness.report.scaling import scaling_series


BUILD_PEERS = ("bvh-sah", "bvh-lbvh", "mitsuba")   # builders the kd-gpu build is compared with


def build_pairs(series: dict, a: str, b: str) -> list[tuple[dict, dict]]:
    """(row of builder a, row of builder b) on each scene both built."""
    rb = {str(r.get("scene")): r for r in series.get(b, [])}
    return [(r, rb[str(r.get("scene"))]) for r in series.get(a, []) if str(r.get("scene")) in rb]


# Rows from before `timed_from` was recorded: what the builders did then.
OLD_TIMED_FROM = {"kd-gpu": "rows measured before the upload was moved out of the clock: the upload is inside "
                            "the timed build",
                  "kd-cpu": "host arrays (a CPU build)"}


def _timed_from(r) -> str:
    v = r.get("timed_from")
    if not is_missing(v) and str(v).strip():
        return str(v)
    return OLD_TIMED_FROM.get(str(r.get("builder")), "device arrays")   # bvh-* and mitsuba: device arrays


def timed_from_text(rows: list[dict]) -> str:
    by: dict[str, list[str]] = {}
    for r in rows:
        names = by.setdefault(_timed_from(r), [])
        if build_label(r) not in names:
            names.append(build_label(r))
    return "; ".join(f"{', '.join(names)}: {w}" for w, names in by.items())


def style(exp: Experiment, ok: list[dict], out_dir: Path) -> tuple[list[str], list[Path]]:
    metric = exp.report.get("metric", "build_ms")
    series = scaling_series(ok, metric)  # config_label names a build row by its builder
    scenes = sorted({(str(r.get("scene")), as_float(r.get("triangles"))) for r in ok if not is_missing(r.get("scene"))},
                    key=lambda t: (math.isnan(t[1]), t[1]))
    by = {(c, str(r.get("scene"))): r for c, rs in series.items() for r in rs}
    peers = [c for c in BUILD_PEERS if c in series]
    hdr = ["scene", "triangles", *series]
    if "kd-cpu" in series and "kd-gpu" in series:
        hdr.append("kd-cpu / kd-gpu (speed-up)")
    hdr += [f"kd-gpu / {c}" for c in peers if "kd-gpu" in series]
    body = []
    for scene, tri in scenes:
        line = [scene, int(tri) if not math.isnan(tri) else tri]
        line += [fmt_measured(by[(c, scene)], metric) if (c, scene) in by else "–" for c in series]
        g = by.get(("kd-gpu", scene))
        if "kd-cpu" in series and "kd-gpu" in series:
            c = by.get(("kd-cpu", scene))
            line.append(ratio(q_of(c, metric, "kd-cpu"), q_of(g, metric, "kd-gpu")) if c and g else "–")
        for c in (peers if "kd-gpu" in series else []):
            b = by.get((c, scene))
            line.append(ratio(q_of(g, metric, "kd-gpu"), q_of(b, metric, c)) if g and b else "–")
        body.append(line)
    lines = [f"{metric} of each builder (median over the repeats; kd-trees end in host memory). Where the "
             f"triangles were when the clock started, as the rows record it: {timed_from_text(ok)}.", ""]
    lines += md_table(hdr, body)

    counts = ("nodes", "leaves", "empty_leaves", "depth", "depth_limit", "refs")   # integers here (not for rays rows)
    kd = [{**r, **{c: int(as_float(r[c])) for c in counts if as_float(r.get(c)).is_integer()}}
          for r in ok if str(r.get("builder", "")).startswith("kd-")]
    if kd:
        kd.sort(key=lambda r: (as_float(r.get("triangles")), str(r.get("builder"))))
        cols = [("sah_cost", "SAH cost"), ("sah_vs_cpu", "SAH / cpu's"), ("nodes", "nodes"), ("leaves", "leaves"),
                ("empty_leaves", "empty leaves"), ("depth", "depth"), ("depth_limit", "depth limit"),
                ("refs_per_triangle", "references / triangle"), ("memory_mb", "memory MB"),
                ("same_tree_as_cpu", "the cpu builder's tree")]
        cols = [(c, h) for c, h in cols if any(not is_missing(r.get(c)) for r in kd)]
        lines += ["### The kd-trees", "",
                  "SAH cost: (C_T Σ A(inner) + C_I Σ N A(leaf)) / A(root); memory: node, leaf and reference "
                  "arrays of the tree.", ""]
        lines += md_table(["scene", "builder", *[h for _, h in cols]],
                          [[r.get("scene"), build_label(r), *[fmt_measured(r, c) for c, _ in cols]] for r in kd])

    pngs = []
    if series:
        pngs.append(_plot_build(exp, metric, series, out_dir))
        lines += ["![build](build.png)", ""]
    return lines, pngs


def _plot_build(exp, metric, series, out_dir: Path) -> Path:
    from matplotlib.lines import Line2D
    fig = figure(8, 5)
    ax = fig.subplots()
    states = set()
    for i, (c, rs) in enumerate(series.items()):
        col = f"C{i}"
        n = np.array([as_float(r["triangles"]) for r in rs])
        y = np.array([as_float(r[metric]) for r in rs])
        good = np.array([is_valid(r) for r in rs])
        states |= {validation_state(r) for r in rs if not is_valid(r)}
        ax.plot(n, y, "-", color=col, lw=1, alpha=0.6)
        if good.any():
            ax.plot(n[good], y[good], "o", color=col, ms=5, label=c)
        if not good.all():
            ax.plot(n[~good], y[~good], "o", mfc="none", mec=col, ms=7, mew=1.2, label=None if good.any() else c)
        if len(n) > 1 and n.min() > 1 and n.max() > n.min():     # N log N through the smallest scene
            grid = np.geomspace(n.min(), n.max(), 40)
            n0, y0 = n[0], y[0]
            ax.plot(grid, y0 * grid * np.log(grid) / (n0 * np.log(n0)), ":", color=col, lw=1)
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("triangles")
    ax.set_ylabel(f"{metric} (log scale)")
    ax.grid(True, which="both", alpha=0.3)
    handles, _ = ax.get_legend_handles_labels()
    handles.append(Line2D([], [], color="0.3", ls=":", label="N log N through the smallest scene"))
    if states:
        handles.append(Line2D([], [], ls="", marker="o", mfc="none", mec="0.3", ms=7, label="failed / not validated"))
    ax.set_title(f"{exp.name}: {metric} against triangles", fontsize=10)
    fig.legend(handles=handles, fontsize=7, loc="outside right upper")
    return savefig(fig, out_dir / "build.png")
