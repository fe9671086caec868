"""The ``stages`` style: traversal / intersection / rest (shading) as a share of their sum,
beside the paper's ``traversal_pct`` / ``intersection_pct`` / ``rest_pct``; ``stages.png``."""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from harness.bench import Experiment
from harness.report.fmt import fmt_measured, fmt_spread, md_table
from harness.report.plots import figure, savefig
from harness.report.quantities import Q, STATE_MARK, as_float, is_valid, q_paper, ratio, validation_state
from harness.report.rows import (THIS_PAPER, commit_cell, config_label, paper_shown, paper_value, several_commits,
                                 state_cell)


STAGES = (("traversal", "traversal_ms"), ("intersection", "intersection_ms"), ("rest", "shading_ms"))


def style(exp: Experiment, ok: list[dict], out_dir: Path) -> tuple[list[str], list[Path]]:
    lines: list[str] = ["Share of traversal, intersection and the rest (shading) in their sum.", ""]
    commits = several_commits(ok)
    hdr = ["scene", "triangles", "configuration", "ray type"]
    for name, _ in STAGES:
        hdr += [f"{name} ms", f"{name} %", "paper %", "ours/paper"]
    hdr += ["validated"] + (["commit"] if commits else [])
    body, bars, labels = [], [], []
    for r in ok:
        ms = [as_float(r.get(c)) for _, c in STAGES]
        total = sum(ms)
        line = [r.get("scene"), r.get("triangles"), config_label(r), r.get("ray_type")]
        if math.isnan(total) or total <= 0:
            line += ["–"] * (4 * len(STAGES))
        else:
            pct = [100 * m / total for m in ms]
            for (name, c), p in zip(STAGES, pct):
                pv, prow = paper_value(exp, r, f"{name}_pct")
                line += [fmt_spread(r, c), fmt_measured({**r, "_spread": {}, "p": p}, "p"),
                         paper_shown(prow, f"{name}_pct"),
                         ratio(Q(p, state=validation_state(r)), q_paper(pv)) if prow else "–"]
            bars.append(pct)
            labels.append(f"{r.get('scene')} · {r.get('ray_type')} (ours)"
                          + ("" if is_valid(r) else f" {STATE_MARK[validation_state(r)]}"))
        body.append(line + [state_cell(r)] + ([commit_cell(r)] if commits else []))
    lines += md_table(hdr, body)
    if any(math.isnan(as_float(r.get("traversal_ms"))) for r in ok):
        lines += ["–: this layout cannot time the stages apart.", ""]
    # the paper's splits, once per scene
    for p in exp.paper_results:
        if p.get("work") == THIS_PAPER and any(f"{n}_pct" in p for n, _ in STAGES):
            vals = [as_float(p.get(f"{n}_pct")) for n, _ in STAGES]
            bars.append(vals)
            labels.append(f"{p.get('scene', '')} (paper)")
    pngs = []
    if bars:
        fig = figure(8, 1.2 + 0.4 * len(bars))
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
        pngs.append(savefig(fig, out_dir / "stages.png"))
        lines += ["![stages](stages.png)", ""]
    return lines, pngs
