"""One headline per experiment for the top-level README's results section: numbers only from
validated rows, ratios and noise under the report's rules, the issues' targets judged where both
sides are validated and apart beyond noise, and how each side was timed. :func:`headline` picks
an experiment's by its name (a generic line for the others)."""
from __future__ import annotations

import json
import math

from harness.bench import Experiment
from harness.report import fits
from harness.report.build import BUILD_PEERS, build_pairs, timed_from_text
from harness.report.fmt import count_text, fmt_range, fmt_spread, fmt_value, wrap
from harness.report.kernels import kernel_stage
from harness.report.peers import KD_VS_BVH_TARGET, KD_VS_MITSUBA_TARGET, TRAVERSAL_RAY_TYPES, is_ours, kd_vs_peers
from harness.report.photons import estimator_of, photon_frame
from harness.report.quantities import (HIGHER_IS_BETTER, Q, STATE_WORDS, Ratio, as_float, is_missing, is_valid,
                                       q_of, q_paper, ratio, same_value, validation_state)
from harness.report.rows import MATCH_KEYS, THIS_PAPER, commit_of, config_label, paper_value, params_of
from harness.report.scaling import scaling_series
from harness.report.stages import STAGES
from harness.report.table import base_row, slowdown


# How a rays row's median_ms was taken (its `timing`, which the bench's measure writes): the kernels'
# GPU time for us and every peer alike, the host clock beside it as wall_*_ms.
TIMING_WORDS = {"cuda-events": "CUDA events (the kernels' GPU time)",
                "kernel-history": "Dr.Jit's kernel history (its kernels' GPU time)",
                "host-clock": "the host clock from launch to synchronisation (no kernel timer on the CPU)"}
NO_TIMING = "timing method not recorded (older rows: Mitsuba by host clock)"
# Targets set by the project's issues (the CSVs cannot hold them); issue 12's are in harness.report.peers.
PHOTON_TARGETS = (              # issue 4: whole-frame times on an H100, coherent groups, one pass
    ({"scene": "cornell-box", "photons": 1 << 20, "passes": 1}, 3.3),
    ({"scene": "conference", "photons": 1 << 21, "passes": 1}, 100.0),
)
BUILD_TARGETS = (("conference", 500.0), ("chairs-1024", 2000.0), ("chairs-4096", 8000.0))  # issue 13: kd-gpu, H100, ms


def commits_text(raw: list[dict]) -> str:
    cs = list(dict.fromkeys(commit_of(r) for r in raw))
    known = [c for c in cs if c != "unknown"]
    out = ("commit " if len(known) == 1 else "commits ") + ", ".join(known) if known else ""
    if "unknown" in cs:
        out = (out + "; " if out else "") + "commit not recorded"
    return out


def devices_text(raw: list[dict]) -> str:
    return ", ".join(str(d) for d in dict.fromkeys(r.get("device_name") for r in raw if not is_missing(r.get("device_name"))))


def _head(name: str, raw: list[dict], ok: list[dict], noise: bool = True) -> str:
    n = max((r.get("_trials", 1) for r in ok), default=1)
    bits = [b for b in (devices_text(raw), commits_text(raw)) if b]
    if noise:
        bits.append("one trial per configuration: no ratio is tested against noise" if n <= 1
                    else f"{n} trials per configuration: ≈ marks a ratio within noise")
    return f"**{name}** (`reports/{name}`; {'; '.join(bits)}):"


def _range_x(rs: list[Ratio]) -> str:
    """The span of validated ratios, with how many are within noise."""
    vals = [r.value for r in rs if r.ok and not math.isnan(r.value)]
    if not vals:
        return "–"
    a, b = f"{min(vals):.2f}", f"{max(vals):.2f}"
    s = f"{a}x" if a == b else f"{a}–{b}x"
    within = sum(1 for r in rs if r.ok and r.noise)
    return s + (f" ({within} of {len(vals)} within noise)" if within else "")


def _unvalidated_text(rows: list[dict], pivot: str | None) -> str:
    groups: dict = {}
    for r in rows:
        st = validation_state(r)
        if st != "ok":
            groups.setdefault((config_label(r, omit=pivot if pivot == "layout" else None), st), []).append(
                str(r.get(pivot)) if pivot and not is_missing(r.get(pivot)) else "")
    return "; ".join(f"{lab} ({', '.join(p for p in pvs if p)}{': ' if any(pvs) else ''}{STATE_WORDS[st]})"
                     for (lab, st), pvs in groups.items())


def _peer_source(peer) -> str:
    """'; Mitsuba as measured in <experiment>, its faster run' where the peer row comes from
    another experiment (kd_vs_peers' other_peers), else ''."""
    src = peer.get("_experiment")
    return f"; Mitsuba as measured in {src}, its faster run" if src else ""


def _peers_text(ok, metric: str, pivot, pvals, other_peers=None) -> list[str]:
    """Sentences for a headline: the best kd-tree against each peer per pivot value, with the
    issue-12 targets judged only where both sides are validated and apart beyond noise."""
    body = kd_vs_peers(ok, metric, pivot, pvals, other_peers)
    out = []
    # (name, index of the peer row and of its Ratio in kd_vs_peers' tuples, target)
    for name, peer_i, ratio_i, target in (("Warp's BVH (SAH)", 2, 4, KD_VS_BVH_TARGET),
                                          ("Mitsuba 3", 3, 5, KD_VS_MITSUBA_TARGET)):
        rows = [(b[0], b[1], b[peer_i], b[ratio_i]) for b in body if b[ratio_i] is not None]
        if not rows:
            continue
        if all(rt.ok for *_, rt in rows):
            out.append(f"Best kd-tree / {name}: " + ", ".join(
                f"{rt.plain()} ({pv}, {config_label(k)}{_peer_source(peer)})" for pv, k, peer, rt in rows) + ".")
            met = all(rt.value >= target and not rt.noise for *_, rt in rows)
            out.append(f"The target of at least {target}x (issue 12): {'reached' if met else 'not reached'}.")
        else:
            why = "; ".join(f"{pv}: {rt.problem}" for pv, _, _, rt in rows if not rt.ok)
            out.append(f"Best kd-tree against {name}: no ratio is claimed ({why}); the target of at least "
                       f"{target}x (issue 12) cannot be judged from this run.")
    return out


def _timing_text(rows: list[dict]) -> str:
    """One sentence: how the times of ours, Warp's BVH and Mitsuba were taken (their rows'
    `timing`), groups timed alike named together."""
    groups = (("ours", lambda r: r.get("kind") == "rays" and is_ours(r)),
              ("Warp's BVH", lambda r: r.get("kind") == "rays" and not is_ours(r)),
              ("Mitsuba", lambda r: r.get("kind") == "mitsuba-rays"))
    how: dict[str, list[str]] = {}
    recorded = False
    for name, pred in groups:
        vals = list(dict.fromkeys(None if is_missing(r.get("timing")) or str(r.get("timing")) == "" else str(r["timing"])
                                  for r in rows if pred(r)))
        if not vals:
            continue
        recorded |= any(v is not None for v in vals)
        words = [TIMING_WORDS.get(v, v) if v else "not recorded" for v in vals]
        how.setdefault(" or ".join(words), []).append(name)
    if not how:
        return ""
    if not recorded:
        return NO_TIMING[0].upper() + NO_TIMING[1:] + "."
    text = "; ".join(f"{' and '.join(names)} by {w}" if w != "not recorded" else
                     f"{' and '.join(names)}: not recorded" + (" (older rows: by host clock)" if "Mitsuba" in names else "")
                     for w, names in how.items())
    wall = any(r.get("kind") == "mitsuba-rays" and not is_missing(r.get("wall_median_ms")) for r in rows)
    return f"Times: {text}" + ("; Mitsuba's host-clock figure (launch to synchronisation) in brackets" if wall else "") + "."


def _wall_metric(metric: str) -> str | None:
    return {"fps": "wall_fps", "mrays_per_s": "wall_mrays_per_s", "median_ms": "wall_median_ms"}.get(metric)


def _peer_figure(r, metric: str, unit: str = "") -> str:
    """A peer's figure by its kernels' time, with its host-clock figure in brackets where the row has one."""
    w = _wall_metric(metric)
    s = fmt_spread(r, metric) + unit
    return s + (f" [wall clock {fmt_spread(r, w)}{unit}]" if w and not is_missing(r.get(w)) else "")


def _h_traversal(exp: Experiment, raw, ok, other_peers=None) -> list[str]:
    metric = exp.report.get("metric", "mrays_per_s")
    pivot = exp.report.get("columns", "ray_type")
    pvals = list(dict.fromkeys(r.get(pivot) for r in ok))
    good = sum(is_valid(r) for r in ok)
    parts = [f"{len(ok)} configurations ({good} validated), Mrays/s of traversal only."]
    for pv, k, b, m, rb, rm in kd_vs_peers(ok, metric, pivot, pvals, other_peers):
        bits = [f"best kd-tree {config_label(k)} {fmt_spread(k, metric)}"]
        if b is not None:
            bits.append(f"Warp's BVH (SAH) {fmt_spread(b, metric)}" + ("" if is_valid(b) else " (failed validation)"))
        if m is not None:
            bits.append(f"{config_label(m)} {_peer_figure(m, metric)}" + ("" if is_valid(m) else " (failed validation)")
                        + (f" (in {m['_experiment']}, faster than this experiment's own Mitsuba rows)"
                           if m.get("_experiment") else ""))
        parts.append(f"{pv}: " + ", ".join(bits) + ".")
    if (tt := _timing_text(ok)):
        parts.append(tt)
    parts += _peers_text(ok, metric, pivot, pvals, other_peers)
    return wrap(_head(exp.name, raw, ok) + " " + " ".join(parts))


def _h_table1(exp: Experiment, raw, ok, other_peers=None) -> list[str]:
    metric = "fps"
    pivot = exp.report.get("columns", "ray_type")
    pvals = list(dict.fromkeys(r.get(pivot) for r in ok))
    scene = ", ".join(dict.fromkeys(str(r.get("scene")) for r in ok))
    res = ", ".join(dict.fromkeys(str(r.get("resolution")) for r in ok if not is_missing(r.get("resolution"))))
    parts = [f"`{scene}` at {res}."]
    per = []
    for pv in pvals:
        uber = sorted([r for r in ok if r.get("kind") == "rays" and is_ours(r) and is_valid(r)
                       and r.get("layout") == "uber" and same_value(r.get(pivot), pv)], key=lambda r: -as_float(r.get(metric)))
        if uber:
            per.append(f"{pv}: " + ", ".join(
                f"{config_label(r)} {fmt_spread(r, metric)} FPS ({fmt_spread(r, 'mrays_per_s')} Mrays/s)"
                for r in uber))
    if per:
        parts.append("Validated uber kernels, fastest first, " + "; ".join(per) + ".")
    # Mitsuba on the traversal-only rays alone: its primary(+shadow) rows do no shading, our frames do
    mit = [r for r in ok if r.get("kind") == "mitsuba-rays" and is_valid(r) and str(r.get("ray_type")) in TRAVERSAL_RAY_TYPES]
    if mit:
        parts.append(f"{config_label(mit[0])}, traversal only: " + ", ".join(
            f"{r.get('ray_type')} {_peer_figure(r, metric, ' FPS')}" for r in mit) + ".")
    paper = [(p.get(pivot), p[metric]) for p in exp.paper_results if p.get("work") == THIS_PAPER and metric in p]
    if paper:
        parts.append(f"The paper ({exp.paper.get('device', 'its GPU').split(',')[0].split(' (')[0]}): "
                     + ", ".join(f"{fmt_value(v)} FPS ({pv})" for pv, v in paper) + ".")
    bad = _unvalidated_text([r for r in ok if r.get("kind") in ("rays", "mitsuba-rays")], pivot)
    if bad:
        parts.append(f"Left out of these numbers: {bad}.")
    if (tt := _timing_text(ok)):
        parts.append(tt)
    parts += _peers_text(ok, metric, pivot, pvals, other_peers)
    # layouts against the uber kernel, same strategy and ray type, both validated
    by: dict = {}
    for r in ok:
        if r.get("kind") == "rays" and is_ours(r):
            by[(config_label(r, omit="layout"), str(r.get(pivot)), r.get("layout"))] = r
    lay = []
    for layout in ("split", "multipass", "wavefront"):
        rs = [ratio(q_of(u, metric, "uber"), q_of(by[(c, pv, layout)], metric, layout))
              for (c, pv, lo), u in by.items() if lo == "uber" and (c, pv, layout) in by]
        good = [x for x in rs if x.ok]
        if good:
            lay.append(f"{layout} {_range_x(good)} ({len(good)} validated pairs"
                       + (f"; {len(rs) - len(good)} left out, unvalidated" if len(rs) > len(good) else "") + ")")
    if lay:
        parts.append("Time of the other kernel layouts over the uber kernel's (same strategy and ray type; split "
                     "and multipass the paper's, wavefront Laine, Karras & Aila 2013's): "
                     + ", ".join(lay) + ".")
    return wrap(_head("table1", raw, ok) + " " + " ".join(parts))


def _h_stages(exp: Experiment, raw, ok) -> list[str]:
    good = [r for r in ok if is_valid(r) and all(not math.isnan(as_float(r.get(c))) for _, c in STAGES)]
    if not good:
        return wrap(_head(exp.name, raw, ok, noise=False) + " no validated row with stage times.")
    shares = []
    for r in good:
        ms = [as_float(r.get(c)) for _, c in STAGES]
        shares.append([100 * m / sum(ms) for m in ms])
    cfg = ", ".join(dict.fromkeys(config_label(r) for r in good))
    scenes = ", ".join(dict.fromkeys(str(r.get("scene")) for r in good))
    rts = ", ".join(dict.fromkeys(str(r.get("ray_type")) for r in good))
    split = ", ".join(f"{name} {min(s[i] for s in shares):.0f}–{max(s[i] for s in shares):.0f}%"
                      for i, (name, _) in enumerate(STAGES))
    paper = [p for p in exp.paper_results if p.get("work") == THIS_PAPER]
    ptxt = "; ".join(f"{p.get('scene')} " + "/".join(fmt_value(p[f'{n}_pct']) if f"{n}_pct" in p else "–" for n, _ in STAGES)
                     + "%" for p in paper)
    return wrap(_head(exp.name, raw, ok, noise=False) + f" {cfg} on {scenes} ({rts}): {split} of "
                f"traversal + intersection + rest" + (f" (the paper: {ptxt})." if ptxt else "."))


def _h_baseline(exp: Experiment, raw, ok) -> list[str]:
    """Table experiments with a baseline: each configuration's time against it."""
    metric = exp.report.get("metric", "fps")
    pivot = exp.report.get("columns")
    baseline = exp.report.get("baseline") or {}
    higher = metric in HIGHER_IS_BETTER
    pvals = list(dict.fromkeys(r.get(pivot) for r in ok)) if pivot else [None]
    groups: dict = {}
    for r in ok:
        g = config_label(r, omit=pivot, params=False)
        n_params = len(params_of(r))
        groups.setdefault(g, {"rows": [], "params": n_params > 0})["rows"].append(r)
    parts = []
    for g, d in groups.items():
        per = []
        for pv in pvals:
            b = base_row(ok, baseline, pivot, pv)
            rs = [r for r in d["rows"] if (pivot is None or same_value(r.get(pivot), pv))]
            if b is None or not rs or any(r is b for r in rs):
                continue
            per.append(f"{_range_x([slowdown(r, b, metric, higher) for r in rs])} ({pv})" if pivot else
                       _range_x([slowdown(r, b, metric, higher) for r in rs]))
        if per:
            n = len({json.dumps(params_of(r), sort_keys=True) for r in d["rows"]})
            parts.append(f"{g}{f' ({n} settings)' if n > 1 else ''} " + ", ".join(per))
    paper = [p for p in exp.paper_results if p.get("work") == THIS_PAPER and "slowdown" in p and as_float(p["slowdown"]) != 1]
    ptxt = "; ".join(f"{fmt_value(p['slowdown'])}x at " + ", ".join(f"{k} {v}" for k, v in p.items() if k in MATCH_KEYS)
                     for p in paper)
    bad = _unvalidated_text(ok, pivot)
    base = ", ".join(f"{k} = {v}" for k, v in baseline.items())
    return wrap(_head(exp.name, raw, ok) + f" time against the baseline ({base}; below 1: faster), validated "
                "rows: " + "; ".join(parts) + "." + (f" The paper: {ptxt}." if ptxt else "")
                + (f" Left out: {bad}." if bad else ""))


def _h_registers(exp: Experiment, raw, ok) -> list[str]:
    ks = [{**r, "stage": kernel_stage(r)} for r in ok]
    parts = []
    for layout in dict.fromkeys(r.get("layout") for r in ks):
        bits = []
        for st in dict.fromkeys(r["stage"] for r in ks if r.get("layout") == layout):
            rs = [r for r in ks if r.get("layout") == layout and r["stage"] == st and not math.isnan(as_float(r.get("registers")))]
            if not rs:
                continue
            regs = [as_float(r["registers"]) for r in rs]
            occ = [as_float(r.get("occupancy")) for r in rs if not math.isnan(as_float(r.get("occupancy")))]
            bits.append(f"{st} {fmt_range(min(regs), max(regs))}" + (f" (occupancy {fmt_range(min(occ), max(occ))})"
                                                                       if occ and st in ("uber", "traversal") else ""))
        parts.append(f"{layout}: " + ", ".join(bits))
    paper = [p for p in exp.paper_results if p.get("work") == THIS_PAPER and "registers" in p]
    ptxt = ", ".join(f"{p.get('stage')} {fmt_value(p['registers'])}" + (f" (occupancy {fmt_value(p['occupancy'])})"
                                                                       if "occupancy" in p else "") for p in paper)
    return wrap(_head(exp.name, raw, ok, noise=False) + " registers per thread of every kernel, over the strategies: "
                + "; ".join(parts) + "." + (f" The paper's: {ptxt}." if ptxt else ""))


def _h_scaling(exp: Experiment, raw, ok) -> list[str]:
    metric = exp.report.get("metric", "fps")
    series = scaling_series(ok, metric)
    parts, partial = [], []
    for c, rs in series.items():
        good = [r for r in rs if is_valid(r)]
        if len(good) < len(rs):
            partial.append(f"{c} ({len(rs) - len(good)} of {len(rs)} points failed or lack validation)")
        if len(good) < 2:
            continue
        fs = {(f.power, f.method): f for f in fits.fit_all([as_float(r["triangles"]) for r in good],
                                                          [as_float(r[metric]) for r in good])}
        a, b = good[0], good[-1]
        parts.append(f"{c} {fmt_spread(a, metric)} → {fmt_spread(b, metric)} {metric.upper() if metric == 'fps' else metric} "
                     f"({a.get('scene')} → {b.get('scene')}{', validated points only' if len(good) < len(rs) else ''}; "
                     f"R² of a/log N {fmt_value(fs[(1, 'anchored')].r2)} anchored, {fmt_value(fs[(1, 'lsq')].r2)} least squares)")
    tri = sorted(as_float(r.get("triangles")) for r in ok if not math.isnan(as_float(r.get("triangles"))))
    span = f" {fmt_value(int(tri[0]))} to {fmt_value(int(tri[-1]))} triangles:" if tri else ""
    return wrap(_head(exp.name, raw, ok, noise=False) + span + " " + "; ".join(parts) + "."
                + (f" Partly unvalidated: {'; '.join(partial)}." if partial else ""))


def _h_build(exp: Experiment, raw, ok) -> list[str]:
    metric = exp.report.get("metric", "build_ms")
    series = scaling_series(ok, metric)  # config_label names a build row by its builder
    parts = []
    gpu = [r for r in series.get("kd-gpu", []) if is_valid(r)]
    if gpu:
        shown = [r for r in gpu if str(r.get("scene")) in dict(BUILD_TARGETS)] or gpu[-1:]
        parts.append("kd-gpu " + ", ".join(f"{r.get('scene')} {fmt_spread(r, metric)} ms" for r in shown))
    pairs = build_pairs(series, "kd-cpu", "kd-gpu")
    sp = [ratio(q_of(c, metric, "kd-cpu"), q_of(g, metric, "kd-gpu")) for c, g in pairs]
    if sp:
        parts.append(f"speed-up over kd-cpu {_range_x(sp)}")
    sah = [as_float(r.get("sah_vs_cpu")) for r in gpu if not math.isnan(as_float(r.get("sah_vs_cpu")))]
    if sah:
        parts.append(f"SAH cost over kd-cpu's {fmt_range(min(sah), max(sah))}")
    for c in BUILD_PEERS:
        every = series.get(c, [])
        states = [validation_state(r) for r in every]
        rs = [r for r, st in zip(every, states) if st == "ok"]
        note = ""
        if not rs and every and all(st == "unchecked" for st in states):
            rs, note = every, " (time only, not validated)"  # older rows: the build checked nothing
        elif len(rs) < len(every):
            bad = [f"{r.get('scene')} {STATE_WORDS[st]}" for r, st in zip(every, states) if st != "ok"]
            note = f" (validated scenes only; left out: {', '.join(bad)})"
        if rs:
            who = (f"Mitsuba's scene build ({rs[0].get('structure')}, {rs[0].get('variant')})" if c == "mitsuba" else
                   f"Warp's {c}")
            parts.append(f"{who}{note} {fmt_value(rs[0].get(metric))} → "
                         f"{fmt_value(rs[-1].get(metric))} ms ({rs[0].get('scene')} → {rs[-1].get('scene')})")
        elif every:
            parts.append(f"Warp's {c}: no time given, no row passed its validation" if c != "mitsuba" else
                         "Mitsuba's scene build: no time given, no row passed its validation")
    text = _head(exp.name, raw, ok, noise=False) + " " + "; ".join(parts) + "."
    if gpu and any("h100" in str(r.get("device_name", "")).lower() for r in gpu):
        verdict = []
        for scene, limit in BUILD_TARGETS:
            r = next((x for x in gpu if str(x.get("scene")) == scene), None)
            if r is not None:
                verdict.append(f"{scene} <= {limit / 1e3:g} s {'met' if as_float(r.get(metric)) <= limit else 'not met'}")
        if verdict:
            text += " Issue-13 targets (kd-gpu, H100): " + ", ".join(verdict) + "."
    return wrap(text + f" Timed from: {timed_from_text(ok)}.")


def _no_validated(exp, raw, ok) -> list[str]:
    n_f = sum(validation_state(r) == "failed" for r in ok)
    n_u = sum(validation_state(r) == "unchecked" for r in ok)
    return wrap(_head(exp.name, raw, ok, noise=False) + f" no configuration of this run passed a validation that could fail "
                f"({n_u} not validated, {n_f} failed), so no number of it is given here; the report shows them "
                "marked.")


def _pm_label(r) -> str:
    return f"{r.get('scene')} {count_text(r.get('photons'))} × {fmt_value(r.get('passes'))}"


def _h_photons(exp: Experiment, raw, ok) -> list[str]:
    good = [r for r in ok if is_valid(r) and not math.isnan(as_float(r.get("total_ms")))]
    if not good:
        return _no_validated(exp, raw, ok)
    parts = []
    default = [r for r in good if (r.get("layout") in (None, "uber") or is_missing(r.get("layout")))
               and estimator_of(r) == "direct-vis"]  # the paper's method, against the paper
    for match, target in PHOTON_TARGETS:
        rs = [r for r in default if all(same_value(r.get(k), v) for k, v in match.items())
              and str(r.get("photon_groups", "coherent")) == "coherent"]
        if rs:
            r = rs[0]
            t = q_of(r, "total_ms")
            hi = t.hi if t.has_spread else t.value
            lo = t.lo if t.has_spread else t.value
            verdict = "met" if hi <= target else "not met" if lo > target else "within noise of it"
            parts.append(f"{_pm_label(r)} pass: {fmt_spread(r, 'total_ms')} ms (target at most {target:g} ms, "
                         f"issue 4: {verdict})")
    vs = []
    for r in default:
        pf, prf = paper_value(exp, r, "fps")
        ps, prs = paper_value(exp, r, "seconds")
        t, fps = photon_frame(r)
        if prf is not None:
            vs.append(f"{_pm_label(r)} {fmt_spread(r, 'total_ms')} ms against {fmt_value(pf)} FPS "
                      f"({ratio(fps, q_paper(pf)).text()}x)")
        elif prs is not None:
            secs = Q(t.value / 1000, t.lo / 1000, t.hi / 1000, t.state)
            vs.append(f"{_pm_label(r)} {fmt_spread(r, 'total_ms')} ms against {fmt_value(ps)} s "
                      f"({ratio(q_paper(ps), secs).text()}x)")
    if vs:
        parts.append("uber layout against the paper: " + ", ".join(vs))
    # coherent against independent photon groups, the photon trace time
    by: dict = {}
    for r in good:
        key = tuple(str(r.get(k)) for k in ("scene", "photons", "passes", "layout", "photon_index", "cell_factor",
                                            "cut_factor")) + (estimator_of(r),)
        by.setdefault(key, {})[str(r.get("photon_groups"))] = r
    per_scene: dict = {}
    for key, d in by.items():
        if "coherent" in d and "independent" in d:
            per_scene.setdefault(key[0], []).append(
                ratio(q_of(d["independent"], "trace_ms", "independent"), q_of(d["coherent"], "trace_ms", "coherent")))
    if per_scene:
        parts.append("photon trace time of independent photons over coherent groups: "
                     + ", ".join(f"{s} {_range_x(rs)}" for s, rs in per_scene.items()))
    return wrap(_head(exp.name, raw, ok) + " validated rows: " + "; ".join(parts) + ".")


def _h_photon_cells(exp: Experiment, raw, ok) -> list[str]:
    good = [r for r in ok if is_valid(r) and not math.isnan(as_float(r.get("total_ms")))]
    if not good:
        return _no_validated(exp, raw, ok)
    parts = []
    for s in dict.fromkeys(r.get("scene") for r in good):
        kd = [r for r in good if r.get("scene") == s and r.get("photon_index") == "kd-cells"]
        hg = [r for r in good if r.get("scene") == s and r.get("photon_index") == "hashgrid"]
        if kd and hg:
            bk = min(kd, key=lambda r: as_float(r["total_ms"]))
            bh = min(hg, key=lambda r: as_float(r["total_ms"]))
            rt = ratio(q_of(bh, "total_ms", "hashgrid"), q_of(bk, "total_ms", "kd-cells"))
            parts.append(f"{s} {fmt_spread(bk, 'total_ms')} ms (kd-cells, cell {fmt_value(bk.get('cell_factor'))}, cut "
                         f"{fmt_value(bk.get('cut_factor'))}) against {fmt_spread(bh, 'total_ms')} ms (hashgrid, cell "
                         f"{fmt_value(bh.get('cell_factor'))}{_bracket_text(hg, bh)}): {rt.text()}x")
    return wrap(_head(exp.name, raw, ok) + " fastest frame of each index, validated rows: " + "; ".join(parts) + ".")


def bracketed(rows: list[dict], best: dict, key: str = "cell_factor") -> bool:
    """Whether the best setting of a sweep lies inside it (a smaller and a larger setting were
    tried): only then is the peer's best setting found, not the edge of what was tried."""
    vals = sorted({as_float(r.get(key)) for r in rows if not math.isnan(as_float(r.get(key)))})
    b = as_float(best.get(key))
    return len(vals) >= 3 and vals[0] < b < vals[-1]


def _bracket_text(rows: list[dict], best: dict) -> str:
    if bracketed(rows, best):
        return ", its best cell size bracketed"
    lo, hi = (fmt_value(min(as_float(r.get("cell_factor")) for r in rows)),
              fmt_value(max(as_float(r.get("cell_factor")) for r in rows)))
    return f", NOT bracketed: the best is at the edge of the cell sizes tried ({lo}–{hi}), its best setting may lie beyond"


def _h_generic(exp: Experiment, raw, ok) -> list[str]:
    good = sum(is_valid(r) for r in ok)
    return wrap(_head(exp.name, raw, ok, noise=False) + f" {len(ok)} configurations ({good} validated); see the report.")


# Headlines that compare with Mitsuba (other experiments' runs of it too).
PEER_HEADLINES = ("table1", "traversal", "traversal-goal", "traversal-scenes")
_HEADLINES = {"table1": _h_table1, "traversal": _h_traversal, "traversal-goal": _h_traversal,
              "traversal-scenes": _h_traversal, "stages": _h_stages, "split-vs-multipass": _h_baseline,
              "stack-depth": _h_baseline, "registers": _h_registers, "scaling": _h_scaling,
              "photons": _h_photons, "photon-cells": _h_photon_cells, "build": _h_build}


def headline(name: str, exp: Experiment, raw, ok, other_peers: list[dict]) -> list[str]:
    """The README lines of experiment ``name`` from its rows (``raw``) and configurations
    (``ok``); ``other_peers``: the Mitsuba rows of the other experiments, which the headlines
    that compare with Mitsuba weigh too."""
    fn = _HEADLINES.get(name, _h_generic)
    return fn(exp, raw, ok, other_peers) if name in PEER_HEADLINES else fn(exp, raw, ok)
