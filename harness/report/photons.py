"""The ``photons`` style: emit / trace / index / gather / total per scene, photon count and
passes, FPS and seconds beside the paper's (``fps`` or ``seconds``) and the speed-up;
``<experiment>.png`` (stage bars per row with the measured frame time as its own bar)."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from harness.bench import Experiment
from harness.report.fmt import count_text, fmt_measured, fmt_spread, fmt_value, md_table
from harness.report.plots import HATCH, figure, invalid_legend, savefig
from harness.report.quantities import (Q, as_float, is_missing, q_inverse, q_of, q_paper, ratio, spread_of,
                                       validation_state)
from harness.report.rows import commit_cell, config_label, paper_shown, paper_value, several_commits, state_cell


PHOTON_STAGES = ("eye_ms", "emit_ms", "trace_ms", "index_ms", "gather_ms")


def photon_frame(r) -> tuple[Q, Q]:
    """(frame time in ms, FPS) of a photons row as quantities (spread over trials)."""
    t = q_of(r, "total_ms")
    return t, q_inverse(t, 1000.0)


def style(exp: Experiment, ok: list[dict], out_dir: Path) -> tuple[list[str], list[Path]]:
    lines: list[str] = ["Times are for the whole frame (every pass), until the image is in GPU memory; "
                        "readback_ms (copying it to the host) is beside it, not in it. "
                        "speed-up = the paper's time over ours.", ""]
    stages = [c for c in PHOTON_STAGES if any(not is_missing(r.get(c)) for r in ok)]
    varying = [c for c in ("strategy", "layout", "photon_index", "cell_factor", "cut_factor", "estimator")
               if len({str(_photon_value(r, c)) for r in ok if not is_missing(_photon_value(r, c))}) > 1]
    extra = varying + [c for c in ("photons_stored", "radius") if any(not is_missing(r.get(c)) for r in ok)]
    after = [c for c in ("readback_ms",) if any(not is_missing(r.get(c)) for r in ok)]
    commits = several_commits(ok)
    hdr = ["scene", "photons", "passes", "photon groups", *extra, *stages, "total_ms", "FPS", "s", *after,
           "paper", "speed-up", "paper's scene", "validated", *(["commit"] if commits else [])]
    body = []
    for r in ok:
        total, fps = photon_frame(r)
        pf, prf = paper_value(exp, r, "fps")
        ps, prs = paper_value(exp, r, "seconds")
        if prf is not None:
            paper, speed, label = f"{paper_shown(prf, 'fps')} FPS", ratio(fps, q_paper(pf)), prf.get("label", "")
        elif prs is not None:
            secs = Q(total.value / 1000.0, total.lo / 1000.0, total.hi / 1000.0, total.state)
            paper, speed, label = f"{paper_shown(prs, 'seconds')} s", ratio(q_paper(ps), secs), prs.get("label", "")
        else:
            paper, speed, label = "–", "–", ""
        fr = {**r, "FPS": fps.value, "_spread": {**r.get("_spread", {}),
                                                 **({"FPS": (fps.lo, fps.hi)} if fps.has_spread else {})}}
        body.append([r.get("scene"), r.get("photons"), r.get("passes"), r.get("photon_groups"),
                     *[_photon_value(r, c) for c in extra], *[fmt_spread(r, c) for c in stages], fmt_measured(r, "total_ms"),
                     fmt_measured(fr, "FPS"), total.value / 1000.0, *[fmt_spread(r, c) for c in after], paper, speed,
                     label, state_cell(r), *([commit_cell(r)] if commits else [])])
    lines += md_table(hdr, body)
    pngs = []
    scenes = list(dict.fromkeys(r.get("scene") for r in ok))
    if ok and stages:
        pngs.append(_plot_photons(exp, ok, out_dir, scenes, stages, varying))
        lines += [f"![{exp.name}]({exp.name}.png)", ""]
    return lines, pngs


def _plot_photons(exp, ok, out_dir, scenes, stages, varying) -> Path:
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch
    n_rows = [sum(1 for r in ok if r.get("scene") == s) for s in scenes]
    label_cols = [c for c in ("photons", "passes", "photon_groups")
                  if len({str(r.get(c)) for r in ok if not is_missing(r.get(c))}) > 1] + varying
    fig = figure(9.5, 1.4 + sum(0.5 * n + 0.7 for n in n_rows))
    axes = fig.subplots(len(scenes), 1, squeeze=False)[:, 0]
    states = set()
    for ax, s in zip(axes, scenes):
        rs = [r for r in ok if r.get("scene") == s]
        y = np.arange(len(rs), dtype=float)
        left = np.zeros(len(rs))
        for i, c in enumerate(stages):  # stage times (CUDA events), stacked
            v = np.nan_to_num(np.array([as_float(r.get(c)) for r in rs]))
            ax.barh(y - 0.2, v, left=left, height=0.38, color=f"C{i}")
            left += v
        tot = np.array([as_float(r.get("total_ms")) for r in rs])
        lo = np.array([(spread_of(r, "total_ms") or (t, t))[0] for r, t in zip(rs, tot)])
        hi = np.array([(spread_of(r, "total_ms") or (t, t))[1] for r, t in zip(rs, tot)])
        err = np.array([np.nan_to_num(tot - lo), np.nan_to_num(hi - tot)])
        bars = ax.barh(y + 0.2, np.nan_to_num(tot), height=0.38, color="0.55",
                       xerr=err if err.any() else None, error_kw={"lw": 0.8, "capsize": 2})
        for b, r in zip(bars, rs):
            st = validation_state(r)
            states.add(st)
            if HATCH[st]:
                b.set_hatch(HATCH[st])
                b.set_edgecolor("0.15")
        ax.set_yticks(y, [_photon_label(r, label_cols) for r in rs], fontsize=7)
        ax.invert_yaxis()
        ax.set_title(str(s), fontsize=9)
        ax.set_xlabel("ms", fontsize=8)
        ax.grid(True, axis="x", alpha=0.3)
    handles = [Patch(color=f"C{i}", label=c.removesuffix("_ms")) for i, c in enumerate(stages)]
    handles.append(Patch(color="0.55", label="frame (measured total_ms)"))
    handles += invalid_legend(states)
    if any(spread_of(r, "total_ms") for r in ok):
        handles.append(Line2D([], [], color="k", lw=0.8, marker="|", label="min–max over trials"))
    fig.suptitle(f"{exp.name}: stage times (upper bar, CUDA events per stage) and the measured frame\n"
                 "(lower bar, wall clock until the image is in GPU memory); the stages need not add up to it",
                 fontsize=9)
    fig.legend(handles=handles, fontsize=7, loc="outside lower center", ncols=min(8, len(handles)))
    return savefig(fig, out_dir / f"{exp.name}.png")


def estimator_of(r) -> str:
    """A photons row's estimator (rows from before estimators existed: the paper's direct-vis)."""
    v = r.get("estimator")
    return "direct-vis" if is_missing(v) else str(v)


def _photon_value(r, c):
    return estimator_of(r) if c == "estimator" else r.get(c)


def _photon_label(r, cols) -> str:
    parts = []
    for c in cols:
        v = r.get(c)
        if c == "photons":
            parts.append(f"{count_text(v)} photons")
        elif c == "passes":
            parts.append(f"{fmt_value(v)} pass{'es' if as_float(v) != 1 else ''}")
        elif c == "estimator":
            parts.append(estimator_of(r))
        elif c in ("photon_groups", "photon_index", "layout", "strategy"):
            parts.append(str(v))
        else:
            parts.append(f"{c.replace('_factor', '')} {fmt_value(v)}")
    return ", ".join(parts) or config_label(r)
