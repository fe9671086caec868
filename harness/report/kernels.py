"""The ``kernels`` style: registers, local memory and occupancy of every distinct kernel
variant, the paper's numbers matched on ``stage``; ``registers.png``."""
from __future__ import annotations

import math
from pathlib import Path

from harness.bench import Experiment
from harness.report.fmt import md_table
from harness.report.plots import figure, savefig
from harness.report.quantities import as_float, is_missing, q_of, q_paper, ratio
from harness.report.rows import KERNEL_VALUES, commit_cell, kernel_name, paper_shown, paper_value, several_commits


def kernel_stage(r) -> str:
    """The part of the frame a kernel does: the row's ``stage`` if the measure gives one, else
    from the kernel's name (kd_down / kd_up / kd_traverse: traversal, *intersect*:
    intersection, shade*: shading, the uber layout's frame kernel: uber, the wavefront layout's
    lean trace kernels (traversal and intersection in one): traversal; set-up kernels such
    as camera_rays or init_rays: other)."""
    if not is_missing(r.get("stage")):
        return str(r["stage"])
    name = kernel_name(r).lower()
    if "uber" in name or (r.get("layout") == "uber" and ("frame" in name or "trace" in name)):
        return "uber"
    if "trav" in name or "kd_down" in name or "kd_up" in name or (r.get("layout") == "wavefront" and "trace" in name):
        return "traversal"
    if "intersect" in name or "isect" in name:
        return "intersection"
    if "shade" in name:
        return "shading"
    return "other"


def style(exp: Experiment, ok: list[dict], out_dir: Path) -> tuple[list[str], list[Path]]:
    ok = [{**r, "stage": kernel_stage(r)} for r in ok]
    cols = [c for c in KERNEL_VALUES if any(not is_missing(r.get(c)) for r in ok)]
    inst = any(r.get("instances", 1) > 1 for r in ok)
    commits = several_commits(ok)
    hdr = ["strategy", "layout", "kernel", "stage", *cols, *(["instances"] if inst else []), "paper registers",
           "ours/paper", "paper occupancy", *(["commit"] if commits else [])]
    body = []
    for r in ok:
        preg, prr = paper_value(exp, r, "registers")
        _, pro = paper_value(exp, r, "occupancy")
        body.append([r.get("strategy"), r.get("layout"), kernel_name(r), r["stage"],
                     *[r.get(c) for c in cols], *([r.get("instances", 1)] if inst else []),
                     paper_shown(prr, "registers"), ratio(q_of(r, "registers"), q_paper(preg)) if prr else "–",
                     paper_shown(pro, "occupancy"), *([commit_cell(r)] if commits else [])])
    lines = []
    if inst:
        lines += ["instances: identical rows (same kernel, registers, local and shared memory) of one "
                  "configuration, merged; variants of a kernel name that differ are listed apart.", ""]
    lines += md_table(hdr, body)
    pngs = []
    names: dict[str, int] = {}
    regs = []
    for r in ok:
        base = f"{r.get('strategy')} / {r.get('layout')}: {kernel_name(r)}"
        names[base] = names.get(base, 0) + 1
        regs.append((base + (f" (variant {names[base]})" if names[base] > 1 else ""), as_float(r.get("registers")),
                     str(r.get("stage", ""))))
    if regs:
        stages = list(dict.fromkeys(s for _, _, s in regs))
        fig = figure(8, 1.2 + 0.25 * len(regs))
        ax = fig.subplots()
        for i, (lab, v, st) in enumerate(regs):
            ax.barh(i, 0 if math.isnan(v) else v, color=f"C{stages.index(st) % 10}",
                    label=st if st not in [s for _, _, s in regs[:i]] else None)
        ax.set_yticks(range(len(regs)), [lab for lab, _, _ in regs], fontsize=7)
        ax.invert_yaxis()
        ax.set_xlabel("registers per thread")
        fig.legend(fontsize=7, loc="outside right upper")
        ax.set_title(f"{exp.name}: registers per kernel", fontsize=10)
        pngs.append(savefig(fig, out_dir / "registers.png"))
        lines += ["![registers](registers.png)", ""]
    return lines, pngs
